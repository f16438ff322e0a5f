"""Sides by geometry on the Jeeliz characters (issue 12): their brow keys are named from the viewer's
side, so the actor's left brow must drive the key that moves the character's own left (+X) brow."""
from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from support import SHARED, need  # noqa: E402

import mimic  # noqa: E402
from mimic.addon.channels import INDEX  # noqa: E402

JEELIZ = ("koala", "lapin", "tiger", "kangaroo")
BROWS = ("eyeBrowLeftUp", "eyeBrowRightUp", "eyeBrowLeftDown", "eyeBrowRightDown")


def _open(name):
    path = need(SHARED / "characters" / f"{name}.blend", "the shared test characters")
    bpy.ops.wm.open_mainfile(filepath=str(path))
    return bpy.data.objects[name]


def _plus_x_share(obj, key_name) -> float:
    """Share of a key's displacement on the +X half (measured here, independently of the add-on)."""
    keys = obj.data.shape_keys
    n = len(obj.data.vertices)
    ref, co = np.empty(3 * n, np.float32), np.empty(3 * n, np.float32)
    keys.reference_key.data.foreach_get("co", ref)
    keys.key_blocks[key_name].data.foreach_get("co", co)
    ref, co = ref.reshape(n, 3), co.reshape(n, 3)
    d = np.linalg.norm(co - ref, axis=1)
    return float(d[ref[:, 0] > 0].sum() / d.sum())


@pytest.mark.parametrize("name", JEELIZ)
def test_jeeliz_brows_measured_mirrored(name):
    from mimic.operators.scene_data import describe
    from mimic.addon.methods.arkit.naming import auto_match
    obj = _open(name)
    ch = describe(obj)
    sides = {k.split(":", 1)[1]: v for k, v in ch.measured_sides.items()}
    assert sides["eyeLeftClose"] == "L" and sides["smileLeft"] == "L" and sides["eyeRightClose"] == "R"
    assert sides["eyeBrowLeftUp"] == sides["eyeBrowLeftDown"] == "R"
    assert sides["eyeBrowRightUp"] == sides["eyeBrowRightDown"] == "L"
    assert sides["mouthOpen"] == ""
    mirrored = auto_match(ch).mirrored
    assert sorted(n.split(":")[1] for n in mirrored) == sorted(BROWS)
    assert f"{name}:eyeBrowLeftUp: named Left, moves the right side: mirrored" in mirrored


def test_koala_left_brow_drives_plus_x_brow(obama_tracks):
    obj = _open("koala")
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 25, 1.0
    plus_x = [k for k in ("eyeBrowLeftUp", "eyeBrowRightUp") if _plus_x_share(obj, k) > 0.9]
    assert plus_x == ["eyeBrowRightUp"]          # the data: "Right" is the character's left
    report = mimic.api.retarget(obama_tracks, "koala", calibrate="none", filter="none")
    feeds = {}
    for row in report["mapping"]:
        feeds.setdefault(row["target"].split(":", 1)[1], set()).add(row["source"])
    assert feeds["eyeBrowRightUp"] == {"browOuterUpLeft", "browInnerUp"}
    assert feeds["eyeBrowLeftUp"] == {"browOuterUpRight", "browInnerUp"}
    assert feeds["eyeBrowRightDown"] == {"browDownLeft"} and feeds["eyeBrowLeftDown"] == {"browDownRight"}
    assert feeds["eyeLeftClose"] == {"eyeBlinkLeft"}
    assert "koala:eyeBrowRightUp: named Right, moves the left side: mirrored" in report["mirrored"]
    # the baked +X brow curve is the actor's left brow signal
    coeffs = obama_tracks.dense(obama_tracks.main_track())["coefficients"].astype(np.float64)
    expected = np.clip(0.5 * coeffs[:, INDEX["browOuterUpLeft"]] + 0.5 * coeffs[:, INDEX["browInnerUp"]], 0, 1)
    action = obj.data.shape_keys.animation_data.action
    fcurves = ([fc for layer in action.layers for strip in layer.strips
                for fc in strip.channelbag(obj.data.shape_keys.animation_data.action_slot).fcurves]
               if hasattr(action, "slots") else list(action.fcurves))
    fc = next(f for f in fcurves if f.data_path == 'key_blocks["eyeBrowRightUp"].value')
    got = np.array([fc.evaluate(scene.frame_start + i) for i in range(len(expected))])
    np.testing.assert_allclose(got, expected, atol=1e-4)


def test_sidebar_automap_shows_mirrored_keys():
    """Auto-match in the sidebar keeps the mirrored notes with the rows and the Mapping panel lists them."""
    from test_blender_ui import draw_all
    from mimic.operators import convert, state
    _open("koala")
    mimic.register()
    try:
        scene = bpy.context.scene
        obj = bpy.data.objects["koala"]
        bpy.context.view_layer.objects.active = obj
        obj.select_set(True)
        assert bpy.ops.mimic.target_add() == {"FINISHED"}
        assert bpy.ops.mimic.automap() == {"FINISHED"}
        item = scene.mimic.targets[0]
        notes = [n.name for n in item.mirrored]
        assert "koala:eyeBrowLeftUp: named Left, moves the right side: mirrored" in notes and len(notes) == 4
        assert "4 named for the other side (matched by geometry)" in scene.mimic.status
        feeds = {(r.source, r.target) for r in item.rows}
        assert ("browOuterUpLeft", "koala:eyeBrowRightUp") in feeds
        assert convert.mapping_from_rows(item, mimic.operators.scene_data.describe(obj)).mirrored == notes
        calls = draw_all(bpy.context)
        assert ("label", "eyeBrowLeftUp: named Left, moves the right side: mirrored") in calls
    finally:
        mimic.unregister()
        state.forget_all()
