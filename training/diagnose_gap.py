"""Where the Mimic expression model loses accuracy on rendered faces: the measurements behind the
accuracy benchmark's missed gates (issue: "MAE on active entries <= 0.5 x the baseline's").

    python training/diagnose_gap.py            # ~5 min on 2 cores; prints, writes docs/benchmarks.md <!-- gap -->

Everything here reads the *train* renders only (``.cache/ict_renders/train.npz`` and the PNGs
beside it), split by index: ``dev`` = index % 5 == 4 (the fine-tuning dev set of
``train_mimic.py``), ``fit`` = the rest. The held-out val sequences are never read. Scores are in
ARKit's channels like the benchmark (ICT _L/_R splits averaged, tongueOut ignored), per frame.

1. **Domain gap**: the bundled network and the MediaPipe baseline on the landmark model's real
   reading of each dev render vs on analytic landmarks for the same parameters
   (``synth_landmarks.Generator.observe``: the measured noise model).
2. **Identity**: the network given the render's true identity (an oracle personalisation) vs none.
3. **Landmark information in the eyes**: ridge regression (fit on ``fit``, scored on ``dev``) of the
   seven ICT eye channels of each eye from that eye's mesh landmarks, from the iris model's 71
   eye-contour + 5 iris points (``models/iris_landmark.onnx`` on a 64 px eye crop), and from both.
4. **Image second stage** (the seed thesis's optional eye/mouth stage): a small CNN on two 24x32
   eye crops and a 32x48 mouth crop (grey, similarity-aligned on the eye / mouth corners) plus the
   network's 53 outputs, predicting a correction of them; trained on half and on all of ``fit``
   (a learning curve), scored on ``dev``; the same with a deeper CNN on the whole face (64 px,
   aligned on the eye centres).
5. **Fine-tuning on renders only**: the network's torch weights (``.cache/train_mimic``; checked
   against the bundled ONNX) fine-tuned on ``fit`` renders alone, scored on ``dev``.
6. **How predictable the landmark model's error is**: the out-of-fold share of the renders'
   landmark residual energy (observed - clean projection, face frame) that a ridge model explains
   from the render parameters, with the noise model's features and with more (expression x pose,
   appearance).
7. **A more faithful noise**: the network fine-tuned on analytic samples whose noise is the ``fit``
   renders' own residuals (the noise model's mean + a random render's unexplained residual), dev scores.
8. **The landmark model's own features**: kernel ridge (linear kernel; fit on ``fit``, scored on
   ``dev``) from the landmark network's penultimate feature map (128 x 2 x 2, of which the 478
   landmarks are a linear read-out) and from an earlier one (128 x 4 x 4), on the tracker's crop.
9. **Which part of the reading hurts**: the network on the dev renders' analytic landmarks carrying
   parts of the renders' own error: the noise model's mean alone; the mean + another dev render's
   unexplained residual (same distribution, unrelated to this face); the mean + this render's own
   unexplained residual with its sign flipped. The real reading is the mean + its own residual.
10. **Reading gain**: per render and face region, the projection of the unexplained residual on the
   expression's own displacement (as the noise model reads it), i.e. how much more or less of the
   expression the landmark model reports than the noise model expects (0 = as expected, -1 = none
   of it); its spread next to the same projection of another render's residual (the spread noise
   alone gives), and the out-of-fold R^2 with which ridge models of the render parameters
   (appearance, pose, identity, expression) predict it.
11. **Recalibration / stacking**: per-channel gain and dead zone on the network's output, and a
   model on the network's + the baseline's outputs (fitted on ``fit``, scored on ``dev``).
12. **A pretrained expression network's features**: the FER classifier's (``models/fer_emotion.onnx``,
   trained on real faces) last feature map (128 x 4 x 4) and a pooled earlier one (64) on fer's
   crop of the landmark box; ridge models of the network's error from them + its output.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
import _package  # noqa: E402

_package.ensure()

import cv2  # noqa: E402

from mimic.addon.tracking import estimators  # noqa: E402
from training.bench_accuracy import SCORED  # noqa: E402
from training.ict_model import EXPRESSIONS, ict_to_arkit  # noqa: E402

RENDERS = ROOT / ".cache" / "ict_renders" / "train"
WEIGHTS = ROOT / ".cache" / "train_mimic" / "mimic_expression.pt"
EYE_CHANNELS = ("eyeBlink", "eyeSquint", "eyeWide", "eyeLookUp", "eyeLookDown", "eyeLookIn", "eyeLookOut")
# (outer corner, inner corner, mirrored) per eye: subject's right (ICT _R), left (ICT _L)
EYES = ((33, 133, False, "_R"), (263, 362, True, "_L"))
MOUTH_CORNERS = (61, 291)
EYE_CROP, MOUTH_CROP = (24, 32), (32, 48)          # (height, width)
FACE_CROP = 64                                     # the whole-face variant of the image stage


# -- scoring ---------------------------------------------------------------------------------------
def scores(pred_ict: np.ndarray, truth_ict: np.ndarray) -> tuple[float, float]:
    """(MAE all entries, MAE active entries) in ARKit's scored channels of ICT-space predictions."""
    return arkit_scores(ict_to_arkit(np.clip(np.nan_to_num(pred_ict), 0, 1)), truth_ict)


