"""The cyclegan method's mechanics without Blender or real media: the bounded least-squares projection
onto the controls, the aligned crop, and (with torch) the trainer's linear decoder rows and its
differentiable signals against the features module's own."""
from __future__ import annotations

import numpy as np
import pytest

from mimic.addon.methods.cyclegan import crops as C
from mimic.addon.methods.cyclegan import model as M
from mimic.addon.methods.cyclegan import posmap as P
from mimic.addon.methods.exprgen import features as F


def test_box_least_squares_is_exact_inside_the_box_and_optimal_at_its_walls():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(6, 40))                     # 6 controls, 40 coordinates
    gram = a @ a.T
    lo, hi = np.zeros(6), np.ones(6)
    w_true = rng.uniform(0.1, 0.9, size=(5, 6))
    d = w_true @ a
    w = M.box_least_squares(gram, d @ a.T, lo, hi)
    assert np.abs(w - w_true).max() < 1e-6           # inside the box: the plain least-squares answer
    # outside: negative weights and weights above 1 asked for -> clipped, and KKT holds
    w_far = np.array([[-0.5, 1.7, 0.3, 0.2, -1.0, 0.5]])
    w = M.box_least_squares(gram, (w_far @ a) @ a.T, lo, hi)[0]
    assert (w >= 0).all() and (w <= 1).all()
    grad = gram @ w - a @ (w_far @ a)[0]
    free = (w > 1e-9) & (w < 1 - 1e-9)
    assert np.abs(grad[free]).max(initial=0) < 1e-5
    assert (grad[w <= 1e-9] >= -1e-5).all() and (grad[w >= 1 - 1e-9] <= 1e-5).all()
    # better than any random feasible point
    for _ in range(200):
        z = rng.uniform(0, 1, 6)
        assert np.sum((z @ a - w_far @ a) ** 2) >= np.sum((w @ a - w_far @ a) ** 2) - 1e-9


def test_align_puts_the_eyes_level_at_fixed_places_whatever_the_roll_and_scale():
    lm = np.zeros((478, 3))
    right = np.array([300.0, 200.0])
    left = np.array([380.0, 160.0])                  # head rolled, eyes 89 px apart
    for i, p in ((C.EYE_OUTER_RIGHT, right - [10, -5]), (C.EYE_INNER_RIGHT, right + [10, -5]),
                 (C.EYE_OUTER_LEFT, left + [10, -5]), (C.EYE_INNER_LEFT, left - [10, -5])):
        lm[i, :2] = p
    m = C.align(lm, 64)[0]
    to = lambda p: m[:, :2] @ p + m[:, 2]            # noqa: E731
    r, l = to(right), to(left)
    assert abs(r[1] - l[1]) < 1e-9                   # level
    assert r[0] < l[0]                               # the subject's right eye on the crop's left: no mirror
    mid = 0.5 * (r + l)
    assert np.allclose(mid, [32, C.EYE_Y * 64])
    iod = np.linalg.norm(to(lm[C.EYE_OUTER_LEFT, :2]) - to(lm[C.EYE_OUTER_RIGHT, :2]))
    assert abs(iod - C.IOD_FRACTION * 64) < 1e-9
    assert np.isnan(C.align(np.full((1, 478, 3), np.nan), 64)).all()


def _grid_codec(size=64):
    nx = ny = 9
    xs, ys = np.meshgrid(np.linspace(0, 1, nx), np.linspace(0, 1, ny))
    pos = np.stack([xs.ravel(), np.zeros(xs.size), ys.ravel()], 1)
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    tri_v = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    uv = 0.1 + 0.8 * pos[:, [0, 2]]
    corners = tri_v.reshape(-1)
    mesh = P.MeshArrays(pos, corners, np.arange(len(corners)).reshape(-1, 3), uv[corners])
    return P.PositionMap(mesh, size)


def test_trainer_decoder_rows_reproduce_the_codec_decode():
    pytest.importorskip("torch", reason="torch (training only) is not installed")
    from training.cyclegan.train import decode_rows
    codec = _grid_codec()
    ids = np.array([0, 5, 40, 80])
    w = decode_rows(codec, ids)
    m = np.random.default_rng(1).normal(scale=0.01, size=(64, 64, 3))
    want = codec.decode(m)[ids]
    got = codec.neutral[ids] + codec.scale * np.einsum("vt,tc->vc", w.astype(np.float64), m.reshape(-1, 3))
    assert np.abs(got - want).max() < 1e-6


def test_trainer_signals_match_the_features_module():
    torch = pytest.importorskip("torch", reason="torch (training only) is not installed")
    from training.cyclegan.train import POINTS, signal_values
    rng = np.random.default_rng(2)
    base = np.zeros((len(F.LANDMARKS), 3))
    layout = {"eye_outer_left": (1, 0), "eye_outer_right": (-1, 0), "eye_inner_left": (0.4, 0),
              "eye_inner_right": (-0.4, 0), "eyelid_upper_left": (0.7, 0.1), "eyelid_lower_left": (0.7, -0.1),
              "eyelid_upper_right": (-0.7, 0.1), "eyelid_lower_right": (-0.7, -0.1), "nose_tip": (0, -0.8),
              "mouth_corner_left": (0.5, -1.4), "mouth_corner_right": (-0.5, -1.4), "lip_upper": (0, -1.3),
              "lip_lower": (0, -1.5)}
    for n, (x, y) in layout.items():
        base[F.L[n], :2] = (x, y)
    pts = base[None] + rng.normal(scale=0.03, size=(8, len(F.LANDMARKS), 3))
    want = F.geometric_features(pts)[:, C.SIGNAL_INDEX]
    got = signal_values(torch.from_numpy(pts[:, [F.L[n] for n in POINTS]]), list(POINTS)).numpy()
    assert np.abs(got - want).max() < 1e-5


def test_basis_generator_writes_only_blends_of_the_controls_maps_within_their_ranges():
    torch = pytest.importorskip("torch", reason="torch (training only) is not installed")
    from training.cyclegan import nets
    gen = torch.Generator().manual_seed(0)
    basis = torch.randn(3, 3, 16, 16, generator=gen)
    lo, hi = torch.tensor([0.0, 0.0, -1.0]), torch.tensor([1.0, 0.5, 1.0])
    offset = torch.randn(1, 3, 16, 16, generator=gen)
    g = nets.BasisGenerator(basis, lo, hi, offset, nf=4)
    x = torch.rand(6, 3, 64, 64, generator=gen) * 2 - 1
    with torch.no_grad():
        w = g.coefficients(x)
        y = g(x)
    assert y.shape == (6, 3, 16, 16)
    assert (w >= lo).all() and (w <= hi).all()
    want = offset + torch.einsum("nc,cxyz->nxyz", w, basis)
    assert torch.allclose(y, want, atol=1e-5)
    # a least-squares fit on the basis gives the coefficients back: the map is in the controls' span
    a = basis.reshape(3, -1).double()
    got = torch.linalg.lstsq(a.T, (y - offset).reshape(6, -1).double().T).solution.T
    assert torch.allclose(got, w.double(), atol=1e-4)
