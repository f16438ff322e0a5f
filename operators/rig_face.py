"""Face-rig bones in Blender: which pose bones' location channels are offered as controls, their
ranges, and what each moves (measured on the deformed face through the depsgraph).

Offered (``face_control_bones``): the control bones of an armature's face, i.e. bones that are
not Rigify mechanism / deform / original bones (``ORG-``, ``DEF-``, ``MCH-``, ``VIS-``, ``WGT-``),
not deforming themselves, not hidden and in at least one visible bone collection (or in none),
not connected to their parent (a connected bone cannot translate), with at least one unlocked
location axis, and in the face: in a bone collection whose name starts with "Face" (Rigify's
Face, Face (Primary), Face (Secondary)), or, on rigs without such collections, a descendant of the
head bone. The head and eye bones themselves are left out (head / eye pose drives their rotation).

Ranges (``location_ranges``): a Limit Location constraint in local space on the bone declares
them (each side it limits); otherwise ``± LOCATION_RANGE`` of the head size (``face_scale``:
the head bone's length, else the face bones' extent): Rigify's face controls have no limits, and
0.25 of the meta-rig's 0.2 m head gives ± 5 cm, more than any lip, lid or jaw move needs.

Motions (``measure_motions``): each role bone (``methods.arkit.rigify.ROLES``) is moved along
each location axis by a twentieth of its range, the depsgraph is evaluated and the displacement of
the face is read back: the vertices of the meshes the armature deforms (Armature modifier,
``foreach_get`` on the evaluated mesh), or, when no mesh is bound, the heads and tails of the
rig's deform bones. The motion of an axis is the mean displacement of the vertices that move at
least half as far as the one moving most, per unit of location, in the armature's space (the
character space: +X its left, +Z up, facing -Y). Results are cached per rig and bound meshes.
"""
from __future__ import annotations

import hashlib
import re

import bpy
import numpy as np

from ..addon.methods.arkit import rigify

MECHANISM = re.compile(r"^(ORG|DEF|MCH|VIS|WGT)[-_.]")
FACE_COLLECTION = re.compile(r"^face\b", re.I)
LOCATION_RANGE = 0.25      # default ± share of the head size
STEP = 0.05                # measuring step: share of the range (small: the face moves linearly)
_CACHE: dict = {}


def _visible(bone) -> bool:
    if bone.hide:
        return False
    cols = list(bone.collections)
    return not cols or any(getattr(c, "is_visible_effectively", c.is_visible) for c in cols)


def _descends(bone, ancestor: str) -> bool:
    b = bone.parent
    while b is not None:
        if b.name == ancestor:
            return True
        b = b.parent
    return False


def face_control_bones(arm, head_bone: str = "", eye_bones=("", "")) -> list[str]:
    """Names of the face control bones whose location channels are offered (see the module doc)."""
    bones = arm.data.bones
    has_face = any(FACE_COLLECTION.match(c.name) for c in arm.data.collections_all)
    skip = {head_bone, *eye_bones} - {""}
    out = []
    for b in bones:
        if b.name in skip or MECHANISM.match(b.name) or b.use_deform or b.use_connect or not _visible(b):
            continue
        if all(arm.pose.bones[b.name].lock_location):
            continue
        if has_face:
            if not any(FACE_COLLECTION.match(c.name) for c in b.collections):
                continue
        elif not (head_bone and _descends(b, head_bone)):
            continue
        out.append(b.name)
    return out


def face_scale(arm, head_bone: str, bones) -> float:
    """The head's size: the head bone's length, else the extent of the face bones' heads."""
    if head_bone and head_bone in arm.data.bones:
        return float(arm.data.bones[head_bone].length)
    if not bones:
        return 0.0
    heads = np.array([arm.data.bones[n].head_local for n in bones], float)
    return float(np.ptp(heads, axis=0).max())


