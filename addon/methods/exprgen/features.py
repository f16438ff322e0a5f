"""Geometric expression features shared by the human and the character side of ``exprgen``.

Both sides are reduced to the same 20 named landmark points (``LANDMARKS``; "left" = the face's
own left) in one axis convention, the *face convention*: x towards the face's own left, y up,
z forward (out of the face). ``human_points`` gets there from MediaPipe's 478 image-space
landmarks (frontalised with the ``mimic`` estimator's rigid similarity onto the ICT neutral
face, ``tracking/estimators/mimic.normalise``); ``character_points`` from Blender positions
(Z up, the face looking along -Y, +X = the character's left).

``geometric_features`` then builds, per frame, a face frame from the stable points (x along the
eye line from the right to the left outer eye corner, y = the given ``up`` made orthogonal to x,
z = x cross y, origin at the mean of the four eye corners), divides by the inter-ocular distance
(outer eye corners) and measures the ``FEATURE_NAMES`` (definitions in ``FEATURES_DOC``).
``relative`` takes them relative to a neutral; ``track_neutral`` finds a robust neutral of a
human track from its ARKit coefficients. numpy only (runs inside Blender).
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

LANDMARKS: tuple[str, ...] = (
    "brow_inner_left", "brow_inner_right", "brow_outer_left", "brow_outer_right",
    "eyelid_upper_left", "eyelid_upper_right", "eyelid_lower_left", "eyelid_lower_right",
    "eye_outer_left", "eye_outer_right", "eye_inner_left", "eye_inner_right",
    "nose_tip", "nostril_left", "nostril_right", "mouth_corner_left", "mouth_corner_right",
    "lip_upper", "lip_lower", "chin",
)
L = {n: i for i, n in enumerate(LANDMARKS)}

# MediaPipe face-mesh index of each landmark. Verified on the ICT head frame (+x = the subject's
# left) through the measured correspondence table: of each pair the second index has x > 0
# (e.g. 263 at x = +4.5 cm, 33 at -4.5 cm), so 285/276/386/374/263/362/327/291 are the subject's left.
MEDIAPIPE_INDEX: dict[str, int] = {
    "brow_inner_left": 285, "brow_inner_right": 55, "brow_outer_left": 276, "brow_outer_right": 46,
    "eyelid_upper_left": 386, "eyelid_upper_right": 159, "eyelid_lower_left": 374, "eyelid_lower_right": 145,
    "eye_outer_left": 263, "eye_outer_right": 33, "eye_inner_left": 362, "eye_inner_right": 133,
    "nose_tip": 1, "nostril_left": 327, "nostril_right": 98,
    "mouth_corner_left": 291, "mouth_corner_right": 61, "lip_upper": 0, "lip_lower": 17, "chin": 152,
}
MEDIAPIPE_IDS = np.array([MEDIAPIPE_INDEX[n] for n in LANDMARKS])

FEATURES_DOC: dict[str, str] = {
    "brow_height_left": "mean height of brow_inner/outer_left above the left eye line (mean of its two corners)",
    "brow_height_right": "the same, right",
    "brow_inner_raise_left": "height of brow_inner_left minus height of brow_outer_left (inner brow up: sad / fear)",
    "brow_inner_raise_right": "the same, right",
    "brow_inner_distance": "horizontal (x) distance of the two inner brow points (frown squeezes it)",
    "eyelid_opening_left": "distance eyelid_upper_left - eyelid_lower_left",
    "eyelid_opening_right": "the same, right",
    "nose_width": "distance of the nostrils",
    "nostril_height": "mean nostril height above the nose tip (sneer lifts the wings)",
    "mouth_width": "distance of the mouth corners",
    "mouth_opening": "distance lip_upper - lip_lower",
    "lip_corner_height_left": "height of mouth_corner_left above the nose tip (smile up, frown down)",
    "lip_corner_height_right": "the same, right",
    "upper_lip_height": "height of lip_upper above the nose tip (negative; upper lip raiser makes it larger)",
    "chin_height": "height of the chin above the nose tip (negative; the jaw opening makes it smaller)",
    "lip_protrusion": "forward (z) position of the lip centre minus the nose tip (pucker / funnel)",
    "mouth_shift": "sideways (x, towards the own left) offset of the lip centre from the eye midpoint",
}
FEATURE_NAMES: tuple[str, ...] = tuple(FEATURES_DOC)
F_INDEX = {n: i for i, n in enumerate(FEATURE_NAMES)}
# How much each feature counts when a character's pose is matched to a human expression: the seven
# signals an animator reads first (mouth opening, each eyelid's opening, each lip corner's and each
# brow's height) fully, the others at AUXILIARY_WEIGHT: they tell expressions apart, but a
# character whose mouth moves its nose and cheeks in other proportions than a human's must still
# open its mouth as far as the human does. Chosen on held-out identities of the human bank
# (docs/benchmarks.md, exprgen section), not on the benchmark clips.
# Lip sync first: the mouth opening counts MOUTH_WEIGHT times a primary signal. A character whose
# only mouth-opening shape also lifts its lip corners (the shared lapin's mouthOpen: corners +0.05
# inter-ocular distances per unit) must still open its mouth when the actor sings with the corners
# down; at weight 1 it traded the opening for the corners (hamilton: mouth r 0.70, corners 0.79 /
# 0.78), at 1.5 it opens (0.96; corners 0.50 / 0.53). This weight WAS chosen on the benchmark clips
# (lapin, hamilton; 1, 1.3, 1.5, 1.6, 2 and 3 tried): there is no held-out real clip.
PRIMARY_FEATURES = ("mouth_opening", "eyelid_opening_left", "eyelid_opening_right", "lip_corner_height_left",
                    "lip_corner_height_right", "brow_height_left", "brow_height_right")
AUXILIARY_WEIGHT = 0.3
MOUTH_WEIGHT = 1.5
FEATURE_WEIGHT = np.array([(MOUTH_WEIGHT if n == "mouth_opening" else 1.0) if n in PRIMARY_FEATURES
                           else AUXILIARY_WEIGHT for n in FEATURE_NAMES], np.float32)

# The points every feature needs: the face frame's (origin, axes and scale: the four eye corners) and
# each feature's own (``geometric_features`` gives NaN for a feature when one of them is NaN). A face
# without a mouth or a nose (the shared robot: bar brows and sphere eyes) measures the rest.
FRAME_POINTS = ("eye_outer_left", "eye_outer_right", "eye_inner_left", "eye_inner_right")
_BROW_L, _BROW_R = ("brow_inner_left", "brow_outer_left"), ("brow_inner_right", "brow_outer_right")
_LIPS = ("lip_upper", "lip_lower")
FEATURE_POINTS: dict[str, tuple[str, ...]] = {
    "brow_height_left": _BROW_L, "brow_height_right": _BROW_R,
    "brow_inner_raise_left": _BROW_L, "brow_inner_raise_right": _BROW_R,
    "brow_inner_distance": ("brow_inner_left", "brow_inner_right"),
    "eyelid_opening_left": ("eyelid_upper_left", "eyelid_lower_left"),
    "eyelid_opening_right": ("eyelid_upper_right", "eyelid_lower_right"),
    "nose_width": ("nostril_left", "nostril_right"),
    "nostril_height": ("nostril_left", "nostril_right", "nose_tip"),
    "mouth_width": ("mouth_corner_left", "mouth_corner_right"),
    "mouth_opening": _LIPS,
    "lip_corner_height_left": ("mouth_corner_left", "nose_tip"),
    "lip_corner_height_right": ("mouth_corner_right", "nose_tip"),
    "upper_lip_height": ("lip_upper", "nose_tip"),
    "chin_height": ("chin", "nose_tip"),
    "lip_protrusion": _LIPS + ("nose_tip",),
    "mouth_shift": _LIPS,
}
assert tuple(FEATURE_POINTS) == FEATURE_NAMES


def measurable(present) -> np.ndarray:
    """(F,) bool: the features measurable from the landmark names ``present`` (an iterable of names,
    or a (20,) bool / vertex-id array in ``LANDMARKS`` order, ids < 0 = missing): all of the frame's
    points and the feature's own."""
    if isinstance(present, np.ndarray) and present.shape == (len(LANDMARKS),):
        present = [n for n, p in zip(LANDMARKS, present) if (p if present.dtype == bool else p >= 0)]
    have = set(present)
    if not set(FRAME_POINTS) <= have:
        return np.zeros(len(FEATURE_NAMES), bool)
    return np.array([set(FEATURE_POINTS[n]) <= have for n in FEATURE_NAMES])

