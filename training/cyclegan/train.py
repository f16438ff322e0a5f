"""Train the ``cyclegan`` method's networks (issue 10; torch CPU, run outside Blender).

``python -m training.cyclegan.train --data MODEL_DIR/data.npz --out MODEL_DIR [--minutes N]``, started
by ``cli.py character train-cyclegan`` after it has written the data file (domain A: aligned face
crops of the actor from the tracker, with their expression signals; domain B: the character's
position maps from its evaluated poses, with the codec and the control basis).

Unpaired translation as in Zhu et al. 2017 (CycleGAN), on 64-128 px images:

- G_A→B (face crop → map) and G_B→A (map → crop): ResNet generators; D_A, D_B: PatchGANs; LSGAN
  losses, a history pool of 50 fakes, Adam (2e-4, betas 0.5 / 0.999);
- cycle losses |G_B→A(G_A→B(a)) - a|, |G_A→B(G_B→A(b)) - b| (weight ``--cycle``, 10) and identity
  losses |G_A→B(b) - b|, |G_B→A(a) - a| (``--identity``, 0.5 by default, as the paper's 0.5 × cycle
  weight would make them dominate two different domains);
- a **3D discriminator** (``nets.VertexCritic``) on the displacements of the 256 most moving vertices
  decoded from the map (the decoder is linear, built once from the codec's public ``decode``);
- a **landmark loss** in the forward cycle: the character's mouth opening, eyelid openings and lip
  corner heights measured at its landmark vertices on G_A→B(a) against the human's on crop a, the
  human's measured in ICT units (``crops.ict_spans``) and put on the character's own range
  (``--landmark``, 30; the mouth counts ``--mouth-weight`` 3 times a lip corner, each eyelid
  ``--eye-weight`` 3 times: at 1 the eyes followed the hamilton clip at r 0.62 / 0.75, at 3 at
  0.85 / 0.81, the same 3260 steps, mouth 0.93 / 0.92);
- G_A→B (``--generator basis``, the default) predicts one value per control within its slider range
  and decodes them linearly, inside the network, to the blend of the controls' own position maps
  (``nets.BasisGenerator``): its output is a position map the rig can make (the shape-key projection
  reproduces the decoded mesh up to the codec's own round trip, which is also all that can fold it). ``--generator resnet``: the paper's ResNet generator, its output
  scaled per texel by the largest value the character's poses give it (``nets.MaskedGenerator``).

``--minutes`` is a wall-clock budget: training stops after it (or ``--steps``), keeps the generator
with the lowest landmark error on the un-augmented crops and exports it (``generator.onnx``, opset
17) with ``character.npz``, ``cyclegan.json`` and ``model_card.md``. ``checkpoint.pt`` is written
every epoch and at the end; a new run with the same settings resumes from it (``--restart``: not).
A progress line with the losses goes to stderr; ``previews/epoch_NNN.png`` shows per epoch six
crops beside the mesh decoded from their predicted maps.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import signal
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as tf  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
import _package  # noqa: E402

_package.ensure()

from mimic.addon.methods.cyclegan import crops as C  # noqa: E402
from mimic.addon.methods.cyclegan import model as M  # noqa: E402
from mimic.addon.methods.cyclegan.posmap import PositionMap  # noqa: E402
from mimic.addon.methods.cyclegan.render import front_frame, render  # noqa: E402
from mimic.addon.methods.exprgen import features as F  # noqa: E402
from mimic.addon.dev.metrics import pearson  # noqa: E402
from training.cyclegan import nets  # noqa: E402

CRITIC_VERTICES = 256
# the landmark points the five signals need (exprgen.features names)
POINTS = ("eye_outer_left", "eye_outer_right", "eyelid_upper_left", "eyelid_lower_left", "eyelid_upper_right",
          "eyelid_lower_right", "nose_tip", "mouth_corner_left", "mouth_corner_right", "lip_upper", "lip_lower")
SIGNAL_POINTS = {"mouth_opening": ("lip_upper", "lip_lower"),
                 "eyelid_opening_left": ("eyelid_upper_left", "eyelid_lower_left"),
                 "eyelid_opening_right": ("eyelid_upper_right", "eyelid_lower_right"),
                 "lip_corner_height_left": ("mouth_corner_left", "nose_tip"),
                 "lip_corner_height_right": ("mouth_corner_right", "nose_tip")}
CODEC_KEYS = ("size", "values", "centre", "scale", "neutral", "triangle_vertices", "map_uv", "chart", "layout",
              "mask")


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------------------------
# the decoder as a dense matrix on a few vertices, from the codec's public decode (it is linear)

def decode_rows(codec: PositionMap, vertices: np.ndarray) -> np.ndarray:
    """(len(vertices), S*S) float32 W with decode(map)[v] = neutral[v] + scale * W[v] @ map (per
    channel), probed with one-hot maps, three texels at a time (one per channel)."""
    s = codec.size
    n = s * s
    vertices = np.asarray(vertices, np.int64)
    out = np.zeros((len(vertices), n), np.float32)
    base = codec.decode(np.zeros((s, s, 3)))
    probe = np.zeros((n, 3))
    for t in range(0, n, 3):
        cols = list(range(t, min(t + 3, n)))
        for c, col in enumerate(cols):
            probe[col, c] = 1.0
        d = (codec.decode(probe.reshape(s, s, 3)) - base)[vertices] / codec.scale
        for c, col in enumerate(cols):
            out[:, col] = d[:, c]
            probe[col, c] = 0.0
    return out


def face_convention(p):
    """Blender (X, Y, Z) → the features' face convention (x, y, z) = (X, Z, -Y) (torch or numpy)."""
    return torch.stack([p[..., 0], p[..., 2], -p[..., 1]], -1) if torch.is_tensor(p) else \
        np.stack([p[..., 0], p[..., 2], -p[..., 1]], -1)


