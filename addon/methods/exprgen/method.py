"""The ``exprgen`` and ``cmlp`` retargeting methods (seed thesis ch. 6).

``exprgen`` drives a character by what its controls *do*: built with the character's pose library
(``library.PoseLibrary``, made by the Blender layer, ``operators/character_analysis.py``) it trains
(or loads from the cache) an ``ExprgenModel`` and maps each frame's geometric features (and the
estimator's coefficients) to the controls. ``cmlp`` drives a secondary character from a primary
one's ExprGen values through a small per-pair network (``CmlpModel``). Both filter their outputs
with the shared temporal filter; head / eye rotation is the shared path's.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ...errors import InputError
from ...retarget.core import Method, Option, Solution, register
from ...tracking import visibility
from . import features as F
from . import learn
from . import model as M

LOW_CONFIDENCE = 0.5
REST = "percentile"        # the human track's neutral: "percentile" (features.rest_neutral) or "coefficients"
# The held expression is what an expression is held with: the brow channels (raised, lowered, knitted)
# and the lip-corner channels (a smile, a frown), each with all its geometric effects on ICT's
# average face (a held smile also widens the mouth). The eyelid channels are left out (an eye is not
# held half shut through a take; the estimator's steady blink / squint reading on open eyes, obama
# eyeBlinkLeft 0.24, would close one), and so are the mouth's shape and opening channels (rest at
# their own extremes, or read as a held pucker on a singer: hamilton mouthPucker 0.21); the eyelid
# openings the brow channels move are left to the track's own neutral too.
HELD_CHANNELS = ("browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight",
                 "mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft", "mouthFrownRight")
HELD_OFF = ("eyelid_opening_left", "eyelid_opening_right")
REST_EXPRESSION_PERCENTILE = 50.0   # held expression: the estimator's typical reading over the take


# the one-sided features a hidden side's visibility applies to (tracking/visibility.py), (right, left)
FEATURE_SIDES = {"eye": (("eyelid_opening_right", "eyelid_opening_left"),),
                 "mouth": (("lip_corner_height_right", "lip_corner_height_left"),)}
FEATURE_SIDES_NAMES = tuple(n for pairs in FEATURE_SIDES.values() for pair in pairs for n in pair)


def _bank():
    try:
        return learn.load_bank()
    except FileNotFoundError:
        raise InputError("the human expression bank models/trained/exprgen_human_bank.npz is missing "
                         "(python training/build_exprgen_bank.py)") from None


def _check_library(character, library) -> list:
    if library is None:
        raise InputError(f"'{character.name}': exprgen needs the character's pose library "
                         f"(built by the Blender layer: api.prepare / cli.py character prepare)")
    controls = character.find_all(library.keys, lambda key: (
        f"the pose library of '{character.name}' is stale: control {key} no longer exists "
        f"(rebuild it: cli.py character prepare)"))
    # essential: what the features need, not a fixed list: the face frame's points (the four eye
    # corners: origin, axes, scale) and the points of at least one primary signal (a face without a
    # mouth or a nose, e.g. bar brows and sphere eyes, is driven through the signals it has)
    missing = {n for n, i in zip(F.LANDMARKS, library.landmark_ids) if i < 0}
    usable = F.measurable(np.asarray(library.landmark_ids))
    frame = sorted(set(F.FRAME_POINTS) & missing)
    primary = [n for n in F.PRIMARY_FEATURES if usable[F.F_INDEX[n]]]
    if frame or not primary:
        parts = []
        if frame:
            parts.append(f"landmark vertices missing for {', '.join(frame)} (the face frame and scale)")
        if not primary:
            needs = "; ".join(f"{n} needs {', '.join(sorted(set(F.FEATURE_POINTS[n]) & missing))}"
                              for n in F.PRIMARY_FEATURES if set(F.FEATURE_POINTS[n]) & missing)
            parts.append(f"landmark vertices missing for every primary signal ({needs})")
        raise InputError(f"'{character.name}': {'; and '.join(parts)} - give them with --landmarks "
                         f"{character.name}=FILE.json (docs/character-landmarks.md)")
    return controls


def landmark_report(library) -> dict:
    conf = {n: round(float(c), 3) for n, c, i in zip(F.LANDMARKS, library.landmark_confidence, library.landmark_ids)
            if i >= 0}
    low = [n for n, c in conf.items() if c < LOW_CONFIDENCE]
    usable = F.measurable(np.asarray(library.landmark_ids))
    out = {"landmark_confidence": conf, "landmarks_missing": [n for n, i in zip(F.LANDMARKS, library.landmark_ids)
                                                              if i < 0],
           "landmarks_unreliable": low,
           # the signals this face cannot show (their landmark points are missing): never driven
           "signals_unavailable": [n for n, u in zip(F.FEATURE_NAMES, usable) if not u]}
    if out["signals_unavailable"]:
        out["landmarks_note"] = (f"no landmark points for {', '.join(out['landmarks_missing'])}: the character "
                                 f"cannot show {', '.join(out['signals_unavailable'])}")
    return out


def held_features(coefficients: np.ndarray, gain: float = 1.0) -> np.ndarray:
    """(N, F) features of held expressions (N, 52 coefficients; only the ``HELD_CHANNELS`` count) on
    ICT's average face, times ``gain`` (0 on the ``HELD_OFF`` features)."""
    from ...channels import ARKIT_52
    keep = np.array([n in HELD_CHANNELS for n in ARKIT_52])
    c = np.where(keep[None], np.nan_to_num(np.asarray(coefficients, np.float64)), 0.0)
    out = F.coefficient_features(c) * float(gain)
    out[:, [F.F_INDEX[n] for n in HELD_OFF]] = 0.0
    return out


