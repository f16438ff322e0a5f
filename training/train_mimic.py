"""Train the Mimic expression network (``training/mimic_model.py``) and export it to ONNX.

    python training/train_mimic.py                 # the committed model (see models/mimic_expression.md)
    python training/train_mimic.py --tiny --out /tmp/m   # seconds: a smoke run (tests)

Stages (all seeded):

1. **pre-training on analytic samples** (``synth_landmarks.Generator``: the ICT model at the
   measured landmark correspondences plus the landmark noise measured on the renders), fresh
   samples every epoch, generated in a worker process while the main process trains;
2. **personalisation**: the per-frame identity error of the network, measured on synthetic tracks
   (one identity, many expressions and poses; track identity = median of the per-frame
   estimates), sets the noise of the ``identity_hint`` input; training goes on with the hint
   given to half of the samples (true identity + that noise);
3. **fine-tuning on the rendered train split** (``.cache/ict_renders/train.npz``: the landmark
   model's real reading of Cycles renders), 384 renders and 128 analytic samples per batch; a
   fifth of the renders (by index) is held out as the dev set, and the fine-tuned weights are kept
   only if they improve the dev MAE.

Loss: ``w_param(epoch) * L1(parameters) + w_lm * L1(landmarks)``. The parameter term is the L1
distance to the true ICT expression, rotation (the 9 matrix entries) and identity; its weight
decays over the epochs as ``exp(-epoch / tau)`` (tau = 10 epochs; floored at ``--param-floor``).
The landmark term rebuilds the 478 landmarks through the linear ICT model at the
correspondence points from the predicted expression (eyeballs turned by the gaze the eyeLook
channels encode), identity and rotation, projects them with the sample's true camera and
compares them, in the normalised frame and in centimetres, with the *clean* projected landmarks.

Writes ``models/trained/mimic_expression.onnx`` + ``.json`` (normalisation constants, channels,
sha256, command, metrics) and ``models/mimic_expression.md`` (the model card).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
import _package  # noqa: E402

_package.ensure()

from mimic.addon.tracking.estimators.mimic import ict_to_arkit_matrix, normalise  # noqa: E402
from training import ict_params as P  # noqa: E402
from training import mimic_model as M  # noqa: E402
from training.ict_model import EXPRESSIONS  # noqa: E402

OUT_DIR = ROOT / "models" / "trained"
CARD = ROOT / "models" / "mimic_expression.md"
NAME = "mimic_expression"
RIGID = np.array(M.RIGID)
LEFT = np.array(M.RIGID_LEFT)
RIGHT = np.array(M.RIGID_RIGHT)


def reference(gen) -> tuple[np.ndarray, float]:
    """The frontalisation reference: the ICT neutral face at the rigid landmarks (head frame, cm),
    and the landmark model's depth scale (correspondence table)."""
    return gen.basis.neutral[RIGID].astype(np.float64), float(gen.z_scale)


def prepare(d: dict, k: int, ref: np.ndarray, z_scale: float) -> dict[str, np.ndarray]:
    """Generator-format samples (``landmarks``, ``landmarks_clean``, parameters) -> training arrays."""
    x, r_fit, _, _ = normalise(d["landmarks"], RIGID, ref, z_scale)
    rot = np.asarray(d["rotation"], np.float64)
    r = P.euler_to_rotation(rot[:, 0], rot[:, 1], rot[:, 2])
    r_res = np.transpose(r_fit, (0, 2, 1)) @ r           # the network's target: R = R_fit R_res
    return {"x": x, "expression": np.asarray(d["expression"], np.float32),
            "rotation": r_res.astype(np.float32), "identity": np.asarray(d["identity"], np.float32)[:, :k],
            "r_fit": r_fit.astype(np.float32),
            "target": np.asarray(d["landmarks_clean"], np.float32)[..., :2],
            "translation": np.asarray(d["translation"], np.float32),
            "focal": np.asarray(d["focal"], np.float32), "size": np.asarray(d["image_size"], np.float32),
            "px_per_cm": np.asarray(d["scale"], np.float32)}


def render_samples(gen, d: dict) -> dict:
    """A collected render split in generator format (observed landmarks + clean projection)."""
    params = {k: d[k] for k in ("identity", "expression", "gaze", "rotation", "translation", "focal", "image_size")}
    clean = gen.clean(params)
    out = dict(params)
    out.update(landmarks=d["obs_landmarks"].astype(np.float32), landmarks_clean=clean["landmarks"].astype(np.float32),
               scale=clean["scale"].astype(np.float32))
    return out


class Chunks(torch.utils.data.IterableDataset):
    """Fresh analytic chunks (prepared, as tensors), deterministic in (seed, chunk number)."""

    def __init__(self, seed: int, n_chunks: int, chunk: int, k: int, start: int = 0):
        self.seed, self.n_chunks, self.chunk, self.k, self.start = seed, n_chunks, chunk, k, start

    def __iter__(self):
        from training.synth_landmarks import Generator
        gen = Generator()
        ref, zs = reference(gen)
        for i in range(self.start, self.start + self.n_chunks):
            d = gen.generate(self.chunk, seed=self.seed * 100003 + i, with_clean=True)
            yield {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in prepare(d, self.k, ref, zs).items()}


