"""Mesh arrays for position maps (bpy layer of ``addon/methods/cyclegan/posmap.py``).

``mesh_arrays`` reads an object's *evaluated* mesh (through the depsgraph, so shape keys, drivers,
armatures and other modifiers apply) in bulk with ``foreach_get``: vertex positions, each loop's
vertex, the loop triangles' loops and the active UV layer's per-loop UVs (None without a UV
layer). ``shape_key_poses`` evaluates the mesh with each shape key alone at full strength (1.0),
the poses the position-map layout is fitted to and its round trip is measured on; every shape-key
value is restored afterwards.
"""
from __future__ import annotations

import bpy
import numpy as np

from ..addon.errors import InputError
from ..addon.methods.cyclegan.posmap import MeshArrays


def _evaluated(obj):
    depsgraph = bpy.context.evaluated_depsgraph_get()
    depsgraph.update()
    return obj.evaluated_get(depsgraph)


def mesh_arrays(obj) -> MeshArrays:
    """The evaluated mesh of ``obj`` as ``MeshArrays`` (object space)."""
    if obj is None or obj.type != "MESH":
        kind = "nothing" if obj is None else f"a {obj.type.lower()}"
        raise InputError(f"'{getattr(obj, 'name', obj)}' is {kind}, not a mesh: give the character's face mesh")
    ev = _evaluated(obj)
    mesh = ev.to_mesh()
    try:
        mesh.calc_loop_triangles()
        nv, nl, nt = len(mesh.vertices), len(mesh.loops), len(mesh.loop_triangles)
        if nt == 0:
            raise InputError(f"'{obj.name}' has no faces: a position map needs a surface")
        co = np.empty(nv * 3, np.float32)
        mesh.vertices.foreach_get("co", co)
        loop_vertex = np.empty(nl, np.int32)
        mesh.loops.foreach_get("vertex_index", loop_vertex)
        tri_loops = np.empty(nt * 3, np.int32)
        mesh.loop_triangles.foreach_get("loops", tri_loops)
        uv = None
        layer = mesh.uv_layers.active
        if layer is not None:
            uv = np.empty(nl * 2, np.float32)
            layer.data.foreach_get("uv", uv)
            uv = uv.reshape(-1, 2)
    finally:
        ev.to_mesh_clear()
    return MeshArrays(co.reshape(-1, 3), loop_vertex, tri_loops.reshape(-1, 3), uv)


def positions(obj) -> np.ndarray:
    """(V, 3) float32 positions of ``obj``'s evaluated mesh as it stands."""
    ev = _evaluated(obj)
    mesh = ev.to_mesh()
    try:
        co = np.empty(len(mesh.vertices) * 3, np.float32)
        mesh.vertices.foreach_get("co", co)
    finally:
        ev.to_mesh_clear()
    return co.reshape(-1, 3)


def shape_key_poses(obj, names=None) -> tuple[list[str], np.ndarray]:
    """(names, (K, V, 3) float32): the evaluated mesh with each shape key (other than the reference)
    alone at 1.0 and every other key at 0; all values are restored afterwards."""
    keys = obj.data.shape_keys if obj.type == "MESH" else None
    if keys is None or len(keys.key_blocks) < 2:
        return [], np.zeros((0, len(obj.data.vertices), 3), np.float32)
    blocks = [kb for kb in keys.key_blocks if kb != keys.reference_key and (names is None or kb.name in names)]
    saved = {kb.name: kb.value for kb in keys.key_blocks}
    mute = {kb.name: kb.mute for kb in keys.key_blocks}
    out = []
    try:
        for kb in keys.key_blocks:
            kb.value = 0.0
        base = len(positions(obj))
        for kb in blocks:
            kb.mute = False
            kb.value = 1.0
            p = positions(obj)
            if len(p) != base:
                raise InputError(f"'{obj.name}': the evaluated mesh changes its vertex count with '{kb.name}'")
            out.append(p)
            kb.value = 0.0
    finally:
        for kb in keys.key_blocks:
            kb.value = saved[kb.name]
            kb.mute = mute[kb.name]
        _evaluated(obj)
    return [kb.name for kb in blocks], (np.stack(out) if out else np.zeros((0, base, 3), np.float32))


def neutral_arrays(obj) -> MeshArrays:
    """``mesh_arrays`` with every shape key at 0 (the neutral the map is relative to); the
    values are restored afterwards."""
    keys = obj.data.shape_keys if obj.type == "MESH" else None
    saved = {kb.name: kb.value for kb in keys.key_blocks} if keys is not None else {}
    try:
        if keys is not None:
            for kb in keys.key_blocks:
                kb.value = 0.0
        return mesh_arrays(obj)
    finally:
        if keys is not None:
            for kb in keys.key_blocks:
                kb.value = saved[kb.name]
            _evaluated(obj)
