"""The sidebar UI in real bpy: registration, panels, targets, auto-match, presets, bake (execute,
modal steps, cancel, undo), calibration, preview, Live Link CSV round trip, file operators given
no file, tracking errors.

Synthetic tracks only (built with numpy and put in the operators' cache); real-media
retargeting is tested in test_retarget_blender.py.
"""
from __future__ import annotations

import contextlib
from types import SimpleNamespace

import numpy as np
import pytest

bpy = pytest.importorskip("bpy", reason="bpy (Blender as a Python module) is not installed in this Python")

import mimic  # noqa: E402
from mimic.addon.channels import ARKIT_52, INDEX  # noqa: E402
from mimic.addon.io.tracks import Tracks  # noqa: E402
from support import SHARED, need, registered_scene, synthetic_track  # noqa: E402

N = 20
FPS = 30.0
SHAPES = ("jawOpen", "eyeBlink_L", "eyeBlink_R", "Key 1")


def synthetic_tracks(source="synthetic.mp4", kind="video", n=N, fps=FPS, width=64, height=48) -> Tracks:
    """One face whose jawOpen rises 0 → 1 over the clip; every other coefficient 0."""
    coeffs = np.zeros((n, len(ARKIT_52)), np.float32)
    coeffs[:, INDEX["jawOpen"]] = np.linspace(0.0, 1.0, n, dtype=np.float32)
    landmarks = np.zeros((n, 478, 3), np.float32)
    landmarks[:, :, 0], landmarks[:, :, 1] = 20.0, 30.0
    track = synthetic_track(0, range(n), landmarks=landmarks, coefficients=coeffs)
    return Tracks(source, kind, fps, width, height, n, n, np.arange(n) / fps, [], 0, "synthetic", [track])


@pytest.fixture
def scene():
    """An empty factory scene at 30 fps with the add-on registered (unregistered afterwards)."""
    for scene in registered_scene():
        scene.render.fps, scene.render.fps_base = int(FPS), 1.0
        yield scene


def face_mesh(name="Face", shapes=SHAPES):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [(0, 1, 2)])
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    obj.shape_key_add(name="Basis")
    for s in shapes:
        obj.shape_key_add(name=s, from_mix=False)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    return obj


def with_tracks(scene, tracks=None):
    from mimic.operators import state
    tracks = tracks or synthetic_tracks()
    state.remember(scene, tracks)
    return tracks


def keyed(owner, path):
    ad = owner.animation_data
    assert ad is not None and ad.action is not None
    for layer in ad.action.layers:
        for strip in layer.strips:
            bag = strip.channelbag(ad.action_slot)
            for fc in (bag.fcurves if bag else ()):
                if fc.data_path == path:
                    co = np.empty(2 * len(fc.keyframe_points), np.float32)
                    fc.keyframe_points.foreach_get("co", co)
                    return co.reshape(-1, 2)
    raise AssertionError(f"no F-Curve {path}")


def ready_to_bake(scene):
    obj = face_mesh()
    with_tracks(scene)
    scene.mimic.filter = "none"
    assert bpy.ops.mimic.target_add() == {"FINISHED"}
    return obj


# ---- registration and panels --------------------------------------------------------------------

def test_register_unregister_leaves_nothing():
    from mimic import operators, panels
    bpy.ops.wm.read_factory_settings(use_empty=True)
    for _ in range(2):                      # twice: a second register after unregister works too
        mimic.register()
        try:
            classes = operators.CLASSES + panels.CLASSES
            assert classes and all(c.is_registered for c in classes)
            assert {c.bl_idname for c in operators.CLASSES if hasattr(c, "bl_idname") and "." in c.bl_idname} >= {
                "mimic.track", "mimic.import_livelink_csv", "mimic.export_livelink_csv", "mimic.target_add",
                "mimic.target_remove", "mimic.automap", "mimic.mapping_preset_save", "mimic.mapping_preset_load",
                "mimic.calibrate", "mimic.bake", "mimic.preview_frame"}
            assert isinstance(bpy.context.scene.mimic.targets, bpy.types.bpy_prop_collection)
        finally:
            mimic.unregister()
        assert not any(c.is_registered for c in classes)
        assert [n for n in dir(bpy.types) if n.startswith("MIMIC_")] == []
        assert not hasattr(bpy.types.Scene, "mimic")
        assert "mimic" not in bpy.context.scene.bl_rna.properties


