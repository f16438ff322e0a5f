"""``cli.py character prepare | train | landmarks`` on the koala (real bpy, cli.py as a subprocess):
outputs, the cache reused between steps, and exit 2 with a clear last line on bad input."""
from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

pytest.importorskip("bpy", reason="bpy (Blender as a Python module) is not installed in this Python")

from support import SHARED, need  # noqa: E402
from test_cli import assert_input_error, run_cli  # noqa: E402

SAMPLES = "30"      # a small library: koala builds in a few seconds


@pytest.fixture(scope="module")
def koala() -> Path:
    return need(SHARED / "characters" / "koala.blend", "the shared test characters")


@pytest.fixture(scope="module")
def odd_blend(tmp_path_factory) -> Path:
    """A .blend with 'Plain' (a mesh without shape keys), 'Box' (a cube with a shape key: no face
    on its render) and 'Rig' (an armature)."""
    import subprocess
    import sys
    path = tmp_path_factory.mktemp("blends") / "odd.blend"
    script = f"""
import bpy
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.mesh.primitive_cube_add()
bpy.context.object.name = "Plain"
bpy.ops.mesh.primitive_cube_add(location=(3, 0, 0))
box = bpy.context.object
box.name = "Box"
box.shape_key_add(name="Basis")
k = box.shape_key_add(name="Grow", from_mix=False)
for p in k.data:
    p.co *= 1.2
arm = bpy.data.objects.new("Rig", bpy.data.armatures.new("Rig"))
bpy.context.scene.collection.objects.link(arm)
bpy.ops.wm.save_as_mainfile(filepath={str(path)!r})
"""
    subprocess.run([sys.executable, "-c", script], check=True, capture_output=True, timeout=120)
    return path


def test_prepare_then_train_reuse_the_cache(koala, tmp_path):
    cache = tmp_path / "cache"
    proc = run_cli("character", "prepare", "--blend", str(koala), "--target", "koala", "--cache", str(cache),
                   "--samples", SAMPLES, "--renders", "3")
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = proc.stdout
    assert "Fra:" not in out and "Read blend" not in out          # Blender's own log goes to stderr
    assert "nose_tip" in out and "chin" in out
    libs = list(cache.glob("koala-*.npz"))
    assert len(libs) == 1 and f"pose library {libs[0]}" in out
    assert "3 thumbnails; built in" in out
    assert "evaluating poses" in proc.stderr                      # progress on stderr
    assert not list(cache.glob("*.tmp*"))

    proc = run_cli("character", "train", "--blend", str(koala), "--target", "koala", "--cache", str(cache),
                   "--samples", SAMPLES, "--hidden", "16", "--quiet")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "loaded from the cache" in proc.stdout                 # the library prepare built
    assert "ExprGen model" in proc.stdout and "trained in" in proc.stdout
    assert "validation_loss" in proc.stdout
    assert "koala:mouthOpen: " in proc.stdout                      # the per-control summary
    assert len(list(cache.glob("koala-*.exprgen.npz"))) == 1
    assert len(list(cache.glob("koala-*.npz"))) == 2               # library + model, no second library

    again = run_cli("character", "train", "--blend", str(koala), "--target", "koala", "--cache", str(cache),
                    "--samples", SAMPLES, "--hidden", "16", "--quiet")
    assert again.returncode == 0 and "ExprGen model" in again.stdout
    assert "\n  loaded from the cache in" in again.stdout.split("ExprGen model", 1)[1]


