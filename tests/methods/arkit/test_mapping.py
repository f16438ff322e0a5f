"""Mapping table evaluation (gain, offset, clamp, invert, fan-in/fan-out, NaN) and preset validation."""
from __future__ import annotations

import json

import numpy as np
import pytest

from mimic.addon.retarget.character import BONE, PROPERTY, SHAPE_KEY, Character, Control
from mimic.addon.errors import InputError
from mimic.addon.methods.arkit.mapping import Mapping, MappingRow, from_preset, load_preset, parse_key

V = np.array([0.0, 0.25, 0.5, 1.0])


def test_gain_offset_and_default_clamp():
    m = Mapping([MappingRow("jawOpen", "f:A", gain=2.0, offset=-0.1)])
    np.testing.assert_allclose(m.evaluate({"jawOpen": V})["f:A"], [0.0, 0.4, 0.9, 1.0])


def test_invert_and_unbounded_clamp():
    m = Mapping([MappingRow("x", "f:A", invert=True, offset=1.0),
                 MappingRow("x", "f:B", invert=True, clamp_min=None, clamp_max=None)])
    out = m.evaluate({"x": V})
    np.testing.assert_allclose(out["f:A"], 1 - V)
    np.testing.assert_allclose(out["f:B"], -V)


def test_tightest_clamp_of_enabled_rows():
    m = Mapping([MappingRow("a", "f:T", clamp_min=None, clamp_max=None),
                 MappingRow("b", "f:T", clamp_min=-0.5, clamp_max=0.8),
                 MappingRow("c", "f:T", clamp_min=-1.0, clamp_max=0.6, enabled=False)])
    assert m.clamp("f:T") == (-0.5, 0.8)
    out = m.evaluate({"a": np.array([-2.0, 0.3, 2.0]), "b": np.zeros(3), "c": np.zeros(3)})["f:T"]
    np.testing.assert_allclose(out, [-0.5, 0.3, 0.8])


def test_several_sources_add_into_one_target():
    m = Mapping([MappingRow("eyeBlinkLeft", "f:Blink", gain=0.5), MappingRow("eyeBlinkRight", "f:Blink", gain=0.5)])
    out = m.evaluate({"eyeBlinkLeft": np.array([1.0, 0.0, 0.4]), "eyeBlinkRight": np.array([1.0, 0.0, 0.8])})
    np.testing.assert_allclose(out["f:Blink"], [1.0, 0.0, 0.6])
    assert m.targets() == ["f:Blink"] and m.sources() == ["eyeBlinkLeft", "eyeBlinkRight"]


def test_one_source_into_several_targets():
    m = Mapping([MappingRow("cheekPuff", "f:cheekPuff_L"), MappingRow("cheekPuff", "f:cheekPuff_R", gain=0.5),
                 MappingRow("cheekPuff", "f:off", enabled=False)])
    out = m.evaluate({"cheekPuff": V})
    assert set(out) == {"f:cheekPuff_L", "f:cheekPuff_R"}
    np.testing.assert_allclose(out["f:cheekPuff_L"], V)
    np.testing.assert_allclose(out["f:cheekPuff_R"], V / 2)


def test_nan_propagates_from_any_contributing_source():
    m = Mapping([MappingRow("a", "f:T", gain=0.5), MappingRow("b", "f:T", gain=0.5), MappingRow("b", "f:U")])
    a = np.array([0.2, np.nan, 0.4, 0.6])
    b = np.array([0.2, 0.3, np.nan, 0.6])
    out = m.evaluate({"a": a, "b": b})
    np.testing.assert_array_equal(np.isnan(out["f:T"]), [False, True, True, False])
    np.testing.assert_array_equal(np.isnan(out["f:U"]), [False, False, True, False])
    np.testing.assert_allclose(out["f:T"][[0, 3]], [0.2, 0.6])


