"""Retargeting onto the shared characters in real bpy: mapping coverage, exact curves, resampling,
head bone, custom-property controls, cancel, undo, headless CLI."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from support import ROOT, SHARED, need, open_blend  # noqa: E402

import mimic  # noqa: E402
from mimic.addon.retarget import filters  # noqa: E402
from mimic.addon.channels import INDEX  # noqa: E402


def channelbag_fcurves(owner):
    ad = owner.animation_data
    assert ad is not None and ad.action is not None
    action = ad.action
    if hasattr(action, "slots"):
        for layer in action.layers:
            for strip in layer.strips:
                bag = strip.channelbag(ad.action_slot)
                if bag is not None:
                    return list(bag.fcurves)
        return []
    return list(action.fcurves)


def fcurve(owner, path, index=0):
    for fc in channelbag_fcurves(owner):
        if fc.data_path == path and fc.array_index == index:
            return fc
    raise AssertionError(f"no F-Curve {path}[{index}]")


def keys_of(fc) -> np.ndarray:
    co = np.empty(2 * len(fc.keyframe_points), np.float32)
    fc.keyframe_points.foreach_get("co", co)
    return co.reshape(-1, 2)


def test_ict_head_from_obama(characters, obama_tracks):
    open_blend(characters / "ict_head.blend")
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 25, 1.0
    report = mimic.api.retarget(obama_tracks, "ict_head", calibrate="none")
    key = bpy.data.objects["ict_head"].data.shape_keys
    names = {kb.name for kb in key.key_blocks}
    # every ARKit channel that exists on the target is mapped, both halves of a split channel included
    keyed = {k.split(":", 1)[1] for k in report["channels_keyed"]}
    for n in ("jawOpen", "eyeBlink_L", "eyeBlink_R", "browInnerUp_L", "browInnerUp_R", "cheekPuff_L",
              "cheekPuff_R", "mouthSmile_L", "mouthSmile_R", "noseSneer_L", "mouthClose"):
        assert n in names and n in keyed, n
    arkit_like = names - {"Basis", "PupilDilate_L", "PupilDilate_R", "cheekRaiser_L", "cheekRaiser_R"}
    assert arkit_like <= keyed, sorted(arkit_like - keyed)
    # the baked jawOpen curve equals the filtered track, one key per video frame
    main = obama_tracks.main_track()
    raw = obama_tracks.dense(main)["coefficients"][:, [INDEX["jawOpen"]]].astype(np.float64)
    expected = filters.smooth(raw, obama_tracks.times, ["jawOpen"], method="oneeuro")[:, 0]
    k = keys_of(fcurve(key, 'key_blocks["jawOpen"].value'))
    assert len(k) == obama_tracks.frame_count == 55
    np.testing.assert_allclose(k[:, 0], scene.frame_start + np.arange(55))
    np.testing.assert_allclose(k[:, 1], expected, atol=1e-4)
    assert report["frames_keyed"] == 55 and report["frames_without_face"] == []
    assert report["actions"] and all(a.startswith("obama") for a in report["actions"])

    # a second run at scene fps 24 resamples the same filtered track
    scene.render.fps = 24
    mimic.api.retarget(obama_tracks, "ict_head")
    k24 = keys_of(fcurve(key, 'key_blocks["jawOpen"].value'))
    t = (k24[:, 0] - scene.frame_start) / 24.0
    assert len(k24) == int(np.floor(obama_tracks.times[-1] * 24 + 1e-9)) + 1
    np.testing.assert_allclose(k24[:, 1], np.interp(t, obama_tracks.times, expected), atol=1e-4)
    # the first bake's action is still there, untouched
    assert len([a for a in bpy.data.actions if a.name.startswith("obama_ict_head")]) == 2


def test_key_reduction_within_tolerance(characters, obama_tracks):
    open_blend(characters / "ict_head.blend")
    scene = bpy.context.scene
    scene.render.fps = 25
    full = mimic.api.retarget(obama_tracks, "ict_head")
    key = bpy.data.objects["ict_head"].data.shape_keys
    dense = keys_of(fcurve(key, 'key_blocks["jawOpen"].value'))
    reduced = mimic.api.retarget(obama_tracks, "ict_head", reduce=0.02)
    fc = fcurve(key, 'key_blocks["jawOpen"].value')
    assert len(fc.keyframe_points) < len(dense)
    err = max(abs(fc.evaluate(f) - v) for f, v in dense)
    assert err <= 0.02 + 1e-6
    assert reduced["keys"] < full["keys"]


def test_koala_jeeliz_names(characters, obama_tracks):
    open_blend(characters / "koala.blend")
    obj = next(o for o in bpy.data.objects if o.type == "MESH")
    report = mimic.api.retarget(obama_tracks, obj.name)
    keyed = {k.split(":", 1)[1] for k in report["channels_keyed"]}
    for n in ("mouthOpen", "smileLeft", "smileRight", "eyeLeftClose", "eyeRightClose", "eyeBrowLeftUp",
              "eyeBrowRightUp"):
        assert n in keyed, (n, sorted(keyed))
    # channels with no counterpart are reported, not guessed
    assert "tongueOut" in report["unmatched_channels"]
    assert "cheekPuff" in report["unmatched_channels"]
    # sides are never swapped
    rows = {(r["source"], r["target"].split(":", 1)[1]) for r in report["mapping"]}
    assert ("eyeBlinkLeft", "eyeLeftClose") in rows and ("eyeBlinkRight", "eyeRightClose") in rows
    assert ("eyeBlinkLeft", "eyeRightClose") not in rows


def test_robot_head_bone_and_custom_property(characters, obama_tracks):
    open_blend(characters / "robot_expressive.blend")
    bpy.context.scene.render.fps = 25
    arm = bpy.data.objects["RobotArmature"]
    arm.pose.bones["Head"]["jawOpen"] = 0.0          # a rig control: a custom property on a control bone
    arm.pose.bones["Head"].id_properties_ui("jawOpen").update(min=0.0, max=1.0)
    report = mimic.api.retarget(obama_tracks, "RobotArmature")
    q = np.array([keys_of(fcurve(arm, 'pose.bones["Head"].rotation_quaternion', i))[:, 1] for i in range(4)]).T
    assert q.shape == (55, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-5)
    # the head turns: obama looks to his right (yaw < 0) through the clip, so the head bone is rotated
    main = obama_tracks.main_track()
    angle = 2 * np.degrees(np.arccos(np.clip(np.abs(q[:, 0]), 0, 1)))
    assert np.median(angle) > 10 and np.median(np.degrees(np.abs(main.rotation[:, 0]))) > 10
    # evaluate the posed rig: the head's forward axis turns towards the character's right (-X) like obama's
    bpy.context.scene.frame_set(bpy.context.scene.frame_start + 20)
    bpy.context.view_layer.update()
    head = arm.pose.bones["Head"]
    rest = np.array(arm.data.bones["Head"].matrix_local.to_3x3())
    posed = np.array(head.matrix.to_3x3())
    fwd_rest = np.array([0.0, -1.0, 0.0])
    fwd = posed @ rest.T @ fwd_rest
    assert fwd[0] < -0.1, fwd
    # the custom property control is keyed from jawOpen
    prop = keys_of(fcurve(arm, 'pose.bones["Head"]["jawOpen"]'))
    assert len(prop) == 55 and prop[:, 1].max() > 0.05
    assert any("jawOpen" in k for k in report["channels_keyed"])


def test_cancel_mid_bake_leaves_nothing(characters, obama_tracks):
    open_blend(characters / "ict_head.blend")
    before = {a.name for a in bpy.data.actions}
    calls = {"n": 0}

    def cancel():
        calls["n"] += 1
        return calls["n"] >= 5

    report = mimic.api.retarget(obama_tracks, "ict_head", cancel=cancel)
    assert report["cancelled"]
    assert {a.name for a in bpy.data.actions} == before
    key = bpy.data.objects["ict_head"].data.shape_keys
    assert key.animation_data is None or key.animation_data.action is None


def test_undo_after_bake_restores_scene(characters, obama_tracks):
    open_blend(characters / "ict_head.blend")
    bpy.ops.ed.undo_push(message="before bake")
    before = {a.name for a in bpy.data.actions}
    mimic.api.retarget(obama_tracks, "ict_head")
    bpy.ops.ed.undo_push(message="Mimic bake")
    assert {a.name for a in bpy.data.actions} != before
    bpy.ops.ed.undo()
    assert {a.name for a in bpy.data.actions} == before
    key = bpy.data.objects["ict_head"].data.shape_keys
    assert key.animation_data is None or key.animation_data.action is None


def run_cli(*args):
    return subprocess.run([sys.executable, str(ROOT / "cli.py"), "retarget", *args], capture_output=True, text=True,
                          timeout=600)


def test_cli_retarget_from_tracks_and_csv(tmp_path, characters, media, obama_tracks):
    from mimic.addon.io import livelink
    from mimic.addon import save_tracks
    tracks_json = save_tracks(obama_tracks, tmp_path / "obama.json")
    out, rep = tmp_path / "out.blend", tmp_path / "report.json"
    proc = run_cli("--blend", str(characters / "koala.blend"), "--tracks", str(tracks_json), "--target", "koala",
                   "--calibrate", "auto", "--reduce", "0.01", "--out", str(out), "--report", str(rep))
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(rep.read_text())
    assert doc["schema"] == "mimic.retarget-report" and doc["version"] == 1
    t = doc["targets"][0]
    # koala.blend's scene runs at 24 fps: the 55 frames at 25 fps span 52 scene frames
    assert doc["scene_fps"] == 24 and doc["source_fps"] == 25
    assert t["target"] == "koala" and t["frames_keyed"] == 52 and t["unmatched_channels"]
    assert "neutral_frame" in t
    assert out.exists()
    # Live Link CSV in, same character
    csv = tmp_path / "obama.csv"
    livelink.write_track_csv(csv, obama_tracks.fps, obama_tracks.dense(obama_tracks.main_track()))
    proc = run_cli("--blend", str(characters / "koala.blend"), "--tracks", str(csv), "--target", "koala",
                   "--out", str(tmp_path / "csv.blend"))
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("case", ["missing_object", "no_mappable", "bad_video", "no_face", "missing_blend"])
def test_cli_retarget_errors(tmp_path, characters, case):
    out = tmp_path / "out.blend"
    blank = tmp_path / "blank.png"
    import cv2
    cv2.imwrite(str(blank), np.full((64, 64, 3), 128, np.uint8))
    bad = tmp_path / "bad.mp4"
    bad.write_text("not a video")
    args = {
        "missing_object": ["--blend", str(characters / "koala.blend"), "--video", str(blank), "--target", "nope"],
        "no_mappable": ["--blend", str(characters / "robot_expressive.blend"), "--video", str(blank),
                        "--target", "RobotExpressive"],
        "bad_video": ["--blend", str(characters / "koala.blend"), "--video", str(bad), "--target", "koala"],
        "no_face": ["--blend", str(characters / "koala.blend"), "--video", str(blank), "--target", "koala"],
        "missing_blend": ["--blend", str(tmp_path / "none.blend"), "--video", str(blank), "--target", "koala"],
    }[case]
    proc = run_cli(*args, "--out", str(out))
    assert proc.returncode == 2, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("error: ") and "Traceback" not in proc.stderr
    words = {"missing_object": "nope", "no_mappable": "no mappable", "bad_video": "bad.mp4",
             "no_face": "no face", "missing_blend": "none.blend"}[case]
    assert words in last.lower() or words in last, last
    assert not out.exists()


def test_docs_pipeline_example_runs(tmp_path, characters, media):
    clips = tmp_path / "clips"
    clips.mkdir()
    (clips / "obama.mp4").symlink_to(media / "obama.mp4")
    proc = subprocess.run([sys.executable, str(ROOT / "docs" / "examples" / "batch_retarget.py"),
                           str(characters / "koala.blend"), "koala", str(clips), str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    report = json.loads((tmp_path / "out" / "obama.json").read_text())
    assert report["frames_keyed"] > 50 and "neutral_frame" in report
    assert (tmp_path / "out" / "obama.blend").exists()


def test_head_rotation_onto_an_object(characters, obama_tracks):
    open_blend(characters / "ict_head.blend")
    bpy.context.scene.render.fps = 25
    obj = bpy.data.objects["ict_head"]
    obj.rotation_mode = "XYZ"
    report = mimic.api.retarget(obama_tracks, "ict_head", head_object="ict_head")
    eul = np.array([keys_of(fcurve(obj, "rotation_euler", i))[:, 1] for i in range(3)]).T
    assert eul.shape == (55, 3) and any("rotation_euler" in k for k in report["channels_keyed"])
    bpy.context.scene.frame_set(bpy.context.scene.frame_start + 20)
    fwd = np.array(obj.matrix_world.to_3x3()) @ np.array([0.0, -1.0, 0.0])
    assert fwd[0] < -0.1, fwd      # obama turns to his right: so does the character (towards -X)
