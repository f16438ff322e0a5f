"""ExprGen on a bone rig without limits, in real bpy: the shared koala's mouth-opening shape key is
replaced by a jaw bone (an Armature modifier, the bone skinned with the key's own displacement as
weights), its location channel declared with a range both ways (``api.set_bone_ranges``), and the
obama track drives it. The method must find by geometry which way opens the mouth; bad
declarations are refused and leave the object as it was."""
from __future__ import annotations

import json

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from support import open_blend  # noqa: E402

from mimic.addon.errors import InputError  # noqa: E402
from mimic.addon.methods.exprgen import features as F  # noqa: E402
from mimic.addon.retarget import core  # noqa: E402
from mimic.operators import api  # noqa: E402
from mimic.operators import character_analysis as ca  # noqa: E402
from mimic.operators.scene_data import BONE_RANGES, describe  # noqa: E402

OPTS = {"samples": 300}


def _co(kb, n: int) -> np.ndarray:
    a = np.empty(n * 3, np.float32)
    kb.data.foreach_get("co", a)
    return a.reshape(-1, 3)


def jaw_koala(characters):
    """The koala with ``mouthOpen`` turned into bone ``jaw`` of armature ``Rig``; returns (object,
    the declaration text, the key's largest displacement)."""
    open_blend(characters / "koala.blend")
    obj = bpy.data.objects["koala"]
    keys = obj.data.shape_keys.key_blocks
    n = len(obj.data.vertices)
    d = _co(keys["mouthOpen"], n) - _co(keys[0], n)
    mag = np.linalg.norm(d, axis=1)
    reach = float(mag.max())
    moved = mag > 0.02 * reach
    direction = (d[moved] * mag[moved, None]).sum(0)
    direction /= np.linalg.norm(direction)
    head = _co(keys[0], n)[moved].mean(0)
    obj.shape_key_remove(keys["mouthOpen"])
    arm_data = bpy.data.armatures.new("Rig")
    rig = bpy.data.objects.new("Rig", arm_data)
    bpy.context.scene.collection.objects.link(rig)
    rig.matrix_world = obj.matrix_world.copy()          # armature space = the mesh's own space
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    bone = arm_data.edit_bones.new("jaw")
    bone.head = head.tolist()
    bone.tail = (head + direction * 4 * reach).tolist()  # the bone's Y axis: the way the key opened the mouth
    bpy.ops.object.mode_set(mode="OBJECT")
    group = obj.vertex_groups.new(name="jaw")
    w = mag / reach
    for i in np.flatnonzero(moved):
        group.add([int(i)], float(w[i]), "REPLACE")
    mod = obj.modifiers.new("Armature", "ARMATURE")
    mod.object = rig
    # no limits on the rig: the declared range goes both ways, beyond what the key did
    return obj, f'Rig:pose.bones["jaw"].location[1]={-1.5 * reach:.6f}:{1.5 * reach:.6f}', reach


def mouth_opening_on_mesh(obj, controls, values, ids) -> np.ndarray:
    pos = ca.evaluate_poses(obj, controls, values.astype(np.float32), ids)
    feats = F.geometric_features(F.character_points(pos))
    return feats[:, F.F_INDEX["mouth_opening"]]


def test_bone_range_declarations_are_checked_and_stored(characters):
    obj, spec, _ = jaw_koala(characters)
    before = dict(obj.items())
    bad = {
        'Nope:pose.bones["jaw"].location[1]=-0.1:0.1': "not an armature",
        'Rig:pose.bones["chin"].location[1]=-0.1:0.1': "bone 'chin' not found",
        'Rig:pose.bones["jaw"].location[1]=0.01:0.1': "rest value 0 must lie within",
        'Rig:pose.bones["jaw"].rotation_quaternion[0]=-1:1': "is not one of",
        'Rig:jaw.location[1]=-1:1': "is not of the form",
    }
    for text, match in bad.items():
        with pytest.raises(InputError, match=match):
            api.set_bone_ranges(obj, [spec, text])
        assert dict(obj.items()) == before, text            # nothing written
    with pytest.raises(InputError, match="declared twice"):
        api.set_bone_ranges(obj, [spec, spec])
    other = bpy.data.objects.new("Other", bpy.data.armatures.new("Other"))
    bpy.context.scene.collection.objects.link(other)
    with pytest.raises(InputError, match="does not deform 'koala'"):
        api.set_bone_ranges(obj, ['Other:pose.bones["jaw"].location[1]=-0.1:0.1'])
    assert BONE_RANGES not in obj

    stored = api.set_bone_ranges(obj, [spec])
    assert api.bone_ranges(obj) == stored == json.loads(obj[BONE_RANGES])
    character = describe(obj)
    key = 'Rig:pose.bones["jaw"].location[1]'
    assert character.declared_bones == (key,)
    assert key in [c.key for c in ca.expression_controls(character)]
    assert api.set_bone_ranges(obj, []) == [] and BONE_RANGES not in obj
    assert key not in [c.key for c in ca.expression_controls(describe(obj))]


