"""Parameter distributions and the camera model shared by the ICT renders and the analytic generator.

Everything here is numpy only and deterministic given a ``numpy.random.Generator``.

Conventions (the same as ``addon/tracking/pose.py``):

- head frame = the ICT model frame: centimetres, +x the subject's left, +y up, +z out of the face;
- camera space: x right, y up, camera at the origin looking along -z;
- ``rotation`` = (yaw, pitch, roll) radians, ``R = Ry(yaw) Rx(pitch) Rz(roll)``; a camera-space
  point is ``R @ p_head + translation`` (``translation``: the ICT origin in camera space, cm, z < 0);
  yaw > 0 turns the face to the subject's left (nose to image right), pitch > 0 chin down,
  roll > 0 tilts the head towards the subject's right shoulder (image-right side goes up);
- image pixels: x right, y down, pixel centres at integers (OpenCV); a camera-space point
  projects to ``u = cx + f x / (-z)``, ``v = cy - f y / (-z)`` with ``cx = W / 2 - 0.5``;
- gaze per eye (right, left) x (yaw, pitch): yaw towards the subject's left, pitch downwards,
  as ``pose.HeadPose.gaze``; the ICT eyeLook* weights are tied to it (``gaze_to_expression``).
"""
from __future__ import annotations

import numpy as np

from .ict_model import EXPRESSION_INDEX as EI
from .ict_model import EXPRESSIONS, N_IDENTITY

YAW_MAX, PITCH_MAX, ROLL_MAX = np.radians(45.0), np.radians(25.0), np.radians(15.0)
GAZE_H = np.radians(30.0)   # eyeLookIn/Out = 1 <-> 30 degrees
GAZE_V = np.radians(25.0)   # eyeLookUp/Down = 1 <-> 25 degrees
DISTANCE_CM = (45.0, 200.0)   # camera to the face centre, log-uniform
FACE_FRACTION = (0.30, 0.65)  # ear-to-ear head width (15 cm) as a fraction of the image width
HEAD_WIDTH_CM = 15.0
FACE_CENTRE = np.array([0.0, 1.0, 9.0])   # head frame, cm: between the eyes and the mouth
IDENTITY_CLIP = 3.0


def euler_to_rotation(yaw, pitch, roll) -> np.ndarray:
    """``Ry(yaw) Rx(pitch) Rz(roll)`` for scalars -> (3, 3) or arrays (N,) -> (N, 3, 3)."""
    y, p, r = (np.asarray(a, np.float64) for a in (yaw, pitch, roll))
    cy, sy, cp, sp, cr, sr = np.cos(y), np.sin(y), np.cos(p), np.sin(p), np.cos(r), np.sin(r)
    o, z = np.ones_like(y), np.zeros_like(y)
    ry = np.stack([np.stack([cy, z, sy], -1), np.stack([z, o, z], -1), np.stack([-sy, z, cy], -1)], -2)
    rx = np.stack([np.stack([o, z, z], -1), np.stack([z, cp, -sp], -1), np.stack([z, sp, cp], -1)], -2)
    rz = np.stack([np.stack([cr, -sr, z], -1), np.stack([sr, cr, z], -1), np.stack([z, z, o], -1)], -2)
    return ry @ rx @ rz


def project(points_cam: np.ndarray, focal, width, height) -> np.ndarray:
    """Camera-space (..., P, 3) -> image (..., P, 3): x, y px and depth (cm, positive, -z)."""
    p = np.asarray(points_cam, np.float64)
    f = np.asarray(focal, np.float64)[..., None]
    d = -p[..., 2]
    u = (np.asarray(width, np.float64)[..., None] / 2 - 0.5) + f * p[..., 0] / d
    v = (np.asarray(height, np.float64)[..., None] / 2 - 0.5) - f * p[..., 1] / d
    return np.stack([u, v, d], -1)


