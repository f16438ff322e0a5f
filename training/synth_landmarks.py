"""Analytic (landmarks, parameters) samples: the ICT model at the measured correspondences + a measured noise model.

No rendering: for random parameters (the same distributions as the renders, ``ict_params``) the
478 landmark points of the ICT surface (``training/data/ict_landmark_correspondence.npz``) are
posed and projected, and the landmark model's error, measured on the renders, is added:

    observed = clean(params) + s * R(theta) @ noise(params)

``s`` is the face scale (px per cm at the face centre), ``theta`` the image angle of the eye line,
so the noise lives in a face frame in centimetres (x along the eyes, y down the face, z depth).
The noise model (``training/data/ict_landmark_noise.npz``, fitted by ``fit_noise`` on the train
renders only) has three parts:

- a mean that depends on the parameters: ridge regression of the face-frame residual on pose
  terms, the 53 expression weights, their squares and the first identity weights (the landmark
  model's biases: e.g. how far it under-reads a blink);
- correlated noise: the top principal components of what remains, with Gaussian coefficients
  times a per-sample scale drawn from the renders' own distribution (heavy tails);
- independent per-coordinate noise for the rest.

``z`` follows the landmark model's convention (scaled like x, smaller = nearer, and - as measured
on the renders - zero mean over the 468 mesh points): ``z = z_scale * depth * s`` minus its mean
over landmarks 0-467, with ``z_scale`` (0.97) measured on the renders; noisy z is re-centred too.

    python training/synth_landmarks.py --fit          # fit the noise model on the train renders
    python training/synth_landmarks.py --verify       # compare on the render parameters (train, val)
    python training/synth_landmarks.py --bench 200000 # samples per second
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from training import ict_params as P  # noqa: E402
from training.ict_model import EyeRig, ICTModel, N_IDENTITY  # noqa: E402

DATA = ROOT / "training" / "data"
TABLE = DATA / "ict_landmark_correspondence.npz"
NOISE = DATA / "ict_landmark_noise.npz"
N_LANDMARKS = 478
N_MESH = 468                  # the face mesh points (the rest are the irises)
EYE_LINE = (33, 263)          # subject's right / left eye outer corners
N_ID_FEATURES = 10
N_COMPONENTS = 24
MEAN_RANK = 32
PARAM_KEYS = ("identity", "expression", "gaze", "rotation", "translation", "focal", "image_size")


def features(params: dict) -> np.ndarray:
    """(N, F) regression features of the noise mean: 1, pose terms, expression, expression^2, identity."""
    rot = np.asarray(params["rotation"], np.float64)
    y, p, r = rot[:, 0] / P.YAW_MAX, rot[:, 1] / P.PITCH_MAX, rot[:, 2] / P.ROLL_MAX
    e = np.asarray(params["expression"], np.float64)
    idw = np.asarray(params["identity"], np.float64)[:, :N_ID_FEATURES]
    pose = np.stack([y, p, r, y * y, p * p, r * r, y * p, y ** 3, p ** 3, np.abs(y) * p], 1)
    return np.concatenate([np.ones((len(y), 1)), pose, e, e * e, idw / 3.0], 1)


class Generator:
    """``generate(n, seed)`` -> dict of arrays; ``clean(params)`` / ``observe(params, rng)`` for given parameters."""

    def __init__(self, table: Path | dict = TABLE, noise: Path | dict | None = NOISE,
                 model: ICTModel | str | Path | None = None, size: int = 256):
        self.model = model if isinstance(model, ICTModel) else ICTModel(model)
        t = table if isinstance(table, dict) else dict(np.load(table))
        self.table = t
        self.basis = self.model.basis(t["vertices"], t["weights"])
        self.rig = EyeRig(self.model)
        self.z_scale = float(t["z_scale"])
        # landmarks on an eyeball turn with that eye
        self.eye_of = np.full(N_LANDMARKS, -1)
        for k, ids in enumerate(self.rig.eyeballs):
            on = np.isin(t["vertices"], ids).all(1)
            self.eye_of[on] = k
        self.size = size
        self.noise = None
        if noise is not None:
            self.noise = noise if isinstance(noise, dict) else (dict(np.load(noise)) if Path(noise).exists() else None)

    # -- parameters ----------------------------------------------------------------------------
    def sample_params(self, n: int, rng: np.random.Generator) -> dict:
        """Draws from the render distributions (``ict_params.sample_frame``), vectorised."""
        size = self.size
        identity = np.clip(rng.standard_normal((n, N_IDENTITY)), -P.IDENTITY_CLIP, P.IDENTITY_CLIP).astype(np.float32)
        gaze = P.sample_gazes(rng, n).astype(np.float32)
        expression = P.gazes_to_expressions(gaze, P.sample_expressions(rng, n))
        lim = np.array([P.YAW_MAX, P.PITCH_MAX, P.ROLL_MAX])
        rotation = rng.uniform(-1, 1, (n, 3)) * lim
        dist = np.exp(rng.uniform(*np.log(P.DISTANCE_CM), n))
        frac = rng.uniform(*P.FACE_FRACTION, n)
        focal = frac * size * dist / P.HEAD_WIDTH_CM
        off = rng.uniform(-0.10, 0.10, (n, 2)) * (size * dist / focal)[:, None]
        r = P.euler_to_rotation(rotation[:, 0], rotation[:, 1], rotation[:, 2])
        translation = np.c_[off, -dist] - r @ P.FACE_CENTRE
        return {"identity": identity, "expression": expression, "gaze": gaze, "rotation": rotation,
                "translation": translation, "focal": focal, "image_size": np.full((n, 2), size, np.int32)}

    # -- geometry ------------------------------------------------------------------------------
    def head_points(self, params: dict) -> np.ndarray:
        """(N, 478, 3) correspondence points in the head frame (eyeball points turned by the gaze)."""
        idw = np.asarray(params["identity"], np.float32)
        pts = self.basis.points(idw, params["expression"]).astype(np.float64)
        on_eye = self.eye_of >= 0
        if on_eye.any():
            c = self.rig.centres(idw).astype(np.float64)                # (N, 2, 3)
            rot = self.rig.rotations(params["gaze"])                      # (N, 2, 3, 3)
            for k in range(2):
                m = self.eye_of == k
                q = pts[:, m] - c[:, k, None]
                pts[:, m] = np.einsum("nij,npj->npi", rot[:, k], q) + c[:, k, None]
        return pts

    def clean(self, params: dict) -> dict[str, np.ndarray]:
        """Noise-free landmarks (N, 478, 3) in image px / landmark-model z, with scale and eye-line angle."""
        pts = self.head_points(params)
        rot = np.asarray(params["rotation"], np.float64)
        r = P.euler_to_rotation(rot[:, 0], rot[:, 1], rot[:, 2])
        t = np.asarray(params["translation"], np.float64)
        cam = np.matmul(pts, r.transpose(0, 2, 1)) + t[:, None]
        centre = r @ P.FACE_CENTRE + t
        size = np.asarray(params["image_size"], np.float64)
        f = np.asarray(params["focal"], np.float64)
        depth = -cam[..., 2]
        dc = -centre[:, 2]
        s = f / dc
        lm = np.empty(cam.shape)
        lm[..., 0] = (size[:, 0, None] / 2 - 0.5) + f[:, None] * cam[..., 0] / depth
        lm[..., 1] = (size[:, 1, None] / 2 - 0.5) - f[:, None] * cam[..., 1] / depth
        lm[..., 2] = self.z_scale * depth * s[:, None]
        lm[..., 2] -= lm[:, :N_MESH, 2].mean(1, keepdims=True)     # the landmark model's z: mean 0 over 468
        d = lm[:, EYE_LINE[1], :2] - lm[:, EYE_LINE[0], :2]
        return {"landmarks": lm, "scale": s, "angle": np.arctan2(d[:, 1], d[:, 0])}

    @staticmethod
    def to_face_frame(residual: np.ndarray, scale: np.ndarray, angle: np.ndarray) -> np.ndarray:
        """Image-px residuals (N, 478, 3) -> face frame, cm."""
        c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
        x, y = residual[..., 0], residual[..., 1]
        out = np.stack([c * x + s * y, -s * x + c * y, residual[..., 2]], -1)
        return out / scale[:, None, None]

    @staticmethod
    def from_face_frame(noise: np.ndarray, scale: np.ndarray, angle: np.ndarray) -> np.ndarray:
        c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
        x, y = noise[..., 0], noise[..., 1]
        out = np.stack([c * x - s * y, s * x + c * y, noise[..., 2]], -1)
        return out * scale[:, None, None]

    # -- noise ---------------------------------------------------------------------------------
    def noise_mean(self, params: dict) -> np.ndarray:
        """(N, 478, 3) face-frame mean residual (cm) predicted from the parameters."""
        nm = self.noise
        phi = (features(params) - nm["feature_mean"]) / nm["feature_std"]
        phi[:, 0] = 1.0
        mean = (phi @ nm["mean_coef"].astype(np.float64)) @ nm["mean_basis"].astype(np.float64)
        return (mean + nm["mean_offset"]).reshape(-1, N_LANDMARKS, 3)

    def sample_noise(self, params: dict, rng: np.random.Generator) -> np.ndarray:
        """(N, 478, 3) face-frame residuals (cm): mean + scale * (PCA part) + independent part."""
        nm = self.noise
        n = len(params["focal"])
        comps = nm["components"].astype(np.float64)           # (K, 1434), rows scaled by their std
        k = len(comps)
        phi = (features(params) - nm["feature_mean"]) / nm["feature_std"]
        phi[:, 0] = 1.0
        size = np.exp(phi @ nm["scale_coef"].astype(np.float64))          # predicted RMS (cm)
        mult = rng.choice(nm["scale_samples"], n) * size       # per-sample scale (heavy tails)
        coef = rng.standard_normal((n, k)) * mult[:, None]
        indep = rng.standard_normal((n, comps.shape[1]), dtype=np.float32) * nm["sigma"] * mult[:, None]
        return self.noise_mean(params) + (coef @ comps + indep).reshape(n, N_LANDMARKS, 3)

    def observe(self, params: dict, rng: np.random.Generator, clean: dict | None = None,
                noise: np.ndarray | None = None) -> np.ndarray:
        """Simulated landmark-model output (N, 478, 3) for the given parameters; ``noise`` (N, 478, 3),
        face-frame cm, replaces the noise model's draw (e.g. residuals measured on renders)."""
        clean = clean or self.clean(params)
        if noise is None and self.noise is None:
            return clean["landmarks"]
        if noise is None:
            noise = self.sample_noise(params, rng)
        out = clean["landmarks"] + self.from_face_frame(noise, clean["scale"], clean["angle"])
        out[..., 2] -= out[:, :N_MESH, 2].mean(1, keepdims=True)
        return out

    def generate(self, n: int, seed: int = 0, chunk: int = 8192, with_clean: bool = False) -> dict[str, np.ndarray]:
        """``n`` samples (deterministic in (n, seed, chunk)); see docs/dataset-ict.md for the format."""
        if self.noise is None:
            raise FileNotFoundError(f"no noise model ({NOISE}): run python training/synth_landmarks.py --fit")
        rng = np.random.default_rng(seed)
        parts = []
        for start in range(0, n, chunk):
            m = min(chunk, n - start)
            params = self.sample_params(m, rng)
            clean = self.clean(params)
            lm = self.observe(params, rng, clean)
            out = {"landmarks": lm.astype(np.float32), "image_size": params["image_size"],
                   "expression": params["expression"], "identity": params["identity"],
                   "rotation": params["rotation"].astype(np.float32), "gaze": params["gaze"],
                   "translation": params["translation"].astype(np.float32),
                   "focal": params["focal"].astype(np.float32), "scale": clean["scale"].astype(np.float32)}
            if with_clean:
                out["landmarks_clean"] = clean["landmarks"].astype(np.float32)
            parts.append(out)
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def generate(n: int, seed: int = 0, **kwargs) -> dict[str, np.ndarray]:
    """Module-level convenience: ``Generator().generate(n, seed)``."""
    return Generator().generate(n, seed, **kwargs)


