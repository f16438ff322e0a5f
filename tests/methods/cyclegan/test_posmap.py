"""Position maps (addon/methods/cyclegan/posmap.py) on synthetic meshes: exact sampling both ways,
seams, mirrored overlapping islands, slits narrower than a texel, meshes without UVs, the file format."""
from __future__ import annotations

import numpy as np
import pytest

from mimic.addon.errors import InputError
from mimic.addon.methods.cyclegan import posmap as P


def grid(nx: int, ny: int, uv_box=(0.1, 0.1, 0.9, 0.9), z=None):
    """A flat nx × ny vertex grid in the unit square (x, y; z = ``z(x, y)`` or 0), one UV island
    filling ``uv_box``, two triangles per cell, corners = one per triangle corner."""
    xs, ys = np.meshgrid(np.linspace(0, 1, nx), np.linspace(0, 1, ny))
    pos = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size) if z is None else z(xs.ravel(), ys.ravel())], 1)
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    tri_v = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    u0, v0, u1, v1 = uv_box
    uv = np.stack([u0 + (u1 - u0) * pos[:, 0], v0 + (v1 - v0) * pos[:, 1]], 1)
    return pos, tri_v, uv


def as_mesh(pos, tri_v, vertex_uv=None, corner_uv=None):
    corners = tri_v.reshape(-1)
    uv = corner_uv if corner_uv is not None else (None if vertex_uv is None else vertex_uv[corners])
    return P.MeshArrays(pos, corners, np.arange(len(corners)).reshape(-1, 3), uv)


def test_affine_field_comes_back_exactly_and_bilinear_weights_matter():
    """Barycentric sampling and bilinear lookup both reproduce an affine field exactly; a lookup
    with its weights swapped (fx <-> fy) would not."""
    pos, tri_v, uv = grid(13, 9)
    mesh = as_mesh(pos, tri_v, uv)
    layout = P.make_layout(mesh, 64)
    assert layout.kind == "uv", layout.notes                       # one island well inside [0, 1]
    pm = P.PositionMap(mesh, 64, layout=layout)
    A = np.array([[0.02, -0.05, 0.0], [0.04, 0.01, 0.0], [0.03, 0.06, 0.0]])
    pose = pos + pos @ A.T + np.array([0.01, -0.02, 0.03])
    worst, mean = pm.round_trip_error(pose)
    assert worst < 1e-6 and mean < 1e-6
    # the same lookups with the bilinear weights transposed: clearly wrong
    s = pm.size
    xy = P.uv_to_pixel(uv, s)
    x0, y0 = np.floor(xy[:, 0]).astype(int), np.floor(xy[:, 1]).astype(int)
    fx, fy = xy[:, 0] - x0, xy[:, 1] - y0
    m = pm.encode(pose)
    good = ((1 - fx) * (1 - fy))[:, None] * m[y0, x0] + (fx * (1 - fy))[:, None] * m[y0, x0 + 1] + \
        ((1 - fx) * fy)[:, None] * m[y0 + 1, x0] + (fx * fy)[:, None] * m[y0 + 1, x0 + 1]
    bad = ((1 - fy) * (1 - fx))[:, None] * m[y0, x0] + (fy * (1 - fx))[:, None] * m[y0, x0 + 1] + \
        ((1 - fy) * fx)[:, None] * m[y0 + 1, x0] + (fy * fx)[:, None] * m[y0 + 1, x0 + 1]
    truth = pm.normalise(pose)
    assert np.abs(good - truth).max() < 1e-6
    assert np.abs(bad - truth).max() > 1e-3


def test_neutral_map_is_zero_and_position_values_are_centred():
    pos, tri_v, uv = grid(9, 9, z=lambda x, y: 0.2 * np.sin(3 * x) * y)
    mesh = as_mesh(pos, tri_v, uv)
    pm = P.PositionMap(mesh, 64)
    assert pm.values == "displacement"
    assert np.abs(pm.encode(pos)).max() == 0.0
    assert pm.round_trip_error() == (0.0, 0.0)
    pp = P.PositionMap(mesh, 64, values="position")
    m = pp.encode(pos)
    assert np.abs(m[pp.mask]).max() <= 0.5 + 1e-6          # within half the diagonal of the centre
    worst, mean = pp.round_trip_error()
    assert worst < 0.01 and mean < 0.002


