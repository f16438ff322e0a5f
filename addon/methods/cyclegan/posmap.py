"""UV position maps (issue 10): a character's mesh as an S×S RGB image, and back (bpy-free).

A **position map** stores at every texel the xyz of the surface point that the texel's centre maps
to in UV space. Here the values are in a normalised head frame fixed by the neutral mesh: the
bounding box's centre is the origin and its diagonal is 1. By default (``values="displacement"``)
a texel holds the displacement from the neutral (``(p - neutral) / diagonal``), so the neutral
map is all zeros and every pose of every character is at the same scale for the network;
``values="position"`` holds ``(p - centre) / diagonal`` instead.

Both directions are exact samplings of the piecewise-linear surface:

- **texel ← surface**: every UV triangle is rasterized (vectorised over triangles and texels);
  a texel whose centre lies in a triangle gets the barycentric mix of its three corners' values.
  Texels up to ``MARGIN`` texels outside a chart get the *extrapolated* barycentric value of
  the nearest triangle (its plane continued; a sliver, whose continued plane would blow up, gives
  its nearest point instead), so a bilinear lookup at a border vertex reads the linear continuation
  of the border triangle instead of empty texels; the rest of the map is
  filled with the nearest covered texel's value (no empty texels anywhere: a network sees no
  cliff at the island borders).
- **vertex ← map**: each vertex is a bilinear lookup at its own corner's map UV. A vertex on a seam
  has one UV per chart it touches; it is read in each and the lookups are averaged, weighted by each
  chart's texel density there (texels per unit of surface area). A lookup never mixes in texels of
  another sheet of surface: a texel counts only if its triangle is in the vertex's chart and the
  straight UV segment from the vertex to that triangle (to a point just inside it next to the texel
  centre) crosses no border edge of the chart (the two lips or eyelids, cut apart in UV but less
  than a texel apart, stay apart). A lookup that loses more than ``EXTRAPOLATE_ABOVE`` of its
  bilinear weight so (beside a slit or a chart's edge) is not renormalised, which would hold the
  value constant across the lost part of the texel, but spread over the reachable texels of the
  4×4 block around it with weights that still reproduce any affine field exactly (linear
  extrapolation from its own side). A vertex no triangle uses follows its nearest vertex.

Both directions are fixed sparse linear maps (3 weights per texel, 4 per lookup, up to 16 beside a border),
precomputed once per character: ``encode`` is one gather, ``decode`` one scatter-add. Building them
is dominated by the border-crossing tests (a human head: ~180 000 lookup segments, 14 000 border
edges); each segment is tested only against the border edges of its chart that share a cell with it
in a grid of ``BORDER_GRID`` cells per texel side (a dense cell → edges table), which finds every
crossing. The layout fit (below) builds the codec of every trial layout; the one of the layout it
returns is kept on it and adopted by ``PositionMap`` instead of being built again.

**Layout** (``make_layout``): the mesh's UV layer is used as it is only when, at the map size, its
islands lie in [0, 1]², do not overlap and are ``GUTTER`` texels apart. Otherwise (the usual case:
mirrored halves sharing one UV area, UDIM tiles beyond [0, 1], islands a fraction of a texel apart
at 128 px) the islands are **cut and re-packed**: an island is cut into charts where the texel
density it needs changes by an octave (its UV stretch — surface area per UV area — times, given
poses, how fast the displacement varies there), and where it folds over itself (triangles facing
the other way). Every chart keeps its shape, is scaled to its need, rotated to its tightest
rectangle and packed (a shelf packer gives a first scale; a raster packer of the charts' own
footprints, largest first, then a larger one by bisection), ``GUTTER`` texels apart and at least
``MIN_CHART_PX`` long. Given poses, the charts whose vertices come back worst then get more texels
(up to ``REFINE_STEPS`` re-packings, the best kept), and the vertices still worse than
``SNAP_ABOVE`` are moved onto texel centres (read back exactly), each move dragging the chart
around it along with a smooth falloff that cannot fold a triangle, in up to ``SNAP_ROUNDS`` rounds
(a round is kept only if the worst vertex improves; moves that made their neighbours worse are not
tried again). That whole fit is made with each density floor of ``FLOORS`` (the density of the
parts that barely move, relative to the most moving ones) until one meets ``REFINE_TARGET``, and
the layout whose worst vertex comes back best is kept. A mesh with no UV layer gets a **box projection**: its triangles are grouped by the axis their normal points
along most (±X, ±Y, ±Z), each edge-connected group (after welding vertices at one position) is a
chart projected along that axis (one-to-one locally, as every normal in it has a positive component
along the axis), packed the same way.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ...errors import InputError

MIN_SIZE, MAX_SIZE = 64, 256
DEFAULT_SIZE = 128
MARGIN = 2.0          # texels outside an island that hold the extrapolated values of its border triangles
MAX_EXTRAPOLATION = 3.0   # a border triangle is continued only while no barycentric exceeds this in size
MIN_CHART = 24        # triangles: a smaller piece of an island joins its neighbour
MIN_CHART_PX = 3.0    # texels: the shortest a chart's longest side may be
REFINE_STEPS = 3      # re-packings that give the worst charts more texels
REFINE_TARGET = 0.007 # of the bounding-box diagonal: charts worse than this over the poses get more texels
SNAP_ABOVE = 0.004    # of the diagonal: vertices worse than this over the poses move onto a texel centre
SNAP_ROUNDS = 3       # rounds of such moves (each kept only if the worst vertex improves)
SNAP_REACH = 3.0      # texels: how far a move drags the chart around the vertex (a smooth falloff)
EXTRAPOLATE_ABOVE = 0.05  # bilinear weight a lookup may lose to a border before it is extrapolated linearly
FLOOR = 0.1           # a chart's density never below this × the most moving one's (an explicit floor)
FLOORS = (0.1, 0.2)   # floors the layout fit tries in turn (the best layout kept)
GUTTER = 2.0          # texels between re-packed charts (a lookup never reads another chart's texels anyway)
VALUES = ("displacement", "position")
EQ_FLOOR = 0.05
BORDER_GRID = 4       # cells per texel side of the grid that finds the border edges near a lookup
_CHUNK = 3_000_000
_CODEC_ARRAYS = ("raster", "_texel_owner", "_enc_vid", "_enc_w", "mask", "_border", "masked_lookups",
                 "extrapolated_lookups", "loose", "_dec_rows", "_dec_cols", "_dec_vals", "seam_vertices")    # rasterizer candidates per batch (memory bound: ~100 bytes each)


# ----------------------------------------------------------------------------------------------
# mesh arrays

@dataclass
class MeshArrays:
    """A triangulated mesh as arrays: what the position map needs, without bpy.

    ``positions`` (V, 3) vertex positions (the neutral shape); ``corner_vertex`` (C,) the vertex of
    each corner (Blender: ``loops.vertex_index``); ``triangles`` (T, 3) the corners of each triangle
    (``loop_triangles.loops``); ``corner_uv`` (C, 2) the UV of each corner (the UV layer's data) or
    None when the mesh has no UV layer."""
    positions: np.ndarray
    corner_vertex: np.ndarray
    triangles: np.ndarray
    corner_uv: np.ndarray | None = None

    def __post_init__(self):
        self.positions = np.asarray(self.positions, np.float64).reshape(-1, 3)
        self.corner_vertex = np.asarray(self.corner_vertex, np.int64).reshape(-1)
        self.triangles = np.asarray(self.triangles, np.int64).reshape(-1, 3)
        if self.corner_uv is not None:
            self.corner_uv = np.asarray(self.corner_uv, np.float64).reshape(-1, 2)
        self.validate()

    @classmethod
    def from_polygons(cls, positions, corner_vertex, loop_start, loop_total, corner_uv=None) -> "MeshArrays":
        """From polygons (Blender: ``polygons.loop_start`` / ``loop_total``), fan-triangulated."""
        start = np.asarray(loop_start, np.int64).reshape(-1)
        total = np.asarray(loop_total, np.int64).reshape(-1)
        if len(start) != len(total):
            raise InputError("loop_start and loop_total differ in length")
        if (total < 3).any():
            raise InputError("a polygon has fewer than 3 corners")
        fans = total - 2
        poly = np.repeat(np.arange(len(start)), fans)
        k = np.arange(fans.sum()) - np.repeat(np.cumsum(fans) - fans, fans)
        tris = np.stack([start[poly], start[poly] + k + 1, start[poly] + k + 2], axis=1)
        return cls(positions, corner_vertex, tris, corner_uv)

    def validate(self) -> None:
        v, c = len(self.positions), len(self.corner_vertex)
        if v == 0 or len(self.triangles) == 0:
            raise InputError("the mesh has no faces: a position map needs a surface")
        if not np.isfinite(self.positions).all():
            raise InputError("the mesh has non-finite vertex positions")
        if self.corner_vertex.min() < 0 or self.corner_vertex.max() >= v:
            raise InputError("a corner names a vertex the mesh does not have")
        if self.triangles.min() < 0 or self.triangles.max() >= c:
            raise InputError("a triangle names a corner the mesh does not have")
        if self.corner_uv is not None:
            if len(self.corner_uv) != c:
                raise InputError(f"{len(self.corner_uv)} UVs for {c} corners")
            if not np.isfinite(self.corner_uv).all():
                raise InputError("the UV layer has non-finite coordinates")

    @property
    def triangle_vertices(self) -> np.ndarray:
        return self.corner_vertex[self.triangles]


# ----------------------------------------------------------------------------------------------
# small helpers

def check_size(size) -> int:
    """The map size as an int in [MIN_SIZE, MAX_SIZE]; InputError otherwise."""
    try:
        s = int(size)
    except (TypeError, ValueError):
        raise InputError(f"the map size must be a whole number of pixels, got {size!r}") from None
    if s != size or not MIN_SIZE <= s <= MAX_SIZE:
        raise InputError(f"the map size must be {MIN_SIZE}-{MAX_SIZE} pixels, got {size}")
    return s


def components(count: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(count,) connected-component labels 0..K-1 of the graph with edges a[i]-b[i] (vectorised
    union by minimum label with pointer jumping)."""
    parent = np.arange(count)
    a = np.asarray(a, np.int64)
    b = np.asarray(b, np.int64)
    while len(a):
        pa, pb = parent[a], parent[b]
        diff = pa != pb
        if not diff.any():
            break
        np.minimum.at(parent, np.maximum(pa, pb)[diff], np.minimum(pa, pb)[diff])
        while True:
            nxt = parent[parent]
            if np.array_equal(nxt, parent):
                break
            parent = nxt
    return np.unique(parent, return_inverse=True)[1].reshape(-1)


def _tri_area_2d(p: np.ndarray) -> np.ndarray:
    """Signed areas of (T, 3, 2) triangles."""
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def _tri_area_3d(p: np.ndarray) -> np.ndarray:
    return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)


