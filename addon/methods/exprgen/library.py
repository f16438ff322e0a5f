"""Per-character pose library and character landmarks for the ExprGen retarget method (no bpy).

ExprGen learns human expression → character controls from what the controls *do* geometrically.
The Blender layer (``operators/character_analysis.py``) evaluates the character at the poses
``sample_poses`` picks and stores, per pose, the control values, the positions of 20 named facial
landmark vertices and of the face-region vertices, in a ``PoseLibrary`` cached as an ``.npz`` keyed
by ``character_hash`` (rest mesh + topology size + controls and their ranges): any rig change
invalidates the cache.

Sides: "left" is the character's own left, +X in Blender's front view (the face looks toward -Y).
MediaPipe's 478-point canonical face model (``models/face_geometry.npz``) uses the same
convention: the subject's left has +x (e.g. left eye outer corner 263 at x = +4.45, right 33 at
-4.45; y up, z toward the viewer), i.e. the subject's left is the *image right* of a frontal photo.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from ...errors import InputError, OutputError, read_json
from ...retarget.character import rest_value
from .features import LANDMARKS, MEDIAPIPE_INDEX  # noqa: F401

# The 20 named points and the MediaPipe landmark each one is found from: one definition (features.py),
# shared by the human side and the automatic character landmarks.
LANDMARK_NAMES: tuple[str, ...] = LANDMARKS

LANDMARKS_FORMAT = "mimic-character-landmarks"
LANDMARKS_VERSION = 1
LIBRARY_FORMAT = "mimic-pose-library"
LIBRARY_VERSION = 1
SINGLE_STRENGTHS = (0.25, 0.5, 0.75, 1.0)


# ----------------------------------------------------------------------------------------------
# pose sampling

def _range(control) -> tuple[float, float]:
    lo, hi = float(control.minimum), float(control.maximum)
    return (lo, hi) if lo <= hi else (hi, lo)


def neutral_values(controls: Sequence, rest: Sequence[float] | None = None) -> np.ndarray:
    """(C,) neutral control values: ``rest`` (default each control's rest value: 0, a bone's scale 1)
    clipped into each control's range."""
    base = np.array([rest_value(c) for c in controls], np.float64) if rest is None else np.asarray(rest, np.float64)
    lo = np.array([_range(c)[0] for c in controls])
    hi = np.array([_range(c)[1] for c in controls])
    return np.clip(base, lo, hi).astype(np.float32)


def sample_poses(controls: Sequence, n_random: int = 64, seed: int = 0,
                 pairs: Sequence[tuple[int, int]] | None = None,
                 rest: Sequence[float] | None = None,
                 strengths: Sequence[float] = SINGLE_STRENGTHS) -> np.ndarray:
    """Control values (P, C) float32 within each control's [minimum, maximum], in this order:

    1. the neutral pose (``rest`` or each control's rest value, ``neutral_values``);
    2. each control alone at ``strengths`` of its range toward the maximum, and toward the
       minimum too when the range extends below the neutral value (e.g. [-1, 1]);
    3. each symmetric pair (indices into ``controls``; e.g. ``smile_L``/``smile_R``) both at the
       same strengths;
    4. ``n_random`` sparse mixtures: 2-4 controls (never more than C) at uniform random strengths
       (toward either end of the range), the rest neutral.

    Deterministic for a given ``seed``.
    """
    n = len(controls)
    lo = np.array([_range(c)[0] for c in controls], np.float64)
    hi = np.array([_range(c)[1] for c in controls], np.float64)
    neutral = neutral_values(controls, rest).astype(np.float64)
    rows = [neutral.copy()]

    def toward(i: int, s: float, up: bool) -> float:
        end = hi[i] if up else lo[i]
        return neutral[i] + s * (end - neutral[i])

    for i in range(n):
        for up in (True, False):
            end = hi[i] if up else lo[i]
            if abs(end - neutral[i]) < 1e-6:
                continue
            for s in strengths:
                r = neutral.copy()
                r[i] = toward(i, s, up)
                rows.append(r)
    for a, b in (pairs or ()):
        if not (0 <= a < n and 0 <= b < n) or a == b:
            raise InputError(f"symmetric pair ({a}, {b}) is not two different controls of {n}")
        for s in strengths:
            r = neutral.copy()
            r[a], r[b] = toward(a, s, True), toward(b, s, True)
            rows.append(r)
    rng = np.random.default_rng(seed)
    if n > 0:
        for _ in range(int(n_random)):
            k = int(rng.integers(2, 5)) if n >= 2 else 1
            k = min(k, n)
            active = rng.choice(n, size=k, replace=False)
            r = neutral.copy()
            for i in active:
                up = bool(rng.random() < 0.5) if lo[i] + 1e-6 < neutral[i] < hi[i] - 1e-6 else hi[i] - neutral[i] > 1e-6
                r[i] = toward(int(i), float(rng.uniform(0.2, 1.0)), up)
            rows.append(r)
    out = np.array(rows, np.float32).reshape(-1, n)
    return np.clip(out, lo.astype(np.float32), hi.astype(np.float32))


