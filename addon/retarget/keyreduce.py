"""Keyframe reduction: drop keys that linear interpolation through the kept keys reproduces.

``reduce_keys`` is a Douglas–Peucker split on vertical (value) error, run breadth-first: each
pass interpolates every key between its surrounding kept keys at once (numpy), and in every
segment whose worst key is off by more than ``tolerance`` it keeps that worst key. It stops when
every original value is within ``tolerance`` of the polyline through the kept keys (plus a
float-rounding slack of a few ulps of the values' magnitude, so tolerance 0 drops exactly the
collinear keys). NaN values split the keys into runs; the first and last key of every finite run
are always kept, NaN keys never are.
"""
from __future__ import annotations

import numpy as np

from ..errors import InputError


def reduce_keys(frames, values, tolerance: float) -> np.ndarray:
    """Sorted indices of the keys to keep."""
    x = np.asarray(frames, np.float64)
    y = np.asarray(values, np.float64)
    if x.ndim != 1 or x.shape != y.shape:
        raise InputError(f"frames and values must be matching 1-D arrays, got {x.shape} and {y.shape}")
    if not np.isfinite(tolerance) or tolerance < 0:
        raise InputError(f"tolerance must be >= 0, got {tolerance}")
    if not np.isfinite(x).all() or (np.diff(x) <= 0).any():
        raise InputError("key frames must be finite and strictly increasing")
    idx = np.flatnonzero(np.isfinite(y))            # finite keys, in order
    if len(idx) == 0:
        return idx
    xs, ys = x[idx], y[idx]
    breaks = np.flatnonzero(np.diff(idx) > 1)       # a NaN between two finite keys
    kept = np.zeros(len(idx), bool)
    kept[0] = kept[-1] = True
    kept[breaks] = kept[breaks + 1] = True
    eps = 4 * np.finfo(np.float64).eps
    # active segments (left, right) in positions of the finite keys; runs are split at the breaks
    lefts = np.r_[0, breaks + 1]
    rights = np.r_[breaks, len(idx) - 1]
    while len(lefts):
        n_inner = rights - lefts - 1
        open_ = n_inner > 0
        lefts, rights, n_inner = lefts[open_], rights[open_], n_inner[open_]
        if not len(lefts):
            break
        # every interior key of every open segment, concatenated segment after segment
        starts = np.cumsum(n_inner) - n_inner
        seg = np.repeat(np.arange(len(lefts)), n_inner)
        p = np.arange(n_inner.sum()) - starts[seg] + lefts[seg] + 1
        l, r = lefts[seg], rights[seg]
        frac = (xs[p] - xs[l]) / (xs[r] - xs[l])
        err = np.abs(ys[l] + frac * (ys[r] - ys[l]) - ys[p])
        slack = tolerance + eps * (np.abs(ys[l]) + np.abs(ys[r]) + np.abs(ys[p]))
        excess = err - slack
        worst = np.maximum.reduceat(excess, starts)
        split = worst > 0
        if not split.any():
            break
        # first key reaching its segment's worst excess
        is_worst = (excess == worst[seg]) & split[seg]
        hit = np.flatnonzero(is_worst)
        _, first = np.unique(seg[hit], return_index=True)
        at = p[hit[first]]
        kept[at] = True
        sl, sr = lefts[split], rights[split]
        lefts = np.concatenate([sl, at])
        rights = np.concatenate([at, sr])
    return idx[kept]
