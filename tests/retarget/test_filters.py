"""Temporal filters: jitter reduction, lag, blink depth, NaN gaps, Kalman RTS smoothing."""
from __future__ import annotations

import numpy as np
import pytest

from mimic.addon.errors import InputError
from mimic.addon.retarget.filters import FILTERS, channel_class, jitter, lag, smooth

FPS = 25.0


def times(n):
    return np.arange(n) / FPS


def noisy(n=250, c=4, sigma=0.03, seed=0):
    """Slow expressions (0.3-0.6 Hz) plus tracking jitter, in [0, 1]."""
    rng = np.random.default_rng(seed)
    t = times(n)
    clean = 0.5 + 0.3 * np.sin(2 * np.pi * np.outer(t, 0.3 + 0.1 * np.arange(c)) + np.arange(c))
    return clean, clean + sigma * rng.standard_normal((n, c))


def test_jitter_metric():
    assert jitter(np.arange(10.0)) == 0.0
    assert jitter(np.array([0.0, 1.0, 0.0, 1.0])) == pytest.approx(2.0)
    assert jitter(np.array([0.0, 1.0, np.nan, 1.0, 0.0, 1.0])) == pytest.approx(2.0)


@pytest.mark.parametrize("method", ["oneeuro", "kalman"])
def test_jitter_reduced_and_closer_to_truth(method):
    clean, raw = noisy()
    names = ["jawOpen", "mouthSmileLeft", "browInnerUp", "cheekPuff"]
    f = smooth(raw, times(len(raw)), names, method)
    assert jitter(f) < 0.6 * jitter(raw)                     # >= 40 % jitter reduction
    assert np.abs(f - clean).mean() < 0.95 * np.abs(raw - clean).mean()


def test_none_is_identity_and_unknown_method_rejected():
    _, raw = noisy()
    np.testing.assert_array_equal(smooth(raw, times(len(raw)), list("abcd"), "none"), raw)
    assert FILTERS == ("oneeuro", "kalman", "none")
    with pytest.raises(InputError, match="unknown filter"):
        smooth(raw, times(len(raw)), list("abcd"), "median")
    with pytest.raises(InputError, match="unknown oneeuro filter parameter"):
        smooth(raw, times(len(raw)), list("abcd"), "oneeuro", min_cutof=1.0)
    with pytest.raises(InputError, match="must be a positive"):
        smooth(raw, times(len(raw)), list("abcd"), "kalman", measurement_noise=0.0)
    with pytest.raises(InputError, match="strictly increasing"):
        smooth(raw, np.zeros(len(raw)), list("abcd"), "oneeuro")


def test_one_euro_ramp_lag_at_most_one_frame():
    n = 100
    for slope in (0.05, 0.3, 1.0, 3.0):                      # units per second, slow to fast
        x = slope * times(n)
        # the causal mode (one pass) at a 4 Hz rest cutoff: lag bounded by a frame
        f = smooth(x[:, None], times(n), ["jawOpen"], "oneeuro", zero_lag=0, min_cutoff=4.0)[:, 0]
        delay = (x[60:] - f[60:]) / (slope / FPS)            # steady-state delay in frames
        assert delay.max() <= 1.0, slope
        assert delay.min() > 0.1                             # it is a causal filter: some lag
        # the default forward-backward pass: no lag away from the clip's ends
        g = smooth(x[:, None], times(n), ["jawOpen"], "oneeuro")[:, 0]
        assert np.abs((x[20:80] - g[20:80]) / (slope / FPS)).max() < 0.05, slope


@pytest.mark.parametrize("method", ["oneeuro", "kalman"])
def test_sine_lag_at_most_one_frame(method):
    n = 300
    t = times(n)
    x = 0.5 + 0.4 * np.sin(2 * np.pi * 1.0 * t)
    rng = np.random.default_rng(3)
    f = smooth((x + 0.01 * rng.standard_normal(n))[:, None], t, ["jawOpen"], method)[:, 0]
    assert abs(lag(x, f)) <= 1.0
    # the filtered signal keeps the motion (no heavy attenuation)
    assert np.ptp(f[50:]) > 0.9 * np.ptp(x[50:])


