"""Channel-name normalisation and auto-matching against the naming schemes of the test characters."""
from __future__ import annotations

import json

import pytest

from mimic.addon.channels import ARKIT_52, LIVE_LINK_52
from mimic.addon.retarget.character import BONE, PROPERTY, SHAPE_KEY, Character, Control
from mimic.addon.errors import InputError
from mimic.addon.methods.arkit.mapping import Mapping, load_preset
from mimic.addon.methods.arkit.naming import POSE_SOURCES, auto_match, normalize

# shape-key names as in ../shared/data/characters/characters.json (copied, not read)
ICT = ["Basis", "PupilDilate_L", "PupilDilate_R", "browDown_L", "browDown_R", "browInnerUp_L", "browInnerUp_R",
       "browOuterUp_L", "browOuterUp_R", "cheekPuff_L", "cheekPuff_R", "cheekRaiser_L", "cheekRaiser_R",
       "cheekSquint_L", "cheekSquint_R", "eyeBlink_L", "eyeBlink_R", "eyeLookDown_L", "eyeLookDown_R",
       "eyeLookIn_L", "eyeLookIn_R", "eyeLookOut_L", "eyeLookOut_R", "eyeLookUp_L", "eyeLookUp_R", "eyeSquint_L",
       "eyeSquint_R", "eyeWide_L", "eyeWide_R", "jawForward", "jawLeft", "jawOpen", "jawRight", "mouthClose",
       "mouthDimple_L", "mouthDimple_R", "mouthFrown_L", "mouthFrown_R", "mouthFunnel", "mouthLeft",
       "mouthLowerDown_L", "mouthLowerDown_R", "mouthPress_L", "mouthPress_R", "mouthPucker", "mouthRight",
       "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper", "mouthSmile_L", "mouthSmile_R",
       "mouthStretch_L", "mouthStretch_R", "mouthUpperUp_L", "mouthUpperUp_R", "noseSneer_L", "noseSneer_R"]
KOALA = ["Basis", "smileRight", "smileLeft", "eyeBrowLeftDown", "eyeBrowRightDown", "eyeBrowLeftUp",
         "eyeBrowRightUp", "mouthOpen", "mouthRound", "eyeRightClose", "eyeLeftClose", "mouthNasty"]
VALID = ["Basis"] + ["h_expressions." + n + "_h" for n in (
    "AE_AA", "AO_a", "Ax_E", "TD_I", "UH_OO", "UW_U", "H_EST", "FV", "S", "SH_CH", "MPB_Up", "MPB_Down", "KG",
    "RlipUp", "LlipUp", "RlipDown", "LlipDown", "RlipSide", "LlipSide", "RlipCorner", "LlipCorner", "JawCompress",
    "Rjaw", "Ljaw", "JawFront", "Chew", "MouthOpen", "Shout", "RsmileClose", "LsmileClose", "RsmileOpen",
    "LsmileOpen", "RmouthSad", "LmouthSad", "Rdisgust", "Ldisgust", "Kiss", "Rblow", "Lblow", "Chin", "Glotis",
    "RneckTension", "LneckTension", "Rnostril", "Lnostril", "ReyeClose", "LeyeClose", "ReyeOpen", "LeyeOpen",
    "Rsquint", "Lsquint", "RlowLid", "LlowLid", "Rsad", "Lsad", "Rpityful", "Lpityful", "RRbrowUp", "RbrowUp",
    "LbrowUp", "LLbrowUp", "RRbrowDown", "RbrowDown", "LbrowDown", "LLbrowDown")]
ROBOT = ["Basis", "Angry", "Surprised", "Sad"]


def character(name, keys, **kw) -> Character:
    return Character(name, [Control(SHAPE_KEY, name, k) for k in keys], **kw)


def table(mapping: Mapping) -> dict[str, dict[str, float]]:
    """target name (without object) -> {source: gain}."""
    out: dict[str, dict[str, float]] = {}
    for r in mapping.rows:
        out.setdefault(r.target.split(":", 1)[1], {})[r.source] = r.gain
    return out