def test_missing_sources_are_skipped_and_shapes_checked():
    m = Mapping([MappingRow("jawOpen", "f:A"), MappingRow("headYaw", "r:H", clamp_min=None, clamp_max=None)])
    out = m.evaluate({"jawOpen": V})
    assert list(out) == ["f:A"]
    with pytest.raises(InputError, match="different shapes"):
        m.evaluate({"jawOpen": V, "headYaw": np.zeros(3)})


def test_report_lists_pairs_and_unmatched():
    m = Mapping([MappingRow("a", "f:T"), MappingRow("b", "f:T", enabled=False)], ["c"], ["f:X"])
    r = m.report()
    assert r["pairs"] == [["a", "f:T"]] and r["disabled"] == [["b", "f:T"]]
    assert r["unmatched_sources"] == ["c"] and r["unmatched_targets"] == ["f:X"]
    json.dumps(r)


def test_parse_key_inverts_control_key():
    for c in (Control(SHAPE_KEY, "face", "jawOpen"), Control(BONE, "Rig", "Head", "rotation_euler[2]"),
              Control(PROPERTY, "Rig", "smile", bone="ctrl"), Control(PROPERTY, "Obj", "smile")):
        p = parse_key(c.key)
        assert (p.kind, p.object, p.name, p.channel, p.bone) == (c.kind, c.object, c.name, c.channel, c.bone)


def test_preset_round_trip_keeps_row_parameters():
    ch = Character("c", [Control(SHAPE_KEY, "face", "jawOpen"), Control(PROPERTY, "Rig", "smile", bone="ctrl")])
    m = Mapping([MappingRow("jawOpen", "face:jawOpen", gain=0.7, offset=0.1, clamp_max=None, invert=True),
                 MappingRow("mouthSmileLeft", 'Rig:pose.bones["ctrl"]["smile"]', enabled=False)])
    doc = json.loads(json.dumps(m.to_preset()))
    m2 = from_preset(doc, ch)
    assert m2.rows == m.rows and m2.unmatched_targets == []


def preset(**row):
    base = {"source": "jawOpen", "target": {"kind": "shape_key", "name": "jawOpen", "channel": "", "bone": ""}}
    base.update(row)
    return {"schema": "mimic.mapping", "version": 1, "rows": [base]}


@pytest.mark.parametrize("doc, message", [
    ([], "schema tag"),
    ({"schema": "mimic.tracks", "version": 1, "rows": []}, "schema tag"),
    ({"schema": "mimic.mapping", "version": 2, "rows": []}, "version 2"),
    ({"schema": "mimic.mapping", "version": "1", "rows": []}, "version must be an integer"),
    ({"schema": "mimic.mapping", "version": 1, "rows": {}}, "'rows' must be a list"),
    ({"schema": "mimic.mapping", "version": 1, "rows": [3]}, "row 1 is not an object"),
    (preset(source=""), "'source'"),
    (preset(target="jawOpen"), "'target' must be an object"),
    (preset(target={"kind": "mesh", "name": "x"}), "target kind"),
    (preset(target={"kind": "shape_key", "name": ""}), "target 'name'"),
    (preset(target={"kind": "bone", "name": "Head"}), "needs a 'channel'"),
    (preset(gain="2"), "gain must be a finite number"),
    (preset(gain=float("nan")), "gain must be a finite number"),
    (preset(clamp_min=True), "clamp_min must be a finite number"),
    (preset(invert="yes"), "invert must be true or false"),
])
def test_malformed_presets_raise_input_error(doc, message):
    with pytest.raises(InputError, match=message):
        from_preset(doc, Character("c", [Control(SHAPE_KEY, "face", "jawOpen")]))


def test_preset_file_errors_name_the_file(tmp_path):
    p = tmp_path / "m.json"
    p.write_text(json.dumps({"schema": "mimic.mapping", "version": 1}))
    with pytest.raises(InputError, match=r"m\.json: mapping preset: 'rows' must be a list"):
        load_preset(p, Character("c"))
    assert isinstance(Mapping().save_preset(tmp_path / "sub" / "empty.json"), type(p))
    assert load_preset(tmp_path / "sub" / "empty.json", Character("c")).rows == []