def test_lag_metric_detects_a_delay():
    t = times(200)
    x = np.sin(2 * np.pi * 0.7 * t) + 0.3 * np.sin(2 * np.pi * 1.9 * t)
    late = np.sin(2 * np.pi * 0.7 * (t - 1.5 / FPS)) + 0.3 * np.sin(2 * np.pi * 1.9 * (t - 1.5 / FPS))
    assert lag(x, late) == pytest.approx(1.5, abs=0.1)
    assert lag(x, x) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("method", ["oneeuro", "kalman"])
@pytest.mark.parametrize("shape", [[1.0, 1.0], [0.5, 1.0, 0.5], [0.7, 1.0], [1.0, 1.0, 1.0], [0.3, 1.0, 0.6]])
def test_blinks_keep_their_depth(method, shape):
    n = 80
    rng = np.random.default_rng(7)
    base = 0.05 + 0.01 * rng.standard_normal((n, 3))
    v = base.copy()
    v[40:40 + len(shape)] += 0.9 * np.array(shape)[:, None]
    f = smooth(v, times(n), ["eyeBlinkLeft", "EyeBlinkRight", "jawOpen"], method)
    depth = (f[35:50].max(0) - 0.05) / (v[35:50].max(0) - 0.05)
    assert (depth[:2] >= 0.9).all(), depth
    # the same pulse on an ordinary channel is followed less closely: blink handling does the work
    smear = np.abs(f - v)[38:46].sum(0)
    assert smear[2] > 2 * smear[:2].max()


def test_channel_classes():
    assert channel_class("eyeBlinkLeft") == channel_class("Blink_L") == "blink"
    assert channel_class("headYaw") == channel_class("HeadPitch") == channel_class("leftEyeRoll") == "pose"
    assert channel_class("mouthRollLower") == channel_class("jawOpen") == channel_class("cheekPuff") == "mouth"
    assert channel_class("browInnerUp") == "brow" and channel_class("eyeLookUpLeft") == "eye"
    assert channel_class("something") == ""


@pytest.mark.parametrize("method", ["oneeuro", "kalman"])
def test_nan_gaps_are_kept_and_not_smeared(method):
    n = 120
    v = np.full((n, 2), 0.1)
    v[60:, :] = 0.9                  # the face comes back with a different expression
    v[50:60, :] = np.nan
    v[:, 1] = np.where(np.isnan(v[:, 1]), np.nan, 0.5)
    f = smooth(v, times(n), ["jawOpen", "mouthSmileLeft"], method)
    assert np.isnan(f[50:60]).all() and np.isfinite(f[:50]).all() and np.isfinite(f[60:]).all()
    np.testing.assert_allclose(f[60:, 0], 0.9, atol=1e-6)     # restarts at the new value: no ramp from 0.1
    np.testing.assert_allclose(f[:50, 0], 0.1, atol=1e-6)     # the smoother does not pull across the gap
    np.testing.assert_allclose(f[:50, 1], 0.5, atol=1e-6)


def test_kalman_smoother_reduces_noise_more_than_the_filter_alone():
    clean, raw = noisy(sigma=0.04, seed=5)
    t = times(len(raw))
    f = smooth(raw, t, list("abcd"), "kalman")
    err_raw = np.sqrt(((raw - clean) ** 2).mean())
    err = np.sqrt(((f - clean) ** 2).mean())
    assert err < 0.75 * err_raw
    # offline RTS pass: no lag, a ramp comes out as the ramp (a causal filter lags it)
    ramp = (0.8 * t / t[-1])[:, None]
    np.testing.assert_allclose(smooth(ramp, t, ["a"], "kalman"), ramp, atol=1e-4)
    assert (ramp - smooth(ramp, t, ["a"], "oneeuro", zero_lag=0))[20:].min() > 1e-3
    # a lower measurement noise trusts the data more: less smoothing
    g = smooth(raw, t, list("abcd"), "kalman", measurement_noise=0.002)
    assert jitter(g) > jitter(f)


def test_pose_channels_use_pose_parameters():
    rng = np.random.default_rng(2)
    t = times(200)
    yaw = 0.3 * np.sin(2 * np.pi * 0.4 * t) + 0.01 * rng.standard_normal(200)
    a = smooth(yaw[:, None], t, ["headYaw"], "oneeuro")
    b = smooth(yaw[:, None], t, ["headYaw"], "oneeuro", pose_min_cutoff=0.5)
    c = smooth(yaw[:, None], t, ["headYaw"], "oneeuro", min_cutoff=0.5)
    assert jitter(b) < jitter(a)
    np.testing.assert_array_equal(a, c)
    assert jitter(a) < 0.8 * jitter(yaw)


