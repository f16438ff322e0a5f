"""Face regions of interest: rotated square crops for the landmark model, and mapping back.

A ``Roi`` is a square in image pixels with a rotation that makes the eyes horizontal in the
crop. It is built either from a BlazeFace detection (eye keypoints) or, on tracked frames as in
the seed thesis, from the previous frame's landmarks.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

ROI_SCALE = 1.5
RIGHT_EYE_OUTER, LEFT_EYE_OUTER = 33, 263  # subject's right / left eye outer corners (478 mesh)


@dataclass(frozen=True)
class Roi:
    cx: float
    cy: float
    side: float
    angle: float  # radians; image-space direction of the crop's x axis

    def crop_to_image(self, size: int) -> np.ndarray:
        """2x3 affine matrix mapping crop pixels (0..size) to image pixels."""
        a = self.side / size
        c, s = np.cos(self.angle) * a, np.sin(self.angle) * a
        h = size / 2.0
        return np.array([[c, -s, self.cx - (c * h - s * h)],
                         [s, c, self.cy - (s * h + c * h)]], np.float64)

    def crop(self, image: np.ndarray, size: int) -> np.ndarray:
        """The ROI resampled to ``size`` x ``size`` (same channels as ``image``)."""
        m = self.crop_to_image(size)
        return cv2.warpAffine(image, m, (size, size), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_CONSTANT)

    def points_to_image(self, pts: np.ndarray, size: int) -> np.ndarray:
        """Map (N, 3) crop-space points (x, y, z px) to image space; z scales like x."""
        m = self.crop_to_image(size)
        out = np.empty_like(pts, dtype=np.float32)
        out[:, :2] = pts[:, :2] @ m[:, :2].T + m[:, 2]
        out[:, 2] = pts[:, 2] * (self.side / size)
        return out

    def box(self) -> np.ndarray:
        """Axis-aligned bounding box (x0, y0, x1, y1) of the rotated square."""
        r = self.side / 2 * (abs(np.cos(self.angle)) + abs(np.sin(self.angle)))
        return np.array([self.cx - r, self.cy - r, self.cx + r, self.cy + r])


def _square(cx: float, cy: float, w: float, h: float, angle: float) -> Roi:
    return Roi(float(cx), float(cy), float(max(w, h) * ROI_SCALE), float(angle))


def from_detection(box: np.ndarray, keypoints: np.ndarray) -> Roi:
    """ROI from a BlazeFace box and its eye keypoints (0: right eye, 1: left eye)."""
    (x0, y0), (x1, y1) = keypoints[0], keypoints[1]
    angle = np.arctan2(y1 - y0, x1 - x0)
    return _square((box[0] + box[2]) / 2, (box[1] + box[3]) / 2, box[2] - box[0], box[3] - box[1], angle)


def from_landmarks(landmarks: np.ndarray) -> Roi:
    """ROI from image-space landmarks (N >= 468, x/y columns): the bounding box in the face's own frame."""
    p = landmarks[:468, :2].astype(np.float64)
    d = p[LEFT_EYE_OUTER] - p[RIGHT_EYE_OUTER]
    angle = np.arctan2(d[1], d[0])
    c, s = np.cos(angle), np.sin(angle)
    # coordinates in the face frame (rotate by -angle)
    u = p[:, 0] * c + p[:, 1] * s
    v = -p[:, 0] * s + p[:, 1] * c
    uc, vc = (u.min() + u.max()) / 2, (v.min() + v.max()) / 2
    cx, cy = uc * c - vc * s, uc * s + vc * c
    return _square(cx, cy, u.max() - u.min(), v.max() - v.min(), angle)


def adjusted(roi: Roi, angle_offset: float, size_ratio: float, dx: float = 0.0, dy: float = 0.0) -> Roi:
    """``roi`` rolled by ``angle_offset``, scaled by ``size_ratio`` and moved by (dx, dy) × its side."""
    return Roi(roi.cx + dx * roi.side, roi.cy + dy * roi.side, roi.side * size_ratio, roi.angle + angle_offset)


def relation(base: Roi, roi: Roi) -> tuple[float, float, float, float]:
    """The ``adjusted`` arguments that turn ``base`` into ``roi`` (to try the same adjustment next frame)."""
    return (roi.angle - base.angle, roi.side / base.side, (roi.cx - base.cx) / base.side,
            (roi.cy - base.cy) / base.side)


def variants(roi: Roi) -> list[Roi]:
    """Nearby crops to try when a face is not confirmed in ``roi`` (rotations by ±15°, ±20 % size).

    Near-profile faces are confirmed by the landmark model only in a narrow range of crops;
    trying a few neighbours keeps them tracked without running the detector.
    """
    return [adjusted(roi, np.radians(da), ds)
            for da, ds in ((-15, 1.0), (15, 1.0), (0, 0.8), (0, 1.2), (-15, 0.8), (15, 0.8))]


def upright(box: np.ndarray) -> list[Roi]:
    """Crops around a detector box that ignore its eye keypoints: upright and rolled by ±20°, at the
    usual size and 20 % tighter.

    On a near-profile face the detector's two eye keypoints nearly coincide, so the roll taken from
    them is noise and the landmark model rejects the crop (hamilton's audience shot: presence 0.0
    from the keypoints' crop, 0.96-1.0 upright or rolled 20°).
    """
    cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
    side = max(box[2] - box[0], box[3] - box[1]) * ROI_SCALE
    return [Roi(float(cx), float(cy), float(side * ds), float(np.radians(da)))
            for ds in (1.0, 0.8) for da in (0, -20, 20)]


def landmark_box(landmarks: np.ndarray) -> np.ndarray:
    """Axis-aligned (x0, y0, x1, y1) box of the face mesh landmarks."""
    p = landmarks[:468, :2]
    return np.array([p[:, 0].min(), p[:, 1].min(), p[:, 0].max(), p[:, 1].max()], np.float64)


def box_side(box: np.ndarray) -> float:
    """The longer side of an (x0, y0, x1, y1) box."""
    return float(max(box[2] - box[0], box[3] - box[1]))


def inside_fraction(box: np.ndarray, width: int, height: int) -> float:
    """Fraction of ``box``'s area that lies inside the image."""
    x0, y0 = max(box[0], 0.0), max(box[1], 0.0)
    x1, y1 = min(box[2], float(width)), min(box[3], float(height))
    area = max((box[2] - box[0]) * (box[3] - box[1]), 1e-9)
    return max(x1 - x0, 0.0) * max(y1 - y0, 0.0) / area