ICONS = set(bpy.types.UILayout.bl_rna.functions["label"].parameters["icon"].enum_items.keys())


def check_icon(kw):
    assert kw.get("icon", "NONE") in ICONS, f"unknown icon {kw['icon']!r}"


class FakeLayout:
    """Records a panel's draw calls and checks every property, operator, list and icon it names."""

    def __init__(self, calls):
        self.calls = calls

    def __getattr__(self, name):            # row(), column(), box(), split(), ... and any attribute
        def sub(*a, **kw):
            check_icon(kw)
            return FakeLayout(self.calls)
        return sub

    def __setattr__(self, name, value):
        object.__setattr__(self, name, value)

    def prop(self, data, prop, **kw):
        check_icon(kw)
        assert prop in data.bl_rna.properties, f"{type(data).__name__} has no property {prop!r}"
        self.calls.append(("prop", prop))
        return FakeLayout(self.calls)

    def prop_search(self, data, prop, search_data, search_prop, **kw):
        assert prop in data.bl_rna.properties and search_prop in search_data.bl_rna.properties
        self.calls.append(("prop", prop))

    def operator(self, idname, **kw):
        check_icon(kw)
        group, name = idname.split(".")
        assert hasattr(getattr(bpy.ops, group), name), idname
        self.calls.append(("operator", idname))
        return SimpleNamespace()

    def template_list(self, listtype, list_id, data, prop, active_data, active_prop, **kw):
        assert hasattr(bpy.types, listtype), listtype
        assert prop in data.bl_rna.properties and active_prop in active_data.bl_rna.properties
        self.calls.append(("list", listtype))

    def label(self, **kw):
        check_icon(kw)
        self.calls.append(("label", kw.get("text", "")))


@contextlib.contextmanager
def koala_target(method: str):
    """koala.blend opened, the add-on registered, koala the active target with ``method``; on leaving,
    the add-on unregistered and the session state forgotten (the Character-panel tests' set-up)."""
    from mimic.operators import state
    path = need(SHARED / "characters" / "koala.blend", "the shared test characters")
    bpy.ops.wm.open_mainfile(filepath=str(path))
    mimic.register()
    obj = bpy.data.objects["koala"]
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    assert bpy.ops.mimic.target_add() == {"FINISHED"}
    bpy.context.scene.mimic.targets[0].method = method
    yield obj
    mimic.unregister()
    state.forget_all()


def draw_all(context):
    from mimic import panels
    calls = []
    for cls in panels.CLASSES:
        if issubclass(cls, bpy.types.Panel):
            cls.draw(SimpleNamespace(layout=FakeLayout(calls)), context)
    return calls


def test_panels_in_mimic_tab_and_draw(scene):
    from mimic import panels
    from mimic.panels import lists
    panel_classes = [c for c in panels.CLASSES if issubclass(c, bpy.types.Panel)]
    assert [c.bl_label for c in panel_classes] == ["Source", "Targets", "Character", "Mapping", "Calibrate", "Filter",
                                                   "Bake"]
    for cls in panel_classes:
        assert (cls.bl_space_type, cls.bl_region_type, cls.bl_category) == ("VIEW_3D", "UI", "Mimic")
        assert hasattr(bpy.types, cls.__name__)
    calls = draw_all(bpy.context)                       # nothing tracked, no targets
    assert ("operator", "mimic.track") in calls and ("label", "Nothing tracked yet") in calls
    obj = ready_to_bake(scene)
    bpy.ops.mimic.automap()
    calls = draw_all(bpy.context)
    assert {("list", "MIMIC_UL_targets"), ("list", "MIMIC_UL_mapping"), ("operator", "mimic.bake")} <= set(calls)
    assert any(kind == "label" and "Key 1" in text for kind, text in calls)
    item = scene.mimic.targets[0]
    layout = FakeLayout([])
    lists.MIMIC_UL_targets.draw_item(None, bpy.context, layout, scene.mimic, item, 0, scene.mimic, "active_target", 0)
    lists.MIMIC_UL_mapping.draw_item(None, bpy.context, layout, item, item.rows[0], 0, item, "active_row", 0)
    assert obj.name == item.object.name