def location_ranges(pb, scale: float) -> list[tuple[float, float] | None]:
    """Per location axis ``(min, max)``: a local-space Limit Location constraint's declared sides,
    the default ``± LOCATION_RANGE * scale`` for the rest; None for a locked or zero-range axis."""
    default = LOCATION_RANGE * scale
    declared: list[list] = [[None, None] for _ in range(3)]
    for con in pb.constraints:
        if con.type != "LIMIT_LOCATION" or con.mute or con.owner_space != "LOCAL":
            continue
        for i, axis in enumerate("xyz"):
            lo, hi = declared[i]
            if getattr(con, f"use_min_{axis}"):
                v = getattr(con, f"min_{axis}")
                declared[i][0] = v if lo is None else max(lo, v)
            if getattr(con, f"use_max_{axis}"):
                v = getattr(con, f"max_{axis}")
                declared[i][1] = v if hi is None else min(hi, v)
    ranges = [(-default if lo is None else lo, default if hi is None else hi) for lo, hi in declared]
    out = []
    for i, (lo, hi) in enumerate(ranges):
        out.append(None if pb.lock_location[i] or hi - lo <= 1e-9 else (float(lo), float(hi)))
    return out


def deformed_meshes(arm) -> list:
    """Mesh objects the armature deforms through an enabled Armature modifier."""
    return [o for o in bpy.data.objects if o.type == "MESH" and any(
        m.type == "ARMATURE" and m.object == arm and m.show_viewport for m in o.modifiers)]


def _points(arm, meshes, dg) -> np.ndarray:
    """The face points in the armature's space: evaluated mesh vertices, else deform-bone ends."""
    inv = np.array(arm.evaluated_get(dg).matrix_world.inverted(), float)
    if meshes:
        parts = []
        for o in meshes:
            ev = o.evaluated_get(dg)
            me = ev.to_mesh()
            try:
                co = np.empty(3 * len(me.vertices), np.float32)
                me.vertices.foreach_get("co", co)
            finally:
                ev.to_mesh_clear()
            m = inv @ np.array(ev.matrix_world, float)
            co = co.reshape(-1, 3).astype(np.float64)
            parts.append(co @ m[:3, :3].T + m[:3, 3])
        return np.vstack(parts) if parts else np.zeros((0, 3))
    pose = arm.evaluated_get(dg).pose
    pts = [p for pb in pose.bones if pb.bone.use_deform for p in (pb.head, pb.tail)]
    return np.array(pts, float).reshape(-1, 3)


def _digest(arm, meshes, bones) -> str:
    h = hashlib.sha1()
    h.update(arm.name.encode())
    for n in bones:
        b = arm.data.bones[n]
        h.update(n.encode())
        h.update(np.array([*b.head_local, *b.tail_local], np.float32).tobytes())
    for o in meshes:
        h.update(o.name.encode())
        h.update(np.array([len(o.data.vertices), len(o.vertex_groups)], np.int64).tobytes())
    return h.hexdigest()


def measure_motions(arm, bones, ranges: dict) -> dict:
    """Bone name -> ((dx, dy, dz) per unit of location[0], [1], [2]) for the role bones among
    ``bones`` (``ranges``: bone -> ``location_ranges``); the pose is restored afterwards."""
    wanted = [b for b in rigify.role_bones(bones) if any(ranges.get(b) or ())]
    if not wanted:
        return {}
    meshes = deformed_meshes(arm)
    key = _digest(arm, meshes, wanted)
    if key in _CACHE:
        return _CACHE[key]
    dg = bpy.context.evaluated_depsgraph_get()
    dg.update()
    base = _points(arm, meshes, dg)
    out = {}
    for name in wanted:
        pb = arm.pose.bones[name]
        saved = tuple(pb.location)
        rows = []
        try:
            for i, r in enumerate(ranges[name]):
                if r is None or not len(base):
                    rows.append((0.0, 0.0, 0.0))
                    continue
                step = STEP * (r[1] if r[1] > 0 else -r[0])
                pb.location[i] = saved[i] + step
                dg.update()
                d = _points(arm, meshes, dg) - base
                pb.location[i] = saved[i]
                mag = np.linalg.norm(d, axis=1)
                top = mag >= 0.5 * mag.max() if mag.max() > 1e-9 else np.zeros(len(mag), bool)
                rows.append(tuple(float(v) for v in (d[top].mean(axis=0) / step if top.any() else np.zeros(3))))
        finally:
            pb.location = saved
        out[name] = tuple(rows)
    dg.update()
    _CACHE[key] = out
    return out


def clear_cache() -> None:
    _CACHE.clear()
