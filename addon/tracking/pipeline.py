"""The tracking pipeline: frame source → shot cuts → detection/tracking → landmarks → pose → estimator.

``track_video`` is the one entry point the CLI, the Blender operators and pipeline scripts use.
Decoding, shot-cut detection (which needs one frame of look-ahead) and the tracker's scheduled
detector runs happen in a background thread (``prefetch`` frames ahead) so they overlap the
main thread's landmark and coefficient inference on a second core.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from . import estimators
from ..progress import Cancelled, Progress
from .shots import ShotCutDetector
from .tracker import FaceTracker, TrackerOptions
from ..io.tracks import Tracks
from ..io.video import in_background, open_source


class NoFaceWarning(UserWarning):
    """A readable clip in which no face was found (the result is an honest, empty track list)."""


class PeopleWarning(UserWarning):
    """The tracks could not be grouped into people (the identity model is missing): no people table."""


@dataclass
class RunStats:
    """Wall-clock seconds per stage of one run (for benchmarks and progress reports)."""
    frames: int = 0
    total: float = 0.0
    wait_decode: float = 0.0                            # main thread waiting for the background thread
    stages: dict = field(default_factory=dict)          # main-thread seconds per stage
    background: dict = field(default_factory=dict)      # background-thread seconds (shot cuts, scheduled detection)
    detector_frames: int = 0
    landmark_runs: int = 0                              # landmark model runs (one a face a frame, plus retries)
    dropped: list = field(default_factory=list)         # (track id, frames) of fragments left out (``FaceTracker.fragment``)
    people: dict = field(default_factory=dict)          # casting.Collector's figures (embeddings, chips, seconds)


def track_video(path: str | Path, *, fps: float | None = None, estimator: str | None = None,
                options: TrackerOptions | None = None,
                progress: Callable[[Progress], bool | None] | None = None,
                prefetch: int = 8, stats: RunStats | None = None, people: bool = True) -> Tracks:
    """Track every face in a video file, an image-sequence folder or a single image.

    ``fps`` sets the frame rate of image sequences (default 30) or overrides a video's.
    ``estimator`` names a coefficient estimator (``estimators.names()``; default "mediapipe").
    ``progress`` receives ``Progress`` events (``total``: the decoded frame count, counted first for a
    video); returning False cancels (raises ``Cancelled``).
    Raises ``InputError`` for unreadable input. A clip with no face gives an empty ``tracks``
    list and a ``NoFaceWarning``.
    ``people``: also group the tracks into people (``casting.Collector``: a few identity chips per track cut
    from the frames as they are tracked, embedded at the end; ``Tracks.people``). Should the identity model be
    missing, the tracks come back without a people table and a ``PeopleWarning``.
    """
    t_start = time.perf_counter()
    source = open_source(path, fps=fps)
    est = estimators.create(estimator)
    tracker = FaceTracker(est, options)
    times: list[float] = []
    cuts: list[int] = []
    # progress counts the frames a video really has, not its container's claim (obama.mp4 declares 158
    # and decodes 55): a counting pass without colour conversion costs ~0.7 ms a frame, ~3 % of tracking
    total = (source.count_frames() if progress is not None and source.kind == "video"
             else source.declared_frame_count)
    run = stats if stats is not None else RunStats()
    t_wait = 0.0
    background = {"shots": 0.0, "detect": 0.0}

    def analysed():
        """Decode + shot cuts (one frame look-ahead) + scheduled detections, off the main thread."""
        shots = ShotCutDetector()
        pending = None

        def finish(frame, cut):
            t0 = time.perf_counter()
            dets = tracker.detect(frame.image) if tracker.scheduled(frame.index, cut) else None
            background["detect"] += time.perf_counter() - t0
            return frame, cut, dets

        for frame in source.iter_frames():
            t0 = time.perf_counter()
            decision = shots.push(frame.image)
            background["shots"] += time.perf_counter() - t0
            if pending is not None:
                yield finish(pending, bool(decision))
            pending = frame
        if pending is not None:
            yield finish(pending, shots.flush())

    items = in_background(analysed(), prefetch) if prefetch > 0 else analysed()
    collector = None
    if people:                                      # a few identity chips per face, from the frames tracked
        from .casting import Collector
        collector = tracker.observer = Collector()
    try:
        t0 = time.perf_counter()
        for frame, cut, dets in items:
            t_wait += time.perf_counter() - t0
            times.append(frame.time)
            if cut:
                cuts.append(frame.index)
            tracker.update(frame.index, frame.image, cut, dets)
            if progress is not None:
                done = frame.index + 1
                event = Progress("tracking", done, max(total or 0, done), time.perf_counter() - t_start)
                if progress(event) is False:
                    raise Cancelled("tracking cancelled")
            t0 = time.perf_counter()
    finally:
        close = getattr(items, "close", None)
        if close is not None:
            close()
    tracks = tracker.finish()
    n = len(times)
    result = Tracks(str(source.path), source.kind, float(source.fps), int(source.width), int(source.height), n,
                    source.declared_frame_count, np.asarray(times, np.float64), cuts,
                    tracker.stats.detector_frames, est.name, tracks)
    if collector is not None:
        from ..errors import ModelError
        from . import casting
        try:
            result.people = casting.group(result, collector.finish(result, run.people))
            run.stages["people"] = run.people.get("seconds", 0.0)
        except ModelError as exc:
            warnings.warn(f"people not found: {exc}", PeopleWarning, stacklevel=2)
    run.frames, run.total = n, time.perf_counter() - t_start
    run.wait_decode = t_wait
    run.stages, run.detector_frames = dict(tracker.stats.seconds), tracker.stats.detector_frames
    run.landmark_runs, run.dropped = tracker.stats.landmark_runs, list(tracker.stats.dropped)
    run.background = dict(background)
    if not tracks:
        warnings.warn(f"no face found in {source.path.name} ({n} frames)", NoFaceWarning, stacklevel=2)
    return result