def uv_to_pixel(uv: np.ndarray, size: int) -> np.ndarray:
    """UV (v up) → pixel coordinates (x right, y down) where texel (row i, column j) has its centre
    at (j, i): the map is an image, row 0 at the top (v = 1)."""
    uv = np.asarray(uv, np.float64)
    return np.stack([uv[..., 0] * size - 0.5, (1.0 - uv[..., 1]) * size - 0.5], axis=-1)


def uv_vertices(corner_vertex: np.ndarray, corner_uv: np.ndarray) -> np.ndarray:
    """(C,) id of each corner's (vertex, UV) pair: corners of one vertex with the same UV share it."""
    q = np.round(np.asarray(corner_uv, np.float64) * (1 << 22)).astype(np.int64)
    key = np.stack([np.asarray(corner_vertex, np.int64), q[:, 0], q[:, 1]], axis=1)
    return np.unique(key, axis=0, return_inverse=True)[1].reshape(-1)


def uv_islands(mesh: MeshArrays, corner_uv: np.ndarray | None = None) -> np.ndarray:
    """(T,) island of each triangle: triangles joined through corners sharing a vertex and its UV."""
    uv = mesh.corner_uv if corner_uv is None else corner_uv
    uvv = uv_vertices(mesh.corner_vertex, uv)
    t = uvv[mesh.triangles]
    labels = components(int(uvv.max()) + 1, np.r_[t[:, 0], t[:, 1]], np.r_[t[:, 1], t[:, 2]])
    return labels[t[:, 0]]


def _member(sorted_keys: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """Whether each of ``queries`` is in the sorted array ``sorted_keys``."""
    if len(sorted_keys) == 0:
        return np.zeros(np.shape(queries), bool)
    pos = np.clip(np.searchsorted(sorted_keys, queries), 0, len(sorted_keys) - 1)
    return sorted_keys[pos] == queries


def _edge_pairs(corner_ids: np.ndarray):
    """(a, b) pairs of triangles sharing an edge, an edge being two equal corner ids ((T, 3) array)."""
    t = np.asarray(corner_ids, np.int64)
    e = np.concatenate([np.sort(t[:, [0, 1]], axis=1), np.sort(t[:, [1, 2]], axis=1), np.sort(t[:, [2, 0]], axis=1)])
    tri = np.tile(np.arange(len(t)), 3)
    key = e[:, 0] * (int(t.max()) + 1) + e[:, 1]
    o = np.argsort(key, kind="stable")
    same = key[o][1:] == key[o][:-1]
    return tri[o][:-1][same], tri[o][1:][same]


# ----------------------------------------------------------------------------------------------
# rasterizer

def _candidates(px: np.ndarray, size: int, margin: float, tri_ids: np.ndarray):
    """Texels within ``margin`` texels of each triangle of ``px`` ((T, 3, 2) pixel coordinates):
    yields (triangle index into px, flat texel, inside distance in texels (> 0 inside, the largest
    violated edge distance < 0 outside), barycentrics (N, 3)), in batches of bounded memory."""
    lo = np.clip(np.floor(px.min(axis=1) - margin).astype(np.int64), 0, size - 1)
    hi = np.clip(np.ceil(px.max(axis=1) + margin).astype(np.int64), 0, size - 1)
    nx = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0)
    ny = np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    count = nx * ny
    p0 = px[:, 0]
    e1, e2 = px[:, 1] - p0, px[:, 2] - p0
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    # altitude of each corner over the opposite edge (texels): barycentric * altitude = edge distance
    lens = np.stack([np.linalg.norm(px[:, 2] - px[:, 1], axis=1), np.linalg.norm(px[:, 0] - px[:, 2], axis=1),
                     np.linalg.norm(px[:, 1] - px[:, 0], axis=1)], axis=1)
    alt = np.abs(det)[:, None] / np.maximum(lens, 1e-30)
    order = tri_ids[count[tri_ids] > 0]
    if len(order) == 0:
        return
    cum = np.cumsum(count[order])
    start = 0
    while start < len(order):
        base = cum[start - 1] if start else 0
        stop = max(int(np.searchsorted(cum, base + _CHUNK, side="right")), start + 1)
        sel = order[start:stop]
        c = count[sel]
        t = np.repeat(sel, c)
        k = np.arange(int(c.sum())) - np.repeat(np.cumsum(c) - c, c)
        x = lo[t, 0] + k % nx[t]
        y = lo[t, 1] + k // nx[t]
        dx = x - p0[t, 0]
        dy = y - p0[t, 1]
        d = det[t]
        b1 = (dx * e2[t, 1] - dy * e2[t, 0]) / d
        b2 = (e1[t, 0] * dy - e1[t, 1] * dx) / d
        bary = np.stack([1.0 - b1 - b2, b1, b2], axis=1)
        inside = (bary * alt[t]).min(axis=1)
        keep = inside >= -margin
        yield t[keep], (y * size + x)[keep], inside[keep], bary[keep]
        start = stop


@dataclass
class Raster:
    """The result of rasterizing a layout: per texel (flattened row-major, S*S) the triangle whose
    value it holds (-1: none), its barycentrics, and how far inside that triangle the texel centre
    is (texels; < 0 in the extrapolated margin)."""
    size: int
    owner: np.ndarray
    bary: np.ndarray
    inside: np.ndarray

    @property
    def covered(self) -> np.ndarray:
        return self.inside >= 0