def chunk_stream(seed: int, n_chunks: int, chunk: int, k: int, start: int = 0, workers: int = 1):
    loader = torch.utils.data.DataLoader(Chunks(seed, n_chunks, chunk, k, start), batch_size=None,
                                         num_workers=workers, prefetch_factor=2 if workers else None,
                                         persistent_workers=False)
    return iter(loader)


# -- the landmark (reprojection) loss -------------------------------------------------------------
class Projector(torch.nn.Module):
    """Predicted (expression, identity, rotation) + the sample's true camera -> the 478 projected
    landmarks (image px), through the linear ICT model at the correspondence points."""

    def __init__(self, gen, k: int):
        super().__init__()
        b = gen.basis
        self.register_buffer("neutral", torch.as_tensor(b.neutral, dtype=torch.float32))
        self.register_buffer("id_basis", torch.as_tensor(b.identity[:k].reshape(k, -1), dtype=torch.float32))
        self.register_buffer("ex_basis", torch.as_tensor(b.expression.reshape(len(EXPRESSIONS), -1), dtype=torch.float32))
        self.register_buffer("eye_of", torch.as_tensor(gen.eye_of, dtype=torch.long))
        self.register_buffer("eye_c0", torch.as_tensor(gen.rig.neutral, dtype=torch.float32))                # (2, 3)
        self.register_buffer("eye_cid", torch.as_tensor(gen.rig.identity[:k].reshape(k, 6), dtype=torch.float32))
        ei = {n: i for i, n in enumerate(EXPRESSIONS)}
        self.look = [(ei[f"eyeLookOut_{s}"], ei[f"eyeLookIn_{s}"], ei[f"eyeLookDown_{s}"], ei[f"eyeLookUp_{s}"])
                     for s in "RL"]
        self.k = k

    def forward(self, expr, identity, rot_res, b):
        n = expr.shape[0]
        pts = (self.neutral.reshape(1, -1) + identity @ self.id_basis + expr @ self.ex_basis).reshape(n, -1, 3)
        centres = (self.eye_c0.reshape(1, 6) + identity @ self.eye_cid).reshape(n, 2, 3)
        parts = [pts]
        for k, (o, i, dn, up) in enumerate(self.look):
            out = (expr[:, o] - expr[:, i]) * P.GAZE_H
            yaw = -out if k == 0 else out
            pitch = (expr[:, dn] - expr[:, up]) * P.GAZE_V
            cy, sy, cp, sp = torch.cos(yaw), torch.sin(yaw), torch.cos(pitch), torch.sin(pitch)
            zero, one = torch.zeros_like(cy), torch.ones_like(cy)
            ry = torch.stack([torch.stack([cy, zero, sy], -1), torch.stack([zero, one, zero], -1),
                              torch.stack([-sy, zero, cy], -1)], -2)
            rx = torch.stack([torch.stack([one, zero, zero], -1), torch.stack([zero, cp, -sp], -1),
                              torch.stack([zero, sp, cp], -1)], -2)
            r = ry @ rx
            m = (self.eye_of == k)
            q = pts[:, m] - centres[:, k, None]
            parts.append((m, q @ r.transpose(1, 2) + centres[:, k, None]))
        head = pts.clone()
        for m, q in parts[1:]:
            head[:, m] = q
        rot = b["r_fit"] @ rot_res                       # camera space: R = R_fit R_res
        cam = head @ rot.transpose(1, 2) + b["translation"][:, None]
        depth = -cam[..., 2]
        f = b["focal"][:, None]
        u = (b["size"][:, 0, None] / 2 - 0.5) + f * cam[..., 0] / depth
        v = (b["size"][:, 1, None] / 2 - 0.5) - f * cam[..., 1] / depth
        return torch.stack([u, v], -1)