def arkit_scores(pred_arkit: np.ndarray, truth_ict: np.ndarray) -> tuple[float, float]:
    """The same for predictions already in ARKit's 52 channels."""
    t = ict_to_arkit(truth_ict)[:, SCORED]
    e = np.abs(np.nan_to_num(pred_arkit[:, SCORED]) - t)
    return float(e.mean()), float(e[t > 0.1].mean())


# -- crops -----------------------------------------------------------------------------------------
def similarity(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """2x3 similarity taking the two points ``src`` onto ``dst``."""
    vs, vd = src[1] - src[0], dst[1] - dst[0]
    s = np.linalg.norm(vd) / max(np.linalg.norm(vs), 1e-9)
    a = np.arctan2(vd[1], vd[0]) - np.arctan2(vs[1], vs[0])
    m = np.array([[s * np.cos(a), -s * np.sin(a), 0.0], [s * np.sin(a), s * np.cos(a), 0.0]])
    m[:, 2] = dst[0] - m[:, :2] @ src[0]
    return m


def face_crops(grey: np.ndarray, lm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two eye crops (2, 24, 32) (the subject's left eye mirrored, so both have the outer corner on
    the left) and a mouth crop (32, 48), float grey, aligned on the corners."""
    (eh, ew), (mh, mw) = EYE_CROP, MOUTH_CROP
    eyes = []
    for outer, inner, mirrored, _ in EYES:
        left, right = [5.0, eh * 0.55], [ew - 5.0, eh * 0.55]
        dst = np.array([right, left] if mirrored else [left, right])
        p = cv2.warpAffine(grey, similarity(lm[[outer, inner], :2], dst), (ew, eh), flags=cv2.INTER_AREA,
                           borderMode=cv2.BORDER_REPLICATE)
        eyes.append(p[:, ::-1] if mirrored else p)
    dst = np.array([[10.0, mh * 0.4], [mw - 10.0, mh * 0.4]])
    mouth = cv2.warpAffine(grey, similarity(lm[list(MOUTH_CORNERS), :2], dst), (mw, mh), flags=cv2.INTER_AREA,
                           borderMode=cv2.BORDER_REPLICATE)
    return np.stack(eyes), mouth


def iris_points(session, image_bgr: np.ndarray, lm: np.ndarray) -> np.ndarray:
    """(2, 76, 2) the iris model's 71 eye-contour + 5 iris points (image px) for both eyes: a square
    64 px crop centred between the eye corners, 2.3 eye widths wide (the left eye mirrored)."""
    name = session.get_inputs()[0].name
    out = []
    h = 32.0 / 2.3                                  # half the eye width in the 64 px crop
    for outer, inner, mirrored, _ in EYES:
        left, right = [32.0 - h, 32.0], [32.0 + h, 32.0]
        dst = np.array([right, left] if mirrored else [left, right])
        m = similarity(lm[[outer, inner], :2].astype(np.float64), dst)
        crop = cv2.warpAffine(image_bgr, m, (64, 64), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        if mirrored:
            crop = crop[:, ::-1]
        x = (cv2.cvtColor(np.ascontiguousarray(crop), cv2.COLOR_BGR2RGB).astype(np.float32) / 127.5 - 1.0)[None]
        contour, iris = session.run(None, {name: x})
        pts = np.concatenate([contour.reshape(71, 3), iris.reshape(5, 3)])[:, :2]
        if mirrored:
            pts[:, 0] = 63.0 - pts[:, 0]
        inv = cv2.invertAffineTransform(m)
        out.append(pts @ inv[:, :2].T + inv[:, 2])
    return np.stack(out)


def eye_frame(points: np.ndarray, lm: np.ndarray, outer: int, inner: int) -> np.ndarray:
    """(N, P, 2) image points -> (N, 2P) in the eye's frame (origin between the corners, x along the
    eye, unit = eye width)."""
    a, b = lm[:, outer, :2], lm[:, inner, :2]
    c, v = (a + b) / 2, b - a
    w, ang = np.linalg.norm(v, axis=1), np.arctan2(v[:, 1], v[:, 0])
    q = points - c[:, None]
    ca, sa = np.cos(-ang)[:, None], np.sin(-ang)[:, None]
    x = (ca * q[..., 0] - sa * q[..., 1]) / w[:, None]
    y = (sa * q[..., 0] + ca * q[..., 1]) / w[:, None]
    return np.concatenate([x, y], 1)


def ridge_eye_scores(feats: np.ndarray, y: np.ndarray, fit: np.ndarray) -> tuple[float, float]:
    """Best (over the ridge weight) dev (MAE all, MAE active) of a ridge fit on ``fit`` rows."""
    x = np.c_[feats, np.ones(len(feats))]
    best = None
    for lam in (1e-3, 1e-2, 1e-1, 1.0, 10.0):
        w = np.linalg.solve(x[fit].T @ x[fit] + lam * np.eye(x.shape[1]), x[fit].T @ y[fit])
        p = np.clip(x[~fit] @ w, 0, 1)
        e, act = np.abs(p - y[~fit]), y[~fit] > 0.1
        cand = (float(e.mean()), float(e[act].mean()))
        if best is None or cand[1] < best[1]:
            best = cand
    return best


# -- the image second stage ---------------------------------------------------------------------------
def face_crop(grey: np.ndarray, lm: np.ndarray) -> np.ndarray:
    """The whole face, FACE_CROP px square, float grey, the eye centres at fixed points (similarity)."""
    right, left = lm[[33, 133], :2].mean(0), lm[[263, 362], :2].mean(0)
    dst = np.array([[FACE_CROP * 0.3, FACE_CROP * 0.36], [FACE_CROP * 0.7, FACE_CROP * 0.36]])
    return cv2.warpAffine(grey, similarity(np.array([right, left]), dst), (FACE_CROP, FACE_CROP),
                          flags=cv2.INTER_AREA, borderMode=cv2.BORDER_REPLICATE)


def crop_stage(crops: dict, first, truth, fit_rows, dev_rows, epochs: int = 30, seed: int = 0) -> list:
    """Train a CNN correcting the network's output from image crops on ``fit_rows``; returns
    [(epoch, dev MAE all, dev MAE active)] every 5 epochs. ``crops``: ``{"eyes": (N, 2, h, w),
    "mouth": (N, h, w)}`` (one small trunk each, the two eyes sharing theirs) or ``{"face": (N, s, s)}``
    (a deeper trunk)."""
    import torch
    from torch import nn
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)

    def t(a):
        return torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float32)

    def standardise(x):
        return (x - x.mean((-2, -1), keepdim=True)) / (x.std((-2, -1), keepdim=True) + 1e-2)

    def trunk(widths):
        layers, c = [], 1
        for w in widths:
            layers += [nn.Conv2d(c, w, 3, padding=1), nn.GELU(), nn.MaxPool2d(2)]
            c = w
        return nn.Sequential(*layers, nn.Flatten())

    class Stage(nn.Module):
        def __init__(self):
            super().__init__()
            widths = (8, 16, 32) if "eyes" in crops else (16, 32, 64, 64)
            self.trunks = nn.ModuleDict({k: trunk(widths) for k in crops})
            n_in = sum(self.trunks[k](torch.zeros((1, 1) + v.shape[-2:])).shape[1] * (v.shape[1] if v.ndim == 4 else 1)
                       for k, v in crops.items())
            self.head = nn.Sequential(nn.Linear(n_in + 53, 256), nn.GELU(), nn.Linear(256, 53))
            nn.init.zeros_(self.head[-1].weight)
            nn.init.zeros_(self.head[-1].bias)

        def forward(self, xs, s1):
            n = len(s1)
            feats = [self.trunks[k](standardise(x.reshape(-1, 1, *x.shape[-2:]))).reshape(n, -1) for k, x in xs.items()]
            return s1 + self.head(torch.cat(feats + [s1], 1))

    def jitter(x):
        dx, dy = rng.integers(-1, 2, 2)
        x = torch.roll(x, (int(dy), int(dx)), (-2, -1))
        return x ** t(rng.uniform(0.6, 1.4, (len(x),) + (1,) * (x.dim() - 1)))

    net = Stage()
    opt = torch.optim.AdamW(net.parameters(), 1e-3, weight_decay=1e-3)
    x_f = {k: t(v[fit_rows]) for k, v in crops.items()}
    x_d = {k: t(v[dev_rows]) for k, v in crops.items()}
    s_f, y_f, s_d = t(first[fit_rows]), t(truth[fit_rows]), t(first[dev_rows])
    out = []
    for ep in range(epochs):
        net.train()
        perm = rng.permutation(len(fit_rows))
        for k in range(0, len(perm), 32):
            i = perm[k:k + 32]
            p = net({n: jitter(v[i]) for n, v in x_f.items()}, s_f[i] + t(rng.normal(0, 0.02, (len(i), 53))))
            w = 1 + 2 * (y_f[i] > 0.1).float()
            loss = ((p - y_f[i]).abs() * w).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        if ep % 5 == 4:
            net.eval()
            with torch.no_grad():
                pd = net(x_d, s_d).numpy()
            out.append((ep + 1, *scores(pd, truth[dev_rows])))
    return out


def finetune(d: dict, fit: np.ndarray, transplant: bool = False, steps: int = 1500, every: int = 500) -> list | str:
    """The bundled network fine-tuned on the ``fit`` renders alone, or (``transplant``) on analytic
    samples carrying the fit renders' own residuals; [(step, dev MAE all, dev MAE active)]."""
    import torch
    from training import train_mimic as T
    from training.synth_landmarks import Generator
    if not WEIGHTS.exists():
        return f"skipped: no torch weights at {WEIGHTS} (python training/train_mimic.py writes them)"
    torch.set_num_threads(1)
    a = T.parse([])
    gen = Generator()
    tr = T.Trainer(a, gen)
    tr.net.load_state_dict(torch.load(WEIGHTS))
    rb = T.prepare(T.render_samples(gen, d), tr.k, tr.ref, tr.zs)
    est = estimators.create("mimic")          # the torch weights must be the bundled model's
    x = np.asarray(d["obs_landmarks"][:64], np.float32)
    diff = np.abs(tr.predict(rb["x"][:64])[0] - est.predict(x)["expression"]).max()
    if diff > 1e-3:
        return f"skipped: the torch weights at {WEIGHTS} are not the bundled model (max |diff| {diff:.2g})"
    train = {k: torch.as_tensor(v[fit]) for k, v in rb.items()}
    dev = {k: v[~fit] for k, v in rb.items()}
    opt = torch.optim.AdamW(tr.net.parameters(), lr=5e-4, weight_decay=1e-4)
    rng = np.random.default_rng(0)
    if transplant:
        from training.synth_landmarks import render_params, residuals
        res, _ = residuals(gen, d)
        bank = (res - gen.noise_mean(render_params(d)))[fit]

        def batch():
            params = gen.sample_params(256, rng)
            clean = gen.clean(params)
            noise = gen.noise_mean(params) + bank[rng.integers(0, len(bank), 256)]
            lm_ = gen.observe(params, rng, clean, noise=noise)
            s_ = dict(params, landmarks=lm_.astype(np.float32), landmarks_clean=clean["landmarks"].astype(np.float32),
                      scale=clean["scale"].astype(np.float32))
            return {k: torch.as_tensor(np.ascontiguousarray(v)) for k, v in T.prepare(s_, tr.k, tr.ref, tr.zs).items()}
    else:
        def batch():
            i = torch.as_tensor(rng.integers(0, len(train["x"]), 256))
            return {k: v[i] for k, v in train.items()}
    out = []
    for s in range(steps):
        tr.net.train()
        loss, _ = tr.loss(batch(), 0.3, hint_p=0.0)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(tr.net.parameters(), 5.0)
        opt.step()
        if (s + 1) % every == 0:
            e = T.evaluate(tr, dev)
            out.append((s + 1, e["mae"], e["mae_active"]))
    return out


def residual_predictability(gen, d: dict, folds: int = 5) -> dict:
    """Out-of-fold share of the renders' landmark-residual energy explained by ridge models of the
    render parameters (best ridge weight per feature set)."""
    from training.synth_landmarks import features, render_params, residuals
    res, _ = residuals(gen, d)
    n = len(res)
    y = res.reshape(n, -1)
    params = render_params(d)
    base = features(params)
    rot = np.asarray(params["rotation"], np.float64) / np.array([45.0, 25.0, 15.0])
    e = np.asarray(params["expression"], np.float64)
    app = np.concatenate([np.asarray(d[k], np.float64).reshape(n, -1) for k in sorted(d) if k.startswith("app_")], 1)
    sets = {"noise model's features (pose terms, expression, expression^2, identity)": base,
            "+ expression x yaw, expression x pitch": np.c_[base, e * rot[:, :1], e * rot[:, 1:2]],
            "+ appearance (albedo, lighting, background)": np.c_[base, app]}
    fold = np.arange(n) % folds
    total = float((y ** 2).sum())
    out = {}
    for name, f in sets.items():
        mu, sd = f.mean(0), f.std(0)
        sd[sd < 1e-9] = 1.0
        mu[0], sd[0] = 0.0, 1.0                 # the constant column stays
        x = (f - mu) / sd
        best = -np.inf
        for lam in (30.0, 100.0, 300.0, 1000.0):
            pred = np.empty_like(y)
            for k in range(folds):
                tr = fold != k
                reg = lam * np.eye(x.shape[1])
                reg[0, 0] = 0.0
                pred[~tr] = x[~tr] @ np.linalg.solve(x[tr].T @ x[tr] + reg, x[tr].T @ y[tr])
            best = max(best, 1.0 - float(((y - pred) ** 2).sum()) / total)
        out[name] = best
    return out


def reading_anatomy(gen, est, d: dict, fit: np.ndarray, seed: int = 0) -> dict:
    """9.: dev scores of the network on analytic landmarks carrying parts of the renders' own error."""
    from training.synth_landmarks import render_params, residuals
    dev = {k: (v[~fit] if np.ndim(v) and len(v) == len(fit) else v) for k, v in d.items()}
    params = render_params(dev)
    truth = np.asarray(dev["expression"], np.float32)
    res, clean = residuals(gen, dev)
    mean = gen.noise_mean(params)
    rng = np.random.default_rng(seed)
    other = rng.permutation(len(truth))
    while (other == np.arange(len(truth))).any():       # never a render's own residual
        other = rng.permutation(len(truth))
    parts = {"noise model's mean only": mean,
             "mean + another render's unexplained residual": mean + (res - mean)[other],
             "mean - its own unexplained residual (sign flipped)": 2 * mean - res,
             "mean + its own unexplained residual (= the real reading)": res}
    out = {}
    for name, noise in parts.items():
        lm = gen.observe(params, rng, clean, noise=noise).astype(np.float32)
        out[name] = scores(est.predict(lm)["expression"], truth)
    return out


def reading_gain(gen, d: dict, regions: dict, folds: int = 5) -> dict:
    """10.: per region, the spread of the per-render reading gain and how well render parameters predict it."""
    from training.synth_landmarks import render_params, residuals
    params = render_params(d)
    res, clean = residuals(gen, d)
    mean = gen.noise_mean(params)
    p0 = dict(params, expression=np.zeros_like(np.asarray(params["expression"])))
    c0 = gen.clean(p0)
    disp = gen.to_face_frame(clean["landmarks"] - c0["landmarks"], clean["scale"], clean["angle"])
    disp = disp + mean - gen.noise_mean(p0)                       # the expression as the noise model reads it
    u = res - mean
    n = len(u)
    app = np.concatenate([np.asarray(d[k], np.float64).reshape(n, -1) for k in sorted(d) if k.startswith("app_")], 1)
    rot = np.asarray(d["rotation"], np.float64)
    x_all = np.c_[app, rot, rot ** 2, np.asarray(d["identity"], np.float64)[:, :20], np.asarray(d["expression"])]
    fold = np.arange(n) % folds
    other = (np.arange(n) + n // 2) % n
    out = {}
    for name in ("eye_right", "eye_left", "brows", "mouth", "cheeks"):
        ids = regions[name]
        dr, ur = disp[:, ids].reshape(n, -1), u[:, ids].reshape(n, -1)
        nn2 = (dr * dr).sum(1)
        moving = nn2 > np.percentile(nn2, 30)                         # renders where this region moves
        g = (ur * dr).sum(1) / np.maximum(nn2, 1e-12)
        g_other = (ur[other] * dr).sum(1) / np.maximum(nn2, 1e-12)      # null: another render's residual
        x = x_all[moving]
        x = np.c_[np.ones(len(x)), (x - x.mean(0)) / (x.std(0) + 1e-9)]
        y, fo = g[moving], fold[moving]
        pred = np.empty_like(y)
        for k in range(folds):
            tr = fo != k
            pred[~tr] = x[~tr] @ np.linalg.solve(x[tr].T @ x[tr] + 30.0 * np.eye(x.shape[1]), x[tr].T @ y[tr])
        out[name] = {"renders": int(moving.sum()), "mean": float(y.mean()), "sd": float(y.std()),
                     "p10": float(np.percentile(y, 10)), "p90": float(np.percentile(y, 90)),
                     "null_mean": float(g_other[moving].mean()), "null_sd": float(g_other[moving].std()),
                     "r2_from_parameters": float(1.0 - ((y - pred) ** 2).mean() / y.var())}
    return out


def recalibration(first: np.ndarray, base_arkit: np.ndarray, truth: np.ndarray, fit: np.ndarray) -> dict:
    """11.: the network's ARKit output with a per-channel gain and dead zone (least active+all MAE on
    ``fit``), and a ridge model of the network's + the baseline's outputs, on ``dev``."""
    p = ict_to_arkit(np.clip(np.nan_to_num(first), 0, 1))[:, SCORED]
    b = np.nan_to_num(base_arkit)[:, SCORED]
    t = ict_to_arkit(truth)[:, SCORED]

    def cal(q, gain, dead):
        return np.clip((q - dead) * gain, 0, 1)

    grid = [(g, z) for g in (0.8, 1.0, 1.25, 1.5, 2.0) for z in (0.0, 0.05, 0.1, 0.2)]
    pc = np.empty_like(p)
    for c in range(p.shape[1]):
        best = min(grid, key=lambda gz: sum(_maes(cal(p[fit, c], *gz), t[fit, c])))
        pc[:, c] = cal(p[:, c], *best)
    x = np.c_[np.ones(len(p)), p, b]
    lam = 1.0 * np.eye(x.shape[1])
    lam[0, 0] = 0.0
    w = np.linalg.solve(x[fit].T @ x[fit] + lam, x[fit].T @ t[fit])
    return {"network": _maes(p[~fit], t[~fit]), "per-channel gain + dead zone": _maes(pc[~fit], t[~fit]),
            "ridge on network + baseline outputs": _maes(np.clip(x @ w, 0, 1)[~fit], t[~fit])}


def _maes(q: np.ndarray, t: np.ndarray) -> tuple[float, float]:
    """(MAE all, MAE active (truth > 0.1); 0 without any) of ARKit-space predictions vs truth, any shape."""
    e = np.abs(q - t)
    act = t > 0.1
    return float(e.mean()), float(e[act].mean()) if act.any() else 0.0


FEATURE_MAPS = {"penultimate (128x2x2)": ("model_5/model_4/model_3/p_re_lu_194/add", (1, 128, 2, 2)),
                "earlier (128x4x4)": ("model_5/model_4/model_3/add_80/add", (1, 128, 4, 4))}


def landmark_features(images: list, lm: np.ndarray) -> dict[str, np.ndarray]:
    """The landmark network's inner feature maps (flattened) on each render's tracking crop."""
    import onnx
    import onnxruntime as ort
    from onnx import TensorProto, helper
    from mimic.addon import runtime
    from mimic.addon.tracking.landmarker import INPUT_SIZE
    from mimic.addon.tracking.roi import from_landmarks
    model = onnx.load(str(runtime.model_path("face_landmarks_detector")))
    for name, shape in FEATURE_MAPS.values():
        model.graph.output.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, list(shape)))
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(model.SerializeToString(), opts, providers=["CPUExecutionProvider"])
    inp = sess.get_inputs()[0].name
    n_out = len(sess.get_outputs())
    out: dict[str, list] = {k: [] for k in FEATURE_MAPS}
    for im, p in zip(images, lm):
        crop = from_landmarks(p).crop(im, INPUT_SIZE)
        x = cv2.cvtColor(crop, cv2.COLOR_BGR2RGB).astype(np.float32)[None] / 255.0
        res = sess.run(None, {inp: x})
        for k, r in zip(FEATURE_MAPS, res[n_out - len(FEATURE_MAPS):]):
            out[k].append(r.ravel())
    return {k: np.stack(v) for k, v in out.items()}