def signal_values(points: torch.Tensor, names: dict) -> torch.Tensor:
    """(N, 5) ``crops.SIGNALS`` of (N, len(POINTS), 3) face-convention points (``features.geometric_features``'s
    definitions, differentiable)."""
    P = {n: points[:, i] for i, n in enumerate(names)}
    d = P["eye_outer_left"] - P["eye_outer_right"]
    iod = d.norm(dim=1).clamp_min(1e-9)
    x = d / iod[:, None]
    up = torch.tensor([0.0, 1.0, 0.0], dtype=points.dtype)
    y = up[None] - (x @ up)[:, None] * x
    y = y / y.norm(dim=1, keepdim=True).clamp_min(1e-9)

    def dist(a, b):
        return (P[a] - P[b]).norm(dim=1) / iod

    def height(a, b):
        return ((P[a] - P[b]) * y).sum(1) / iod

    return torch.stack([dist("lip_upper", "lip_lower"), dist("eyelid_upper_left", "eyelid_lower_left"),
                        dist("eyelid_upper_right", "eyelid_lower_right"), height("mouth_corner_left", "nose_tip"),
                        height("mouth_corner_right", "nose_tip")], 1)


class Character:
    """The character side in torch: decoding to the critic's and the landmark vertices, signals."""

    def __init__(self, data: dict, codec: PositionMap, map_scale: float):
        self.codec, self.map_scale = codec, map_scale
        self.size = codec.size
        ids = np.asarray(data["landmark_ids"], np.int64)
        have = {n: int(ids[F.L[n]]) for n in POINTS if ids[F.L[n]] >= 0}
        self.usable = np.array([set(SIGNAL_POINTS[s]) <= set(have) and {"eye_outer_left", "eye_outer_right"} <= set(have)
                                for s in C.SIGNALS])
        self.names = [n for n in POINTS if n in have]
        self.lm_ids = np.array([have[n] for n in self.names], np.int64)
        # the critic's vertices: those the poses move most
        basis = np.asarray(data["basis"], np.float64)
        motion = np.linalg.norm(basis, axis=2).max(0)
        self.critic_ids = np.argsort(-motion)[:CRITIC_VERTICES]
        t0 = time.perf_counter()
        w = decode_rows(codec, np.r_[self.lm_ids, self.critic_ids])
        log(f"decoder rows for {len(w)} vertices from {self.size * self.size} one-hot maps in "
            f"{time.perf_counter() - t0:.1f} s")
        self.W_lm = torch.from_numpy(w[:len(self.lm_ids)])
        self.W_critic = torch.from_numpy(w[len(self.lm_ids):])
        neutral = (codec.neutral - codec.centre) / codec.scale
        self.lm_neutral = torch.from_numpy(neutral[self.lm_ids].astype(np.float32))
        if self.usable.any():
            self.neutral_signals = self._signals_abs(torch.zeros(1, len(self.lm_ids), 3))[0]
        self.critic_scale = 1.0

    def _decode(self, W, maps):               # maps (N, 3, S, S) network units → (N, V, 3) /diagonal
        flat = maps.reshape(len(maps), 3, -1) * self.map_scale
        return torch.einsum("vt,nct->nvc", W, flat)

    def _signals_abs(self, disp):
        pts = face_convention(self.lm_neutral[None] + disp)
        return signal_values(pts, self.names)

    def signals(self, maps: torch.Tensor) -> torch.Tensor:
        """(N, 5) signals relative to the neutral (NaN-free; unusable ones 0)."""
        if not self.usable.any():
            return torch.zeros(len(maps), len(C.SIGNALS))
        return (self._signals_abs(self._decode(self.W_lm, maps)) - self.neutral_signals) * \
            torch.from_numpy(self.usable.astype(np.float32))

    def critic_input(self, maps: torch.Tensor) -> torch.Tensor:
        return self._decode(self.W_critic, maps) * self.critic_scale