def align(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """``p`` (N, L, 2) scaled and shifted (least squares, per sample) onto ``q``: the face's absolute
    size is not observable from one image (ICT's first identity mode is mostly size), so the
    landmark loss compares shapes."""
    mp, mq = p.mean(1, keepdim=True), q.mean(1, keepdim=True)
    p0, q0 = p - mp, q - mq
    s = (p0 * q0).sum((1, 2), keepdim=True) / ((p0 * p0).sum((1, 2), keepdim=True) + 1e-9)
    return s * p0 + mq


def param_weight(epoch: float, tau: float, floor: float) -> float:
    return float(floor + (1 - floor) * np.exp(-epoch / tau))


class Trainer:
    def __init__(self, args, gen):
        torch.manual_seed(args.seed)
        np.random.seed(args.seed)
        self.args = args
        self.gen = gen
        self.k = args.k
        neutral = gen.basis.neutral
        self.regions = M.regions_from_table(gen.table, neutral)
        self.net = M.MimicNet(self.regions, self.k, width_global=args.width_global, width_region=args.width_region)
        self.proj = Projector(gen, self.k)
        self.ref, self.zs = reference(gen)
        self.hint_sigma = np.ones(self.k, np.float32)
        self.hint_p = 0.0
        self.rng = np.random.default_rng(args.seed + 1)
        self.log: list[dict] = []

    # one optimisation step on a prepared batch (dict of tensors)
    def loss(self, b, w_param: float, hint_p: float | None = None):
        a = self.args
        n = b["x"].shape[0]
        hp = self.hint_p if hint_p is None else hint_p
        on = torch.as_tensor((self.rng.random((n, 1)) < hp).astype(np.float32))
        mult = self.rng.uniform(0.5, 1.5, (n, 1)).astype(np.float32)
        noise = self.rng.standard_normal((n, self.k)).astype(np.float32) * self.hint_sigma * mult
        hint = (b["identity"] + torch.as_tensor(noise)) * on
        expr, rot, ident = self.net(b["x"], hint, on)
        w_e = 1.0 + a.active_weight * (b["expression"] > 0.1).float()
        l_expr = ((expr - b["expression"]).abs() * w_e).mean() / w_e.mean()
        l_rot = (rot - b["rotation"]).abs().mean()
        l_id = (ident - b["identity"]).abs().mean()
        xy = align(self.proj(expr, ident, rot, b), b["target"])
        l_lm = ((xy - b["target"]).abs().sum(-1) / b["px_per_cm"][:, None]).mean()
        total = w_param * (l_expr + a.w_rot * l_rot + a.w_id * l_id) + a.w_lm * l_lm
        return total, {k_: float(v.detach()) for k_, v in (("expr", l_expr), ("rot", l_rot), ("id", l_id), ("lm", l_lm))}

    def run_epochs(self, stream, epochs: int, steps_per_epoch: int, lr: float, first_epoch: int = 0,
                   extra=None, label: str = "pretrain"):
        a = self.args
        opt = torch.optim.AdamW(self.net.parameters(), lr=lr, weight_decay=1e-4)
        total_steps = epochs * steps_per_epoch
        sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=total_steps, pct_start=0.05,
                                                    div_factor=10, final_div_factor=100)
        step = 0
        buf: list[dict] = []
        self.net.train()
        for e in range(epochs):
            t0 = time.perf_counter()
            sums: dict[str, float] = {}
            w = param_weight(first_epoch + e, a.tau, a.param_floor)
            for _ in range(steps_per_epoch):
                while sum(len(c["x"]) for c in buf) < a.batch:
                    buf.append(next(stream))
                n_extra = 0 if extra is None else a.render_batch
                b = _take(buf, a.batch - n_extra)
                if extra is not None:
                    b = _cat(b, extra(n_extra))
                loss, parts = self.loss(b, w)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.net.parameters(), 5.0)
                opt.step()
                sched.step()
                step += 1
                for k_, v in parts.items():
                    sums[k_] = sums.get(k_, 0.0) + v
            rec = {"stage": label, "epoch": first_epoch + e, "w_param": round(w, 4),
                   **{k_: round(v / steps_per_epoch, 5) for k_, v in sums.items()},
                   "seconds": round(time.perf_counter() - t0, 1)}
            self.log.append(rec)
            print(json.dumps(rec), flush=True)
        self.net.eval()

    @torch.no_grad()
    def predict(self, x: np.ndarray, hint: np.ndarray | None = None, batch: int = 4096):
        self.net.eval()
        outs = []
        for a in range(0, len(x), batch):
            xb = torch.as_tensor(x[a:a + batch])
            n = len(xb)
            if hint is None:
                h, on = torch.zeros(n, self.k), torch.zeros(n, 1)
            else:
                h, on = torch.as_tensor(hint[a:a + batch], dtype=torch.float32), torch.ones(n, 1)
            outs.append([t.numpy() for t in self.net(xb, h, on)])
        return [np.concatenate([o[i] for o in outs]) for i in range(3)]

    def track_identity_error(self, n_tracks: int, frames: int, seed: int) -> np.ndarray:
        """Per-mode RMS error of the track-median identity on synthetic tracks (one identity each)."""
        rng = np.random.default_rng(seed)
        params = self.gen.sample_params(n_tracks * frames, rng)
        ident = np.repeat(params["identity"][::frames], frames, 0)
        params["identity"] = ident
        clean = self.gen.clean(params)
        d = dict(params, landmarks=self.gen.observe(params, rng, clean).astype(np.float32),
                 landmarks_clean=clean["landmarks"].astype(np.float32), scale=clean["scale"])
        b = prepare(d, self.k, self.ref, self.zs)
        _, _, pid = self.predict(b["x"])
        med = np.median(pid.reshape(n_tracks, frames, self.k), 1)
        err = med - ident[::frames, :self.k]
        return np.sqrt((err ** 2).mean(0)).astype(np.float32)


def _take(buf: list[dict], n: int) -> dict:
    out, got = [], 0
    while got < n:
        c = buf[0]
        m = min(n - got, len(c["x"]))
        out.append({k: v[:m] for k, v in c.items()})
        if m == len(c["x"]):
            buf.pop(0)
        else:
            buf[0] = {k: v[m:] for k, v in c.items()}
        got += m
    return _cat(*out)


def _cat(*parts: dict) -> dict:
    return {k: torch.cat([p[k] for p in parts]) for k in parts[0]}


