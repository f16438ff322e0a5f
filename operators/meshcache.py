"""The mesh-cache output of a method that writes the whole mesh (``cyclegan``, issue 10; bpy layer).

``write_pc2`` writes a Point Cache 2 file (the format Blender's Mesh Cache modifier reads: the header
``POINTCACHE2\\0``, version 1, point count, start frame, sample rate, sample count, then float32 xyz per
point per sample); ``apply`` writes one next to the .blend and adds (or updates) a Mesh Cache modifier
on the object that plays it at scene frames, with a path relative to the .blend (``//NAME.pc2``), so the
.blend and its cache move together. The modifier overwrites the evaluated mesh (shape keys included):
switch it off in the modifier stack to see the shape-key projection baked under it.
"""
from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np

from ..addon.errors import InputError

MODIFIER = "Mimic Mesh Cache"


def write_pc2(path, vertices: np.ndarray, start_frame: float = 0.0, sample_rate: float = 1.0) -> None:
    """(M, V, 3) positions → a PC2 file at ``path`` (atomically)."""
    from ..addon.io import atomic
    v = np.ascontiguousarray(np.asarray(vertices, "<f4"))
    if v.ndim != 3 or v.shape[2] != 3:
        raise InputError(f"a mesh cache needs (frames, vertices, 3) positions, got {v.shape}")
    head = b"POINTCACHE2\0" + struct.pack("<iiffi", 1, v.shape[1], float(start_frame), float(sample_rate), v.shape[0])
    with atomic.atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(head)
            fh.write(v.tobytes())


def read_pc2(path) -> tuple[dict, np.ndarray]:
    """(header {points, start, rate, samples}, (samples, points, 3) float32) of a PC2 file."""
    data = Path(path).read_bytes()
    if data[:12] != b"POINTCACHE2\0":
        raise InputError(f"{path} is not a PC2 file")
    _, points, start, rate, samples = struct.unpack("<iiffi", data[12:32])
    v = np.frombuffer(data[32:32 + 12 * points * samples], "<f4").reshape(samples, points, 3)
    return {"points": points, "start": start, "rate": rate, "samples": samples}, v


def filled(vertices: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """Frames without a face (NaN rows) hold the nearest earlier frame's mesh (the rest before the first)."""
    v = np.array(vertices, np.float32)
    ok = np.isfinite(v).all(axis=(1, 2))
    last = np.asarray(rest, np.float32)
    if ok.any():
        last = v[np.flatnonzero(ok)[0]]
    for i in range(len(v)):
        if ok[i]:
            last = v[i]
        else:
            v[i] = last
    return v


def default_path(obj, take: str | None, blend: str | os.PathLike) -> Path:
    """``<blend folder>/<blend stem>_<object>[_<take>].pc2``."""
    import bpy
    blend = Path(blend)
    parts = [blend.stem, obj.name] + ([take] if take else [])
    name = bpy.path.clean_name("_".join(parts)) + ".pc2"
    return blend.parent / name


def apply(obj, frames: np.ndarray, vertices: np.ndarray, blend: str | os.PathLike | None = None,
          take: str | None = None, path: str | os.PathLike | None = None) -> dict:
    """Write the cache of (M,) scene ``frames`` and their (M, V, 3) object-space ``vertices`` next to
    ``blend`` (the .blend the scene is or will be saved as; default the open file) and point
    ``obj``'s Mesh Cache modifier at it. Returns ``{"file", "modifier", "frames", "vertices"}``."""
    import bpy
    blend = blend or bpy.data.filepath
    if not blend:
        raise InputError("the mesh-cache output writes its PC2 file next to the .blend: save the .blend first "
                         "(or choose the shape-key output)")
    if obj.type != "MESH" or len(obj.data.vertices) != vertices.shape[1]:
        raise InputError(f"'{obj.name}': the mesh cache has {vertices.shape[1]} vertices, the mesh "
                         f"{len(getattr(obj.data, 'vertices', []))}")
    blend = Path(blend).absolute()
    target = Path(path) if path else default_path(obj, take, blend)
    if target.parent.resolve() != blend.parent.resolve():
        raise InputError(f"the mesh cache {target} must lie next to {blend} (its path is stored relative to it)")
    rest = np.array([v.co[:] for v in obj.data.vertices], np.float32)
    write_pc2(target, filled(vertices, rest), start_frame=float(frames[0]) if len(frames) else 0.0)
    mod = obj.modifiers.get(MODIFIER)
    if mod is None or mod.type != "MESH_CACHE":
        mod = obj.modifiers.new(MODIFIER, "MESH_CACHE")
    mod.cache_format = "PC2"
    # relative to the open file now, so that saving the scene as ``blend`` (next to the cache) remaps it
    # to //NAME.pc2; an unsaved scene is saved there first by the caller, and keeps //NAME.pc2
    current = bpy.data.filepath
    mod.filepath = bpy.path.relpath(str(target), start=str(Path(current).parent)) if current else "//" + target.name
    mod.time_mode = "FRAME"
    mod.play_mode = "SCENE"
    mod.frame_start = float(frames[0]) if len(frames) else 0.0
    mod.frame_scale = 1.0
    mod.deform_mode = "OVERWRITE"
    mod.interpolation = "LINEAR"
    mod.forward_axis, mod.up_axis = "POS_Y", "POS_Z"
    mod.flip_axis = (False, False, False)
    return {"file": str(target), "modifier": mod.name, "frames": int(len(frames)), "vertices": int(vertices.shape[1])}
