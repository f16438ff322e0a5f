"""Key reduction: tolerance guarantee, collinear keys, NaN runs and speed."""
from __future__ import annotations

import time

import numpy as np
import pytest

from mimic.addon.errors import InputError
from mimic.addon.retarget.keyreduce import reduce_keys


def max_error(frames, values, kept):
    ok = np.isfinite(values)
    return np.abs(np.interp(frames[ok], frames[kept], values[kept]) - values[ok]).max()


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("tol", [0.0, 0.002, 0.02, 0.1])
def test_tolerance_guarantee_on_random_signals(seed, tol):
    rng = np.random.default_rng(seed)
    n = 500
    frames = np.cumsum(rng.integers(1, 3, n)).astype(float)
    values = np.cumsum(rng.standard_normal(n)) * 0.01 + 0.05 * rng.standard_normal(n) * (seed % 2)
    kept = reduce_keys(frames, values, tol)
    assert kept[0] == 0 and kept[-1] == n - 1 and (np.diff(kept) > 0).all()
    assert max_error(frames, values, kept) <= tol + 1e-12
    if tol >= 0.02 and seed % 2 == 0:
        assert len(kept) < n * 0.5                  # it does reduce a smooth random walk


def test_tolerance_zero_keeps_exactly_the_corners():
    frames = np.arange(20.0)
    values = np.interp(frames, [0, 5, 12, 19], [0.0, 1.0, 0.3, 0.3])
    assert reduce_keys(frames, values, 0.0).tolist() == [0, 5, 12, 19]
    # float steps that are collinear up to rounding are dropped too
    assert reduce_keys(frames, frames * 0.1, 0.0).tolist() == [0, 19]
    spike = np.zeros(7)
    spike[3] = 1.0
    assert reduce_keys(np.arange(7.0), spike, 0.0).tolist() == [0, 2, 3, 4, 6]


def test_nan_splits_runs():
    values = np.array([0.0, 0.1, 0.2, np.nan, np.nan, 0.5, 0.5, 0.5, np.nan, 1.0, 0.0])
    kept = reduce_keys(np.arange(11.0), values, 0.01)
    assert kept.tolist() == [0, 2, 5, 7, 9, 10]
    assert reduce_keys(np.arange(3.0), np.full(3, np.nan), 0.1).tolist() == []
    assert reduce_keys(np.arange(3.0), np.array([np.nan, 0.4, np.nan]), 0.1).tolist() == [1]


def test_speed_on_10000_keys():
    rng = np.random.default_rng(0)
    frames = np.arange(10000.0)
    smooth = np.sin(frames * 0.01) + 0.01 * rng.standard_normal(10000)
    noise = rng.random(10000)
    for values, tol in ((smooth, 0.01), (noise, 0.01), (smooth, 0.1)):
        t0 = time.perf_counter()
        kept = reduce_keys(frames, values, tol)
        assert time.perf_counter() - t0 < 0.1
        assert max_error(frames, values, kept) <= tol + 1e-12


def test_errors():
    with pytest.raises(InputError):
        reduce_keys(np.arange(3.0), np.zeros(4), 0.1)
    with pytest.raises(InputError):
        reduce_keys(np.array([0.0, 2.0, 1.0]), np.zeros(3), 0.1)
    with pytest.raises(InputError):
        reduce_keys(np.arange(3.0), np.zeros(3), -1)
