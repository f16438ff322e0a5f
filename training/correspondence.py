"""Landmark <-> ICT-surface correspondence, measured on the renders.

For each of the 478 landmarks of the project's landmark model, find the point on the ICT mesh
(a barycentric point on one triangle) whose projection best matches where the landmark model
puts that landmark over all observed train renders (the camera and the ground-truth mesh of
each render are known):

1. brute force over vertices: robust cost ``sum_r min(|proj_r(v) - obs_r(l)|^2 / s_r^2, tau^2)``
   (``s_r`` = pixels per cm at the face, so every render weighs the same whatever its size;
   ``tau`` = 0.5 cm); landmarks 468-477 (irises) search the eyeballs, the others the "Face" part;
2. refinement on the triangles around the best vertex (its 2-ring): the projected point is
   affine in the barycentric weights, so each triangle is an iteratively reweighted (Cauchy)
   least-squares problem in two unknowns, clamped to the triangle; the best triangle wins.

    python training/correspondence.py            # writes training/data/ict_landmark_correspondence.npz

The table (a few KB): ``vertices`` (478, 3) int32, ``weights`` (478, 3) float32 (rows sum to 1),
``region`` (478,) int8 into ``region_names``, ``median_px`` / ``median_cm`` (478,) residuals on
the train renders, ``z_scale`` (landmark z vs. the ground-truth depth, see ``depth_fit``).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from training import ict_params as P  # noqa: E402
from training.ict_model import EyeRig, ICTModel  # noqa: E402

TABLE = ROOT / "training" / "data" / "ict_landmark_correspondence.npz"
CACHE = ROOT / ".cache" / "ict_renders"
N_LANDMARKS = 478
IRIS = np.arange(468, 478)
TAU_CM = 0.5
REGION_NAMES = ("jaw", "brows", "nose", "eyes", "lips", "iris", "cheeks_forehead")
# ICT 68-landmark groups -> region
_GROUPS = [(range(0, 17), 0), (range(17, 27), 1), (range(27, 36), 2), (range(36, 48), 3), (range(48, 68), 4)]


def load_split(split: str, observed_only: bool = True) -> dict[str, np.ndarray]:
    """The stacked samples of a split (``render_ict.py --collect``), those the tracker found."""
    path = CACHE / f"{split}.npz"
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: run python training/render_ict.py --split {split} --collect")
    with np.load(path) as z:
        d = {k: z[k] for k in z.files}
    if observed_only:
        keep = d["obs_found"].astype(bool) & np.isfinite(d["obs_landmarks"]).all((1, 2))
        d = {k: (v[keep] if v.ndim and len(v) == len(keep) else v) for k, v in d.items()}
    return d


def frame_of(d: dict, i: int) -> dict:
    return {k: d[k][i] for k in ("identity", "expression", "gaze", "rotation", "translation", "focal", "image_size")}


def projected_meshes(model: ICTModel, rig: EyeRig, d: dict, ids: np.ndarray):
    """Yield (image px (len(ids), 2), depth (len(ids),), px per cm at the face) per sample."""
    for i in range(len(d["focal"])):
        f = frame_of(d, i)
        cam = P.camera_vertices(model, rig, f)[ids]
        w, h = f["image_size"]
        uvd = P.project(cam, f["focal"], w, h)
        centre = P.head_to_camera(P.FACE_CENTRE[None], f["rotation"], f["translation"])[0]
        yield uvd[:, :2], uvd[:, 2], float(f["focal"]) / float(-centre[2])


def _vertex_search(model, rig, d, candidates: dict[str, np.ndarray]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Best vertex per landmark group: {group: (landmark ids, (n, len(cands)) cost)}."""
    groups = {"face": np.setdiff1d(np.arange(N_LANDMARKS), IRIS), "iris": IRIS}
    all_ids = np.concatenate([candidates["face"], candidates["iris"]])
    split = len(candidates["face"])
    cost = {g: np.zeros((len(groups[g]), len(candidates[g])), np.float64) for g in groups}
    obs = d["obs_landmarks"][..., :2]
    for r, (uv, _, s) in enumerate(projected_meshes(model, rig, d, all_ids)):
        for g, sl in (("face", slice(0, split)), ("iris", slice(split, None))):
            p = uv[sl].astype(np.float32)
            o = obs[r, groups[g]].astype(np.float32)
            d2 = ((o * o).sum(1)[:, None] + (p * p).sum(1)[None] - 2 * o @ p.T) / (s * s)
            cost[g] += np.minimum(np.maximum(d2, 0), TAU_CM ** 2)
    return {g: (groups[g], cost[g]) for g in groups}