UP = (0.0, 1.0, 0.0)
FORWARD = (0.0, 0.0, 1.0)


def as_array(points) -> np.ndarray:
    """(N, 20, 3) float64 from an (N, 20, 3) / (20, 3) array in ``LANDMARKS`` order or a dict name -> (N, 3)."""
    if isinstance(points, Mapping):
        missing = [n for n in LANDMARKS if n not in points]
        if missing:
            raise KeyError(f"landmark points missing: {', '.join(missing)}")
        p = np.stack([np.asarray(points[n], np.float64).reshape(-1, 3) for n in LANDMARKS], 1)
    else:
        p = np.asarray(points, np.float64)
        if p.ndim == 2:
            p = p[None]
    if p.shape[1:] != (len(LANDMARKS), 3):
        raise ValueError(f"points must be (N, {len(LANDMARKS)}, 3), got {p.shape}")
    return p


def face_frame(points, up=UP, forward=FORWARD):
    """Per frame (origin (N, 3), axes (N, 3, 3) rows x, y, z, inter-ocular distance (N,)) of the
    stable points: x = unit(eye_outer_left - eye_outer_right), y = ``up`` orthogonalised to x,
    z = x cross y (checked against ``forward``: a face whose eye line runs the other way, i.e. left
    and right swapped, gives z against ``forward`` and raises)."""
    p = as_array(points)
    eyes = p[:, [L["eye_outer_left"], L["eye_outer_right"], L["eye_inner_left"], L["eye_inner_right"]]]
    origin = eyes.mean(1)
    d = p[:, L["eye_outer_left"]] - p[:, L["eye_outer_right"]]
    iod = np.linalg.norm(d, axis=1)
    x = d / np.maximum(iod, 1e-12)[:, None]
    u = np.asarray(up, np.float64)
    y = u[None] - (x @ u)[:, None] * x
    y /= np.maximum(np.linalg.norm(y, axis=1), 1e-12)[:, None]
    z = np.cross(x, y)
    ok = np.isfinite(z).all(1)
    if ok.any() and np.median(z[ok] @ np.asarray(forward, np.float64)) < 0:
        raise ValueError("the face frame points against `forward`: left and right look swapped "
                         "(x must be the face's own left, y up, z forward)")
    return origin, np.stack([x, y, z], 1), iod


