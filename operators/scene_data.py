"""Reading Blender data for the core: targets as ``Character`` descriptions, scene timing.

This is the only place that knows how shape keys, pose bones and custom properties are laid out
in Blender; the core sees plain ``Control`` records and the baker writes back by data path.
"""
from __future__ import annotations

import json

import bpy
import numpy as np

from ..addon.retarget.character import (BONE, BONE_RANGE_FORM, OBJECT, PROPERTY, SHAPE_KEY, Character, Control,
                                        format_bone_range, parse_bone_range)
from ..addon.errors import InputError

HEAD_BONE_NAMES = ("head", "Head", "HEAD", "DEF-head", "ORG-head", "head.x", "Head_M", "mixamorig:Head", "J_Bip_C_Head")
EYE_BONE_NAMES = (("eye.R", "Eye.R", "eye_R", "Eye_R", "DEF-eye.R", "RightEye", "J_Adj_R_FaceEye", "mixamorig:RightEye"),
                  ("eye.L", "Eye.L", "eye_L", "Eye_L", "DEF-eye.L", "LeftEye", "J_Adj_L_FaceEye", "mixamorig:LeftEye"))


def get_object(name: str) -> bpy.types.Object:
    obj = bpy.data.objects.get(name)
    if obj is None:
        names = ", ".join(sorted(o.name for o in bpy.data.objects if o.type in {"MESH", "ARMATURE", "EMPTY"}))
        raise InputError(f"object '{name}' not found in the scene (objects: {names})")
    return obj


def _rna_range(owner, name: str) -> tuple[float, float]:
    ui = owner.id_properties_ui(name).as_dict() if hasattr(owner, "id_properties_ui") else {}
    lo = ui.get("soft_min", ui.get("min", 0.0))
    hi = ui.get("soft_max", ui.get("max", 1.0))
    return float(lo), float(hi)


def _custom_props(owner, obj_name: str, bone: str = "") -> list[Control]:
    out = []
    for key in owner.keys():
        if key.startswith("_") or key in {"cycles"}:
            continue
        value = owner[key]
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            lo, hi = _rna_range(owner, key)
            out.append(Control(PROPERTY, obj_name, key, bone=bone, minimum=lo, maximum=hi))
    return out


def _pick_bone(arm: bpy.types.Object, wanted: str | None, candidates) -> str:
    if wanted:
        if wanted not in arm.pose.bones:
            raise InputError(f"bone '{wanted}' not found in armature '{arm.name}'")
        return wanted
    for name in candidates:
        if name in arm.pose.bones:
            return name
    return ""


SIDE_SHARE = 0.5     # |sum(d*x)| / sum(d*|x|) above this: the displacement is clearly on one side
BONE_SIDE = 0.002    # a bone head this far off the mid-plane (share of the rig's extent) has a side


def _side(value: float, limit: float) -> str:
    return "L" if value > limit else "R" if value < -limit else ""


def _coords(kb, n: int) -> np.ndarray:
    co = np.empty(3 * n, np.float32)
    kb.data.foreach_get("co", co)
    return co.reshape(n, 3).astype(np.float64)


def _group_weights(mesh_obj, group_name: str, n: int) -> np.ndarray | None:
    group = mesh_obj.vertex_groups.get(group_name)
    if group is None:
        return None
    w = np.zeros(n)
    for v in mesh_obj.data.vertices:
        for g in v.groups:
            if g.group == group.index:
                w[v.index] = g.weight
    return w


