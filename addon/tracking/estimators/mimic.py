"""The project's own estimator ``mimic``: landmarks -> ICT expression, head rotation and identity.

The network (``training/mimic_model.py``, trained by ``training/train_mimic.py``) is committed as
``models/trained/mimic_expression.onnx`` with ``mimic_expression.json`` beside it (normalisation
constants, channel names, sha256, metrics). Per frame, ``estimate`` reads one face alone. Once a
track is finished, ``refine_track`` personalises it: the actor's identity is the median of the
per-frame identity estimates over the track, and every frame is read again with that identity
given to the network (its ``identity_hint`` input), so the coefficients describe the expression
rather than the shape of the face; the track's coefficients are then filtered over time with
the short centred kernel recorded in the JSON (``smoothing``; chosen by the training script on
synthetic sequences, ``[1]`` = none).

ICT's 53 channels map to ARKit's 52 by name ("_L" = the subject's left = ARKit "Left"); where
ICT splits an ARKit channel (browInnerUp, cheekPuff) the ARKit value is the mean of the two;
``tongueOut`` is not produced (NaN).
"""
from __future__ import annotations

import json
from functools import lru_cache

import numpy as np

from ... import runtime
from ...channels import ARKIT_52, INDEX
from ...errors import ModelError
from . import Estimator, FaceObservation, register

MODEL = "trained/mimic_expression"


def camera_space(landmarks: np.ndarray, z_scale: float = 1.0) -> np.ndarray:
    """Image landmarks (x right, y down, z like x, smaller = nearer) -> right-handed camera-like
    axes (x right, y up, z towards the camera), z divided by the landmark model's depth scale."""
    p = np.asarray(landmarks, np.float64)
    return np.stack([p[..., 0], -p[..., 1], -p[..., 2] / z_scale], -1)


def normalise(landmarks: np.ndarray, rigid: np.ndarray, reference: np.ndarray, z_scale: float = 1.0):
    """Frontalise (N, 478, 3) image landmarks: a 3-D similarity (Umeyama) of the ``reference``
    points (the ICT neutral face at the ``rigid`` landmarks, head frame, cm) onto the observed rigid
    landmarks, ``p = s R ref + t``, undone for all 478 points.

    Returns (points (N, 478, 3) float32 in the head frame (cm, frontal), R (N, 3, 3) the fitted
    head rotation (camera space, head -> camera), s (N,) pixels per cm, t (N, 3))."""
    p = camera_space(landmarks, z_scale)
    if p.ndim == 2:
        p = p[None]
    ref = np.asarray(reference, np.float64)
    dst = p[:, rigid]
    mu_s, mu_d = ref.mean(0), dst.mean(1)
    a, b = ref - mu_s, dst - mu_d[:, None]
    cov = np.einsum("npi,pj->nij", b, a) / len(ref)
    u, sig, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(u) * np.linalg.det(vt))
    u[:, :, 2] *= d[:, None]
    sig[:, 2] *= d
    r = u @ vt
    s = sig.sum(1) / (a * a).sum(1).mean()
    t = mu_d - s[:, None] * np.einsum("nij,j->ni", r, mu_s)
    head = np.einsum("npi,nij->npj", p - t[:, None], r) / s[:, None, None]
    return head.astype(np.float32), r, s, t


def ict_to_arkit_matrix(ict_names) -> np.ndarray:
    """(53, 52) matrix taking ICT weights to ARKit channels (split pairs averaged)."""
    m = np.zeros((len(ict_names), len(ARKIT_52)), np.float32)
    for i, n in enumerate(ict_names):
        base = n[:-2] if n.endswith(("_L", "_R")) else n
        side = {"_L": "Left", "_R": "Right"}.get(n[-2:], "")
        name = base + side if base + side in INDEX else base
        if name not in INDEX:
            raise ModelError(f"ICT channel {n} has no ARKit counterpart")
        m[i, INDEX[name]] = 1.0
    m /= np.maximum(m.sum(0, keepdims=True), 1.0)
    return m


def rotation_to_euler_batch(r: np.ndarray) -> np.ndarray:
    """(N, 3, 3) -> (N, 3) (yaw, pitch, roll) of ``R = Ry(yaw) Rx(pitch) Rz(roll)`` (``pose.rotation_to_euler``)."""
    pitch = np.arcsin(np.clip(-r[:, 1, 2], -1.0, 1.0))
    yaw = np.arctan2(r[:, 0, 2], r[:, 2, 2])
    roll = np.arctan2(r[:, 1, 0], r[:, 1, 1])
    return np.stack([yaw, pitch, roll], 1)


