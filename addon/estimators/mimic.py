"""The project's own estimator ``mimic``: landmarks -> ICT expression, head rotation and identity.

The network (``training/mimic_model.py``, trained by ``training/train_mimic.py``) is committed as
``models/trained/mimic_expression.onnx`` with ``mimic_expression.json`` beside it (normalisation
constants, channel names, sha256, metrics). Per frame, ``estimate`` reads one face alone. Once a
track is finished, ``refine_track`` personalises it: the actor's identity is the median of the
per-frame identity estimates over the track, and every frame is read again with that identity
given to the network (its ``identity_hint`` input), so the coefficients describe the expression
rather than the shape of the face.

ICT's 53 channels map to ARKit's 52 by name ("_L" = the subject's left = ARKit "Left"); where
ICT splits an ARKit channel (browInnerUp, cheekPuff) the ARKit value is the mean of the two;
``tongueOut`` is not produced (NaN).
"""
from __future__ import annotations

import json
from functools import lru_cache

import numpy as np

from .. import runtime
from ..arkit import ARKIT_52, INDEX
from ..errors import ModelError
from . import Estimator, FaceObservation, register

MODEL = "trained/mimic_expression"


def normalise(landmarks: np.ndarray, rigid: np.ndarray, left: np.ndarray, right: np.ndarray):
    """(N, 478, 3) image-space landmarks -> (normalised (N, 478, 3) float32, centre (N, 3), scale (N,),
    angle (N,)): translation, in-plane rotation and scale removed using the rigid landmark ids
    (see ``training/mimic_model.py``)."""
    p = np.asarray(landmarks, np.float64)
    if p.ndim == 2:
        p = p[None]
    c = p[:, rigid].mean(1)
    d = p[:, left, :2].mean(1) - p[:, right, :2].mean(1)
    angle = np.arctan2(d[:, 1], d[:, 0])
    q = p - c[:, None]
    scale = np.sqrt((q[:, rigid] ** 2).sum(-1).mean(1))
    cs, sn = np.cos(angle)[:, None], np.sin(angle)[:, None]
    x = np.stack([cs * q[..., 0] + sn * q[..., 1], -sn * q[..., 0] + cs * q[..., 1], q[..., 2]], -1)
    return (x / scale[:, None, None]).astype(np.float32), c, scale, angle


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


def camera_rotation(rot_derolled: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """The network's de-rolled rotation R' (N, 3, 3) -> camera-space R = Rz(-theta) R'."""
    c, s = np.cos(-angle), np.sin(-angle)
    o, z = np.ones_like(c), np.zeros_like(c)
    rz = np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)
    return rz @ rot_derolled


def rotation_to_euler_batch(r: np.ndarray) -> np.ndarray:
    """(N, 3, 3) -> (N, 3) (yaw, pitch, roll) of ``R = Ry(yaw) Rx(pitch) Rz(roll)`` (``pose.rotation_to_euler``)."""
    pitch = np.arcsin(np.clip(-r[:, 1, 2], -1.0, 1.0))
    yaw = np.arctan2(r[:, 0, 2], r[:, 2, 2])
    roll = np.arctan2(r[:, 1, 0], r[:, 1, 1])
    return np.stack([yaw, pitch, roll], 1)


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
        self.rigid = np.asarray(cfg["normalisation"]["rigid"])
        self.left = np.asarray(cfg["normalisation"]["left"])
        self.right = np.asarray(cfg["normalisation"]["right"])
        self.to_arkit = ict_to_arkit_matrix(cfg["channels"])
        self.personalise = personalise and bool(cfg.get("personalise", True))
        self.produces = self.to_arkit.sum(0) > 0

    def predict(self, landmarks: np.ndarray, identity: np.ndarray | None = None, batch: int = 256) -> dict:
        """Batched reading of (N, 478, 3) landmarks: ICT ``expression`` (N, 53), camera-space
        ``rotation`` (N, 3, 3) and ``euler`` (N, 3) (yaw, pitch, roll as ``pose.py``), ``identity``
        (N, K). ``identity`` (K,) given: the personalised pass with that identity."""
        x, _, _, angle = normalise(landmarks, self.rigid, self.left, self.right)
        n = len(x)
        hint = np.zeros((n, self.k), np.float32)
        on = np.zeros((n, 1), np.float32)
        if identity is not None:
            hint[:] = np.asarray(identity, np.float32)[: self.k]
            on[:] = 1.0
        outs = [self.model(x[a:a + batch], hint[a:a + batch], on[a:a + batch]) for a in range(0, n, batch)]
        expr, rot, ident = (np.concatenate([o[i] for o in outs]) for i in range(3))
        r = camera_rotation(rot.astype(np.float64), angle)
        return {"expression": expr, "rotation": r, "euler": rotation_to_euler_batch(r), "identity": ident}

    def arkit(self, expression: np.ndarray) -> np.ndarray:
        out = (np.asarray(expression, np.float32) @ self.to_arkit).astype(np.float32)
        out[..., ~self.produces] = np.nan
        return out

    def estimate(self, face: FaceObservation) -> np.ndarray:
        return self.arkit(self.predict(face.landmarks[None])["expression"])[0]

    def track_identity(self, landmarks: np.ndarray) -> np.ndarray:
        """The actor's identity (K,): median of the per-frame estimates over the track."""
        ok = np.isfinite(landmarks).all((1, 2))
        return np.median(self.predict(landmarks[ok])["identity"], 0)

    def refine_track(self, coefficients: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
        ok = np.isfinite(landmarks).all((1, 2))
        if not self.personalise or not ok.any():
            return coefficients
        identity = self.track_identity(landmarks)
        out = np.array(coefficients, np.float32)
        out[ok] = self.arkit(self.predict(landmarks[ok], identity)["expression"])
        return out