def test_polls_grey_out_steps_that_cannot_run(scene):
    assert not bpy.ops.mimic.bake.poll()
    assert not bpy.ops.mimic.track.poll()                   # no source chosen
    assert not bpy.ops.mimic.export_livelink_csv.poll()
    assert not bpy.ops.mimic.automap.poll()
    with_tracks(scene)
    assert not bpy.ops.mimic.bake.poll()                    # tracks but no target
    face_mesh()
    bpy.ops.mimic.target_add()
    assert bpy.ops.mimic.bake.poll() and bpy.ops.mimic.automap.poll()
    assert not bpy.ops.mimic.calibrate.poll()               # calibration is off
    scene.mimic.calibration_mode = "AUTO"
    assert bpy.ops.mimic.calibrate.poll()


# ---- targets, mapping, presets ------------------------------------------------------------------

def test_target_add_and_automap(scene):
    obj = face_mesh()
    assert bpy.ops.mimic.target_add() == {"FINISHED"}
    s = scene.mimic
    assert len(s.targets) == 1 and s.targets[0].object == obj and s.active_target == 0
    assert bpy.ops.mimic.target_add() == {"CANCELLED"}      # already a target: not added twice
    assert bpy.ops.mimic.automap() == {"FINISHED"}
    item = s.targets[0]
    targets = {r.target for r in item.rows if r.enabled}
    assert targets == {"Face:jawOpen", "Face:eyeBlink_L", "Face:eyeBlink_R"}
    assert {r.source for r in item.rows} == {"jawOpen", "eyeBlinkLeft", "eyeBlinkRight"}
    assert [n.name for n in item.unmatched_targets] == ["Face:Key 1"]
    assert s.status == "Face: 3 channels matched, 1 unmatched: Key 1"
    assert bpy.ops.mimic.target_remove() == {"FINISHED"}
    assert len(s.targets) == 0 and obj.name in bpy.data.objects


def test_mapping_preset_round_trip(scene, tmp_path):
    face_mesh()
    bpy.ops.mimic.target_add()
    bpy.ops.mimic.automap()
    item = scene.mimic.targets[0]
    jaw = next(r for r in item.rows if r.source == "jawOpen")
    jaw.gain, jaw.offset, jaw.invert, jaw.use_clamp_min = 0.5, 0.1, True, False
    before = [(r.source, r.target, r.gain, r.offset, r.use_clamp_min, r.clamp_min, r.use_clamp_max, r.clamp_max,
               r.invert, r.enabled) for r in item.rows]
    path = tmp_path / "face.json"
    assert bpy.ops.mimic.mapping_preset_save(filepath=str(path)) == {"FINISHED"}
    assert path.exists()
    item.rows.clear()
    assert bpy.ops.mimic.mapping_preset_load(filepath=str(path)) == {"FINISHED"}
    after = [(r.source, r.target, r.gain, r.offset, r.use_clamp_min, r.clamp_min, r.use_clamp_max, r.clamp_max,
              r.invert, r.enabled) for r in item.rows]
    assert sorted(after) == sorted(before)
    with pytest.raises(RuntimeError, match="not a Mimic mapping preset"):
        (tmp_path / "bad.json").write_text("{}")
        bpy.ops.mimic.mapping_preset_load(filepath=str(tmp_path / "bad.json"))


# ---- bake ---------------------------------------------------------------------------------------

def test_bake_keys_every_frame_and_one_undo_removes_it(scene):
    obj = ready_to_bake(scene)
    bpy.ops.ed.undo_push(message="before bake")
    # ("EXEC_DEFAULT", True): called from Python an operator pushes its undo step only when asked,
    # as a click on the Bake button does
    assert bpy.ops.mimic.bake("EXEC_DEFAULT", True) == {"FINISHED"}
    key = obj.data.shape_keys
    k = keyed(key, 'key_blocks["jawOpen"].value')
    assert len(k) == N
    np.testing.assert_allclose(k[:, 0], scene.frame_start + np.arange(N))
    np.testing.assert_allclose(k[:, 1], np.linspace(0, 1, N), atol=1e-6)
    assert len(keyed(key, 'key_blocks["eyeBlink_L"].value')) == N
    assert "Face: 3 channels × 20 frames" in scene.mimic.status
    assert len(bpy.data.actions) == 1
    bpy.ops.ed.undo()
    assert len(bpy.data.actions) == 0
    key = bpy.data.objects["Face"].data.shape_keys
    assert key.animation_data is None or key.animation_data.action is None


