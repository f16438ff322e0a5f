"""Build the ExprGen human expression bank: ``python training/build_exprgen_bank.py``.

Varied human expressions from the ICT FaceKit expression model, observed through the project's
analytic landmark generator (``training/synth_landmarks.py``: the ICT surface at the measured
landmark correspondences, posed, projected, plus the landmark model's measured noise), read back
exactly as a real track is (``addon/methods/exprgen/features.human_points`` -> ``geometric_features``)
and taken relative to the same identity's neutral (the mean of ``--neutral-views`` noisy neutral
views of that identity in other head poses).

Per identity: ``--neutrals`` neutral entries (new views, expression zero), ``--per-class``
prototype expressions for each of the six emotions (FACS-like channel recipes, ``RECIPES``), and
``--generic`` draws from the renders' general expression distribution (``ict_params``). Every
entry's class comes from its ARKit coefficients by the documented rules (``RULES``, ``classify``),
not from the recipe that made it. Output: ``models/trained/exprgen_human_bank.npz`` and the model
card ``models/exprgen_human_bank.md``.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import _package  # noqa: E402

_package.ensure()

from mimic.addon.channels import ARKIT_52, INDEX  # noqa: E402
from mimic.addon.methods.exprgen import features as FT  # noqa: E402
from mimic.addon.tracking.expression import EMOTIONS  # noqa: E402
from training import ict_params as P  # noqa: E402
from training.ict_model import EXPRESSION_INDEX as EI  # noqa: E402
from training.ict_model import EXPRESSIONS, ict_to_arkit  # noqa: E402
from training.synth_landmarks import Generator  # noqa: E402

OUT = ROOT / "models" / "trained" / "exprgen_human_bank.npz"
POINTS = ROOT / "models" / "trained" / "exprgen_ict_points.npz"     # written beside the bank
CARD = ROOT / "models" / "exprgen_human_bank.md"
POSE_SCALE = 0.5     # head rotations: half the renders' range (yaw +-22.5, pitch +-12.5, roll +-7.5 deg)

# -- class rules on ARKit coefficients ------------------------------------------------------------
# Each class: a list of terms; a term is (channels, threshold): its value is the mean of the channels
# ("Left"/"Right" pairs), or with several alternatives ("|") the largest of them. The class score is
# min(term value / threshold); a class applies when its score >= 1; the highest score wins; none: neutral.
RULES: dict[str, list[tuple[str, float]]] = {
    "happy": [("mouthSmile", 0.30), ("cheekSquint", 0.15)],
    "surprise": [("browInnerUp", 0.30), ("browOuterUp", 0.30), ("jawOpen", 0.20), ("eyeWide", 0.20)],
    "sad": [("browInnerUp", 0.30), ("mouthFrown", 0.25)],
    "angry": [("browDown", 0.30), ("mouthPress|eyeSquint", 0.20)],
    "disgust": [("noseSneer", 0.30), ("mouthUpperUp", 0.20)],
    "fear": [("browInnerUp", 0.30), ("browOuterUp", 0.20), ("mouthStretch", 0.20)],
}


def _channel(arkit: np.ndarray, base: str) -> np.ndarray:
    names = [base] if base in INDEX else [base + "Left", base + "Right"]
    return np.nanmean(arkit[:, [INDEX[n] for n in names]], 1)


def class_scores(arkit: np.ndarray) -> np.ndarray:
    """(N, 7) rule scores in ``EMOTIONS`` order (neutral: 1, the fallback)."""
    a = np.asarray(arkit, np.float64)
    out = np.zeros((len(a), len(EMOTIONS)))
    for c, terms in RULES.items():
        vals = [np.max([_channel(a, alt) for alt in ch.split("|")], 0) / t for ch, t in terms]
        out[:, EMOTIONS.index(c)] = np.min(vals, 0)
    out[:, EMOTIONS.index("neutral")] = 1.0
    return out


def classify(arkit: np.ndarray) -> np.ndarray:
    """(N,) int8 class (index into ``EMOTIONS``) by ``RULES``: the best-scoring emotion with score
    >= 1, else neutral (ties: the one first in ``EMOTIONS``)."""
    s = class_scores(arkit)
    neutral = EMOTIONS.index("neutral")
    emo = s.copy()
    emo[:, neutral] = -np.inf
    best = np.argmax(emo, 1)
    return np.where(emo[np.arange(len(s)), best] >= 1.0, best, neutral).astype(np.int8)


# -- prototype recipes (ICT channels, uniform ranges; bilateral with +-15 % asymmetry) ------------
RECIPES: dict[str, list[tuple[str, float, float]]] = {
    "happy": [("mouthSmile", 0.4, 1.0), ("cheekSquint", 0.3, 1.0), ("eyeSquint", 0.0, 0.5), ("jawOpen", 0.0, 0.4),
              ("mouthUpperUp", 0.0, 0.2)],
    "surprise": [("browInnerUp", 0.4, 1.0), ("browOuterUp", 0.4, 1.0), ("eyeWide", 0.3, 1.0), ("jawOpen", 0.3, 0.9)],
    "sad": [("browInnerUp", 0.4, 1.0), ("mouthFrown", 0.4, 1.0), ("mouthShrugLower", 0.0, 0.5), ("eyeSquint", 0.0, 0.3),
            ("browDown", 0.0, 0.2)],
    "angry": [("browDown", 0.4, 1.0), ("mouthPress", 0.0, 1.0), ("eyeSquint", 0.3, 1.0), ("noseSneer", 0.0, 0.25),
              ("jawForward", 0.0, 0.2), ("mouthFrown", 0.0, 0.3)],
    "disgust": [("noseSneer", 0.4, 1.0), ("mouthUpperUp", 0.3, 1.0), ("browDown", 0.0, 0.4), ("cheekSquint", 0.0, 0.4),
                ("mouthFrown", 0.0, 0.3)],
    "fear": [("browInnerUp", 0.4, 1.0), ("browOuterUp", 0.3, 0.8), ("mouthStretch", 0.3, 1.0), ("eyeWide", 0.3, 1.0),
             ("jawOpen", 0.0, 0.3)],
}


def _ict_ids(base: str) -> list[int]:
    return [EI[base]] if base in EI else [EI[base + "_L"], EI[base + "_R"]]


def recipe_expressions(rng: np.random.Generator, name: str, n: int) -> np.ndarray:
    """(n, 53) ICT expressions for the emotion ``name`` (plus a little of up to two other channels)."""
    e = np.zeros((n, len(EXPRESSIONS)))
    for base, lo, hi in RECIPES[name]:
        v = rng.uniform(lo, hi, n)
        for i in _ict_ids(base):
            e[:, i] = np.clip(v * (1 + rng.uniform(-0.15, 0.15, n)), 0, 1)
    pool = [i for i, c in enumerate(EXPRESSIONS) if not c.startswith("eyeLook")]
    for _ in range(2):
        j = rng.choice(pool, n)
        add = rng.uniform(0, 0.15, n) * (rng.random(n) < 0.5)
        e[np.arange(n), j] = np.maximum(e[np.arange(n), j], add)
    return e


def observe(gen: Generator, rng: np.random.Generator, identity: np.ndarray, expression: np.ndarray) -> np.ndarray:
    """Geometric features (n, F) of noisy landmark observations of ``identity`` (n, 100) with ``expression``."""
    n = len(expression)
    params = gen.sample_params(n, rng)
    params["identity"] = identity.astype(np.float32)
    rot = params["rotation"]
    centre = params["translation"] + P.euler_to_rotation(rot[:, 0], rot[:, 1], rot[:, 2]) @ P.FACE_CENTRE
    rot = params["rotation"] = rot * POSE_SCALE          # the face centre stays where it was
    params["translation"] = centre - P.euler_to_rotation(rot[:, 0], rot[:, 1], rot[:, 2]) @ P.FACE_CENTRE
    params["expression"] = P.gazes_to_expressions(params["gaze"], expression).astype(np.float32)
    lm = gen.observe(params, rng)
    return FT.geometric_features(FT.human_points(lm)), params["expression"]


def build(identities: int = 300, neutrals: int = 2, per_class: int = 2, generic: int = 4,
          neutral_views: int = 4, seed: int = 0) -> dict:
    gen = Generator()
    rng = np.random.default_rng(seed)
    emotions = [c for c in EMOTIONS if c != "neutral"]
    feats, ict, ident, kind, neutral_abs = [], [], [], [], []
    for k in range(identities):
        idw = P.sample_identity(rng)
        ref, _ = observe(gen, rng, np.repeat(idw[None], neutral_views, 0), np.zeros((neutral_views, 53)))
        neutral = ref.mean(0)
        neutral_abs.append(neutral)
        parts = [np.zeros((neutrals, 53))] + [recipe_expressions(rng, c, per_class) for c in emotions] \
            + [P.sample_expressions(rng, generic)]
        kinds = [0] * neutrals + [1] * (per_class * len(emotions)) + [2] * generic
        e = np.concatenate(parts)
        f, e_obs = observe(gen, rng, np.repeat(idw[None], len(e), 0), e)
        feats.append(FT.relative(f, neutral))
        ict.append(e_obs)
        ident += [k] * len(e)
        kind += kinds
    f = np.concatenate(feats).astype(np.float32)
    arkit = ict_to_arkit(np.concatenate(ict))
    ok = np.isfinite(f).all(1)
    arkit, f = arkit[ok], f[ok]
    classes = classify(arkit)
    scale = np.maximum(np.percentile(np.abs(f), 95, axis=0), 1e-6).astype(np.float32)
    return {"coefficients": arkit.astype(np.float16), "features": f, "classes": classes,
            "identity": np.asarray(ident, np.int16)[ok], "kind": np.asarray(kind, np.int8)[ok],
            "neutral_features": np.stack(neutral_abs).astype(np.float32), "scale": scale,
            "feature_names": np.array(FT.FEATURE_NAMES), "class_names": np.array(EMOTIONS),
            "channels": np.array(ARKIT_52), "seed": np.int64(seed)}


def ict_points(gen: Generator | None = None) -> dict:
    """The 20 named points of ICT's mean face in its head frame (cm; x the subject's left, y up, z out
    of the face): the neutral ``p0`` (20, 3) and each ICT expression's displacement at weight 1
    ``deltas`` (53, 20, 3), with the ARKit channel feeding each expression (``arkit_index``).
    ``features.coefficient_features`` turns an estimator's 52 coefficients into geometric features
    with it (the expression an estimator reads, on an average face)."""
    from training.ict_model import EXPRESSIONS, arkit_name
    gen = gen or Generator()
    n = len(EXPRESSIONS)
    from training.ict_model import N_IDENTITY
    params = {"identity": np.zeros((n + 1, N_IDENTITY), np.float32),
              "expression": np.vstack([np.zeros((1, n)), np.eye(n)]).astype(np.float32),
              "gaze": np.zeros((n + 1, 2, 2), np.float32)}
    pts = gen.head_points(params)[:, FT.MEDIAPIPE_IDS]
    return {"p0": pts[0].astype(np.float32), "deltas": (pts[1:] - pts[0]).astype(np.float32),
            "expressions": np.array(EXPRESSIONS), "arkit_index": np.array([ARKIT_52.index(arkit_name(e))
                                                                           for e in EXPRESSIONS], np.int16),
            "landmarks": np.array(FT.LANDMARKS)}


def card(bank: dict, command: str, seconds: float, path: Path) -> str:
    f, c = bank["features"], bank["classes"]
    n = len(f)
    counts = ", ".join(f"{name} {int((c == i).sum())}" for i, name in enumerate(EMOTIONS))
    kinds = np.bincount(bank["kind"], minlength=3)
    rows = []
    for j, name in enumerate(FT.FEATURE_NAMES):
        v = f[:, j]
        rows.append(f"| {name} | {v.mean():+.4f} | {v.std():.4f} | {np.percentile(v, 5):+.4f} | "
                    f"{np.percentile(v, 95):+.4f} | {bank['scale'][j]:.4f} | {FT.FEATURES_DOC[name]} |")
    per_class = []
    for i, name in enumerate(EMOTIONS):
        m = f[c == i].mean(0) / bank["scale"] if (c == i).any() else np.full(f.shape[1], np.nan)
        top = np.argsort(-np.abs(m))[:3]
        per_class.append(f"- {name}: " + ", ".join(f"{FT.FEATURE_NAMES[t]} {m[t]:+.2f}" for t in top))
    rules = "\n".join(f"- **{k}**: " + " and ".join(f"`{ch}` ≥ {t}" for ch, t in v) for k, v in RULES.items())
    return f"""# Model card: ExprGen human expression bank (`models/trained/exprgen_human_bank.npz`)

