"""Multi-face tracking as in the seed thesis: each frame's face box comes from the previous frame's landmarks.

The detector runs only when needed: when there is no face, after a shot cut, when a tracked face
is lost (presence drops or its box leaves the frame) and every ``redetect_interval`` frames to
pick up faces entering the shot (those scheduled runs can be computed ahead, off the main thread). Track ids are stable: a face
lost for a few frames and found again at the same place keeps its id; a shot cut ends every
track (that bookkeeping is ``association.TrackAssociator``'s, on plain boxes). Per-frame results go
into compact growable numpy buffers; the landmarks (5.7 KB a frame, 95 % of a track) spill to an
unlinked temporary file once a track is longer than ``_Spill.BLOCK`` frames, so memory stays flat
in clip length (a 30-minute take holds 310 MB of landmarks). The models (detector, landmark
model, coefficient estimator) can be passed in, e.g. scripted fakes in tests.
"""
from __future__ import annotations

import mmap
import tempfile
import threading
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from . import pose as pose_mod
from . import roi as roi_mod
from ..channels import ARKIT_52
from .association import TrackAssociator
from .detection import FULL_RANGE, SHORT_RANGE, Detection, FaceDetector, box_iou, weighted_nms
from .estimators import Estimator, FaceObservation
from .landmarker import FaceLandmarker, LandmarkResult
from ..io.tracks import N_LANDMARKS, Track


@dataclass
class TrackerOptions:
    presence_threshold: float = 0.5
    redetect_interval: int = 15      # frames between detector runs while faces are tracked
    max_faces: int = 8
    min_face_px: float = 24.0        # ignore faces smaller than this (landmark box side)
    max_gap: int = 15                # frames a lost face may be missing and keep its id
    dormant_interval: int = 2        # frames between detector runs while a face of the shot is lost
    follow_threads: int = 2          # landmark-model runs at once when following several faces (1: one by one)
    retry_interval: int = 8          # frames before a detector box that failed every crop gets them all again
    revive_iou: float = 0.3
    duplicate_iou: float = 0.5
    full_range: bool = True          # also run the full-range detector (small / distant faces)
    min_inside: float = 0.6          # fraction of a face box that must stay inside the frame
    min_track_frames: int = 5        # shorter tracks are left out (``stats.dropped``) unless they fill their shot
    max_scale_step: float = 0.12     # a tracked face's size may change by this fraction a frame (more: a
                                     # collapsed fit, e.g. a profile's landmarks shrinking onto an ear)


class _Spill:
    """Append-only rows (the landmarks): up to ``BLOCK`` rows in memory, then each full block is
    written to an unlinked temporary file. ``freeze`` returns the rows as one read-only array: in
    memory for a short track, else mapped from the file (pages are read when used and can be
    dropped again: ``io/tracks.save`` streams them out). Should the temporary folder refuse a write
    (a full disk), the rows come back into memory and stay there."""

    BLOCK = 2048            # rows (11.7 MB of landmarks, about a minute of video)

    def __init__(self, shape: tuple, dtype):
        self.shape, self.dtype = tuple(shape), np.dtype(dtype)
        self.buf = np.empty((64, *self.shape), self.dtype)
        self.k = 0          # rows in ``buf``
        self.written = 0    # rows in the file
        self.file = None    # the temporary file once a block is written; False: in memory for good

    def append(self, value) -> None:
        if self.k == len(self.buf) and not (self.k >= self.BLOCK and self._flush()):
            self.buf = np.concatenate([self.buf, np.empty_like(self.buf)])
        self.buf[self.k] = value
        self.k += 1

    def _flush(self) -> bool:
        """Move ``buf``'s rows to the file; False when rows stay in memory."""
        if self.file is False:
            return False
        try:
            if self.file is None:
                self.file = tempfile.TemporaryFile(prefix="mimic-track-")
            self.file.write(memoryview(np.ascontiguousarray(self.buf[:self.k])).cast("B"))
        except OSError:
            self._unspill()
            return False
        self.written += self.k
        self.k = 0
        return True

    def _unspill(self) -> None:
        if self.file and self.written:
            back = np.empty((self.written, *self.shape), self.dtype)
            self.file.seek(0)
            self.file.readinto(memoryview(back).cast("B"))
            self.buf = np.concatenate([back, self.buf[:self.k]])
            self.k, self.written = len(self.buf), 0
        if self.file:
            self.file.close()
        self.file = False

    def freeze(self) -> np.ndarray:
        if not self.written or (self.k and not self._flush()):
            out = self.buf[:self.k].copy()
            out.flags.writeable = False
            return out
        self.file.flush()
        mm = mmap.mmap(self.file.fileno(), 0, access=mmap.ACCESS_READ)   # keeps its own handle
        self.file.close()
        self.file, self.buf = False, self.buf[:0]
        return np.frombuffer(mm, self.dtype).reshape(self.written, *self.shape)


