"""Neutral-frame choice, neutral subtraction and per-region expressiveness."""
from __future__ import annotations

import numpy as np
import pytest

from mimic.addon.channels import ARKIT_52, INDEX
from mimic.addon.retarget.calibration import REGIONS, apply_expressiveness, auto_neutral_frame, subtract_neutral
from mimic.addon.errors import InputError


def clip(n=40, level=0.3, seed=0):
    rng = np.random.default_rng(seed)
    return np.clip(level + 0.1 * rng.standard_normal((n, 52)), 0, 1)


def test_neutral_frame_is_in_the_calm_stretch():
    c = clip()
    c[20:27] = 0.02                  # calm stretch
    c[5] = 0.0                       # isolated dip: less total activation, but not calm around it
    present = np.ones(40, bool)
    assert 21 <= auto_neutral_frame(c, present) <= 25


def test_neutral_frame_ignores_gaze_nan_channels_and_absent_frames():
    c = clip()
    look = [i for i, n in enumerate(ARKIT_52) if n.startswith("eyeLook")]
    c[10:15] = 0.05
    c[10:15, look] = 1.0             # looking sideways does not make a frame less neutral
    c[:, INDEX["tongueOut"]] = np.nan
    present = np.ones(40, bool)
    assert 11 <= auto_neutral_frame(c, present) <= 13
    c[30:36] = 0.0                   # even calmer, but no face there
    present[30:36] = False
    assert 11 <= auto_neutral_frame(c, present) <= 13
    present[:] = False
    with pytest.raises(InputError, match="no frame"):
        auto_neutral_frame(c, present)
    with pytest.raises(InputError):
        auto_neutral_frame(np.full((5, 52), np.nan), np.ones(5, bool))


def test_subtract_neutral():
    n = np.zeros(52)
    n[0], n[1], n[2] = 0.2, 0.99, np.nan
    c = np.zeros((3, 52))
    c[:, 0] = [0.1, 0.6, 1.0]
    c[:, 1] = [0.97, 0.975, 1.0]
    c[:, 2] = [0.3, 0.4, 0.5]
    c[1, 3] = np.nan
    out = subtract_neutral(c, n)
    np.testing.assert_allclose(out[:, 0], [0.0, 0.5, 1.0])
    np.testing.assert_allclose(out[:, 1], [0.4, 0.5, 1.0])          # neutral limited to 0.95
    np.testing.assert_allclose(out[:, 2], [0.3, 0.4, 0.5])          # NaN neutral: unchanged
    assert np.isnan(out[1, 3]) and out[0, 3] == 0.0
    with pytest.raises(InputError):
        subtract_neutral(c, np.zeros(51))


def test_regions():
    assert REGIONS["browInnerUp"] == "brows" and REGIONS["eyeLookUpLeft"] == "eyes"
    assert REGIONS["eyeBlinkRight"] == REGIONS["eyeSquintLeft"] == REGIONS["eyeWideLeft"] == "eyes"
    assert REGIONS["jawOpen"] == "jaw" and REGIONS["mouthClose"] == "mouth"
    assert REGIONS["cheekPuff"] == REGIONS["noseSneerLeft"] == REGIONS["tongueOut"] == "mouth"
    assert set(REGIONS) == set(ARKIT_52) and set(REGIONS.values()) == {"brows", "eyes", "mouth", "jaw"}


def test_apply_expressiveness():
    c = np.full((2, 52), 0.4)
    c[1, INDEX["jawOpen"]] = np.nan
    out = apply_expressiveness(c, {"mouth": 2.0, "brows": 0.5})
    assert out[0, INDEX["mouthSmileLeft"]] == pytest.approx(0.8)
    assert out[0, INDEX["cheekPuff"]] == pytest.approx(0.8)
    assert out[0, INDEX["browDownLeft"]] == pytest.approx(0.2)
    assert out[0, INDEX["eyeBlinkLeft"]] == pytest.approx(0.4)
    assert np.isnan(out[1, INDEX["jawOpen"]])
    assert apply_expressiveness(c, {"jaw": 3.0})[0, INDEX["jawOpen"]] == 1.0     # clipped
    with pytest.raises(InputError, match="unknown"):
        apply_expressiveness(c, {"cheeks": 1.0})
    with pytest.raises(InputError):
        apply_expressiveness(c, {"eyes": -1.0})