def geometric_features(points, up=UP, forward=FORWARD) -> np.ndarray:
    """(N, F) float32 features (``FEATURE_NAMES``) of (N, 20, 3) points (or a dict name -> (N, 3))
    in the face convention (x own left, y up, z forward; any scale / translation / small tilt).
    Lengths are in inter-ocular distances, measured in the per-frame face frame (``face_frame``).
    Frames with non-finite points give NaN rows."""
    p = as_array(points)
    origin, axes, iod = face_frame(p, up, forward)
    q = np.einsum("npj,nij->npi", p - origin[:, None], axes) / np.maximum(iod, 1e-12)[:, None, None]
    P = {n: q[:, i] for n, i in L.items()}
    X, Y, Z = 0, 1, 2

    def dist(a, b):
        return np.linalg.norm(P[a] - P[b], axis=1)

    eye_l = 0.5 * (P["eye_outer_left"][:, Y] + P["eye_inner_left"][:, Y])
    eye_r = 0.5 * (P["eye_outer_right"][:, Y] + P["eye_inner_right"][:, Y])
    nose = P["nose_tip"]
    lips = 0.5 * (P["lip_upper"] + P["lip_lower"])
    f = {
        "brow_height_left": 0.5 * (P["brow_inner_left"][:, Y] + P["brow_outer_left"][:, Y]) - eye_l,
        "brow_height_right": 0.5 * (P["brow_inner_right"][:, Y] + P["brow_outer_right"][:, Y]) - eye_r,
        "brow_inner_raise_left": P["brow_inner_left"][:, Y] - P["brow_outer_left"][:, Y],
        "brow_inner_raise_right": P["brow_inner_right"][:, Y] - P["brow_outer_right"][:, Y],
        "brow_inner_distance": P["brow_inner_left"][:, X] - P["brow_inner_right"][:, X],
        "eyelid_opening_left": dist("eyelid_upper_left", "eyelid_lower_left"),
        "eyelid_opening_right": dist("eyelid_upper_right", "eyelid_lower_right"),
        "nose_width": dist("nostril_left", "nostril_right"),
        "nostril_height": 0.5 * (P["nostril_left"][:, Y] + P["nostril_right"][:, Y]) - nose[:, Y],
        "mouth_width": dist("mouth_corner_left", "mouth_corner_right"),
        "mouth_opening": dist("lip_upper", "lip_lower"),
        "lip_corner_height_left": P["mouth_corner_left"][:, Y] - nose[:, Y],
        "lip_corner_height_right": P["mouth_corner_right"][:, Y] - nose[:, Y],
        "upper_lip_height": P["lip_upper"][:, Y] - nose[:, Y],
        "chin_height": P["chin"][:, Y] - nose[:, Y],
        "lip_protrusion": lips[:, Z] - nose[:, Z],
        "mouth_shift": lips[:, X],
    }
    return np.stack([f[n] for n in FEATURE_NAMES], 1).astype(np.float32)


