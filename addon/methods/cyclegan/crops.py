"""Aligned human face crops and the human's expression signals for the ``cyclegan`` method (bpy-free).

Domain A of the CycleGAN (issue 10) is the actor's face as an image: per frame a square crop, aligned
by the tracker's 478 landmarks with a similarity (rotation, scale, shift; no shear), so the eyes sit at
fixed places whatever the head's roll, distance and position in the frame. Training and inference cut
the crops with the same function (``align`` / ``crop``), so the network sees at run time what it was
trained on.

``signals`` measures, from the same landmarks, the five expression signals the landmark loss of the
forward cycle compares with the character's (``SIGNALS``: mouth opening, each eyelid's opening, each lip
corner's height), with ``exprgen.features`` (frontalised points, inter-ocular units), relative to the
track's own rest (``features.rest_neutral``). ``ict_spans`` gives each signal's full range on ICT's
average face (the 52 ARKit channels at 1.0), the human unit the character's own range is matched to.
"""
from __future__ import annotations

import numpy as np

from ...errors import InputError
from ..exprgen import features as F

CROP_SIZE = 64
# where the crop puts the face: the eye midpoint at (0.5, EYE_Y) of the crop, the inter-ocular
# distance (outer corners) IOD_FRACTION of its side; the mouth then sits at about 0.78
EYE_Y = 0.36
IOD_FRACTION = 0.42
EYE_OUTER_RIGHT, EYE_OUTER_LEFT = 33, 263           # MediaPipe indices (the subject's right / left)
EYE_INNER_RIGHT, EYE_INNER_LEFT = 133, 362

SIGNALS: tuple[str, ...] = ("mouth_opening", "eyelid_opening_left", "eyelid_opening_right",
                            "lip_corner_height_left", "lip_corner_height_right")
SIGNAL_INDEX = np.array([F.F_INDEX[n] for n in SIGNALS])


def align(landmarks: np.ndarray, size: int = CROP_SIZE) -> np.ndarray:
    """(N, 2, 3) float64 affine matrices (image → crop) of (N, 478, 2+) image-space landmarks; NaN
    rows for frames without landmarks. The subject's right eye lands on the crop's left (as seen)."""
    lm = np.asarray(landmarks, np.float64)
    if lm.ndim == 2:
        lm = lm[None]
    right = 0.5 * (lm[:, EYE_OUTER_RIGHT, :2] + lm[:, EYE_INNER_RIGHT, :2])
    left = 0.5 * (lm[:, EYE_OUTER_LEFT, :2] + lm[:, EYE_INNER_LEFT, :2])
    iod = np.linalg.norm(lm[:, EYE_OUTER_LEFT, :2] - lm[:, EYE_OUTER_RIGHT, :2], axis=1)
    d = left - right
    angle = np.arctan2(d[:, 1], d[:, 0])
    s = IOD_FRACTION * size / np.maximum(iod, 1e-6)
    c, n = np.cos(-angle) * s, np.sin(-angle) * s
    mid = 0.5 * (left + right)
    out = np.empty((len(lm), 2, 3))
    out[:, 0, 0], out[:, 0, 1] = c, -n
    out[:, 1, 0], out[:, 1, 1] = n, c
    out[:, 0, 2] = 0.5 * size - (c * mid[:, 0] - n * mid[:, 1])
    out[:, 1, 2] = EYE_Y * size - (n * mid[:, 0] + c * mid[:, 1])
    out[~np.isfinite(out).all((1, 2))] = np.nan
    return out


def crop(image: np.ndarray, matrix: np.ndarray, size: int = CROP_SIZE) -> np.ndarray:
    """(size, size, 3) uint8 RGB crop of a BGR frame through one ``align`` matrix."""
    import cv2
    out = cv2.warpAffine(image, np.asarray(matrix, np.float64), (size, size), flags=cv2.INTER_AREA
                         if matrix[0, 0] ** 2 + matrix[0, 1] ** 2 < 1 else cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)
    return out[..., ::-1].copy()


def to_network(crops: np.ndarray) -> np.ndarray:
    """(N, S, S, 3) uint8 RGB crops → (N, 3, S, S) float32 in [-1, 1] (the generator's input)."""
    c = np.asarray(crops, np.float32)
    return np.ascontiguousarray((c / 127.5 - 1.0).transpose(0, 3, 1, 2))


def video_crops(path, frames: np.ndarray, landmarks: np.ndarray, size: int = CROP_SIZE,
                fps: float | None = None) -> np.ndarray:
    """(len(frames), size, size, 3) uint8 RGB crops of the clip ``path`` at 0-based decode indices
    ``frames`` (increasing) with their (len(frames), 478, 3) landmarks, decoding the clip once up to
    the last frame needed. Frames without landmarks (NaN) give black crops."""
    from ...io.video import open_source
    frames = np.asarray(frames, np.int64)
    mats = align(landmarks, size)
    out = np.zeros((len(frames), size, size, 3), np.uint8)
    if not len(frames):
        return out
    want = {int(f): i for i, f in enumerate(frames)}
    got = 0
    for frame in open_source(path, fps=fps).frames_at(want):      # grabs the frames in between, no colour
        i = want[frame.index]
        if np.isfinite(mats[i]).all():
            out[i] = crop(frame.image, mats[i], size)
        got += 1
    if got < len(frames):
        raise InputError(f"{path}: {len(frames) - got} of the tracked frames could not be decoded again")
    return out


def track_crops(tracks, track, size: int = CROP_SIZE) -> tuple[np.ndarray, np.ndarray]:
    """(frames (K,), crops (K, size, size, 3)) of one track of ``tracks`` from its source clip."""
    ok = np.isfinite(track.landmarks).all((1, 2))
    frames = np.asarray(track.frames)[ok]
    return frames, video_crops(tracks.source, frames, track.landmarks[ok], size)


def signals(landmarks: np.ndarray) -> np.ndarray:
    """(N, 5) ``SIGNALS`` of (N, 478, 3) image-space landmarks, in inter-ocular distances relative to
    the frames' own rest (``features.rest_neutral``: the lips closed, the eyes at their median); NaN
    rows where a frame has no landmarks."""
    feats = F.geometric_features(F.human_points(landmarks))
    if not np.isfinite(feats).all(1).any():
        raise InputError("no frame with measurable face landmarks")
    return F.relative(feats, F.rest_neutral(feats))[:, SIGNAL_INDEX].astype(np.float32)


def ict_spans() -> tuple[np.ndarray, np.ndarray]:
    """((5,) largest increase, (5,) largest decrease) of each signal over ICT's average face with each
    ARKit channel alone at 1.0: a human's full range, in the units of ``signals``."""
    from ...channels import ARKIT_52
    f = F.coefficient_features(np.eye(len(ARKIT_52)))[:, SIGNAL_INDEX]
    return f.max(0).clip(0, None).astype(np.float32), f.min(0).clip(None, 0).astype(np.float32)