class _Buffer:
    """Column store that grows by doubling; rows are appended one frame at a time. The landmarks
    column is a ``_Spill`` (to a temporary file beyond ``_Spill.BLOCK`` rows)."""

    SHAPES = {"frames": ((), np.int32), "box": ((4,), np.float32), "presence": ((), np.float32),
              "detected": ((), bool), "landmarks": ((N_LANDMARKS, 3), np.float32),
              "rotation": ((3,), np.float32), "translation": ((3,), np.float32),
              "gaze": ((2, 2), np.float32), "coefficients": ((len(ARKIT_52),), np.float32)}
    SPILLED = ("landmarks",)

    def __init__(self, capacity: int = 64):
        self.n = 0
        self.cols = {k: np.empty((capacity, *s), d) for k, (s, d) in self.SHAPES.items() if k not in self.SPILLED}
        self.spills = {k: _Spill(*self.SHAPES[k]) for k in self.SPILLED}

    def append(self, **row) -> None:
        """Add a row; columns not given are NaN until ``set`` fills them (a spilled column: NaN for good)."""
        if self.n == len(self.cols["frames"]):
            self.cols = {k: np.concatenate([v, np.empty_like(v)]) for k, v in self.cols.items()}
        for k, col in self.cols.items():
            if k in row:
                col[self.n] = row[k]
            elif col.dtype.kind == "f":
                col[self.n] = np.nan
        for k, spill in self.spills.items():
            spill.append(row[k] if k in row else np.nan)
        self.n += 1

    def set(self, row: int, **values) -> None:
        for k, v in values.items():
            self.cols[k][row] = v

    def freeze(self, track_id: int) -> Track:
        cols = {k: v[:self.n].copy() for k, v in self.cols.items()}
        cols.update({k: spill.freeze() for k, spill in self.spills.items()})
        return Track(track_id, **cols)


@dataclass
class _Live:
    id: int
    buffer: _Buffer
    landmarks: np.ndarray          # last landmarks (image px)
    # the crop that last worked, relative to the crop from the previous landmarks: ``roi.relation``
    adjust: tuple[float, float, float, float] = (0.0, 1.0, 0.0, 0.0)
    roi: roi_mod.Roi | None = None  # that crop itself (tried as it is when the adjusted one fails)


@dataclass
class TrackerStats:
    detector_frames: int = 0
    landmark_runs: int = 0                                   # landmark model runs (a face a frame, plus retries)
    dropped: list = field(default_factory=list)              # (track id, frames) of fragments left out
    seconds: dict = field(default_factory=lambda: {"detect": 0.0, "landmarks": 0.0, "estimate": 0.0,
                                                   "pose": 0.0})