@pytest.mark.parametrize("name, expected", [
    ("eyeBlinkLeft", ("eyeblink", "L")), ("EyeBlinkLeft", ("eyeblink", "L")), ("eyeBlink_L", ("eyeblink", "L")),
    ("eyeBlink.L", ("eyeblink", "L")), ("eye_blink_l", ("eyeblink", "L")), ("eye-blink left", ("eyeblink", "L")),
    ("EYEBLINKLEFT", ("eyeblink", "L")), ("blendShape1.eyeBlinkRight", ("eyeblink", "R")),
    ("BS_jawOpen", ("jawopen", "")), ("mesh.mouthSmile_R", ("mouthsmile", "R")),
    ("h_expressions.LeyeClose_h", ("eyeclose", "L")), ("h_expressions.Lsmile_h", ("smile", "L")),
    ("h_expressions.RRbrowUp_h", ("outerbrowup", "R")), ("h_expressions.LLbrowDown_h", ("outerbrowdown", "L")),
    ("h_expressions.MouthOpen_h", ("mouthopen", "")), ("h_expressions.Rjaw_h", ("jaw", "R")),
    ("Fcl_EYE_Close_L", ("eyeclose", "L")), ("Fcl_EYE_Close", ("eyeclose", "")), ("Fcl_MTH_A", ("moutha", "")),
    ("Fcl_MTH_Close", ("mouthclose", "")), ("Fcl_BRW_Up", ("browup", "")), ("Fcl_ALL_Angry", ("angry", "")),
    ("smileLeft", ("smile", "L")), ("eyeLeftClose", ("eyeclose", "L")), ("eyeBrowLeftUp", ("eyebrowup", "L")),
    ("eyeBrowRightDown", ("eyebrowdown", "R")), ("leftEyeYaw", ("eyeyaw", "L")), ("Left_Eye_Yaw", ("eyeyaw", "L")),
    ("Blink_R", ("blink", "R")), ("A", ("a", "")), ("Lips", ("lips", "")), ("Relaxed", ("relaxed", "")),
    ("LowerLip", ("lowerlip", "")), ("jawOpen.001", ("jawopen001", "")), ("Frightened", ("frightened", "")),
])
def test_normalize(name, expected):
    assert normalize(name) == expected


def test_normalize_keeps_every_arkit_side():
    for arkit, live in zip(ARKIT_52, LIVE_LINK_52):
        stem, side = normalize(arkit)
        assert normalize(live) == (stem, side)
        assert side == ("L" if arkit.endswith("Left") else "R" if arkit.endswith("Right") else "")
    assert len({normalize(n) for n in ARKIT_52}) == 52


def test_arkit_and_live_link_names_map_one_to_one():
    for keys in (list(ARKIT_52), list(LIVE_LINK_52)):
        m = auto_match(character("face", ["Basis"] + keys))
        t = table(m)
        assert len(t) == 52 and not m.unmatched_targets
        for arkit, key in zip(ARKIT_52, keys):
            assert t[key] == {arkit: 1.0}
        assert set(m.unmatched_sources) == set(POSE_SOURCES)


def test_ict_facekit():
    m = auto_match(character("ict_head", ICT))
    t = table(m)
    assert t["eyeBlink_L"] == {"eyeBlinkLeft": 1.0} and t["eyeBlink_R"] == {"eyeBlinkRight": 1.0}
    # split channels: both sides fed by the one ARKit channel
    assert t["browInnerUp_L"] == t["browInnerUp_R"] == {"browInnerUp": 1.0}
    assert t["cheekPuff_L"] == t["cheekPuff_R"] == {"cheekPuff": 1.0}
    assert t["mouthLeft"] == {"mouthLeft": 1.0} and t["jawRight"] == {"jawRight": 1.0}
    assert t["eyeLookIn_R"] == {"eyeLookInRight": 1.0}
    assert sorted(k.split(":")[1] for k in m.unmatched_targets) == sorted(
        ["PupilDilate_L", "PupilDilate_R", "cheekRaiser_L", "cheekRaiser_R"])
    assert "tongueOut" in m.unmatched_sources and "browInnerUp" not in m.unmatched_sources
    assert len(t) == len(ICT) - 1 - 4          # everything but Basis and the 4 unmatched