def single_control_rows(values: np.ndarray) -> dict[int, list[int]]:
    """{control index: pose indices} of the poses that differ from pose 0 in exactly that control."""
    diff = np.abs(values - values[:1]) > 1e-7
    out: dict[int, list[int]] = {}
    for p in np.nonzero(diff.sum(axis=1) == 1)[0]:
        out.setdefault(int(np.argmax(diff[p])), []).append(int(p))
    return out


# ----------------------------------------------------------------------------------------------
# hashing and the library file

def character_hash(rest_positions: np.ndarray, face_count: int, controls: Sequence,
                   extra: str = "") -> str:
    """sha256 (hex) of the mesh's rest vertex positions (rounded to 0.01 mm), its topology size
    (vertex and face counts) and the controls (keys and ranges): any rig change gives a new hash."""
    p = np.round(np.asarray(rest_positions, np.float64).reshape(-1, 3), 5)
    p = p + 0.0   # -0.0 → 0.0
    h = hashlib.sha256()
    h.update(f"{LIBRARY_FORMAT}/{LIBRARY_VERSION};{len(p)};{int(face_count)};".encode())
    h.update(p.astype("<f8").tobytes())
    for c in controls:
        h.update(f"{c.key}|{c.kind}|{float(c.minimum):.6g}|{float(c.maximum):.6g};".encode())
    h.update(extra.encode())
    return h.hexdigest()


def cache_path(cache_dir: str | Path, object_name: str, hash: str) -> Path:
    """``<cache_dir>/<safe object name>-<first 16 hex of hash>.npz``."""
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in object_name) or "object"
    return Path(cache_dir) / f"{safe}-{hash[:16]}.npz"


def mimic_version() -> str:
    """The extension version from blender_manifest.toml ("" if it cannot be read)."""
    try:
        text = (Path(__file__).resolve().parents[3] / "blender_manifest.toml").read_text()
    except OSError:
        return ""
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("version") and "=" in s:
            return s.split("=", 1)[1].strip().strip('"\'')
    return ""


