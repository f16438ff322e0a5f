"""Render docs/img/bake_ict_head.png: three frames baked through the Mimic sidebar's operators.

    .venv/bin/python docs/img/render_bake_example.py

Opens ../shared/data/characters/ict_head.blend (ICT FaceKit head, MIT licence), puts a synthetic
three-frame performance (neutral, surprise, smile: numpy coefficients, no video) in the tracks
cache, runs mimic.target_add / mimic.automap / mimic.bake exactly as the buttons do, and renders
the three baked frames with Cycles (front orthographic camera, three sun lights) side by side.
"""
import math
import sys
from pathlib import Path

import bpy
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
import _package  # noqa: E402

mimic = _package.ensure()
from mimic.addon.channels import ARKIT_52, INDEX  # noqa: E402
from mimic.addon.io.tracks import Track, Tracks  # noqa: E402

OUT = ROOT / "docs" / "img" / "bake_ict_head.png"
SIZE = 256
POSES = {
    "neutral": {},
    "surprise": {"jawOpen": 0.55, "browInnerUp": 0.9, "browOuterUpLeft": 0.8, "browOuterUpRight": 0.8,
                 "eyeWideLeft": 0.7, "eyeWideRight": 0.7, "mouthFunnel": 0.3},
    "smile": {"mouthSmileLeft": 0.9, "mouthSmileRight": 0.9, "cheekSquintLeft": 0.5, "cheekSquintRight": 0.5,
              "eyeSquintLeft": 0.4, "eyeSquintRight": 0.4, "browDownLeft": 0.2, "browDownRight": 0.2},
}


def performance() -> Tracks:
    n = len(POSES)
    coeffs = np.zeros((n, len(ARKIT_52)), np.float32)
    for i, pose in enumerate(POSES.values()):
        for name, value in pose.items():
            coeffs[i, INDEX[name]] = value
    z = np.zeros((n, 3), np.float32)
    track = Track(0, np.arange(n, dtype=np.int32), np.zeros((n, 4), np.float32), np.ones(n, np.float32),
                  np.zeros(n, bool), np.full((n, 478, 3), np.nan, np.float32), z, z, np.zeros((n, 2, 2), np.float32),
                  coeffs)
    return Tracks("performance.mp4", "video", 24.0, 0, 0, n, n, np.arange(n) / 24.0, [], 0, "synthetic", [track])


def stage(scene):
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.data.type, cam.data.ortho_scale = "ORTHO", 0.34
    cam.location, cam.rotation_euler = (0.0, -1.0, 0.0), (math.pi / 2, 0.0, 0.0)
    scene.collection.objects.link(cam)
    scene.camera = cam
    for name, rot, energy in (("Key", (50, 0, -35), 3.5), ("Fill", (70, 0, 50), 1.5), ("Rim", (-60, 0, 180), 2.0)):
        sun = bpy.data.objects.new(name, bpy.data.lights.new(name, "SUN"))
        sun.data.energy = energy
        sun.rotation_euler = tuple(math.radians(a) for a in rot)
        scene.collection.objects.link(sun)
    r = scene.render
    r.engine, r.resolution_x, r.resolution_y, r.resolution_percentage = "CYCLES", SIZE, SIZE, 100
    r.film_transparent = False
    scene.cycles.samples, scene.cycles.device = 16, "CPU"
    try:
        scene.cycles.use_denoising = True
    except AttributeError:
        pass


def main():
    bpy.ops.wm.open_mainfile(filepath=str(ROOT.parent / "shared" / "data" / "characters" / "ict_head.blend"))
    mimic.register()
    from mimic.operators import state
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 24, 1.0
    state.remember(scene, performance())
    scene.mimic.filter = "none"
    head = bpy.data.objects["ict_head"]
    bpy.context.view_layer.objects.active = head
    head.select_set(True)
    bpy.ops.mimic.target_add()
    bpy.ops.mimic.automap()
    print(scene.mimic.status)
    bpy.ops.mimic.bake()
    print(scene.mimic.status)
    stage(scene)
    import cv2
    tiles = []
    tmp = Path(bpy.app.tempdir) / "mimic_frame.png"
    for i, label in enumerate(POSES):
        scene.frame_set(scene.frame_start + i)
        scene.render.filepath = str(tmp)
        bpy.ops.render.render(write_still=True)
        tile = cv2.imread(str(tmp))
        band = np.empty((24, SIZE, 3), np.uint8)
        band[:] = tile[0, 0]                                # a caption strip in the background colour
        cv2.putText(band, f"frame {scene.frame_start + i}: {label}", (8, 17), cv2.FONT_HERSHEY_SIMPLEX,
                    0.45, (235, 235, 235), 1, cv2.LINE_AA)
        tiles.append(np.concatenate([band, tile], axis=0))
    OUT.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(OUT), np.concatenate(tiles, axis=1))
    print("wrote", OUT)
    mimic.unregister()      # the bpy module hangs at exit while Python-defined classes are registered


if __name__ == "__main__":
    main()
