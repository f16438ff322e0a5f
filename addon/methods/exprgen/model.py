"""ExprGen's per-character model: trained from the character's pose library and the human bank.

Training (numpy only, seconds to a minute; runs inside Blender, which ships no torch):

1. **Character side**: the library's landmark vertices → ``features.geometric_features`` relative
   to the neutral pose (pose 0), divided by the character's own per-feature reach (how far its
   single controls move each feature, ``learn.single_reach``; the human side is divided by the
   52 coefficients' reach on ICT's average face); each pose labelled with a perceptual class by the
   geometry critic (``learn.character_classes``). Features the character cannot express (reach
   under ``EXPRESSIBLE`` inter-ocular distances: a koala's nostrils) get weight 0. A linear forward
   model ``features ≈ u @ J`` (``u``: each control's offset from neutral as a fraction of its range)
   is fitted on the whole library.
2. **Retrieval** (the thesis's): every human bank entry gets the library pose of the same class
   nearest in normalised geometric space (``learn.retrieve``), then a **refinement** (ours): a few
   projected-gradient steps on the linear model from that pose, within the controls' ranges and
   held near it, so a human expression between two library poses is not rounded to one of them.
3. **Regression**: an MLP from the human inputs (normalised geometric features, and optionally the
   estimator's 52 coefficients) to those control values.

At run time a track's 478 landmarks → the same features relative to the track's own neutral →
the MLP → control values (clipped to range), vectorised over frames.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...errors import InputError
from . import features as F
from . import learn
from .library import write_npz

FORMAT = "mimic-exprgen-model"
VERSION = 2               # 2: features normalised by their reach (single controls), not a percentile
EXPRESSIBLE = 0.01        # inter-ocular distances: a feature the character moves less than this is ignored
CMLP_FORMAT = "mimic-cmlp-model"


def library_features(library) -> tuple[np.ndarray, np.ndarray]:
    """((P, F) features of every pose relative to the neutral pose 0, (F,) the neutral's absolute)."""
    pts = F.character_points(library.landmarks)
    feats = F.geometric_features(pts)
    # only the features whose landmark points the character has (a face without a mouth measures its
    # brows and eyes; the others stay NaN and get weight 0 in ``character_space``)
    usable = F.measurable(np.asarray(library.landmark_ids))
    if not usable.any() or not np.isfinite(feats[0][usable]).all():
        raise InputError("the character's landmark vertices do not give a measurable neutral face "
                         "(missing landmarks?)")
    return F.relative(feats, feats[0]), feats[0]


def unit_values(values: np.ndarray, neutral: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Control values as offsets from neutral in fractions of each control's range."""
    return ((values - neutral) / np.maximum(hi - lo, 1e-9)).astype(np.float32)


def _fit_forward(u: np.ndarray, f: np.ndarray, l2: float = 1e-3) -> np.ndarray:
    """(C, F) J with f ≈ u @ J (ridge least squares over the library's poses)."""
    a = u.astype(np.float64)
    return np.linalg.solve(a.T @ a + l2 * np.eye(a.shape[1]), a.T @ f.astype(np.float64))


def refine(target: np.ndarray, start: np.ndarray, jac: np.ndarray, weight: np.ndarray, ulo: np.ndarray,
           uhi: np.ndarray, prox: float = 0.05, steps: int = 60) -> np.ndarray:
    """Projected gradient on ``|w (u J - target)|² + prox |u - start|²`` within [ulo, uhi], per row."""
    u = start.astype(np.float64).copy()
    jw = jac * weight[None]
    lip = np.linalg.norm(jw @ jw.T, 2) + prox + 1e-9
    tw = target * weight[None]
    for _ in range(steps):
        grad = (u @ jw - tw) @ jw.T + prox * (u - start)
        u = np.clip(u - grad / lip, ulo, uhi)
    return u.astype(np.float32)


def _hash(*parts) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(np.ascontiguousarray(p).tobytes() if isinstance(p, np.ndarray) else str(p).encode())
    return h.hexdigest()


@dataclass
class CharacterSpace:
    """A character's pose library seen through the geometric features (shared by ExprGen and C-MLP)."""
    keys: list[str]
    lo: np.ndarray
    hi: np.ndarray
    neutral: np.ndarray           # (C,) control values of the neutral pose
    u: np.ndarray                 # (P, C) library poses in unit values
    feats: np.ndarray             # (P, F) relative features
    scale: np.ndarray             # (F,) per-feature reach (``learn.single_reach``)
    weight: np.ndarray            # (F,) 1 for features the character expresses, 0 for the rest
    classes: np.ndarray           # (P,) perceptual class per pose (geometry critic)
    jac: np.ndarray               # (C, F) linear forward model in normalised features
    library_hash: str

    @property
    def ulo(self) -> np.ndarray:
        return (self.lo - self.neutral) / np.maximum(self.hi - self.lo, 1e-9)

    @property
    def uhi(self) -> np.ndarray:
        return (self.hi - self.neutral) / np.maximum(self.hi - self.lo, 1e-9)

    @property
    def normalised(self) -> np.ndarray:
        return np.nan_to_num(self.feats / self.scale) * self.weight

    def values(self, u: np.ndarray) -> np.ndarray:
        return np.clip(self.neutral + u * (self.hi - self.lo), self.lo, self.hi).astype(np.float32)

    def control_regions(self) -> list[str]:
        """Per control the face region it moves most ("mouth", "blink" for the eyelids, "brow"), from the
        forward model's primary features; the shared filter reads its settings from it."""
        region = {"mouth_opening": "mouth", "lip_corner_height_left": "mouth", "lip_corner_height_right": "mouth",
                  "eyelid_opening_left": "blink", "eyelid_opening_right": "blink",
                  "brow_height_left": "brow", "brow_height_right": "brow"}
        cols = [F.F_INDEX[n] for n in region]
        out = []
        for j in range(len(self.keys)):
            effect = np.abs(self.jac[j, cols])
            out.append(region[list(region)[int(np.argmax(effect))]] if effect.max() > 0.05 else "")
        return out

    def control_summary(self, top: int = 2) -> dict[str, str]:
        """Per control the features it moves most (sign = direction), from the forward model."""
        out = {}
        for j, key in enumerate(self.keys):
            row = self.jac[j] * self.weight
            order = np.argsort(-np.abs(row))[:top]
            parts = [f"{F.FEATURE_NAMES[i]} {'+' if row[i] > 0 else '-'}" for i in order if abs(row[i]) > 0.05]
            out[key] = ", ".join(parts) or "no measurable effect on the face features"
        return out


def character_space(library, controls, bank: dict) -> CharacterSpace:
    lo = np.array([min(c.minimum, c.maximum) for c in controls], np.float32)
    hi = np.array([max(c.minimum, c.maximum) for c in controls], np.float32)
    values = np.asarray(library.values, np.float32)
    neutral = values[0]
    feats, _ = library_features(library)
    usable = F.measurable(np.asarray(library.landmark_ids))     # features whose points the face has
    ok = np.isfinite(feats[:, usable]).all(1)
    if ok.sum() < 2:
        raise InputError("the pose library has no measurable poses (landmark vertices missing)")
    scale = np.ones(feats.shape[1], np.float32)      # unmeasurable features: 1 (weight 0 below)
    scale[usable] = learn.single_reach(feats[ok][:, usable], values[ok])
    weight = (np.clip((scale - EXPRESSIBLE) / EXPRESSIBLE, 0.0, 1.0) * F.FEATURE_WEIGHT * usable).astype(np.float32)
    if weight.sum() == 0:
        raise InputError("no control moves the face's landmark points: controls that do not move the face "
                         "cannot be learned (check the landmarks and the control ranges)")
    u = unit_values(values, neutral, lo, hi)
    norm = np.nan_to_num(feats / scale) * weight
    classes = learn.character_classes(norm, bank, mask=None if usable.all() else usable)
    jac = _fit_forward(u[ok], norm[ok])
    return CharacterSpace([str(k) for k in library.keys], lo, hi, neutral, u, feats, scale, weight, classes,
                          jac.astype(np.float32), library.character_hash or _hash(values, library.landmarks))


@dataclass
class ExprgenModel:
    """Human features (+ coefficients) → one character's control values."""
    space: CharacterSpace
    scale_h: np.ndarray
    use_coefficients: bool
    regressor: learn.MLPRegressor
    metrics: dict = field(default_factory=dict)
    key: str = ""

    def inputs(self, feats_rel: np.ndarray, coefficients: np.ndarray | None) -> np.ndarray:
        x = np.nan_to_num(np.asarray(feats_rel, np.float64) / self.scale_h) * self.space.weight
        if self.use_coefficients:
            c = np.nan_to_num(np.asarray(coefficients, np.float64)) if coefficients is not None \
                else np.zeros((len(x), 52))
            x = np.concatenate([x, c], 1)
        return x.astype(np.float32)

    def predict_units(self, feats_rel: np.ndarray, coefficients: np.ndarray | None,
                      fit_geometry: float = 0.0) -> np.ndarray:
        """(N, C) unit values: the regressor's, then (``fit_geometry`` > 0) refined per frame towards the
        frame's own normalised features on the linear forward model, held near the regressor's answer
        with weight ``1 / fit_geometry`` (the same refinement as in training)."""
        u = np.clip(self.regressor.predict(self.inputs(feats_rel, coefficients)), self.space.ulo, self.space.uhi)
        if fit_geometry > 0:
            hn = np.nan_to_num(np.asarray(feats_rel, np.float64) / self.scale_h) * self.space.weight
            u = refine(hn, u, self.space.jac, self.space.weight, self.space.ulo, self.space.uhi,
                       prox=1.0 / fit_geometry)
        return u

    def predict(self, feats_rel: np.ndarray, coefficients: np.ndarray | None, fit_geometry: float = 0.0) -> np.ndarray:
        """(N, C) control values; rows whose features are not finite are NaN."""
        out = self.space.values(self.predict_units(feats_rel, coefficients, fit_geometry))
        out[~np.isfinite(np.asarray(feats_rel)).all(1)] = np.nan
        return out

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {"format": FORMAT, "version": VERSION, "keys": self.space.keys, "key": self.key,
                "use_coefficients": self.use_coefficients, "metrics": self.metrics,
                "regressor": self.regressor.config(), "library_hash": self.space.library_hash}
        arrays = {f"space_{k}": getattr(self.space, k) for k in
                  ("lo", "hi", "neutral", "u", "feats", "scale", "weight", "classes", "jac")}
        arrays.update(self.regressor.to_dict("reg_"))
        return _atomic_npz(path, meta, scale_h=self.scale_h, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> "ExprgenModel":
        meta, d = _read_npz(path, FORMAT)
        space = CharacterSpace(meta["keys"], *(d[f"space_{k}"] for k in
                                               ("lo", "hi", "neutral", "u", "feats", "scale", "weight", "classes",
                                                "jac")), meta["library_hash"])
        reg = learn.MLPRegressor.from_dict(d, "reg_")
        return cls(space, d["scale_h"], bool(meta["use_coefficients"]), reg, meta.get("metrics", {}),
                   meta.get("key", ""))


def _atomic_npz(path: Path, meta: dict, **arrays) -> Path:
    return write_npz(path, {"meta": np.array(json.dumps(meta)), **arrays}, "the trained model", compressed=True)


def _read_npz(path, fmt: str) -> tuple[dict, dict]:
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read {path}: {exc}") from None
    meta = json.loads(str(d.pop("meta")))
    if meta.get("format") != fmt or meta.get("version") != VERSION:
        raise InputError(f"{path} is not a {fmt} version {VERSION} file")
    return meta, d


def bank_inputs(bank: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(features (N, F), coefficients (N, 52), classes (N,), reach (F,)) of the human bank (the reach:
    ``features.coefficient_reach``, the human side's normalisation)."""
    feats = np.asarray(bank["features"], np.float32)
    names = [str(n) for n in bank.get("feature_names", F.FEATURE_NAMES)]
    if tuple(names) != F.FEATURE_NAMES:
        raise InputError("the human bank was built with other features: rebuild it "
                         "(python training/build_exprgen_bank.py)")
    return feats, np.asarray(bank["coefficients"], np.float32), np.asarray(bank["classes"]), F.coefficient_reach()


def model_key(space: CharacterSpace, bank: dict, settings: dict) -> str:
    # the matching weights are part of what a model learned: a cached model of other weights is stale
    return _hash(space.library_hash, np.asarray(bank["features"])[:64], json.dumps(settings, sort_keys=True),
                 VERSION, space.weight)[:16]


def inert_controls(space: CharacterSpace) -> np.ndarray:
    """(C,) bool: controls with no measurable effect on the face features (``control_summary``'s
    criterion). They are not driven (held at neutral): a retrieved pose's arbitrary value for them
    would otherwise flicker on the character."""
    return np.abs(space.jac * space.weight).max(1) <= 0.05


def bank_targets(space: CharacterSpace, bank: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The character's pose for each human bank expression: the library pose of the same class nearest
    in normalised geometry (the thesis's retrieval), refined on the forward model; inert controls at
    neutral. ((N, C) unit values, (N,) retrieved pose index, (N,) retrieval distance)."""
    hf, _, hcls, scale_h = bank_inputs(bank)
    hn = np.nan_to_num(hf / scale_h) * space.weight
    idx, dist = learn.retrieve(hn, hcls, space.normalised, space.classes, 1.0, 1.0, return_distance=True)
    target = refine(hn, space.u[idx], space.jac, space.weight, space.ulo, space.uhi)
    target[:, inert_controls(space)] = 0.0
    return target, idx, dist


def train(space: CharacterSpace, bank: dict, settings: dict, log=None) -> ExprgenModel:
    """Retrieval + refinement on the human bank, then the MLP (``settings``: the method's options)."""
    hf, hc, hcls, scale_h = bank_inputs(bank)
    hn = np.nan_to_num(hf / scale_h) * space.weight
    target, idx, dist = bank_targets(space, bank)
    use_c = bool(settings.get("use_coefficients", True))
    model = ExprgenModel(space, scale_h, use_c, learn.MLPRegressor(hidden=int(settings.get("hidden", 64)),
                                                                   epochs=300, patience=25, seed=0))
    x = model.inputs(hf, hc)
    model.regressor.fit(x, target)
    pred = model.regressor.predict(x)
    fit_err = float(np.sqrt(((np.clip(pred, space.ulo, space.uhi) - target) ** 2).mean()))
    # geometric error of the learned poses on the bank, in normalised feature units (linear model)
    geo = np.sqrt((((np.clip(pred, space.ulo, space.uhi) @ space.jac) - hn) ** 2 * space.weight).sum(1)
                  / max(space.weight.sum(), 1)).mean()
    hist = model.regressor.history
    model.metrics = {
        "bank_entries": int(len(hf)), "library_poses": int(len(space.u)),
        "features_used": [n for n, w in zip(F.FEATURE_NAMES, space.weight) if w > 0],
        "retrieval_distance_mean": float(dist.mean()),
        "class_match_share": float(np.mean(space.classes[idx] == hcls)),
        "regression_rms_units": fit_err,
        "validation_loss": float(min(h[1] for h in hist)) if hist and np.isfinite([h[1] for h in hist]).any()
        else None,
        "geometric_error_normalised": float(geo),
    }
    model.key = model_key(space, bank, settings)
    if log:
        log(f"ExprGen trained: {len(hf)} bank entries, {len(space.u)} poses, fit rms {fit_err:.3f} of range")
    return model


# -- C-MLP ---------------------------------------------------------------------------------------
@dataclass
class CmlpModel:
    primary: CharacterSpace
    secondary: CharacterSpace
    net: learn.CMLP
    metrics: dict = field(default_factory=dict)

    def predict_units(self, u_primary: np.ndarray) -> np.ndarray:
        return np.clip(self.net.predict(np.nan_to_num(u_primary)), self.secondary.ulo, self.secondary.uhi)

    def save(self, path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {"format": CMLP_FORMAT, "version": VERSION, "metrics": self.metrics,
                "primary": self.primary.library_hash, "secondary": self.secondary.library_hash}
        return _atomic_npz(path, meta, **self.net.to_dict("net_"))


def cmlp_pairs(primary: CharacterSpace, secondary: CharacterSpace, bank: dict,
               primary_bank_poses: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(primary, secondary) unit-value pairs matched by geometric distance within the same class:
    each primary library pose → the nearest secondary pose of its class (refined), and the reverse.
    ``primary_bank_poses`` ((N, C) unit values: the primary's ExprGen answer for each human bank
    expression, what a C-MLP is fed at run time): each paired with the secondary's pose for that same
    expression (``bank_targets``: same class, nearest geometry, refined)."""
    pn, sn = primary.normalised * secondary.weight, secondary.normalised * primary.weight
    i = learn.retrieve(pn, primary.classes, sn, secondary.classes, 1.0, 1.0)
    us = refine(pn, secondary.u[i], secondary.jac, secondary.weight * primary.weight, secondary.ulo, secondary.uhi)
    j = learn.retrieve(sn, secondary.classes, pn, primary.classes, 1.0, 1.0)
    up = refine(sn, primary.u[j], primary.jac, primary.weight * secondary.weight, primary.ulo, primary.uhi)
    a, b = [primary.u, up], [us, secondary.u]
    if primary_bank_poses is not None:
        a.append(np.clip(np.nan_to_num(np.asarray(primary_bank_poses, np.float32)), primary.ulo, primary.uhi))
        b.append(bank_targets(secondary, bank)[0])
    return np.concatenate(a), np.concatenate(b)


def train_cmlp(primary: CharacterSpace, secondary: CharacterSpace, bank: dict, log=None,
               primary_model: "ExprgenModel | None" = None, fit_geometry: float = 0.0) -> CmlpModel:
    """The C-MLP on ``cmlp_pairs``; with ``primary_model`` (the primary's ExprGen) also on the poses it
    gives for the human bank at ``fit_geometry`` (what the network is fed at run time)."""
    poses = None
    if primary_model is not None:
        hf, hc, _, _ = bank_inputs(bank)
        poses = primary_model.predict_units(hf, hc if primary_model.use_coefficients else None, fit_geometry)
    a, b = cmlp_pairs(primary, secondary, bank, poses)
    a[:, inert_controls(primary)], b[:, inert_controls(secondary)] = 0.0, 0.0   # as the primary drives them
    net = learn.CMLP(a.shape[1], b.shape[1], seed=0)
    net.fit(a, b)
    err = float(np.sqrt(((net.predict(a) - b) ** 2).mean()))
    model = CmlpModel(primary, secondary, net, {"pairs": int(len(a)), "hidden": net.hidden,
                                                "rms_units": err})
    if log:
        log(f"C-MLP trained: {len(a)} pairs, {net.hidden} hidden units, rms {err:.3f} of range")
    return model