# -- evaluation --------------------------------------------------------------------------------------
A = ict_to_arkit_matrix(EXPRESSIONS)


def geodesic_deg(r1: np.ndarray, r2: np.ndarray) -> np.ndarray:
    tr = np.einsum("nij,nij->n", r1, r2)
    return np.degrees(np.arccos(np.clip((tr - 1) / 2, -1, 1)))


def evaluate(trainer: Trainer, b: dict, personalise_groups: np.ndarray | None = None) -> dict:
    """ARKit-space MAE (all / active) and rotation error on prepared arrays ``b`` (numpy)."""
    expr, rot, ident = trainer.predict(b["x"])
    out = {}
    if personalise_groups is not None:
        hint = np.zeros_like(ident)
        for g in np.unique(personalise_groups):
            m = personalise_groups == g
            hint[m] = np.median(ident[m], 0)
        expr_p, _, _ = trainer.predict(b["x"], hint)
        out.update(_scores(expr_p @ A, b["expression"] @ A, "personalised_"))
    out.update(_scores(expr @ A, b["expression"] @ A, ""))
    out["rotation_deg"] = float(np.mean(geodesic_deg(rot, b["rotation"])))
    out["identity_mae"] = float(np.abs(ident - b["identity"]).mean())
    return out


def _scores(pred: np.ndarray, truth: np.ndarray, prefix: str) -> dict:
    pred, truth = pred[:, :51], truth[:, :51]          # tongueOut (last) not produced
    err = np.abs(pred - truth)
    active = truth > 0.1
    return {prefix + "mae": float(err.mean()), prefix + "mae_active": float(err[active].mean())}


# -- export --------------------------------------------------------------------------------------------
def export(trainer: Trainer, out_dir: Path, check_x: np.ndarray, meta: dict) -> dict:
    import onnxruntime as ort
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{NAME}.onnx"
    M.export_onnx(trainer.net, path)
    data = path.read_bytes()
    sha = hashlib.sha256(data).hexdigest()
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    n = len(check_x)
    rng = np.random.default_rng(0)
    hint = rng.standard_normal((n, trainer.k)).astype(np.float32)
    on = (rng.random((n, 1)) < 0.5).astype(np.float32)
    ref = [t.detach().numpy() for t in trainer.net(torch.as_tensor(check_x), torch.as_tensor(hint), torch.as_tensor(on))]
    got = sess.run(None, {"landmarks": check_x, "identity_hint": hint, "hint_on": on})
    max_diff = float(max(np.abs(r - g).max() for r, g in zip(ref, got)))
    # single-threaded latency per face (batch of 1), best of 5 runs of 200
    x1, h1, o1 = check_x[:1], np.zeros((1, trainer.k), np.float32), np.zeros((1, 1), np.float32)
    for _ in range(20):
        sess.run(None, {"landmarks": x1, "identity_hint": h1, "hint_on": o1})
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(200):
            sess.run(None, {"landmarks": x1, "identity_hint": h1, "hint_on": o1})
        times.append((time.perf_counter() - t0) / 200 * 1000)
    cfg = {
        "name": NAME, "file": path.name, "sha256": sha, "bytes": len(data),
        "k_identity": trainer.k, "channels": list(EXPRESSIONS),
        "inputs": {"landmarks": "(N, 478, 3) normalised (see normalisation)", "identity_hint": f"(N, {trainer.k})",
                   "hint_on": "(N, 1) 0 or 1"},
        "outputs": {"expression": "(N, 53) ICT weights in channels order, [0, 1]",
                    "rotation": "(N, 3, 3) correction of the fitted head rotation (R = R_fit @ rotation)",
                    "identity": f"(N, {trainer.k}) first ICT identity weights"},
        "normalisation": {"rigid": list(map(int, RIGID)), "reference": np.round(trainer.ref, 5).tolist(),
                          "z_scale": trainer.zs,
                          "rule": "camera-like p = (x, -y, -z / z_scale); Umeyama p[rigid] ~ s R reference + t; "
                                  "input = R^T (p - t) / s (head frame, cm); rotation = R @ output rotation"},
        "regions": {k: list(map(int, v)) for k, v in trainer.regions.items()},
        "parameters": M.parameter_count(trainer.net),
        "onnx_max_abs_diff_vs_torch": max_diff,
        "ms_per_face_1_thread": round(min(times), 4),
        **meta,
    }
    (out_dir / f"{NAME}.json").write_text(json.dumps(cfg, indent=1) + "\n")
    return cfg


