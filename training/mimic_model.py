"""The Mimic expression network: 478 observed landmarks -> ICT expression, head rotation, identity.

Input (``normalise`` in ``addon/tracking/estimators/mimic.py``, shared by training and the estimator): the
landmark model's 478 points (image px, its z scaled like x) *frontalised*: a 3-D similarity
(Umeyama) maps the ICT neutral face at ``RIGID`` (54 landmarks that no ICT expression moves by
more than 2 mm) onto the observed rigid landmarks, ``p = s R_fit ref + t``, and is undone for all
478 points, so the network sees the face in the head frame (cm, frontal) whatever the camera,
distance and head pose; what is left of the pose is the fit's error (a few degrees: perspective,
the actor's shape, depth noise). The network then standardises each coordinate with constants
measured on the training data (stored in the graph).

Outputs:

- ``expression`` (N, 53) ICT weights in ``ict_model.EXPRESSIONS`` order, clipped to [0, 1]. The
  heads are linear while training and clipped when reading: with a sigmoid, the L1 loss on sparse
  targets (most weights are 0 in most frames) drives every logit far negative, where the sigmoid's
  gradient vanishes and the channel never recovers when it is active (measured: every channel
  collapsed to 0 within one epoch); an unbounded output trained with L1 settles at 0 instead;
- ``rotation`` (N, 3, 3) the correction of the fitted rotation: the head rotation (camera space,
  ``ict_params`` conventions) is ``R = R_fit @ rotation``; from a 6-D output (two columns,
  Gram-Schmidt);
- ``identity`` (N, K) the first ``K`` ICT identity weights (N(0, 1) modes).

Extra inputs ``identity_hint`` (N, K) and ``hint_on`` (N, 1): the personalisation pass. With
``hint_on`` = 0 (and a zero hint) the network reads one frame alone; with ``hint_on`` = 1 it is
given the actor's identity estimated once per track (``refine_track``) and reads the expression
relative to that face.

Design (multi-scale, multi-task, after the seed thesis ch. 3):

- a *global* branch sees a coarse subset (the rigid points, the jaw line and a few key points of
  the eyes, brows, nose and mouth) and gives the pose and identity heads and a context vector;
- a *fine* branch has one sub-network per region (right eye + iris, left eye + iris, brows +
  forehead, mouth + jaw, nose + cheeks), each seeing all its landmarks plus the global context;
- each region's expression head outputs that region's channels from its own features and a
  shared mix of all regions (cheek raise and smile, for example, read each other's regions);
- the identity head reads the global features and that mix (the shape of the eyes and mouth
  tells the identity apart; from the coarse subset alone it learnt markedly slower).
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from training.ict_model import EXPRESSIONS

K_IDENTITY = 32
N_LANDMARKS = 478
# Landmarks that no (non-gaze) ICT expression moves by more than 2 mm (correspondence table),
# split by side of the ICT neutral face: subject's left (x > 0), right (x < 0), midline.
RIGID_LEFT = (248, 249, 251, 264, 286, 338, 341, 351, 356, 359, 362, 368, 382, 389, 390, 412, 414, 419,
              454, 463, 464, 465)
RIGID_RIGHT = (7, 21, 34, 56, 109, 112, 122, 127, 130, 133, 139, 155, 162, 163, 173, 188, 190, 233, 234,
               243, 244, 245)
RIGID_MID = (3, 5, 6, 10, 51, 151, 168, 195, 196, 197)
RIGID = tuple(sorted(RIGID_LEFT + RIGID_RIGHT + RIGID_MID))
# key points added to the coarse (global) subset besides the rigid points and the jaw line
KEY_POINTS = (0, 1, 4, 13, 14, 17, 61, 291, 152, 70, 105, 107, 336, 334, 300, 159, 145, 386, 374, 468, 473)

# which region's head produces each ICT channel
REGION_NAMES = ("eye_right", "eye_left", "brows", "mouth", "cheeks")


def channel_region(name: str) -> str:
    if name.startswith("eye"):
        return "eye_left" if name.endswith("_L") else "eye_right"
    if name.startswith("brow"):
        return "brows"
    if name.startswith(("jaw", "mouth")):
        return "mouth"
    return "cheeks"   # cheekPuff, cheekSquint, noseSneer


def regions_from_table(table: dict, neutral_points: np.ndarray) -> dict[str, np.ndarray]:
    """Landmark ids of each fine-branch region and of the coarse subset, from the correspondence
    table's regions (``training/correspondence.py``) and the ICT neutral points (478, 3) (side by x)."""
    names = [str(n) for n in table["region_names"]]
    reg = np.asarray(table["region"])
    x, y = neutral_points[:, 0], neutral_points[:, 1]
    eye_y = neutral_points[[33, 133, 362, 263], 1].mean()

    def of(name):
        return reg == names.index(name)

    eyes = of("eyes") | of("iris")
    out = {
        "eye_right": np.nonzero(eyes & (x < 0))[0],
        "eye_left": np.nonzero(eyes & (x >= 0))[0],
        "brows": np.nonzero(of("brows") | (of("cheeks_forehead") & (y > eye_y)))[0],
        "mouth": np.nonzero(of("lips") | of("jaw"))[0],
        "cheeks": np.nonzero(of("nose") | (of("cheeks_forehead") & (y <= eye_y)))[0],
    }
    out["coarse"] = np.unique(np.concatenate([RIGID, np.nonzero(of("jaw"))[0], KEY_POINTS]))
    return {k: v.astype(np.int64) for k, v in out.items()}


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(a, b), nn.GELU()]
    return nn.Sequential(*layers)


