"""Character descriptions: the plain data the core needs about a retargeting target (no bpy).

The Blender layer builds a ``Character`` from Blender objects (shape keys of meshes, pose-bone
channels and custom properties of armatures or objects); mapping, calibration and the
retargeters work on it, and the Blender layer writes the results back by ``Control.key``.
"""
from __future__ import annotations

import math
import re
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
    # keys of the pose-bone channels the user declared with a range for a learned method (a rig may
    # have no limits set): ``parse_bone_range``; the pose library samples them besides the shape keys
    declared_bones: tuple[str, ...] = ()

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


# ----------------------------------------------------------------------------------------------
# declared bone ranges (a learned method samples a bone rig only within ranges the user gives)

BONE_CHANNELS = ("location", "rotation_euler", "scale")
_BONE_RANGE = re.compile(r'^\s*(?P<object>.+?)\s*:\s*pose\.bones\["(?P<bone>(?:[^"\\]|\\.)+)"\]'
                         r'\.(?P<attr>\w+)\[(?P<index>\d)\]\s*=\s*(?P<lo>[-+0-9.eE]+)\s*:\s*(?P<hi>[-+0-9.eE]+)\s*$')
BONE_RANGE_FORM = 'ARMATURE:pose.bones["BONE"].CHANNEL[i]=MIN:MAX'


def rest_value(control: Control) -> float:
    """A control's value at rest: 1 for a bone's scale channel, else 0."""
    return 1.0 if control.kind == BONE and control.channel.startswith("scale[") else 0.0


def parse_bone_range(text: str) -> Control:
    """A declared bone channel ``ARMATURE:pose.bones["BONE"].CHANNEL[i]=MIN:MAX`` (the control's key,
    as Blender's Copy Data Path gives the part after the colon, then its range; rotations in radians,
    locations in the bone's own axes and units) -> a BONE ``Control``. The channel is ``location``,
    ``rotation_euler`` or ``scale`` with index 0-2; MIN < MAX and the rest value (0; scale 1) within
    them, so the neutral pose is in range. Raises InputError saying what is wrong."""
    from ..errors import InputError
    m = _BONE_RANGE.match(str(text))
    if m is None:
        raise InputError(f"bone range '{text}' is not of the form {BONE_RANGE_FORM} "
                         f"(e.g. Rig:pose.bones[\"jaw\"].rotation_euler[0]=-0.4:0.1)")
    attr, index = m.group("attr"), int(m.group("index"))
    if attr not in BONE_CHANNELS or index > 2:
        raise InputError(f"bone range '{text}': channel {attr}[{index}] is not one of "
                         f"{', '.join(c + '[0-2]' for c in BONE_CHANNELS)}")
    try:
        lo, hi = float(m.group("lo")), float(m.group("hi"))
    except ValueError:
        raise InputError(f"bone range '{text}': MIN:MAX must be two numbers") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or not lo < hi:
        raise InputError(f"bone range '{text}': MIN must be below MAX (got {lo:g}:{hi:g})")
    bone = re.sub(r"\\(.)", r"\1", m.group("bone"))
    c = Control(BONE, m.group("object"), bone, channel=f"{attr}[{index}]", minimum=lo, maximum=hi)
    rest = rest_value(c)
    if not lo <= rest <= hi:
        raise InputError(f"bone range '{text}': the rest value {rest:g} must lie within {lo:g}:{hi:g} "
                         f"(the neutral face is the rig at rest)")
    return c


def format_bone_range(control: Control) -> str:
    """The ``parse_bone_range`` text of a declared bone control."""
    name = control.name.replace("\\", "\\\\").replace('"', '\\"')
    return f'{control.object}:pose.bones["{name}"].{control.channel}={control.minimum:g}:{control.maximum:g}'