def test_exprgen_drives_a_jaw_bone_by_what_it_does(characters, obama_tracks, tmp_path):
    obj, spec, reach = jaw_koala(characters)
    api.set_bone_ranges(obj, [spec])
    key = 'Rig:pose.bones["jaw"].location[1]'
    _, character, built = api.prepare("koala", method="exprgen", method_options=OPTS, cache_dir=tmp_path)
    assert key in built.library.keys
    # the forward model read what the bone does: moving it along +Y opens the mouth
    assert built.build_report["exprgen"]["controls"][key].startswith("mouth_opening +"), \
        built.build_report["exprgen"]["controls"][key]
    report = api.retarget(obama_tracks, "koala", method="exprgen", method_options=OPTS, built=built)
    assert key in report["channels_keyed"]
    rig = bpy.data.objects["Rig"]
    assert rig.animation_data is not None and rig.animation_data.action is not None
    ad = rig.animation_data
    fc = next(f for layer in ad.action.layers for strip in layer.strips
              for f in strip.channelbag(ad.action_slot).fcurves if f.data_path == 'pose.bones["jaw"].location'
              and f.array_index == 1)
    co = np.empty(2 * len(fc.keyframe_points), np.float32)
    fc.keyframe_points.foreach_get("co", co)
    jaw = co.reshape(-1, 2)[:, 1]
    assert np.isfinite(jaw).all() and jaw.min() >= -1.5 * reach - 1e-6 and jaw.max() <= 1.5 * reach + 1e-6
    assert jaw.std() > 0.05 * reach                     # it moves with the talking
    # per tracked frame: the human's mouth opening vs the bone's value (the solve the bake keyed)
    track = obama_tracks.main_track()
    channels, present = core.source_values(obama_tracks, track)
    src = core.Source(obama_tracks, track, channels, present)
    human = F.geometric_features(F.human_points(src.landmarks()))[:, F.F_INDEX["mouth_opening"]]
    sol = core.solve_track(built, obama_tracks, track, core.RetargetOptions(method="exprgen"))
    col = [c.key for c in sol.controls].index(key)
    value = sol.values[:, col]
    ok = np.isfinite(human) & np.isfinite(value)
    assert ok.sum() > 40
    r_human = float(np.corrcoef(human[ok], value[ok])[0, 1])
    # and the mesh: the bone's value is how far the mesh's mouth opens (the sign found by geometry)
    controls = [c for c in character.controls if c.key == key]
    mesh_open = mouth_opening_on_mesh(obj, controls, value[ok][:, None], built.library.landmark_ids)
    r_mesh = float(np.corrcoef(human[ok], mesh_open)[0, 1])
    print(f"jaw bone: r with the human's mouth opening {r_human:.3f}; mesh mouth opening r {r_mesh:.3f}")
    assert r_human > 0.8, r_human
    assert r_mesh > 0.8, r_mesh


def test_changed_bone_range_rebuilds_the_library(characters, tmp_path):
    obj, spec, reach = jaw_koala(characters)
    api.set_bone_ranges(obj, [spec])
    lib1, path1 = api.pose_library(obj, cache_dir=tmp_path, samples=20)
    lib2, path2 = api.pose_library(obj, cache_dir=tmp_path, samples=20)
    assert path1 == path2
    api.set_bone_ranges(obj, [spec.rsplit("=", 1)[0] + f"={-reach:.6f}:{2 * reach:.6f}"])
    lib3, path3 = api.pose_library(obj, cache_dir=tmp_path, samples=20)
    assert path3 != path1
    j = lib3.keys.index('Rig:pose.bones["jaw"].location[1]')
    assert lib3.values[:, j].max() == pytest.approx(2 * reach, rel=1e-4)
    assert lib3.values[0, j] == 0.0                     # the neutral pose: the rig at rest