def write_card(cfg: dict, path: Path) -> None:
    m = cfg.get("metrics", {})
    lines = [
        f"# Model card: Mimic expression network (`models/trained/{cfg['file']}`)",
        "",
        "- **What:** the project's own model: 478 face landmarks (the landmark model's output) → 53 ICT-FaceKit "
        f"expression weights, head rotation and the first {cfg['k_identity']} ICT identity weights. Used by the "
        "estimator `mimic` (`addon/tracking/estimators/mimic.py`), which maps the 53 ICT channels to ARKit's 52 "
        "(browInnerUp / cheekPuff = mean of ICT's _L/_R; tongueOut not produced). Per-track post-processing, "
        f"chosen by the training script on {cfg.get('postprocess_selected_on', 'analytic sequences')} "
        "(`select_postprocess`; the lowest MAE all + active): personalisation "
        f"(identity = median of the per-frame estimates, every frame read again with it) "
        f"{'on' if cfg.get('personalise') else 'off'}, temporal smoothing kernel {cfg.get('smoothing', [1.0])}.",
        "- **Architecture:** `training/mimic_model.py`: landmarks frontalised (3-D similarity fit of the ICT "
        "neutral face at 54 rigid landmarks, undone for all 478); a global branch (coarse subset: rigid points, "
        "jaw line, key points) → rotation correction (6-D) and a context vector; a fine branch with one "
        "sub-network per region (right eye + iris, left eye + iris, brows + forehead, mouth + jaw, nose + cheeks) "
        "→ per-region expression heads sharing a mix of all regions; identity from the global features and "
        f"that mix; an identity-hint input for the per-track personalisation pass. {cfg['parameters']:,} parameters, "
        f"{cfg['bytes'] / 1e6:.2f} MB ONNX, {cfg['ms_per_face_1_thread']:.3f} ms per face single-threaded "
        "(onnxruntime, batch 1, on the 2-core development machine).",
        "- **Data:** no real data. Analytic samples from `training/synth_landmarks.py` (ICT model at the measured "
        "landmark↔surface correspondences, landmark noise measured on renders: "
        f"{cfg.get('analytic_samples', 0):,} samples), then fine-tuning on the rendered train split "
        f"(`training/render_ict.py`, {cfg.get('render_train', 0)} renders, {cfg.get('render_dev', 0)} held out as dev "
        "(index % 5 == 4); train-split indices " + ", ".join(f"{a}-{b}" for a, b in cfg.get("render_indices", []))
        + "). "
        "The held-out `val` sequences are used only by the benchmark.",
        f"- **Training command:** `{cfg.get('command', '')}` ({cfg.get('train_minutes', 0):.0f} min on 2 shared CPU "
        "cores, torch 1 thread + 1 data worker).",
        "- **Loss:** L1 to the true parameters (expression entries whose truth is > 0.1 weighted "
        f"×{1 + cfg.get('active_weight', 2.0):g}: the targets "
        "are sparse) with a weight decaying over epochs (exp(-epoch/10), floored at 0.3) plus an L1 "
        "landmark-reprojection loss (landmarks rebuilt through the linear ICT model, projected with the sample's "
        "camera, scaled and shifted onto the clean projection, in cm).",
        f"- **Licence / integrity:** trained by this project; sha256 `{cfg['sha256']}` (recorded in "
        f"`models/trained/{NAME}.json` and checked when the model is opened). ONNX vs torch max |diff| "
        f"{cfg['onnx_max_abs_diff_vs_torch']:.1e}.",
        "- **Metrics (training-time, ARKit space, 51 channels):** " + ", ".join(
            f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in m.items()) + ".",
        "- **Benchmark:** `python cli.py bench-accuracy` (docs/benchmarks.md, section accuracy) compares it with "
        "the MediaPipe baseline on the held-out val renders and on real clips.",
        "- **Where it loses:** docs/benchmarks.md, sections accuracy (the issue's gates it misses) and gap "
        "(`python training/diagnose_gap.py`: analytic vs real landmark readings, identity, eye information, an "
        "image second stage, fine-tuning on renders, which part of the landmark error hurts, recalibration, FER "
        "features) and finetune (`python training/finetune_curve.py`: the learning curve in renders).",
        "- **Limits:** trained on synthetic ICT faces only; real faces outside the ICT identity space, occlusions, "
        "glasses and extreme poses (beyond ±45° yaw, ±25° pitch, ±15° roll) are untested by the training data; "
        "tongueOut is not produced.",
    ]
    path.write_text("\n".join(lines) + "\n")


