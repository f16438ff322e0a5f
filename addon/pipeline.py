"""The tracking pipeline: frame source → shot cuts → detection/tracking → landmarks → pose → estimator.

``track_video`` is the one entry point the CLI, the Blender operators and pipeline scripts use.
Decoding runs in a background thread (``prefetch``) so it overlaps inference; shot-cut
decisions need one frame of look-ahead, so frame ``i`` is processed once ``i+1`` is decoded.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from . import estimators
from .progress import Cancelled, Progress
from .shots import ShotCutDetector
from .tracker import FaceTracker, TrackerOptions
from .tracks import Tracks
from .video import open_source


class NoFaceWarning(UserWarning):
    """A readable clip in which no face was found (the result is an honest, empty track list)."""


@dataclass
class RunStats:
    """Wall-clock seconds per stage of one run (for benchmarks and progress reports)."""
    frames: int = 0
    total: float = 0.0
    wait_decode: float = 0.0
    shots: float = 0.0
    stages: dict = field(default_factory=dict)
    detector_frames: int = 0


def track_video(path: str | Path, *, fps: float | None = None, estimator: str | None = None,
                options: TrackerOptions | None = None,
                progress: Callable[[Progress], bool | None] | None = None,
                prefetch: int = 8, stats: RunStats | None = None) -> Tracks:
    """Track every face in a video file, an image-sequence folder or a single image.

    ``fps`` sets the frame rate of image sequences (default 30) or overrides a video's.
    ``estimator`` names a coefficient estimator (``estimators.names()``; default "mediapipe").
    ``progress`` receives ``Progress`` events; returning False cancels (raises ``Cancelled``).
    Raises ``InputError`` for unreadable input. A clip with no face gives an empty ``tracks``
    list and a ``NoFaceWarning``.
    """
    t_start = time.perf_counter()
    source = open_source(path, fps=fps)
    est = estimators.create(estimator)
    tracker = FaceTracker(est, options)
    shots = ShotCutDetector()
    times: list[float] = []
    cuts: list[int] = []
    total = source.declared_frame_count
    run = stats if stats is not None else RunStats()
    t_shots = t_wait = 0.0

    def handle(frame, cut: bool) -> None:
        if cut:
            cuts.append(frame.index)
        tracker.update(frame.index, frame.image, cut)
        if progress is not None:
            done = frame.index + 1
            if progress(Progress("tracking", done, max(total or 0, done), time.perf_counter() - t_start)) is False:
                raise Cancelled("tracking cancelled")

    pending = None
    frames = source.iter_frames(prefetch=prefetch)
    try:
        t0 = time.perf_counter()
        for frame in frames:
            t1 = time.perf_counter()
            t_wait += t1 - t0
            times.append(frame.time)
            decision = shots.push(frame.image)
            t_shots += time.perf_counter() - t1
            if pending is not None:
                handle(pending, bool(decision))
            pending = frame
            t0 = time.perf_counter()
        if pending is not None:
            handle(pending, shots.flush())
    finally:
        close = getattr(frames, "close", None)
        if close is not None:
            close()
    tracks = tracker.finish()
    n = len(times)
    result = Tracks(str(source.path), source.kind, float(source.fps), int(source.width), int(source.height), n,
                    source.declared_frame_count, np.asarray(times, np.float64), cuts,
                    tracker.stats.detector_frames, est.name, tracks)
    run.frames, run.total = n, time.perf_counter() - t_start
    run.wait_decode, run.shots = t_wait, t_shots
    run.stages, run.detector_frames = dict(tracker.stats.seconds), tracker.stats.detector_frames
    if not tracks:
        warnings.warn(f"no face found in {source.path.name} ({n} frames)", NoFaceWarning, stacklevel=2)
    return result