FER_MAPS = ("add_4", "add_3")            # fer_emotion.onnx: 128 x 4 x 4 before the last conv; 64 x 8 x 8


def fer_features(images: list, lm: np.ndarray) -> dict[str, np.ndarray]:
    """12.: the FER network's inner feature maps on fer's own crop of each render's landmark box."""
    import onnx
    import onnxruntime as ort
    from onnx import TensorProto, helper
    from mimic.addon import runtime
    from mimic.addon.tracking.expression import INPUT_SIZE, crop_face_like_fer
    model = onnx.load(str(runtime.model_path("fer_emotion")))
    for name in FER_MAPS:
        model.graph.output.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, None))
    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    last, earlier = [], []
    for im, p in zip(images, lm):
        (x0, y0), (x1, y1) = p[:, :2].min(0), p[:, :2].max(0)
        crop = crop_face_like_fer(im, (int(x0), int(y0), int(x1 - x0), int(y1 - y0)))
        x = (cv2.resize(crop, (INPUT_SIZE, INPUT_SIZE)).astype(np.float32) / 255.0 - 0.5) * 2.0
        a, b = sess.run(list(FER_MAPS), {"image": x[None, :, :, None]})
        last.append(a.ravel())
        earlier.append(b.reshape(b.shape[0], b.shape[1], -1).mean(-1).ravel() if b.ndim == 4 else b.ravel())
    return {"last map (128x4x4)": np.stack(last), "earlier map, pooled (64)": np.stack(earlier)}


