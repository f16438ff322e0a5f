"""Rigify face rigs (issue 12): pose-bone location channels offered as controls with ranges, and the
arkit method mapping ARKit channels onto them by what each bone measurably moves.

The rig is generated here from Rigify's human meta-rig (Rigify ships with Blender); a face mesh is
bound to the generated rig's DEF face bones (vertices along each bone, weight 1), so the
measurement reads a deformed mesh as it would on a production character."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from support import ROOT  # noqa: E402

import mimic  # noqa: E402,F401
from mimic.addon.channels import INDEX  # noqa: E402


GENERATE = r"""
import os, sys
import bpy, addon_utils
import numpy as np
bpy.ops.wm.read_factory_settings(use_empty=True)
addon_utils.enable("rigify", default_set=True)     # headless: registered in the preferences too
bpy.ops.object.armature_human_metarig_add()
meta = bpy.context.object
bpy.ops.pose.rigify_generate()
rig = next(o for o in bpy.data.objects if o.type == "ARMATURE" and o is not meta)
bpy.data.objects.remove(meta)
face = [b for b in rig.data.bones if any(c.name.startswith("Face") for c in b.collections)]
heads = np.array([b.head_local for b in face])
lo, hi = heads.min(0), heads.max(0)
defs = [b for b in rig.data.bones if b.use_deform and b.name != "DEF-spine.006"
        and np.all(np.array(b.head_local) >= lo - 1e-3) and np.all(np.array(b.head_local) <= hi + 1e-3)]
verts, groups = [], []
for b in defs:
    h, t = np.array(b.head_local), np.array(b.tail_local)
    for f in (0.0, 1 / 3, 2 / 3, 1.0):
        verts.append(tuple(h + (t - h) * f))
        groups.append(b.name)
mesh = bpy.data.meshes.new("Face")
mesh.from_pydata(verts, [(k, k + 1) for k in range(len(verts) - 1) if groups[k] == groups[k + 1]], [])
obj = bpy.data.objects.new("Face", mesh)
bpy.context.scene.collection.objects.link(obj)
for name in dict.fromkeys(groups):
    obj.vertex_groups.new(name=name).add([k for k, n in enumerate(groups) if n == name], 1.0, "REPLACE")