@dataclass
class PoseLibrary:
    """What the controls of one character do, sampled at P poses."""
    keys: list[str]                       # (C,) Control.key of each column
    values: np.ndarray                    # (P, C) float32 control values
    landmarks: np.ndarray                 # (P, 20, 3) float32 landmark vertex positions (NaN rows: no vertex)
    region: np.ndarray                    # (P, V, 3) float16 face-region vertex positions
    region_ids: np.ndarray                # (V,) int32 mesh vertex index of each region column
    neutral: np.ndarray                   # (V, 3) float32 face-region positions at the neutral pose
    landmark_ids: np.ndarray              # (20,) int32 vertex index per LANDMARK_NAMES entry (-1: none)
    landmark_confidence: np.ndarray       # (20,) float32 in [0, 1]
    thumbnails: np.ndarray | None = None  # (P', H, W, 3) uint8 renders
    thumbnail_poses: np.ndarray | None = None   # (P',) int32 pose index of each thumbnail
    metadata: dict = field(default_factory=dict)   # character_hash, mimic_version, created, object, ...

    @property
    def pose_count(self) -> int:
        return int(self.values.shape[0])

    @property
    def character_hash(self) -> str:
        return str(self.metadata.get("character_hash", ""))

    def save(self, path: str | Path) -> Path:
        """Write an .npz atomically (a temp file in the same folder, then ``os.replace``)."""
        path = Path(path)
        meta = {"format": LIBRARY_FORMAT, "version": LIBRARY_VERSION, **self.metadata}
        arrays = {
            "keys": np.array(self.keys, dtype=str),
            "values": np.asarray(self.values, np.float32),
            "landmarks": np.asarray(self.landmarks, np.float32),
            "region": np.asarray(self.region, np.float16),
            "region_ids": np.asarray(self.region_ids, np.int32),
            "neutral": np.asarray(self.neutral, np.float32),
            "landmark_ids": np.asarray(self.landmark_ids, np.int32),
            "landmark_confidence": np.asarray(self.landmark_confidence, np.float32),
            "metadata": np.array(json.dumps(meta)),
        }
        if self.thumbnails is not None:
            arrays["thumbnails"] = np.asarray(self.thumbnails, np.uint8)
            arrays["thumbnail_poses"] = np.asarray(self.thumbnail_poses, np.int32)
        write_npz(path, arrays, "the pose library")
        return path

    @classmethod
    def load(cls, path: str | Path) -> "PoseLibrary":
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["metadata"]))
                if meta.get("format") != LIBRARY_FORMAT:
                    raise InputError(f"{path} is not a Mimic pose library")
                thumbs = z["thumbnails"] if "thumbnails" in z.files else None
                return cls(keys=[str(k) for k in z["keys"]], values=z["values"], landmarks=z["landmarks"],
                           region=z["region"], region_ids=z["region_ids"], neutral=z["neutral"],
                           landmark_ids=z["landmark_ids"], landmark_confidence=z["landmark_confidence"],
                           thumbnails=thumbs,
                           thumbnail_poses=z["thumbnail_poses"] if thumbs is not None else None,
                           metadata={k: v for k, v in meta.items() if k not in ("format", "version")})
        except FileNotFoundError:
            raise InputError(f"pose library not found: {path}") from None
        except (OSError, ValueError, KeyError, json.JSONDecodeError) as exc:
            raise InputError(f"{path} is not a readable pose library ({exc})") from None


def new_metadata(hash: str, **extra) -> dict:
    return {"character_hash": hash, "mimic_version": mimic_version(),
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **extra}


# ----------------------------------------------------------------------------------------------
# character landmark files

def validate_landmarks(vertices: dict, vertex_count: int, where: str = "landmarks") -> dict[str, int]:
    """Check {name: vertex index}: known names, integer indices in [0, vertex_count)."""
    if not isinstance(vertices, dict):
        raise InputError(f"{where}: 'vertices' must be an object {{name: vertex index}}")
    out: dict[str, int] = {}
    for name, index in vertices.items():
        if name not in MEDIAPIPE_INDEX:
            raise InputError(f"{where}: unknown landmark name '{name}' (known: {', '.join(LANDMARK_NAMES)})")
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
            raise InputError(f"{where}: landmark '{name}' must be an integer vertex index, not {index!r}")
        if not 0 <= int(index) < int(vertex_count):
            raise InputError(f"{where}: landmark '{name}' vertex {index} is out of range "
                             f"(the mesh has {vertex_count} vertices)")
        out[name] = int(index)
    return out


def load_landmarks(path: str | Path, vertex_count: int) -> dict[str, int]:
    """Read a character landmark file ``{"format": "mimic-character-landmarks", "version": 1,
    "vertices": {NAME: VERTEX_INDEX, ...}}`` (any subset of ``LANDMARK_NAMES``)."""
    data = read_json(path, "character landmark file")
    if not isinstance(data, dict) or data.get("format") != LANDMARKS_FORMAT:
        raise InputError(f"{path} is not a character landmark file (expected \"format\": \"{LANDMARKS_FORMAT}\")")
    if data.get("version") != LANDMARKS_VERSION:
        raise InputError(f"{path}: unsupported landmark file version {data.get('version')!r} "
                         f"(this Mimic reads version {LANDMARKS_VERSION})")
    return validate_landmarks(data.get("vertices"), vertex_count, str(path))


def check_writable(path: str | Path, what: str) -> None:
    """``OutputError`` (worded as ``write_npz``'s) when ``path``'s folder cannot take a new file: checked
    before a long build, so a read-only or misnamed cache folder fails at once, not after the work."""
    folder = Path(path).parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".mimic-probe.", dir=folder)
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise OutputError(f"cannot write {what} to {folder} ({exc})") from None


