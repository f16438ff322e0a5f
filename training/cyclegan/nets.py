"""The CycleGAN's networks (issue 10), scaled down from Zhu et al. 2017 to 64-128 px maps on a CPU.

- ``ResnetGenerator``: c7s1-k, two stride-2 down-samplings, ``blocks`` residual blocks, two
  transposed-conv up-samplings, c7s1-3 (reflection padding, instance norm), ``tanh`` output: as the
  paper's, with ``ngf`` (default 8) instead of 64 filters and 4 blocks instead of 6/9.
- ``MaskedGenerator``: G_A→B limited to the texels (and channels) the character's poses move.
- ``BasisGenerator``: G_A→B (the default) as a convolutional encoder of the crop that predicts one
  value per control of the character, each squashed into its slider range, decoded *linearly inside
  the network* to the position map: the blend of the controls' own maps. Its output is still the
  character's position map (what the issue asks of G_A→B), but every map it can produce is one the
  rig makes, so the shape-key projection reproduces it and it cannot fold a face: what is left of
  either comes from the position-map codec's round trip (decode of an encoded key blend).
- ``PatchDiscriminator``: the 70×70 PatchGAN's C64-C128-C256-C512 pattern at ``ndf`` (16) filters and
  three stride-2 layers, one real/fake score per patch (LSGAN targets 1 / 0).
- ``VertexCritic``: the 3D discriminator: an MLP on the displacements of a fixed set of vertices
  decoded from the map (the vertices that move most over the character's poses), so a map whose
  mesh no pose of the character could make is told apart even where the map itself looks plausible.
"""
from __future__ import annotations

import torch
from torch import nn


class ResnetBlock(nn.Module):
    def __init__(self, ch: int):
        super().__init__()
        self.body = nn.Sequential(
            nn.ReflectionPad2d(1), nn.Conv2d(ch, ch, 3), nn.InstanceNorm2d(ch), nn.ReLU(True),
            nn.ReflectionPad2d(1), nn.Conv2d(ch, ch, 3), nn.InstanceNorm2d(ch))

    def forward(self, x):
        return x + self.body(x)


