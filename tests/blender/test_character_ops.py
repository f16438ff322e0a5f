"""The Character panel's operators in real bpy on the koala: build the pose library (execute and
the modal stepped by hand, Esc leaving no file), set a landmark from the vertex selected in Edit
Mode (and the library using it), find / show landmarks, train, the panel drawing primaries and
their C-MLP secondaries, and bad input leaving the scene as it was."""
from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

bpy = pytest.importorskip("bpy", reason="bpy (Blender as a Python module) is not installed in this Python")

import mimic  # noqa: E402
from support import SHARED, need  # noqa: E402
from test_blender_ui import ESC, TIMER, FakeOperator, draw_all, koala_target  # noqa: E402

from mimic.addon.methods.exprgen import library as lib  # noqa: E402

GIVEN = {"eye_outer_left": 309, "eye_outer_right": 1577, "nose_tip": 285, "lip_upper": 1547, "lip_lower": 1398,
         "chin": 1495, "mouth_corner_left": 123, "mouth_corner_right": 1468}
# all 20, as found automatically on koala's front render (cli.py character landmarks)
KOALA = {**GIVEN, "brow_inner_left": 394, "brow_inner_right": 1660, "brow_outer_left": 448, "brow_outer_right": 1711,
         "eyelid_upper_left": 8, "eyelid_upper_right": 1302, "eyelid_lower_left": 323, "eyelid_lower_right": 1588,
         "eye_inner_left": 73, "eye_inner_right": 1356, "nostril_left": 488, "nostril_right": 1337}


@pytest.fixture
def koala():
    """koala.blend opened, the add-on registered, koala the active target with ExprGen (small library)."""
    with koala_target("exprgen") as obj:
        item = bpy.context.scene.mimic.targets[0]
        item.options.exprgen.samples = 12
        item.options.exprgen.hidden = 8
        yield obj


def scene_snapshot(obj):
    keys = obj.data.shape_keys.key_blocks
    return (sorted(o.name for o in bpy.data.objects), len(bpy.data.cameras), len(bpy.data.lights),
            bpy.context.scene.render.engine, [round(k.value, 6) for k in keys])


def test_build_library_through_the_operator(koala, tmp_path):
    from mimic.operators import character_ops
    before = scene_snapshot(koala)
    assert bpy.ops.mimic.library_build(cache_dir=str(tmp_path), renders=3) == {"FINISHED"}
    files = list(tmp_path.glob("koala-*.npz"))
    assert len(files) == 1 and not list(tmp_path.glob("*.tmp*"))
    entry = character_ops.info(koala)
    assert entry.path == files[0] and entry.library.pose_count > 11 and len(entry.icons) == 3
    assert (entry.library.landmark_ids >= 0).sum() >= 15              # found automatically
    assert "pose library" in bpy.context.scene.mimic.status
    assert scene_snapshot(koala) == before
    # again: from the cache, same file
    mtime = files[0].stat().st_mtime_ns
    assert bpy.ops.mimic.library_build(cache_dir=str(tmp_path), renders=3) == {"FINISHED"}
    assert "from the cache" in bpy.context.scene.mimic.status and files[0].stat().st_mtime_ns == mtime
    # the panel: landmark rows (the weak chin highlighted), thumbnails, buttons
    calls = draw_all(bpy.context)
    ops = {c[1] for c in calls if c[0] == "operator"}
    assert {"mimic.landmarks_find", "mimic.library_build", "mimic.character_train", "mimic.landmarks_show"} <= ops
    labels = [c[1] for c in calls if c[0] == "label"]
    assert any(t.startswith("Landmarks: automatic") for t in labels) and "chin" in labels