def test_koala_jeeliz_keys():
    m = auto_match(character("koala", KOALA))
    t = table(m)
    assert t["mouthOpen"] == {"jawOpen": 1.0}
    assert t["smileLeft"] == {"mouthSmileLeft": 1.0} and t["smileRight"] == {"mouthSmileRight": 1.0}
    assert t["eyeLeftClose"] == {"eyeBlinkLeft": 1.0} and t["eyeRightClose"] == {"eyeBlinkRight": 1.0}
    assert t["eyeBrowLeftUp"] == {"browOuterUpLeft": 0.5, "browInnerUp": 0.5}
    assert t["eyeBrowRightUp"] == {"browOuterUpRight": 0.5, "browInnerUp": 0.5}
    assert t["eyeBrowLeftDown"] == {"browDownLeft": 1.0}
    assert t["mouthRound"] == {"mouthPucker": 1.0}
    assert t["mouthNasty"] == {"mouthUpperUpLeft": 0.25, "mouthUpperUpRight": 0.25,
                               "noseSneerLeft": 0.25, "noseSneerRight": 0.25}
    assert set(t) == set(KOALA) - {"Basis"} and m.unmatched_targets == []


def test_valid_rocketbox():
    m = auto_match(character("valid", VALID))
    t = {k.removeprefix("h_expressions.").removesuffix("_h"): v for k, v in table(m).items()}
    expected = {
        "LeyeClose": "eyeBlinkLeft", "ReyeClose": "eyeBlinkRight", "MouthOpen": "jawOpen",
        "LsmileClose": "mouthSmileLeft", "LsmileOpen": "mouthSmileLeft", "RsmileOpen": "mouthSmileRight",
        "LbrowUp": "browInnerUp", "RbrowUp": "browInnerUp", "LLbrowUp": "browOuterUpLeft",
        "RRbrowUp": "browOuterUpRight", "LbrowDown": "browDownLeft", "LLbrowDown": "browDownLeft",
        "RRbrowDown": "browDownRight", "Kiss": "mouthPucker", "LlipUp": "mouthUpperUpLeft",
        "LlipDown": "mouthLowerDownLeft", "RlipDown": "mouthLowerDownRight", "Ljaw": "jawLeft", "Rjaw": "jawRight",
        "JawFront": "jawForward", "Lblow": "cheekPuff", "Rblow": "cheekPuff", "Lsquint": "eyeSquintLeft",
        "LeyeOpen": "eyeWideLeft", "Lnostril": "noseSneerLeft", "Rnostril": "noseSneerRight",
        "LmouthSad": "mouthFrownLeft", "RmouthSad": "mouthFrownRight",
    }
    for key, source in expected.items():
        assert t[key] == {source: 1.0}, key
    unmatched = {k.split(":", 1)[1].removeprefix("h_expressions.").removesuffix("_h") for k in m.unmatched_targets}
    # visemes and shapes with no sound ARKit meaning are reported, not guessed
    assert {"AE_AA", "FV", "MPB_Up", "Chew", "Glotis", "LlipSide", "Rdisgust", "Lpityful"} <= unmatched
    assert not unmatched & set(t)
    assert len(t) + len(unmatched) == len(VALID) - 1


def test_sides_never_swapped():
    for keys in (KOALA, VALID, ICT):
        for r in auto_match(character("c", keys)).rows:
            _, target_side = normalize(r.target.split(":", 1)[1])
            _, source_side = normalize(r.source)
            if target_side and source_side:
                assert target_side == source_side, (r.source, r.target)