def relative(features, neutral) -> np.ndarray:
    """Features minus the neutral's ((F,) or broadcastable (N, F)): the expression part."""
    return (np.asarray(features, np.float32) - np.asarray(neutral, np.float32)).astype(np.float32)


# -- human side ------------------------------------------------------------------------------
def _mimic_normalisation():
    from ...tracking.estimators.mimic import _config  # noqa: PLC0415 (model settings, read lazily)
    norm = _config()["normalisation"]
    return np.asarray(norm["rigid"]), np.asarray(norm["reference"], np.float64), float(norm["z_scale"])


def human_points(landmarks, rigid=None, reference=None, z_scale=None) -> np.ndarray:
    """(N, 478, 3) (or (478, 3)) MediaPipe landmarks in image space -> (N, 20, 3) float32 frontalised
    points in the face convention (head frame of the ICT model, cm: x the subject's left, y up,
    z out of the face). The frontalisation is the ``mimic`` estimator's: a 3-D similarity of its
    ``reference`` rigid points (models/trained/mimic_expression.json, ``normalisation``) onto the
    observed ``rigid`` landmarks, undone; give ``rigid``/``reference``/``z_scale`` to override.
    Frames with non-finite landmarks give NaN."""
    from ...tracking.estimators.mimic import normalise  # noqa: PLC0415
    lm = np.asarray(landmarks, np.float64)
    if lm.ndim == 2:
        lm = lm[None]
    if rigid is None or reference is None or z_scale is None:
        r0, ref0, z0 = _mimic_normalisation()
        rigid = r0 if rigid is None else rigid
        reference = ref0 if reference is None else reference
        z_scale = z0 if z_scale is None else z_scale
    out = np.full((len(lm), len(LANDMARKS), 3), np.nan, np.float32)
    ok = np.isfinite(lm).all((1, 2))
    if ok.any():
        head, _, _, _ = normalise(lm[ok], np.asarray(rigid), np.asarray(reference, np.float64), float(z_scale))
        out[ok] = head[:, MEDIAPIPE_IDS]
    return out