def human_features(source, rest: str | None = None, rest_expression: bool = True,
                   held_gain: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """((N, F) features of a track relative to its own neutral, (N, 52) coefficients).

    The track's own neutral removes the actor's identity (face proportions), but also any expression
    held through the whole take (a smile that never leaves). ``rest_expression`` adds that back as
    the estimator reads it: the features of each channel's ``REST_EXPRESSION_PERCENTILE``-th
    percentile over the track (what never goes away) on ICT's average face
    (``features.coefficient_features``), times ``held_gain``."""
    lm = source.landmarks()
    coeffs = source.coefficients()
    feats = F.geometric_features(F.human_points(lm))
    if not np.isfinite(feats).all(1).any():
        raise InputError(f"track {source.track.id} has no frame with measurable face landmarks")
    rest = rest or REST
    neutral = F.rest_neutral(feats) if rest == "percentile" else F.track_neutral(feats, coeffs)
    out = F.relative(feats, neutral)
    vis = getattr(source, "visibility", None)
    if vis is not None:         # a hidden eye / mouth side follows the visible one (the shared path's rule)
        named = visibility.correct({n: out[:, F.F_INDEX[n]] for n in FEATURE_SIDES_NAMES}, vis, FEATURE_SIDES)
        for n in FEATURE_SIDES_NAMES:
            out[:, F.F_INDEX[n]] = named[n]
    if rest_expression:
        ok = np.isfinite(feats).all(1)
        held = np.nanpercentile(np.where(ok[:, None], coeffs, np.nan), REST_EXPRESSION_PERCENTILE, axis=0)
        out = out + held_features(held[None], held_gain)[0]
    return out, coeffs


@register
class ExprgenMethod(Method):
    """Learned human expression → controls, by what each control does to the face (any names)."""
    name = "exprgen"
    label = "ExprGen"
    description = "Drive any controls by what they do to the face (learned from the character's pose library)"
    needs_library = True
    filter_outputs = True
    options = (
        Option("samples", "int", 1500, "random control mixtures in the pose library (besides each control alone)",
               label="Library Mixtures", minimum=0, maximum=50000),
        Option("use_coefficients", "bool", False, "feed the estimator's 52 coefficients to the regressor besides "
               "the geometric features", label="Use Coefficients"),
        Option("hidden", "int", 64, "hidden units of the regressor", label="Hidden Units", minimum=4, maximum=1024),
        Option("fit_geometry", "float", 30.0, "per frame, pull the regressor's answer towards the frame's own "
               "geometric features (0: off; larger: closer to the geometry, further from the learned poses)",
               label="Fit Geometry", minimum=0.0, maximum=1000.0),
        Option("held_expression", "bool", True, "keep an expression the actor holds through the whole take "
               "(as the estimator reads it), instead of taking it as the actor's neutral face",
               label="Keep Held Expression"),
        Option("held_gain", "float", 1.0, "gain on the held expression (a character may need a stronger smile "
               "than the actor's to read as one)", label="Held Gain", minimum=0.0, maximum=5.0),
        Option("retrain", "bool", False, "train again even when a valid model is cached", ui=False),
    )

    def __init__(self, character, settings, model: M.ExprgenModel, library, controls, report: dict):
        super().__init__(character, settings)
        self.model, self.library, self.controls, self.build_report = model, library, controls, report

    @classmethod
    def build(cls, character, settings=None, library=None, cache_dir=None, progress=None, **_):
        settings = cls.settings(settings)
        controls = _check_library(character, library)
        bank = _bank()
        space = M.character_space(library, controls, bank)
        train_settings = {k: settings[k] for k in ("use_coefficients", "hidden")}
        key = M.model_key(space, bank, train_settings)
        path = Path(cache_dir) / f"{_safe(character.name)}-{key}.exprgen.npz" if cache_dir else None
        model = None
        if path is not None and path.exists() and not settings["retrain"]:
            try:
                model = M.ExprgenModel.load(path)
            except InputError:
                model = None
        cached = model is not None
        if model is None:
            log = (lambda m: progress.message(m)) if progress is not None and hasattr(progress, "message") else None
            model = M.train(space, bank, train_settings, log=log)
            if path is not None:
                model.save(path)
        report = {"exprgen": {"model": str(path) if path else None, "cached": cached, **model.metrics,
                              "controls": space.control_summary()}, **landmark_report(library)}
        return cls(character, settings, model, library, controls, report)

    @property
    def held_gain(self) -> float:
        return float(self.settings_["held_gain"])

    def units(self, source) -> np.ndarray:
        feats, coeffs = human_features(source, rest_expression=self.settings_["held_expression"],
                                       held_gain=self.held_gain)
        u = self.model.predict_units(feats, coeffs if self.model.use_coefficients else None,
                                     self.settings_["fit_geometry"])
        u[~np.isfinite(feats).all(1)] = np.nan
        return u

    def solve(self, source):
        u = self.units(source)
        values = self.model.space.values(np.nan_to_num(u))
        values[~np.isfinite(u).all(1)] = np.nan
        return Solution(list(self.controls), values, dict(self.build_report),
                        filter_names=_filter_names(self.model.space, self.controls))


def _filter_names(space, controls) -> list[str]:
    """``region-name`` per control, so the shared filter treats eyelid keys as blinks, brows steadier."""
    return [f"{r}-{c.name}" if r else c.name for r, c in zip(space.control_regions(), controls)]


@register
class CmlpMethod(Method):
    """A secondary character from a primary one's ExprGen values (thesis C-MLP)."""
    name = "cmlp"
    label = "C-MLP (from a primary)"
    description = "Follow a primary character driven by ExprGen, through a small network learned per pair"
    needs_library = True
    filter_outputs = True
    options = ()

    def __init__(self, character, settings, model: M.CmlpModel, primary: ExprgenMethod, controls, report):
        super().__init__(character, settings)
        self.model, self.primary, self.controls, self.build_report = model, primary, controls, report

    @classmethod
    def build(cls, character, settings=None, library=None, primary=None, cache_dir=None, progress=None, **_):
        settings = cls.settings(settings)
        if not isinstance(primary, ExprgenMethod):
            raise InputError(f"'{character.name}': C-MLP follows a primary character driven by ExprGen; "
                             f"give one (cli.py retarget --target PRIMARY --method exprgen --secondary "
                             f"{character.name})")
        controls = _check_library(character, library)
        bank = _bank()
        space = M.character_space(library, controls, bank)
        log = (lambda m: progress.message(m)) if progress is not None and hasattr(progress, "message") else None
        model = M.train_cmlp(primary.model.space, space, bank, log=log, primary_model=primary.model,
                             fit_geometry=float(primary.settings_["fit_geometry"]))
        report = {"cmlp": {"primary": primary.character.name, **model.metrics,
                           "controls": space.control_summary()}, **landmark_report(library)}
        return cls(character, settings, model, primary, controls, report)

    def solve(self, source):
        u_primary = self.primary.units(source)
        u = self.model.predict_units(u_primary)
        values = self.model.secondary.values(u)
        values[~np.isfinite(u_primary).all(1)] = np.nan
        return Solution(list(self.controls), values, dict(self.build_report),
                        filter_names=_filter_names(self.model.secondary, self.controls))


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)[:60] or "character"