class FaceTracker:
    """Feed frames in order with ``update``; collect finished tracks with ``finish``.

    ``estimator``: the coefficient estimator (default: ``estimators.create()``). ``detector``: a
    callable image -> list[Detection] (default: the short-range BlazeFace model, plus the
    full-range one when ``options.full_range``, merged). ``landmarker``: a callable
    (image, Roi) -> LandmarkResult (default: the 478-point landmark model).
    """

    MAX_PENDING = 8   # faces awaiting pose/coefficients before the main thread waits for the worker

    def __init__(self, estimator: Estimator | None = None, options: TrackerOptions | None = None, *,
                 detector: Callable[[np.ndarray], list[Detection]] | None = None,
                 landmarker: Callable[[np.ndarray, roi_mod.Roi], LandmarkResult] | None = None):
        self.opt = options or TrackerOptions()
        if estimator is None:
            from . import estimators  # noqa: PLC0415
            estimator = estimators.create()
        self.estimator = estimator
        self.landmarker = landmarker if landmarker is not None else FaceLandmarker()
        if detector is not None:
            self.detectors = [detector]
        else:
            self.detectors = [FaceDetector(SHORT_RANGE)]
            if self.opt.full_range:
                self.detectors.append(FaceDetector(FULL_RANGE))
        self.assoc = TrackAssociator(max_gap=self.opt.max_gap, revive_iou=self.opt.revive_iou,
                                     duplicate_iou=self.opt.duplicate_iou, max_faces=self.opt.max_faces)
        self.live: dict[int, _Live] = {}   # live and dormant tracks' buffers, by id
        self.finished: list[Track] = []
        self.stats = TrackerStats()
        # head pose and coefficients need nothing from later frames: a worker thread computes them
        # while the main thread runs the next frame's landmarks (bounded queue, results kept in order)
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mimic-estimate")
        self._follow_pool = (ThreadPoolExecutor(max_workers=self.opt.follow_threads - 1,
                                                thread_name_prefix="mimic-follow")
                             if self.opt.follow_threads > 1 else None)
        self._stats_lock = threading.Lock()
        self._pending: deque = deque()
        # told each face once its head pose is known, and each track's end (main thread): an object with
        # ``face(track_id, frame, box, presence, rotation, image, landmarks)`` and ``end(track_id)``, e.g. the
        # identity chips of ``casting.Collector``; None: nobody
        self.observer = None
        self._shot_starts: list[int] = []   # first frame of each shot seen
        self._failed: list = []             # (detector box, frame) whose every crop failed (this shot)
        self._last_frame = -1

    @property
    def next_id(self) -> int:
        return self.assoc.next_id

    @property
    def shot(self) -> int:
        return self.assoc.shot

    # -- helpers -------------------------------------------------------------------------------
    def _end(self, track_id: int) -> None:
        live = self.live.pop(track_id)
        self._collect(block=True)
        if self.observer is not None:
            self.observer.end(track_id)
        if live.buffer.n:
            self.finished.append(live.buffer.freeze(live.id))

    def _failed_recently(self, box: np.ndarray, index: int) -> bool:
        """Whether a detector box overlapping ``box`` (IoU > 0.5) failed every crop within ``retry_interval``
        frames of this shot (older failures are forgotten)."""
        self._failed = [(b, f) for b, f in self._failed if index - f < self.opt.retry_interval]
        return any(box_iou(box, b) > 0.5 for b, _ in self._failed)

    def fragment(self, track: Track) -> bool:
        """Whether ``track`` is shorter than ``min_track_frames`` and does not fill its whole shot (a face
        confirmed on a frame or two: a hand, a profile the landmark model takes only now and then)."""
        n = len(track.frames)
        if n >= self.opt.min_track_frames or n == 0:
            return False
        first, last = int(track.frames[0]), int(track.frames[-1])
        start = max((c for c in self._shot_starts if c <= first), default=0)
        end = min((c for c in self._shot_starts if c > first), default=self._last_frame + 1) - 1
        return not (first == start and last == end)

    def detect(self, image: np.ndarray) -> list[Detection]:
        """Faces found by every detector, merged (thread-safe: the pipeline calls it ahead of time)."""
        found: list[Detection] = []
        for det in self.detectors:
            found.extend(det(image))
        if len(found) > 1 and len(self.detectors) > 1:
            boxes = np.array([d.box for d in found])
            kps = np.array([d.keypoints for d in found])
            scores = np.array([d.score for d in found])
            found = weighted_nms(boxes, kps, scores, 0.3)
        return found

    def scheduled(self, index: int, cut: bool) -> bool:
        """Whether frame ``index`` gets a detector run whatever the tracking state (periodic, or a cut)."""
        return cut or index % self.opt.redetect_interval == 0

    def _detect(self, image: np.ndarray, ready: list[Detection] | None) -> list[Detection]:
        self.stats.detector_frames += 1
        if ready is not None:
            return ready
        t0 = time.perf_counter()
        found = self.detect(image)
        self.stats.seconds["detect"] += time.perf_counter() - t0
        return found

    def _follow_fit(self, image: np.ndarray, tid: int):
        """(crop from the previous landmarks, ``_fit`` result) of live track ``tid`` (reads its state only)."""
        live = self.live[tid]
        base, box = roi_mod.from_landmarks(live.landmarks), roi_mod.landmark_box(live.landmarks)
        # a near-profile face is often confirmed only in the crop that worked last frame or in an
        # upright one: its landmarks' own crop drifts off it
        return base, self._fit(image, base, first=[roi_mod.adjusted(base, *live.adjust), live.roi],
                               extra=roi_mod.upright(box), size=roi_mod.box_side(box))

    def _landmarks(self, image, roi):
        t0 = time.perf_counter()
        res = self.landmarker(image, roi)
        with self._stats_lock:
            self.stats.seconds["landmarks"] += time.perf_counter() - t0
            self.stats.landmark_runs += 1
        return res

    def _fit(self, image: np.ndarray, roi: roi_mod.Roi, search: bool = True, first: list[roi_mod.Roi] = (),
             extra: list[roi_mod.Roi] = (), size: float | None = None):
        """Landmarks in ``roi`` (or, if the face is not confirmed there, in the first nearby crop that works).

        ``first`` is tried before ``roi`` (the crops that worked on the previous frame), ``extra``
        after the nearby crops (e.g. ``roi.upright`` crops of a detector box). ``size``: the face's size on
        the previous frame (landmark box side); a fit more than ``max_scale_step`` off it is not the face.
        Returns (LandmarkResult, Roi) or None when no crop confirms a usable face.
        """
        h, w = image.shape[:2]
        candidates = [c for c in first if c is not None and c != roi]
        candidates += [roi] + (roi_mod.variants(roi) if search else []) + list(extra)
        for candidate in candidates:
            res = self._landmarks(image, candidate)
            if res.presence >= self.opt.presence_threshold and self._usable(res.landmarks, w, h, size):
                return res, candidate
        return None

    def _usable(self, landmarks: np.ndarray, width: int, height: int, size: float | None = None) -> bool:
        box = roi_mod.landmark_box(landmarks)
        side = roi_mod.box_side(box)
        if size is not None and abs(side / size - 1.0) > self.opt.max_scale_step:
            return False
        return side >= self.opt.min_face_px and roi_mod.inside_fraction(box, width, height) >= self.opt.min_inside

    # -- main step -------------------------------------------------------------------------------
    def update(self, index: int, image: np.ndarray, cut: bool = False,
               detections: list[Detection] | None = None) -> None:
        """Process frame ``index``. ``cut``: it starts a new shot. ``detections``: the detector's result
        for this frame if it was computed ahead of time (see ``scheduled``)."""
        h, w = image.shape[:2]
        assoc = self.assoc
        if cut or not self._shot_starts:
            self._shot_starts.append(index)
            self._failed = []
        self._last_frame = index
        for tid in assoc.start(index, cut):   # a cut ends every track; dormant ones missing too long end
            self._end(tid)

        # 1. follow tracked faces from their previous landmarks
        # per track id: (landmarks, presence, crop)
        seen: dict[int, tuple[np.ndarray, float, roi_mod.Roi]] = {}
        ids = assoc.live_ids()
        # the faces are independent here: with several, the landmark model runs on two of them at once
        # (onnxruntime releases the GIL), the association below stays in order on this thread
        if len(ids) > 1 and self._follow_pool is not None:
            n = min(self.opt.follow_threads, len(ids))        # ids[k::n]: this thread takes k = 0

            def share(k):
                return {tid: self._follow_fit(image, tid) for tid in ids[k::n]}
            jobs = [self._follow_pool.submit(share, k) for k in range(1, n)]
            done = share(0)
            for j in jobs:
                done.update(j.result())
            fits = [done[tid] for tid in ids]
        else:
            fits = [self._follow_fit(image, tid) for tid in ids]
        for tid, (base, fit) in zip(ids, fits):
            live = self.live[tid]
            if fit is not None:
                live.adjust, live.roi = roi_mod.relation(base, fit[1]), fit[1]
                lms = fit[0].landmarks
                seen[tid] = (lms, fit[0].presence, fit[1])
                assoc.follow(tid, roi_mod.landmark_box(lms))
            else:
                assoc.follow(tid, None)   # lost: dormant until found again or expired

        # 2. detect when needed; while a face of this shot is lost, every ``dormant_interval`` frames too,
        # then trying only the boxes that would find a lost face again (the others wait for a scheduled run)
        scheduled = self.scheduled(index, cut)
        revive_only = not assoc.needs_detection(scheduled) and index % self.opt.dormant_interval == 0
        if assoc.needs_detection(scheduled, dormant=revive_only):
            for det in self._detect(image, detections if scheduled else None):
                if assoc.full():
                    break
                if assoc.covered(det.box) is not None:
                    continue  # already tracked
                lost = assoc.revivable(det.box)
                if revive_only and lost is None:
                    continue
                # a lost face is tried first in the crop that last confirmed it; any other box whose every crop
                # failed a few frames ago (a hand, the back of a head, a profile past the landmark model) gets
                # two crops, not thirteen, until ``retry_interval`` frames have passed
                recent = lost is None and self._failed_recently(det.box, index)
                upright = roi_mod.upright(det.box)
                fit = self._fit(image, roi_mod.from_detection(det.box, det.keypoints), search=not recent,
                                extra=upright[:1] if recent else upright,
                                first=[self.live[lost].roi] if lost is not None else ())
                if fit is None:
                    if not recent:
                        self._failed.append((np.asarray(det.box, np.float64), index))
                    continue
                # a second pass from the first landmarks gives the crop tracked frames will see
                second = self._fit(image, roi_mod.from_landmarks(fit[0].landmarks), search=False)
                res, roi = second if second is not None else fit
                claim = assoc.claim(roi_mod.landmark_box(res.landmarks))
                if claim is None:
                    continue  # duplicate of a face seen this frame
                tid, is_new = claim
                adjust = roi_mod.relation(roi_mod.from_landmarks(res.landmarks), roi)
                if is_new:
                    self.live[tid] = _Live(tid, _Buffer(), res.landmarks, adjust, roi)
                else:
                    self.live[tid].adjust, self.live[tid].roi = adjust, roi
                seen[tid] = (res.landmarks, res.presence, roi)

        # 3. drop duplicates (two tracks converged on one face: the older id stays)
        frame = assoc.finish_frame()
        for tid in frame.ended:
            if tid in self.live:   # (those ended at the start of the frame are gone already)
                self._end(tid)

        # 4. per-face results: the row now, head pose and coefficients from the worker thread
        for tid, box in frame.tracks.items():
            live = self.live[tid]
            lms, presence, roi = seen[tid]
            live.buffer.append(frames=index, box=box, presence=presence, detected=tid in frame.detected,
                               landmarks=lms)
            face = FaceObservation(image, lms, roi)
            job = self._worker.submit(self._analyse, face, w, h)
            self._pending.append((live.buffer, live.buffer.n - 1, job, tid, face))
            live.landmarks = lms
        self._collect(block=len(self._pending) > self.MAX_PENDING)

    def _analyse(self, face: FaceObservation, w: int, h: int):
        """Head pose and coefficients of one face (runs in the worker thread; no tracker state touched)."""
        t0 = time.perf_counter()
        hp = pose_mod.head_pose(face.landmarks, w, h)
        t1 = time.perf_counter()
        coeffs = self.estimator.estimate(face)
        return hp, coeffs, t1 - t0, time.perf_counter() - t1

    def _collect(self, block: bool = False) -> None:
        """Write finished worker results into their rows, oldest first (all of them when ``block``)."""
        while self._pending and (block or self._pending[0][2].done()):
            buffer, row, job, tid, face = self._pending.popleft()
            hp, coeffs, t_pose, t_est = job.result()
            buffer.set(row, rotation=hp.rotation, translation=hp.translation, gaze=hp.gaze, coefficients=coeffs)
            if self.observer is not None:
                c = buffer.cols
                self.observer.face(tid, int(c["frames"][row]), c["box"][row], c["presence"][row], c["rotation"][row],
                                   face.image, face.landmarks)
            self.stats.seconds["pose"] += t_pose
            self.stats.seconds["estimate"] += t_est

    def finish(self) -> list[Track]:
        """End every track; returns the tracks by id, fragments left out (see ``fragment``)."""
        for tid in self.assoc.end_all():
            self._end(tid)
        self._worker.shutdown(wait=True)
        if self._follow_pool is not None:
            self._follow_pool.shutdown(wait=True)
        tracks = []
        for t in sorted(self.finished, key=lambda t: t.id):
            if self.fragment(t):
                self.stats.dropped.append((t.id, len(t.frames)))
            else:
                tracks.append(t)
        for t in tracks:
            t.coefficients = self.estimator.refine_track(t.coefficients, t.landmarks)
        return tracks
