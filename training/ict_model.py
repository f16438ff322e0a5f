"""The ICT-FaceKit morphable face model (numpy only): neutral + identity + expression blendshapes.

``ICTModel(path)`` loads the packed ``ict_face_model.npz`` (see the PROVENANCE.md beside it):
26719 vertices in centimetres, Y up, +Z out of the face, +X towards the subject's left. A mesh
is ``neutral + identity @ identity_deltas + expression @ expression_deltas`` with 100 identity
weights (the deltas are already scaled to unit variance: ICT samples identities from N(0, 1))
and the 53 ARKit-style expression weights in ``EXPRESSIONS`` order ("_L" = the subject's left;
the extra cheekRaiser_L/R and PupilDilate_L/R shapes of the file are not used).

``mesh`` builds whole meshes (vectorised, float32, batched); ``Basis`` restricts the model to a
few points (vertices or barycentric points on triangles) for fast batched evaluation.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

DEFAULT_PATH = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "ict_facekit" / "ict_face_model.npz"

# the model's 53 expressions, in vertex_indices.json["expressions"] order ("ICT order")
EXPRESSIONS: tuple[str, ...] = (
    "browDown_L", "browDown_R", "browInnerUp_L", "browInnerUp_R", "browOuterUp_L", "browOuterUp_R",
    "cheekPuff_L", "cheekPuff_R", "cheekSquint_L", "cheekSquint_R", "eyeBlink_L", "eyeBlink_R",
    "eyeLookDown_L", "eyeLookDown_R", "eyeLookIn_L", "eyeLookIn_R", "eyeLookOut_L", "eyeLookOut_R",
    "eyeLookUp_L", "eyeLookUp_R", "eyeSquint_L", "eyeSquint_R", "eyeWide_L", "eyeWide_R",
    "jawForward", "jawLeft", "jawOpen", "jawRight", "mouthClose", "mouthDimple_L", "mouthDimple_R",
    "mouthFrown_L", "mouthFrown_R", "mouthFunnel", "mouthLeft", "mouthLowerDown_L", "mouthLowerDown_R",
    "mouthPress_L", "mouthPress_R", "mouthPucker", "mouthRight", "mouthRollLower", "mouthRollUpper",
    "mouthShrugLower", "mouthShrugUpper", "mouthSmile_L", "mouthSmile_R", "mouthStretch_L", "mouthStretch_R",
    "mouthUpperUp_L", "mouthUpperUp_R", "noseSneer_L", "noseSneer_R",
)
assert len(EXPRESSIONS) == 53
EXPRESSION_INDEX = {n: i for i, n in enumerate(EXPRESSIONS)}
N_IDENTITY = 100


def arkit_name(ict: str) -> str:
    """ARKit channel of an ICT expression ("browDown_L" -> "browDownLeft"; the split
    browInnerUp_L/R and cheekPuff_L/R map to ARKit's single browInnerUp / cheekPuff)."""
    if ict in ("browInnerUp_L", "browInnerUp_R"):
        return "browInnerUp"
    if ict in ("cheekPuff_L", "cheekPuff_R"):
        return "cheekPuff"
    if ict.endswith("_L"):
        return ict[:-2] + "Left"
    if ict.endswith("_R"):
        return ict[:-2] + "Right"
    return ict


def ict_to_arkit(expression: np.ndarray) -> np.ndarray:
    """(..., 53) ICT weights -> (..., 52) in ARKIT_52 order (merged pairs averaged; tongueOut NaN)."""
    from mimic.addon.channels import ARKIT_52, INDEX  # noqa: PLC0415 (needs the package on sys.path)
    e = np.asarray(expression, np.float32)
    out = np.zeros(e.shape[:-1] + (len(ARKIT_52),), np.float32)
    count = np.zeros(len(ARKIT_52), np.float32)
    for i, n in enumerate(EXPRESSIONS):
        j = INDEX[arkit_name(n)]
        out[..., j] += e[..., i]
        count[j] += 1
    out[..., count > 0] /= count[count > 0]
    out[..., count == 0] = np.nan
    return out


def _parse_parts(parts_json: str) -> dict[str, tuple[int, int]]:
    p = json.loads(parts_json)
    ranges: dict[str, tuple[int, int]] = {}
    for group in ("geometries", "face_areas", "eyeball_details"):
        for part in p.get(group, []):
            ranges[part["name"]] = tuple(part["vertex_range"])
    return ranges


@dataclass
class Basis:
    """The model restricted to P points: ``points(identity, expression)`` -> (..., P, 3) float32."""
    neutral: np.ndarray      # (P, 3)
    identity: np.ndarray     # (100, P, 3)
    expression: np.ndarray   # (53, P, 3)

    def points(self, identity: np.ndarray, expression: np.ndarray) -> np.ndarray:
        idw = np.asarray(identity, np.float32)
        exw = np.asarray(expression, np.float32)
        k = idw.shape[-1]
        w = np.concatenate([idw, exw], -1)
        rows = np.concatenate([self.identity[:k], self.expression]).reshape(k + len(self.expression), -1)
        out = w.reshape(-1, w.shape[-1]) @ rows
        out += self.neutral.reshape(1, -1)
        return out.reshape(w.shape[:-1] + self.neutral.shape)


class ICTModel:
    """The loaded model. Arrays are float32; ``faces`` keeps the OBJ's quads and triangles."""

    def __init__(self, path: str | Path | None = None):
        path = Path(path) if path is not None else DEFAULT_PATH
        if not path.exists():
            raise FileNotFoundError(f"ICT face model not found: {path}")
        self.path = path
        with np.load(path) as z:
            self.neutral = z["neutral"].astype(np.float32)
            self.identity_deltas = z["identity_deltas"].astype(np.float32)
            names = [str(n) for n in z["expression_names"]]
            order = [names.index(n) for n in EXPRESSIONS]
            self.expression_deltas = z["expression_deltas"][order].astype(np.float32)
            self.face_sizes = z["face_sizes"].astype(np.int32)
            self.face_indices = z["face_indices"].astype(np.int32)
            self.uv = z["uv"].astype(np.float32)
            self.uv_face_indices = z["uv_face_indices"].astype(np.int32)
            self.face_material = z["face_material"].astype(np.int32)
            self.material_names = tuple(str(n) for n in z["material_names"])
            self.landmarks68 = z["landmarks68"].astype(np.int64)
            self.parts = _parse_parts(str(z["parts_json"]))
            self.parts_json = json.loads(str(z["parts_json"]))
        self.identity_names = tuple(f"identity{i:03d}" for i in range(N_IDENTITY))
        self.expression_names = EXPRESSIONS
        self.n_vertices = len(self.neutral)
        self.face_start = np.concatenate([[0], np.cumsum(self.face_sizes)[:-1]]).astype(np.int64)
        self._tris: tuple[np.ndarray, np.ndarray] | None = None

    # -- geometry ------------------------------------------------------------------------------
    def mesh(self, identity: np.ndarray | None = None, expression: np.ndarray | None = None) -> np.ndarray:
        """Vertices (26719, 3) float32 for identity weights (K <= 100,) and expression weights (53,);
        leading batch dimensions are allowed (..., K) / (..., 53) -> (..., 26719, 3). None = zeros."""
        out = self.neutral
        if identity is not None:
            idw = np.asarray(identity, np.float32)
            k = idw.shape[-1]
            out = out + np.tensordot(idw, self.identity_deltas[:k], axes=(-1, 0))
        if expression is not None:
            exw = np.asarray(expression, np.float32)
            if exw.shape[-1] != len(EXPRESSIONS):
                raise ValueError(f"expected {len(EXPRESSIONS)} expression weights, got {exw.shape[-1]}")
            out = out + np.tensordot(exw, self.expression_deltas, axes=(-1, 0))
        return np.asarray(out, np.float32)

    def part(self, name: str) -> np.ndarray:
        """Vertex indices of a named part (``parts`` keys, e.g. "Face", "Eyeball left", "Iris left")."""
        a, b = self.parts[name]
        return np.arange(a, b + 1)

    def triangles(self) -> tuple[np.ndarray, np.ndarray]:
        """(T, 3) int32 triangles (quads split along their 0-2 diagonal) and (T,) source face index."""
        if self._tris is None:
            tris, src = [], []
            for size in (3, 4):
                f = np.nonzero(self.face_sizes == size)[0]
                idx = self.face_start[f][:, None] + np.arange(size)
                v = self.face_indices[idx]
                tris.append(v[:, [0, 1, 2]])
                src.append(f)
                if size == 4:
                    tris.append(v[:, [0, 2, 3]])
                    src.append(f)
            t, s = np.concatenate(tris), np.concatenate(src)
            order = np.argsort(s, kind="stable")
            self._tris = (t[order].astype(np.int32), s[order].astype(np.int32))
        return self._tris

    def basis(self, vertices: np.ndarray, weights: np.ndarray | None = None) -> Basis:
        """The model at P points: ``vertices`` (P,) vertex ids, or (P, k) ids with barycentric
        ``weights`` (P, k) (rows summing to 1) for points on triangles."""
        v = np.asarray(vertices)
        if v.ndim == 1:
            v, w = v[:, None], np.ones((len(v), 1), np.float32)
        else:
            w = np.asarray(weights, np.float32)

        def gather(a: np.ndarray) -> np.ndarray:   # a: (..., V, 3)
            return (a[..., v, :] * w[..., None]).sum(-2).astype(np.float32)

        return Basis(gather(self.neutral), gather(self.identity_deltas), gather(self.expression_deltas))


def eyeball_centre(vertices: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares sphere (centre, radius) through the given vertices (an eyeball's sclera)."""
    p = np.asarray(vertices[ids], np.float64)
    a = np.c_[2 * p, np.ones(len(p))]
    x = np.linalg.lstsq(a, (p * p).sum(1), rcond=None)[0]
    c = x[:3]
    return c, float(np.sqrt(x[3] + c @ c))


EYES = (("Eyeball right", "Sclera right"), ("Eyeball left", "Sclera left"))   # gaze order: right, left


class EyeRig:
    """Rigid eyeball rotation for gaze (ICT's eyeLook* shapes move only the lids).

    Each eyeball turns about its centre: the neutral mesh's sclera sphere centre moved by the mean
    identity displacement of the sclera (linear in the identity weights, so the analytic
    generator evaluates it exactly). Gaze (yaw towards the subject's left, pitch downwards)
    rotates by ``Ry(yaw) Rx(pitch)`` in the head frame.
    """

    def __init__(self, model: ICTModel):
        self.eyeballs = [model.part(e) for e, _ in EYES]
        self.sclera = [model.part(s) for _, s in EYES]
        c0 = [eyeball_centre(model.neutral, s)[0] for s in self.sclera]
        self.offset = np.array([c - model.neutral[s].mean(0) for c, s in zip(c0, self.sclera)], np.float32)
        # (2, 3) neutral centres and (100, 2, 3) identity rows of the linear centre map
        self.neutral = np.array(c0, np.float32)
        self.identity = np.stack([model.identity_deltas[:, s].mean(1) for s in self.sclera], 1).astype(np.float32)

    def centres(self, identity: np.ndarray) -> np.ndarray:
        """(..., K) identity weights -> (..., 2, 3) eyeball centres (right, left)."""
        idw = np.asarray(identity, np.float32)
        return self.neutral + np.tensordot(idw, self.identity[: idw.shape[-1]], axes=(-1, 0))

    @staticmethod
    def rotations(gaze: np.ndarray) -> np.ndarray:
        """(..., 2, 2) gaze (yaw, pitch) -> (..., 2, 3, 3) eye rotations ``Ry(yaw) Rx(pitch)``."""
        g = np.asarray(gaze, np.float64)
        cy, sy, cp, sp = np.cos(g[..., 0]), np.sin(g[..., 0]), np.cos(g[..., 1]), np.sin(g[..., 1])
        o, z = np.ones_like(cy), np.zeros_like(cy)
        ry = np.stack([np.stack([cy, z, sy], -1), np.stack([z, o, z], -1), np.stack([-sy, z, cy], -1)], -2)
        rx = np.stack([np.stack([o, z, z], -1), np.stack([z, cp, -sp], -1), np.stack([z, sp, cp], -1)], -2)
        return ry @ rx

    def apply(self, vertices: np.ndarray, identity: np.ndarray, gaze: np.ndarray) -> np.ndarray:
        """Rotate the eyeball vertices of one mesh (V, 3) in place for ``gaze`` (2, 2); returns it."""
        c = self.centres(identity)
        r = self.rotations(gaze)
        for k, ids in enumerate(self.eyeballs):
            vertices[ids] = (vertices[ids] - c[k]) @ r[k].T.astype(np.float32) + c[k]
        return vertices