def shape_key_sides(obj) -> dict[str, str]:
    """Shape key name -> the side its displacement lies on: "L" (+X in object space, the character's
    left when it faces -Y), "R" (-X) or "" (both sides, the mid-plane, or no displacement).

    The displacement is each key's offset from its relative key (weighted by its vertex group, if
    any); the side is that of the displacement-weighted mean x when it is clearly off the mid-plane
    (x = 0): ``|sum(d x)| > SIDE_SHARE * sum(d |x|)``."""
    key = obj.data.shape_keys
    n = len(obj.data.vertices)
    if key is None or not n:
        return {}
    ref_name = key.reference_key.name
    ref = _coords(key.reference_key, n)
    size = float(np.ptp(ref, axis=0).max()) or 1.0
    x = ref[:, 0]
    out = {}
    for kb in key.key_blocks:
        if kb.name == ref_name:
            continue
        rel_kb = kb.relative_key
        rel = ref if rel_kb is None or rel_kb.name in (ref_name, kb.name) else _coords(rel_kb, n)
        d = np.linalg.norm(_coords(kb, n) - rel, axis=1)
        if kb.vertex_group:
            w = _group_weights(obj, kb.vertex_group, n)
            if w is not None:
                d = d * w
        if d.max() < 1e-6 * size:
            out[kb.name] = ""
            continue
        total = float((d * np.abs(x)).sum())
        out[kb.name] = _side(float((d * x).sum()) / total, SIDE_SHARE) if total > 0 else ""
    return out


def bone_sides(arm) -> dict[str, str]:
    """Pose bone name -> the side of its head in armature space ("L": +X, "R": -X, "": mid-plane)."""
    bones = arm.data.bones
    if not len(bones):
        return {}
    heads = np.array([b.head_local for b in bones], float)
    tails = np.array([b.tail_local for b in bones], float)
    extent = float(np.ptp(np.vstack([heads, tails]), axis=0).max()) or 1.0
    return {b.name: _side(float(h[0]), BONE_SIDE * extent) for b, h in zip(bones, heads)}


def _measure_sides(obj, controls: list[Control]) -> dict[str, str]:
    """``Character.measured_sides``: shape keys by displacement, bone channels and pose-bone
    properties by the bone's head; object custom properties are not measured (left out)."""
    keys = shape_key_sides(obj) if obj.type == "MESH" else {}
    bones = bone_sides(obj) if obj.type == "ARMATURE" else {}
    out = {}
    for c in controls:
        if c.object != obj.name:
            continue
        if c.kind == SHAPE_KEY and c.name in keys:
            out[c.key] = keys[c.name]
        elif c.kind == BONE and c.name in bones:
            out[c.key] = bones[c.name]
        elif c.kind == PROPERTY and c.bone and c.bone in bones:
            out[c.key] = bones[c.bone]
    return out


def _face_locations(arm, char: Character) -> list[Control]:
    """The face control bones' location channels (``rig_face``: which bones, their ranges) as BONE
    controls ``location[0..2]``; sets ``char.face_scale`` and ``char.bone_motions`` (what each
    face-rig role bone moves, measured on the deformed face)."""
    from . import rig_face
    face = rig_face.face_control_bones(arm, char.head_bone, char.eye_bones)
    char.face_scale = rig_face.face_scale(arm, char.head_bone, face)
    out, ranges = [], {}
    for name in face:
        ranges[name] = rig_face.location_ranges(arm.pose.bones[name], char.face_scale)
        for axis, r in enumerate(ranges[name]):
            if r is not None:
                out.append(Control(BONE, arm.name, name, channel=f"location[{axis}]", minimum=r[0], maximum=r[1]))
    char.bone_motions = rig_face.measure_motions(arm, face, ranges)
    return out


def _driven(idb) -> set[tuple[str, int]]:
    """(data path, array index) of what a driver of ``idb`` sets (a key there would have no effect)."""
    ad = getattr(idb, "animation_data", None)
    return {(fc.data_path, fc.array_index) for fc in ad.drivers} if ad is not None else set()


def _driven_paths(idb) -> set[str]:
    """Data paths of ``idb`` that a driver sets, any index."""
    return {path for path, _ in _driven(idb)}


def _linked(idb) -> bool:
    """Linked from a library and not overridden: its animation would not be saved with this file."""
    return idb is not None and idb.library is not None and idb.override_library is None