def correction_scores(feats: np.ndarray, first: np.ndarray, truth: np.ndarray, fit: np.ndarray) -> tuple[float, float]:
    """Dev scores of the network's ARKit output corrected by a ridge model of its error from
    ``feats`` + the output itself (ridge weight chosen on a held-out fifth of ``fit``)."""
    p = ict_to_arkit(np.clip(np.nan_to_num(first), 0, 1))[:, SCORED]
    t = ict_to_arkit(truth)[:, SCORED]
    x = (feats - feats[fit].mean(0)) / (feats[fit].std(0) + 1e-6)
    x = np.c_[np.ones(len(x)), x, p]
    rows = np.nonzero(fit)[0]
    inner = rows[np.arange(len(rows)) % 5 != 0]
    check = rows[np.arange(len(rows)) % 5 == 0]

    def solve(r, lam):
        return np.linalg.solve(x[r].T @ x[r] + lam * np.eye(x.shape[1]), x[r].T @ (t - p)[r])

    def corrected(fit_rows, lam, rows_):
        return np.clip((p + x @ solve(fit_rows, lam))[rows_], 0, 1)

    lam = min((1e2, 1e3, 1e4, 1e5), key=lambda v: sum(_maes(corrected(inner, v, check), t[check])))
    return _maes(corrected(rows, lam, ~fit), t[~fit])


