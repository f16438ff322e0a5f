"""Reading Blender data for the core: targets as ``Character`` descriptions, scene timing.

This is the only place that knows how shape keys, pose bones and custom properties are laid out
in Blender; the core sees plain ``Control`` records and the baker writes back by data path.
"""
from __future__ import annotations

import bpy
import numpy as np

from ..addon.retarget.character import BONE, OBJECT, PROPERTY, SHAPE_KEY, Character, Control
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


def describe(obj: bpy.types.Object, head_bone: str | None = None, head_object: str | None = None) -> Character:
    """The ``Character`` for one target object: its shape keys, custom properties and, for an
    armature, its pose bones' custom properties and the head / eye bones (named or auto-found).
    ``head_object`` names an object (the target itself, a parent empty, ...) whose own rotation
    head pose drives instead of a bone."""
    controls: list[Control] = []
    char = Character(obj.name)
    if obj.type == "MESH" and obj.data.shape_keys is not None:
        key = obj.data.shape_keys
        ref = key.reference_key.name if key.reference_key else ""
        for kb in key.key_blocks:
            if kb.name != ref:
                controls.append(Control(SHAPE_KEY, obj.name, kb.name, minimum=kb.slider_min, maximum=kb.slider_max))
    controls.extend(_custom_props(obj, obj.name))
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
    if not controls:
        raise InputError(f"target '{obj.name}' has no shape keys, custom properties or head bone to animate")
    return char


def scene_fps(scene: bpy.types.Scene) -> float:
    return scene.render.fps / scene.render.fps_base
