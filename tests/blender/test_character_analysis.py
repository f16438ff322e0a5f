"""ExprGen character analysis in real bpy on the shared characters: pose evaluation (and restoring
the controls), the pose-library cache, auto landmarks from a front render, landmark files, and
renders that leave the scene as it was."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from support import SHARED, need, open_blend  # noqa: E402

from mimic.addon.errors import InputError  # noqa: E402
from mimic.addon.methods.exprgen import library as lib  # noqa: E402
from mimic.addon.retarget.character import Control  # noqa: E402
from mimic.operators import character_analysis as ca  # noqa: E402
from mimic.operators.scene_data import describe  # noqa: E402


def koala(characters):
    open_blend(characters / "koala.blend")
    obj = bpy.data.objects["koala"]
    return obj, ca.expression_controls(describe(obj))


def test_evaluate_poses_moves_only_with_the_key_and_restores(characters):
    obj, controls = koala(characters)
    keys = obj.data.shape_keys.key_blocks
    keys[controls[1].name].value = 0.3          # a non-neutral starting state must come back
    before = ca.current_values(controls)
    co = ca.rest_positions(obj)
    # the vertices key 0 moves most, and one it does not move at all
    full = np.zeros((2, len(controls)), np.float32)
    full[1, 0] = controls[0].maximum
    pos = ca.evaluate_poses(obj, controls, full)
    moved = np.linalg.norm(pos[1] - pos[0], axis=1)
    ids = np.array([int(moved.argmax()), int(np.nonzero(moved == 0)[0][0])])
    values = np.zeros((4, len(controls)), np.float32)
    values[1, 0] = 1.0                          # the key under test
    values[2, 2] = 1.0                          # another key
    values[3, 0] = 0.5
    out = ca.evaluate_poses(obj, controls, values, ids)
    assert out.shape == (4, 2, 3) and out.dtype == np.float32
    np.testing.assert_allclose(out[0], co[ids], atol=1e-6)            # neutral = rest
    assert np.linalg.norm(out[1, 0] - out[0, 0]) > 1e-3               # key 0 moves its vertex
    np.testing.assert_allclose(out[1, 1], out[0, 1], atol=1e-7)       # ... and not the other
    np.testing.assert_allclose(out[3, 0] - out[0, 0], 0.5 * (out[1, 0] - out[0, 0]), atol=1e-6)  # linear
    np.testing.assert_allclose(out[2], ca.evaluate_poses(obj, controls, values[[2]], ids)[0], atol=1e-7)
    np.testing.assert_allclose(ca.current_values(controls), before)  # values restored
    assert keys[controls[1].name].value == pytest.approx(0.3)


def test_evaluate_poses_restores_on_cancel(characters):
    obj, controls = koala(characters)
    values = lib.sample_poses(controls, 4, 0)
    calls = []

    def cancel():
        calls.append(1)
        return len(calls) > 3

    from mimic.addon.progress import Cancelled
    with pytest.raises(Cancelled):
        ca.evaluate_poses(obj, controls, values, [0, 1], cancel=cancel)
    assert np.all(ca.current_values(controls) == 0)


def test_library_cache_reused_and_rebuilt_on_range_change(characters, tmp_path):
    obj, _ = koala(characters)
    lm = {"nose_tip": 10, "chin": 20}
    lib1 = ca.build_library(obj, describe(obj), tmp_path, landmarks=lm, n_random=6)
    files = list(tmp_path.glob("*.npz"))
    assert len(files) == 1
    p = lib1.pose_count
    assert lib1.values.shape == (p, 11) and lib1.landmarks.shape == (p, 20, 3)
    assert lib1.region.dtype == np.float16 and lib1.region.shape == (p, len(lib1.region_ids), 3)
    assert {10, 20} <= set(lib1.region_ids.tolist())
    assert lib1.landmark_ids[lib.LANDMARK_NAMES.index("nose_tip")] == 10
    assert np.isnan(lib1.landmarks[:, lib.LANDMARK_NAMES.index("brow_inner_left")]).all()
    assert lib1.metadata["character_hash"] and lib1.metadata["mimic_version"]
    mtime = files[0].stat().st_mtime_ns
    again = ca.build_library(obj, describe(obj), tmp_path, landmarks=lm, n_random=6)
    assert files[0].stat().st_mtime_ns == mtime and again.character_hash == lib1.character_hash
    np.testing.assert_array_equal(again.values, lib1.values)
    # a key's slider range changes → a new hash, a rebuilt library with the new range sampled
    kb = obj.data.shape_keys.key_blocks[lib1.keys[0].split(":", 1)[1]]
    kb.slider_max = 2.0
    rebuilt = ca.build_library(obj, describe(obj), tmp_path, landmarks=lm, n_random=6)
    assert rebuilt.character_hash != lib1.character_hash
    assert len(list(tmp_path.glob("*.npz"))) == 2
    assert rebuilt.values[:, 0].max() == pytest.approx(2.0)
    assert not list(tmp_path.glob("*.tmp*"))


def test_library_rebuilt_when_a_key_is_resculpted_or_driven(characters, tmp_path):
    obj, _ = koala(characters)
    lm = {"nose_tip": 10, "chin": 20}
    first = ca.build_library(obj, describe(obj), tmp_path, landmarks=lm, n_random=4)
    kb = obj.data.shape_keys.key_blocks[first.keys[0].split(":", 1)[1]]
    kb.data[10].co.z += 0.01                                  # re-sculpt the key: same names and ranges
    second = ca.build_library(obj, describe(obj), tmp_path, landmarks=lm, n_random=4)
    assert second.character_hash != first.character_hash
    moved = second.landmarks[:, lib.LANDMARK_NAMES.index("nose_tip")] - first.landmarks[:, lib.LANDMARK_NAMES.index("nose_tip")]
    assert np.abs(moved).max() > 0.005                         # the new shape is what the library holds
    fc = obj.data.shape_keys.key_blocks[first.keys[1].split(":", 1)[1]].driver_add("value")
    fc.driver.expression = "0.5"                               # a driver on a key: rebuilt too
    third = ca.build_library(obj, describe(obj), tmp_path, landmarks=lm, n_random=4)
    assert third.character_hash != second.character_hash


def test_auto_landmarks_ict_head(characters):
    open_blend(characters / "ict_head.blend")
    obj = bpy.data.objects["ict_head"]
    with pytest.warns(UserWarning):   # eyelid / lip rays pass onto the eyeballs and gums
        found = ca.auto_landmarks(obj, size=384, samples=8)
    assert found.presence > 0.9
    assert set(found.vertices) == set(lib.LANDMARK_NAMES)
    assert all(0.3 < found.confidence[n] <= 1.0 for n in lib.LANDMARK_NAMES)
    co = ca.rest_positions(obj)
    p = {n: co[v] for n, v in found.vertices.items()}
    for part in ("brow_inner", "brow_outer", "eyelid_upper", "eyelid_lower", "eye_outer", "eye_inner",
                 "nostril", "mouth_corner"):
        assert p[f"{part}_left"][0] > 0.005 > -0.005 > p[f"{part}_right"][0], part
    assert p["eye_outer_left"][0] > p["eye_inner_left"][0]
    assert p["lip_upper"][2] > p["lip_lower"][2]
    for side in ("left", "right"):
        assert p[f"brow_inner_{side}"][2] > p[f"eyelid_upper_{side}"][2] > p[f"eyelid_lower_{side}"][2]
    assert p["eyelid_lower_left"][2] > p["nose_tip"][2] > p["lip_upper"][2] > p["chin"][2]
    assert p["nose_tip"][1] < p["mouth_corner_left"][1]      # the nose sticks out toward -Y
    assert abs(p["nose_tip"][0]) < 0.005
    assert sorted(o.name for o in bpy.data.objects) == ["ict_head"]


def test_no_face_raises(characters):
    open_blend(characters / "robot_expressive.blend")      # a screen face: presence 0 on the render
    obj = bpy.data.objects["RobotExpressive"]
    with pytest.raises(InputError, match="no face found"):
        ca.auto_landmarks(obj, size=256, samples=2)
    assert sorted(o.name for o in bpy.data.objects) == ["RobotArmature", "RobotExpressive"]


def test_landmark_files(tmp_path):
    path = tmp_path / "lm.json"
    lib.save_landmarks(path, {"chin": 5, "nose_tip": 7}, vertex_count=10)
    data = json.loads(path.read_text())
    assert data["format"] == "mimic-character-landmarks" and data["version"] == 1
    assert list(data["vertices"]) == ["nose_tip", "chin"]
    assert lib.load_landmarks(path, 10) == {"nose_tip": 7, "chin": 5}

    def bad(vertices, match, **top):
        p = tmp_path / "bad.json"
        p.write_text(json.dumps({"format": "mimic-character-landmarks", "version": 1, "vertices": vertices, **top}))
        with pytest.raises(InputError, match=match):
            lib.load_landmarks(p, 10)

    bad({"snout": 1}, "unknown landmark name 'snout'")
    bad({"chin": 1.5}, "must be an integer")
    bad({"chin": "3"}, "must be an integer")
    bad({"chin": True}, "must be an integer")
    bad({"chin": 10}, "out of range")
    bad({"chin": -1}, "out of range")
    bad({"chin": 1}, "unsupported landmark file version", version=2)
    bad({"chin": 1}, "not a character landmark file", format="other")
    with pytest.raises(InputError, match="not found"):
        lib.load_landmarks(tmp_path / "missing.json", 10)


def test_renders_leave_the_scene_unchanged(characters):
    obj, controls = koala(characters)
    scene = bpy.context.scene
    r = scene.render
    state = lambda: (sorted(o.name for o in bpy.data.objects), len(bpy.data.cameras), len(bpy.data.lights),  # noqa: E731
                     scene.camera, r.engine, r.resolution_x, r.resolution_y, r.resolution_percentage, r.filepath,
                     r.image_settings.file_format, scene.cycles.samples, scene.cycles.device,
                     tuple(ca.current_values(controls)))
    before = state()
    values = np.zeros((2, len(controls)), np.float32)
    values[1, 0] = 1.0
    img = ca.render_poses(obj, controls, values, [0, 1], size=48, samples=2)
    assert img.shape == (2, 48, 48, 3) and img.dtype == np.uint8
    assert img.std() > 5                          # something rendered
    assert state() == before


def test_sample_poses():
    cs = [Control("shape_key", "o", "a"), Control("shape_key", "o", "b", minimum=-1.0),
          Control("shape_key", "o", "c", minimum=0.2, maximum=0.8)]
    v = lib.sample_poses(cs, 20, seed=3, pairs=[(0, 2)])
    np.testing.assert_array_equal(v, lib.sample_poses(cs, 20, seed=3, pairs=[(0, 2)]))
    np.testing.assert_allclose(v[0], [0, 0, 0.2])                          # neutral clipped into range
    assert (v >= np.float32([0, -1, 0.2])).all() and (v <= np.float32([1, 1, 0.8])).all()
    singles = lib.single_control_rows(v)
    assert len(singles[0]) == 4 and len(singles[1]) == 8 and len(singles[2]) == 4
    assert v[:, 1].min() == -1.0 and v[:, 1].max() == 1.0
    mixes = v[-20:]
    active = (np.abs(mixes - v[0]) > 1e-7).sum(axis=1)
    assert ((active >= 2) & (active <= 3)).all()
    with pytest.raises(InputError):
        lib.sample_poses(cs, 0, pairs=[(0, 0)])