def write_npz(path: str | Path, arrays: dict, what: str, compressed: bool = False) -> Path:
    """Write ``arrays`` to an .npz atomically: a temp file in the same folder, then ``os.replace`` (a
    killed run never leaves a truncated file). ``what`` names it in the ``OutputError``."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.stem + ".", suffix=".tmp.npz", dir=path.parent)
    except OSError as exc:
        raise OutputError(f"cannot write {what} to {path.parent} ({exc})") from None
    try:
        with os.fdopen(fd, "wb") as f:
            (np.savez_compressed if compressed else np.savez)(f, **arrays)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def save_landmarks(path: str | Path, vertices: dict[str, int], vertex_count: int | None = None) -> Path:
    """Write a character landmark file (names in ``LANDMARK_NAMES`` order), atomically."""
    path = Path(path)
    if vertex_count is not None:
        vertices = validate_landmarks(vertices, vertex_count, str(path))
    ordered = {n: int(vertices[n]) for n in LANDMARK_NAMES if n in vertices}
    text = json.dumps({"format": LANDMARKS_FORMAT, "version": LANDMARKS_VERSION, "vertices": ordered}, indent=1)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(text + "\n")
        os.replace(tmp, path)
    except OSError as exc:
        raise OutputError(f"cannot write the landmark file {path} ({exc})") from None
    return path


def landmark_array(vertices: dict[str, int]) -> np.ndarray:
    """(20,) int32 vertex index per ``LANDMARK_NAMES`` entry, -1 where not given."""
    return np.array([vertices.get(n, -1) for n in LANDMARK_NAMES], np.int32)


LIP_STILL = 0.3             # moving_lower_lip: an automatic point moving under this share of the best is replaced
BROW_ON_LID, BROW_STILL = 0.5, 0.15


def moving_lower_lip(ids: np.ndarray, region_ids: np.ndarray, positions: np.ndarray, values: np.ndarray,
                     still: float = LIP_STILL) -> tuple[np.ndarray, str | None]:
    """Check the automatic ``lip_lower`` by what the controls do: among the front vertices below the nose
    and near the face's mid-line (within 15 % of the mouth's width), the one that some single control
    moves down the most is the lower lip / jaw. When the automatic point moves less than ``still`` of
    that (the landmark model put the mouth on a muzzle above the real mouth line), it is replaced.
    ``positions``: (P, R, 3) region vertices per pose (Blender axes, Z up, front -Y); returns the ids
    and a note (None when unchanged)."""
    L = {n: i for i, n in enumerate(LANDMARK_NAMES)}
    need = ("lip_lower", "mouth_corner_left", "mouth_corner_right", "nose_tip")
    col = {int(v): k for k, v in enumerate(region_ids)}
    if any(int(ids[L[n]]) not in col for n in need):
        return ids, None
    singles = sorted({r for rows in single_control_rows(values).values() for r in rows})
    if not singles:
        return ids, None
    p0 = np.asarray(positions[0], np.float64)
    down = np.max(p0[None, :, 2] - np.asarray(positions[singles], np.float64)[:, :, 2], axis=0)
    cl, cr, nose = (p0[col[int(ids[L[n]])]] for n in ("mouth_corner_left", "mouth_corner_right", "nose_tip"))
    width = abs(cl[0] - cr[0])
    window = (np.abs(p0[:, 0] - 0.5 * (cl[0] + cr[0])) < 0.15 * width) & (p0[:, 2] < nose[2]) \
        & (p0[:, 2] > nose[2] - 3.0 * width)
    if window.sum() < 2:
        return ids, None
    window &= p0[:, 1] <= np.percentile(p0[window, 1], 40)        # the front of that strip
    best = int(np.flatnonzero(window)[np.argmax(down[window])])
    current = col[int(ids[L["lip_lower"]])]
    if down[best] <= 0 or down[current] >= still * down[best]:
        return ids, None
    out = ids.copy()
    out[L["lip_lower"]] = int(region_ids[best])
    return out, (f"lip_lower: the automatic point (vertex {int(ids[L['lip_lower']])}) hardly moves with any control "
                 f"({down[current]:.4f}); took vertex {int(region_ids[best])}, which a control moves down "
                 f"{down[best]:.4f}")


# what the automatic landmarks are checked with: part of a pose library's cache key (other checks: a new key)
AUTO_CHECKS = f"lower lip still {LIP_STILL}; brows on lid {BROW_ON_LID}, still {BROW_STILL}"


def check_brows(ids: np.ndarray, region_ids: np.ndarray, positions: np.ndarray, values: np.ndarray,
                on_lid: float = BROW_ON_LID, still: float = BROW_STILL) -> tuple[np.ndarray, list[str]]:
    """Check the automatic brow points by what the controls do. Per side, the *blink control* is the
    single control that closes that eye the most (eyelid_upper/lower points). A brow point that this
    control moves more than ``on_lid`` of the upper lid's motion sits on the eyelid, not the brow (the
    landmark model put the brow of a face without brows on its upper lid); one that moves less than
    ``still`` of what the best brow candidate moves hardly moves at all. Either is replaced by the
    vertex that single controls move up / down the most among the front vertices above the eye
    (within the eye's width, up to 1.5 eye widths above the upper lid) that the blink control leaves
    still (under a quarter of the lid's motion), on the inner or outer half of the eye as the point
    is. ``positions``: (P, R, 3) region vertices per pose (Blender axes, Z up, front -Y). Returns the
    ids and one note per replaced point."""
    L = {n: i for i, n in enumerate(LANDMARK_NAMES)}
    col = {int(v): k for k, v in enumerate(region_ids)}
    rows = sorted({r for rs in single_control_rows(values).values() for r in rs})
    out, notes = ids.copy(), []
    if not rows:
        return out, notes
    pos = np.asarray(positions, np.float64)
    p0, singles = pos[0], pos[rows]
    dz = np.abs(singles[:, :, 2] - p0[None, :, 2]).max(0)            # (R,) vertical motion, any control
    for side in ("left", "right"):
        need = [f"eyelid_upper_{side}", f"eyelid_lower_{side}", f"eye_outer_{side}", f"eye_inner_{side}"]
        if any(int(ids[L[n]]) not in col for n in need):
            continue
        up, low, outer, inner = (col[int(ids[L[n]])] for n in need)
        opening0 = np.linalg.norm(p0[up] - p0[low])
        opening = np.linalg.norm(singles[:, up] - singles[:, low], axis=1)
        k = int(np.argmin(opening))
        if opening[k] > 0.7 * opening0:                 # no control closes this eye: nothing to tell by
            continue
        blink = np.linalg.norm(singles[k] - p0, axis=1)   # (R,) each vertex's motion under the blink
        lid = blink[up]
        width = abs(p0[outer, 0] - p0[inner, 0])
        x_in, x_out = p0[inner, 0], p0[outer, 0]
        lo_x, hi_x = min(x_in, x_out) - 0.25 * width, max(x_in, x_out) + 0.25 * width
        top = p0[up, 2]
        window = ((p0[:, 2] > top + 0.1 * width) & (p0[:, 2] < top + 1.5 * width)
                  & (p0[:, 0] > lo_x) & (p0[:, 0] < hi_x) & (blink < 0.25 * lid))
        if window.sum() < 2:
            continue
        window &= p0[:, 1] <= np.percentile(p0[window, 1], 50)        # the front of that band
        if not window.any() or dz[window].max() <= 0:
            continue
        best_any = dz[window].max()
        for end, x_end in (("inner", x_in), ("outer", x_out)):
            name = f"brow_{end}_{side}"
            cur = int(ids[L[name]])
            if cur not in col:
                continue
            c = col[cur]
            # a point on the lid is replaced by a brow that moves at all; a still one by one that moves more
            if blink[c] > on_lid * lid:
                why, floor = (f"sits on the eyelid (the eye's closing control moves it "
                              f"{blink[c] / max(lid, 1e-12):.0%} as much as the lid)"), still * best_any
            elif dz[c] < still * best_any:
                why, floor = f"hardly moves with any control ({dz[c]:.4f})", dz[c]
            else:
                continue
            half = window & (np.abs(p0[:, 0] - x_end) <= np.abs(p0[:, 0] - (x_out if end == "inner" else x_in)))
            if not half.any() or dz[half].max() <= floor:
                continue
            best = int(np.flatnonzero(half)[np.argmax(dz[half])])
            out[L[name]] = int(region_ids[best])
            notes.append(f"{name}: the automatic point (vertex {cur}) {why}; took vertex {int(region_ids[best])}, "
                         f"which a control moves {dz[best]:.4f} up or down and the eye's closing control leaves still")
    return out, notes