def cylinder(n_around=24, n_up=10, seam=True):
    """A cylinder (radius 0.5, height 1) whose UV wraps around once: the seam column's vertices
    have two UVs (u = 0 and u = 1)."""
    ang = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    h = np.linspace(0, 1, n_up)
    A, H = np.meshgrid(ang, h)
    pos = np.stack([0.5 * np.cos(A).ravel(), 0.5 * np.sin(A).ravel(), H.ravel()], 1)
    idx = np.arange(n_around * n_up).reshape(n_up, n_around)
    tris, cuv = [], []
    for j in range(n_up - 1):
        for i in range(n_around):
            i2 = (i + 1) % n_around
            u_a, u_b = i / n_around, (i + 1) / n_around         # the last column ends at u = 1: a seam
            v_a, v_b = j / (n_up - 1), (j + 1) / (n_up - 1)
            q = [(idx[j, i], u_a, v_a), (idx[j, i2], u_b, v_a), (idx[j + 1, i2], u_b, v_b), (idx[j + 1, i], u_a, v_b)]
            for t in ((0, 1, 2), (0, 2, 3)):
                tris.append([q[k][0] for k in t])
                cuv.extend([(0.05 + 0.9 * q[k][1], 0.05 + 0.9 * q[k][2]) for k in t])
    tri_v = np.array(tris)
    return pos, tri_v, np.array(cuv)


def test_seam_vertices_are_read_from_their_own_corners():
    pos, tri_v, cuv = cylinder()
    mesh = as_mesh(pos, tri_v, corner_uv=cuv)
    pm = P.PositionMap(mesh, 64)
    assert pm.seam_vertices == 10                               # the column at u = 0 and u = 1
    pose = pos.copy()
    pose[:, 2] += 0.05 * pos[:, 0]                              # a smooth tilt, also across the seam
    worst, mean = pm.round_trip_error(pose)
    assert worst < 0.005 and mean < 0.001


def mirrored_halves():
    """Two flat halves (x < 0 and x > 0) whose UVs are mirror images sharing one UV area, as in a
    stylised character's symmetric face."""
    pos_r, tri_r, uv_r = grid(9, 9, uv_box=(0.2, 0.2, 0.8, 0.8))
    pos_r = pos_r * np.array([0.5, 1, 1]) + np.array([0.02, 0, 0])
    pos_l = pos_r * np.array([-1, 1, 1])
    pos = np.concatenate([pos_r, pos_l])
    tri_v = np.concatenate([tri_r, tri_r[:, ::-1] + len(pos_r)])
    uv = np.concatenate([uv_r, uv_r])
    return pos, tri_v, uv, len(pos_r)


def test_overlapping_mirrored_islands_are_repacked_and_never_mixed():
    pos, tri_v, uv, half = mirrored_halves()
    mesh = as_mesh(pos, tri_v, uv)
    pose = pos.copy()
    pose[half:, 2] += 0.08                                      # only the left half moves
    layout = P.make_layout(mesh, 64)
    assert layout.kind == "uv-repacked" and layout.overlapping_pairs == 1, layout.notes
    pm = P.PositionMap(mesh, 64, layout=layout)
    worst, mean = pm.round_trip_error(pose)
    assert worst < 1e-6
    # the UV layer as it is: both halves on the same texels, each holding one half's value; a
    # vertex finds the other half's texels around it and must drop them (far fewer once re-packed)
    as_is = P.PositionMap(mesh, 64, layout=P.make_layout(mesh, 64, repack=False))
    assert as_is.masked_lookups > 10 * max(pm.masked_lookups, 1)


def slit():
    """Upper and lower lips: one grid cut along its middle row (the cut's two copies 0.2 texel
    apart in UV at 64 px), closed at both ends; and a pose in which the lower lip drops."""
    nx, ny = 25, 11
    pos, tri_v, uv = grid(nx, ny, uv_box=(0.1, 0.3, 0.9, 0.6))
    mid = ny // 2
    cut = [mid * nx + i for i in range(2, nx - 2)]              # the slit, closed at both ends
    extra = {v: len(pos) + k for k, v in enumerate(cut)}
    pos = np.concatenate([pos, pos[cut]])
    uv = np.concatenate([uv, uv[cut]])
    uv[cut, 1] += 0.1 / 64                                      # upper copy 0.1 texel up
    uv[list(extra.values()), 1] -= 0.1 / 64                     # lower copy 0.1 texel down
    tri_v = tri_v.copy()
    centroid_y = pos[tri_v, 1].mean(axis=1)
    low = centroid_y < pos[mid * nx, 1]
    for v, w in extra.items():                                  # lower triangles use the lower copies
        tri_v[low & (tri_v == v).any(axis=1)] = np.where(tri_v[low & (tri_v == v).any(axis=1)] == v, w,
                                                         tri_v[low & (tri_v == v).any(axis=1)])
    mesh = as_mesh(pos, tri_v, uv)
    pose = pos.copy()
    lower = np.zeros(len(pos), bool)
    lower[np.unique(tri_v[low])] = True
    lower[cut] = False
    drop = np.where(lower, np.clip((pos[mid * nx, 1] - pos[:, 1]) * 4 + 0.5, 0, 1), 0.0)
    pose[:, 2] -= 0.1 * drop                                    # the jaw opens below the slit
    return mesh, pose, cut, list(extra.values()), low