def rasterize(tri_uv: np.ndarray, size: int, margin: float = MARGIN) -> Raster:
    """Rasterize (T, 3, 2) UV triangles at ``size``: each texel takes the triangle its centre is
    deepest inside (or, within ``margin`` texels outside every triangle, the nearest one, its plane
    continued while no barycentric exceeds ``MAX_EXTRAPOLATION``, else its nearest point)."""
    n = size * size
    best = np.full(n, -np.inf)
    owner = np.full(n, -1, np.int64)
    bary = np.zeros((n, 3))
    px = uv_to_pixel(tri_uv, size)
    ids = np.flatnonzero(np.abs(_tri_area_2d(px)) > 1e-9)      # a zero-area triangle covers nothing
    for t, texel, inside, b in _candidates(px, size, margin, ids):
        wild = (inside < 0) & (np.abs(b).max(axis=1) > MAX_EXTRAPOLATION)
        if wild.any():                 # a sliver's plane continued a texel away multiplies its values
            c = np.clip(b[wild], 0.0, None)
            b[wild] = c / np.maximum(c.sum(axis=1, keepdims=True), 1e-30)
            inside = np.where(wild, inside - 2 * margin - 1, inside)
        o = np.lexsort((-inside, texel))
        texel, first = np.unique(texel[o], return_index=True)
        pick = o[first]
        better = inside[pick] > best[texel]
        texel, pick = texel[better], pick[better]
        best[texel] = inside[pick]
        owner[texel] = t[pick]
        bary[texel] = b[pick]
    return Raster(size, owner, bary, best)


def island_conflicts(tri_uv: np.ndarray, island: np.ndarray, size: int, distance: float):
    """Pairs of islands that come within ``distance`` texels of each other (or overlap) at ``size``:
    (set of (a, b) pairs, number of texels concerned). ``distance`` 0: only overlapping islands."""
    px = uv_to_pixel(tri_uv, size)
    ids = np.flatnonzero(np.abs(_tri_area_2d(px)) > 1e-9)
    reach = distance / 2.0
    parts = []
    for t, texel, inside, _ in _candidates(px, size, reach, ids):
        ok = inside > 0.05 if distance <= 0 else inside >= -reach
        parts.append(np.unique(np.stack([texel[ok], island[t[ok]]], axis=1), axis=0))
    if not parts:
        return set(), 0
    tx = np.unique(np.concatenate(parts), axis=0)
    first = np.r_[True, tx[1:, 0] != tx[:-1, 0]]
    group = np.cumsum(first) - 1
    counts = np.bincount(group)
    rows = tx[counts[group] > 1]
    found = set()
    if len(rows):
        start = np.flatnonzero(np.r_[True, rows[1:, 0] != rows[:-1, 0]])
        for a, b in zip(start, np.r_[start[1:], len(rows)]):
            isl = rows[a:b, 1]
            found.update((int(isl[i]), int(isl[j])) for i in range(len(isl)) for j in range(i + 1, len(isl)))
    return found, int((counts > 1).sum())


# ----------------------------------------------------------------------------------------------
# layout: which UV every triangle corner has in the map

@dataclass
class Layout:
    """Map UVs of every triangle corner (``tri_uv``, (T, 3, 2) in [0, 1]²: a layout may cut a
    polygon that the mesh's UV layer keeps whole), the chart of every triangle (``chart``: the
    pieces the map holds apart), how it was made (``kind``: ``uv`` the mesh's own UVs,
    ``uv-repacked`` its islands split and re-packed, ``box-projection`` made for a mesh without
    UVs) and notes for the report."""
    size: int
    tri_uv: np.ndarray
    chart: np.ndarray
    kind: str
    notes: list[str] = field(default_factory=list)
    islands: int = 0
    overlapping_pairs: int = 0

    @property
    def charts(self) -> int:
        return int(self.chart.max()) + 1 if len(self.chart) else 0


def motion(mesh: MeshArrays, poses) -> np.ndarray:
    """(T,) how fast each triangle's displacement varies along the surface over ``poses`` ((P, V, 3)
    positions): the largest Frobenius norm of the displacement's surface gradient (dimensionless).
    Where it is large a texel spans much change, so the map needs more texels there."""
    tv = mesh.triangle_vertices
    p = mesh.positions[tv]
    e = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]], axis=2)            # (T, 3, 2)
    gram = np.einsum("tki,tkj->tij", e, e)
    det = gram[:, 0, 0] * gram[:, 1, 1] - gram[:, 0, 1] ** 2
    ok = det > 1e-12 * np.maximum(gram[:, 0, 0] * gram[:, 1, 1], 1e-300)
    inv = np.zeros_like(gram)
    inv[ok, 0, 0] = gram[ok, 1, 1] / det[ok]
    inv[ok, 1, 1] = gram[ok, 0, 0] / det[ok]
    inv[ok, 0, 1] = inv[ok, 1, 0] = -gram[ok, 0, 1] / det[ok]
    out = np.zeros(len(tv))
    for pose in np.asarray(poses, np.float64).reshape(-1, *mesh.positions.shape):
        d = (pose - mesh.positions)[tv]
        dd = np.stack([d[:, 1] - d[:, 0], d[:, 2] - d[:, 0]], axis=2)
        ddt = np.einsum("tki,tkj->tij", dd, dd)
        out = np.maximum(out, np.sqrt(np.maximum(np.einsum("tij,tji->t", inv, ddt), 0.0)))
    return out


def _weighted_quantile(values: np.ndarray, weights: np.ndarray, group: np.ndarray, k: int, q: float) -> np.ndarray:
    """(k,) the ``q`` quantile of ``values`` per ``group`` (weighted)."""
    out = np.zeros(k)
    order = np.lexsort((values, group))
    g, v, w = group[order], values[order], weights[order]
    bounds = np.searchsorted(g, np.arange(k + 1))
    for i in range(k):
        a, b = bounds[i], bounds[i + 1]
        if b <= a:
            continue
        c = np.cumsum(w[a:b])
        out[i] = v[a:b][min(int(np.searchsorted(c, q * c[-1])), b - a - 1)] if c[-1] > 0 else v[a:b].max()
    return out


def split_charts(mesh: MeshArrays, tri_uv: np.ndarray, island: np.ndarray, need: np.ndarray,
                 min_triangles: int = MIN_CHART) -> np.ndarray:
    """(T,) charts: each island cut where the texel density it needs (``need``, per triangle: surface
    length per UV unit times the motion weight) changes by a factor of 2 or more (one octave a
    chart, grown by a ring of triangles so thin bands stay whole); a chart of under ``min_triangles``
    triangles joins its neighbour of highest need. Triangles facing the other way than most of their
    island (a fold: they overlap it in UV) are cut out into charts of their own."""
    k = int(island.max()) + 1
    area3 = _tri_area_3d(mesh.positions[mesh.triangle_vertices])
    ref = _weighted_quantile(need, area3, island, k, 0.5)
    rel = need / np.maximum(ref[island], 1e-30)
    level = np.clip(np.round(np.log2(np.maximum(rel, 1e-6))), -3, 4).astype(np.int64)
    uvv = uv_vertices(mesh.triangle_vertices.reshape(-1), tri_uv.reshape(-1, 2)).reshape(-1, 3)
    # grow high-need regions by one ring (max over each corner's triangles)
    at = np.full(int(uvv.max()) + 1, -99, np.int64)
    np.maximum.at(at, uvv.reshape(-1), np.repeat(level, 3))
    level = at[uvv].max(axis=1)
    # folds: triangles facing the other way than most of their island's area overlap it in UV; they
    # form charts of their own (packed apart, the fold opens)
    signed = _tri_area_2d(tri_uv)
    facing = np.bincount(island, signed, k)
    flip = (np.sign(signed) != np.sign(facing[island])) & (np.abs(signed) > 0)
    key = level * 2 + flip
    a, b = _edge_pairs(uvv)
    for _ in range(4):
        same = key[a] == key[b]
        chart = components(len(key), a[same], b[same])
        size = np.bincount(chart)
        small = size[chart] < min_triangles
        if not small.any():
            break
        # a small chart takes the highest level among its neighbours facing its way
        cross = (chart[a] != chart[b]) & (flip[a] == flip[b])
        best = np.full(len(size), -99, np.int64)
        np.maximum.at(best, chart[a[cross]], level[b[cross]])
        np.maximum.at(best, chart[b[cross]], level[a[cross]])
        lift = small & (best[chart] > -99) & (best[chart] != level)
        if not lift.any():
            break
        level = np.where(lift, best[chart], level)
        key = level * 2 + flip
    same = key[a] == key[b]
    return components(len(key), a[same], b[same])


def _plane_uv(points: np.ndarray) -> np.ndarray:
    """2D coordinates of 3D points on their best-fit plane (for a chart whose UVs are degenerate)."""
    c = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(c, full_matrices=False)
    return c @ vt[:2].T


