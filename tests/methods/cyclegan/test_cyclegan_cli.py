"""``cli.py character train-cyclegan`` and ``retarget --method cyclegan`` end to end on a shared Jeeliz
character and clip (real bpy, torch in a subprocess): a tiny model trains, resumes from its checkpoint,
exports ONNX the bundled onnxruntime loads (opset <= 17) with a model card and previews, and drives
the koala's shape keys within their slider ranges; bad input exits 2 with a clear last line."""
from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("bpy", reason="bpy (Blender as a Python module) is not installed in this Python")
pytest.importorskip("torch", reason="torch (training only) is not installed")

from support import SHARED, need  # noqa: E402
from test_cli import assert_input_error, run_cli  # noqa: E402


@pytest.fixture(scope="module")
def koala():
    return need(SHARED / "characters" / "koala.blend", "the shared test characters")


@pytest.fixture(scope="module")
def obama():
    return need(SHARED / "media" / "obama.mp4", "the shared test media")


@pytest.fixture(scope="module")
def trained(koala, obama, tmp_path_factory):
    root = tmp_path_factory.mktemp("cyclegan")
    out = root / "model"
    proc = run_cli("character", "train-cyclegan", "--blend", str(koala), "--target", "koala", "--video", str(obama),
                   "--out", str(out), "--minutes", "2", "--steps", "12", "--samples", "60", "--size", "64", "--cache",
                   str(root / "cache"), "--quiet")
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, root, proc


def test_train_writes_an_onnx_model_card_previews_and_a_checkpoint(trained):
    import onnx
    import onnxruntime as ort
    out, _, proc = trained
    for name in ("generator.onnx", "character.npz", "cyclegan.json", "model_card.md", "checkpoint.pt"):
        assert (out / name).is_file(), name
    assert list((out / "previews").glob("epoch_*.png"))
    assert "landmark" in proc.stderr and "D_3D" in proc.stderr          # the progress line with its losses
    meta = json.loads((out / "cyclegan.json").read_text())
    assert meta["training"]["steps"] == 12 and meta["map_size"] == 64
    # the landmark loss's weights as trained (the eyelids count 3 lip corners by default) are on record
    assert meta["settings"]["mouth_weight"] == 3.0 and meta["settings"]["eye_weight"] == 3.0
    assert max(o.version for o in onnx.load(str(out / "generator.onnx")).opset_import if o.domain in ("", "ai.onnx")) <= 17
    sess = ort.InferenceSession(str(out / "generator.onnx"), providers=["CPUExecutionProvider"])
    y = sess.run(None, {"crop": np.zeros((2, 3, 64, 64), np.float32)})[0]
    assert y.shape == (2, 3, 64, 64)
    card = (out / "model_card.md").read_text()
    assert "Source data" in card and "Licence" in card and "Metrics" in card
    assert "(mouth ×3.0, eyelids ×3.0)" in card
    assert "trained 12 steps" in proc.stdout


def test_train_resumes_from_its_checkpoint(trained, koala, obama):
    out, root, _ = trained
    proc = run_cli("character", "train-cyclegan", "--blend", str(koala), "--target", "koala", "--video", str(obama),
                   "--out", str(out), "--minutes", "2", "--steps", "3", "--samples", "60", "--size", "64", "--cache",
                   str(root / "cache"), "--quiet")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "resumed from checkpoint.pt" in proc.stderr
    assert json.loads((out / "cyclegan.json").read_text())["training"]["steps"] == 15


def test_retarget_with_the_model_keys_the_shape_keys_within_range(trained, koala, obama):
    out, root, _ = trained
    report = root / "r.json"
    proc = run_cli("retarget", "--blend", str(koala), "--video", str(obama), "--target", "koala", "--method",
                   "cyclegan", "--model", str(out), "--out", str(root / "o.blend"), "--report", str(report),
                   "--no-audio")
    assert proc.returncode == 0, proc.stderr[-3000:]
    target = json.loads(report.read_text())["targets"][0]
    assert target["method"] == "cyclegan" and len(target["channels_keyed"]) == 11
    assert target["cyclegan"]["frames"] == 55 and target["frames_keyed"] > 40
    import bpy
    bpy.ops.wm.open_mainfile(filepath=str(root / "o.blend"))
    action = bpy.data.objects["koala"].data.shape_keys.animation_data.action
    values = [kp.co[1] for fc in action.fcurves for kp in fc.keyframe_points]
    assert values and min(values) >= -1e-6 and max(values) <= 1 + 1e-6      # within the sliders (0..1)


