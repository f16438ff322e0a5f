"""A small orthographic render of a character's mesh (bpy-free, numpy + OpenCV; issue 10).

Used for the training previews (human crop | predicted mesh) and the benchmark's pictures, where
no Blender render is wanted: the mesh seen from the front (Blender axes: the face looks along -Y,
Z up), triangles filled back to front (painter's order) with Lambert shading from a light at the
camera, back faces culled. A few milliseconds for a few thousand triangles at 128 px.
"""
from __future__ import annotations

import numpy as np


def front_frame(positions: np.ndarray, margin: float = 1.08) -> tuple[np.ndarray, float]:
    """(centre (2,) of X/Z, half-extent) framing ``positions`` (V, 3): render every pose of a character
    with its neutral's frame so the poses line up."""
    p = np.asarray(positions, np.float64)
    lo, hi = p[:, [0, 2]].min(0), p[:, [0, 2]].max(0)
    return 0.5 * (lo + hi), 0.5 * float((hi - lo).max()) * margin


def render(positions: np.ndarray, triangles: np.ndarray, size: int = 128,
           frame: tuple[np.ndarray, float] | None = None, tint: np.ndarray | None = None) -> np.ndarray:
    """(size, size, 3) uint8 RGB front view of the mesh ``positions`` (V, 3) with ``triangles`` (T, 3)
    vertex ids; ``frame``: ``front_frame`` of the neutral (default: this mesh's own); ``tint`` (V,)
    in [0, 1]: a red overlay per vertex (e.g. how far it moved)."""
    import cv2
    p = np.asarray(positions, np.float64)
    tri = np.asarray(triangles, np.int64)
    centre, half = frame if frame is not None else front_frame(p)
    half = max(half, 1e-9)
    px = np.empty((len(p), 2))
    px[:, 0] = (p[:, 0] - centre[0]) / half * 0.5 * size + 0.5 * size
    px[:, 1] = 0.5 * size - (p[:, 2] - centre[1]) / half * 0.5 * size
    a, b, c = p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]
    n = np.cross(b - a, c - a)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    facing = -n[:, 1]                                   # towards the camera at -Y
    depth = (a[:, 1] + b[:, 1] + c[:, 1]) / 3.0
    keep = np.flatnonzero(facing > 0)
    order = keep[np.argsort(-depth[keep])]              # far (large Y) first
    img = np.full((size, size, 3), 38, np.uint8)
    shade = 60 + 190 * facing
    red = None if tint is None else np.clip(np.asarray(tint, np.float64), 0, 1)[tri].mean(1)
    pts = np.round(px[tri] * 4).astype(np.int32)        # 2 bits of sub-pixel precision
    for t in order:
        g = shade[t]
        col = (g, g, g) if red is None else (g * (1 - 0.6 * red[t]) + 0.6 * red[t] * 255, g * (1 - 0.6 * red[t]),
                                             g * (1 - 0.6 * red[t]))
        cv2.fillConvexPoly(img, pts[t], tuple(float(x) for x in col), lineType=cv2.LINE_AA, shift=2)
    return img