def test_a_slit_narrower_than_a_texel_does_not_leak():
    """A lookup mixing the two sides of the slit would be off by up to the lower lip's motion."""
    mesh, pose, cut, lower_cut, low = slit()
    pm = P.PositionMap(mesh, 64, layout=P.make_layout(mesh, 64, repack=False))
    err = pm.vertex_errors(pose)
    # no upper-lip lookup uses a texel that holds the lower lip
    rows = np.isin(pm._dec_rows, cut)
    assert not low[pm._texel_owner[pm._dec_cols[rows]]].any()
    assert err[cut[1:-1]].max() < 1e-6, err[cut]                # the upper lip stays where it is
    assert err[cut].max() < 0.01                                # (its ends join the moving lower lip)
    assert err[lower_cut].max() < 0.01


def test_a_lookup_beside_a_slit_is_extrapolated_linearly():
    """Beside the slit a lookup may read texels of one side only; its weights still reproduce an
    affine field exactly (renormalised bilinear weights would hold the value constant across the
    lost part of the texel: an error of the field's gradient times up to a texel)."""
    mesh, _, cut, lower_cut, _ = slit()
    pm = P.PositionMap(mesh, 64, layout=P.make_layout(mesh, 64, repack=False))
    pos = mesh.positions
    pose = pos + np.stack([0.0 * pos[:, 0], 0.02 * pos[:, 0], 0.1 * pos[:, 1]], axis=1)
    err = pm.vertex_errors(pose)
    assert pm.extrapolated_lookups >= len(cut) + len(lower_cut) - 4
    inner = cut[1:-1] + lower_cut[1:-1]
    assert err[inner].max() < 1e-6, err[inner].max()            # renormalised weights: ~2e-3
    assert err[cut + lower_cut].max() < 1e-3                    # the ends: the slit closes there



def test_the_border_grid_finds_every_crossing():
    """``_crosses`` tests a segment only against the border edges sharing a cell of its grid with
    it; on random segments around the slit it must agree with testing every border edge."""
    mesh, _, _, _, _ = slit()
    pm = P.PositionMap(mesh, 64, layout=P.make_layout(mesh, 64, repack=False))
    q1, q2, ev, ec, start, b_edge = pm._border
    assert len(start) == (66 * P.BORDER_GRID) ** 2 + 1       # a dense table: cell -> its run of edges
    rng = np.random.default_rng(3)
    lo, hi = np.r_[q1, q2].min(axis=0) - 1, np.r_[q1, q2].max(axis=0) + 1
    p1 = rng.uniform(lo, hi, (4000, 2))
    p2 = p1 + rng.normal(0, 1.5, (4000, 2))
    vert = rng.integers(0, len(mesh.positions), 4000)
    chart = np.zeros(4000, np.int64)
    got = pm._crosses(p1, p2, vert, chart)

    def side(a, b, c):
        return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])

    A, B, C, D = p1[:, None], p2[:, None], q1[None], q2[None]
    hit = (side(A, B, C) * side(A, B, D) < 0) & (side(C, D, A) * side(C, D, B) < 0)
    hit &= (ec[None] == chart[:, None]) & (ev[None, :, 0] != vert[:, None]) & (ev[None, :, 1] != vert[:, None])
    want = hit.any(axis=1)
    assert want.sum() > 100 and np.array_equal(got, want)


