"""Character descriptions: the plain data the core needs about a retargeting target (no bpy).

The Blender layer builds a ``Character`` from Blender objects (shape keys of meshes, pose-bone
channels and custom properties of armatures or objects); mapping, calibration and the
retargeters work on it, and the Blender layer writes the results back by ``Control.key``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

SHAPE_KEY = "shape_key"   # a mesh shape key's value: name = key block name
BONE = "bone"             # a pose-bone transform channel: name = bone, channel = e.g. "rotation_euler[2]"
PROPERTY = "property"     # a custom property: name = property name, bone = owning pose bone or "" (object)
OBJECT = "object"         # an object's own rotation channel (head pose onto an object): name = object


@dataclass(frozen=True)
class Control:
    """One animatable value of a character."""
    kind: str                  # SHAPE_KEY | BONE | PROPERTY
    object: str                # Blender object name
    name: str                  # shape key / bone / custom property name
    channel: str = ""          # BONE: "location[0]", "rotation_euler[2]", "rotation_quaternion[1]", ...
    bone: str = ""             # PROPERTY on a pose bone: that bone's name
    minimum: float = 0.0       # slider range (shape keys: slider_min/max; properties: soft min/max)
    maximum: float = 1.0

    @property
    def key(self) -> str:
        """Unique, human-readable id, e.g. ``ict_head:jawOpen`` or ``Rig:pose.bones["Head"].rotation_euler[0]``."""
        if self.kind == SHAPE_KEY:
            return f"{self.object}:{self.name}"
        if self.kind == BONE:
            return f'{self.object}:pose.bones["{self.name}"].{self.channel}'
        if self.kind == OBJECT:
            return f"{self.object}:{self.channel}"
        owner = f'pose.bones["{self.bone}"]' if self.bone else ""
        return f'{self.object}:{owner}["{self.name}"]'

    @property
    def label(self) -> str:
        """The name matched against source channels (shape key, property or bone name)."""
        return self.name


@dataclass
class Character:
    """Everything the core may know about one retargeting target."""
    name: str
    controls: list[Control] = field(default_factory=list)
    head_bone: str = ""          # armature bone (or "" for none) that head rotation drives
    head_object: str = ""        # or an object whose rotation head pose drives
    eye_bones: tuple[str, str] = ("", "")   # (subject's right eye, left eye) bones for gaze
    bones: tuple[str, ...] = ()  # all pose bones of the armature, if any
    # rest orientation (3x3, armature space) and rotation mode of the bones pose drives, by bone name;
    # head/eye rotations are composed in character space and converted to each bone's own axes
    bone_rest: dict = field(default_factory=dict)
    rotation_modes: dict = field(default_factory=dict)   # bone or object name -> 'QUATERNION' | 'XYZ' | ...
    # Control.key -> the side the control measurably moves, by geometry: "L" (the character's left,
    # +X in object space, the character facing -Y as in Blender's front view), "R" (-X) or "" (both
    # sides / on the mid-plane). Shape keys: where the displacement from their relative key lies;
    # bone channels and pose-bone properties: the bone's head. Controls left out were not measured
    # (object custom properties). Name matching follows it when a name's side disagrees.
    measured_sides: dict = field(default_factory=dict)
    # face-rig bones (those ``methods.arkit.rigify.ROLES`` names) -> how the deformed face moves per
    # unit of each location channel: 3 rows (location[0], [1], [2]) of (dx, dy, dz) in character
    # space, measured on the evaluated mesh by ``scene_data.describe``; and the head's size (the head
    # bone's length, else the face bones' extent), the unit of face-rig ranges and distances
    bone_motions: dict = field(default_factory=dict)
    face_scale: float = 0.0

    def find(self, key: str) -> Control | None:
        for c in self.controls:
            if c.key == key:
                return c
        return None

    def find_all(self, keys, missing) -> list[Control]:
        """The controls with ``keys`` (those a stored library or model was made for), in order; a key the
        character no longer has raises InputError(``missing(key)``)."""
        from ..errors import InputError
        out = []
        for key in keys:
            c = self.find(key)
            if c is None:
                raise InputError(missing(key))
            out.append(c)
        return out

    def shape_keys(self) -> list[Control]:
        return [c for c in self.controls if c.kind == SHAPE_KEY]


def armature_object(character: Character) -> str:
    """The object that owns the character's bones: that of any bone control, else the character name."""
    for c in character.controls:
        if c.kind == BONE or (c.kind == PROPERTY and c.bone):
            return c.object
    return character.name


def bone_exists(character: Character, bone: str) -> bool:
    """Whether the character has this pose bone: listed in ``bones`` (when the list is known), named
    as its head / eye bone (when it is not), or owning a bone control."""
    if not bone:
        return False
    if any(c.kind == BONE and c.name == bone for c in character.controls):
        return True
    if character.bones:
        return bone in character.bones
    return bone == character.head_bone or bone in character.eye_bones


def resolve(character: Character, kind: str, name: str, channel: str = "", bone: str = "") -> list[Control]:
    """The character's controls with this (kind, name, channel, bone), on any object.

    A bone channel the character does not list as a control is still resolved (on the armature
    object) when the bone itself is known (``bones``, ``head_bone``, ``eye_bones``).
    """
    found = [c for c in character.controls
             if c.kind == kind and c.name == name and (kind != BONE or c.channel == channel)
             and (kind != PROPERTY or c.bone == bone)]
    if not found and kind == BONE and channel and bone_exists(character, name):
        found = [Control(BONE, armature_object(character), name, channel, minimum=-math.pi, maximum=math.pi)]
    return found