def _adjacency(tris: np.ndarray, n: int) -> list[np.ndarray]:
    """Triangles incident to each vertex."""
    order = np.argsort(tris.ravel(), kind="stable")
    verts = tris.ravel()[order]
    tri_of = order // 3
    starts = np.searchsorted(verts, np.arange(n + 1))
    return [tri_of[starts[v]:starts[v + 1]] for v in range(n)]


def _refine(tri_uv: np.ndarray, obs: np.ndarray, scale: np.ndarray, iters: int = 8) -> tuple[np.ndarray, float]:
    """Barycentric weights (3,) minimising the Cauchy cost of ``b0 p0 + b1 p1 + b2 p2 - obs``.

    tri_uv: (R, 3, 2) projected triangle corners per render; obs (R, 2); scale (R,) px per cm.
    """
    p0 = tri_uv[:, 0]
    a = np.stack([tri_uv[:, 1] - p0, tri_uv[:, 2] - p0], -1) / scale[:, None, None]   # (R, 2, 2)
    y = (obs - p0) / scale[:, None]
    b = np.array([1 / 3, 1 / 3])
    w = np.ones(len(obs))
    for _ in range(iters):
        res = y - a @ b
        r2 = (res * res).sum(1)
        w = 1.0 / (1.0 + r2 / (0.5 * TAU_CM) ** 2)
        ata = np.einsum("r,rij,rik->jk", w, a, a)
        aty = np.einsum("r,rij,ri->j", w, a, y)
        try:
            b = np.linalg.solve(ata + 1e-9 * np.eye(2), aty)
        except np.linalg.LinAlgError:
            break
        b = _clamp_to_triangle(b)
    res = y - a @ b
    cost = float(np.log1p((res * res).sum(1) / (0.5 * TAU_CM) ** 2).sum())
    return np.array([1 - b.sum(), b[0], b[1]]), cost


def _clamp_to_triangle(b: np.ndarray) -> np.ndarray:
    """Nearest point (in weight space) of the triangle b1, b2 >= 0, b1 + b2 <= 1."""
    b = np.maximum(b, 0.0)
    s = b.sum()
    if s > 1:
        b = b / s
    return b