def test_the_codec_fitted_with_the_layout_is_reused():
    """The layout fit builds the codec of its final layout; ``PositionMap`` adopts it instead of
    building it again (same arrays, same result as a fresh build from that layout)."""
    pos, tri_v, uv = grid(21, 21, uv_box=(0.5, 0.5, 1.4, 1.4))     # beyond [0, 1]: re-packed, fitted
    mesh = as_mesh(pos, tri_v, uv)
    pose = pos.copy()
    pose[:, 2] += 0.05 * np.sin(9 * pos[:, 0])
    pm = P.PositionMap(mesh, 64, poses=pose[None])
    fitted = getattr(pm.layout, "_codec", None)
    assert fitted is not None and pm._dec_rows is fitted._dec_rows and pm._enc_w is fitted._enc_w
    fresh = P.PositionMap(mesh, 64, layout=P.Layout(64, pm.layout.tri_uv.copy(), pm.layout.chart, pm.layout.kind))
    assert np.array_equal(pm.decode(pm.encode(pose)), fresh.decode(fresh.encode(pose)))
    # another mesh (or no fit) builds its own
    other = P.PositionMap(as_mesh(pos, tri_v, uv), 64, layout=pm.layout)
    assert other._dec_rows is not fitted._dec_rows

def test_snapped_vertices_sit_on_texel_centres_and_come_back_exactly():
    """``_snap`` moves chosen vertices onto texel centres, dragging the chart smoothly (no fold),
    and leaves vertices already on a centre where they are; a moved vertex reads its own value."""
    pos, tri_v, uv = grid(41, 41, uv_box=(0.2, 0.2, 0.5, 0.5))   # ~0.5 texel between vertices at 64 px
    mesh = as_mesh(pos, tri_v, uv)
    layout = P.make_layout(mesh, 64)
    bad = np.array([20 * 41 + 20, 20 * 41 + 21, 10 * 41 + 7, 30 * 41 + 33])
    moved_uv, pinned, moved = P._snap(mesh, layout.tri_uv, layout.chart, 64, bad)
    assert moved >= 3                                           # two neighbours 0.5 texel apart: one may wait
    px = P.uv_to_pixel(moved_uv.reshape(-1, 2), 64)
    tcv = mesh.triangle_vertices.reshape(-1)
    on = pinned & np.isin(tcv, bad)
    assert on.sum() >= 3 * 4 and np.abs(px[pinned] - np.round(px[pinned])).max() < 1e-9
    before = P._tri_area_2d(layout.tri_uv)
    after = P._tri_area_2d(moved_uv)
    assert (np.sign(before) == np.sign(after)).all()            # nothing folded
    pose = pos.copy()
    pose[:, 2] += 0.05 * np.sin(40 * pos[:, 0]) * np.cos(37 * pos[:, 1])   # varies within a texel
    snapped = np.unique(tcv[pinned])
    pm = P.PositionMap(mesh, 64, layout=P.Layout(64, moved_uv, layout.chart, "uv"))
    assert pm.vertex_errors(pose)[snapped].max() < 1e-9
    plain = P.PositionMap(mesh, 64, layout=layout)
    assert plain.vertex_errors(pose)[snapped].max() > 1e-4
    # a second pass leaves the pinned vertices on their centres
    again, pinned2, _ = P._snap(mesh, moved_uv, layout.chart, 64, np.array([20 * 41 + 22]), pinned)
    assert np.abs(P.uv_to_pixel(again.reshape(-1, 2), 64)[pinned] - px[pinned]).max() < 1e-9


def sphere(n=16):
    """A UV sphere without a UV layer (as a mesh from a scan or an export without UVs)."""
    th = np.linspace(0.15, np.pi - 0.15, n)
    ph = np.linspace(0, 2 * np.pi, 2 * n, endpoint=False)
    T, F = np.meshgrid(th, ph, indexing="ij")
    pos = np.stack([np.sin(T) * np.cos(F), np.sin(T) * np.sin(F), np.cos(T)], -1).reshape(-1, 3) * 0.1
    idx = np.arange(pos.shape[0]).reshape(n, 2 * n)
    tris = []
    for i in range(n - 1):
        for j in range(2 * n):
            j2 = (j + 1) % (2 * n)
            tris += [[idx[i, j], idx[i + 1, j], idx[i + 1, j2]], [idx[i, j], idx[i + 1, j2], idx[i, j2]]]
    return pos, np.array(tris)


def test_a_mesh_without_uvs_gets_a_box_projection():
    pos, tri_v = sphere()
    mesh = as_mesh(pos, tri_v)
    pose = pos * (1 + 0.1 * pos[:, 2:3] / 0.1)                    # a smooth swelling towards +z
    pm = P.PositionMap(mesh, 128, poses=pose[None])
    assert pm.layout.kind == "box-projection" and pm.layout.charts >= 6
    worst, mean = pm.round_trip_error(pose)
    assert worst < 0.01 and mean < 0.002


