"""Preview images for the UI: one source frame with its tracked landmarks drawn on it (no bpy).

``read_frame`` fetches frame ``index`` of a video, image sequence or image; ``draw_landmarks``
draws a track's landmarks and face box on a copy; ``to_rgba_pixels`` turns the BGR result into
the flat float RGBA, bottom-row-first buffer that ``bpy.types.Image.pixels.foreach_set`` takes.
"""
from __future__ import annotations

import os

import cv2
import numpy as np

from ..errors import InputError
from .video import FrameSource

LANDMARK_COLOR = (80, 255, 80)     # BGR
BOX_COLOR = (255, 200, 40)


def _imread(path) -> np.ndarray | None:
    try:
        data = np.fromfile(str(path), np.uint8)
    except OSError:
        return None
    image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    return image


def read_frame(path: str | os.PathLike, index: int) -> np.ndarray:
    """Frame ``index`` (0-based, decode order) of a video, image folder or image, as HxWx3 uint8 BGR."""
    source = FrameSource(path)
    index = int(index)
    if source.kind != "video":
        if not 0 <= index < len(source.files):
            raise InputError(f"frame {index} is outside '{source.path.name}' ({len(source.files)} images)")
        image = _imread(source.files[index])
        if image is None:
            raise InputError(f"cannot read image '{source.files[index].name}'")
        return image
    cap = cv2.VideoCapture(str(source.path))
    try:
        if index > 0:
            cap.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, image = cap.read()
    finally:
        cap.release()
    if not ok or image is None:
        raise InputError(f"frame {index} of '{source.path.name}' cannot be decoded")
    return image


def draw_landmarks(image: np.ndarray, landmarks, box=None) -> np.ndarray:
    """A copy of ``image`` (HxWx3 uint8 BGR) with landmark dots (N, 2+) and the box (x0, y0, x1, y1).

    Non-finite landmarks and boxes are skipped (a frame without a face draws nothing). Dot size
    and line width follow the face size so the overlay reads at any resolution.
    """
    out = np.ascontiguousarray(image, dtype=np.uint8).copy()
    if out.ndim == 2:
        out = cv2.cvtColor(out, cv2.COLOR_GRAY2BGR)
    pts = np.zeros((0, 2)) if landmarks is None else np.asarray(landmarks, np.float64)
    if pts.ndim != 2 or pts.shape[1] < 2:
        pts = np.zeros((0, 2))
    pts = pts[:, :2][np.isfinite(pts[:, :2]).all(axis=1)]
    b = None if box is None else np.asarray(box, np.float64).reshape(-1)
    if b is not None and (b.size != 4 or not np.isfinite(b).all()):
        b = None
    if b is not None:
        size = max(b[2] - b[0], b[3] - b[1])
    elif len(pts):
        size = float(np.ptp(pts, axis=0).max())
    else:
        return out
    radius = max(1, int(round(size / 250)))
    thickness = max(1, int(round(size / 200)))
    if b is not None:
        cv2.rectangle(out, (int(round(b[0])), int(round(b[1]))), (int(round(b[2])), int(round(b[3]))),
                      BOX_COLOR, thickness, cv2.LINE_AA)
    for x, y in np.round(pts).astype(np.int64):
        cv2.circle(out, (int(x), int(y)), radius, LANDMARK_COLOR, -1, cv2.LINE_AA)
    return out


def to_rgba_pixels(image: np.ndarray) -> np.ndarray:
    """HxWx3 uint8 BGR → flat float32 RGBA in 0..1, bottom row first (Blender's image layout)."""
    rgb = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    h, w = rgb.shape[:2]
    rgba = np.empty((h, w, 4), np.float32)
    rgba[..., :3] = rgb[::-1] / np.float32(255.0)
    rgba[..., 3] = 1.0
    return rgba.reshape(-1)


__all__ = ["read_frame", "draw_landmarks", "to_rgba_pixels"]