def kernel_ridge_scores(x: np.ndarray, truth: np.ndarray, fit: np.ndarray) -> tuple[float, float]:
    """Best (over the ridge weight, by dev active MAE) dev scores of a linear-kernel ridge fit."""
    mu, sd = x[fit].mean(0), x[fit].std(0) + 1e-6
    z = (x - mu) / sd
    k = z @ z[fit].T / x.shape[1]
    y = truth.astype(np.float64)
    ym = y[fit].mean(0)
    best = None
    for lam in (0.01, 0.1, 1.0, 10.0):
        a = np.linalg.solve(k[fit] + lam * np.eye(int(fit.sum())), y[fit] - ym)
        cand = scores(k[~fit] @ a + ym, truth[~fit])
        if best is None or cand[1] < best[1]:
            best = cand
    return best


# -- the report ------------------------------------------------------------------------------------------
def run() -> dict:
    from training.correspondence import load_split
    from training.synth_landmarks import Generator, render_params
    import onnxruntime as ort
    from mimic.addon import runtime
    from mimic.addon.tracking.estimators import FaceObservation

    d = load_split("train")
    found = d["obs_found"].astype(bool)
    d = {k: (v[found] if np.ndim(v) and len(v) == len(found) else v) for k, v in d.items()}
    fit = (np.asarray(d["index"]) % 5) != 4
    truth = np.asarray(d["expression"], np.float32)
    lm = np.asarray(d["obs_landmarks"], np.float32)
    res: dict = {"renders": int(len(lm)), "fit": int(fit.sum()), "dev": int((~fit).sum())}
    t0 = time.perf_counter()
    # 1. domain gap
    est, base = estimators.create("mimic"), estimators.create("mediapipe")
    gen = Generator()
    analytic = gen.observe(render_params(d), np.random.default_rng(0)).astype(np.float32)
    first = est.predict(lm)["expression"]
    rows = {}
    for name, pts in (("renders", lm[~fit]), ("analytic", analytic[~fit])):    # dev: not trained on
        rows[name] = {
            "mimic": scores(est.predict(pts)["expression"], truth[~fit]),
            "mediapipe": arkit_scores(np.stack([base.estimate(FaceObservation(None, p, None)) for p in pts]),
                                      truth[~fit])}
    res["domain"] = rows
    # 2. identity
    k = est.k
    oracle = np.concatenate([est.predict(lm[i:i + 1], truth_id)["expression"]
                             for i, truth_id in enumerate(np.asarray(d["identity"], np.float32)[:, :k])])
    res["identity"] = {"none": scores(first[~fit], truth[~fit]), "oracle": scores(oracle[~fit], truth[~fit])}
    print(f"domain + identity: {time.perf_counter() - t0:.0f} s", flush=True)
    # 3. eye landmark information (mesh vs iris model)
    images = [cv2.imread(str(RENDERS / f"{int(i):05d}.png")) for i in d["index"]]
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    iris = ort.InferenceSession(str(runtime.model_path("iris_landmark")), opts, providers=["CPUExecutionProvider"])
    irs = np.stack([iris_points(iris, im, p) for im, p in zip(images, lm)])
    from training.mimic_model import regions_from_table
    regions = regions_from_table(gen.table, gen.basis.neutral)
    ei = {n: i for i, n in enumerate(EXPRESSIONS)}
    eye_rows = {}
    for e, (outer, inner, _, side) in enumerate(EYES):
        y = truth[:, [ei[c + side] for c in EYE_CHANNELS]]
        mesh = eye_frame(lm[:, regions["eye_right" if side == "_R" else "eye_left"], :2], lm, outer, inner)
        refined = eye_frame(irs[:, e], lm, outer, inner)
        net = first[:, [ei[c + side] for c in EYE_CHANNELS]]
        ea = np.abs(net[~fit] - y[~fit])
        eye_rows[side] = {"network": (float(ea.mean()), float(ea[y[~fit] > 0.1].mean())),
                          "ridge_mesh": ridge_eye_scores(mesh, y, fit),
                          "ridge_iris": ridge_eye_scores(refined, y, fit),
                          "ridge_both": ridge_eye_scores(np.c_[mesh, refined], y, fit)}
    res["eyes"] = eye_rows
    print(f"eye information: {time.perf_counter() - t0:.0f} s", flush=True)
    # 8. the landmark network's own features (reads the images again; reported after 7)
    res["landmark_features"] = {k: kernel_ridge_scores(v, truth, fit)
                                for k, v in landmark_features(images, lm).items()}
    # 4. the image second stage, learning curve
    greys = [cv2.cvtColor(im, cv2.COLOR_BGR2GRAY).astype(np.float32) / 255.0 for im in images]
    crops = [face_crops(g, p) for g, p in zip(greys, lm)]
    parts = {"eyes": np.stack([c[0] for c in crops]), "mouth": np.stack([c[1] for c in crops])}
    face = {"face": np.stack([face_crop(g, p) for g, p in zip(greys, lm)])}
    fit_rows, dev_rows = np.nonzero(fit)[0], np.nonzero(~fit)[0]
    res["crop_stage"] = {"first_stage": scores(first[dev_rows], truth[dev_rows])}
    res["face_stage"] = {}
    for frac in (0.5, 1.0):
        rows_ = fit_rows[: int(len(fit_rows) * frac)]
        res["crop_stage"][int(len(rows_))] = crop_stage(parts, first, truth, rows_, dev_rows)
        res["face_stage"][int(len(rows_))] = crop_stage(face, first, truth, rows_, dev_rows)
    print(f"crop stage: {time.perf_counter() - t0:.0f} s", flush=True)
    # 5. fine-tuning on renders only
    res["finetune_renders_only"] = finetune(d, fit)
    print(f"fine-tuning on renders: {time.perf_counter() - t0:.0f} s", flush=True)
    # 6. how much of the landmark model's error the render parameters predict
    res["residual_explained"] = residual_predictability(gen, d)
    # 7. the renders' own residuals as training noise
    res["finetune_transplant"] = finetune(d, fit, transplant=True)
    # 9.-11. anatomy of the reading error, reading gain, recalibration
    res["anatomy"] = reading_anatomy(gen, est, d, fit)
    res["reading_gain"] = reading_gain(gen, d, regions)
    base_all = np.stack([base.estimate(FaceObservation(None, p, None)) for p in lm])
    res["recalibration"] = recalibration(first, base_all, truth, fit)
    # 12. a pretrained expression network's features
    res["fer_features"] = {k: correction_scores(v, first, truth, fit) for k, v in fer_features(images, lm).items()}
    res["seconds"] = round(time.perf_counter() - t0, 1)
    return res