def test_bake_uses_ui_rows_range_offset_and_reduction(scene):
    obj = ready_to_bake(scene)
    bpy.ops.mimic.automap()
    s = scene.mimic
    item = s.targets[0]
    for r in item.rows:
        r.enabled = r.source == "jawOpen"
    next(r for r in item.rows if r.source == "jawOpen").gain = 0.5
    s.use_range, s.range_start, s.range_end, s.frame_offset = True, 5, 9, 10
    assert bpy.ops.mimic.bake() == {"FINISHED"}
    key = obj.data.shape_keys
    k = keyed(key, 'key_blocks["jawOpen"].value')
    np.testing.assert_allclose(k[:, 0], scene.frame_start + 10 + np.arange(5))
    np.testing.assert_allclose(k[:, 1], 0.5 * np.linspace(0, 1, N)[5:10], atol=1e-6)
    with pytest.raises(AssertionError):
        keyed(key, 'key_blocks["eyeBlink_L"].value')        # disabled row: not baked
    s.use_range, s.frame_offset, s.use_reduce = False, 0, True
    assert bpy.ops.mimic.bake() == {"FINISHED"}
    assert len(keyed(obj.data.shape_keys, 'key_blocks["jawOpen"].value')) == 2     # a straight ramp


def test_modal_bake_steps_and_cancel_leave_nothing(scene):
    from mimic.operators.bake_ops import BakeJob
    obj = ready_to_bake(scene)
    job = BakeJob.from_scene(scene)
    assert job.step(max_curves=1) is False                 # one F-Curve of three keyed
    assert len(bpy.data.actions) == 1 and job.progress().done > 0
    assert "frames/s" in job.progress().line()
    job.cancel()
    assert len(bpy.data.actions) == 0
    key = obj.data.shape_keys
    assert key.animation_data is None or key.animation_data.action is None
    assert job.step() is True                               # a cancelled job does nothing more
    # stepping to the end bakes the same keys as execute()
    job = BakeJob.from_scene(scene)
    while not job.step(max_curves=1):
        pass
    assert job.record.keys == 3 * N and len(keyed(obj.data.shape_keys, 'key_blocks["jawOpen"].value')) == N


def test_bake_error_reports_and_changes_nothing(scene):
    ready_to_bake(scene)
    scene.mimic.calibration_mode, scene.mimic.calibration_frame = "FRAME", 500
    with pytest.raises(RuntimeError, match="calibration frame 500"):
        bpy.ops.mimic.bake()
    assert len(bpy.data.actions) == 0


# ---- calibrate, preview, Live Link, tracking ----------------------------------------------------

def test_calibrate_auto_and_frame(scene):
    with_tracks(scene)
    s = scene.mimic
    s.calibration_mode = "AUTO"
    assert bpy.ops.mimic.calibrate() == {"FINISHED"}
    assert s.calibration_frame == 0 and "clip frame 0" in s.status
    assert scene.frame_current == scene.frame_start
    s.calibration_mode, s.calibration_frame = "FRAME", 7
    assert bpy.ops.mimic.calibrate() == {"FINISHED"}
    assert scene.frame_current == scene.frame_start + 7
    s.calibration_frame = 99
    with pytest.raises(RuntimeError, match="outside the clip"):
        bpy.ops.mimic.calibrate()


def test_preview_frame_draws_landmarks(scene, tmp_path):
    cv2 = pytest.importorskip("cv2")
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(N):
        cv2.imwrite(str(folder / f"f{i:03d}.png"), np.full((48, 64, 3), 40, np.uint8))
    with_tracks(scene, synthetic_tracks(source=str(folder), kind="images"))
    scene.frame_set(scene.frame_start + 3)
    assert bpy.ops.mimic.preview_frame() == {"FINISHED"}
    img = bpy.data.images["Mimic Preview"]
    assert tuple(img.size) == (64, 48)
    px = np.empty(64 * 48 * 4, np.float32)
    img.pixels.foreach_get(px)
    px = px.reshape(48, 64, 4)[::-1]                       # Blender stores the bottom row first
    assert px[30, 20, 1] > 0.8 and px[30, 20, 0] < 0.5     # the landmarks' green dot at (x 20, y 30)
    assert px[2, 60, :3] == pytest.approx([40 / 255] * 3, abs=0.02)