def stream(batch: int, seed: int = 0, generator: Generator | None = None):
    """Endless deterministic batches: batch ``i`` is ``generate(batch, seed=[seed, i])`` (bounded memory)."""
    gen = generator or Generator()
    i = 0
    while True:
        yield gen.generate(batch, seed=np.random.SeedSequence([seed, i]).generate_state(1)[0])
        i += 1


def rendered(split: str, generator: Generator | None = None) -> dict[str, np.ndarray]:
    """A rendered split in ``generate``'s format (``landmarks`` = the landmark model's output), plus
    ``landmarks_clean`` (the generator's noise-free landmarks for the same parameters), ``presence``,
    ``baseline_coefficients`` (52, ARKit order), ``baseline_rotation`` and, for val, ``sequence`` /
    ``sequence_frame``. Only samples the tracker found. Never train on "val"."""
    from training.correspondence import load_split  # noqa: PLC0415
    d = load_split(split)
    gen = generator or Generator(noise=None)
    params = render_params(d)
    clean = gen.clean(params)
    out = {"landmarks": d["obs_landmarks"].astype(np.float32), "image_size": d["image_size"].astype(np.int32),
           "expression": d["expression"].astype(np.float32), "identity": d["identity"].astype(np.float32),
           "rotation": d["rotation"].astype(np.float32), "gaze": d["gaze"].astype(np.float32),
           "translation": d["translation"].astype(np.float32), "focal": d["focal"].astype(np.float32),
           "scale": clean["scale"].astype(np.float32), "landmarks_clean": clean["landmarks"].astype(np.float32),
           "presence": d["obs_presence"].astype(np.float32),
           "baseline_coefficients": d["obs_coefficients"].astype(np.float32),
           "baseline_rotation": d["obs_rotation"].astype(np.float32), "index": d["index"]}
    for k in ("sequence", "sequence_frame"):
        if k in d:
            out[k] = d[k]
    return out