def _min_area_rotation(points: np.ndarray) -> np.ndarray:
    """``points`` (n, 2) rotated so their tightest bounding rectangle is axis-aligned and wider than tall."""
    import cv2
    if len(points) >= 3:
        (_, _), (_, _), angle = cv2.minAreaRect(points.astype(np.float32))
        a = -math.radians(angle)
        rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        points = points @ rot.T
    ext = points.max(axis=0) - points.min(axis=0)
    if ext[1] > ext[0]:
        points = points[:, ::-1] * np.array([1.0, -1.0])
    return points - points.min(axis=0)


def _shelf(boxes: np.ndarray, order: np.ndarray, side: float):
    """Shelf-pack (w, h) ``boxes`` in ``order`` into a ``side`` square: (K, 2) top-left corners, or
    None when they do not fit."""
    out = np.zeros((len(boxes), 2))
    x = y = shelf = 0.0
    for k in order:
        w, h = boxes[k]
        if w > side or h > side:
            return None
        if x + w > side:
            y += shelf
            x, shelf = 0.0, 0.0
        if y + h > side:
            return None
        out[k] = (x, y)
        x += w
        shelf = max(shelf, h)
    return out


def _footprint(tris: np.ndarray, pad: int) -> np.ndarray:
    """uint8 mask of (n, 3, 2) pixel-space triangles (origin at 0), every texel they touch, grown by ``pad``."""
    import cv2
    ext = tris.reshape(-1, 2).max(axis=0) if len(tris) else np.zeros(2)
    w, h = int(math.ceil(ext[0])) + 1 + 2 * pad, int(math.ceil(ext[1])) + 1 + 2 * pad
    mask = np.zeros((h, w), np.uint8)
    pts = np.round((tris + pad) * 16).astype(np.int32)               # 4 bits of sub-pixel precision
    cv2.fillPoly(mask, list(pts), 1, lineType=cv2.LINE_8, shift=4)
    cv2.polylines(mask, list(pts), True, 1, lineType=cv2.LINE_8, shift=4)   # thin triangles too
    if pad > 0:
        mask = cv2.dilate(mask, np.ones((2 * pad + 1, 2 * pad + 1), np.uint8))
    return mask


def _raster_pack(shapes: list[np.ndarray], scale: np.ndarray, size: int, pad: int):
    """Top-left-first placement of every chart's footprint (grown by ``pad``) on a size×size grid
    at ``scale``, largest first, no two footprints overlapping: (K, 2) offsets or None."""
    import cv2
    occ = np.zeros((size, size), np.float32)
    masks = [_footprint(sh.reshape(-1, 3, 2) * sc, pad) for sh, sc in zip(shapes, scale)]
    offsets = np.zeros((len(shapes), 2))
    for k in sorted(range(len(shapes)), key=lambda i: -int(masks[i].sum())):
        m = masks[k]
        h, w = m.shape
        if h > size or w > size:
            return None
        res = cv2.matchTemplate(occ, m.astype(np.float32), cv2.TM_CCORR)
        free = np.flatnonzero(res.reshape(-1) < 0.5)
        if len(free) == 0:
            return None
        y, x = divmod(int(free[0]), res.shape[1])
        occ[y:y + h, x:x + w] = np.maximum(occ[y:y + h, x:x + w], m)
        offsets[k] = (x + pad, y + pad)
    return offsets


def pack_charts(points: list[np.ndarray], size: int, gutter: float = GUTTER) -> list[np.ndarray]:
    """Place charts (each (3n, 2) triangle-corner points in one common unit) in the size×size map
    with ``gutter`` texels between them, at the largest common scale that fits: their map UVs.
    A shelf packer of bounding boxes gives a first scale; a raster packer of the charts' own
    footprints (top-left first, largest first) then finds a larger one by bisection."""
    shapes = [_min_area_rotation(p) for p in points]
    ext = np.array([sh.max(axis=0) if len(sh) else (0.0, 0.0) for sh in shapes])
    order = np.argsort(-ext[:, 1], kind="stable")
    side = float(size)

    longest = np.maximum(ext.max(axis=1), 1e-12)
    shortest = MIN_CHART_PX

    def own(scale):            # every chart at least ``shortest`` texels long, however small
        return np.maximum(scale, shortest / longest)

    def fits(scale):
        return _shelf(ext * own(scale)[:, None] + gutter, order, side)

    lo, hi = 0.0, side / max(float(ext.max()), 1e-12)
    while fits(lo) is None and shortest > 0:       # many charts: a smaller minimum, then none
        shortest = max(shortest - 1.0, 0.0)
    if fits(lo) is None:
        raise InputError(f"{len(points)} UV charts do not fit a {size} px map with {gutter:g} px between them: "
                         f"use a larger map size")
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if fits(mid) is not None:
            lo = mid
        else:
            hi = mid
    shelf = fits(lo)
    offsets = shelf + gutter / 2.0
    pad = int(math.ceil(gutter / 2.0))
    best, best_off = lo, None
    a, b = lo, min(hi * 4.0, lo * 4.0)
    for _ in range(9):                                   # bisection on the raster packer
        mid = 0.5 * (a + b)
        off = _raster_pack(shapes, own(mid), size, pad)
        if off is not None:
            a, best, best_off = mid, mid, off
        else:
            b = mid
    if best_off is not None:
        offsets = best_off
    out = []
    for sh, sc, off in zip(shapes, own(best), offsets):
        xy = sh * sc + off                               # map pixels, y down, edges at 0 and size
        out.append(np.stack([xy[:, 0] / size, 1.0 - xy[:, 1] / size], axis=1))
    return out


def _repack(mesh: MeshArrays, tri_uv: np.ndarray, chart: np.ndarray, size: int, gutter: float,
            weight: np.ndarray):
    """(T, 3, 2) map UVs: every chart of ``tri_uv`` scaled to one surface density times its
    ``weight`` and packed; and how many charts had collapsed UVs (laid out on their own plane)."""
    area3 = _tri_area_3d(mesh.positions[mesh.triangle_vertices])
    area_uv = np.abs(_tri_area_2d(tri_uv))
    k = int(chart.max()) + 1
    a3 = np.bincount(chart, area3, k)
    auv = np.bincount(chart, area_uv, k)
    order = np.argsort(chart, kind="stable")
    bounds = np.searchsorted(chart[order], np.arange(k + 1))
    flat = tri_uv.reshape(-1, 2)
    points, degenerate = [], 0
    for i in range(k):
        tris = order[bounds[i]:bounds[i + 1]]
        corners = (tris[:, None] * 3 + np.arange(3)).reshape(-1)
        if auv[i] <= 1e-12 * max(a3[i], 1e-30) or auv[i] <= 1e-16:
            degenerate += 1
            p = _plane_uv(mesh.positions[mesh.triangle_vertices.reshape(-1)[corners]])
        else:
            p = flat[corners] * math.sqrt(a3[i] / auv[i])
        points.append(p * weight[i])
    placed = pack_charts(points, size, gutter)
    out = np.array(flat, np.float64)
    for i in range(k):
        tris = order[bounds[i]:bounds[i + 1]]
        out[(tris[:, None] * 3 + np.arange(3)).reshape(-1)] = placed[i]
    return out.reshape(-1, 3, 2), degenerate


def box_projection(mesh: MeshArrays):
    """((T, 3, 2) corner UVs in surface units, chart per triangle) for a mesh without UVs: triangles
    grouped by the axis their normal points along most, each edge-connected group one chart
    projected along that axis. Vertices at one position are welded first (flat-shaded exports split them)."""
    pos = mesh.positions
    diag = float(np.linalg.norm(pos.max(axis=0) - pos.min(axis=0))) or 1.0
    q = np.round(pos / (diag * 1e-6)).astype(np.int64)
    weld = np.unique(q, axis=0, return_inverse=True)[1].reshape(-1)
    tv = mesh.triangle_vertices
    p = pos[tv]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    axis = np.argmax(np.abs(normal), axis=1)
    positive = normal[np.arange(len(normal)), axis] >= 0
    group = axis * 2 + positive
    a, b = _edge_pairs(weld[tv])
    join = group[a] == group[b]
    chart = components(len(tv), a[join], b[join])
    cu = np.array([1, 2, 0])[axis]
    cv = np.array([2, 0, 1])[axis]
    rows = np.arange(len(tv))[:, None]
    u = p[rows, np.arange(3)[None, :], cu[:, None]]
    v = p[rows, np.arange(3)[None, :], cv[:, None]]
    uv = np.stack([np.where(positive[:, None], u, -u), v], axis=2)     # not mirrored seen from outside
    return uv, chart