def report(res: dict) -> str:
    def f(p):
        return f"{p[0]:.4f} / {p[1]:.3f}"
    dm = res["domain"]
    lines = ["<!-- gap -->", "## Where the Mimic model loses (`python training/diagnose_gap.py`)", "",
             f"Measured {time.strftime('%Y-%m-%d')} on the train-split renders only ({res['renders']} renders: "
             f"{res['fit']} fit, {res['dev']} dev = index % 5 == 4; the val sequences are not read). Figures: "
             "MAE all entries / MAE active entries (truth > 0.1), ARKit channels, per frame.", "",
             "| | mimic network | mediapipe baseline |", "|---|---:|---:|",
             f"| dev renders: the landmark model's reading | {f(dm['renders']['mimic'])} | "
             f"{f(dm['renders']['mediapipe'])} |",
             f"| dev renders' parameters: analytic landmarks (measured noise model) | {f(dm['analytic']['mimic'])} | "
             f"{f(dm['analytic']['mediapipe'])} |",
             f"| dev renders, no identity hint | {f(res['identity']['none'])} | |",
             f"| dev renders, the true identity given (oracle personalisation) | {f(res['identity']['oracle'])} | |",
             "", "Eye channels (7 per eye, ICT), dev renders: the network vs ridge regressions fitted on the fit "
             "renders from that eye's mesh landmarks, the iris model's 76 points, or both.", "",
             "| eye | network | ridge: mesh points | ridge: iris-model points | ridge: both |", "|---|---:|---:|---:|---:|"]
    for side, r in res["eyes"].items():
        lines.append(f"| {side} | {f(r['network'])} | {f(r['ridge_mesh'])} | {f(r['ridge_iris'])} | {f(r['ridge_both'])} |")
    cs = res["crop_stage"]
    curves = [("eyes + mouth", n, c) for n, c in cs.items() if n != "first_stage"]
    curves += [(f"whole face ({FACE_CROP} px)", n, c) for n, c in res.get("face_stage", {}).items()]
    lines += ["", "Image second stage (a CNN on image crops correcting the network's output: the two eye crops + the "
              "mouth crop, or the whole face), dev renders, by training renders; first stage alone "
              f"{f(cs['first_stage'])}:", "",
              "| crops | training renders | " + " | ".join(f"epoch {e}" for e, *_ in curves[0][2]) + " |",
              "|---|---:|" + "---:|" * len(curves[0][2])]
    for name, n, curve in curves:
        lines.append(f"| {name} | {n} | " + " | ".join(f(c[1:]) for c in curve) + " |")
    ft = res["finetune_renders_only"]
    lines += [""]
    if isinstance(ft, str):
        lines.append(f"Fine-tuning on renders only: {ft}.")
    else:
        lines.append("Fine-tuning the network on the fit renders alone (lr 5e-4, batch 256), dev renders: "
                     + ", ".join(f"step {s}: {a:.4f} / {b:.3f}" for s, a, b in ft)
                     + f" (before: {f(res['identity']['none'])}).")
    lines += ["", "Share of the landmark model's error on the renders (observed − clean projection) that the "
              "render parameters predict (ridge, 5-fold, out of fold): "
              + "; ".join(f"{k}: {100 * v:.1f} %" for k, v in res["residual_explained"].items()) + "."]
    tp = res["finetune_transplant"]
    if isinstance(tp, str):
        lines += ["", f"Fine-tuning with the renders' own residuals: {tp}."]
    else:
        lines += ["", "Fine-tuning on analytic samples carrying the fit renders' own residuals (the noise model's "
                  "mean + a random fit render's unexplained residual; lr 5e-4, batch 256), dev renders: "
                  + ", ".join(f"step {s}: {a:.4f} / {b:.3f}" for s, a, b in tp) + "."]
    lines += ["", "The landmark network's own inner features (kernel ridge on the fit renders; dev): "
              + "; ".join(f"{k}: {f(v)}" for k, v in res["landmark_features"].items())
              + f" (the network on the 478 landmarks: {f(dm['renders']['mimic'])})."]
    lines += ["", "Which part of the landmark model's error hurts (dev renders' parameters, analytic landmarks "
              "carrying parts of the renders' own error; the network):", "", "| landmarks | mimic network |",
              "|---|---:|"]
    lines += [f"| {k} | {f(v)} |" for k, v in res["anatomy"].items()]
    lines += ["", "Reading gain per region: how much of the expression's own displacement the landmark model "
              "reports beyond the noise model's expectation (0 = as expected, -1 = none of it), over the renders "
              "where the region moves; the same projection of another render's residual (null: what noise along "
              "the expression's direction gives); out-of-fold R^2 of a ridge model of the gain from appearance, "
              "pose, identity and expression:", "",
              "| region | renders | mean | sd | p10 / p90 | null mean / sd | R^2 from parameters |",
              "|---|---:|---:|---:|---:|---:|---:|"]
    for k, v in res["reading_gain"].items():
        lines.append(f"| {k} | {v['renders']} | {v['mean']:.2f} | {v['sd']:.2f} | {v['p10']:.2f} / {v['p90']:.2f} | "
                     f"{v['null_mean']:.2f} / {v['null_sd']:.2f} | {v['r2_from_parameters']:.2f} |")
    lines += ["", "Recalibrating the output (fitted on the fit renders, dev scores): "
              + "; ".join(f"{k}: {f(v)}" for k, v in res["recalibration"].items()) + "."]
    lines += ["", "Correcting the network's output with the FER expression classifier's inner features (trained on "
              "real faces; ridge on the fit renders, dev): "
              + "; ".join(f"{k}: {f(v)}" for k, v in res["fer_features"].items())
              + f" (the network alone: {f(dm['renders']['mimic'])})."]
    lines.append("<!-- /gap -->")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    from training.sections import section_main
    return section_main(argv, __doc__.split("\n")[0], "gap", lambda: report(run()))


if __name__ == "__main__":
    sys.exit(main())