def smooth(values: np.ndarray, kernel) -> np.ndarray:
    """Centred temporal filter of (T, C) values along T (edges padded by repetition); NaN columns stay NaN."""
    k = np.asarray(kernel, np.float64)
    if len(k) <= 1 or len(values) < 2:
        return values
    k = k / k.sum()
    h = len(k) // 2
    v = np.asarray(values, np.float64)
    pad = np.concatenate([np.repeat(v[:1], h, 0), v, np.repeat(v[-1:], h, 0)])
    out = sum(k[i] * pad[i:i + len(v)] for i in range(len(k)))
    return out.astype(np.float32)


@lru_cache(maxsize=1)
def _config() -> dict:
    path = runtime.model_path(MODEL).with_suffix(".json")
    if not path.exists():
        raise ModelError(f"the mimic model's settings are missing ({path})")
    return json.loads(path.read_text())


@register("mimic")
class MimicEstimator(Estimator):
    name = "mimic"
    description = "Mimic's own landmark network (ICT expression model; identity estimated per track)"

    def __init__(self, personalise: bool = True):
        cfg = _config()
        self.model = runtime.load(MODEL)
        self.k = int(cfg["k_identity"])
        norm = cfg["normalisation"]
        self.rigid = np.asarray(norm["rigid"])
        self.reference = np.asarray(norm["reference"], np.float64)
        self.z_scale = float(norm["z_scale"])
        self.to_arkit = ict_to_arkit_matrix(cfg["channels"])
        self.personalise = personalise and bool(cfg.get("personalise", True))
        self.produces = self.to_arkit.sum(0) > 0
        self.smoothing = list(cfg.get("smoothing", [1.0]))

    def _run(self, landmarks: np.ndarray, identity: np.ndarray | None, batch: int = 256):
        """Normalised network outputs: (expression (N, 53), rotation correction, identity, fitted rotation)."""
        x, r_fit, _, _ = normalise(landmarks, self.rigid, self.reference, self.z_scale)
        n = len(x)
        hint = np.zeros((n, self.k), np.float32)
        on = np.zeros((n, 1), np.float32)
        if identity is not None:
            hint[:] = np.asarray(identity, np.float32)[: self.k]
            on[:] = 1.0
        if n <= batch:
            expr, rot, ident = self.model(x, hint, on)
        else:
            outs = [self.model(x[a:a + batch], hint[a:a + batch], on[a:a + batch]) for a in range(0, n, batch)]
            expr, rot, ident = (np.concatenate([o[i] for o in outs]) for i in range(3))
        return expr, rot, ident, r_fit

    def predict(self, landmarks: np.ndarray, identity: np.ndarray | None = None, batch: int = 256) -> dict:
        """Batched reading of (N, 478, 3) landmarks: ICT ``expression`` (N, 53), camera-space
        ``rotation`` (N, 3, 3) and ``euler`` (N, 3) (yaw, pitch, roll as ``pose.py``), ``identity``
        (N, K). ``identity`` (K,) given: the personalised pass with that identity."""
        expr, rot, ident, r_fit = self._run(landmarks, identity, batch)
        r = r_fit @ rot.astype(np.float64)          # the network refines the fitted rotation
        return {"expression": expr, "rotation": r, "euler": rotation_to_euler_batch(r), "identity": ident}

    def arkit(self, expression: np.ndarray) -> np.ndarray:
        out = (np.asarray(expression, np.float32) @ self.to_arkit).astype(np.float32)
        out[..., ~self.produces] = np.nan
        return out

    def estimate(self, face: FaceObservation) -> np.ndarray:
        return self.arkit(self._run(face.landmarks[None], None)[0])[0]      # per frame: expression only

    def track_identity(self, landmarks: np.ndarray) -> np.ndarray:
        """The actor's identity (K,): median of the per-frame estimates over the track."""
        ok = np.isfinite(landmarks).all((1, 2))
        return np.median(self.predict(landmarks[ok])["identity"], 0)

    def refine_track(self, coefficients: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
        ok = np.isfinite(landmarks).all((1, 2))
        if not ok.any():
            return coefficients
        if not self.personalise:
            out = np.array(coefficients, np.float32)
            out[ok] = self.arkit(smooth(self.predict(landmarks[ok])["expression"], self.smoothing))
            return out
        identity = self.track_identity(landmarks)
        out = np.array(coefficients, np.float32)
        out[ok] = self.arkit(smooth(self.predict(landmarks[ok], identity)["expression"], self.smoothing))
        return out