def _check_editable(obj) -> None:
    """Refuse a target whose animated datablock is linked from another .blend: the keys baked onto it
    are not saved (the file stores only a reference), so a bake would silently be lost."""
    key = obj.data.shape_keys if obj.type == "MESH" and obj.data is not None else None
    if _linked(obj):
        raise InputError(f"'{obj.name}' is linked from {obj.library.filepath}: keys baked onto it would not be "
                         f"saved; make it local (Object > Relations > Make Local) in this file first")
    if _linked(key):
        raise InputError(f"the shape keys of '{obj.name}' are linked from {key.library.filepath} (a library "
                         f"override does not make them editable): keys baked onto them would not be saved; make "
                         f"the object and its data local (Object > Relations > Make Local > Selected Objects and Data)")


BONE_RANGES = "mimic_bone_ranges"    # custom property on a mesh: JSON list of declared bone ranges


def deforming_armatures(obj) -> list[str]:
    """Names of the armatures that deform ``obj`` (its Armature modifiers' objects, in modifier order)."""
    return [m.object.name for m in getattr(obj, "modifiers", ()) if m.type == "ARMATURE" and m.object is not None]


def check_bone_ranges(obj: bpy.types.Object, texts) -> list[Control]:
    """The declared bone channels ``texts`` (``character.parse_bone_range`` strings) of mesh ``obj``,
    checked against the scene: the armature exists and deforms ``obj`` (an Armature modifier), the
    bone exists, an Euler channel is not on an axis-angle bone, and no driver sets the channel."""
    out = []
    deformers = set(deforming_armatures(obj)) if obj.type == "MESH" else set()
    for text in texts:
        c = parse_bone_range(text)
        arm = bpy.data.objects.get(c.object)
        if arm is None or arm.type != "ARMATURE":
            raise InputError(f"bone range '{text}': '{c.object}' is not an armature in the scene")
        if c.object not in deformers:
            raise InputError(f"bone range '{text}': armature '{c.object}' does not deform '{obj.name}' "
                             f"(no Armature modifier on it names that armature)")
        pb = arm.pose.bones.get(c.name)
        if pb is None:
            raise InputError(f"bone range '{text}': bone '{c.name}' not found in armature '{arm.name}'")
        if c.channel.startswith("rotation_euler") and pb.rotation_mode == "AXIS_ANGLE":
            raise InputError(f"bone range '{text}': bone '{c.name}' uses axis-angle rotation; set it to "
                             f"quaternion or Euler")
        attr, _, rest = c.channel.partition("[")
        if (f'pose.bones["{bpy.utils.escape_identifier(c.name)}"].{attr}', int(rest.rstrip("]"))) in _driven(arm):
            raise InputError(f"bone range '{text}': a driver sets that channel, which would override every key")
        if any(d.key == c.key for d in out):
            raise InputError(f"bone range '{text}': that channel is declared twice")
        out.append(c)
    return out


def stored_bone_ranges(obj) -> list[str]:
    """The declared bone ranges kept on ``obj`` (custom property ``mimic_bone_ranges``)."""
    raw = obj.get(BONE_RANGES) if obj is not None else None
    if raw is None:
        return []
    try:
        data = json.loads(raw if isinstance(raw, str) else str(raw))
    except (TypeError, ValueError) as exc:
        raise InputError(f"'{obj.name}': the custom property {BONE_RANGES} is not JSON ({exc})") from None
    if not isinstance(data, list) or not all(isinstance(t, str) for t in data):
        raise InputError(f"'{obj.name}': the custom property {BONE_RANGES} must be a list of "
                         f"'{BONE_RANGE_FORM}' strings")
    return data


def set_bone_ranges(obj, texts) -> list[Control]:
    """Declare bone channels with ranges for ``obj``'s learned methods (checked first: nothing is
    written on bad input); an empty list removes the declaration. Returns the controls."""
    if obj is None or obj.type != "MESH":
        raise InputError("bone ranges are declared on the mesh the bones deform")
    texts = [str(t) for t in texts]
    controls = check_bone_ranges(obj, texts)
    if controls:
        obj[BONE_RANGES] = json.dumps([format_bone_range(c) for c in controls])
    elif BONE_RANGES in obj:
        del obj[BONE_RANGES]
    return controls