def test_speed_many_channels():
    import time
    rng = np.random.default_rng(0)
    v = rng.random((1000, 59))
    t0 = time.perf_counter()
    for method in ("oneeuro", "kalman"):
        smooth(v, times(1000), [f"c{i}" for i in range(59)], method)
    assert time.perf_counter() - t0 < 2.0


# ---- peaks of speech and song (issue 12) ---------------------------------------------------------

def syllables(n=150, seed=4, sigma=0.01):
    """Sung syllables: 1-frame jaw peaks (0.26 -> 0.44 -> 0.22 at 29.97 fps) on tracking jitter."""
    rng = np.random.default_rng(seed)
    x = np.full(n, 0.05)
    for i, h in zip(range(15, n - 10, 18), (0.44, 0.42, 0.45, 0.31, 0.50, 0.29, 0.40)):
        x[i - 2:i + 3] = [0.08, 0.26, h, 0.22, 0.06]
    return x, x + sigma * rng.standard_normal(n)


@pytest.mark.parametrize("method", ["oneeuro", "kalman"])
def test_fast_jaw_peaks_kept_within_5_percent(method):
    from mimic.addon.retarget.filters import peak_retention
    clean, raw = syllables()
    t = np.arange(len(raw)) / 29.97
    names = ["jawOpen", "browInnerUp"]
    v = np.stack([raw, raw], axis=1)
    f = smooth(v, t, names, method)
    kept = peak_retention(raw, f[:, 0])
    assert len(kept) == 7 and min(kept) >= 0.95, kept
    # the flat stretches between syllables (jitter only) are still smoothed
    rest = np.ones(len(raw), bool)
    for i in range(15, len(raw) - 10, 18):
        rest[i - 4:i + 5] = False
    assert jitter(np.where(rest, f[:, 0], np.nan)) < 0.6 * jitter(np.where(rest, raw, np.nan))


def test_strength_per_region():
    from mimic.addon.retarget.filters import parse_strength
    assert parse_strength("1.5") == {"strength": 1.5}
    assert parse_strength(2) == {"strength": 2.0}
    assert parse_strength("mouth=0.5, brows=2,head=1") == {"mouth_strength": 0.5, "brow_strength": 2.0,
                                                           "pose_strength": 1.0}
    with pytest.raises(InputError, match="unknown filter region 'lips'"):
        parse_strength("lips=2")
    with pytest.raises(InputError, match="non-negative"):
        parse_strength("-1")
    _, raw = noisy(sigma=0.02)
    t = times(len(raw))
    names = ["jawOpen", "browInnerUp", "eyeLookUpLeft", "headYaw"]
    base = smooth(raw, t, names, "oneeuro")
    strong = smooth(raw, t, names, "oneeuro", strength=2.0)
    assert all(jitter(strong[:, k]) < jitter(base[:, k]) for k in range(4))
    # strength 0 on one region leaves it as tracked, the others filtered as before
    off = smooth(raw, t, names, "oneeuro", **parse_strength("mouth=0"))
    np.testing.assert_array_equal(off[:, 0], raw[:, 0])
    np.testing.assert_allclose(off[:, 1:], base[:, 1:])


def test_hamilton_jaw_peaks_kept_and_jitter_removed(hamilton_tracks):
    """The singing shot (main track, 91 frames): the default filter keeps every prominent jawOpen peak
    within 5 % (the one-pass One Euro of before kept 71 %) and still removes >= 40 % of the jitter."""
    from mimic.addon.channels import ARKIT_52
    from mimic.addon.retarget.filters import benchmark
    dense = hamilton_tracks.dense(hamilton_tracks.main_track())
    c = dense["coefficients"].astype(np.float64)
    keep = np.isfinite(c).any(axis=0)
    names = [n for n, k in zip(ARKIT_52, keep) if k]
    result = benchmark(c[:, keep], hamilton_tracks.times, names, oneeuro={}, kalman={})
    for method, r in result.items():
        assert r["jaw_peak_retention"] is not None and r["jaw_peak_retention"] >= 0.95, (method, r)
        assert r["jitter_reduction"] >= 0.4, (method, r)
        assert abs(r["lag_frames"]) <= 0.1, (method, r)
    rot = dense["rotation"].astype(np.float64)
    f = smooth(rot, hamilton_tracks.times, ["headYaw", "headPitch", "headRoll"], "oneeuro")
    assert jitter(f) < 0.5 * jitter(rot)