- **What:** {n} human expressions for the `exprgen` retarget method (seed thesis ch. 6): per entry
  the 52 ARKit coefficients (`coefficients`, float16, `channels` order; tongueOut NaN), the geometric
  features relative to the identity's neutral (`features`, float32, `feature_names` order, in
  inter-ocular distances; `addon/methods/exprgen/features.py`), a prototype class (`classes`, int8
  index into `class_names` = `addon/tracking/expression.py` EMOTIONS), the identity index
  (`identity`), how the entry was made (`kind`: 0 neutral view, 1 emotion recipe, 2 general
  expression distribution), each identity's neutral features (`neutral_features`) and the per-feature
  spread (`scale` = 95th percentile of |feature|: a statistic; ExprGen normalises by the reach of the
  52 coefficients, `features.coefficient_reach`). {path.stat().st_size / 1e6:.2f} MB.
- **Source / licence:** no real data. The ICT FaceKit face model (USC ICT, MIT licence; see
  `../shared/data/ict_facekit/PROVENANCE.md`) through the project's analytic landmark generator
  (`training/synth_landmarks.py`: the ICT surface at the measured landmark correspondences, posed and
  projected, plus the landmark model's noise measured on renders). Identities ~ N(0, 1) (clipped at 3),
  head rotations at half the renders' range, gaze as the renders. Derived data of the MIT-licensed model
  (its notice: `../shared/data/ict_facekit/LICENSE.txt`); the bank is made by this project and
  ships under the extension's licence (GPL-3.0-or-later, `blender_manifest.toml`).
- **How made:** `{command}` ({seconds:.0f} s on the 2-core development machine). Per identity: the
  neutral = the mean features of 4 noisy neutral views (other head poses); then 2 new neutral views,
  2 recipe expressions per emotion (`RECIPES` in the script: the FACS-prototype channels at 0.3-1,
  ±15 % left/right asymmetry, plus up to two other channels at ≤ 0.15) and 4 draws of the renders'
  general expression distribution; each is read as a real track is (`human_points` frontalisation,
  `geometric_features`) and taken relative to the neutral. Entries made: neutral {kinds[0]}, recipe
  {kinds[1]}, general {kinds[2]}.
- **Class rules** (on the ARKit coefficients, not on the recipe; `classify` in the script): a term is
  the mean of a channel's Left/Right pair (alternatives `a|b`: the larger); a class's score is the
  smallest term / threshold; a class applies when its score ≥ 1 and the best-scoring one wins; none
  applies: neutral.
{rules}
- **Class counts:** {counts}.
- **Largest normalised class means** (feature / scale):
{chr(10).join(per_class)}
- **Feature statistics** (relative to the identity's neutral, inter-ocular distances):

| feature | mean | std | 5 % | 95 % | scale | definition |
|---|---|---|---|---|---|---|
{chr(10).join(rows)}

- **Limits:** synthetic ICT faces only; the classes are rule-derived prototypes (FACS-like), not
  human perception ratings; lip_upper / lip_lower are MediaPipe's outer-lip points 0 / 17 (the
  inner-lip points 13 / 14 back-project onto the lower lip of a closed-mouth character render).
- **Use / metrics:** the `exprgen` method's training set (retrieval + regression,
  `addon/methods/exprgen/model.py`) and its class centroids (the geometry critic); the matching
  weights were chosen on held-out identities of this bank; measured results on real clips:
  docs/benchmarks.md, exprgen section. sha256 in `exprgen_human_bank.json` (checked on load).

