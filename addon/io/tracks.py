"""Per-frame face tracks: the in-memory result of tracking and its versioned JSON file format.

A ``Tracks`` object describes one clip (source, fps, decoded vs declared frame count, frame
times, shot cuts, how often the detector ran) and holds one ``Track`` per tracked face. A
track's per-frame data are compact numpy arrays indexed by the frames it covers. The JSON
schema (``SCHEMA``) is documented in docs/tracks-format.md; landmarks, which are large, go to a
binary ``.npz`` side file next to the JSON.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..channels import ARKIT_52
from ..errors import InputError, OutputError, read_json

SCHEMA = "mimic.tracks"
VERSION = 1
N_LANDMARKS = 478


@dataclass
class Track:
    id: int
    frames: np.ndarray        # (K,) int32 decode-order frame indices, increasing
    box: np.ndarray           # (K, 4) float32 x0, y0, x1, y1 (image px) of the face landmarks
    presence: np.ndarray      # (K,) float32 landmark-model face presence
    detected: np.ndarray      # (K,) bool: the ROI came from the detector (else from the previous landmarks)
    landmarks: np.ndarray     # (K, 478, 3) float32 image px
    rotation: np.ndarray      # (K, 3) float32 head yaw, pitch, roll (radians; see pose.py)
    translation: np.ndarray   # (K, 3) float32 head position, cm (approximate depth)
    gaze: np.ndarray          # (K, 2, 2) float32 (right eye, left eye) x (yaw, pitch) radians
    coefficients: np.ndarray  # (K, 52) float32 in ARKIT_52 order, NaN = not produced

    def __len__(self) -> int:
        return len(self.frames)


@dataclass
class Tracks:
    source: str
    kind: str                  # video | images | image | livelink
    fps: float
    width: int
    height: int
    frame_count: int           # frames decoded
    declared_frame_count: int | None
    times: np.ndarray          # (frame_count,) float64 seconds
    cuts: list[int] = field(default_factory=list)   # frames that start a new shot (0 excluded)
    detector_frames: int = 0   # frames on which the face detector ran
    estimator: str = ""
    tracks: list[Track] = field(default_factory=list)
    # time of day (seconds) of frame 0 and its timecode, when the source has one (Live Link CSV)
    start_time: float | None = None
    start_timecode: str = ""

    def track(self, track_id: int) -> Track:
        for t in self.tracks:
            if t.id == track_id:
                return t
        raise InputError(f"no track with id {track_id} (ids: {[t.id for t in self.tracks]})")

    def main_track(self) -> Track | None:
        """The longest track (ties: the lowest id)."""
        return max(self.tracks, key=lambda t: (len(t), -t.id), default=None)

    def dense(self, track: Track | None) -> dict[str, np.ndarray]:
        """Per-frame arrays over the whole clip for one track (NaN / False where the face is absent)."""
        n = self.frame_count
        present = np.zeros(n, bool)
        out = {
            "coefficients": np.full((n, len(ARKIT_52)), np.nan, np.float32),
            "rotation": np.full((n, 3), np.nan, np.float32),
            "translation": np.full((n, 3), np.nan, np.float32),
            "gaze": np.full((n, 2, 2), np.nan, np.float32),
        }
        if track is not None:
            present[track.frames] = True
            for key in out:
                out[key][track.frames] = getattr(track, key)
        out["present"] = present
        return out


def _nan_to_none(a: np.ndarray):
    """Nested lists with NaN → None (JSON null), floats rounded to float32 precision."""
    lst = a.tolist()

    def fix(v):
        if isinstance(v, list):
            return [fix(x) for x in v]
        return None if (isinstance(v, float) and math.isnan(v)) else float(f"{v:.7g}")
    return fix(lst)


def _none_to_nan(v, shape) -> np.ndarray:
    arr = np.array(v, dtype=object).reshape(shape) if len(v) else np.zeros(shape, object)
    return np.where(arr == None, np.nan, arr).astype(np.float32)  # noqa: E711


def save(tracks: Tracks, path: str | Path) -> Path:
    """Write TRACKS.json (+ ``<stem>.landmarks.npz`` when there are tracks). Returns the JSON path."""
    path = Path(path)
    side = path.with_name(path.stem + ".landmarks.npz")
    doc = {
        "schema": SCHEMA, "version": VERSION,
        "source": {"path": tracks.source, "kind": tracks.kind, "fps": tracks.fps,
                   "width": tracks.width, "height": tracks.height,
                   "frame_count": tracks.frame_count, "declared_frame_count": tracks.declared_frame_count},
        "times": [round(float(t), 6) for t in tracks.times],
        "cuts": [int(c) for c in tracks.cuts],
        "detector_frames": int(tracks.detector_frames),
        "estimator": tracks.estimator,
        "channels": list(ARKIT_52),
        "landmarks_file": side.name if tracks.tracks else None,
        "tracks": [{
            "id": t.id,
            "frames": t.frames.tolist(),
            "box": _nan_to_none(t.box),
            "presence": _nan_to_none(t.presence),
            "detected": t.detected.astype(bool).tolist(),
            "rotation": _nan_to_none(t.rotation),
            "translation": _nan_to_none(t.translation),
            "gaze": _nan_to_none(t.gaze),
            "coefficients": _nan_to_none(t.coefficients),
        } for t in tracks.tracks],
    }
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(doc, separators=(",", ":")))
        if tracks.tracks:
            with open(side, "wb") as fh:
                np.savez(fh, **{f"track_{t.id}": t.landmarks.astype(np.float32) for t in tracks.tracks})
        tmp.replace(path)
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
    return path


def load(path: str | Path) -> Tracks:
    path = Path(path)
    doc = read_json(path, "Mimic tracks file")
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        raise InputError(f"{path} is not a Mimic tracks file (no '{SCHEMA}' schema tag)")
    if int(doc.get("version", 0)) > VERSION:
        raise InputError(f"{path} uses tracks format version {doc['version']}; this Mimic reads up to {VERSION}")
    if list(doc.get("channels", ARKIT_52)) != list(ARKIT_52):
        raise InputError(f"{path}: unexpected channel list")
    landmarks = {}
    if doc.get("landmarks_file"):
        side = path.with_name(doc["landmarks_file"])
        if side.exists():
            with np.load(side) as z:
                landmarks = {k: z[k] for k in z.files}
    src = doc["source"]
    out = Tracks(src["path"], src["kind"], float(src["fps"]), int(src["width"]), int(src["height"]),
                 int(src["frame_count"]), src.get("declared_frame_count"),
                 np.asarray(doc["times"], np.float64), list(doc.get("cuts", [])),
                 int(doc.get("detector_frames", 0)), doc.get("estimator", ""))
    for t in doc["tracks"]:
        k = len(t["frames"])
        lm = landmarks.get(f"track_{t['id']}")
        out.tracks.append(Track(
            int(t["id"]), np.asarray(t["frames"], np.int32), _none_to_nan(t["box"], (k, 4)),
            _none_to_nan(t["presence"], (k,)), np.asarray(t["detected"], bool),
            lm if lm is not None else np.full((k, N_LANDMARKS, 3), np.nan, np.float32),
            _none_to_nan(t["rotation"], (k, 3)), _none_to_nan(t["translation"], (k, 3)),
            _none_to_nan(t["gaze"], (k, 2, 2)), _none_to_nan(t["coefficients"], (k, len(ARKIT_52)))))
    return out