def test_vrm_and_vroid_presets():
    keys = ["Basis", "Blink", "Blink_L", "Blink_R", "A", "I", "U", "E", "O", "Fcl_EYE_Close_L", "Fcl_EYE_Close",
            "Fcl_MTH_A", "Fcl_BRW_Up", "Fcl_ALL_Angry", "Fcl_EYE_Joy"]
    m = auto_match(character("vroid", keys))
    t = table(m)
    assert t["Blink"] == {"eyeBlinkLeft": 0.5, "eyeBlinkRight": 0.5}
    assert t["Fcl_EYE_Close"] == {"eyeBlinkLeft": 0.5, "eyeBlinkRight": 0.5}
    assert t["Blink_L"] == {"eyeBlinkLeft": 1.0} and t["Blink_R"] == {"eyeBlinkRight": 1.0}
    assert t["Fcl_EYE_Close_L"] == {"eyeBlinkLeft": 1.0}
    assert t["A"] == t["Fcl_MTH_A"] == {"jawOpen": 1.0}
    assert t["Fcl_BRW_Up"] == {"browInnerUp": 1.0}
    assert {k.split(":")[1] for k in m.unmatched_targets} == {"I", "E", "Fcl_ALL_Angry", "Fcl_EYE_Joy"}


def test_robot_emotions_are_reported_not_guessed():
    m = auto_match(character("RobotExpressive", ROBOT))
    assert m.rows == []
    assert [k.split(":")[1] for k in m.unmatched_targets] == ["Angry", "Surprised", "Sad"]
    assert len(m.unmatched_sources) == 52 + len(POSE_SOURCES)
    rep = m.report()
    assert rep["counts"]["unmatched_targets"] == 3 and rep["matched"] == []


def test_basis_is_never_a_target():
    m = auto_match(character("c", ["Basis", "basis", "jawOpen"]))
    assert [r.target for r in m.rows] == ["c:jawOpen"]
    assert not any("asis" in k for k in m.unmatched_targets)


def test_no_fuzzy_matching():
    m = auto_match(character("c", ["Basis", "jawOpn", "eyeBlinkL3ft", "mouthSmileLeft2", "blinky"]))
    assert m.rows == [] and len(m.unmatched_targets) == 4


def test_custom_properties_match_like_shape_keys():
    controls = [Control(PROPERTY, "Rig", "jawOpen", bone="face_ctrl"),
                Control(PROPERTY, "Rig", "mouthSmile_L", bone="face_ctrl"), Control(PROPERTY, "Rig", "unrelated")]
    m = auto_match(Character("rig", controls))
    assert table(m) == {'pose.bones["face_ctrl"]["jawOpen"]': {"jawOpen": 1.0},
                        'pose.bones["face_ctrl"]["mouthSmile_L"]': {"mouthSmileLeft": 1.0}}
    assert m.unmatched_targets == ['Rig:["unrelated"]']


def test_head_and_eye_bones():
    ch = Character("robot", [Control(SHAPE_KEY, "RobotExpressive", k) for k in ROBOT] +
                   [Control(BONE, "RobotArmature", "Head", "rotation_euler[0]")],
                   head_bone="Head", eye_bones=("Eye.R", "Eye.L"), bones=("Head", "Eye.R", "Eye.L", "Neck"))
    m = auto_match(ch)
    rows = {r.source: r for r in m.rows}
    assert set(rows) == set(POSE_SOURCES)
    assert rows["headYaw"].target == 'RobotArmature:pose.bones["Head"].rotation_euler[1]'
    assert rows["headPitch"].target == 'RobotArmature:pose.bones["Head"].rotation_euler[0]'
    assert rows["headRoll"].target == 'RobotArmature:pose.bones["Head"].rotation_euler[2]'
    assert rows["leftEyeYaw"].target == 'RobotArmature:pose.bones["Eye.L"].rotation_euler[1]'
    assert rows["rightEyePitch"].target == 'RobotArmature:pose.bones["Eye.R"].rotation_euler[0]'
    for r in rows.values():
        assert r.clamp_min is None and r.clamp_max is None and r.gain == 1.0
    # no head bone named: pose sources stay unmatched
    m2 = auto_match(character("c", ["jawOpen"]))
    assert set(POSE_SOURCES) <= set(m2.unmatched_sources)
    m3 = auto_match(Character("c", [], head_bone="Head", bones=("Neck",)))
    assert m3.rows == []