# -- identity, pose, camera --------------------------------------------------------------------
def sample_identity(rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
    return np.clip(rng.standard_normal(N_IDENTITY) * scale, -IDENTITY_CLIP, IDENTITY_CLIP).astype(np.float32)


def sample_pose(rng: np.random.Generator) -> np.ndarray:
    return np.array([rng.uniform(-YAW_MAX, YAW_MAX), rng.uniform(-PITCH_MAX, PITCH_MAX),
                     rng.uniform(-ROLL_MAX, ROLL_MAX)], np.float64)


def sample_camera(rng: np.random.Generator, size: int, rotation: np.ndarray) -> dict:
    """Focal length (px) and head translation (cm) for a square ``size`` image.

    The camera-to-head distance is log-uniform in ``DISTANCE_CM``; the focal length then makes the
    head (15 cm ear to ear) span ``FACE_FRACTION`` of the image width, and the face centre
    (``FACE_CENTRE``, head frame) lands within +-10 % of the image centre.
    """
    dist = float(np.exp(rng.uniform(*np.log(DISTANCE_CM))))
    frac = rng.uniform(*FACE_FRACTION)
    focal = frac * size * dist / HEAD_WIDTH_CM
    off = rng.uniform(-0.10, 0.10, 2) * size * dist / focal
    r = euler_to_rotation(*rotation)
    translation = np.array([off[0], off[1], -dist]) - r @ FACE_CENTRE
    hfov = float(np.degrees(2 * np.arctan(size / (2 * focal))))
    return {"focal": float(focal), "hfov_deg": hfov, "translation": translation}


# -- expressions -------------------------------------------------------------------------------
def _pair(name: str) -> tuple[int, int] | tuple[int]:
    if name + "_L" in EI:
        return EI[name + "_L"], EI[name + "_R"]
    return (EI[name],)


# templates: (probability weight, main channel, [(companion, probability, relative amplitude range)])
TEMPLATES: list[tuple[float, str, list[tuple[str, float, tuple[float, float]]]]] = [
    (1.5, "eyeBlink", []),
    (1.0, "eyeSquint", [("cheekSquint", 0.4, (0.2, 0.8))]),
    (0.8, "eyeWide", [("browInnerUp", 0.5, (0.3, 1.0)), ("browOuterUp", 0.5, (0.3, 1.0))]),
    (1.0, "browDown", [("eyeSquint", 0.3, (0.2, 0.7)), ("noseSneer", 0.2, (0.2, 0.6))]),
    (1.0, "browInnerUp", [("browOuterUp", 0.3, (0.2, 0.8))]),
    (0.8, "browOuterUp", [("browInnerUp", 0.5, (0.3, 1.0))]),
    (2.0, "jawOpen", [("mouthLowerDown", 0.5, (0.2, 0.9)), ("mouthUpperUp", 0.25, (0.2, 0.7)),
                      ("mouthStretch", 0.25, (0.2, 0.8)), ("mouthFunnel", 0.2, (0.2, 0.8)),
                      ("mouthClose", 0.15, (0.2, 0.9)), ("browInnerUp", 0.15, (0.2, 0.8))]),
    (0.6, "jawLateral", [("jawOpen", 0.4, (0.1, 0.5))]),
    (0.4, "jawForward", [("jawOpen", 0.4, (0.1, 0.5))]),
    (1.8, "mouthSmile", [("cheekSquint", 0.5, (0.2, 0.9)), ("eyeSquint", 0.4, (0.2, 0.7)),
                         ("mouthUpperUp", 0.2, (0.1, 0.5)), ("mouthDimple", 0.2, (0.2, 0.7)),
                         ("jawOpen", 0.3, (0.1, 0.5))]),
    (1.0, "mouthFrown", [("mouthShrugLower", 0.3, (0.2, 0.8)), ("browDown", 0.2, (0.2, 0.7)),
                         ("mouthStretch", 0.2, (0.2, 0.6))]),
    (0.6, "mouthDimple", []),
    (0.7, "mouthStretch", [("jawOpen", 0.3, (0.1, 0.5))]),
    (1.0, "mouthPucker", [("mouthFunnel", 0.3, (0.2, 0.7))]),
    (0.8, "mouthFunnel", [("jawOpen", 0.5, (0.1, 0.5))]),
    (0.7, "mouthLateral", []),
    (0.7, "mouthRoll", []),
    (0.7, "mouthShrug", []),
    (0.7, "mouthPress", [("mouthRollLower", 0.2, (0.2, 0.6))]),
    (0.6, "mouthLowerDown", [("jawOpen", 0.4, (0.1, 0.4))]),
    (0.6, "mouthUpperUp", [("noseSneer", 0.3, (0.2, 0.6))]),
    (0.6, "cheekPuff", []),
    (0.7, "noseSneer", [("mouthUpperUp", 0.4, (0.2, 0.7)), ("browDown", 0.3, (0.2, 0.6))]),
    (0.4, "cheekSquint", []),
]
_TEMPLATE_P = np.array([t[0] for t in TEMPLATES])
_TEMPLATE_P /= _TEMPLATE_P.sum()
N_GROUPS_P = np.array([0.10, 0.25, 0.30, 0.20, 0.15])   # P(0..4 templates)
# channels that cannot both be on: keep the larger
EXCLUSIVE = [("jawLeft", "jawRight"), ("mouthLeft", "mouthRight"), ("eyeBlink_L", "eyeWide_L"),
             ("eyeBlink_R", "eyeWide_R"), ("mouthPucker", "mouthStretch_L"), ("mouthPucker", "mouthStretch_R"),
             ("mouthPucker", "mouthSmile_L"), ("mouthPucker", "mouthSmile_R"), ("mouthSmile_L", "mouthFrown_L"),
             ("mouthSmile_R", "mouthFrown_R"), ("cheekPuff_L", "mouthFunnel"), ("cheekPuff_R", "mouthFunnel")]
GAZE_CHANNELS = [EI[n] for n in EXPRESSIONS if n.startswith("eyeLook")]


def _set_bilateral(e: np.ndarray, rng: np.random.Generator, name: str, amp: float, one_sided_p: float = 0.15):
    if name == "jawLateral":
        e[EI["jawLeft" if rng.random() < 0.5 else "jawRight"]] = max(e[EI["jawLeft"]], amp * 0.8)
        return
    if name == "mouthLateral":
        e[EI["mouthLeft" if rng.random() < 0.5 else "mouthRight"]] = amp
        return
    if name == "mouthRoll":
        which = rng.integers(3)
        for k, n in enumerate(("mouthRollLower", "mouthRollUpper")):
            if which == 2 or which == k:
                e[EI[n]] = max(e[EI[n]], amp * rng.uniform(0.7, 1.0))
        return
    if name == "mouthShrug":
        which = rng.integers(3)
        for k, n in enumerate(("mouthShrugLower", "mouthShrugUpper")):
            if which == 2 or which == k:
                e[EI[n]] = max(e[EI[n]], amp * rng.uniform(0.7, 1.0))
        return
    ids = _pair(name)
    if len(ids) == 1:
        e[ids[0]] = max(e[ids[0]], amp)
        return
    if rng.random() < one_sided_p:
        side = rng.integers(2)
        vals = (amp, amp * rng.uniform(0.0, 0.3)) if side == 0 else (amp * rng.uniform(0.0, 0.3), amp)
    else:
        s = np.clip(rng.normal(0, 0.12), -0.4, 0.4)
        vals = (amp * (1 + s), amp * (1 - s))
    for i, v in zip(ids, vals):
        e[i] = max(e[i], v)


def sample_expression(rng: np.random.Generator, n_groups_p: np.ndarray = N_GROUPS_P,
                      extra_p: float = 0.3) -> np.ndarray:
    """A sparse, co-activated mixture (53,) in [0, 1] without gaze channels (see ``sample_gaze``)."""
    e = np.zeros(len(EXPRESSIONS), np.float64)
    k = rng.choice(len(n_groups_p), p=n_groups_p / n_groups_p.sum())
    for t in rng.choice(len(TEMPLATES), size=k, replace=False, p=_TEMPLATE_P):
        _, main, companions = TEMPLATES[t]
        amp = rng.uniform(0.25, 1.0)
        _set_bilateral(e, rng, main, amp, one_sided_p=0.1 if main == "eyeBlink" else 0.15)
        for comp, p, (lo, hi) in companions:
            if rng.random() < p:
                _set_bilateral(e, rng, comp, amp * rng.uniform(lo, hi))
    if rng.random() < extra_p:   # a few weak, uncorrelated channels
        pool = [i for i in range(len(EXPRESSIONS)) if i not in GAZE_CHANNELS]
        for i in rng.choice(pool, size=rng.integers(1, 4), replace=False):
            e[i] = max(e[i], rng.uniform(0.0, 0.35))
    if e[EI["mouthClose"]] > e[EI["jawOpen"]]:
        e[EI["mouthClose"]] = e[EI["jawOpen"]]
    return resolve_exclusive(e)


def resolve_exclusive(e: np.ndarray) -> np.ndarray:
    e = np.clip(e, 0.0, 1.0)
    for a, b in EXCLUSIVE:
        i, j = EI[a], EI[b]
        if e[i] > 0 and e[j] > 0:
            e[j if e[i] >= e[j] else i] = 0.0
    return e.astype(np.float32)


def sample_gaze(rng: np.random.Generator) -> np.ndarray:
    """(2, 2) per eye (right, left) x (yaw, pitch) radians: conjugate gaze with a little vergence."""
    if rng.random() < 0.35:
        return np.zeros((2, 2))
    yaw = rng.uniform(-GAZE_H, GAZE_H) * rng.choice([0.0, 1.0], p=[0.25, 0.75])
    pitch = rng.uniform(-GAZE_V, GAZE_V) * rng.choice([0.0, 1.0], p=[0.4, 0.6])
    verg = abs(rng.normal(0, np.radians(2.0)))
    return np.array([[yaw + verg, pitch], [yaw - verg, pitch]])


def gaze_to_expression(gaze: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Write the eyeLook* channels of ``e`` (53,) that correspond to ``gaze`` (2, 2) (copy)."""
    e = np.array(e, np.float32)
    for k, side in enumerate("RL"):
        yaw, pitch = gaze[k]
        towards_out = -yaw if side == "R" else yaw        # out = away from the nose
        e[EI[f"eyeLookOut_{side}"]] = np.clip(max(towards_out, 0) / GAZE_H, 0, 1)
        e[EI[f"eyeLookIn_{side}"]] = np.clip(max(-towards_out, 0) / GAZE_H, 0, 1)
        e[EI[f"eyeLookDown_{side}"]] = np.clip(max(pitch, 0) / GAZE_V, 0, 1)
        e[EI[f"eyeLookUp_{side}"]] = np.clip(max(-pitch, 0) / GAZE_V, 0, 1)
    return e


def expression_to_gaze(e: np.ndarray) -> np.ndarray:
    """Inverse of ``gaze_to_expression`` for (..., 53) -> (..., 2, 2)."""
    e = np.asarray(e, np.float64)
    out = np.zeros(e.shape[:-1] + (2, 2))
    for k, side in enumerate("RL"):
        towards_out = (e[..., EI[f"eyeLookOut_{side}"]] - e[..., EI[f"eyeLookIn_{side}"]]) * GAZE_H
        out[..., k, 0] = -towards_out if side == "R" else towards_out
        out[..., k, 1] = (e[..., EI[f"eyeLookDown_{side}"]] - e[..., EI[f"eyeLookUp_{side}"]]) * GAZE_V
    return out


def sample_frame(rng: np.random.Generator, size: int, neutral: bool = False) -> dict:
    """One independent sample: identity, expression (with gaze channels), gaze, pose, camera."""
    identity = sample_identity(rng)
    if neutral:
        expression, gaze = np.zeros(len(EXPRESSIONS), np.float32), np.zeros((2, 2))
    else:
        gaze = sample_gaze(rng)
        expression = gaze_to_expression(gaze, sample_expression(rng))
    rotation = sample_pose(rng) * (0.5 if neutral else 1.0)
    cam = sample_camera(rng, size, rotation)
    return {"identity": identity, "expression": expression, "gaze": gaze.astype(np.float32),
            "rotation": rotation, "translation": cam["translation"],
            "focal": cam["focal"], "image_size": np.array([size, size], np.int32)}


def _smooth_keys(rng: np.random.Generator, n: int, keys: np.ndarray, spacing: tuple[int, int]) -> np.ndarray:
    """Piecewise smoothstep interpolation of keyframe rows ``keys`` over ``n`` frames."""
    times = [0]
    while times[-1] < n - 1:
        times.append(min(n - 1, times[-1] + int(rng.integers(*spacing))))
    vals = keys[: len(times)]
    out = np.empty((n, keys.shape[1]))
    for a in range(len(times) - 1):
        t0, t1 = times[a], times[a + 1]
        s = np.linspace(0, 1, t1 - t0 + 1)
        s = s * s * (3 - 2 * s)
        out[t0:t1 + 1] = vals[a] * (1 - s)[:, None] + vals[a + 1] * s[:, None]
    return out


def sample_sequence(rng: np.random.Generator, n_frames: int, size: int) -> list[dict]:
    """A smooth clip: fixed identity/camera; expressions eased between keyframes every 6-12 frames
    (plus quick blinks), gaze and head pose varying smoothly."""
    identity = sample_identity(rng)
    cam = sample_camera(rng, size, np.zeros(3))
    n_keys = n_frames // 6 + 2
    keys = np.stack([sample_expression(rng, n_groups_p=np.array([0.1, 0.4, 0.35, 0.15]), extra_p=0.1)
                     for _ in range(n_keys)])
    expr = _smooth_keys(rng, n_frames, keys, (6, 13))
    blink = EI["eyeBlink_L"], EI["eyeBlink_R"]
    t = 0
    while True:   # quick blinks: 2 frames closing, 1 closed, 3 opening
        t += int(rng.integers(10, 30))
        if t + 6 > n_frames:
            break
        profile = np.array([0.4, 0.9, 1.0, 0.7, 0.35, 0.1])
        for i, b in enumerate(blink):
            expr[t:t + 6, b] = np.maximum(expr[t:t + 6, b], profile)
    gaze_keys = np.stack([sample_gaze(rng).ravel() for _ in range(n_keys)])
    gaze = _smooth_keys(rng, n_frames, gaze_keys, (8, 16)).reshape(n_frames, 2, 2)
    tt = np.arange(n_frames) / n_frames
    amp = np.array([YAW_MAX, PITCH_MAX, ROLL_MAX]) * rng.uniform(0.3, 1.0, 3)
    freq = rng.uniform(0.3, 1.0, 3)
    phase = rng.uniform(0, 2 * np.pi, 3)
    centre = rng.uniform(-0.3, 0.3, 3) * np.array([YAW_MAX, PITCH_MAX, ROLL_MAX])
    rot = np.clip(centre + amp * np.sin(2 * np.pi * freq * tt[:, None] + phase),
                  -np.array([YAW_MAX, PITCH_MAX, ROLL_MAX]), np.array([YAW_MAX, PITCH_MAX, ROLL_MAX]))
    drift = rng.normal(0, 0.6, 3) * np.array([1, 1, 2])
    target = cam["translation"] + FACE_CENTRE          # the face centre in camera space
    frames = []
    for k in range(n_frames):
        trans = target + drift * np.sin(np.pi * tt[k]) - euler_to_rotation(*rot[k]) @ FACE_CENTRE
        e = gaze_to_expression(gaze[k], resolve_exclusive(expr[k]))
        frames.append({"identity": identity, "expression": e, "gaze": gaze[k].astype(np.float32),
                       "rotation": rot[k], "translation": trans,
                       "focal": cam["focal"], "image_size": np.array([size, size], np.int32)})
    return frames


def head_to_camera(points: np.ndarray, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """Head-frame points (..., P, 3) -> camera space for rotation (..., 3) and translation (..., 3)."""
    r = euler_to_rotation(*np.moveaxis(np.asarray(rotation, np.float64), -1, 0))
    return np.einsum("...ij,...pj->...pi", r, np.asarray(points, np.float64)) + np.asarray(translation)[..., None, :]


def camera_vertices(model, rig, frame: dict) -> np.ndarray:
    """The full posed ICT mesh (V, 3) of one sampled ``frame`` in camera space (float64)."""
    v = model.mesh(frame["identity"], frame["expression"])
    rig.apply(v, frame["identity"], frame["gaze"])
    return head_to_camera(v, frame["rotation"], frame["translation"])


# -- batched samplers (the same distributions as sample_expression / sample_gaze, vectorised) ---------
def _bilateral_batch(e: np.ndarray, rng: np.random.Generator, name: str, amp: np.ndarray, on: np.ndarray,
                     one_sided_p: float = 0.15) -> None:
    """Vectorised ``_set_bilateral`` on the rows ``on`` (bool (N,)) with amplitudes ``amp`` (N,)."""
    n = len(e)
    if not on.any():
        return
    if name in ("jawLateral", "mouthLateral"):
        a, b = ("jawLeft", "jawRight") if name == "jawLateral" else ("mouthLeft", "mouthRight")
        scale = 0.8 if name == "jawLateral" else 1.0
        left = rng.random(n) < 0.5
        for ch, m in ((a, left), (b, ~left)):
            rows = on & m
            e[rows, EI[ch]] = np.maximum(e[rows, EI[ch]], amp[rows] * scale)
        return
    if name in ("mouthRoll", "mouthShrug"):
        which = rng.integers(3, size=n)
        for k, ch in enumerate((name + "Lower", name + "Upper")):
            rows = on & ((which == 2) | (which == k))
            v = amp * rng.uniform(0.7, 1.0, n)
            e[rows, EI[ch]] = np.maximum(e[rows, EI[ch]], v[rows])
        return
    ids = _pair(name)
    if len(ids) == 1:
        e[on, ids[0]] = np.maximum(e[on, ids[0]], amp[on])
        return
    one = rng.random(n) < one_sided_p
    side = rng.integers(2, size=n)
    weak = amp * rng.uniform(0.0, 0.3, n)
    s = np.clip(rng.normal(0, 0.12, n), -0.4, 0.4)
    left = np.where(one, np.where(side == 0, amp, weak), amp * (1 + s))
    right = np.where(one, np.where(side == 0, weak, amp), amp * (1 - s))
    for i, v in zip(ids, (left, right)):
        e[on, i] = np.maximum(e[on, i], v[on])


def sample_expressions(rng: np.random.Generator, n: int, n_groups_p: np.ndarray = N_GROUPS_P,
                       extra_p: float = 0.3) -> np.ndarray:
    """(n, 53): ``n`` draws from the distribution of ``sample_expression`` (a different random stream)."""
    e = np.zeros((n, len(EXPRESSIONS)))
    p = n_groups_p / n_groups_p.sum()
    k = np.searchsorted(np.cumsum(p), rng.random(n), side="right").clip(0, len(p) - 1)
    # k templates without replacement, weights _TEMPLATE_P (Gumbel top-k == sequential sampling)
    keys = np.log(_TEMPLATE_P)[None] - np.log(-np.log(rng.random((n, len(TEMPLATES)))))
    rank = np.argsort(np.argsort(-keys, axis=1), axis=1)
    active = rank < k[:, None]
    for t, (_, main, companions) in enumerate(TEMPLATES):
        on = active[:, t]
        amp = rng.uniform(0.25, 1.0, n)
        _bilateral_batch(e, rng, main, amp, on, one_sided_p=0.1 if main == "eyeBlink" else 0.15)
        for comp, pc, (lo, hi) in companions:
            sub = on & (rng.random(n) < pc)
            _bilateral_batch(e, rng, comp, amp * rng.uniform(lo, hi, n), sub)
    pool = np.array([i for i in range(len(EXPRESSIONS)) if i not in GAZE_CHANNELS])
    extra = rng.random(n) < extra_p
    n_extra = rng.integers(1, 4, size=n)
    order = np.argsort(rng.random((n, len(pool))), axis=1)
    vals = rng.uniform(0.0, 0.35, (n, 3))
    for j in range(3):
        rows = np.nonzero(extra & (n_extra > j))[0]
        ch = pool[order[rows, j]]
        e[rows, ch] = np.maximum(e[rows, ch], vals[rows, j])
    mc, jo = EI["mouthClose"], EI["jawOpen"]
    e[:, mc] = np.minimum(e[:, mc], e[:, jo])
    e = np.clip(e, 0.0, 1.0)
    for a, b in EXCLUSIVE:
        i, j = EI[a], EI[b]
        both = (e[:, i] > 0) & (e[:, j] > 0)
        drop_j = both & (e[:, i] >= e[:, j])
        drop_i = both & ~drop_j
        e[drop_j, j] = 0.0
        e[drop_i, i] = 0.0
    return e.astype(np.float32)


def sample_gazes(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 2, 2): ``n`` draws from the distribution of ``sample_gaze``."""
    zero = rng.random(n) < 0.35
    yaw = rng.uniform(-GAZE_H, GAZE_H, n) * (rng.random(n) >= 0.25)
    pitch = rng.uniform(-GAZE_V, GAZE_V, n) * (rng.random(n) >= 0.4)
    verg = np.abs(rng.normal(0, np.radians(2.0), n))
    g = np.stack([np.stack([yaw + verg, pitch], -1), np.stack([yaw - verg, pitch], -1)], 1)
    g[zero] = 0.0
    return g


def gazes_to_expressions(gaze: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Vectorised ``gaze_to_expression``: (n, 2, 2), (n, 53) -> (n, 53)."""
    e = np.array(e, np.float32)
    for k, side in enumerate("RL"):
        yaw, pitch = gaze[:, k, 0], gaze[:, k, 1]
        out = -yaw if side == "R" else yaw
        e[:, EI[f"eyeLookOut_{side}"]] = np.clip(np.maximum(out, 0) / GAZE_H, 0, 1)
        e[:, EI[f"eyeLookIn_{side}"]] = np.clip(np.maximum(-out, 0) / GAZE_H, 0, 1)
        e[:, EI[f"eyeLookDown_{side}"]] = np.clip(np.maximum(pitch, 0) / GAZE_V, 0, 1)
        e[:, EI[f"eyeLookUp_{side}"]] = np.clip(np.maximum(-pitch, 0) / GAZE_V, 0, 1)
    return e