class ResnetGenerator(nn.Module):
    def __init__(self, in_ch: int = 3, out_ch: int = 3, ngf: int = 8, blocks: int = 4):
        super().__init__()
        layers = [nn.ReflectionPad2d(3), nn.Conv2d(in_ch, ngf, 7), nn.InstanceNorm2d(ngf), nn.ReLU(True)]
        ch = ngf
        for _ in range(2):
            layers += [nn.Conv2d(ch, ch * 2, 3, stride=2, padding=1), nn.InstanceNorm2d(ch * 2), nn.ReLU(True)]
            ch *= 2
        layers += [ResnetBlock(ch) for _ in range(blocks)]
        for _ in range(2):
            layers += [nn.ConvTranspose2d(ch, ch // 2, 3, stride=2, padding=1, output_padding=1),
                       nn.InstanceNorm2d(ch // 2), nn.ReLU(True)]
            ch //= 2
        layers += [nn.ReflectionPad2d(3), nn.Conv2d(ch, out_ch, 7), nn.Tanh()]
        self.net = nn.Sequential(*layers)

    def forward(self, x):
        return self.net(x)


class MaskedGenerator(nn.Module):
    """G_A→B: a generator whose output is scaled per texel and channel by ``reach`` (1, 3, S, S) in
    [0, 1], the largest value any of the character's poses gives that texel: texels no pose moves (the
    back of the head, the static parts of every chart) stay exactly at the neutral, so the network
    spends nothing on them and the decoded mesh carries no noise there."""

    def __init__(self, generator: nn.Module, reach: torch.Tensor):
        super().__init__()
        self.generator = generator
        self.register_buffer("reach", reach.clone())

    def forward(self, x):
        return self.generator(x) * self.reach


class BasisGenerator(nn.Module):
    """G_A→B with a basis output layer: crop (N, 3, s, s) → encoder (four stride-2 convolutions, ``nf``
    to 4·``nf`` filters, instance norm, a 4×4 average pool and two linear layers) → one logit per
    control → value ``lo + (hi - lo) · sigmoid`` within the control's slider range → map
    ``offset + Σ value · basis`` (``basis`` (C, 3, S, S): each control's map per unit of its value in
    network units; ``offset`` the neutral's map, zero for displacement maps). ``coefficients`` gives
    the control values themselves."""

    def __init__(self, basis: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor, offset: torch.Tensor | None = None,
                 in_ch: int = 3, nf: int = 16, hidden: int = 128):
        super().__init__()
        self.register_buffer("basis", basis.clone().float())
        self.register_buffer("lo", lo.clone().float())
        self.register_buffer("span", (hi - lo).clone().float())
        self.register_buffer("offset", torch.zeros_like(basis[:1]) if offset is None else offset.clone().float())
        ch = [in_ch, nf, 2 * nf, 4 * nf, 4 * nf]
        layers = []
        for i in range(4):
            layers += [nn.Conv2d(ch[i], ch[i + 1], 4, stride=2, padding=1)]
            if i:
                layers += [nn.InstanceNorm2d(ch[i + 1])]
            layers += [nn.LeakyReLU(0.2, True)]
        layers += [nn.AdaptiveAvgPool2d(4), nn.Flatten(), nn.Linear(4 * nf * 16, hidden), nn.LeakyReLU(0.2, True),
                   nn.Linear(hidden, len(basis))]
        self.encoder = nn.Sequential(*layers)

    def coefficients(self, x):
        return self.lo + self.span * torch.sigmoid(self.encoder(x))

    def forward(self, x):
        # a MatMul on the flattened maps, not an einsum: exported, onnxruntime runs it 2.3 times as fast on
        # one thread (65 controls at 128 px: 0.96 against 2.19 ms, measured 2026-12-21)
        w = self.coefficients(x)
        return self.offset + (w @ self.basis.reshape(len(self.basis), -1)).reshape(-1, *self.basis.shape[1:])


class PatchDiscriminator(nn.Module):
    def __init__(self, in_ch: int = 3, ndf: int = 16, layers: int = 3):
        super().__init__()
        seq = [nn.Conv2d(in_ch, ndf, 4, stride=2, padding=1), nn.LeakyReLU(0.2, True)]
        ch = ndf
        for i in range(1, layers):
            seq += [nn.Conv2d(ch, ch * 2, 4, stride=2, padding=1), nn.InstanceNorm2d(ch * 2), nn.LeakyReLU(0.2, True)]
            ch *= 2
        seq += [nn.Conv2d(ch, ch * 2, 4, padding=1), nn.InstanceNorm2d(ch * 2), nn.LeakyReLU(0.2, True),
                nn.Conv2d(ch * 2, 1, 4, padding=1)]
        self.net = nn.Sequential(*seq)

    def forward(self, x):
        return self.net(x)


class VertexCritic(nn.Module):
    def __init__(self, vertices: int, hidden: int = 128):
        super().__init__()
        self.net = nn.Sequential(nn.Flatten(), nn.Linear(vertices * 3, hidden), nn.LeakyReLU(0.2, True),
                                 nn.Linear(hidden, hidden // 2), nn.LeakyReLU(0.2, True), nn.Linear(hidden // 2, 1))

    def forward(self, v):
        return self.net(v)


def init_weights(module: nn.Module, gain: float = 0.02) -> None:
    """The paper's initialisation: conv / linear weights ~ N(0, 0.02), biases 0."""
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d, nn.Linear)):
            nn.init.normal_(m.weight, 0.0, gain)
            if m.bias is not None:
                nn.init.zeros_(m.bias)


def lsgan(pred: torch.Tensor, real: bool) -> torch.Tensor:
    """Least-squares GAN loss against target 1 (real) or 0 (fake)."""
    return ((pred - (1.0 if real else 0.0)) ** 2).mean()


class ImagePool:
    """The paper's history of 50 generated samples: half the discriminator's fakes come from it."""

    def __init__(self, size: int = 50, seed: int = 0):
        self.size, self.items = size, []
        self.gen = torch.Generator().manual_seed(seed)

    def query(self, batch: torch.Tensor) -> torch.Tensor:
        out = []
        for x in batch.detach():
            if len(self.items) < self.size:
                self.items.append(x)
                out.append(x)
            elif torch.rand(1, generator=self.gen).item() < 0.5:
                i = int(torch.randint(len(self.items), (1,), generator=self.gen))
                out.append(self.items[i].clone())
                self.items[i] = x
            else:
                out.append(x)
        return torch.stack(out)
