"""Track association: which face box continues which track, and the track ids' bookkeeping.

``FaceTracker`` runs the models (detector, landmark model) and buffers results; this module
decides, from plain face boxes alone (pure numpy: no models, no images), what those boxes mean
for the tracks:

- a *live* track is followed from its previous frame's landmarks: the caller reports the box it
  was found at (it continues, same id) or that it was not found (it is *lost* and goes dormant);
- a detector box whose centre lies inside a box already observed this frame is that face again
  (already tracked); one overlapping an observed box by more than ``duplicate_iou`` is a duplicate;
- any other detector box revives the dormant track of this shot it overlaps most (IoU above
  ``revive_iou``; it keeps its id) or starts a new track with a new id;
- at the end of the frame, two tracks that converged on one face (IoU above ``duplicate_iou``)
  keep the older id and the other ends; a dormant track missing for more than ``max_gap``
  frames ends; a shot cut ends every track.

Per frame: ``start`` → ``follow`` for every live track → (``needs_detection``: then ``covered`` /
``claim`` per detector box, while not ``full``) → ``finish_frame``. ``step`` does all of it for
boxes known up front (scripted tests).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from .detection import box_iou


@dataclass
class TrackState:
    id: int
    box: np.ndarray      # (4,) x0, y0, x1, y1 where the track was last seen
    last_frame: int
    shot: int


@dataclass
class FrameAssociation:
    """What one frame did to the tracks."""
    index: int
    tracks: dict[int, np.ndarray] = field(default_factory=dict)  # id -> box, every track seen this frame (id order)
    detected: set[int] = field(default_factory=set)   # ids whose box this frame came from the detector
    new: list[int] = field(default_factory=list)       # tracks started this frame
    revived: list[int] = field(default_factory=list)   # dormant tracks found again (same id)
    lost: list[int] = field(default_factory=list)      # live tracks not found this frame (now dormant)
    ended: list[int] = field(default_factory=list)     # tracks that ended (cut, gap too long, duplicate)
    cut: bool = False
    matches: list[int | None] = field(default_factory=list)   # ``step`` only: per detector box, its track id
                                                              # (None: dropped, ``max_faces`` reached)


class TrackAssociator:
    """Track ids for one clip; feed frames in order (see the module docstring for the protocol)."""

    def __init__(self, max_gap: int = 15, revive_iou: float = 0.3, duplicate_iou: float = 0.5,
                 max_faces: int = 8):
        self.max_gap = max_gap
        self.revive_iou = revive_iou
        self.duplicate_iou = duplicate_iou
        self.max_faces = max_faces
        self.active: list[TrackState] = []
        self.dormant: list[TrackState] = []
        self.next_id = 0
        self.shot = 0
        self._frame: FrameAssociation | None = None
        self._observed: list[tuple[TrackState, np.ndarray, bool]] = []   # (track, box, from the detector)

    # -- per frame ---------------------------------------------------------------------------------
    def start(self, index: int, cut: bool = False) -> list[int]:
        """Begin frame ``index``: a cut ends every track; dormant tracks missing too long end.

        Returns the ids ended (also in the frame's ``ended``)."""
        frame = self._frame = FrameAssociation(index, cut=cut)
        self._observed = []
        if cut:
            frame.ended.extend(t.id for t in self.active + self.dormant)
            self.active, self.dormant = [], []
            self.shot += 1
        keep = []
        for t in self.dormant:
            if index - t.last_frame > self.max_gap:
                frame.ended.append(t.id)
            else:
                keep.append(t)
        self.dormant = keep
        return list(frame.ended)

    def live_ids(self) -> list[int]:
        """Ids of the live tracks, in the order they should be followed."""
        return [t.id for t in self.active]

    def follow(self, track_id: int, box: np.ndarray | None) -> None:
        """Report live track ``track_id`` found at ``box`` from its previous landmarks, or lost (None)."""
        t = self._active(track_id)
        if box is None:
            self.active.remove(t)
            self.dormant.append(t)
            self._frame.lost.append(track_id)
        else:
            self._observed.append((t, np.asarray(box, np.float64), False))

    def needs_detection(self, scheduled: bool = False, dormant: bool = False) -> bool:
        """Whether the detector must run now: a track was lost, none is live, or a scheduled run; with
        ``dormant``, also while a track of this shot is dormant (to find it again soon)."""
        return bool(self._frame.lost) or not self.active or scheduled or (dormant and bool(self.dormant))

    def revivable(self, box: np.ndarray) -> int | None:
        """The id of the dormant track of this shot that a face at ``box`` would revive (see ``claim``)."""
        box = np.asarray(box, np.float64)
        best, best_iou = None, self.revive_iou
        for t in self.dormant:
            iou = box_iou(box, t.box)
            if t.shot == self.shot and iou > best_iou:
                best, best_iou = t, iou
        return None if best is None else best.id

    def full(self) -> bool:
        """``max_faces`` faces are observed this frame (further detector boxes are ignored)."""
        return len(self._observed) >= self.max_faces

    def covered(self, box: np.ndarray) -> int | None:
        """The id of the face observed this frame whose box contains ``box``'s centre (already tracked).

        Not covered, though, when ``box`` overlaps a dormant track of this shot more than that face: beside a
        tracked face, a detector box for a lost neighbour often has its centre just inside the tracked one's
        box (hamilton's audience shot: a lost profile beside a tracked face, IoU 0.51 vs 0.25)."""
        cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
        for t, b, _ in self._observed:
            if b[0] <= cx <= b[2] and b[1] <= cy <= b[3]:
                lost = self.revivable(box)
                if lost is not None and self._iou_dormant(box, lost) > box_iou(box, b):
                    return None
                return t.id
        return None

    def _iou_dormant(self, box: np.ndarray, track_id: int) -> float:
        return box_iou(np.asarray(box, np.float64), next(t.box for t in self.dormant if t.id == track_id))

    def duplicate(self, box: np.ndarray) -> int | None:
        """The id of the first face observed this frame that ``box`` overlaps by more than ``duplicate_iou``."""
        for t, b, _ in self._observed:
            if box_iou(box, b) > self.duplicate_iou:
                return t.id
        return None

    def claim(self, box: np.ndarray) -> tuple[int, bool] | None:
        """A face found by the detector at ``box``: (its track id, whether it is a new track), or None
        when it duplicates a face observed this frame. Revives a dormant track at the same place."""
        box = np.asarray(box, np.float64)
        if self.duplicate(box) is not None:
            return None
        t = self._revive(box)
        if t is not None:
            self._frame.revived.append(t.id)
            is_new = False
        else:
            t = TrackState(self._new_id(), box, self._frame.index, self.shot)
            self._frame.new.append(t.id)
            is_new = True
        self.active.append(t)
        self._observed.append((t, box, True))
        return t.id, is_new

    def finish_frame(self) -> FrameAssociation:
        """Drop duplicates (two tracks converged on one face: the older id stays, the other ends) and
        record where every remaining track was seen. Returns the frame's association."""
        frame = self._frame
        observed = sorted(self._observed, key=lambda o: o[0].id)
        kept: list[tuple[TrackState, np.ndarray, bool]] = []
        for o in observed:
            if any(box_iou(o[1], k[1]) > self.duplicate_iou for k in kept):
                frame.ended.append(o[0].id)
                continue
            kept.append(o)
        self.active = [o[0] for o in kept]
        for t, box, detected in kept:
            t.box, t.last_frame = box, frame.index
            frame.tracks[t.id] = box
            if detected:
                frame.detected.add(t.id)
        self._frame, self._observed = None, []
        return frame

    def end_all(self) -> list[int]:
        """End every live and dormant track (end of the clip); returns their ids."""
        ids = [t.id for t in self.active + self.dormant]
        self.active, self.dormant = [], []
        return ids

    # -- all at once -------------------------------------------------------------------------------
    def step(self, index: int, followed: Mapping[int, Sequence[float] | None] | None = None,
             detections: Sequence[Sequence[float]] | None = None, cut: bool = False) -> FrameAssociation:
        """One frame from boxes known up front.

        ``followed``: for live tracks, the box each was found at from its previous landmarks, or None
        (lost); live tracks missing from it are lost too, entries for tracks not live (e.g. ended by
        this frame's cut) are ignored. ``detections``: the detector's boxes if it ran this frame
        (``FaceTracker`` runs it only when ``needs_detection`` says so), else None.
        """
        followed = followed or {}
        self.start(index, cut)
        for tid in self.live_ids():
            box = followed.get(tid)
            self.follow(tid, None if box is None else np.asarray(box, np.float64))
        matches: list[int | None] = []
        if detections is not None:
            for box in detections:
                if self.full():
                    matches.extend([None] * (len(detections) - len(matches)))
                    break
                box = np.asarray(box, np.float64)
                tid = self.covered(box)
                if tid is None:
                    tid = self.duplicate(box)
                if tid is None:
                    tid = self.claim(box)[0]
                matches.append(tid)
        frame = self.finish_frame()
        frame.matches = matches
        return frame

    # -- helpers -------------------------------------------------------------------------------------
    def _active(self, track_id: int) -> TrackState:
        for t in self.active:
            if t.id == track_id:
                return t
        raise KeyError(f"track {track_id} is not live")

    def _new_id(self) -> int:
        self.next_id += 1
        return self.next_id - 1

    def _revive(self, box: np.ndarray) -> TrackState | None:
        tid = self.revivable(box)
        if tid is None:
            return None
        best = next(t for t in self.dormant if t.id == tid)
        self.dormant.remove(best)
        return best