def test_preset_round_trip_to_another_object(tmp_path):
    first = character("koala", KOALA)
    m = auto_match(first)
    path = m.save_preset(tmp_path / "koala.mapping.json")
    doc = json.loads(path.read_text())
    assert doc["schema"] == "mimic.mapping" and doc["version"] == 1
    assert all("object" not in r["target"] and "koala" not in json.dumps(r) for r in doc["rows"])

    other = character("tiger", KOALA)          # another Jeeliz animal: same shape-key names
    m2 = load_preset(path, other)
    assert [(r.source, r.target.split(":")[1], r.gain) for r in m2.rows] == \
           [(r.source, r.target.split(":")[1], r.gain) for r in m.rows]
    assert all(r.target.startswith("tiger:") for r in m2.rows)
    assert m2.unmatched_targets == []

    partial = character("lapin", ["Basis", "mouthOpen", "smileLeft"])
    m3 = Mapping.load_preset(path, partial)
    assert {r.target for r in m3.rows} == {"lapin:mouthOpen", "lapin:smileLeft"}
    assert "*:eyeLeftClose" in m3.unmatched_targets and "*:mouthNasty" in m3.unmatched_targets
    assert "eyeBlinkLeft" in m3.unmatched_sources


def test_preset_applies_to_every_mesh_with_the_name(tmp_path):
    m = auto_match(character("face", ["jawOpen"]))
    two = Character("c", [Control(SHAPE_KEY, "face", "jawOpen"), Control(SHAPE_KEY, "teeth", "jawOpen")])
    m2 = Mapping.from_preset(m.to_preset(), two)
    assert sorted(r.target for r in m2.rows) == ["face:jawOpen", "teeth:jawOpen"]
    assert len(Mapping(m2.rows, controls=m2.controls).to_preset()["rows"]) == 1


def test_pose_rows_in_presets(tmp_path):
    ch = Character("r", [], head_bone="Head", bones=("Head",))
    m = auto_match(ch, ["headYaw"])
    doc = m.to_preset()
    assert doc["rows"][0]["target"] == {"kind": "bone", "name": "Head", "channel": "rotation_euler[1]", "bone": ""}
    assert doc["rows"][0]["clamp_min"] is None
    m2 = Mapping.from_preset(doc, Character("arm", [Control(BONE, "Armature2", "Head", "rotation_euler[1]")]))
    assert m2.rows[0].target == 'Armature2:pose.bones["Head"].rotation_euler[1]'
    assert Mapping.from_preset(doc, Character("none", [])).unmatched_targets == \
        ['*:pose.bones["Head"].rotation_euler[1]']


def test_load_preset_errors(tmp_path):
    ch = character("c", ["jawOpen"])
    with pytest.raises(InputError, match="not found"):
        load_preset(tmp_path / "missing.json", ch)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(InputError, match="not a Mimic mapping preset"):
        load_preset(bad, ch)


def test_valid_smile_not_doubled():
    """VALID has LsmileClose and LsmileOpen, both whole smiles: mouthSmileLeft drives the closed one; the
    open one's row is there but disabled, so the enabled gains of each smile source sum to 1 (issue 12)."""
    m = auto_match(character("valid", VALID))
    for side in "LR":
        src = f"mouthSmile{'Left' if side == 'L' else 'Right'}"
        enabled = {r.target.split(":", 1)[1]: r.gain for r in m.rows if r.source == src and r.enabled}
        assert enabled == {f"h_expressions.{side}smileClose_h": 1.0}, enabled
        opened = [r for r in m.rows if r.source == src and r.target.endswith(f"{side}smileOpen_h")]
        assert len(opened) == 1 and not opened[0].enabled
    assert not any(t.endswith("smileOpen_h") for t in m.unmatched_targets)
    # a character with only the open variant still gets it driven
    m = auto_match(character("open", ["Basis", "LsmileOpen", "RsmileOpen"]))
    assert {r.target.split(":", 1)[1] for r in m.rows if r.enabled} == {"LsmileOpen", "RsmileOpen"}


