"""A trained ``cyclegan`` model folder and its inference (bpy-free, onnxruntime only; issue 10).

A model folder (written by ``training/cyclegan/train.py``, made by ``cli.py character train-cyclegan``)
holds:

- ``generator.onnx``: the generator G_A→B, human face crop (N, 3, S, S) in [-1, 1] → position map
  (N, 3, S, S) in network units (times ``map_scale``: the map's values, displacement / diagonal);
- ``character.npz``: the character's position-map codec (``PositionMap.arrays``), the controls'
  ``keys``, slider ``ranges`` and displacement ``basis`` (C, V, 3) per unit of value, and its
  ``landmark_ids``;
- ``cyclegan.json``: what was trained on what (sizes, ``map_scale``, the crop's layout, the
  generator's sha256, metrics);
- ``model_card.md``, ``previews/`` and the resumable ``checkpoint.pt`` (training only).

``CycleganModel`` runs the generator, decodes maps to vertices and projects the vertices onto the
controls (``project``: least squares on the displacement basis, every value within its slider
range, so non-negative for the usual 0..1 shape keys).
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from ...errors import InputError, ModelError
from . import crops as C
from .posmap import PositionMap

FORMAT = "mimic-cyclegan-model"
VERSION = 1
META, GENERATOR, CHARACTER, CARD = "cyclegan.json", "generator.onnx", "character.npz", "model_card.md"


def missing_files(folder) -> list[str]:
    """The files a finished model folder needs (``META``, ``GENERATOR``, ``CHARACTER``) that ``folder`` lacks."""
    return [n for n in (META, GENERATOR, CHARACTER) if not (Path(folder) / n).is_file()]


def flipped(triangles: np.ndarray, mesh: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(N, T) bool: triangle t of mesh n (N, V, 3) has its normal against the one on ``reference`` (N, V, 3)."""
    tri = np.asarray(triangles)

    def normals(v):
        return np.cross(v[:, tri[:, 1]] - v[:, tri[:, 0]], v[:, tri[:, 2]] - v[:, tri[:, 0]])
    return (normals(mesh) * normals(reference)).sum(2) < 0


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def box_least_squares(gram: np.ndarray, rhs: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                      sweeps: int = 200, tol: float = 1e-9) -> np.ndarray:
    """(N, C) minimisers of ``0.5 w'Gw - b'w`` with ``lo <= w <= hi`` for each row ``b`` of ``rhs``
    (N, C), by exact coordinate descent (vectorised over rows; converges for G positive
    semi-definite, the Gram matrix of a least-squares problem)."""
    g = np.asarray(gram, np.float64)
    b = np.atleast_2d(np.asarray(rhs, np.float64))
    lo = np.asarray(lo, np.float64)
    hi = np.asarray(hi, np.float64)
    diag = np.maximum(np.diag(g), 1e-12)
    w = np.clip(np.zeros_like(b), lo, hi)
    for _ in range(sweeps):
        change = 0.0
        for k in range(g.shape[0]):
            grad = w @ g[:, k] - b[:, k]
            new = np.clip(w[:, k] - grad / diag[k], lo[k], hi[k])
            change = max(change, float(np.abs(new - w[:, k]).max(initial=0.0)))
            w[:, k] = new
        if change < tol:
            break
    return w