# -- main ------------------------------------------------------------------------------------------------
def parse(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tiny", action="store_true", help="a seconds-long smoke run (small net, few samples)")
    ap.add_argument("--out", default=str(OUT_DIR), help="folder for the ONNX and JSON")
    ap.add_argument("--card", default=None, help="model card to write (default models/mimic_expression.md; not with --tiny)")
    ap.add_argument("--k", type=int, default=M.K_IDENTITY)
    ap.add_argument("--epochs", type=int, default=36, help="pre-training epochs (analytic)")
    ap.add_argument("--hint-epochs", type=int, default=6, help="epochs with the identity hint")
    ap.add_argument("--finetune-epochs", type=int, default=6)
    ap.add_argument("--epoch-samples", type=int, default=65536)
    ap.add_argument("--chunk", type=int, default=8192)
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--tau", type=float, default=10.0)
    ap.add_argument("--param-floor", type=float, default=0.3)
    ap.add_argument("--w-rot", type=float, default=2.0)
    ap.add_argument("--active-weight", type=float, default=5.0,
                    help="extra L1 weight of expression entries whose truth is > 0.1 (sparse targets)")
    ap.add_argument("--finetune-steps", type=int, default=120, help="steps per fine-tuning epoch")
    ap.add_argument("--render-batch", type=int, default=384, help="renders per fine-tuning batch (rest analytic)")
    ap.add_argument("--finetune-lr", type=float, default=None, help="peak learning rate of fine-tuning (default lr / 10)")
    ap.add_argument("--render-fraction", type=float, default=1.0,
                    help="fine-tune on this share of the non-dev train renders (lowest indices first; learning curves)")
    ap.add_argument("--w-id", type=float, default=0.3)
    ap.add_argument("--w-lm", type=float, default=0.5)
    ap.add_argument("--width-global", type=int, default=256)
    ap.add_argument("--width-region", type=int, default=160)
    ap.add_argument("--pretrained", default=None,
                    help="checkpoint of stages 1-2 (analytic pre-training + identity hint): loaded when it exists "
                         "(those stages are skipped), written after them otherwise; for fine-tuning experiments")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--workers", type=int, default=1, help="data worker processes (0: generate in the main process)")
    a = ap.parse_args(argv)
    if a.tiny:
        a.epochs, a.hint_epochs, a.finetune_epochs = 2, 1, 0
        a.epoch_samples, a.chunk, a.batch = 512, 256, 128
        a.width_global, a.width_region = 64, 32
        a.workers = 0
    return a


# the settings stages 1-2 depend on: a --pretrained checkpoint is only reused when they match
STAGE12_ARGS = ("seed", "tiny", "k", "epochs", "hint_epochs", "epoch_samples", "chunk", "batch", "lr", "tau",
                "param_floor", "w_rot", "active_weight", "w_id", "w_lm", "width_global", "width_region")


def main(argv=None) -> dict:
    a = parse(argv)
    torch.set_num_threads(a.threads)
    t_start = time.perf_counter()
    from training.synth_landmarks import Generator
    gen = Generator()
    tr = Trainer(a, gen)
    # input statistics and a fixed analytic validation set (seed offset keeps them apart from training chunks)
    vd = gen.generate(2048 if a.tiny else 16384, seed=a.seed * 100003 + 99991, with_clean=True)
    vb = prepare(vd, a.k, tr.ref, tr.zs)
    tr.net.set_input_stats(vb["x"])
    steps = max(1, a.epoch_samples // a.batch)
    n_chunks = (a.epochs + a.hint_epochs + a.finetune_epochs) * a.epoch_samples // a.chunk + 8
    ckpt = Path(a.pretrained) if a.pretrained else None
    stage12 = {k: getattr(a, k) for k in STAGE12_ARGS}
    if ckpt is not None and ckpt.exists():
        saved = torch.load(ckpt, weights_only=False)
        differ = {k: (v, stage12[k]) for k, v in saved.get("args", stage12).items() if stage12.get(k) != v}
        if differ:
            raise SystemExit(f"{ckpt} was trained with other settings (checkpoint, now): {differ}; "
                             "delete it or pass another --pretrained path")
        tr.net.load_state_dict(saved["state"])
        tr.hint_sigma, tr.log = np.asarray(saved["hint_sigma"], np.float32), list(saved["log"])
        tr.hint_p = 0.5
        if "rng" in saved:                  # the run goes on exactly as the one that wrote the checkpoint
            tr.rng.bit_generator.state = saved["rng"]
            torch.set_rng_state(saved["torch_rng"])
        used = (a.epochs + a.hint_epochs) * steps * a.batch // a.chunk     # the chunks stages 1-2 drew
        stream = chunk_stream(a.seed, n_chunks - used, a.chunk, a.k, start=used, workers=a.workers)
        print(f"stages 1-2 loaded from {ckpt}", flush=True)
    else:
        stream = chunk_stream(a.seed, n_chunks, a.chunk, a.k, workers=a.workers)
        # 1. pre-training
        tr.run_epochs(stream, a.epochs, steps, a.lr, 0, label="pretrain")
        print("analytic val after pre-training:", json.dumps(evaluate(tr, vb)), flush=True)
        # 2. personalisation: hint noise from the track-median identity error
        tr.hint_sigma = tr.track_identity_error(32 if a.tiny else 400, 40, seed=a.seed + 7)
        print("track-median identity RMS error per mode:", np.round(tr.hint_sigma, 3).tolist(), flush=True)
        tr.hint_p = 0.5
        if a.hint_epochs:
            tr.run_epochs(stream, a.hint_epochs, steps, a.lr * 0.5, a.epochs, label="hint")
        if ckpt is not None:
            ckpt.parent.mkdir(parents=True, exist_ok=True)
            torch.save({"state": tr.net.state_dict(), "hint_sigma": tr.hint_sigma, "log": tr.log, "args": stage12,
                        "rng": tr.rng.bit_generator.state, "torch_rng": torch.get_rng_state()}, ckpt)
    print("analytic val after hint epochs:", json.dumps(evaluate(tr, vb)), flush=True)
    track_metrics = evaluate_tracks(tr, gen, 64 if a.tiny else 200, 40, a.seed + 11)
    print("synthetic tracks (per-frame vs personalised):", json.dumps(track_metrics), flush=True)
    # 3. fine-tuning on renders
    meta: dict = {"analytic_samples": (a.epochs + a.hint_epochs) * steps * a.batch}
    ft = {}
    if a.finetune_epochs:
        ft = finetune(tr, gen, stream, a, steps)
        meta["analytic_samples"] += ft.get("analytic_samples", 0)
        meta.update(render_train=ft.get("render_train", 0), render_dev=ft.get("render_dev", 0),
                    render_indices=ft.get("render_indices", []))
    final = evaluate(tr, vb)
    minutes = (time.perf_counter() - t_start) / 60
    cmd = "python training/train_mimic.py" + ("" if argv is None else " " + " ".join(argv))
    if argv is None and len(sys.argv) > 1:
        cmd = "python training/train_mimic.py " + " ".join(sys.argv[1:])
    metrics = {"analytic_val_" + k: v for k, v in final.items()}
    metrics.update({"tracks_" + k: v for k, v in track_metrics.items()})
    metrics.update({k: v for k, v in ft.items() if k.startswith("dev_")})
    meta.update(command=cmd, seed=a.seed, active_weight=a.active_weight, train_minutes=round(minutes, 1), metrics=metrics,
                tiny=bool(a.tiny),
                hint_sigma=[round(float(v), 4) for v in tr.hint_sigma], log=tr.log,
                torch=torch.__version__)
    cfg = export(tr, Path(a.out), vb["x"][:256], meta)
    cfg = postprocess(Path(a.out), gen, a.seed)
    print(json.dumps({k: v for k, v in cfg.items() if k not in ("regions", "log", "channels", "normalisation")},
                     indent=1), flush=True)
    if not a.tiny:
        write_card(cfg, Path(a.card) if a.card else CARD)
    # the torch weights (not committed): the bundled model's in .cache/train_mimic (diagnose_gap.py
    # reads them), an experiment's beside its --out
    bundled = Path(a.out).resolve() == OUT_DIR.resolve()
    weights = ROOT / ".cache" / "train_mimic" / f"{NAME}.pt" if bundled else Path(a.out) / f"{NAME}.pt"
    weights.parent.mkdir(parents=True, exist_ok=True)
    torch.save(tr.net.state_dict(), weights)
    return cfg


def postprocess(out: Path, gen, seed: int) -> dict:
    """Record the chosen track post-processing in the exported JSON."""
    path = out / f"{NAME}.json"
    cfg = json.loads(path.read_text())
    sel = select_postprocess(out / f"{NAME}.onnx", cfg, gen, seed + 21)
    cfg["personalise"] = sel["best"]["personalise"]
    cfg["smoothing"] = sel["best"]["smoothing"]
    cfg["postprocess_selection"] = sel["options"]
    cfg["postprocess_selected_on"] = sel["selected_on"]
    print(f"track post-processing on {sel['selected_on']}:", json.dumps(sel["options"]), flush=True)
    path.write_text(json.dumps(cfg, indent=1) + "\n")
    return cfg


def evaluate_tracks(tr: Trainer, gen, n_tracks: int, frames: int, seed: int) -> dict:
    """Synthetic tracks (one identity per track): per-frame vs personalised MAE."""
    rng = np.random.default_rng(seed)
    params = gen.sample_params(n_tracks * frames, rng)
    params["identity"] = np.repeat(params["identity"][::frames], frames, 0)
    clean = gen.clean(params)
    d = dict(params, landmarks=gen.observe(params, rng, clean).astype(np.float32),
             landmarks_clean=clean["landmarks"].astype(np.float32), scale=clean["scale"])
    b = prepare(d, tr.k, tr.ref, tr.zs)
    return evaluate(tr, b, np.arange(len(b["x"])) // frames)


KERNELS = {"none": [1.0], "3-tap": [1.0, 2.0, 1.0], "5-tap": [1.0, 2.0, 3.0, 2.0, 1.0]}


def dev_sequences(gen, n_seq: int, frames: int, seed: int) -> list[dict]:
    """Analytic clips drawn like the val renders (``ict_params.sample_sequence``; other seeds)."""
    out = []
    for i in range(n_seq):
        rng = np.random.default_rng([seed, 77, i])
        fr = P.sample_sequence(rng, frames, 256)
        params = {k: np.stack([np.asarray(f[k]) for f in fr]) for k in
                  ("identity", "expression", "gaze", "rotation", "translation", "focal", "image_size")}
        out.append({"landmarks": gen.observe(params, rng).astype(np.float32), "expression": params["expression"]})
    return out


def rendered_dev_sequences() -> list[dict]:
    """The ``seqdev`` renders (``render_ict.py --split seqdev``: sequences drawn like val, other
    seeds) as tracked sequences (found frames, in order); [] when they are not rendered."""
    from training.correspondence import load_split
    try:
        d = load_split("seqdev")
    except FileNotFoundError:
        return []
    out = []
    for s in np.unique(d["sequence"]):
        rows = np.nonzero((d["sequence"] == s) & d["obs_found"].astype(bool))[0]
        rows = rows[np.argsort(d["sequence_frame"][rows])]
        if len(rows):
            out.append({"landmarks": d["obs_landmarks"][rows].astype(np.float32), "expression": d["expression"][rows]})
    return out


def select_postprocess(onnx_path: Path, cfg: dict, gen, seed: int) -> dict:
    """Choose the track post-processing (personalisation on/off, smoothing kernel) on dev sequences:
    the rendered ``seqdev`` sequences when they exist, else analytic ones drawn like val; the lowest
    MAE (all + active entries) wins. Returns the figures of every option and what was used."""
    import onnxruntime as ort
    from mimic.addon.tracking.estimators.mimic import smooth
    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    norm = cfg["normalisation"]
    ref, zs, k = np.asarray(norm["reference"]), norm["z_scale"], cfg["k_identity"]

    def run(x, hint=None):
        n = len(x)
        h = np.zeros((n, k), np.float32) if hint is None else np.repeat(hint[None], n, 0).astype(np.float32)
        on = np.full((n, 1), 0.0 if hint is None else 1.0, np.float32)
        return sess.run(None, {"landmarks": x, "identity_hint": h, "hint_on": on})

    seqs = [] if cfg.get("tiny") else rendered_dev_sequences()
    used = f"{len(seqs)} rendered seqdev sequences" if seqs else "analytic sequences"
    if not seqs:
        seqs = dev_sequences(gen, 6 if cfg.get("tiny") else 24, 40, seed)
    results = {}
    for pers in (False, True):
        for kname, kern in KERNELS.items():
            errs, acts = [], []
            for sq in seqs:
                x = normalise(sq["landmarks"], RIGID, ref, zs)[0]
                e, _, ident = run(x)
                if pers:
                    e = run(x, np.median(ident, 0))[0]
                pred = (smooth(e, kern) @ A)[:, :51]
                truth = (sq["expression"] @ A)[:, :51]
                errs.append(np.abs(pred - truth))
                acts.append(truth > 0.1)
            err, act = np.concatenate(errs), np.concatenate(acts)
            results[f"personalise={pers},smoothing={kname}"] = {
                "personalise": pers, "smoothing": kern, "mae": float(err.mean()), "mae_active": float(err[act].mean())}
    best = min(results.values(), key=lambda r: r["mae"] + r["mae_active"])
    return {"best": best, "options": results, "selected_on": used}


def index_ranges(index: np.ndarray) -> list[list[int]]:
    """Sorted sample indices as inclusive [first, last] runs (which renders a model was tuned on)."""
    i = np.unique(np.asarray(index, np.int64))
    if not len(i):
        return []
    cut = np.nonzero(np.diff(i) != 1)[0]
    return [[int(a), int(b)] for a, b in zip(np.r_[i[0], i[cut + 1]], np.r_[i[cut], i[-1]])]


def finetune(tr: Trainer, gen, stream, a, steps: int) -> dict:
    from training.correspondence import load_split
    try:
        d = load_split("train")
    except FileNotFoundError as e:
        print(f"no render fine-tuning: {e}", flush=True)
        return {}
    dev = (np.asarray(d["index"]) % 5) == 4
    rs = render_samples(gen, d)
    rb = prepare(rs, tr.k, tr.ref, tr.zs)
    use = ~dev
    if a.render_fraction < 1.0:                   # the first share of the fit renders, by index
        fit_rows = np.nonzero(~dev)[0]
        fit_rows = fit_rows[np.argsort(np.asarray(d["index"])[fit_rows], kind="stable")]
        use = np.zeros_like(dev)
        use[fit_rows[: max(1, int(round(a.render_fraction * len(fit_rows))))]] = True
    train = {k: torch.as_tensor(v[use]) for k, v in rb.items()}
    devb = {k: v[dev] for k, v in rb.items()}
    before = evaluate(tr, devb)
    state = {k: v.clone() for k, v in tr.net.state_dict().items()}
    rng = np.random.default_rng(a.seed + 3)
    n_tr = len(train["x"])

    def extra(n):
        idx = torch.as_tensor(rng.integers(0, n_tr, n))
        return {k: v[idx] for k, v in train.items()}

    ft_steps = a.finetune_steps
    lr = a.finetune_lr if a.finetune_lr is not None else a.lr * 0.1
    tr.run_epochs(stream, a.finetune_epochs, ft_steps, lr, a.epochs + a.hint_epochs, extra=extra,
                  label="finetune")
    after = evaluate(tr, devb)
    print("render dev before/after fine-tuning:", json.dumps(before), json.dumps(after), flush=True)
    keep = after["mae_active"] + after["mae"] <= before["mae_active"] + before["mae"]
    if not keep:
        tr.net.load_state_dict(state)
        print("fine-tuning did not improve the dev renders: kept the pre-trained weights", flush=True)
    res = {"render_train": int(n_tr), "render_dev": int(dev.sum()), "finetune_kept": bool(keep),
           "render_indices": index_ranges(np.asarray(d["index"])[use | dev]),
           "analytic_samples": a.finetune_epochs * ft_steps * (a.batch - a.render_batch)}
    res.update({"dev_" + k: v for k, v in (after if keep else before).items()})
    res.update({"dev_pretrained_" + k: v for k, v in before.items()})
    return res


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--postprocess-only":       # re-select on an existing export
        from training.synth_landmarks import Generator
        postprocess(Path(sys.argv[2]), Generator(), 0)
    else:
        main()
