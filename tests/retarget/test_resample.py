"""Resampling video-frame samples onto integer scene frames."""
from __future__ import annotations

import numpy as np
import pytest

from mimic.addon.errors import InputError
from mimic.addon.retarget.resample import to_scene_frames


def test_same_fps_reproduces_samples_exactly():
    rng = np.random.default_rng(0)
    v = rng.random((50, 3))
    t = np.arange(50) / 25.0
    frames, out = to_scene_frames(t, v, 25.0)
    np.testing.assert_array_equal(frames, np.arange(1, 51))
    np.testing.assert_array_equal(out, v)
    frames, out = to_scene_frames(t, v, 25.0, frame_offset=10, start_frame=0)
    np.testing.assert_array_equal(frames, np.arange(10, 60))
    np.testing.assert_array_equal(out, v)
    # times rounded as in a tracks file still land exactly on the samples
    frames, out = to_scene_frames(np.round(np.arange(50) / 29.97, 6), v, 29.97)
    np.testing.assert_array_equal(frames, np.arange(1, 51))
    np.testing.assert_array_equal(out, v)


def test_25_to_24_fps_against_an_analytic_signal():
    t = np.arange(100) / 25.0                       # 0 .. 3.96 s
    f = lambda x: np.stack([2.0 * x + 0.5, -x], axis=1)   # linear: interpolation is exact
    frames, out = to_scene_frames(t, f(t), 24.0)
    # scene frame 1 <-> 0 s, last frame <= 3.96 s * 24 = 95.04 -> frame 96
    np.testing.assert_array_equal(frames, np.arange(1, 97))
    np.testing.assert_allclose(out, f((frames - 1) / 24.0), atol=1e-12)
    g = np.sin(2 * np.pi * 0.5 * t)[:, None]
    frames, out = to_scene_frames(t, g, 24.0)
    ts = (frames - 1) / 24.0
    np.testing.assert_allclose(out[:, 0], np.interp(ts, t, g[:, 0]), atol=1e-12)
    np.testing.assert_allclose(out[:, 0], np.sin(2 * np.pi * 0.5 * ts), atol=2e-3)


def test_offset_and_partial_frames():
    t = 0.5 + np.arange(10) / 10.0                  # 0.5 .. 1.4 s at 10 fps
    v = t[:, None] * 10
    frames, out = to_scene_frames(t, v, 24.0, frame_offset=2.5, start_frame=1)
    # frame f <-> (f - 3.5) / 24 s; 0.5 s -> 15.5, 1.4 s -> 37.1
    np.testing.assert_array_equal(frames, np.arange(16, 38))
    np.testing.assert_allclose(out[:, 0], (frames - 3.5) / 24.0 * 10, atol=1e-12)


def test_nan_neighbours_give_nan():
    t = np.arange(10) / 25.0
    v = np.arange(10, dtype=float)[:, None].repeat(2, axis=1)
    v[4, 0] = np.nan
    frames, out = to_scene_frames(t, v, 50.0)       # every other scene frame is between two samples
    assert len(frames) == 19
    ts = (frames - 1) / 50.0
    near4 = np.abs(ts * 25 - 4) < 1                 # on sample 4, or between 3-4 / 4-5
    assert np.isnan(out[near4, 0]).all() and np.isfinite(out[~near4, 0]).all()
    assert near4.sum() == 3
    assert np.isfinite(out[:, 1]).all()
    np.testing.assert_allclose(out[:, 1], ts * 25)


def test_errors_and_edge_cases():
    with pytest.raises(InputError):
        to_scene_frames(np.array([0.0, 0.0]), np.zeros((2, 1)), 24)
    with pytest.raises(InputError):
        to_scene_frames(np.arange(3.0), np.zeros((2, 1)), 24)
    with pytest.raises(InputError):
        to_scene_frames(np.arange(3.0), np.zeros((3, 1)), 0)
    frames, out = to_scene_frames(np.zeros(0), np.zeros((0, 2)), 24)
    assert frames.shape == (0,) and out.shape == (0, 2)
    frames, out = to_scene_frames(np.array([1.0]), np.array([[0.3]]), 24)
    assert frames.tolist() == [25] and out.tolist() == [[0.3]]