def test_set_landmark_from_the_selected_vertex(koala, tmp_path):
    import bmesh
    from mimic import api
    from mimic.operators import landmarks
    landmarks.store(koala, GIVEN, source="file")
    bpy.ops.object.mode_set(mode="EDIT")
    bm = bmesh.from_edit_mesh(koala.data)
    bm.verts.ensure_lookup_table()
    for v in bm.verts:
        v.select = False
    bm.select_history.clear()
    bm.verts[42].select = True
    bmesh.update_edit_mesh(koala.data)
    assert bpy.ops.mimic.landmark_set(landmark="brow_inner_left") == {"FINISHED"}
    record = json.loads(koala["mimic_landmarks"])
    assert record["format"] == "mimic-character-landmarks" and record["version"] == 1
    assert record["vertices"]["brow_inner_left"] == 42 and record["manual"] == ["brow_inner_left"]
    assert record["vertices"]["chin"] == GIVEN["chin"] and record["source"] == "file"
    # two selected, none active: refused, nothing changed
    bm.verts[43].select = True
    bmesh.update_edit_mesh(koala.data)
    before = koala["mimic_landmarks"]
    with pytest.raises(RuntimeError, match="select exactly one vertex"):
        bpy.ops.mimic.landmark_set(landmark="chin")
    assert koala["mimic_landmarks"] == before
    bpy.ops.object.mode_set(mode="OBJECT")
    assert not bpy.ops.mimic.landmark_set.poll()                       # needs Edit Mode
    # the library (what api.build_method builds on) uses the stored points
    library, path = api.pose_library(koala, cache_dir=tmp_path, samples=4)
    ids = dict(zip(lib.LANDMARK_NAMES, library.landmark_ids.tolist()))
    assert ids["brow_inner_left"] == 42 and ids["chin"] == GIVEN["chin"] and ids["brow_outer_left"] == -1
    assert np.all(library.landmark_confidence[library.landmark_ids >= 0] == 1.0)
    # markers: one empty per stored point, vertex-parented, removable
    assert bpy.ops.mimic.landmarks_show(show=True) == {"FINISHED"}
    marks = landmarks.markers(koala)
    assert len(marks) == len(GIVEN) + 1 and all(m.parent == koala and m.parent_type == "VERTEX" for m in marks)
    chin = next(m for m in marks if m["mimic_landmark"] == "chin")
    bpy.context.view_layer.update()
    world = koala.matrix_world @ koala.data.vertices[GIVEN["chin"]].co
    assert (chin.matrix_world.translation - world).length < 1e-4
    assert bpy.ops.mimic.landmarks_show(show=False) == {"FINISHED"}
    assert not landmarks.markers(koala) and "Mimic Landmarks koala" not in bpy.data.collections
    assert bpy.ops.mimic.landmarks_clear() == {"FINISHED"} and "mimic_landmarks" not in koala.keys()


def test_modal_build_steps_and_esc_writes_nothing(koala, tmp_path, monkeypatch):
    from mimic.operators import character_ops, landmarks
    from mimic.operators.progress_ui import ProgressDisplay
    landmarks.store(koala, GIVEN)
    monkeypatch.setattr(character_ops, "STEP_SECONDS", 0.0)          # one pose per timer tick
    before = scene_snapshot(koala)
    cls = character_ops.MIMIC_OT_library_build

    def operator():
        job = character_ops.LibraryJob.from_scene(bpy.context.scene, cache_dir=str(tmp_path), renders=2)
        character_ops._RUNNING.append(job)
        return FakeOperator(cls, job=job, display=ProgressDisplay(bpy.context, "Pose library of koala"),
                            _running=character_ops._RUNNING)

    op = operator()
    assert not bpy.ops.mimic.library_build.poll()                      # one build at a time
    for _ in range(5):
        assert cls.modal(op, bpy.context, TIMER) == {"RUNNING_MODAL"}
    assert "frame" in bpy.context.scene.mimic.status
    assert cls.modal(op, bpy.context, SimpleNamespace(type="A", value="PRESS")) == {"RUNNING_MODAL"}
    assert cls.modal(op, bpy.context, ESC) == {"CANCELLED"}
    assert "nothing was changed" in op.reports[-1][1]
    assert not list(tmp_path.iterdir())                                # no library, no half-written temp
    assert scene_snapshot(koala) == before and op.display.timer is None and not character_ops._RUNNING
    # to the end, stepping through the renders too
    op = operator()
    results = [cls.modal(op, bpy.context, TIMER) for _ in range(200)]
    assert {"FINISHED"} in results and results.index({"FINISHED"}) > 10
    assert len(list(tmp_path.glob("koala-*.npz"))) == 1 and not list(tmp_path.glob("*.tmp*"))
    assert len(character_ops.info(koala).icons) == 2 and scene_snapshot(koala) == before


def test_train_and_secondary_listed_under_its_primary(koala, tmp_path):
    from mimic.operators import character_ops, landmarks
    landmarks.store(koala, KOALA)
    path = need(SHARED / "characters" / "lapin.blend", "the shared test characters")
    with bpy.data.libraries.load(str(path)) as (src, dst):
        dst.objects = [n for n in src.objects if n == "lapin"]
    lapin = dst.objects[0]
    bpy.context.scene.collection.objects.link(lapin)
    s = bpy.context.scene.mimic
    item = s.targets.add()
    item.object, item.method, item.primary = lapin, "cmlp", koala
    item.options.exprgen.samples = 12
    s.active_target = 1
    calls = draw_all(bpy.context)
    boxes = [c[1] for c in calls if c[0] == "label" and "(" in c[1] and c[1].split(" (")[0] in ("koala", "lapin")]
    assert boxes[:2] == ["koala (ExprGen)", "lapin (C-MLP (from a primary))"]
    assert any(c == ("label", "Secondaries of koala (C-MLP)") for c in calls)
    s.active_target = 0
    assert bpy.ops.mimic.character_train(cache_dir=str(tmp_path)) == {"FINISHED"}
    assert "ExprGen model trained" in s.status and "validation loss" in s.status
    assert len(list(tmp_path.glob("koala-*.exprgen.npz"))) == 1
    assert "validation_loss" in character_ops.info(koala).train["exprgen"]
    s.active_target = 1
    assert bpy.ops.mimic.character_train(cache_dir=str(tmp_path)) == {"FINISHED"}
    assert "lapin: C-MLP" in s.status
    item.primary = None
    with pytest.raises(RuntimeError, match="choose its primary"):
        bpy.ops.mimic.character_train(cache_dir=str(tmp_path))


