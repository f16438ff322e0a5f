"""Bake speed benchmark (in bpy): 52 shape-key channels x 10,000 frames onto one mesh.

Run by ``python cli.py bench`` next to the tracking figures; it builds its own mesh, so it needs
no files.
"""
from __future__ import annotations

import time

import bpy
import numpy as np

from ..addon.channels import ARKIT_52
from ..addon.retarget.character import SHAPE_KEY, Control
from ..addon.retarget.core import TargetCurves
from .bake import bake


def bake_benchmark(frames: int = 10_000, repeat: int = 3) -> dict:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    mesh = bpy.data.meshes.new("bench")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [(0, 1, 2)])
    obj = bpy.data.objects.new("bench", mesh)
    bpy.context.scene.collection.objects.link(obj)
    obj.shape_key_add(name="Basis")
    for n in ARKIT_52:
        obj.shape_key_add(name=n)
    controls = [Control(SHAPE_KEY, obj.name, n) for n in ARKIT_52]
    rng = np.random.default_rng(0)
    curves = TargetCurves(obj.name, np.arange(1, frames + 1, dtype=np.float64), controls,
                          rng.random((frames, len(controls)), dtype=np.float32), {})
    times = []
    for i in range(repeat):
        t0 = time.perf_counter()
        record = bake(curves, f"bench{i}")
        times.append(time.perf_counter() - t0)
        assert record.keys == frames * len(controls)
    return {"frames": frames, "channels": len(controls), "seconds": times, "best": min(times)}


def report(r: dict) -> str:
    return "\n".join([
        "<!-- bake -->", "## Bake speed (`python cli.py bench`)", "",
        f"Baking {r['channels']} shape-key channels x {r['frames']:,} frames onto one mesh with bulk writes "
        "(`keyframe_points.add` + `foreach_set`), bpy " + bpy.app.version_string + ":", "",
        "| run | seconds |", "|---|---:|",
        *[f"| {i + 1} | {s:.3f} |" for i, s in enumerate(r["seconds"])],
        f"| **best** (target < 1 s) | **{r['best']:.3f}** |",
        "<!-- /bake -->", ""])