# where each koala key's displacement lies (operators/scene_data.shape_key_sides on koala.blend):
# the Jeeliz brows are named from the viewer's side, eyes and smile from the character's own
KOALA_SIDES = {"smileRight": "R", "smileLeft": "L", "eyeBrowLeftDown": "R", "eyeBrowRightDown": "L",
               "eyeBrowLeftUp": "R", "eyeBrowRightUp": "L", "mouthOpen": "", "mouthRound": "",
               "eyeRightClose": "R", "eyeLeftClose": "L", "mouthNasty": ""}


def test_mirrored_names_follow_geometry():
    """A key named Left that moves the character's right side is fed by the right-side source, and
    the mapping says so (issue 12: Jeeliz brows)."""
    ch = character("koala", KOALA, measured_sides={f"koala:{k}": v for k, v in KOALA_SIDES.items()})
    m = auto_match(ch)
    t = table(m)
    assert t["eyeBrowLeftUp"] == {"browOuterUpRight": 0.5, "browInnerUp": 0.5}
    assert t["eyeBrowRightUp"] == {"browOuterUpLeft": 0.5, "browInnerUp": 0.5}
    assert t["eyeBrowLeftDown"] == {"browDownRight": 1.0} and t["eyeBrowRightDown"] == {"browDownLeft": 1.0}
    # the keys whose names agree with their geometry are untouched
    assert t["eyeLeftClose"] == {"eyeBlinkLeft": 1.0} and t["smileRight"] == {"mouthSmileRight": 1.0}
    assert t["mouthNasty"] == table(auto_match(character("koala", KOALA)))["mouthNasty"]
    assert sorted(m.mirrored) == sorted([
        "koala:eyeBrowLeftDown: named Left, moves the right side: mirrored",
        "koala:eyeBrowRightDown: named Right, moves the left side: mirrored",
        "koala:eyeBrowLeftUp: named Left, moves the right side: mirrored",
        "koala:eyeBrowRightUp: named Right, moves the left side: mirrored"])
    assert m.report()["mirrored"] == m.mirrored
    # without measurements (or with symmetric / matching ones) the names decide, nothing is reported
    assert auto_match(character("koala", KOALA)).mirrored == []
    sym = auto_match(character("koala", KOALA, measured_sides={f"koala:{k}": "" for k in KOALA}))
    assert sym.mirrored == [] and table(sym)["eyeBrowLeftDown"] == {"browDownLeft": 1.0}


def test_mirrored_bone_properties_and_eye_bones():
    """Pose-bone properties take the bone's side; unmeasured object properties keep their name; eye
    bones whose heads sit on the other side are swapped."""
    controls = [Control(PROPERTY, "Rig", "browDown_L", bone="brow_ctrl.R"),   # on a right-side bone
                Control(PROPERTY, "Rig", "eyeBlink_L"),                        # object property: unmeasured
                Control(BONE, "Rig", "eye.L", "rotation_euler[1]"),
                Control(BONE, "Rig", "eye.R", "rotation_euler[1]")]
    prop = 'Rig:pose.bones["brow_ctrl.R"]["browDown_L"]'
    sides = {prop: "R", 'Rig:pose.bones["eye.L"].rotation_euler[1]': "R",
             'Rig:pose.bones["eye.R"].rotation_euler[1]': "L"}
    ch = Character("Rig", controls, eye_bones=("eye.R", "eye.L"), bones=("eye.R", "eye.L"), measured_sides=sides)
    m = auto_match(ch)
    feeds = {}
    for r in m.rows:
        feeds.setdefault(r.target, set()).add(r.source)
    assert feeds[prop] == {"browDownRight"}
    assert feeds['Rig:["eyeBlink_L"]'] == {"eyeBlinkLeft"}
    assert "leftEyeYaw" in feeds['Rig:pose.bones["eye.R"].rotation_euler[1]']
    assert "rightEyeYaw" in feeds['Rig:pose.bones["eye.L"].rotation_euler[1]']
    assert f"{prop}: named Left, moves the right side: mirrored" in m.mirrored
    assert any('eye.L' in n and "moves the right side" in n for n in m.mirrored)