## `models/trained/exprgen_ict_points.npz` (same script)

The 20 named points on ICT's mean-identity face in its head frame (cm): the neutral `p0` (20, 3) and
each of the 53 ICT expressions' displacement at weight 1 (`deltas`, 53 x 20 x 3), with the ARKit
channel feeding each (`arkit_index`). `features.coefficient_features` puts an estimator's 52
coefficients on this average face (the expression held through a take). Derived from the MIT-licensed
ICT FaceKit model; noise-free; {POINTS.stat().st_size if POINTS.exists() else 0} bytes; sha256 in `exprgen_ict_points.json`.
"""


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--identities", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--card", type=Path, default=CARD)
    a = ap.parse_args(argv)
    t0 = time.time()
    bank = build(a.identities, seed=a.seed)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(a.out, **bank)
    np.savez_compressed(a.out.with_name(POINTS.name), **ict_points())
    for f in (a.out, a.out.with_name(POINTS.name)):      # sidecars: runtime.data_file checks the sha256
        f.with_suffix(".json").write_text(json.dumps({"name": f.stem, "file": f.name, "bytes": f.stat().st_size,
                                                      "sha256": hashlib.sha256(f.read_bytes()).hexdigest(),
                                                      "made_by": "python training/build_exprgen_bank.py"},
                                                     indent=1) + "\n")
    seconds = time.time() - t0
    command = "python training/build_exprgen_bank.py" + (f" --identities {a.identities}" if a.identities != 300 else "") \
        + (f" --seed {a.seed}" if a.seed else "")
    a.card.write_text(card(bank, command, seconds, a.out))
    print(f"{len(bank['features'])} entries -> {a.out} ({a.out.stat().st_size / 1e6:.2f} MB, {seconds:.1f} s)")
    print("classes:", {n: int((bank["classes"] == i).sum()) for i, n in enumerate(EMOTIONS)})


if __name__ == "__main__":
    main()