def _snap(mesh: MeshArrays, tri_uv: np.ndarray, chart: np.ndarray, size: int, bad: np.ndarray,
          pinned: np.ndarray | None = None):
    """Move the map UV of the vertices ``bad`` (worst first) onto a texel centre: a lookup at a
    texel centre reads that texel alone, and the texel holds the vertex's own value (its centre is
    the vertex), so the vertex comes back exactly. Each move drags the chart around it along with
    a smooth falloff, ``o·φ(r/R)`` with ``φ(t) = (1 - t²)²`` (o ≤ 0.71 texel, R ≥ 2|o|: a warp
    whose Jacobian stays positive, so no triangle folds however small the triangles are), and R
    shorter than the distance to every vertex already on a texel centre (``pinned``, per corner),
    which therefore stay. Returns (tri_uv, corners now pinned, vertices moved)."""
    tcv = mesh.triangle_vertices.reshape(-1)
    px = uv_to_pixel(tri_uv.reshape(-1, 2), size)
    cc = np.repeat(chart, 3)
    pinned = np.zeros(len(tcv), bool) if pinned is None else pinned.copy()
    uvv = uv_vertices(tcv, tri_uv.reshape(-1, 2))
    order = np.argsort(tcv, kind="stable")
    bounds = np.searchsorted(tcv[order], np.arange(len(mesh.positions) + 1))
    by_chart = np.argsort(cc, kind="stable")
    c_bounds = np.searchsorted(cc[by_chart], np.arange(int(chart.max()) + 2))
    taken = set((np.round(px[pinned]).astype(np.int64) @ np.array([1, size])).tolist())
    tri_px = px.reshape(-1, 3, 2)
    moved = 0
    for v in bad:
        mine = order[bounds[v]:bounds[v + 1]]
        for pair in np.unique(uvv[mine]):
            corners = mine[uvv[mine] == pair]
            if pinned[corners].any():
                continue
            here = px[corners[0]].copy()
            c = cc[corners[0]]
            cand = np.floor(here) + np.array([[0, 0], [1, 0], [0, 1], [1, 1]])
            cand = cand[np.argsort(((cand - here) ** 2).sum(axis=1))]
            pool = by_chart[c_bounds[c]:c_bounds[c + 1]]
            dist = np.sqrt(((px[pool] - here) ** 2).sum(axis=1))
            pins = pool[pinned[pool]]
            room = min(SNAP_REACH, 0.95 * float(np.sqrt(((px[pins] - here) ** 2).sum(axis=1)).min())) if len(pins) \
                else SNAP_REACH
            for target in cand:
                key = int(target[0] + target[1] * size)
                o = target - here
                reach = max(2.0 * float(np.hypot(*o)), 1.0)
                if key in taken or reach > room or not (0 <= target[0] < size and 0 <= target[1] < size):
                    continue
                near = pool[dist < room]
                t = np.clip(dist[dist < room] / room, 0.0, 1.0)
                shift = o[None, :] * ((1.0 - t * t) ** 2)[:, None]
                tris = np.unique(near // 3)
                before = _tri_area_2d(tri_px[tris])
                trial = px[near] + shift
                keep = px[near].copy()
                px[near] = trial
                px[corners] = target
                after = _tri_area_2d(tri_px[tris])
                if (np.sign(after) != np.sign(before)).any():
                    px[near] = keep                    # cannot happen for a smooth warp; kept as a guard
                    continue
                pinned[corners] = True
                taken.add(key)
                moved += 1
                break
    out = np.stack([(px[:, 0] + 0.5) / size, 1.0 - (px[:, 1] + 0.5) / size], axis=1).reshape(-1, 3, 2)
    return out, pinned, moved


def make_layout(mesh: MeshArrays, size: int = DEFAULT_SIZE, gutter: float | None = None, repack: bool | None = None,
                poses=None, floor: float | None = None, refine: int | None = None) -> Layout:
    """The map layout of ``mesh`` at ``size`` (see the module docstring and ``_fit_layout``). Given
    poses and no ``floor``, a layout is fitted with each floor of ``FLOORS`` in turn (until one
    brings every vertex back within ``REFINE_TARGET``) and the one whose worst vertex comes back
    best is kept: the floor trades the texels of the parts that barely move against the others,
    and which trade serves a character best depends on where its worst vertices are."""
    if floor is not None or poses is None or len(poses) == 0 or (refine is not None and refine <= 0):
        return _fit_layout(mesh, size, gutter, repack, poses, floor, refine)
    best = None
    for f in FLOORS:
        out = _fit_layout(mesh, size, gutter, repack, poses, f, refine)
        worst = getattr(out, "_worst", None)
        if worst is None:                 # the UV layer used as it is: no floor to choose
            return out
        if best is None or worst < best._worst:
            best, chosen = out, f
        if worst <= REFINE_TARGET:
            break
    if chosen != FLOORS[0]:
        best.notes.append(f"density floor {chosen:g} × the most moving part's (of {', '.join(f'{x:g}' for x in FLOORS)}: "
                          f"its worst vertex came back best)")
    return best


def _fit_layout(mesh: MeshArrays, size: int = DEFAULT_SIZE, gutter: float | None = None, repack: bool | None = None,
                poses=None, floor: float | None = None, refine: int | None = None) -> Layout:
    """The map layout of ``mesh`` at ``size`` (see the module docstring). ``repack``: None decides
    (re-pack only when the UV layer cannot be used as it is), True / False forces it. ``poses``
    ((P, V, 3) posed positions, e.g. each shape key at full strength): charts get texels in
    proportion to how much their displacement varies (``motion``), never below ``floor`` × the
    most moving chart's density; then up to ``refine`` times the charts whose vertices come back
    worse than ``REFINE_TARGET`` over the poses get more texels and all are re-packed (the best
    packing is kept)."""
    size = check_size(size)
    gutter = GUTTER if gutter is None else gutter
    floor = FLOOR if floor is None else floor
    refine = REFINE_STEPS if refine is None else refine
    if poses is not None and len(poses) == 0:
        poses = None
    notes = []
    if mesh.corner_uv is None:
        uv, island = box_projection(mesh)
        kind = "box-projection"
        notes.append(f"no UV layer: box projection into {int(island.max()) + 1} charts")
        overlaps = set()
    else:
        island = uv_islands(mesh)
        uv = mesh.corner_uv[mesh.triangles]
        kind = "uv-repacked"
        outside = bool((uv < 0).any() or (uv > 1).any())
        overlaps, close = set(), set()
        if outside:
            tiles = np.unique(np.floor(uv.reshape(-1, 2)).astype(np.int64), axis=0)
            notes.append(f"UVs outside [0, 1] ({len(tiles)} UDIM tiles)")
        else:
            overlaps, texels = island_conflicts(uv, island, size, 0.0)
            if overlaps:
                notes.append(f"{len(overlaps)} pairs of overlapping islands ({texels} texels at {size} px, "
                             f"e.g. mirrored halves)")
            close, _ = island_conflicts(uv, island, size, gutter)
            close -= overlaps
            if close:
                notes.append(f"{len(close)} pairs of islands closer than {gutter:g} texels at {size} px")
        if not (repack if repack is not None else (outside or overlaps or close)):
            return Layout(size, np.array(uv, np.float64), island, "uv",
                          notes or ["UV layer used as it is"], int(island.max()) + 1, len(overlaps))
    k = int(island.max()) + 1
    area3 = _tri_area_3d(mesh.positions[mesh.triangle_vertices])
    area_uv = np.abs(_tri_area_2d(uv))
    stretch = np.sqrt(area3 / np.maximum(area_uv, 1e-30 * np.maximum(area3, 1e-30)))
    isl_stretch = np.sqrt(np.bincount(island, area3, k) / np.maximum(np.bincount(island, area_uv, k), 1e-30))
    stretch = np.minimum(stretch, 16 * isl_stretch[island])     # collapsed UV triangles: capped
    move = motion(mesh, poses) if poses is not None else None
    if move is not None and move.max() > 0:
        top = float(_weighted_quantile(move, area3, np.zeros(len(move), np.int64), 1, 0.98)[0]) or float(move.max())
        mweight = np.maximum(move / top, floor)
    else:
        mweight = np.ones(len(area3))
    # a projection's charts are uniform already; a UV layer's islands are cut where their need changes
    chart = island if kind == "box-projection" else split_charts(mesh, uv, island, stretch * mweight)
    c = int(chart.max()) + 1
    cweight = _weighted_quantile(mweight, area3, chart, c, 0.98)
    cweight = cweight / max(cweight.max(), 1e-30)
    packed, degenerate = _repack(mesh, uv, chart, size, gutter, cweight)
    refined = snapped = 0
    fitted = None
    if poses is not None and refine > 0:
        # charts whose vertices come back worst get more texels; the best of a few packings is kept
        poses = np.asarray(poses, np.float64).reshape(-1, *mesh.positions.shape)
        tv = mesh.triangle_vertices
        best = None
        for step in range(refine + 1):
            trial = Layout(size, packed, chart, kind)
            codec = PositionMap(mesh, size, layout=trial)
            err = np.zeros(len(mesh.positions))
            for pose in poses:
                err = np.maximum(err, codec.vertex_errors(pose))
            worst = float(err.max())
            if best is None or worst < best[0]:
                best = (worst, packed, step, err, codec)
            if worst <= REFINE_TARGET or step == refine:
                break
            per_chart = np.zeros(c)
            np.maximum.at(per_chart, np.repeat(chart, 3), err[tv].reshape(-1))
            cweight = cweight * np.clip(per_chart / REFINE_TARGET, 1.0, 2.0) ** 0.75
            cweight = cweight / cweight.max()
            packed, _ = _repack(mesh, uv, chart, size, gutter, cweight)
        packed, refined, fitted = best[1], best[2], best[4]
        # the vertices still worst move onto texel centres (read exactly), a few rounds, the best kept
        worst, err, pinned = best[0], best[3], None
        spare = np.ones(len(mesh.positions), bool)         # not (yet) found to harm its neighbours
        tcv = tv.reshape(-1)
        for _ in range(SNAP_ROUNDS):
            bad = np.flatnonzero((err > SNAP_ABOVE) & spare)
            if len(bad) == 0:
                break
            trial, trial_pins, moved = _snap(mesh, packed, chart, size, bad[np.argsort(-err[bad])], pinned)
            if not moved:
                break
            codec = PositionMap(mesh, size, layout=Layout(size, trial, chart, kind))
            trial_err = np.zeros(len(mesh.positions))
            for pose in poses:
                trial_err = np.maximum(trial_err, codec.vertex_errors(pose))
            if trial_err.max() < worst:
                packed, pinned, err, worst = trial, trial_pins, trial_err, float(trial_err.max())
                fitted = codec
                snapped += moved
                continue
            # some neighbours came back worse: the moves near them are not made again
            hurt = (trial_err > err) & (trial_err > 0.8 * worst)
            new_pins = trial_pins & ~(pinned if pinned is not None else False)
            where = uv_to_pixel(trial.reshape(-1, 2), size)
            hp = where[hurt[tcv]]
            if len(hp) == 0:
                break
            pv = np.flatnonzero(new_pins)
            d = ((where[pv, None, :] - hp[None, :, :]) ** 2).sum(-1).min(axis=1)
            spare[tcv[pv[d < SNAP_REACH ** 2]]] = False
    if kind == "box-projection":
        notes.append(f"charts scaled by their motion over the poses, packed {gutter:g} px apart" if move is not None
                     else f"charts packed {gutter:g} px apart")
    else:
        notes.append(f"{k} islands cut into {c} charts where the texel density they need changes "
                     f"(UV stretch{', motion over the poses' if move is not None else ''}), re-packed {gutter:g} px apart")
    if refined:
        notes.append(f"the charts that came back worst were given more texels ({refined} re-packing"
                     f"{'s' if refined > 1 else ''})")
    if snapped:
        notes.append(f"{snapped} vertices that came back worst moved onto texel centres (read exactly)")
    if degenerate:
        notes.append(f"{degenerate} charts with collapsed UVs laid out on their own plane")
    out = Layout(size, packed, chart, kind, notes, k, len(overlaps))
    out._codec = fitted          # the codec of this very layout, built while fitting: reused by PositionMap
    if fitted is not None:
        out._worst = worst       # its worst vertex over the poses (fraction of the diagonal)
    return out


# ----------------------------------------------------------------------------------------------
# the codec

class PositionMap:
    """The position-map codec of one mesh at one size: ``encode(positions) -> (S, S, 3)`` and
    ``decode(map) -> positions``, both fixed sparse linear maps built here. ``poses`` ((P, V, 3),
    optional): shapes the layout should serve best (each shape key at full strength)."""

    def __init__(self, mesh: MeshArrays, size: int = DEFAULT_SIZE, values: str = "displacement",
                 layout: Layout | None = None, gutter: float | None = None, poses=None, floor: float | None = None):
        if values not in VALUES:
            raise InputError(f"position-map values must be one of {', '.join(VALUES)}, got '{values}'")
        self.mesh = mesh
        self.size = check_size(size)
        self.values = values
        self.layout = layout if layout is not None else make_layout(mesh, self.size, gutter, poses=poses, floor=floor)
        if self.layout.size != self.size:
            raise InputError(f"the layout is for {self.layout.size} px, the map {self.size} px")
        if self.layout.tri_uv.shape != (len(mesh.triangles), 3, 2):
            raise InputError("the layout does not match the mesh's triangles")
        self.neutral = mesh.positions.copy()
        lo, hi = self.neutral.min(axis=0), self.neutral.max(axis=0)
        self.centre = 0.5 * (lo + hi)
        self.scale = float(np.linalg.norm(hi - lo))
        if self.scale <= 0:
            raise InputError("the mesh has no extent (every vertex at one point)")
        self.notes = list(self.layout.notes)
        fitted = getattr(self.layout, "_codec", None)
        if fitted is not None and fitted.mesh is mesh and fitted.layout.tri_uv is self.layout.tri_uv:
            for name in _CODEC_ARRAYS:           # built while the layout was fitted: the same arrays
                setattr(self, name, getattr(fitted, name))
        else:
            self._build_encoder()
            self._build_decoder()
        if len(self.loose):
            self.notes.append(f"{len(self.loose)} loose vertices (in no triangle) follow their nearest mesh vertex")

    # texel <- surface ------------------------------------------------------------------------
    def _build_encoder(self) -> None:
        import cv2
        s = self.size
        raster = rasterize(self.layout.tri_uv, s, MARGIN)
        self.raster = raster
        filled = raster.owner >= 0
        if not filled.any():
            raise InputError("no texel of the map is covered: the UV triangles are all degenerate")
        tv = self.mesh.triangle_vertices
        vid = np.zeros((s * s, 3), np.int64)
        wgt = np.zeros((s * s, 3))
        vid[filled] = tv[raster.owner[filled]]
        wgt[filled] = raster.bary[filled]
        nearest = np.arange(s * s)
        if not filled.all():             # the rest: the nearest filled texel's value
            src = np.where(filled.reshape(s, s), 0, 255).astype(np.uint8)
            _, labels = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
            labels = labels.reshape(-1)
            lut = np.zeros(int(labels.max()) + 1, np.int64)
            lut[labels[filled]] = np.flatnonzero(filled)
            nearest = lut[labels]
            vid[~filled] = vid[nearest[~filled]]
            wgt[~filled] = wgt[nearest[~filled]]
        self._texel_owner = raster.owner[nearest]
        self._enc_vid = vid
        self._enc_w = wgt
        self.mask = raster.covered.reshape(s, s)           # texels whose centre is inside a triangle

    # vertex <- map ---------------------------------------------------------------------------
    def _build_decoder(self) -> None:
        s = self.size
        mesh = self.mesh
        n = len(mesh.positions)
        tcv = mesh.triangle_vertices.reshape(-1)                   # vertex of each triangle corner
        flat_uv = self.layout.tri_uv.reshape(-1, 2)
        uvv = uv_vertices(tcv, flat_uv)                            # (vertex, map UV) pair of each corner
        n_uvv = int(uvv.max()) + 1
        # texel density of each pair: map area / surface area of its triangles
        a_px = np.abs(_tri_area_2d(uv_to_pixel(self.layout.tri_uv, s)))
        a3 = _tri_area_3d(mesh.positions[mesh.triangle_vertices]) / self.scale ** 2
        dens_px = np.bincount(uvv, np.repeat(a_px, 3), n_uvv)
        dens_3d = np.bincount(uvv, np.repeat(a3, 3), n_uvv)
        first = np.full(n_uvv, -1, np.int64)
        first[uvv[::-1]] = np.arange(len(uvv))[::-1]               # a corner of each pair
        ids = np.flatnonzero(dens_px > 0)
        vert = tcv[first[ids]]
        weight = dens_px[ids] / np.maximum(dens_3d[ids], 1e-30)
        weight = weight / np.bincount(vert, weight, n)[vert]
        xy = uv_to_pixel(flat_uv[first[ids]], s)
        # a texel counts only if it holds a value of the vertex's own sheet of surface (not across a slit)
        chart = self.layout.chart[first[ids] // 3]
        self._border_index(uvv)
        tex, w, self.masked_lookups, self.extrapolated_lookups = self._lookup_weights(vert, xy, chart)
        k = tex.shape[1]
        rows = np.repeat(vert, k)
        cols = tex.reshape(-1)
        vals = (weight[:, None] * w).reshape(-1)
        keep = vals != 0
        rows, cols, vals = rows[keep], cols[keep], vals[keep]
        # a vertex no triangle uses follows the nearest vertex on the map
        on_map = np.zeros(n, bool)
        on_map[vert] = True
        self.loose = np.flatnonzero(~on_map)
        if len(self.loose):
            anchors = np.flatnonzero(on_map)
            near = np.empty(len(self.loose), np.int64)
            for i in range(0, len(self.loose), 256):
                d = ((self.neutral[self.loose[i:i + 256], None] - self.neutral[None, anchors]) ** 2).sum(-1)
                near[i:i + 256] = anchors[d.argmin(axis=1)]
            o = np.argsort(rows, kind="stable")
            rows, cols, vals = rows[o], cols[o], vals[o]
            lo = np.searchsorted(rows, near)
            cnt = np.searchsorted(rows, near, side="right") - lo
            idx = np.repeat(lo, cnt) + (np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt))
            rows = np.r_[rows, np.repeat(self.loose, cnt)]
            cols = np.r_[cols, cols[idx]]
            vals = np.r_[vals, vals[idx]]
        self._dec_rows, self._dec_cols, self._dec_vals = rows, cols, vals
        self.seam_vertices = int((np.bincount(vert, minlength=n) > 1).sum())

    def _lookup_weights(self, vert: np.ndarray, xy: np.ndarray, chart: np.ndarray):
        """Texels (L, 16) and weights (L, 16) of every lookup (vertex ``vert`` at map pixel ``xy`` in
        ``chart``), and how many lookups lost texels / were extrapolated.

        A lookup is bilinear over the 4 texels around it when all 4 hold values of its own sheet of
        surface (``_reachable``). Otherwise (a border it may not read across: a slit, a chart's
        edge where the margin belongs to another part) renormalising the remaining bilinear weights
        would hold the value constant across up to a texel, a first-order error where the surface
        moves fast; instead the weights are spread over the reachable texels of the 4×4 block
        around it so that they still reproduce any affine field exactly (the least-squares weights
        closest to a tent of radius 2 under the three constraints Σw = 1, Σw·(texel - xy) = 0),
        falling back to the renormalised weights where the reachable texels are nearly collinear."""
        s = self.size
        base = np.floor(xy).astype(np.int64)
        off = np.array([(dx, dy) for dy in range(-1, 3) for dx in range(-1, 3)])      # 4x4 block
        cx = base[:, None, 0] + off[None, :, 0]
        cy = base[:, None, 1] + off[None, :, 1]
        in_map = (cx >= 0) & (cx < s) & (cy >= 0) & (cy < s)
        tex = np.clip(cy, 0, s - 1) * s + np.clip(cx, 0, s - 1)                        # (L, 16)
        d = np.stack([cx - xy[:, None, 0], cy - xy[:, None, 1]], axis=2)              # texel - lookup
        tent = np.clip(1.0 - np.abs(d), 0.0, None).prod(axis=2)                       # bilinear weights
        w = np.zeros(tex.shape)
        need = tent > 1e-12
        valid = np.zeros(tex.shape, bool)
        pick = need & in_map
        valid[pick] = self._reachable(np.nonzero(pick)[0], vert, xy, chart, tex, pick)
        lost = need & ~valid
        masked = int(lost.sum())
        partial = (tent * lost).sum(axis=1) > EXTRAPOLATE_ABOVE       # a little lost: renormalised
        w[~partial] = np.where(valid, tent, 0.0)[~partial]
        w[~partial] /= np.maximum(w[~partial].sum(axis=1, keepdims=True), 1e-30)
        extrapolated = 0
        if partial.any():
            rows = np.flatnonzero(partial)
            prior = np.clip(2.0 - np.abs(d[rows]), 0.0, None).prod(axis=2)             # a tent of radius 2
            check = np.zeros(tex.shape, bool)
            check[rows] = ~need[rows] & (prior > 0) & in_map[rows]
            valid[check] = self._reachable(np.nonzero(check)[0], vert, xy, chart, tex, check)
            g = prior * valid[rows]
            a = np.concatenate([np.ones((len(rows), 16, 1)), d[rows]], axis=2)             # (R, 16, 3)
            m = np.einsum("rki,rk,rkj->rij", a, g, a)
            tot = np.maximum(m[:, 0, 0], 1e-30)
            mean = m[:, 0, 1:] / tot[:, None]
            cov = m[:, 1:, 1:] / tot[:, None, None] - mean[:, :, None] * mean[:, None, :]
            spread = np.linalg.eigvalsh(cov)[:, 0]                  # narrowest spread of the reachable texels
            good = (m[:, 0, 0] > 1e-9) & (spread > 0.05)
            sol = np.zeros((len(rows), 16))
            if good.any():
                lam = np.linalg.solve(m[good], np.broadcast_to(np.array([1.0, 0.0, 0.0]), (int(good.sum()), 3))[..., None])
                sol[good] = g[good] * np.einsum("rkj,rj->rk", a[good], lam[..., 0])
            wild = np.abs(sol).max(axis=1) > 3.0                    # far extrapolation: not trusted
            good &= ~wild
            extrapolated = int(good.sum())
            fall = np.where(valid[rows] & need[rows], tent[rows], 0.0)
            none = fall.sum(axis=1) <= 1e-12
            fall[none] = (g / 4.0)[none]                            # the nearest reachable texels of the block
            none = fall.sum(axis=1) <= 1e-12
            fall[none] = tent[rows][none]                           # nothing reachable: plain bilinear
            fall = fall / fall.sum(axis=1, keepdims=True)
            w[rows] = np.where(good[:, None], sol, fall)
        return tex, w, masked, extrapolated

    def _border_index(self, uvv: np.ndarray) -> None:
        """The border edges of every chart (edges of one triangle only, per (vertex, map UV) pair)
        in map pixels, listed per cell of a grid ``BORDER_GRID`` cells to a texel side that their
        bounding boxes overlap (a dense table: cell → its run of edges), for ``_crosses``."""
        s = self.size
        tv = self.mesh.triangle_vertices
        t_uvv = uvv.reshape(-1, 3)
        e_uvv = np.concatenate([t_uvv[:, [0, 1]], t_uvv[:, [1, 2]], t_uvv[:, [2, 0]]])
        e_key = np.sort(e_uvv, axis=1)
        key = e_key[:, 0] * (int(uvv.max()) + 1) + e_key[:, 1]
        _, first, count = np.unique(key, return_index=True, return_counts=True)
        border = first[count == 1]                                  # edge rows used by one triangle
        nt = len(tv)
        tri = border % nt
        c0 = border // nt                                           # 0: corners 0-1, 1: 1-2, 2: 2-0
        c1 = (c0 + 1) % 3
        px = uv_to_pixel(self.layout.tri_uv, s)
        q1, q2 = px[tri, c0], px[tri, c1]
        ev = np.stack([tv[tri, c0], tv[tri, c1]], axis=1)
        ec = self.layout.chart[tri]
        cell, e_id = self._cells(q1, q2)
        o = np.argsort(cell, kind="stable")
        start = np.searchsorted(cell[o], np.arange(((s + 2) * BORDER_GRID) ** 2 + 1))
        self._border = (q1, q2, ev, ec, start, e_id[o])

    def _cells(self, p1: np.ndarray, p2: np.ndarray):
        """(cell, segment) pairs: the cells (``BORDER_GRID`` per texel side, of a grid one texel
        wider than the map on every side) that each segment's bounding box overlaps."""
        s, g = self.size, BORDER_GRID
        lo = np.clip(np.floor(np.minimum(p1, p2) * g).astype(np.int64), -g, (s + 1) * g - 1)
        hi = np.clip(np.floor(np.maximum(p1, p2) * g).astype(np.int64), -g, (s + 1) * g - 1)
        nx, ny = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
        cnt = nx * ny
        seg = np.repeat(np.arange(len(p1)), cnt)
        k = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        cell = (lo[seg, 1] + g + k // nx[seg]) * ((s + 2) * g) + (lo[seg, 0] + g + k % nx[seg])
        return cell, seg

    def _crosses(self, p1: np.ndarray, p2: np.ndarray, vert: np.ndarray, chart: np.ndarray) -> np.ndarray:
        """(N,) whether each segment p1 → p2 (map pixels) crosses a border edge of its ``chart``
        that does not end at its ``vert``. Only the border edges that share a grid cell with the
        segment (bounding boxes overlapping one cell: a crossing point lies in a cell both boxes
        overlap, so none is missed) and belong to its chart are tested."""
        q1, q2, ev, ec, start, b_edge = self._border
        out = np.zeros(len(p1), bool)
        if len(b_edge) == 0 or len(p1) == 0:
            return out
        cell, seg = self._cells(p1, p2)
        a = start[cell]
        m = start[cell + 1] - a
        look = np.repeat(seg, m)
        edge = b_edge[np.repeat(a, m) + (np.arange(int(m.sum())) - np.repeat(np.cumsum(m) - m, m))]
        keep = (ec[edge] == chart[look]) & (ev[edge, 0] != vert[look]) & (ev[edge, 1] != vert[look])
        look, edge = look[keep], edge[keep]

        ax, ay = p1[look, 0], p1[look, 1]
        dx, dy = p2[look, 0] - ax, p2[look, 1] - ay
        bx, by = q1[edge, 0], q1[edge, 1]
        ex, ey = q2[edge, 0] - bx, q2[edge, 1] - by
        # the segment's line separates the edge's ends, and the edge's line the segment's ends
        o1 = dx * (by - ay) - dy * (bx - ax)
        o2 = dx * (by + ey - ay) - dy * (bx + ex - ax)
        o3 = ex * (ay - by) - ey * (ax - bx)
        o4 = ex * (ay + dy - by) - ey * (ax + dx - bx)
        hit = (o1 * o2 < 0) & (o3 * o4 < 0)
        out[look[hit]] = True
        return out

    def _reachable(self, rows: np.ndarray, vert: np.ndarray, xy: np.ndarray, chart: np.ndarray,
                   tex: np.ndarray, pick: np.ndarray) -> np.ndarray:
        """Whether each picked texel (``tex[pick]``, of lookups ``rows``) holds a value of its
        lookup's own sheet of surface.

        The texel's triangle must be in the lookup's chart, and the straight UV segment from the
        vertex to a point just inside that triangle, next to the texel centre (the texel's own
        barycentrics clipped to 0.02 or more: the texel of a margin, or one whose centre lies on a
        border, such as a vertex moved onto it, counts by the triangle it samples), must cross
        no border edge of the chart that does not end at the vertex. So the two sides of a slit
        narrower than a texel (closed lips or eyelids, cut apart in UV) never read each other."""
        s = self.size
        t = tex[pick]
        owner = self._texel_owner[t]
        ok = (owner >= 0) & (self.layout.chart[np.maximum(owner, 0)] == chart[rows])
        b = np.clip(self._enc_w[t[ok]], 0.02, None)
        b = b / b.sum(axis=1, keepdims=True)
        corners = uv_to_pixel(self.layout.tri_uv[owner[ok]], s)                # (n, 3, 2)
        target = np.einsum("nk,nkj->nj", b, corners)       # just inside the triangle the texel samples
        crossed = np.zeros(len(t), bool)
        crossed[ok] = self._crosses(xy[rows[ok]], target, vert[rows[ok]], chart[rows[ok]])
        return ok & ~crossed

    # public ----------------------------------------------------------------------------------
    def normalise(self, positions: np.ndarray) -> np.ndarray:
        """(V, 3) positions → the map's values (normalised head frame; displacement by default)."""
        p = self._positions(positions)
        ref = self.neutral if self.values == "displacement" else self.centre
        return (p - ref) / self.scale

    def denormalise(self, values: np.ndarray) -> np.ndarray:
        """The map's values at the vertices → (V, 3) positions."""
        ref = self.neutral if self.values == "displacement" else self.centre
        return np.asarray(values, np.float64) * self.scale + ref

    def _positions(self, positions) -> np.ndarray:
        p = np.asarray(positions, np.float64)
        if p.shape != self.neutral.shape:
            raise InputError(f"positions of shape {p.shape} for a mesh of {len(self.neutral)} vertices")
        return p

    def encode(self, positions: np.ndarray) -> np.ndarray:
        """(S, S, 3) float32 map of (V, 3) positions (object space, same units as the neutral)."""
        val = self.normalise(positions)
        m = (val[self._enc_vid] * self._enc_w[..., None]).sum(axis=1)
        return m.reshape(self.size, self.size, 3).astype(np.float32)

    def decode(self, pmap: np.ndarray) -> np.ndarray:
        """(V, 3) positions read back from an (S, S, 3) map (bilinear lookups at the vertices' UVs)."""
        m = np.asarray(pmap, np.float64)
        if m.shape != (self.size, self.size, 3):
            raise InputError(f"a map of shape {m.shape}; this character's maps are {self.size}×{self.size}×3")
        flat = m.reshape(-1, 3)
        n = len(self.neutral)
        val = np.stack([np.bincount(self._dec_rows, self._dec_vals * flat[self._dec_cols, c], n) for c in range(3)], 1)
        return self.denormalise(val)

    def vertex_errors(self, positions: np.ndarray | None = None) -> np.ndarray:
        """(V,) distance of each vertex after mesh → map → mesh, as a fraction of the bounding-box diagonal."""
        p = self.neutral if positions is None else self._positions(positions)
        return np.linalg.norm(self.decode(self.encode(p)) - p, axis=1) / self.scale

    def round_trip_error(self, positions: np.ndarray | None = None) -> tuple[float, float]:
        """(max, mean) vertex error of mesh → map → mesh, as fractions of the bounding-box diagonal
        (``positions`` None: the neutral)."""
        err = self.vertex_errors(positions)
        return float(err.max()), float(err.mean())

    def arrays(self, pmap: np.ndarray | None = None) -> dict:
        """What an .npz needs to hold ``pmap`` and decode it later (``from_arrays``)."""
        out = {"size": np.int32(self.size), "values": np.str_(self.values), "centre": self.centre,
               "scale": np.float64(self.scale), "neutral": self.neutral.astype(np.float32),
               "triangle_vertices": self.mesh.triangle_vertices.astype(np.int32),
               "map_uv": self.layout.tri_uv.astype(np.float32), "chart": self.layout.chart.astype(np.int32),
               "layout": np.str_(self.layout.kind), "mask": self.mask}
        if pmap is not None:
            out["map"] = np.asarray(pmap, np.float32)
        return out

    @classmethod
    def from_arrays(cls, data) -> "PositionMap":
        """The codec stored by ``arrays`` (an opened .npz or a dict); decodes its maps as the
        original did (same layout; float32 storage of the neutral and UVs aside)."""
        try:
            size = int(data["size"])
            tri = np.asarray(data["triangle_vertices"], np.int64)
            mesh = MeshArrays(data["neutral"], tri.reshape(-1), np.arange(tri.size).reshape(-1, 3), None)
            layout = Layout(size, np.asarray(data["map_uv"], np.float64), np.asarray(data["chart"], np.int64),
                            str(data["layout"]))
            return cls(mesh, size, str(data["values"]), layout=layout)
        except KeyError as exc:
            raise InputError(f"not a position-map file: {exc.args[0]} is missing") from None

    def report(self) -> dict:
        """Plain figures for reports: layout, charts, seams, coverage, notes."""
        return {"size": self.size, "values": self.values, "layout": self.layout.kind,
                "islands": self.layout.islands, "charts": self.layout.charts,
                "overlapping_pairs": self.layout.overlapping_pairs, "seam_vertices": self.seam_vertices,
                "loose_vertices": int(len(self.loose)), "coverage": float(self.mask.mean()),
                "notes": list(self.notes)}
