"""arkit method messages (issue 12): a calibration frame outside the clip, a preset row whose source
channel no tracker produces."""
from __future__ import annotations

import warnings
from types import SimpleNamespace

import numpy as np
import pytest

from mimic.addon.channels import ARKIT_52
from mimic.addon.errors import InputError
from mimic.addon.methods.arkit.mapping import SCHEMA, VERSION, from_preset
from mimic.addon.methods.arkit.method import ArkitMethod
from mimic.addon.retarget.character import SHAPE_KEY, Character, Control

FRAMES = 55


def channels(frames=FRAMES):
    rng = np.random.default_rng(0)
    return {n: rng.uniform(0, 0.5, frames) for n in ARKIT_52}


def method(calibrate):
    m = object.__new__(ArkitMethod)                 # preprocess needs only the settings
    m.settings_ = ArkitMethod.settings({"calibrate": calibrate})
    return m


def test_calibration_frame_outside_the_clip_says_so():
    present = np.ones(FRAMES, bool)
    with pytest.raises(InputError) as err:
        method("999").preprocess(channels(), present)
    text = str(err.value)
    assert "999 is outside the clip (55 frames" in text and "no tracked face" not in text
    present[7] = False
    with pytest.raises(InputError, match="frame 7 has no tracked face"):
        method("7").preprocess(channels(), present)
    out, report = method("3").preprocess(channels(), np.ones(FRAMES, bool))
    assert report["neutral_frame"] == 3 and np.allclose([out[n][3] for n in ARKIT_52], 0)


def preset(*rows):
    return {"schema": SCHEMA, "version": VERSION,
            "rows": [{"source": s, "target": {"kind": SHAPE_KEY, "name": t}} for s, t in rows]}


def test_unknown_source_channel_warns_and_is_reported():
    ch = Character("c", [Control(SHAPE_KEY, "face", "jawOpen"), Control(SHAPE_KEY, "face", "smile")])
    mapping = from_preset(preset(("jawOpen", "jawOpen"), ("mouthSmileLeftt", "smile"), ("headYaw", "smile")), ch)
    assert mapping.unknown_sources() == ["mouthSmileLeftt"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m = ArkitMethod.build(ch, {}, mapping)
    texts = [str(w.message) for w in caught]
    assert any("unknown source channel" in t and "mouthSmileLeftt" in t for t in texts), texts
    sol = m.solve(SimpleNamespace(channels=channels(), frame_count=FRAMES))
    assert sol.report["unknown_sources"] == ["mouthSmileLeftt"]
    # known names (ARKit and pose) are never reported
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ok = ArkitMethod.build(ch, {}, from_preset(preset(("jawOpen", "jawOpen"), ("headYaw", "smile")), ch))
    assert not [w for w in caught if "unknown source" in str(w.message)]
    assert ok.solve(SimpleNamespace(channels=channels(), frame_count=FRAMES)).report["unknown_sources"] == []


def test_expressiveness_takes_the_region_names():
    from mimic.addon.methods.arkit.method import ArkitMethod
    s = ArkitMethod.settings({"expressiveness": {"jaw": 0.25, "brows": 1.5}})
    assert s["expressiveness"] == {"jaw": 0.25, "brows": 1.5}
    assert ArkitMethod.settings({"expressiveness": "mouth=1.2,eyes=0.5"})["expressiveness"] == {"mouth": 1.2, "eyes": 0.5}
    with pytest.raises(InputError, match="unknown expressiveness region"):
        ArkitMethod.settings({"expressiveness": {"jawOpen": 1.0}})