def rotation_from_6d(a: torch.Tensor) -> torch.Tensor:
    """(N, 6) -> (N, 3, 3) rotation whose first two columns are the Gram-Schmidt of a[:3], a[3:]."""
    a1, a2 = a[:, :3], a[:, 3:]
    b1 = a1 / torch.sqrt((a1 * a1).sum(1, keepdim=True) + 1e-8)
    a2 = a2 - (b1 * a2).sum(1, keepdim=True) * b1
    b2 = a2 / torch.sqrt((a2 * a2).sum(1, keepdim=True) + 1e-8)
    b3 = torch.cross(b1, b2, dim=1)
    return torch.stack([b1, b2, b3], 2)


class MimicNet(nn.Module):
    def __init__(self, regions: dict[str, np.ndarray], k_identity: int = K_IDENTITY, width_global: int = 256,
                 width_region: int = 160, context: int = 64, mix: int = 128, width_head: int = 96):
        super().__init__()
        self.k = k_identity
        self.region_names = REGION_NAMES
        self.register_buffer("coarse_ids", torch.as_tensor(regions["coarse"], dtype=torch.long))
        for r in REGION_NAMES:
            self.register_buffer(f"ids_{r}", torch.as_tensor(regions[r], dtype=torch.long))
        # input standardisation (set from data with ``set_input_stats``)
        self.register_buffer("in_mean", torch.zeros(N_LANDMARKS, 3))
        self.register_buffer("in_scale", torch.ones(N_LANDMARKS, 3))
        n_coarse = len(regions["coarse"])
        self.glob = _mlp([3 * n_coarse + k_identity + 1, width_global, width_global, width_global])
        self.pose_head = nn.Linear(width_global, 6)
        self.id_head = nn.Sequential(nn.Linear(width_global + mix, width_global), nn.GELU(),
                                     nn.Linear(width_global, k_identity))
        self.ctx = nn.Sequential(nn.Linear(width_global, context), nn.GELU())
        self.fine = nn.ModuleDict({r: _mlp([3 * len(regions[r]) + context, width_region, width_region, width_region])
                                   for r in REGION_NAMES})
        self.mix = nn.Sequential(nn.Linear(width_region * len(REGION_NAMES) + context, mix), nn.GELU())
        chans = {r: [i for i, n in enumerate(EXPRESSIONS) if channel_region(n) == r] for r in REGION_NAMES}
        self.heads = nn.ModuleDict({r: nn.Sequential(nn.Linear(width_region + mix, width_head), nn.GELU(),
                                                     nn.Linear(width_head, len(chans[r])))
                                    for r in REGION_NAMES})
        order = np.concatenate([chans[r] for r in REGION_NAMES])
        self.register_buffer("unpermute", torch.as_tensor(np.argsort(order), dtype=torch.long))
        nn.init.zeros_(self.pose_head.weight)
        with torch.no_grad():   # start at the frontal pose
            self.pose_head.bias.copy_(torch.tensor([1.0, 0, 0, 0, 1.0, 0]))

    def set_input_stats(self, x: np.ndarray) -> None:
        """Per-coordinate mean and spread of normalised training inputs (N, 478, 3)."""
        x = np.asarray(x, np.float64)
        self.in_mean.copy_(torch.as_tensor(x.mean(0), dtype=torch.float32))
        sd = x.std(0)
        self.in_scale.copy_(torch.as_tensor(1.0 / np.maximum(sd, 1e-3), dtype=torch.float32))

    def forward(self, x: torch.Tensor, identity_hint: torch.Tensor, hint_on: torch.Tensor):
        n = x.shape[0]
        z = (x - self.in_mean) * self.in_scale
        coarse = z.index_select(1, self.coarse_ids).reshape(n, -1)
        g = self.glob(torch.cat([coarse, identity_hint * hint_on, hint_on], 1))
        rot = rotation_from_6d(self.pose_head(g))
        c = self.ctx(g)
        feats = [self.fine[r](torch.cat([z.index_select(1, getattr(self, f"ids_{r}")).reshape(n, -1), c], 1))
                 for r in REGION_NAMES]
        m = self.mix(torch.cat(feats + [c], 1))
        identity = self.id_head(torch.cat([g, m], 1))
        logits = torch.cat([self.heads[r](torch.cat([f, m], 1)) for r, f in zip(REGION_NAMES, feats)], 1)
        expression = logits.index_select(1, self.unpermute)
        if not self.training:      # trained unbounded (see the module doc), read clipped to [0, 1]
            expression = expression.clamp(0.0, 1.0)
        return expression, rot, identity


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def export_onnx(model: MimicNet, path, opset: int = 17) -> None:
    """Write the network as ONNX (inputs landmarks (N, 478, 3), identity_hint (N, K), hint_on (N, 1))."""
    import warnings
    model = model.eval()
    k = model.k
    args = (torch.zeros(1, N_LANDMARKS, 3), torch.zeros(1, k), torch.zeros(1, 1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(model, args, str(path), dynamo=False, opset_version=opset,
                          input_names=["landmarks", "identity_hint", "hint_on"],
                          output_names=["expression", "rotation", "identity"],
                          dynamic_axes={n: {0: "n"} for n in ("landmarks", "identity_hint", "hint_on",
                                                              "expression", "rotation", "identity")})