def describe(obj: bpy.types.Object, head_bone: str | None = None, head_object: str | None = None) -> Character:
    """The ``Character`` for one target object: its shape keys, custom properties and, for an
    armature, its pose bones' custom properties, the head / eye bones (named or auto-found) and
    the face control bones' location channels (``rig_face``: Rigify lips, lids, brows, jaw ...).
    ``head_object`` names an object (the target itself, a parent empty, ...) whose own rotation
    head pose drives instead of a bone."""
    _check_editable(obj)
    controls: list[Control] = []
    char = Character(obj.name)
    skipped: list[str] = []
    if obj.type == "MESH" and obj.data.shape_keys is not None:
        key = obj.data.shape_keys
        ref = key.reference_key.name if key.reference_key else ""
        driven = _driven_paths(key)
        for kb in key.key_blocks:
            if kb.name == ref:
                continue
            if f'key_blocks["{bpy.utils.escape_identifier(kb.name)}"].value' in driven:
                skipped.append(kb.name)          # its driver would override every baked key
                continue
            controls.append(Control(SHAPE_KEY, obj.name, kb.name, minimum=kb.slider_min, maximum=kb.slider_max))
        if skipped:
            import warnings
            warnings.warn(f"'{obj.name}': {len(skipped)} shape key(s) have drivers, which override keys, and are "
                          f"not baked: {', '.join(skipped[:8])}{' ...' if len(skipped) > 8 else ''}")
    controls.extend(_custom_props(obj, obj.name))
    if obj.type == "MESH":              # bone channels declared with a range (set_bone_ranges)
        declared = check_bone_ranges(obj, stored_bone_ranges(obj))
        controls.extend(declared)
        char.declared_bones = tuple(c.key for c in declared)
    if obj.type == "ARMATURE":
        char.bones = tuple(b.name for b in obj.pose.bones)
        for pb in obj.pose.bones:
            controls.extend(_custom_props(pb, obj.name, bone=pb.name))
        char.head_bone = _pick_bone(obj, head_bone, HEAD_BONE_NAMES)
        char.eye_bones = (_pick_bone(obj, None, EYE_BONE_NAMES[0]), _pick_bone(obj, None, EYE_BONE_NAMES[1]))
        for name in filter(None, (char.head_bone, *char.eye_bones)):
            bone = obj.data.bones[name]
            char.bone_rest[name] = np.array(bone.matrix_local.to_3x3(), float)
            char.rotation_modes[name] = obj.pose.bones[name].rotation_mode
            for axis in range(3):
                controls.append(Control(BONE, obj.name, name, channel=f"rotation_euler[{axis}]",
                                        minimum=-np.pi, maximum=np.pi))
        controls.extend(_face_locations(obj, char))
    elif head_bone:
        raise InputError(f"a head bone needs an armature target; '{obj.name}' is a {obj.type.lower()}")
    if head_object:
        head = get_object(head_object)
        if head.rotation_mode == "AXIS_ANGLE":
            raise InputError(f"object '{head.name}' uses axis-angle rotation; set it to quaternion or Euler")
        char.head_object = head.name
        char.bone_rest[head.name] = np.array(head.matrix_basis.to_3x3().normalized(), float)
        char.rotation_modes[head.name] = head.rotation_mode
        for axis in range(3):
            controls.append(Control(OBJECT, head.name, head.name, channel=f"rotation_euler[{axis}]",
                                    minimum=-np.pi, maximum=np.pi))
    char.controls = controls
    if not controls and skipped:
        raise InputError(f"every shape key of '{obj.name}' is driven by a driver, which would override the baked "
                         f"keys: remove the drivers (or bake onto the controls they read)")
    if not controls:
        raise InputError(f"target '{obj.name}' has no shape keys, custom properties or head bone to animate")
    char.measured_sides = _measure_sides(obj, controls)
    return char


def scene_fps(scene: bpy.types.Scene) -> float:
    return scene.render.fps / scene.render.fps_base