# -- fitting and verification ------------------------------------------------------------------------
def render_params(d: dict) -> dict:
    return {k: d[k] for k in PARAM_KEYS}


def residuals(gen: Generator, d: dict) -> tuple[np.ndarray, dict]:
    """Face-frame residuals (N, 478, 3) cm of the observed renders against the clean generator."""
    clean = gen.clean(render_params(d))
    res = d["obs_landmarks"].astype(np.float64) - clean["landmarks"]
    return gen.to_face_frame(res, clean["scale"], clean["angle"]), clean


def _ridge(x: np.ndarray, y: np.ndarray, lam: float) -> np.ndarray:
    reg = lam * np.eye(x.shape[1])
    reg[0, 0] = 0.0
    return np.linalg.solve(x.T @ x + reg, x.T @ y)


def fit_noise(d: dict, gen: Generator, lams=(1, 3, 10, 30, 100, 300, 1000, 3000), folds: int = 5, seed: int = 0,
              verbose: bool = True) -> dict[str, np.ndarray]:
    """Fit the noise model on observed renders ``d`` (the train split)."""
    res, _ = residuals(gen, d)
    n = len(res)
    y = res.reshape(n, -1)
    phi = features(render_params(d))
    mu, sd = phi.mean(0), phi.std(0)
    sd[sd < 1e-9] = 1.0
    mu[0], sd[0] = 0.0, 1.0
    x = (phi - mu) / sd
    order = np.random.default_rng(seed).permutation(n)
    fold = np.empty(n, int)
    fold[order] = np.arange(n) % folds
    cv, oof = {}, {}
    for lam in lams:
        pred = np.empty_like(y)
        for f in range(folds):
            tr, te = fold != f, fold == f
            pred[te] = x[te] @ _ridge(x[tr], y[tr], lam)
        cv[lam] = float(((y - pred) ** 2).mean())
        oof[lam] = pred
    lam = min(cv, key=cv.get)
    w = _ridge(x, y, lam)
    # the mean, stored in reduced rank: offset + (phi @ coef) @ basis
    fitted = x @ w
    offset = fitted.mean(0)
    _, fs, fvt = np.linalg.svd(fitted - offset, full_matrices=False)
    rank = int(min(MEAN_RANK, len(fs)))
    basis = fvt[:rank]
    coef_w = (w - np.outer(np.eye(len(w))[0], offset)) @ basis.T       # offset removed from the intercept
    # what the mean does not explain, out of fold (the noise a held-out render sees)
    rest = y - oof[lam]
    # its overall size depends on the parameters (pose, expression): ridge fit of log RMS per render
    log_rms = np.log(np.sqrt((rest ** 2).mean(1)))
    scv = {}
    for slam in lams:
        pred = np.empty(n)
        for f in range(folds):
            tr, te = fold != f, fold == f
            pred[te] = x[te] @ _ridge(x[tr], log_rms[tr, None], slam)[:, 0]
        scv[slam] = float(((log_rms - pred) ** 2).mean())
    slam = min(scv, key=scv.get)
    scale_w = _ridge(x, log_rms[:, None], slam)[:, 0]
    rms_pred = np.exp(x @ scale_w)
    unit = rest / rms_pred[:, None]
    u, sv, vt = np.linalg.svd(unit - unit.mean(0), full_matrices=False)
    k = min(N_COMPONENTS, n // 4)
    std_k = sv[:k] / np.sqrt(n - 1)
    comps = vt[:k] * std_k[:, None]
    left = unit - unit.mean(0) - (u[:, :k] * sv[:k]) @ vt[:k]
    sigma = left.std(0)
    # per-sample multiplier: what the predicted size leaves (mean square 1 over renders)
    mult = np.sqrt((unit ** 2).mean(1))
    mult = mult / np.sqrt((mult ** 2).mean())
    var_total = ((y - y.mean(0)) ** 2).sum()
    if verbose:
        print(f"noise fit on {n} renders, {x.shape[1]} features: ridge lambda {lam} (CV MSE {cv[lam]:.4g}; "
              f"no-mean MSE {float((y ** 2).mean()):.4g}); the mean explains {1 - (rest ** 2).sum() / (y ** 2).sum():.1%}"
              f" of the residual energy out of fold ({1 - ((rest - rest.mean(0)) ** 2).sum() / var_total:.1%} of its "
              f"variance); mean rank {rank} keeps {(fs[:rank] ** 2).sum() / (fs ** 2).sum():.2%}; "
              f"{k} components explain {(sv[:k] ** 2).sum() / (sv ** 2).sum():.1%} of the rest; its log RMS is "
              f"predicted with R^2 {1 - scv[slam] / log_rms.var():.2f} (lambda {slam})")
    return {"mean_coef": coef_w.astype(np.float32), "mean_basis": basis.astype(np.float32),
            "mean_offset": offset.astype(np.float32), "feature_mean": mu, "feature_std": sd,
            "ridge_lambda": np.float32(lam), "components": comps.astype(np.float32), "sigma": sigma.astype(np.float32),
            "scale_samples": mult.astype(np.float32), "scale_coef": scale_w.astype(np.float32),
            "scale_lambda": np.float32(slam), "n_renders": np.int32(n),
            "rest_mean": rest.mean(0).astype(np.float32)}


def compare(gen: Generator, d: dict, seed: int = 0, label: str = "") -> dict:
    """Observed vs generated residual statistics on the renders' own parameters (px and cm)."""
    from training.correspondence import REGION_NAMES  # noqa: PLC0415
    params = render_params(d)
    clean = gen.clean(params)
    rng = np.random.default_rng(seed)
    gen_lm = gen.observe(params, rng, clean)
    obs = d["obs_landmarks"].astype(np.float64)
    r_obs = obs - clean["landmarks"]
    r_gen = gen_lm - clean["landmarks"]
    region = gen.table["region"]
    out = {}
    mean_pred = gen.from_face_frame(gen.noise_mean(params), clean["scale"], clean["angle"])
    rows = []
    for k, name in enumerate(list(REGION_NAMES) + ["all"]):
        m = region == k if name != "all" else np.ones(N_LANDMARKS, bool)
        if not m.any():
            continue
        eo = np.linalg.norm(r_obs[:, m, :2], axis=-1)
        eg = np.linalg.norm(r_gen[:, m, :2], axis=-1)
        em = np.linalg.norm((r_obs - mean_pred)[:, m, :2], axis=-1)
        rows.append((name, m.sum(), np.median(eo), np.median(eg), np.percentile(eo, 90), np.percentile(eg, 90),
                     np.median(em), np.std(r_obs[:, m, 2]), np.std(r_gen[:, m, 2])))
    # per-landmark spread agreement
    so = r_obs[..., :2].std(0).ravel()
    sg = r_gen[..., :2].std(0).ravel()
    out["rows"] = rows
    out["spread_corr"] = float(np.corrcoef(so, sg)[0, 1])
    out["bias_corr"] = float(np.corrcoef(r_obs[..., :2].mean(0).ravel(), r_gen[..., :2].mean(0).ravel())[0, 1])
    print(f"{label}: {len(obs)} renders; |obs - clean| vs |generated - clean| (px, x/y)")
    print(f"  {'region':16s} {'n':>3s} {'obs med':>8s} {'gen med':>8s} {'obs p90':>8s} {'gen p90':>8s} "
          f"{'obs-mean med':>12s} {'z sd obs':>8s} {'z sd gen':>8s}")
    for row in rows:
        print(f"  {row[0]:16s} {row[1]:3d} " + " ".join(f"{v:8.2f}" for v in row[2:6]) +
              f" {row[6]:12.2f} {row[7]:8.2f} {row[8]:8.2f}")
    print(f"  per-landmark std corr {out['spread_corr']:.3f}, mean-bias corr {out['bias_corr']:.3f}")
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fit", action="store_true")
    ap.add_argument("--verify", action="store_true")
    ap.add_argument("--bench", type=int, default=0)
    a = ap.parse_args(argv)
    from training.correspondence import load_split  # noqa: PLC0415
    if a.fit:
        gen = Generator(noise=None)
        nm = fit_noise(load_split("train"), gen)
        DATA.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(NOISE, **nm)
        print(f"wrote {NOISE} ({NOISE.stat().st_size} bytes)")
    if a.verify:
        gen = Generator()
        for split in ("train", "val"):
            try:
                compare(gen, load_split(split), label=split)
            except FileNotFoundError as e:
                print(e)
    if a.bench:
        gen = Generator()
        t0 = time.perf_counter()
        out = gen.generate(a.bench, seed=0)
        dt = time.perf_counter() - t0
        print(f"generated {a.bench} samples in {dt:.1f} s ({a.bench / dt:,.0f} samples/s); "
              f"landmarks {out['landmarks'].shape}")


if __name__ == "__main__":
    main()