def test_livelink_csv_export_import(scene, tmp_path):
    with_tracks(scene)
    path = tmp_path / "take.csv"
    assert bpy.ops.mimic.export_livelink_csv(filepath=str(path)) == {"FINISHED"}
    assert path.read_text().startswith("Timecode,BlendShapeCount,EyeBlinkLeft")
    from mimic.operators import state
    state.forget_all()
    scene.mimic.tracked.source = ""
    assert bpy.ops.mimic.import_livelink_csv(filepath=str(path)) == {"FINISHED"}
    t = scene.mimic.tracked
    assert (t.kind, t.frames, t.faces) == ("livelink", N, 1)
    tracks = state.current_tracks(scene)
    np.testing.assert_allclose(tracks.tracks[0].coefficients[:, INDEX["jawOpen"]], np.linspace(0, 1, N), atol=1e-4)


def test_file_operators_say_plainly_that_no_file_was_chosen(scene, tmp_path):
    ready_to_bake(scene)
    bpy.ops.mimic.automap()
    status = scene.mimic.status
    for op, ext in ((bpy.ops.mimic.import_livelink_csv, "csv"), (bpy.ops.mimic.export_livelink_csv, "csv"),
                    (bpy.ops.mimic.mapping_preset_load, "json"), (bpy.ops.mimic.mapping_preset_save, "json")):
        for empty in ("", str(tmp_path) + "/"):             # the file browser's folder when no name was typed
            with pytest.raises(RuntimeError, match=rf"no file chosen: choose a \.{ext} file"):
                op(filepath=empty)
        with pytest.raises(RuntimeError, match=rf"no file chosen \('.*' is a folder\): choose a \.{ext} file"):
            op(filepath=str(tmp_path))
    assert list(tmp_path.iterdir()) == [] and scene.mimic.status == status


def test_track_missing_file_reports_and_changes_nothing(scene, tmp_path):
    from mimic.operators import state
    s = scene.mimic
    s.source_path = str(tmp_path / "missing.mp4")
    with pytest.raises(RuntimeError, match="not found"):
        bpy.ops.mimic.track()
    assert s.tracked.source == "" and s.status == "" and not state.has_tracks(scene)
    assert state.cached(state.key_for(s.source_path)) is None


# ---- the modal operators' event handling, driven directly ---------------------------------------
# (the bpy module has no event loop, and there an INVOKE call runs execute instead)

class FakeOperator:
    """Stands in for the operator instance Blender would create: attributes and reports."""

    def __init__(self, cls, **attrs):
        from types import MethodType
        self.reports = []
        for name in ("_done", "_end", "_cancelled", "timer_step"):
            if hasattr(cls, name):
                setattr(self, name, MethodType(getattr(cls, name), self))
        self.__dict__.update(attrs)

    def report(self, kind, text):
        self.reports.append((next(iter(kind)), text))


TIMER = SimpleNamespace(type="TIMER", value="NOTHING")
ESC = SimpleNamespace(type="ESC", value="PRESS")