def test_cyclegan_refuses_a_missing_model(koala, obama, tmp_path):
    base = ("retarget", "--blend", str(koala), "--video", str(obama), "--target", "koala", "--method", "cyclegan",
            "--out", str(tmp_path / "o.blend"))
    assert_input_error(run_cli(*base), "--model")
    assert_input_error(run_cli(*base, "--model", str(tmp_path / "nope")), "model folder not found")
    assert_input_error(run_cli("character", "train-cyclegan", "--blend", str(koala), "--target", "koala", "--video",
                               str(tmp_path / "none.mp4"), "--out", str(tmp_path / "m")), "--video not found")


def test_meshcache_output_writes_a_pc2_next_to_the_blend_played_by_a_relative_modifier(trained, koala, obama):
    out, root, _ = trained
    folder = root / "meshcache"
    folder.mkdir()
    report = folder / "r.json"
    proc = run_cli("retarget", "--blend", str(koala), "--video", str(obama), "--target", "koala", "--method",
                   "cyclegan", "--model", str(out), "--cyclegan-output", "meshcache", "--out", str(folder / "o.blend"),
                   "--report", str(report), "--no-audio")
    assert proc.returncode == 0, proc.stderr[-3000:]
    target = json.loads(report.read_text())["targets"][0]
    cache = target["mesh_cache"]
    pc2 = folder / cache["file"].rsplit("/", 1)[-1]
    assert pc2.is_file() and pc2.suffix == ".pc2" and pc2.parent == folder
    from mimic.operators.meshcache import MODIFIER, read_pc2
    head, verts = read_pc2(pc2)
    import bpy
    bpy.ops.wm.open_mainfile(filepath=str(folder / "o.blend"))
    obj = bpy.data.objects["koala"]
    mod = obj.modifiers[MODIFIER]
    assert mod.type == "MESH_CACHE" and mod.cache_format == "PC2"
    assert mod.filepath == "//" + pc2.name                      # relative to the .blend, beside it
    assert head["points"] == len(obj.data.vertices) == cache["vertices"]
    assert head["samples"] == cache["frames"] >= target["frames_keyed"] > 40     # one sample per scene frame
    assert np.isfinite(verts).all()
    # the modifier plays sample i at scene frame frame_start + i
    scene = bpy.context.scene
    for i in (0, head["samples"] // 2, head["samples"] - 1):
        scene.frame_set(int(mod.frame_start) + i)
        ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh()
        got = np.array([v.co[:] for v in ev.vertices], np.float32)
        obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh_clear()
        assert np.abs(got - verts[i]).max() < 1e-5, i
    # the shape-key projection is baked under it: switching the modifier off shows the keys
    assert obj.data.shape_keys.animation_data.action is not None


def test_decoded_vertices_carry_no_codec_error_at_rig_poses(trained):
    """A map the rig makes decodes to exactly that pose (the codec's own round-trip error removed at the
    nearest rig mesh); without the correction it is off by the codec's error; a part of a map outside the
    rig's span is kept as decoded."""
    from mimic.addon.methods.cyclegan.model import CycleganModel
    out, _, _ = trained
    m = CycleganModel.load(out)
    lo, hi = m.ranges[:, 0], m.ranges[:, 1]
    values = lo + np.random.default_rng(3).uniform(0.1, 0.9, (4, len(m.keys))) * (hi - lo)
    poses = m.reconstruct(values)
    maps = np.stack([m.codec.encode(p) for p in poses])
    raw = m.vertices(maps, corrected=False)
    fixed = m.vertices(maps)
    assert np.abs(raw - poses).max() > 1e-5                       # the codec's own error
    np.testing.assert_allclose(fixed, poses, atol=1e-6)
    bump = np.zeros_like(maps[0])
    bump[m.size // 2 - 2:m.size // 2 + 2, m.size // 2 - 2:m.size // 2 + 2] = 0.01
    off = m.vertices(maps + bump[None])
    moved = np.abs(off - fixed).max()
    assert moved > 1e-4 and np.abs(off - m.reconstruct(m.project(off))).max() > 1e-5