obj.modifiers.new("Armature", "ARMATURE").object = rig
bpy.context.scene.render.fps = 25
bpy.ops.wm.save_as_mainfile(filepath=sys.argv[1])
sys.stdout.flush()
os._exit(0)
"""


def _generate(path):
    """Rigify's human meta-rig generated in a child process, with a face mesh bound to the DEF face
    bones, saved to ``path``. In a child because a process that ran ``rigify_generate`` with the bpy
    4.5 module hangs at interpreter exit (a futex wait after the leak report); the child leaves with
    ``os._exit``."""
    script = path.parent / "generate_rigify.py"
    script.write_text(GENERATE)
    proc = subprocess.run([sys.executable, str(script), str(path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and path.exists(), proc.stdout[-2000:] + proc.stderr[-2000:]


@pytest.fixture(scope="module")
def rigify_blend(tmp_path_factory):
    path = tmp_path_factory.mktemp("rigify") / "rigify_face.blend"
    _generate(path)
    return path


def _open(path):
    bpy.ops.wm.open_mainfile(filepath=str(path))
    return bpy.data.objects["rig"]


def _lid_z(rig, location) -> float:
    """Mean height of the mesh vertices bound to the left upper lid with lid.T.L.002 at ``location``."""
    face = bpy.data.objects["Face"]
    group = face.vertex_groups["DEF-lid.T.L.002"].index
    idx = [v.index for v in face.data.vertices if any(g.group == group for g in v.groups)]
    rig.pose.bones["lid.T.L.002"].location = location
    dg = bpy.context.evaluated_depsgraph_get()
    dg.update()
    ev = face.evaluated_get(dg)
    me = ev.to_mesh()
    z = float(np.mean([me.vertices[i].co.z for i in idx]))
    ev.to_mesh_clear()
    rig.pose.bones["lid.T.L.002"].location = (0, 0, 0)
    return z


def test_rigify_face_location_controls_and_mapping(rigify_blend):
    from mimic.addon.methods.arkit.naming import auto_match
    from mimic.addon.retarget.character import BONE
    from mimic.operators import rig_face
    from mimic.operators.scene_data import describe
    rig = _open(rigify_blend)
    rig_face.clear_cache()
    ch = describe(rig)
    loc = [c for c in ch.controls if c.kind == BONE and c.channel.startswith("location")]
    bones = {c.name for c in loc}
    assert {"lips.L", "lips.R", "lid.T.L.002", "lid.B.R.002", "brow.T.L.002", "jaw_master", "lip.T", "lip.B"} <= bones
    assert not any(b.startswith(("ORG-", "DEF-", "MCH-")) for b in bones)
    assert not bones & {"head", "eye.L", "eye.R", "torso", "hand_ik.L"}      # face only; pose bones excluded
    head = rig.data.bones["head"].length
    assert ch.face_scale == pytest.approx(head)
    assert all(c.minimum == pytest.approx(-0.25 * head) and c.maximum == pytest.approx(0.25 * head) for c in loc)
    mapping = auto_match(ch)
    rows = [r for r in mapping.rows if "location" in r.target]
    assert not mapping.mirrored
    side_x = {b.name: b.head_local.x for b in rig.data.bones}
    for r in rows:                                   # sides never swapped: Left sources drive +X bones
        bone = r.target.split('"')[1]
        if r.source in ("mouthLeft", "mouthRight", "jawLeft", "jawRight"):
            continue                                 # directions, not sides
        if r.source.endswith("Left"):                # (mid-plane bones take half of each side)
            assert side_x[bone] > -1e-4, (r.source, bone)
        elif r.source.endswith("Right"):
            assert side_x[bone] < 1e-4, (r.source, bone)
    targets = {r.source: {t.split('"')[1] for t in [x.target for x in rows if x.source == r.source]} for r in rows}
    assert "lid.T.L.002" in targets["eyeBlinkLeft"] and "lid.T.R.002" in targets["eyeBlinkRight"]
    assert {"lips.L"} <= targets["mouthSmileLeft"] and "jaw_master" in targets["jawOpen"]
    assert "brow.T.L.002" in targets["browOuterUpLeft"] and "lip.B" in targets["mouthLowerDownLeft"]
    # eyeBlinkLeft at full strength moves the left upper lid down (closing), by ~1.5 cm on this head
    blink = np.zeros(3)
    for r in rows:
        if r.source == "eyeBlinkLeft" and '"lid.T.L.002"' in r.target:
            blink[int(r.target[-2])] = r.gain
    rest, closed = _lid_z(rig, (0, 0, 0)), _lid_z(rig, tuple(blink))
    assert closed < rest - 0.04 * head, (rest, closed)
    # a bone whose name says .L but which sits at -X: driven by the actor's right, reported mirrored
    motions = dict(ch.bone_motions)
    swapped = {"L": "R", "R": "L"}
    sides = {k: (swapped[v] if '"lips.' in k and v else v) for k, v in ch.measured_sides.items()}
    import dataclasses
    flipped = auto_match(dataclasses.replace(ch, measured_sides=sides, bone_motions=motions))
    smile = {r.target.split('"')[1] for r in flipped.rows if r.source == "mouthSmileLeft" and "location" in r.target}
    assert smile == {"lips.R"}
    assert any('pose.bones["lips.L"]: named Left, moves the right side: mirrored' in n for n in flipped.mirrored)


def test_rigify_face_retarget_obama_cli(tmp_path, rigify_blend, obama_tracks):
    from mimic.addon import save_tracks
    tracks_json = save_tracks(obama_tracks, tmp_path / "obama.json")
    out, rep = tmp_path / "out.blend", tmp_path / "report.json"
    proc = subprocess.run([sys.executable, str(ROOT / "cli.py"), "retarget", "--blend", str(rigify_blend),
                           "--tracks", str(tracks_json), "--target", "rig", "--method", "arkit",
                           "--filter", "none", "--out", str(out), "--report", str(rep)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    target = json.loads(rep.read_text())["targets"][0]
    keyed = set(target["channels_keyed"])
    for bone, axis in (("lid.T.L.002", 1), ("lid.T.R.002", 1), ("lips.L", 0), ("lips.R", 0), ("jaw_master", 1)):
        assert f'rig:pose.bones["{bone}"].location[{axis}]' in keyed, (bone, sorted(keyed)[:20])
    rig = _open(out)
    action = rig.animation_data.action
    fcurves = ([fc for layer in action.layers for strip in layer.strips
                for fc in strip.channelbag(rig.animation_data.action_slot).fcurves]
               if hasattr(action, "slots") else list(action.fcurves))
    fc = {(f.data_path, f.array_index): f for f in fcurves}
    lid = fc[('pose.bones["lid.T.L.002"].location', 1)]
    assert len(lid.keyframe_points) > 10
    # the left upper lid goes lowest where obama's left eye blinks most, and the left lid follows the
    # actor's left eye (eyeBlinkLeft), the right lid the right one: sides never swapped
    coeffs = obama_tracks.dense(obama_tracks.main_track())["coefficients"].astype(np.float64)
    start = bpy.context.scene.frame_start
    n = len(coeffs)
    values = {s: np.array([fc[(f'pose.bones["lid.T.{s}.002"].location', 1)].evaluate(start + i)
                           for i in range(n)]) for s in "LR"}
    for s, name in (("L", "eyeBlinkLeft"), ("R", "eyeBlinkRight")):
        blink = coeffs[:, INDEX[name]]
        ok = np.isfinite(blink)
        assert np.corrcoef(values[s][ok], blink[ok])[0, 1] < -0.8, s    # more blink: lid bone lower
    jaw = np.array([fc[('pose.bones["jaw_master"].location', 1)].evaluate(start + i) for i in range(n)])
    assert np.ptp(jaw) > 1e-3