def region_of(model: ICTModel, vertices: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Region per landmark: nearest ICT 68-landmark group within 1.5 cm (neutral mesh), iris, else cheeks/forehead."""
    pts = (model.neutral[vertices] * weights[..., None]).sum(1)
    lm = model.neutral[model.landmarks68]
    group = np.zeros(68, np.int8)
    for rng_, g in _GROUPS:
        group[list(rng_)] = g
    d = np.linalg.norm(pts[:, None] - lm[None], axis=2)
    nearest = d.argmin(1)
    region = np.where(d.min(1) < 1.5, group[nearest], REGION_NAMES.index("cheeks_forehead")).astype(np.int8)
    region[IRIS] = REGION_NAMES.index("iris")
    return region


def landmark_points(model: ICTModel, rig: EyeRig, table: dict, frame: dict) -> np.ndarray:
    """Camera-space (478, 3) correspondence points of one frame (full-mesh path, for checks)."""
    cam = P.camera_vertices(model, rig, frame)
    return (cam[table["vertices"]] * table["weights"][..., None]).sum(1)


def depth_fit(obs_z: np.ndarray, depth: np.ndarray, scale: float) -> tuple[float, float]:
    """Least squares ``obs_z ~ a * depth * scale + c`` for one render -> (a, c)."""
    x = depth * scale
    a = np.c_[x, np.ones_like(x)]
    (k, c), *_ = np.linalg.lstsq(a, obs_z, rcond=None)
    return float(k), float(c)


def solve(d: dict | None = None, model: ICTModel | None = None, verbose: bool = True) -> dict[str, np.ndarray]:
    model = model or ICTModel()
    rig = EyeRig(model)
    d = d if d is not None else load_split("train")
    n = len(d["focal"])
    face = model.part("Face")
    iris = np.concatenate([model.part("Eyeball right"), model.part("Eyeball left")])
    cands = {"face": face, "iris": iris}
    best = _vertex_search(model, rig, d, cands)
    best_vertex = np.zeros(N_LANDMARKS, np.int64)
    for g, (lids, cost) in best.items():
        best_vertex[lids] = cands[g][cost.argmin(1)]
    # refinement over the 2-ring triangles of the best vertex
    tris, _ = model.triangles()
    allowed = np.zeros(model.n_vertices, bool)
    allowed[face] = True
    allowed[iris] = True
    tris = tris[allowed[tris].all(1)]
    adj = _adjacency(tris, model.n_vertices)
    ring = {}
    for lm in range(N_LANDMARKS):
        t1 = adj[best_vertex[lm]]
        t2 = np.unique(np.concatenate([adj[v] for v in np.unique(tris[t1])]))
        ring[lm] = t2
    need = np.unique(np.concatenate([tris[t].ravel() for t in ring.values()]))
    index = {v: k for k, v in enumerate(need)}
    uv = np.zeros((n, len(need), 2))
    depth = np.zeros((n, len(need)))
    scale = np.zeros(n)
    for r, (p, dep, s) in enumerate(projected_meshes(model, rig, d, need)):
        uv[r], depth[r], scale[r] = p, dep, s
    obs = d["obs_landmarks"].astype(np.float64)
    vertices = np.zeros((N_LANDMARKS, 3), np.int32)
    weights = np.zeros((N_LANDMARKS, 3), np.float32)
    for lm in range(N_LANDMARKS):
        best_c, best_w, best_t = np.inf, None, None
        for t in ring[lm]:
            cols = [index[v] for v in tris[t]]
            w, c = _refine(uv[:, cols], obs[:, lm, :2], scale)
            if c < best_c:
                best_c, best_w, best_t = c, w, t
        vertices[lm] = tris[best_t]
        weights[lm] = best_w
    # residuals and the z relation
    cols = np.vectorize(index.get)(vertices)
    pred_uv = (uv[:, cols] * weights[None, ..., None]).sum(2)          # (R, 478, 2)
    pred_depth = (depth[:, cols] * weights[None]).sum(2)                 # (R, 478)
    err_px = np.linalg.norm(obs[..., :2] - pred_uv, axis=2)
    err_cm = err_px / scale[:, None]
    zfit = np.array([depth_fit(obs[r, :, 2], pred_depth[r], scale[r]) for r in range(n)])
    region = region_of(model, vertices, weights)
    table = {"vertices": vertices, "weights": weights, "region": region,
             "region_names": np.array(REGION_NAMES), "median_px": np.median(err_px, 0).astype(np.float32),
             "median_cm": np.median(err_cm, 0).astype(np.float32), "z_scale": np.float32(np.median(zfit[:, 0])),
             "n_renders": np.int32(n), "image_size": d["image_size"][0].astype(np.int32)}
    if verbose:
        print(f"{n} renders; residual (px) median {np.median(err_px):.2f}, mean {err_px.mean():.2f}, "
              f"p90 {np.percentile(err_px, 90):.2f}; z scale {np.median(zfit[:, 0]):.3f} "
              f"(IQR {np.percentile(zfit[:, 0], 25):.3f}-{np.percentile(zfit[:, 0], 75):.3f})")
        for k, name in enumerate(REGION_NAMES):
            m = region == k
            if m.any():
                print(f"  {name:16s} {m.sum():3d} landmarks: median {np.median(err_px[:, m]):.2f} px "
                      f"({np.median(err_cm[:, m]) * 10:.2f} mm), p90 {np.percentile(err_px[:, m], 90):.2f} px")
    return table


def load_table(path: Path = TABLE) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def main() -> None:
    table = solve()
    TABLE.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(TABLE, **table)
    print(f"wrote {TABLE} ({TABLE.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
