"""Head and eye rotation, shared by every retargeting method (it runs after any method's solve).

The tracked pose channels (``POSE_SOURCES``, radians, see ``tracking/pose.py``: yaw > 0 turns to the
subject's left, pitch > 0 chin / gaze down, roll > 0 tilts to the subject's right shoulder) drive the
bones the ``Character`` names (``head_bone``, ``eye_bones``) or its ``head_object``. A rotation
control is a ``rotation_euler[i]`` channel of such a bone or object; the per-slot columns (``i`` =
``POSE_AXIS`` of the angle) are composed into one rotation per bone in character space and written
in the bone's own axes and rotation mode (``posemath``).

``default_rows(character)`` gives the plain rows (gain 1, no clamp) every method uses unless it
brings its own (the ``arkit`` method's mapping table lets the user edit them); ``compose`` turns
per-control columns into the rig's rotation channels.
"""
from __future__ import annotations

import math

import numpy as np

from . import posemath
from .character import BONE, OBJECT, Character, Control, resolve

POSE_SOURCES: tuple[str, ...] = ("headYaw", "headPitch", "headRoll",
                                 "leftEyeYaw", "leftEyePitch", "rightEyeYaw", "rightEyePitch")
# which rotation_euler slot of a head/eye control carries which tracked angle
POSE_AXIS: dict[str, int] = {"pitch": 0, "yaw": 1, "roll": 2}
_SLOT = {axis: angle for angle, axis in POSE_AXIS.items()}   # rotation_euler slot -> tracked angle


def _split(source: str) -> tuple[str, str]:
    """``headYaw`` -> ("head", "yaw"); ``leftEyePitch`` -> ("L", "pitch")."""
    s = source.lower()
    angle = next(a for a in POSE_AXIS if s.endswith(a))
    part = "head" if s.startswith("head") else ("L" if s.startswith("left") else "R")
    return part, angle


def default_rows(character: Character, sources=POSE_SOURCES) -> list[tuple[str, Control]]:
    """``(pose source, rotation control)`` pairs for the character's head / eye bones or head object."""
    right_eye, left_eye = character.eye_bones
    bones = {"head": character.head_bone, "L": left_eye, "R": right_eye}
    rows = []
    for source in sources:
        part, angle = _split(source)
        axis = POSE_AXIS[angle]
        if part == "head" and character.head_object:
            rows.append((source, Control(OBJECT, character.head_object, character.head_object,
                                         channel=f"rotation_euler[{axis}]", minimum=-math.pi, maximum=math.pi)))
            continue
        rows += [(source, c) for c in resolve(character, BONE, bones[part], f"rotation_euler[{axis}]")]
    return rows


def is_rotation(control: Control, character: Character) -> bool:
    return (control.kind in (BONE, OBJECT) and control.channel.startswith("rotation_euler")
            and control.name in character.bone_rest)


def default_columns(character: Character, channels: dict[str, np.ndarray]) -> dict[Control, np.ndarray]:
    """Per rotation control its column from the pose channels through ``default_rows`` (summed per control)."""
    out: dict[Control, np.ndarray] = {}
    for source, control in default_rows(character):
        if source in channels:
            col = np.asarray(channels[source], np.float64)
            out[control] = out[control] + col if control in out else col.copy()
    return out


def compose(character: Character, columns: dict[Control, np.ndarray], frame_count: int
            ) -> tuple[list[Control], list[np.ndarray]]:
    """The rig's rotation channels (quaternion or Euler in each bone's mode) from per-slot columns."""
    grouped: dict[tuple[str, str, str], dict[str, np.ndarray]] = {}
    for control, col in columns.items():
        if not is_rotation(control, character):
            continue
        slot = _SLOT[int(control.channel[-2])]
        grouped.setdefault((control.kind, control.object, control.name), {})[slot] = np.asarray(col, np.float64)
    controls, out = [], []
    for (kind, obj, name), parts in grouped.items():
        zero = np.zeros(frame_count)
        yaw, pitch, roll = (parts.get(k, zero) for k in ("yaw", "pitch", "roll"))
        finite = [np.nan_to_num(a) for a in (yaw, pitch, roll)]
        rest = character.bone_rest[name]
        if kind == BONE:     # a bone: the turn expressed in its own rest axes
            r = posemath.local_rotations(*finite, rest)
        else:                # an object: the turn applied on top of its current rotation
            r = posemath.local_rotations(*finite) @ np.asarray(rest, float)
        path, vals = posemath.rotation_channels(r, character.rotation_modes.get(name, "QUATERNION"))
        absent = ~np.isfinite(yaw) | ~np.isfinite(pitch) | ~np.isfinite(roll)
        vals[absent] = np.nan
        for i in range(vals.shape[1]):
            controls.append(Control(kind, obj, name, channel=f"{path}[{i}]", minimum=-np.inf, maximum=np.inf))
            out.append(vals[:, i])
    return controls, out
