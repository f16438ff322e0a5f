"""Head and eye rotations for characters: tracked pose → a bone's (or object's) rotation channels.

Tracked rotations live in camera space (x image-right = the subject's left, y up, z towards the
camera; see pose.py). A character in Blender faces −Y with +Z up, so camera space maps to
character space by ``CAMERA_TO_CHARACTER`` (x → +X, y → +Z, z → −Y; a proper rotation, no mirror):
the subject turning to their left turns the character to its left. A bone with rest orientation
``B`` (armature space) gets the local rotation ``Bᵀ R B`` so the head turns the same way whatever
the rig's bone axes; the result is written as a quaternion (w, x, y, z) or Euler angles in the
bone's own rotation mode. Everything is vectorised over frames.
"""
from __future__ import annotations

import numpy as np

CAMERA_TO_CHARACTER = np.array([[1.0, 0.0, 0.0],
                                [0.0, 0.0, -1.0],
                                [0.0, 1.0, 0.0]])  # columns: images of camera x, y, z


def rotations_from_ypr(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """(N, 3, 3) camera-space rotations ``Ry(yaw) Rx(pitch) Rz(roll)`` (pose.py conventions)."""
    cy, sy, cp, sp, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    n = len(yaw)
    r = np.empty((n, 3, 3))
    r[:, 0, 0] = cy * cr + sy * sp * sr
    r[:, 0, 1] = -cy * sr + sy * sp * cr
    r[:, 0, 2] = sy * cp
    r[:, 1, 0] = cp * sr
    r[:, 1, 1] = cp * cr
    r[:, 1, 2] = -sp
    r[:, 2, 0] = -sy * cr + cy * sp * sr
    r[:, 2, 1] = sy * sr + cy * sp * cr
    r[:, 2, 2] = cy * cp
    return r


def local_rotations(yaw, pitch, roll, rest: np.ndarray | None = None) -> np.ndarray:
    """(N, 3, 3) rotations in a bone's local frame (``rest`` = its 3x3 armature-space rest matrix)."""
    m = CAMERA_TO_CHARACTER
    r = m @ rotations_from_ypr(np.asarray(yaw, float), np.asarray(pitch, float), np.asarray(roll, float)) @ m.T
    if rest is not None:
        b = np.asarray(rest, float)
        r = b.T @ r @ b
    return r


def matrix_to_quaternion(r: np.ndarray) -> np.ndarray:
    """(N, 3, 3) → (N, 4) unit quaternions (w, x, y, z), sign-continuous over frames."""
    n = len(r)
    q = np.empty((n, 4))
    tr = r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2]
    q[:, 0] = np.sqrt(np.maximum(0.0, 1 + tr)) / 2
    q[:, 1] = np.sqrt(np.maximum(0.0, 1 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2])) / 2
    q[:, 2] = np.sqrt(np.maximum(0.0, 1 - r[:, 0, 0] + r[:, 1, 1] - r[:, 2, 2])) / 2
    q[:, 3] = np.sqrt(np.maximum(0.0, 1 - r[:, 0, 0] - r[:, 1, 1] + r[:, 2, 2])) / 2
    q[:, 1] = np.copysign(q[:, 1], r[:, 2, 1] - r[:, 1, 2])
    q[:, 2] = np.copysign(q[:, 2], r[:, 0, 2] - r[:, 2, 0])
    q[:, 3] = np.copysign(q[:, 3], r[:, 1, 0] - r[:, 0, 1])
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    # keep consecutive quaternions in the same hemisphere so interpolation takes the short way
    finite = np.isfinite(q).all(1)
    prev = None
    for i in np.flatnonzero(finite):
        if prev is not None and np.dot(q[i], q[prev]) < 0:
            q[i] = -q[i]
        prev = i
    return q


_AXIS = {"X": 0, "Y": 1, "Z": 2}


def matrix_to_euler(r: np.ndarray, order: str = "XYZ") -> np.ndarray:
    """(N, 3, 3) → (N, 3) Euler angles (x, y, z components) in Blender's rotation mode ``order``.

    Blender's 'XYZ' applies X first: ``R = Rz Ry Rx``. Handles all six orders.
    """
    i, j, k = (_AXIS[a] for a in order)
    parity = 1.0 if (j - i) % 3 == 1 else -1.0   # even permutation of XYZ
    # R = R_k R_j R_i ; angle about j from the (k, i) element
    sj = -parity * r[:, k, i]
    aj = np.arcsin(np.clip(sj, -1.0, 1.0))
    ai = np.arctan2(parity * r[:, k, j], r[:, k, k])
    ak = np.arctan2(parity * r[:, j, i], r[:, i, i])
    out = np.empty((len(r), 3))
    out[:, i], out[:, j], out[:, k] = ai, aj, ak
    return out


def euler_to_matrix(angles: np.ndarray, order: str = "XYZ") -> np.ndarray:
    """Inverse of ``matrix_to_euler`` (for tests and round trips)."""
    angles = np.atleast_2d(np.asarray(angles, float))
    mats = []
    for a in range(3):
        c, s = np.cos(angles[:, a]), np.sin(angles[:, a])
        m = np.zeros((len(angles), 3, 3))
        p, q = [(1, 2), (2, 0), (0, 1)][a]
        m[:, a, a] = 1
        m[:, p, p] = c
        m[:, q, q] = c
        m[:, p, q] = -s
        m[:, q, p] = s
        mats.append(m)
    i, j, k = (_AXIS[x] for x in order)
    return mats[k] @ mats[j] @ mats[i]


def rotation_channels(r: np.ndarray, mode: str) -> tuple[str, np.ndarray]:
    """The data path and (N, C) values that pose a bone/object with local rotations ``r`` in ``mode``."""
    if mode == "QUATERNION":
        return "rotation_quaternion", matrix_to_quaternion(r)
    if mode in ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"):
        return "rotation_euler", matrix_to_euler(r, mode)
    raise ValueError(f"unsupported rotation mode {mode!r} (use quaternion or an Euler mode)")