def test_landmarks_file_round_trip(koala, tmp_path):
    out = tmp_path / "koala.landmarks.json"
    proc = run_cli("character", "landmarks", "--blend", str(koala), "--target", "koala", "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-2000:]
    data = json.loads(out.read_text())
    assert data["format"] == "mimic-character-landmarks" and data["version"] == 1
    assert len(data["vertices"]) == 20 and isinstance(data["vertices"]["nose_tip"], int)
    assert "unreliable" in proc.stdout and f"wrote {out}" in proc.stdout
    # the file (edited: a subset) goes back in
    data["vertices"] = {k: data["vertices"][k] for k in ("eye_outer_left", "eye_outer_right", "nose_tip",
                                                         "lip_upper", "lip_lower", "chin")}
    out.write_text(json.dumps(data))
    proc = run_cli("character", "prepare", "--blend", str(koala), "--target", "koala",
                   "--cache", str(tmp_path / "c"), "--samples", "5", "--landmarks", f"koala={out}")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "brow_inner_left" in proc.stdout and "missing" in proc.stdout
    assert re.search(rf"nose_tip +{data['vertices']['nose_tip']} +1\.00\n", proc.stdout)


@pytest.mark.parametrize("step", ["prepare", "train", "landmarks"])
def test_bad_object(step, koala, odd_blend, tmp_path):
    extra = ["--out", str(tmp_path / "x.json")] if step == "landmarks" else ["--cache", str(tmp_path)]
    assert_input_error(run_cli("character", step, "--blend", str(koala), "--target", "nope", *extra),
                       "object 'nope' not found")
    assert_input_error(run_cli("character", step, "--blend", str(odd_blend), "--target", "Rig", *extra),
                       "armature, not a mesh")
    assert not list(tmp_path.iterdir())


def test_mesh_without_shape_keys(odd_blend, tmp_path):
    assert_input_error(run_cli("character", "prepare", "--blend", str(odd_blend), "--target", "Plain",
                               "--cache", str(tmp_path)), "no shape keys")
    assert not list(tmp_path.iterdir())


def test_no_face_on_the_render(odd_blend, tmp_path):
    out = tmp_path / "box.json"
    proc = run_cli("character", "landmarks", "--blend", str(odd_blend), "--target", "Box", "--out", str(out))
    assert_input_error(proc, "no face found", "landmark file")
    assert not out.exists()
    proc = run_cli("character", "prepare", "--blend", str(odd_blend), "--target", "Box", "--cache", str(tmp_path),
                   "--samples", "2")
    assert_input_error(proc, "no face found", "cli.py character landmarks")


def test_bad_landmark_files(koala, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "mimic-character-landmarks", "version": 1, "vertices": {"nose": 3}}))
    cache = tmp_path / "cache"
    base = ("character", "prepare", "--blend", str(koala), "--target", "koala", "--cache", str(cache))
    assert_input_error(run_cli(*base, "--landmarks", f"koala={bad}"), "unknown landmark name 'nose'")
    bad.write_text(json.dumps({"format": "mimic-character-landmarks", "version": 1, "vertices": {"chin": 10 ** 7}}))
    assert_input_error(run_cli(*base, "--landmarks", f"koala={bad}"), "out of range")
    bad.write_text("{not json")
    assert_input_error(run_cli(*base, "--landmarks", f"koala={bad}"), str(bad.name))
    assert_input_error(run_cli(*base, "--landmarks", f"koala={tmp_path / 'missing.json'}"), "not found")
    assert_input_error(run_cli(*base, "--landmarks", "koala"), "OBJECT=FILE.json")
    assert_input_error(run_cli(*base, "--landmarks", f"other={bad}"), "not the --target koala")
    assert not cache.exists() or not list(cache.iterdir())


def test_help_and_usage(koala):
    proc = run_cli("character", "--help")
    assert proc.returncode == 0 and all(s in proc.stdout for s in ("prepare", "train", "landmarks"))
    proc = run_cli("character", "train", "--help")
    assert proc.returncode == 0 and "--retrain" in proc.stdout and "--use-coefficients" in proc.stdout
    assert_input_error(run_cli("character", "prepare", "--target", "koala"), "--blend")
    assert_input_error(run_cli("character", "landmarks", "--blend", str(koala), "--target", "koala"), "--out")


def test_bone_range_refusals(odd_blend, tmp_path):
    """--bone-range: a malformed text, and an armature that deforms no target, exit 2 before any work."""
    base = ["character", "prepare", "--blend", str(odd_blend), "--target", "Box", "--cache", str(tmp_path)]
    assert_input_error(run_cli(*base, "--bone-range", "Rig:jaw=0:1"), "is not of the form")
    assert_input_error(run_cli(*base, "--bone-range", 'Rig:pose.bones["jaw"].location[2]=-0.1:0.1'),
                       "armature 'Rig' deforms none of the targets (Box)")
    assert not list(tmp_path.iterdir())
