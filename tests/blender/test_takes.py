"""Takes, several targets, head object (issue 12, "Takes, rigs, targets"), in real bpy.

Each bake is a named take in the NLA (one track per take on each animated datablock, the newest solo
and active), ``replace`` overwrites a take, a cancelled or failed bake leaves the NLA as it was; one
unusable target among several is skipped (CLI, API, sidebar); the sidebar's per-target Head Object
drives a mesh's own rotation, into an action named ``…_object``.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from support import ROOT, SHARED, need  # noqa: E402

import mimic  # noqa: E402
from mimic.operators import takes  # noqa: E402




def koala(characters):
    bpy.ops.wm.open_mainfile(filepath=str(characters / "koala.blend"))
    obj = bpy.data.objects["koala"]
    return obj, obj.data.shape_keys


def evaluated(key, name, frame):
    bpy.context.scene.frame_set(frame)
    return key.key_blocks[name].value


def test_two_bakes_two_takes_switch_and_replace(characters, obama_tracks):
    obj, key = koala(characters)
    first = mimic.api.retarget(obama_tracks, "koala", take="first")
    second = mimic.api.retarget(obama_tracks, "koala", take="second", frame_offset=10)
    assert first["take"] == "first" and second["take"] == "second"
    ad = key.animation_data
    assert [t.name for t in ad.nla_tracks] == ["first", "second"]          # one track per take
    assert [[s.name for s in t.strips] for t in ad.nla_tracks] == [["first"], ["second"]]
    assert mimic.api.takes("koala") == ["first", "second"]
    # the newest take is active: its track solo, its action the active one (with its slot on the strip)
    assert ad.nla_tracks["second"].is_solo and not ad.nla_tracks["first"].is_solo
    assert ad.action.name == "obama_koala_shapes second" and ad.action["mimic_take"] == "second"
    strip = ad.nla_tracks["second"].strips[0]
    assert strip.action == ad.action and strip.action_slot == ad.action_slot
    assert not any(".00" in a.name for a in bpy.data.actions if "mimic_take" in a)
    # switching: the solo track decides what plays
    frames = range(bpy.context.scene.frame_start, bpy.context.scene.frame_start + 50, 3)
    names = [k.split(":")[1] for k in first["channels_keyed"]]
    playing = lambda: np.array([[evaluated(key, n, f) for n in names] for f in frames])    # noqa: E731
    v_second = playing()
    mimic.api.use_take("koala", "first")
    v_first = playing()
    assert np.abs(v_first - v_second).max() > 0.1
    assert ad.nla_tracks["first"].is_solo and ad.action["mimic_take"] == "first"
    ad.nla_tracks["second"].is_solo = True                                  # the star in the NLA editor
    np.testing.assert_allclose(playing(), v_second, atol=1e-5)
    # replace: still two takes, the replaced one has the new keys, the old action is gone
    mimic.api.use_take("koala", "first")
    old_action = ad.nla_tracks["first"].strips[0].action.name
    rep = mimic.api.retarget(obama_tracks, "koala", take="first", replace=True,
                             frame_offset=10)
    assert rep["take"] == "first" and [t.name for t in ad.nla_tracks] == ["first", "second"]
    assert [s.name for s in ad.nla_tracks["first"].strips] == ["first"]
    np.testing.assert_allclose(playing(), v_second, atol=1e-5)            # take "first" now as "second"
    assert sum("mimic_take" in a for a in bpy.data.actions) == 2 and old_action in bpy.data.actions
    assert bpy.data.actions[old_action] == ad.nla_tracks["first"].strips[0].action     # the new one, same name
    # replace without a name: the current take; a default name: clip + date and time
    rep = mimic.api.retarget(obama_tracks, "koala", replace=True)
    assert rep["take"] == "first" and len(ad.nla_tracks) == 2
    rep = mimic.api.retarget(obama_tracks, "koala")
    assert rep["take"].startswith("obama 20") and len(ad.nla_tracks) == 3
    assert rep["actions"] == ["obama_koala_shapes" + rep["take"][len("obama"):]]


def test_cancelled_or_failed_bake_leaves_the_nla_unchanged(characters, obama_tracks, monkeypatch):
    obj, key = koala(characters)
    mimic.api.retarget(obama_tracks, "koala", take="A")
    mimic.api.retarget(obama_tracks, "koala", take="B")
    mimic.api.use_take("koala", "A")
    before = takes.snapshot(key), sorted(a.name for a in bpy.data.actions)
    calls = {"n": 0}

    def cancel():
        calls["n"] += 1
        return calls["n"] >= 3

    for replace in (False, True):
        calls["n"] = 0
        rep = mimic.api.retarget(obama_tracks, "koala", take="A", replace=replace, cancel=cancel)
        assert rep["cancelled"] and rep["take"] is None
        assert (takes.snapshot(key), sorted(a.name for a in bpy.data.actions)) == before
    # a failure while the take is placed (after the keys): everything reverted, NLA included
    real = takes.TakeLog.finish

    def broken(self):
        real(self)
        raise RuntimeError("disk full")

    monkeypatch.setattr(takes.TakeLog, "finish", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        mimic.api.retarget(obama_tracks, "koala", take="A")
    assert (takes.snapshot(key), sorted(a.name for a in bpy.data.actions)) == before
    # a replacing take placed beside the old one, then a failure before the old track goes
    monkeypatch.setattr(takes.TakeLog, "finish", lambda self: (_ for _ in ()).throw(RuntimeError("boom")))
    with pytest.raises(RuntimeError, match="boom"):
        mimic.api.retarget(obama_tracks, "koala", take="A", replace=True)
    assert (takes.snapshot(key), sorted(a.name for a in bpy.data.actions)) == before


def run_cli(*args):
    return subprocess.run([sys.executable, str(ROOT / "cli.py"), *args], capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def obama_json(tmp_path_factory, media, models_dir):
    out = tmp_path_factory.mktemp("obama") / "T.json"
    proc = run_cli("track", str(media / "obama.mp4"), "--out", str(out), "--quiet")
    assert proc.returncode == 0, proc.stderr
    return out


def test_cli_unusable_target_is_skipped_and_takes_named(tmp_path, characters, obama_json):
    robot = str(characters / "robot_expressive.blend")
    out, rep = tmp_path / "out.blend", tmp_path / "r.json"
    proc = run_cli("retarget", "--blend", robot, "--tracks", str(obama_json), "--target", "RobotArmature",
                   "--target", "RobotExpressive", "--take", "Take 1", "--no-audio", "--out", str(out),
                   "--report", str(rep))
    assert proc.returncode == 0, proc.stderr
    assert "warning: skipped RobotExpressive" in proc.stderr
    doc = json.loads(rep.read_text())
    assert [t["target"] for t in doc["targets"]] == ["RobotArmature"]
    assert [s["target"] for s in doc["skipped"]] == ["RobotExpressive"]
    assert "no mappable" in doc["skipped"][0]["reason"].lower()
    assert doc["targets"][0]["take"] == "Take 1" and out.exists()
    # only unusable targets: exit 2, nothing written
    out2 = tmp_path / "none.blend"
    proc = run_cli("retarget", "--blend", robot, "--tracks", str(obama_json), "--target", "RobotExpressive",
                   "--target", "nope", "--out", str(out2))
    assert proc.returncode == 2 and not out2.exists()
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("error: nothing could be baked") and "RobotExpressive" in last and "nope" in last
    # --replace-take on the saved file: still one take track
    proc = run_cli("retarget", "--blend", str(out), "--tracks", str(obama_json), "--target", "RobotArmature",
                   "--take", "Take 1", "--replace-take", "--no-audio", "--out", str(tmp_path / "again.blend"))
    assert proc.returncode == 0, proc.stderr
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "again.blend"))
    assert [t.name for t in bpy.data.objects["RobotArmature"].animation_data.nla_tracks] == ["Take 1"]


def test_api_retarget_many_skips_unusable(characters, obama_tracks):
    bpy.ops.wm.open_mainfile(filepath=str(characters / "robot_expressive.blend"))
    with pytest.warns(UserWarning, match="skipped RobotExpressive"):
        reports = mimic.api.retarget_many(obama_tracks, [(None, "RobotArmature"), (None, "RobotExpressive")])
    assert reports[0]["channels_keyed"] and "no mappable" in reports[1]["skipped"].lower()
    with pytest.raises(mimic.addon.errors.InputError, match="nothing could be baked"), pytest.warns(UserWarning):
        mimic.api.retarget_many(obama_tracks, [(None, "RobotExpressive"), (None, "nope")])


@pytest.fixture
def registered():
    mimic.register()
    yield
    mimic.unregister()
    from mimic.operators import state
    state.forget_all()


def sidebar_target(scene, obj):
    item = scene.mimic.targets.add()
    item.object = obj
    return item


def test_sidebar_skips_unusable_target_and_head_object(characters, obama_tracks, registered):
    from mimic.operators import state
    from mimic.operators.bake_ops import BakeJob
    bpy.ops.wm.open_mainfile(filepath=str(characters / "robot_expressive.blend"))
    scene = bpy.context.scene
    state.remember(scene, obama_tracks)
    sidebar_target(scene, bpy.data.objects["RobotArmature"])
    sidebar_target(scene, bpy.data.objects["RobotExpressive"])
    job = BakeJob.from_scene(scene).run()
    assert [p.target for p in job.plans] == ["RobotArmature"]
    assert [n for n, _ in job.skipped] == ["RobotExpressive"] and "skipped RobotExpressive" in job.summary()
    assert bpy.ops.mimic.bake() == {"FINISHED"}
    assert "skipped RobotExpressive" in scene.mimic.status
    scene.mimic.targets[0].enabled = False
    with pytest.raises(RuntimeError, match="no mappable"):
        bpy.ops.mimic.bake()
    # Head Object: a mesh-only head gets head rotation from the sidebar, in an action named ..._object
    bpy.ops.wm.open_mainfile(filepath=str(characters / "koala.blend"))
    scene = bpy.context.scene
    state.remember(scene, obama_tracks)
    obj = bpy.data.objects["koala"]
    obj.rotation_mode = "XYZ"
    item = sidebar_target(scene, obj)
    item.head_object = obj
    scene.mimic.take_name = "UI take"
    assert bpy.ops.mimic.bake() == {"FINISHED"}
    ad = obj.animation_data
    assert ad.action.name == "obama_koala_object UI take" and [t.name for t in ad.nla_tracks] == ["UI take"]
    paths = {fc.data_path for fc in ad.action.layers[0].strips[0].channelbag(ad.action_slot).fcurves}
    assert paths == {"rotation_euler"}
    key_ad = obj.data.shape_keys.animation_data
    assert key_ad.action.name == "obama_koala_shapes UI take"
    scene.mimic.replace_take = True
    assert bpy.ops.mimic.bake() == {"FINISHED"}
    assert [t.name for t in ad.nla_tracks] == ["UI take"] and [t.name for t in key_ad.nla_tracks] == ["UI take"]
    # with rows made by Auto-match the head object's rows are there too
    assert bpy.ops.mimic.automap() == {"FINISHED"}
    assert any("rotation_euler" in r.target for r in item.rows)
    np.testing.assert_array_less(0, len(ad.action.layers[0].strips[0].channelbag(ad.action_slot).fcurves))