def test_bad_input_reports_and_changes_nothing(koala, tmp_path):
    from mimic.operators import landmarks
    mesh = bpy.data.meshes.new("Plain")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [(0, 1, 2)])
    plain = bpy.data.objects.new("Plain", mesh)
    bpy.context.scene.collection.objects.link(plain)
    s = bpy.context.scene.mimic
    item = s.targets.add()
    item.object, item.method = plain, "exprgen"
    s.active_target = 1
    before = sorted(o.name for o in bpy.data.objects)
    with pytest.raises(RuntimeError, match="no shape keys"):
        bpy.ops.mimic.library_build(cache_dir=str(tmp_path))
    with pytest.raises(RuntimeError, match="no landmarks yet"):
        bpy.ops.mimic.landmarks_show(show=True)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "mimic-character-landmarks", "version": 1, "vertices": {"chin": 99}}))
    with pytest.raises(RuntimeError, match="out of range"):
        bpy.ops.mimic.landmarks_load(filepath=str(bad))
    assert "mimic_landmarks" not in plain.keys() and not list(tmp_path.glob("*.npz"))
    assert sorted(o.name for o in bpy.data.objects) == before
    plain["mimic_landmarks"] = "{broken"                              # a hand-edited property: a clear error
    with pytest.raises(RuntimeError, match="not landmark JSON"):
        bpy.ops.mimic.landmarks_show(show=True)
    draw_all(bpy.context)                                              # the panel still draws
    s.active_target = 0
    koala.data.shape_keys.key_blocks[1].value = 0.4
    landmarks.store(koala, GIVEN)
    assert bpy.ops.mimic.landmarks_load(filepath=str(bad)) == {"FINISHED"}   # valid for koala: replaces
    assert json.loads(koala["mimic_landmarks"])["vertices"] == {"chin": 99}
    assert koala.data.shape_keys.key_blocks[1].value == pytest.approx(0.4)


def test_bone_ranges_from_the_sidebar(koala):
    """Add Bone Range: the armature deforming the target offers its bones; rotations are entered in
    degrees and stored in radians; the panel lists them; Clear removes them; bad input changes nothing."""
    from mimic.operators import api
    rig = bpy.data.objects.new("Rig", bpy.data.armatures.new("Rig"))
    bpy.context.scene.collection.objects.link(rig)
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    b = rig.data.edit_bones.new("jaw")
    b.head, b.tail = (0, 0, 0), (0, 0, 0.1)
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.context.view_layer.objects.active = koala
    # no armature deforms the koala yet: refused, nothing stored
    with pytest.raises(RuntimeError, match="no armature deforms"):
        bpy.ops.mimic.bone_range_add(channel="rotation_euler[0]", minimum=-20, maximum=5)
    assert "mimic_bone_ranges" not in koala
    koala.modifiers.new("Armature", "ARMATURE").object = rig
    assert bpy.ops.mimic.bone_range_add(bone="Rig\tjaw", channel="rotation_euler[0]", minimum=-20,
                                        maximum=5) == {"FINISHED"}
    (text,) = api.bone_ranges(koala)
    assert text.startswith('Rig:pose.bones["jaw"].rotation_euler[0]=-0.349')
    # the same channel again replaces its range; a range without the rest pose is refused
    assert bpy.ops.mimic.bone_range_add(bone="Rig\tjaw", channel="rotation_euler[0]", minimum=-30,
                                        maximum=10) == {"FINISHED"}
    assert len(api.bone_ranges(koala)) == 1 and "=-0.523599:0.174533" in api.bone_ranges(koala)[0]
    with pytest.raises(RuntimeError, match="rest value 0 must lie within"):
        bpy.ops.mimic.bone_range_add(bone="Rig\tjaw", channel="location[2]", minimum=0.1, maximum=0.2)
    assert len(api.bone_ranges(koala)) == 1
    calls = draw_all(bpy.context)
    assert any(c[0] == "label" and c[1].startswith('["jaw"].rotation_euler[0]=') for c in calls), calls
    assert bpy.ops.mimic.bone_ranges_clear() == {"FINISHED"} and api.bone_ranges(koala) == []