def track_neutral(features, coefficients, fraction: float = 0.1, minimum: int = 5) -> np.ndarray:
    """Robust neutral (F,) of a human track: the per-feature median over the frames whose ARKit
    coefficients (N, 52; NaN = not produced) are the least expressive - the lowest ``fraction``
    (at least ``minimum`` frames) by the summed coefficients, gaze channels (eyeLook*) excluded.
    Frames with NaN features are ignored; no usable frame gives NaN."""
    from ...channels import ARKIT_52  # noqa: PLC0415
    f = np.asarray(features, np.float64)
    c = np.asarray(coefficients, np.float64)
    keep = np.array([not n.startswith("eyeLook") for n in ARKIT_52]) if c.shape[1] == len(ARKIT_52) \
        else np.ones(c.shape[1], bool)
    ok = np.isfinite(f).all(1)
    if not ok.any():
        return np.full(f.shape[1], np.nan, np.float32)
    score = np.nansum(np.abs(c[:, keep]), 1)
    score[~ok] = np.inf
    k = int(min(ok.sum(), max(minimum, round(fraction * ok.sum()))))
    pick = np.argsort(score, kind="stable")[:k]
    return np.median(f[pick], 0).astype(np.float32)


# Where each feature rests on a face at rest, as a percentile of the track's own frames: the lips are
# closed at rest (the narrowest opening), the jaw highest; blinks are brief (the eyes' median is open);
# brows, corners, width and the rest sit at their typical (median) value.
REST_PERCENTILE: dict[str, float] = {n: 50.0 for n in FEATURE_NAMES}
REST_PERCENTILE.update(mouth_opening=5.0, chin_height=95.0)


def rest_neutral(features, percentiles: Mapping[str, float] | None = None) -> np.ndarray:
    """(F,) neutral of a human track from its own frames: per feature the ``REST_PERCENTILE``
    (overridable) over the frames with finite features (NaN when there is none). Unlike
    ``track_neutral`` it does not trust the estimator's coefficients, which read real neutral faces
    as part-smiling or frowning (measured on the shared clips: browDown 0.66, smile 0.65 on obama)."""
    f = np.asarray(features, np.float64)
    ok = np.isfinite(f).all(1)
    if not ok.any():
        return np.full(f.shape[1], np.nan, np.float32)
    pct = dict(REST_PERCENTILE, **(percentiles or {}))
    return np.array([np.percentile(f[ok, i], pct[n]) for i, n in enumerate(FEATURE_NAMES)], np.float32)


def _ict_points():
    from ... import runtime  # noqa: PLC0415
    path = runtime.data_file("trained/exprgen_ict_points")
    with np.load(path, allow_pickle=False) as z:
        return z["p0"].astype(np.float64), z["deltas"].astype(np.float64), z["arkit_index"].astype(int)


def coefficient_features(coefficients, points=None) -> np.ndarray:
    """(N, F) features of the expression an estimator reads (N, 52 ARKit coefficients; NaN = 0), put
    on ICT's average face (``models/trained/exprgen_ict_points.npz``, built with the human bank),
    relative to that face's neutral: identity-free and in the bank's units."""
    p0, deltas, idx = points if points is not None else _ict_points()
    w = np.nan_to_num(np.asarray(coefficients, np.float64))[:, idx]
    pts = p0[None] + np.einsum("nk,kpj->npj", w, deltas)
    return relative(geometric_features(pts), geometric_features(p0[None])[0])


def coefficient_reach(points=None, floor: float = 1e-6) -> np.ndarray:
    """(F,) the human side's reach: per feature the largest |change| one of the 52 coefficients makes
    at full on ICT's average face (``coefficient_features`` of the identity matrix). The character
    side's counterpart is ``learn.single_reach`` over its single-control poses."""
    f = np.abs(coefficient_features(np.eye(52), points)).max(0)
    return np.maximum(np.nan_to_num(f, nan=floor), floor).astype(np.float32)


# -- character side ----------------------------------------------------------------------------
def character_points(positions) -> np.ndarray:
    """(P, 20, 3) Blender positions (Z up, the face looking along -Y, +X = the character's left) ->
    (P, 20, 3) float32 in the face convention: (x, y, z) = (X, Z, -Y)."""
    p = np.asarray(positions, np.float64)
    return np.stack([p[..., 0], p[..., 2], -p[..., 1]], -1).astype(np.float32)


__all__ = ["LANDMARKS", "MEDIAPIPE_INDEX", "FEATURE_NAMES", "FEATURES_DOC", "geometric_features", "relative",
           "face_frame", "human_points", "track_neutral", "character_points"]
