"""Head pose and eye gaze from the 478 image-space landmarks.

The head pose is a weighted similarity (Procrustes / Umeyama) fit of MediaPipe's canonical face
mesh (centimetres, y up, +x towards the subject's left, +z out of the face) to the landmarks
under weak perspective. Conventions, all radians, camera looking along -z with +y up:

- ``yaw`` > 0: the subject turns towards their left (nose moves to image right);
- ``pitch`` > 0: the chin goes down (nose moves down);
- ``roll`` > 0: the head tilts towards the subject's right shoulder (image-right side goes up).

``R = Ry(yaw) @ Rx(pitch) @ Rz(roll)``. Translation is in centimetres for an assumed horizontal
field of view (``ASSUMED_HFOV_DEG``), so depth is approximate. Gaze uses the same conventions
per eye (yaw towards the subject's left, pitch downwards), measured in the head frame from the
iris centre relative to the eye corners.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import runtime

ASSUMED_HFOV_DEG = 60.0
EYEBALL_RADIUS_CM = 1.2
# (outer corner, inner corner, iris centre) per eye, subject's right then left
EYES = ((33, 133, 468), (263, 362, 473))


@dataclass(frozen=True)
class Geometry:
    vertices: np.ndarray  # (468, 3) canonical mesh, cm
    ids: np.ndarray       # Procrustes landmark ids
    weights: np.ndarray   # their weights


_geometry: Geometry | None = None


def geometry() -> Geometry:
    global _geometry
    if _geometry is None:
        path = Path(runtime.MODELS_DIR) / "face_geometry.npz"
        if not path.exists():
            from ..errors import ModelError
            raise ModelError(f"canonical face geometry is missing ({path}); run the set-up command")
        with np.load(path) as z:
            _geometry = Geometry(z["canonical_vertices"].astype(np.float64), z["procrustes_ids"],
                                 z["procrustes_weights"].astype(np.float64))
    return _geometry


def _camera_space(landmarks: np.ndarray) -> np.ndarray:
    """Image (x right, y down, z into the screen) → right-handed (x right, y up, z towards camera)."""
    p = landmarks[:, :3].astype(np.float64)
    return np.stack([p[:, 0], -p[:, 1], -p[:, 2]], axis=1)


def similarity_fit(src: np.ndarray, dst: np.ndarray, w: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Weighted Umeyama: scale s, rotation R, translation t minimising sum w |s R src + t - dst|^2."""
    w = w / w.sum()
    mu_s, mu_d = w @ src, w @ dst
    a, b = src - mu_s, dst - mu_d
    cov = (b * w[:, None]).T @ a
    u, sig, vt = np.linalg.svd(cov)
    d = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[2] = -1
    r = u @ np.diag(d) @ vt
    var = w @ (a * a).sum(1)
    s = float((sig * d).sum() / var)
    return s, r, mu_d - s * r @ mu_s


def rotation_to_euler(r: np.ndarray) -> np.ndarray:
    """(yaw, pitch, roll) of ``R = Ry(yaw) Rx(pitch) Rz(roll)``."""
    pitch = np.arcsin(np.clip(-r[1, 2], -1.0, 1.0))
    yaw = np.arctan2(r[0, 2], r[2, 2])
    roll = np.arctan2(r[1, 0], r[1, 1])
    return np.array([yaw, pitch, roll])


def euler_to_rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    cy, sy, cp, sp, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    rz = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])
    return ry @ rx @ rz


@dataclass
class HeadPose:
    rotation: np.ndarray     # (3,) yaw, pitch, roll (radians)
    translation: np.ndarray  # (3,) cm, camera space (approximate depth)
    scale: float             # image pixels per canonical centimetre
    matrix: np.ndarray       # (3, 3) rotation
    gaze: np.ndarray         # (2, 2) per eye (right, left): yaw, pitch (radians)


def head_pose(landmarks: np.ndarray, image_width: int, image_height: int) -> HeadPose:
    g = geometry()
    p = _camera_space(landmarks)
    s, r, t = similarity_fit(g.vertices[g.ids], p[g.ids], g.weights)
    focal = image_width / (2 * np.tan(np.radians(ASSUMED_HFOV_DEG) / 2))
    trans = np.array([(t[0] - image_width / 2) / s, (t[1] + image_height / 2) / s, -focal / s])
    # eyes in the head frame (canonical cm)
    head = (p - t) @ r / s
    gaze = np.zeros((2, 2))
    for k, (outer, inner, iris) in enumerate(EYES):
        if len(head) <= iris:
            gaze[k] = np.nan
            continue
        centre = (head[outer] + head[inner]) / 2
        d = (head[iris] - centre) / EYEBALL_RADIUS_CM
        gaze[k] = np.arcsin(np.clip(d[0], -1, 1)), np.arcsin(np.clip(-d[1], -1, 1))
    return HeadPose(rotation_to_euler(r), trans, s, r, gaze)