def test_encode_decode_are_linear_and_the_file_round_trips(tmp_path):
    pos, tri_v, cuv = cylinder()
    mesh = as_mesh(pos, tri_v, corner_uv=cuv)
    pm = P.PositionMap(mesh, 64)
    rng = np.random.default_rng(0)
    a, b = pos + 0.01 * rng.normal(size=pos.shape), pos + 0.01 * rng.normal(size=pos.shape)
    ma, mb = pm.encode(a), pm.encode(b)
    assert ma.shape == (64, 64, 3) and ma.dtype == np.float32
    mix = pm.decode(0.3 * ma + 0.7 * mb) - pm.neutral
    assert np.allclose(mix, 0.3 * (pm.decode(ma) - pm.neutral) + 0.7 * (pm.decode(mb) - pm.neutral), atol=1e-9)
    path = tmp_path / "map.npz"
    np.savez_compressed(path, **pm.arrays(ma))
    again = P.PositionMap.from_arrays(np.load(path))
    assert np.abs(again.decode(np.load(path)["map"]) - pm.decode(ma)).max() < 1e-5
    with pytest.raises(InputError, match="shape"):
        pm.decode(np.zeros((32, 32, 3)))
    with pytest.raises(InputError, match="not a position-map file"):
        P.PositionMap.from_arrays({"size": 64})


def test_inputs_are_checked():
    for bad in (32, 300, 100.5, "x"):
        with pytest.raises(InputError, match="map size"):
            P.check_size(bad)
    pos, tri_v, uv = grid(4, 4)
    with pytest.raises(InputError, match="no faces"):
        P.MeshArrays(pos, [], np.zeros((0, 3), int))
    with pytest.raises(InputError, match="vertex the mesh does not have"):
        P.MeshArrays(pos, [0, 1, 99], [[0, 1, 2]])
    with pytest.raises(InputError, match="UVs for"):
        P.MeshArrays(pos, [0, 1, 2], [[0, 1, 2]], np.zeros((2, 2)))
    quad = P.MeshArrays.from_polygons(pos, [0, 1, 5, 4, 1, 2, 6], [0, 4], [4, 3])
    assert quad.triangles.tolist() == [[0, 1, 2], [0, 2, 3], [4, 5, 6]]
    with pytest.raises(InputError, match="values"):
        P.PositionMap(as_mesh(pos, tri_v, uv), 64, values="colour")


def test_the_layout_fit_tries_each_floor_and_keeps_the_best(monkeypatch):
    """Given poses and no floor, ``make_layout`` fits a layout with each floor of ``FLOORS`` (until
    one meets ``REFINE_TARGET``) and keeps the one whose worst vertex comes back best; an explicit
    floor is used alone."""
    pos, tri_v, uv = grid(21, 21, uv_box=(0.5, 0.5, 1.4, 1.4))     # beyond [0, 1]: re-packed, fitted
    mesh = as_mesh(pos, tri_v, uv)
    pose = pos.copy()
    pose[:, 2] += 0.05 * np.sin(9 * pos[:, 0])
    real = P._fit_layout
    fits = {f: real(mesh, 64, poses=pose[None], floor=f) for f in (0.1, 0.2, 0.3)}
    assert all(getattr(fits[f], "_worst", None) is not None for f in fits)
    worst = {0.1: 2 * P.REFINE_TARGET, 0.2: 1.5 * P.REFINE_TARGET, 0.3: 1.8 * P.REFINE_TARGET}
    tried = []

    def fake(mesh_, size, gutter, repack, poses, floor, refine):
        tried.append(floor)
        out = P.Layout(size, fits[floor].tri_uv, fits[floor].chart, fits[floor].kind, list(fits[floor].notes))
        out._worst = worst[floor]
        return out

    monkeypatch.setattr(P, "_fit_layout", fake)
    monkeypatch.setattr(P, "FLOORS", (0.1, 0.2, 0.3))
    best = P.make_layout(mesh, 64, poses=pose[None])
    assert tried == [0.1, 0.2, 0.3] and best._worst == worst[0.2]
    assert any("density floor 0.2" in n for n in best.notes)
    tried.clear()
    worst[0.2] = 0.5 * P.REFINE_TARGET                          # good enough: the last floor is not tried
    assert P.make_layout(mesh, 64, poses=pose[None])._worst == worst[0.2] and tried == [0.1, 0.2]
    tried.clear()
    P.make_layout(mesh, 64, poses=pose[None], floor=0.3)
    assert tried == [0.3]
    monkeypatch.setattr(P, "_fit_layout", real)
    # for real: the kept layout is no worse than the first floor's
    assert P.make_layout(mesh, 64, poses=pose[None])._worst <= fits[0.1]._worst + 1e-12