# ----------------------------------------------------------------------------------------------

def augment(x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Small random similarity (±4 % scale, ±4° roll, ±3 % shift) and brightness / contrast jitter;
    never a mirror (the sides must stay)."""
    n = len(x)
    r = lambda lo, hi: lo + (hi - lo) * torch.rand(n, generator=gen)   # noqa: E731
    s, a = r(0.96, 1.04), r(-0.07, 0.07)
    tx, ty = r(-0.06, 0.06), r(-0.06, 0.06)
    theta = torch.stack([torch.stack([s * torch.cos(a), -s * torch.sin(a), tx], 1),
                         torch.stack([s * torch.sin(a), s * torch.cos(a), ty], 1)], 1)
    grid = tf.affine_grid(theta, list(x.shape), align_corners=False)
    y = tf.grid_sample(x, grid, padding_mode="border", align_corners=False)
    contrast, bright = r(0.8, 1.2), r(-0.15, 0.15)
    return (y * contrast[:, None, None, None] + bright[:, None, None, None]).clamp(-1, 1)


def settings_key(args) -> str:
    keep = {k: getattr(args, k) for k in ("ngf", "blocks", "ndf", "batch", "cycle", "identity", "landmark",
                                          "critic", "seed", "lr", "mouth_weight")}
    if getattr(args, "eye_weight", 1.0) != 1.0:        # a checkpoint from before the option had 1
        keep["eye_weight"] = args.eye_weight
    keep["masked"] = 1
    keep["generator"] = getattr(args, "generator", "resnet")
    if getattr(args, "cycle_a", None) is not None:
        keep["cycle_a"] = args.cycle_a
    if keep["generator"] == "basis":
        keep["enc_nf"] = args.enc_nf
    return hashlib.sha256(json.dumps(keep, sort_keys=True).encode()).hexdigest()[:16]



class Trainer:
    def __init__(self, args):
        torch.set_num_threads(max(1, int(args.threads)))
        self.args = args
        self.out = Path(args.out)
        self.out.mkdir(parents=True, exist_ok=True)
        with np.load(args.data, allow_pickle=False) as z:
            self.data = {k: z[k] for k in z.files}
        d = self.data
        self.codec = PositionMap.from_arrays({k: d[k] for k in CODEC_KEYS})
        self.maps_b = d["maps"].astype(np.float32)                       # (P, S, S, 3)
        self.map_scale = float(np.abs(self.maps_b).max()) * 1.05 or 1.0
        self.b = torch.from_numpy(np.ascontiguousarray(self.maps_b.transpose(0, 3, 1, 2) / self.map_scale))
        self.crops = d["crops"]
        if self.crops.shape[1] != self.codec.size:
            raise SystemExit(f"crops of {self.crops.shape[1]} px for maps of {self.codec.size} px")
        self.a = torch.from_numpy(C.to_network(self.crops))
        self.char = Character(d, self.codec, self.map_scale)
        # human signals → targets on the character's range
        b_sig = torch.cat([self.char.signals(self.b[i:i + 256]) for i in range(0, len(self.b), 256)]).numpy()
        self.c_pos, self.c_neg = b_sig.max(0).clip(0, None), b_sig.min(0).clip(None, 0)
        h = np.nan_to_num(d["signals"].astype(np.float64))
        i_pos, i_neg = d["human_spans"][0].astype(np.float64), d["human_spans"][1].astype(np.float64)
        t = np.where(h > 0, h * self.c_pos / np.maximum(i_pos, 1e-9), h * self.c_neg / np.minimum(i_neg, -1e-9))
        self.targets = torch.from_numpy(np.clip(t, self.c_neg, self.c_pos).astype(np.float32))
        span = self.c_pos - self.c_neg
        emphasis = np.array([args.mouth_weight if n == "mouth_opening" else
                             args.eye_weight if n.startswith("eyelid_") else 1.0 for n in C.SIGNALS])
        self.sig_weight = torch.from_numpy(np.where(self.char.usable & (span > 1e-4),
                                                    emphasis / np.maximum(span, 1e-4), 0.0).astype(np.float32))
        crit = torch.cat([self.char.critic_input(self.b[i:i + 256]) for i in range(0, len(self.b), 256)])
        self.char.critic_scale = float(1.0 / max(crit.abs().max().item(), 1e-9))
        log(f"domain A: {len(self.a)} crops of {self.crops.shape[1]} px; domain B: {len(self.b)} maps of "
            f"{self.codec.size} px ({len(d['keys'])} controls); signals usable: "
            f"{', '.join(n for n, u in zip(C.SIGNALS, self.char.usable) if u)}")
        torch.manual_seed(args.seed)
        self.gen = torch.Generator().manual_seed(args.seed)
        self.reach = (self.b.abs().amax(0, keepdim=True) * 1.1).clamp(0, 1)
        self.basis_maps = self._basis_maps()
        self.G_ab = self.make_generator()
        self.G_ba = nets.ResnetGenerator(ngf=args.ngf, blocks=args.blocks)
        self.D_a = nets.PatchDiscriminator(ndf=args.ndf)
        self.D_b = nets.PatchDiscriminator(ndf=args.ndf)
        self.D_3 = nets.VertexCritic(len(self.char.critic_ids))
        for net in (self.G_ab, self.G_ba, self.D_a, self.D_b, self.D_3):
            nets.init_weights(net)
        if args.generator == "basis":                 # start near the neutral (every control near its 0)
            with torch.no_grad():
                last = self.G_ab.encoder[-1]
                rest = ((torch.zeros(()) - self.G_ab.lo) / self.G_ab.span.clamp_min(1e-9)).clamp(0.02, 0.98)
                last.bias.copy_(torch.log(rest / (1 - rest)))
        betas = (0.5, 0.999)
        self.opt_g = torch.optim.Adam(list(self.G_ab.parameters()) + list(self.G_ba.parameters()), args.lr, betas=betas)
        self.opt_d = torch.optim.Adam(list(self.D_a.parameters()) + list(self.D_b.parameters()) +
                                      list(self.D_3.parameters()), args.lr, betas=betas)
        self.pool_a, self.pool_b, self.pool_3 = nets.ImagePool(), nets.ImagePool(seed=1), nets.ImagePool(seed=2)
        self.step, self.epoch, self.seconds = 0, 0, 0.0
        self.best, self.best_state, self.history = float("inf"), None, []
        # the A→B→A cycle's weight (a fraction of --cycle): a crop cannot be rebuilt from a handful of
        # control values, so for the basis generator it only asks them to carry what the crop shows
        self.cycle_a = (0.1 if args.generator == "basis" else 1.0) if args.cycle_a is None else args.cycle_a
        self.key = settings_key(args)
        self.steps_per_epoch = max(1, max(len(self.a), len(self.b)) // args.batch)
        self.preview_ids = self._preview_ids()
        self.frame = front_frame(self.codec.neutral)

    def _basis_maps(self) -> torch.Tensor:
        """(C, 3, S, S) each control's position map per unit of its value, in network units (the codec
        is linear: encode(neutral + basis_c) - encode(neutral))."""
        basis = np.asarray(self.data["basis"], np.float64)
        zero = self.codec.encode(self.codec.neutral)
        maps = np.stack([self.codec.encode(self.codec.neutral + b) - zero for b in basis])
        return torch.from_numpy(np.ascontiguousarray(maps.transpose(0, 3, 1, 2) / self.map_scale).astype(np.float32))

    def make_generator(self):
        args = self.args
        if args.generator == "basis":
            r = torch.from_numpy(np.asarray(self.data["ranges"], np.float32))
            zero = self.codec.encode(self.codec.neutral).transpose(2, 0, 1)[None] / self.map_scale
            return nets.BasisGenerator(self.basis_maps, r[:, 0], r[:, 1], torch.from_numpy(zero.astype(np.float32)),
                                       nf=args.enc_nf)
        return nets.MaskedGenerator(nets.ResnetGenerator(ngf=args.ngf, blocks=args.blocks), self.reach)

    # -- checkpoints -----------------------------------------------------------------------------
    def nets(self) -> dict:
        return {"G_ab": self.G_ab, "G_ba": self.G_ba, "D_a": self.D_a, "D_b": self.D_b, "D_3": self.D_3,
                "opt_g": self.opt_g, "opt_d": self.opt_d}

    def save(self) -> None:
        state = {k: v.state_dict() for k, v in self.nets().items()}
        state.update(key=self.key, step=self.step, epoch=self.epoch, seconds=self.seconds, best=self.best,
                     best_state=self.best_state, history=self.history, map_scale=self.map_scale,
                     data_sha=self.data_sha())
        tmp = self.out / "checkpoint.pt.tmp"
        torch.save(state, tmp)
        os.replace(tmp, self.out / "checkpoint.pt")

    def data_sha(self) -> str:
        h = hashlib.sha256()
        h.update(self.maps_b[:: max(1, len(self.maps_b) // 16)].tobytes())
        h.update(self.crops[:: max(1, len(self.crops) // 16)].tobytes())
        return h.hexdigest()[:16]

    def resume(self) -> bool:
        path = self.out / "checkpoint.pt"
        if self.args.restart or not path.exists():
            return False
        state = torch.load(path, weights_only=False)
        if state.get("key") != self.key or state.get("data_sha") != self.data_sha():
            log("checkpoint.pt is from other settings or data: starting afresh")
            return False
        for k, v in self.nets().items():
            v.load_state_dict(state[k])
        self.step, self.epoch, self.seconds = state["step"], state["epoch"], state["seconds"]
        self.best, self.best_state, self.history = state["best"], state["best_state"], state["history"]
        self.map_scale = state["map_scale"]
        log(f"resumed from checkpoint.pt: epoch {self.epoch}, step {self.step}, {self.seconds / 60:.1f} min trained")
        return True

    # -- one step ----------------------------------------------------------------------------------
    def train_step(self) -> dict:
        a_idx = torch.randint(len(self.a), (self.args.batch,), generator=self.gen)
        b_idx = torch.randint(len(self.b), (self.args.batch,), generator=self.gen)
        real_a = augment(self.a[a_idx], self.gen)
        real_b = self.b[b_idx]
        target = self.targets[a_idx]
        args = self.args
        # generators
        fake_b = self.G_ab(real_a)
        rec_a = self.G_ba(fake_b)
        fake_a = self.G_ba(real_b)
        rec_b = self.G_ab(fake_a)
        for d in (self.D_a, self.D_b, self.D_3):
            d.requires_grad_(False)
        loss = {}
        loss["gan_b"] = nets.lsgan(self.D_b(fake_b), True)
        loss["gan_a"] = nets.lsgan(self.D_a(fake_a), True)
        loss["gan_3d"] = nets.lsgan(self.D_3(self.char.critic_input(fake_b)), True) * args.critic
        loss["cycle"] = ((rec_a - real_a).abs().mean() * self.cycle_a + (rec_b - real_b).abs().mean()) * args.cycle
        if args.identity > 0:      # G_A→B's half only for the image generator (a basis encoder reads crops)
            idt = (self.G_ba(real_a) - real_a).abs().mean()
            if args.generator != "basis":
                idt = idt + (self.G_ab(real_b) - real_b).abs().mean()
            loss["identity"] = idt * args.identity
        err = (self.char.signals(fake_b) - target) * self.sig_weight
        loss["landmark"] = (err ** 2).mean() * args.landmark
        total = sum(loss.values())
        self.opt_g.zero_grad(set_to_none=True)
        total.backward()
        self.opt_g.step()
        for d in (self.D_a, self.D_b, self.D_3):
            d.requires_grad_(True)
        # discriminators
        fb, fa = self.pool_b.query(fake_b), self.pool_a.query(fake_a)
        f3 = self.pool_3.query(self.char.critic_input(fake_b.detach()))
        d_b = 0.5 * (nets.lsgan(self.D_b(real_b), True) + nets.lsgan(self.D_b(fb), False))
        d_a = 0.5 * (nets.lsgan(self.D_a(real_a), True) + nets.lsgan(self.D_a(fa), False))
        d_3 = 0.5 * (nets.lsgan(self.D_3(self.char.critic_input(real_b)), True) + nets.lsgan(self.D_3(f3), False))
        self.opt_d.zero_grad(set_to_none=True)
        (d_a + d_b + d_3).backward()
        self.opt_d.step()
        out = {k: v.item() for k, v in loss.items()}
        out.update(G=total.item(), D_a=d_a.item(), D_b=d_b.item(), D_3=d_3.item())
        return out

    # -- evaluation ------------------------------------------------------------------------------
    @torch.no_grad()
    def predict(self, net=None) -> torch.Tensor:
        net = net or self.G_ab
        return torch.cat([net(self.a[i:i + 32]) for i in range(0, len(self.a), 32)])

    @torch.no_grad()
    def evaluate(self) -> dict:
        self.G_ab.eval()
        pred = self.predict()
        self.G_ab.train()
        sig = self.char.signals(pred)
        err = ((sig - self.targets) * self.sig_weight) ** 2
        human = self.data["signals"]
        out = {"landmark_error": float(err.mean()),
               "r": {n: pearson(sig[:, i].numpy(), human[:, i]) for i, n in enumerate(C.SIGNALS)
                     if self.char.usable[i]}}
        return out

    def _preview_ids(self) -> np.ndarray:
        h = np.nan_to_num(self.data["signals"][:, 0])
        order = np.argsort(h)
        picks = order[np.linspace(0, len(order) - 1, min(6, len(order))).round().astype(int)]
        return np.sort(picks)

    @torch.no_grad()
    def preview(self, path: Path) -> None:
        import cv2
        self.G_ab.eval()
        maps = self.G_ab(self.a[torch.from_numpy(self.preview_ids)]).numpy().transpose(0, 2, 3, 1) * self.map_scale
        self.G_ab.train()
        tri = self.codec.mesh.triangle_vertices
        rows = []
        for crop, m in zip(self.crops[self.preview_ids], maps):
            v = self.codec.decode(m)
            moved = np.linalg.norm(v - self.codec.neutral, axis=1) / self.codec.scale
            mesh = render(v, tri, 128, self.frame, tint=moved / (0.5 * self.map_scale))
            rows.append(np.concatenate([cv2.resize(crop, (128, 128), interpolation=cv2.INTER_NEAREST), mesh], 1))
        grid = np.concatenate(rows, 0)
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), grid[..., ::-1])

    # -- the loop --------------------------------------------------------------------------------
    def run(self) -> dict:
        args = self.args
        self.resume()
        budget = args.minutes * 60.0
        t_start = time.perf_counter()
        stop = {"now": False}
        signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
        running: dict = {}
        steps_this_run = 0
        try:
            while not stop["now"]:
                if time.perf_counter() - t_start >= budget or (args.steps and steps_this_run >= args.steps):
                    break
                losses = self.train_step()
                self.step += 1
                steps_this_run += 1
                for k, v in losses.items():
                    running[k] = 0.9 * running.get(k, v) + 0.1 * v
                if self.step % args.log_every == 0 or steps_this_run == 1:
                    el = time.perf_counter() - t_start
                    parts = " ".join(f"{k} {running[k]:.3f}" for k in ("gan_a", "gan_b", "gan_3d", "cycle",
                                                                        "identity", "landmark") if k in running)
                    log(f"epoch {self.epoch + 1} step {self.step} [{el / 60:.1f}/{args.minutes:g} min, "
                        f"{el / steps_this_run:.2f} s/step] G {running['G']:.3f} ({parts}) D_A {running['D_a']:.3f} "
                        f"D_B {running['D_b']:.3f} D_3D {running['D_3']:.3f}")
                if self.step % self.steps_per_epoch == 0:
                    self.end_epoch(time.perf_counter() - t_start)
        except KeyboardInterrupt:
            log("interrupted: exporting the best generator so far")
        self.seconds += time.perf_counter() - t_start
        if self.step % self.steps_per_epoch != 0 or self.best_state is None:
            self.end_epoch(time.perf_counter() - t_start, final=True)
        self.save()
        return self.export(steps_this_run, time.perf_counter() - t_start)

    def end_epoch(self, elapsed: float, final: bool = False) -> None:
        if not final:
            self.epoch += 1
        ev = self.evaluate()
        ev.update(epoch=self.epoch, step=self.step)
        self.history.append(ev)
        if ev["landmark_error"] < self.best:
            self.best = ev["landmark_error"]
            self.best_state = {k: v.clone() for k, v in self.G_ab.state_dict().items()}
            self.best_epoch = self.epoch
        rs = ", ".join(f"{k} {v:.2f}" for k, v in ev["r"].items())
        log(f"epoch {self.epoch} done (step {self.step}): landmark error {ev['landmark_error']:.4f} "
            f"(best {self.best:.4f}); r with the human's signals: {rs}")
        self.preview(self.out / "previews" / f"epoch_{self.epoch:03d}.png")
        self.save()

    # -- export ------------------------------------------------------------------------------------
    def export(self, steps_this_run: int, seconds: float) -> dict:
        import warnings

        import onnxruntime as ort
        g = self.make_generator()
        g.load_state_dict(self.best_state)
        g.eval()
        s = self.codec.size
        path = self.out / M.GENERATOR
        tmp = path.with_suffix(".tmp.onnx")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(g, (torch.zeros(1, 3, s, s),), str(tmp), dynamo=False, opset_version=17,
                              input_names=["crop"], output_names=["map"],
                              dynamic_axes={"crop": {0: "n"}, "map": {0: "n"}} if self.args.generator == "basis"
                              else {"crop": {0: "n", 2: "h", 3: "w"}, "map": {0: "n", 2: "h", 3: "w"}})
        os.replace(tmp, path)
        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        x = self.a[:8]
        with torch.no_grad():
            ref = g(x).numpy()
        got = sess.run(None, {"crop": x.numpy()})[0]
        onnx_diff = float(np.abs(got - ref).max())
        d = self.data
        char = {k: d[k] for k in CODEC_KEYS}
        char.update(keys=d["keys"], ranges=d["ranges"], basis=d["basis"], landmark_ids=d["landmark_ids"],
                    pose_values=d["pose_values"])      # the library poses: run time's fold guard
        tmp = self.out / (M.CHARACTER + ".tmp.npz")
        np.savez_compressed(tmp, **char)
        os.replace(tmp, self.out / M.CHARACTER)
        final = self.history[-1] if self.history else {}
        best = min(self.history, key=lambda h: h["landmark_error"]) if self.history else {}
        meta = {"format": M.FORMAT, "version": M.VERSION, "character": str(d["character"]),
                "blend": str(d.get("blend", "")), "videos": [str(v) for v in d["videos"]],
                "map_size": int(s), "crop_size": int(self.crops.shape[1]), "map_scale": self.map_scale,
                "values": str(d["values"]), "generator_sha256": M.sha256(path), "opset": 17,
                "settings": {**{k: getattr(self.args, k) for k in ("generator", "enc_nf", "ngf", "blocks", "ndf", "batch", "cycle", "identity",
                                                                "landmark", "critic", "mouth_weight", "eye_weight", "lr", "seed", "minutes")},
                             "cycle_a": self.cycle_a},
                "training": {"steps": self.step, "epochs": self.epoch, "steps_this_run": steps_this_run,
                             "minutes": round(self.seconds / 60, 2), "seconds_this_run": round(seconds, 1),
                             "threads": torch.get_num_threads(), "crops": int(len(self.a)), "maps": int(len(self.b))},
                "metrics": {"best_epoch": best.get("epoch"), "landmark_error": best.get("landmark_error"),
                            "r_with_human_signals": best.get("r"), "final_epoch_landmark_error":
                                final.get("landmark_error"), "onnx_max_abs_diff": onnx_diff,
                            "character_signal_range": {n: [float(self.c_neg[i]), float(self.c_pos[i])]
                                                       for i, n in enumerate(C.SIGNALS)}},
                "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        tmp = self.out / (M.META + ".tmp")
        tmp.write_text(json.dumps(meta, indent=1))
        os.replace(tmp, self.out / M.META)
        (self.out / M.CARD).write_text(model_card(meta, self.history))
        log(f"exported {path} (best epoch {best.get('epoch')}, landmark error {best.get('landmark_error', 0):.4f}; "
            f"onnxruntime vs torch max |diff| {onnx_diff:.2e})")
        return meta


def model_card(meta: dict, history: list) -> str:
    m, t, s = meta["metrics"], meta["training"], meta["settings"]
    r = m.get("r_with_human_signals") or {}
    lines = [
        f"# CycleGAN position-map model: {meta['character']}",
        "",
        "Mimic's `cyclegan` retarget method (issue 10, seed thesis ch. 7): `generator.onnx` turns an aligned "
        "human face crop into the character's UV position map (displacement from its neutral / the head's "
        "bounding-box diagonal); Mimic decodes the map to vertices and projects them onto the shape keys.",
        "",
        "## Source data",
        f"- Domain A (human): aligned {meta['crop_size']} px face crops cut from {', '.join(meta['videos'])} by "
        "Mimic's tracker (the main person's frames), with the tracker's landmark signals.",
        f"- Domain B (character): {t['maps']} position maps ({meta['map_size']} px) of `{meta['character']}` "
        f"evaluated in Blender from {meta.get('blend') or 'its .blend'} (each control alone at 0.25-1 of its "
        "range and sparse random mixtures).",
        "",
        "## Licence notes",
        "- The weights are derived from the clips and the character above: their licences apply (the shared "
        "data's PROVENANCE.md and licenses/ folders). A model trained on an actor's footage reproduces "
        "nothing of their image at inference (its output is the character's mesh), but G_B→A, kept only in "
        "checkpoint.pt, does generate face-like crops: do not share the checkpoint of footage you may not share.",
        "- Code: Mimic's licence. Architecture after Zhu et al., *Unpaired Image-to-Image Translation using "
        "Cycle-Consistent Adversarial Networks* (ICCV 2017).",
        "",
        "## How it was made",
        f"`training/cyclegan/train.py` (torch CPU, {t['threads']} thread(s)): " +
        (f"G_A→B a basis generator: a convolutional encoder of the crop ({s.get('enc_nf')} to {4 * (s.get('enc_nf') or 0)} "
         "filters) predicts one value per control of the character within its slider range, and its output layer "
         "decodes them linearly to the blend of the controls' own position maps, so the map it writes is always one "
         "the rig can make (this is a design choice of the generator: the issue asks for a generator producing the "
         "character's position map; the paper's ResNet generator is `--generator resnet`); G_B→A a ResNet "
         f"generator (ngf {s['ngf']}, {s['blocks']} blocks)" if s.get("generator") == "basis" else
         f"ResNet generators (ngf {s['ngf']}, {s['blocks']} blocks), G_A→B limited to the texels the character's "
         "poses move") +
        f", PatchGAN discriminators (ndf {s['ndf']}), a vertex critic on 256 decoded vertices; "
        f"LSGAN, cycle ×{s['cycle']}" + (f" (the A→B→A cycle {s['cycle_a']:g} of it)" if s.get("cycle_a") is not None else "") +
        f", identity ×{s['identity']}, landmark ×{s['landmark']} (mouth ×{s['mouth_weight']}, eyelids "
        f"×{s.get('eye_weight', 1.0)}), "
        f"3D critic ×{s['critic']}; "
        f"Adam {s['lr']}, batch {s['batch']}, seed {s['seed']}. {t['steps']} steps, {t['epochs']} epochs, "
        f"{t['minutes']} min in all. Exported at opset {meta['opset']}; sha256 `{meta['generator_sha256']}`.",
        "",
        "## Metrics (on the training crops: the method is trained per actor and character)",
        f"- best epoch {m.get('best_epoch')}: landmark error {m.get('landmark_error')} (mean squared signal error "
        "in fractions of the character's range, times the landmark weight's unit)",
        "- correlation of the character's signals on the predicted meshes with the human's: " +
        (", ".join(f"{k} r = {v:.2f}" for k, v in r.items()) or "none"),
        f"- onnxruntime vs torch output: max |diff| {m.get('onnx_max_abs_diff'):.2e}",
        "",
        "These figures are what the model does on its own training footage; `cli.py bench-cyclegan` measures "
        "the issue's gates on the output meshes.",
        "",
    ]
    return "\n".join(lines)


def parse(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="data .npz written by cli.py character train-cyclegan")
    p.add_argument("--out", required=True, help="model folder")
    p.add_argument("--minutes", type=float, default=30.0, help="wall-clock budget (default 30)")
    p.add_argument("--steps", type=int, default=0, help="stop after this many steps (0: the budget only)")
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--generator", choices=("basis", "resnet"), default="basis",
                   help="G_A→B: a crop encoder whose output layer blends the character's control maps (default; "
                   "every map is one the rig makes) or the paper's ResNet image generator")
    p.add_argument("--enc-nf", type=int, default=16, help="the basis generator's encoder filters")
    p.add_argument("--ngf", type=int, default=8)
    p.add_argument("--blocks", type=int, default=4)
    p.add_argument("--ndf", type=int, default=16)
    p.add_argument("--cycle", type=float, default=10.0)
    p.add_argument("--cycle-a", type=float, default=None, help="the A→B→A cycle's share of --cycle (default 0.1 "
                   "for the basis generator, whose few control values cannot rebuild a crop; 1 for resnet)")
    p.add_argument("--identity", type=float, default=0.5)
    p.add_argument("--landmark", type=float, default=30.0)
    p.add_argument("--critic", type=float, default=1.0)
    p.add_argument("--mouth-weight", type=float, default=3.0, help="the mouth opening's weight in the landmark "
                   "loss, against 1 for each lip corner (lip sync first)")
    p.add_argument("--eye-weight", type=float, default=3.0, help="each eyelid opening's weight in the landmark "
                   "loss, against 1 for each lip corner")
    p.add_argument("--lr", type=float, default=2e-4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--log-every", type=int, default=50)
    p.add_argument("--restart", action="store_true", help="ignore checkpoint.pt")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse(argv)
    Trainer(args).run()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
