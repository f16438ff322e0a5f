"""Landmark file of the shared robot (``robot_expressive.blend``) found from its geometry.

``python training/robot_landmarks.py OUT.json [--blend PATH] [--object NAME]``

The robot's face is a screen-like head: two bar brows and two sphere eyes (no eyelids), no nose,
no mouth (nothing that a face landmark model recognises: ``auto_landmarks`` finds no face). Its
three emotion keys (Angry / Surprised / Sad) move only the vertices of the "Black" material on the
face: the brow bars (tilted, raised) and the eye spheres (squashed, stretched). This script finds,
on the basis mesh (Blender front view: Z up, the face toward -Y, +X = the robot's own left):

- the face parts: the vertices of the material the shape keys move, in front of the head (Y < 0),
  split per side (sign of X) into the eye sphere (the vertices at the sphere's radius from its
  centre) and the brow bar (the rest, above the sphere's centre);
- ``brow_inner_*`` / ``brow_outer_*``: the bar's upper front corner at its end nearest to / farthest
  from the midline (|X|);
- ``eyelid_upper_*`` / ``eyelid_lower_*``: the eye sphere's top / bottom vertex (max / min Z; ties
  broken by |X - the sphere's centre X|, then front-most);
- ``eye_outer_*`` / ``eye_inner_*``: its vertex farthest from / nearest to the midline (ties by |Z -
  centre Z|, then front-most).

The mesh is a triangle soup (every position 3 to 6 times, one per triangle): of coincident vertices
the lowest index is taken (they move together). Nose, nostrils, mouth corners, lips and chin do not
exist on this face and are left out (the file holds a subset, docs/character-landmarks.md).
Writes ``{"format": "mimic-character-landmarks", "version": 1, "vertices": {...}}``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BLEND = ROOT.parent / "shared" / "data" / "characters" / "robot_expressive.blend"
OBJECT = "RobotExpressive"


def _positions(obj) -> np.ndarray:
    co = np.empty(3 * len(obj.data.vertices))
    obj.data.vertices.foreach_get("co", co)
    m = np.array(obj.matrix_world)
    p = co.reshape(-1, 3)
    return p @ m[:3, :3].T + m[:3, 3]


def _moving_material(obj, pos: np.ndarray) -> tuple[np.ndarray, int]:
    """(vertex mask of the material the shape keys move, that material's index)."""
    keys = obj.data.shape_keys
    if keys is None or len(keys.key_blocks) < 2:
        raise SystemExit(f"'{obj.name}' has no shape keys")
    basis = np.empty(3 * len(obj.data.vertices))
    keys.key_blocks[0].data.foreach_get("co", basis)
    moved = np.zeros(len(pos), bool)
    for kb in keys.key_blocks[1:]:
        co = np.empty_like(basis)
        kb.data.foreach_get("co", co)
        moved |= np.linalg.norm((co - basis).reshape(-1, 3), axis=1) > 1e-4
    mat = np.full(len(pos), -1)
    for poly in obj.data.polygons:
        mat[list(poly.vertices)] = poly.material_index
    counts = np.bincount(mat[moved & (mat >= 0)], minlength=1)
    index = int(np.argmax(counts))
    return mat == index, index


def _lowest(ids: np.ndarray, pos: np.ndarray, score: np.ndarray, *ties: np.ndarray, tol: float = 1e-4) -> int:
    """Of ``ids`` the vertex with the highest ``score`` (within ``tol``), ties broken by each of
    ``ties`` in turn (highest), then the lowest index."""
    keep = ids[score[ids] >= score[ids].max() - tol]
    for t in ties:
        keep = keep[t[keep] >= t[keep].max() - tol]
    return int(keep.min())


def find(obj) -> tuple[dict[str, int], dict]:
    pos = _positions(obj)
    mask, material = _moving_material(obj, pos)
    x, y, z = pos[:, 0], pos[:, 1], pos[:, 2]
    front = mask & (y < 0)
    out: dict[str, int] = {}
    info: dict = {"material": obj.data.materials[material].name if obj.data.materials else material}
    for side, sign in (("left", 1.0), ("right", -1.0)):
        part = np.flatnonzero(front & (sign * x > 0))
        if len(part) < 8:
            raise SystemExit(f"no face part on the {side} side")
        # eye sphere vs brow bar: the sphere's vertices lie at its radius (within 15 %) from its centre
        # (the median of the part: the sphere has most of the vertices), the bar's above and beyond it
        # (the sphere's top pole pokes up to the bar's height, so a split in Z alone would not do)
        cx, cz = np.median(x[part]), np.median(z[part])
        sphere_r = np.sqrt((x[part] - cx) ** 2 + (y[part] - np.median(y[part])) ** 2 + (z[part] - cz) ** 2)
        rs = np.median(sphere_r)
        on_sphere = np.abs(sphere_r - rs) < 0.15 * rs
        eye, brow = part[on_sphere], part[~on_sphere & (z[part] > cz)]
        if len(brow) < 4 or len(eye) < 8:
            raise SystemExit(f"cannot separate the {side} brow bar from the eye (bar {len(brow)}, eye {len(eye)})")
        ax, ex = np.abs(x), eye
        ecx, ecz = 0.5 * (x[ex].max() + x[ex].min()), 0.5 * (z[ex].max() + z[ex].min())
        # the bar wraps round the head: at each end (inner / outer half by |X|) its front edge (within
        # 5 mm of the end's front-most Y), of that edge the upper corner, of those the extreme |X|
        halves = (brow[ax[brow] <= np.median(ax[brow])], brow[ax[brow] > np.median(ax[brow])])
        for name, half, sx in (("inner", halves[0], -ax), ("outer", halves[1], ax)):
            edge = half[y[half] <= y[half].min() + 0.005]
            out[f"brow_{name}_{side}"] = _lowest(edge, pos, z, sx, tol=1e-3)
        out[f"eyelid_upper_{side}"] = _lowest(eye, pos, z, -np.abs(x - ecx), -y)
        out[f"eyelid_lower_{side}"] = _lowest(eye, pos, -z, -np.abs(x - ecx), -y)
        out[f"eye_outer_{side}"] = _lowest(eye, pos, ax, -np.abs(z - ecz), -y)
        out[f"eye_inner_{side}"] = _lowest(eye, pos, -ax, -np.abs(z - ecz), -y)
        info[side] = {"eye_vertices": int(len(eye)), "brow_vertices": int(len(brow)),
                      "eye_centre": [round(float(v), 4) for v in (ecx, np.median(y[eye]), ecz)],
                      "eye_radius": round(float(rs), 4)}
    info["points"] = {n: [round(float(v), 4) for v in pos[i]] for n, i in out.items()}
    return out, info


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", help="landmark file to write (.json)")
    ap.add_argument("--blend", default=str(BLEND))
    ap.add_argument("--object", default=OBJECT)
    args = ap.parse_args(argv)
    import bpy
    bpy.ops.wm.open_mainfile(filepath=args.blend)
    obj = bpy.data.objects[args.object]
    vertices, info = find(obj)
    from mimic.addon.methods.exprgen.library import LANDMARK_NAMES
    order = {n: i for i, n in enumerate(LANDMARK_NAMES)}
    data = {"format": "mimic-character-landmarks", "version": 1,
            "vertices": dict(sorted(vertices.items(), key=lambda kv: order[kv[0]]))}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(data, indent=1) + "\n")
    print(json.dumps(info, indent=1))
    print(f"wrote {len(vertices)} landmarks to {out}; missing (not on this face): "
          f"{', '.join(n for n in LANDMARK_NAMES if n not in vertices)}")
    return 0


if __name__ == "__main__":
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    import _package  # noqa: E402

    _package.ensure()
    sys.exit(main())