class CycleganModel:
    """A model folder opened for inference (``load``)."""

    def __init__(self, folder: Path, meta: dict, codec: PositionMap, keys: list[str], ranges: np.ndarray,
                 basis: np.ndarray, landmark_ids: np.ndarray, threads: int = 1):
        import onnxruntime as ort
        self.library: np.ndarray | None = None      # (K, C) the library poses (``load`` fills it)
        self._decoded: tuple | None = None          # the codec's error per control, its decoded basis (lazy)
        self.folder, self.meta, self.codec = folder, meta, codec
        self.keys, self.ranges, self.basis, self.landmark_ids = keys, ranges, basis, landmark_ids
        self.size = int(meta["map_size"])
        self.crop_size = int(meta.get("crop_size", self.size))
        self.map_scale = float(meta["map_scale"])
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(threads)
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        self.session = ort.InferenceSession(str(folder / GENERATOR), opts, providers=["CPUExecutionProvider"])
        self.input_name = self.session.get_inputs()[0].name
        a = basis.reshape(len(keys), -1).astype(np.float64)
        self._a = a
        self._gram = a @ a.T

    @classmethod
    def load(cls, folder, threads: int = 1) -> "CycleganModel":
        folder = Path(folder)
        if not folder.is_dir():
            raise InputError(f"cyclegan model folder not found: {folder} (train one: cli.py character "
                             f"train-cyclegan --blend B --target OBJ --video V --out {folder})")
        missing = missing_files(folder)
        if missing:
            raise InputError(f"{folder} is not a finished cyclegan model: {', '.join(missing)} missing "
                             f"(training still running, or stopped before its export?)")
        try:
            meta = json.loads((folder / META).read_text())
        except (OSError, ValueError) as exc:
            raise InputError(f"{folder / META} is not readable ({exc})") from None
        if meta.get("format") != FORMAT:
            raise InputError(f"{folder / META} is not a Mimic cyclegan model")
        if meta.get("generator_sha256") and sha256(folder / GENERATOR) != meta["generator_sha256"]:
            raise ModelError(f"{folder / GENERATOR} does not match the sha256 in {META}: export it again")
        with np.load(folder / CHARACTER, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        codec = PositionMap.from_arrays(data)
        model = cls(folder, meta, codec, [str(k) for k in data["keys"]], np.asarray(data["ranges"], np.float64),
                    np.asarray(data["basis"], np.float32), np.asarray(data["landmark_ids"], np.int64), threads)
        library = data.get("pose_values")
        if library is None and (folder / "data.npz").is_file():     # a model exported before they were kept
            with np.load(folder / "data.npz", allow_pickle=False) as z:
                library = z["pose_values"] if "pose_values" in z.files else None
        model.library = None if library is None else np.asarray(library, np.float64)
        return model

    @property
    def character(self) -> str:
        return str(self.meta.get("character", ""))

    def maps(self, crops: np.ndarray, batch: int = 16) -> np.ndarray:
        """(N, S, S, 3) float32 position-map values of (N, s, s, 3) uint8 RGB face crops."""
        x = C.to_network(crops)
        out = []
        for i in range(0, len(x), batch):
            y = self.session.run(None, {self.input_name: x[i:i + batch]})[0]
            out.append(y.transpose(0, 2, 3, 1) * self.map_scale)
        return np.concatenate(out) if out else np.zeros((0, self.size, self.size, 3), np.float32)

    def _decoded_basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(error (C, V, 3), decoded basis (C, 3V), its Gram matrix): per unit of each control, its basis
        displacement minus that displacement encoded into a map and decoded again, and what remains of
        the basis after the round trip. The codec is linear in the displacement, so any rig mesh's error
        is the values' blend of these (measured to 1e-9). Computed once, on first use."""
        if self._decoded is None:
            n, basis = self.codec.neutral, self.basis.astype(np.float64)
            err = np.stack([b - (self.codec.decode(self.codec.encode(n + b)) - n) for b in basis])
            a = (basis - err).reshape(len(self.keys), -1)
            self._decoded = (err, a, a @ a.T)
        return self._decoded

    def vertices(self, maps: np.ndarray, corrected: bool = True) -> np.ndarray:
        """(N, V, 3) object-space positions decoded from (N, S, S, 3) maps. ``corrected``: plus the codec's
        own round-trip error at the nearest mesh the rig makes (``project``): a map of a rig pose decodes
        to exactly that pose (without it, the codec's sub-texel error folds the smallest triangles, the
        koala's eyelids); what the network puts outside the rig's span is kept as decoded."""
        raw = np.stack([self.codec.decode(m) for m in maps]) if len(maps) else \
            np.zeros((0, *self.codec.neutral.shape))
        if not corrected or not len(raw) or not len(self.basis):
            return raw
        # the values whose *decoded* blend comes nearest (a rig pose's map gives back exactly its values)
        err, a, gram = self._decoded_basis()
        d = (raw - self.codec.neutral[None]).reshape(len(raw), -1)
        v = box_least_squares(gram, d @ a.T, self.ranges[:, 0], self.ranges[:, 1])
        return raw + np.einsum("nc,cvj->nvj", v, err)

    def project(self, positions: np.ndarray, keep: np.ndarray | None = None) -> np.ndarray:
        """(N, C) control values whose blend of the basis comes nearest (least squares over every
        vertex) to each of (N, V, 3) positions, each within its slider range; ``keep`` (C,) bool: only
        those controls move (the others stay at 0, or the nearest end of their range)."""
        d = (np.asarray(positions, np.float64) - self.codec.neutral[None]).reshape(len(positions), -1)
        lo, hi = self.ranges[:, 0].copy(), self.ranges[:, 1].copy()
        if keep is not None:
            rest = np.clip(0.0, lo, hi)
            lo = np.where(keep, lo, rest)
            hi = np.where(keep, hi, rest)
        return box_least_squares(self._gram, d @ self._a.T, lo, hi)

    def nearest_library(self, values: np.ndarray) -> np.ndarray:
        """(N, C) per row the library pose (``library``: the poses domain B was made of) whose rig mesh is
        nearest over every vertex (the basis' Gram quadratic form; both are blends of the basis)."""
        lib, g = self.library, self._gram
        q = np.einsum("kc,cd,kd->k", lib, g, lib)
        v = np.asarray(values, np.float64)
        d = np.einsum("nc,cd,nd->n", v, g, v)[:, None] - 2 * v @ g @ lib.T + q[None]
        return lib[np.argmin(d, 1)]

    def folds(self, values: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """(N,) triangles of the rig mesh at ``values`` whose normal points against the one at ``reference``."""
        return flipped(self.codec.mesh.triangle_vertices, self.reconstruct(values), self.reconstruct(reference)).sum(1)

    def unfold(self, values: np.ndarray, keep: np.ndarray | None = None, steps: int = 8) -> tuple[np.ndarray, int]:
        """Control values without folded triangles: a frame whose rig mesh turns a triangle over against
        the nearest library pose's (a combination the library has no near pose of: the koala's eyes shut
        with both brows fully down) is moved towards that pose, the least share of the way (of ``steps``)
        that unfolds it (``keep``: only those controls move). Returns (values, frames that folded);
        unchanged without a stored library."""
        v = np.asarray(values, np.float64).copy()
        if self.library is None or not len(v):
            return v, 0
        near = self.nearest_library(v)
        if keep is not None:
            near = np.where(np.asarray(keep, bool)[None], near, v)
        bad = np.flatnonzero(self.folds(v, near) > 0)
        for i in bad:
            for t in np.arange(1, steps + 1) / steps:
                w = v[i] + t * (near[i] - v[i])
                if self.folds(w[None], near[i][None])[0] == 0:
                    v[i] = w
                    break
        return v, int(len(bad))

    def solve_maps(self, maps: np.ndarray, keep: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, int]:
        """(vertices (N, V, 3), control values (N, C), frames unfolded) of (N, S, S, 3) maps: decoded
        (``vertices``), projected (``project``), unfolded (``unfold``; the vertices follow the values' change)."""
        verts = self.vertices(maps)
        values = self.project(verts, keep)
        fixed, folded = self.unfold(values, keep)
        if folded:
            verts = verts + self.reconstruct(fixed) - self.reconstruct(values)
        return verts, fixed, folded

    def reconstruct(self, values: np.ndarray) -> np.ndarray:
        """(N, V, 3) positions of control values (N, C) through the linear basis."""
        v = np.asarray(values, np.float64)
        return self.codec.neutral[None] + np.einsum("nc,cvj->nvj", v, self.basis.astype(np.float64))