def test_modal_bake_events(scene, monkeypatch):
    from mimic.operators import bake_ops
    from mimic.operators.progress_ui import ProgressDisplay
    obj = ready_to_bake(scene)
    monkeypatch.setattr(bake_ops, "STEP_SECONDS", 0.0)       # one F-Curve per timer tick
    op = FakeOperator(bake_ops.MIMIC_OT_bake, job=bake_ops.BakeJob.from_scene(scene),
                      display=ProgressDisplay(bpy.context, "Baking synthetic"))
    assert bake_ops.MIMIC_OT_bake.modal(op, bpy.context, TIMER) == {"RUNNING_MODAL"}
    assert "frames/s" in scene.mimic.status and len(bpy.data.actions) == 1
    assert bake_ops.MIMIC_OT_bake.modal(op, bpy.context, SimpleNamespace(type="A", value="PRESS")) == {"RUNNING_MODAL"}
    assert bake_ops.MIMIC_OT_bake.modal(op, bpy.context, ESC) == {"CANCELLED"}
    assert len(bpy.data.actions) == 0 and op.display.timer is None
    key = obj.data.shape_keys
    assert key.animation_data is None or key.animation_data.action is None
    # to the end
    op = FakeOperator(bake_ops.MIMIC_OT_bake, job=bake_ops.BakeJob.from_scene(scene),
                      display=ProgressDisplay(bpy.context, "Baking synthetic"))
    results = [bake_ops.MIMIC_OT_bake.modal(op, bpy.context, TIMER) for _ in range(3)]
    assert results == [{"RUNNING_MODAL"}, {"RUNNING_MODAL"}, {"FINISHED"}]
    assert len(keyed(obj.data.shape_keys, 'key_blocks["jawOpen"].value')) == N
    assert scene.mimic.status.startswith("Baked 'synthetic'")


def blank_frames(folder, n=3):
    import cv2
    folder.mkdir()
    for i in range(n):
        cv2.imwrite(str(folder / f"f{i}.png"), np.full((48, 64, 3), 40, np.uint8))
    return folder


@pytest.mark.filterwarnings("ignore::mimic.addon.tracking.pipeline.NoFaceWarning")
def test_modal_track_no_face_and_cancel(scene, tmp_path, models_dir):
    from mimic.operators import state, track_ops
    from mimic.operators.progress_ui import ProgressDisplay
    scene.mimic.source_path = str(blank_frames(tmp_path / "blank"))
    job = track_ops.make_job(scene).start()
    op = FakeOperator(track_ops.MIMIC_OT_track, job=job, display=ProgressDisplay(bpy.context, "Tracking blank"),
                      _running=track_ops._RUNNING)
    track_ops._RUNNING.append(job)
    assert not bpy.ops.mimic.track.poll()                   # one tracking run at a time
    job.join(60)
    assert track_ops.MIMIC_OT_track.modal(op, bpy.context, TIMER) == {"CANCELLED"}
    assert op.reports[-1][0] == "ERROR" and "No face found in 'blank'" in op.reports[-1][1]
    assert scene.mimic.tracked.source == "" and not track_ops._RUNNING
    # Esc: the progress callback returns False at the next frame and nothing changes
    job = track_ops.make_job(scene)
    job.cancel()
    op = FakeOperator(track_ops.MIMIC_OT_track, job=job.start(), display=ProgressDisplay(bpy.context, "Tracking"),
                      _running=track_ops._RUNNING)
    assert track_ops.MIMIC_OT_track.modal(op, bpy.context, ESC) == {"CANCELLED"}
    assert "cancelled" in op.reports[-1][1] and job.finished
    assert job.tracks is None and scene.mimic.tracked.source == "" and not state.has_tracks(scene)


def test_track_image_folder_saves_tracks_json(scene, tmp_path, models_dir):
    import shutil
    skimage_data = pytest.importorskip("skimage.data", reason="scikit-image ships the astronaut test image")
    from pathlib import Path
    from mimic.operators import state
    face = Path(skimage_data.__file__).parent / "astronaut.png"
    folder = tmp_path / "astronaut"
    folder.mkdir()
    for i in range(2):
        shutil.copy(face, folder / f"f{i}.png")
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "shot.blend"))
    scene = bpy.context.scene
    scene.mimic.source_path = str(folder)
    scene.mimic.sequence_fps = 24
    scene.mimic.tracks_cache_dir = str(tmp_path / "cache")   # the user's pick (default: Blender's user cache)
    assert bpy.ops.mimic.track() == {"FINISHED"}
    t = scene.mimic.tracked
    assert (t.frames, t.faces, t.fps) == (2, 1, 24) and Path(t.path).parent == tmp_path / "cache"
    assert Path(t.path).name.startswith("astronaut-") and not (tmp_path / "astronaut.tracks.json").exists()
    assert Path(t.path).exists() and "Tracked 2 frames" in scene.mimic.status
    state.forget_all()                                      # as after reopening the file: reloaded from disk
    assert state.current_tracks(scene).frame_count == 2
