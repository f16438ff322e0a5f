"""Rigify face rigs: ARKit channels onto the face controls' *location* channels, by what each bone moves.

A Rigify face (Blender 4.x ``face.*``/``skin.*`` rigs generated from the human meta-rig) moves lips,
lids and brows by translating control bones (``lips.L``, ``lid.T.L.002``, ``brow.T.L.002``,
``jaw_master`` ...), and no name of theirs says which way closes an eye. This module holds the
bpy-free part of the mapping:

* ``ROLES``: a table of bone *roles* (brow, upper / lower lid, lip corner, upper / lower lip, jaw,
  nostril, cheek), each a bone-name pattern and the ARKit channels it shows, with the direction
  the face surface should move at full strength (in character space: ``out`` = away from the
  mid-plane on the bone's side, ``left`` = the character's own left, +X; ``up`` = +Z; ``forward`` =
  -Y, the character facing -Y as in Blender's front view) and how far (a share of the head size,
  ``Character.face_scale``);
* ``face_rows``: for every role bone the character has, the location values that move the surface
  that way. The axis and sign are not hard-coded: the Blender layer measures, for each bone and
  each of its ``location[0..2]`` channels, how the deformed face moves per unit of location
  (``Character.bone_motions``, from the evaluated mesh), and the location vector ``l`` with
  ``motions @ l = distance * direction`` is solved by damped least squares (``solve_location``);
  each axis with a real share of it becomes one mapping row (gain = its value, clamp = the control's range).

Sides come from the bone's position (``Character.measured_sides``, the bone head's side of the
mid-plane, +X = the character's left), not its name; a bone named ``.L`` that sits at -X is
driven by the actor's right side and reported as mirrored. Mid-plane bones fed by sided channels
(``lip.T`` ← mouthUpperUpLeft / Right) take half of each.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from ...retarget.character import BONE, Character, Control
from .mapping import Mapping, MappingRow

SIDE_WORD = {"L": "Left", "R": "Right"}


@dataclass(frozen=True)
class Drive:
    """One ARKit channel shown by a role bone: ``source`` (``{side}`` → Left / Right by the bone's
    side; ``{both}`` → both sides at half strength each), the direction the surface moves as
    ``(out, left, up, forward)`` weights and the distance at full strength (share of the head size)."""
    source: str
    direction: tuple[float, float, float, float]
    distance: float


@dataclass(frozen=True)
class Role:
    name: str
    pattern: str          # full-match regex on the bone name; (?P<side>L|R) where the rig names a side
    drives: tuple[Drive, ...]


UP, DOWN = (0, 0, 1, 0), (0, 0, -1, 0)
OUT, IN = (1, 0, 0, 0), (-1, 0, 0, 0)
LEFT, RIGHT = (0, 1, 0, 0), (0, -1, 0, 0)
FORWARD = (0, 0, 0, 1)
UP_OUT = (0.5, 0, 0.85, 0)

# Rigify (4.x) face control bones -> ARKit channels. Distances are shares of the head size
# (``Character.face_scale``: the head bone's length, 0.2 m on the meta-rig, whose eyes are 0.1 m
# apart): a blink moves the upper lid down 0.075 (1.5 cm there: the lid gap is 1.9 cm), jawOpen
# drops the chin 0.18 (3.6 cm).
ROLES: tuple[Role, ...] = (
    Role("brow_inner", r"brow\.T\.(?P<side>[LR])\.003", (
        Drive("browInnerUp", UP, 0.06), Drive("browDown{side}", DOWN, 0.03))),
    Role("brow_middle", r"brow\.T\.(?P<side>[LR])\.002", (
        Drive("browOuterUp{side}", UP, 0.04), Drive("browInnerUp", UP, 0.02), Drive("browDown{side}", DOWN, 0.03))),
    Role("brow_outer", r"brow\.T\.(?P<side>[LR])\.001", (
        Drive("browOuterUp{side}", UP, 0.06), Drive("browDown{side}", DOWN, 0.02))),
    Role("lid_top", r"lid\.T\.(?P<side>[LR])\.002", (
        Drive("eyeBlink{side}", DOWN, 0.075), Drive("eyeWide{side}", UP, 0.02), Drive("eyeSquint{side}", DOWN, 0.015))),
    Role("lid_bottom", r"lid\.B\.(?P<side>[LR])\.002", (
        Drive("eyeSquint{side}", UP, 0.025), Drive("eyeBlink{side}", UP, 0.015))),
    Role("lip_corner", r"lips\.(?P<side>[LR])", (
        Drive("mouthSmile{side}", UP_OUT, 0.06), Drive("mouthFrown{side}", DOWN, 0.04),
        Drive("mouthStretch{side}", OUT, 0.04), Drive("mouthDimple{side}", OUT, 0.015),
        Drive("mouthPucker", IN, 0.04), Drive("mouthFunnel", IN, 0.02),
        Drive("mouthLeft", LEFT, 0.04), Drive("mouthRight", RIGHT, 0.04))),
    Role("lip_top", r"lip\.T", (
        Drive("mouthUpperUp{both}", UP, 0.03), Drive("mouthShrugUpper", UP, 0.015),
        Drive("mouthFunnel", FORWARD, 0.02), Drive("mouthPucker", FORWARD, 0.02))),
    Role("lip_top_side", r"lip\.T\.(?P<side>[LR])\.001", (
        Drive("mouthUpperUp{side}", UP, 0.03), Drive("mouthLeft", LEFT, 0.03), Drive("mouthRight", RIGHT, 0.03))),
    Role("lip_bottom", r"lip\.B", (
        Drive("mouthLowerDown{both}", DOWN, 0.035), Drive("mouthShrugLower", UP, 0.015),
        Drive("mouthFunnel", FORWARD, 0.02), Drive("mouthPucker", FORWARD, 0.02))),
    Role("lip_bottom_side", r"lip\.B\.(?P<side>[LR])\.001", (
        Drive("mouthLowerDown{side}", DOWN, 0.035), Drive("mouthLeft", LEFT, 0.03), Drive("mouthRight", RIGHT, 0.03))),
    Role("jaw", r"jaw_master", (
        Drive("jawOpen", DOWN, 0.18), Drive("jawForward", FORWARD, 0.04),
        Drive("jawLeft", LEFT, 0.04), Drive("jawRight", RIGHT, 0.04))),
    Role("nostril", r"nose\.(?P<side>[LR])\.001", (Drive("noseSneer{side}", UP, 0.02),)),
    Role("cheek", r"cheek\.B\.(?P<side>[LR])\.001", (
        Drive("cheekSquint{side}", UP, 0.02), Drive("cheekPuff", OUT, 0.03))),
)
_COMPILED = tuple((role, re.compile(role.pattern)) for role in ROLES)

MIN_ALIGN = 0.7      # the solved location must move the surface within ~45 degrees of the wanted direction
MIN_SHARE = 0.15     # an axis below this share of the largest location component gets no row
RIDGE = 0.3          # damping of the location solve, a share of the strongest axis' motion


def role_of(bone: str) -> tuple[Role, str] | None:
    """``(role, the side its name says)`` of a bone, or None."""
    for role, pattern in _COMPILED:
        m = pattern.fullmatch(bone)
        if m:
            return role, (m.groupdict().get("side") or "")
    return None


def role_bones(bones) -> list[str]:
    """The bones (of ``bones``) that the role table names: those the Blender layer measures."""
    return [b for b in bones if role_of(b) is not None]


def _direction(weights, side: str) -> np.ndarray:
    out, left, up, forward = weights
    sx = 1.0 if side == "L" else -1.0 if side == "R" else 0.0
    v = np.array([out * sx + left, -forward, up], float)
    n = np.linalg.norm(v)
    return v / n if n > 0 else v


def _sources(template: str, side: str) -> list[tuple[str, float]]:
    if "{both}" in template:
        return [(template.replace("{both}", w), 0.5) for w in SIDE_WORD.values()]
    if "{side}" in template:
        return [(template.replace("{side}", SIDE_WORD[side]), 1.0)] if side else \
            [(template.replace("{side}", w), 0.5) for w in SIDE_WORD.values()]
    return [(template, 1.0)]


def solve_location(motions, direction: np.ndarray, distance: float) -> np.ndarray | None:
    """Location values (3,) moving the surface ``distance`` along ``direction`` given the measured
    ``motions`` (3 rows: displacement per unit of location[0], [1], [2]); None when the bone cannot
    move it that way (its move is more than ~45 degrees off).

    A damped least-squares solve (``RIDGE``: weak axes, such as a lid's slide along the eyeball,
    are not used to cancel the strong ones' side effects), axes below ``MIN_SHARE`` of the largest
    component dropped, then scaled so that the move along ``direction`` is ``distance``."""
    m = np.asarray(motions, float).reshape(3, 3)          # rows: axes
    if not np.isfinite(m).all() or np.abs(m).max() <= 0:
        return None
    sigma = np.linalg.svd(m, compute_uv=False)[0]
    loc = np.linalg.solve(m @ m.T + (RIDGE * sigma) ** 2 * np.eye(3), m @ direction)
    if np.abs(loc).max() <= 0:
        return None
    loc = np.where(np.abs(loc) >= MIN_SHARE * np.abs(loc).max(), loc, 0.0)
    moved = m.T @ loc
    norm = np.linalg.norm(moved)
    along = float(moved @ direction)
    if norm <= 0 or along / norm < MIN_ALIGN:
        return None
    return loc * (distance / along)


def face_rows(character: Character, sources=None) -> tuple[list[MappingRow], dict[str, Control], list[str]]:
    """Mapping rows from ARKit channels onto the character's role bones' location controls.

    Returns ``(rows, controls by key, mirrored notes)``. Only bones with measured motions
    (``Character.bone_motions``) and location controls get rows; ``sources`` (default all) limits
    the channels used."""
    allowed = None if sources is None else set(sources)
    by_key = {c.key: c for c in character.controls if c.kind == BONE}
    rows: list[MappingRow] = []
    controls: dict[str, Control] = {}
    mirrored: list[str] = []
    scale = float(character.face_scale or 0.0)
    if scale <= 0:
        return rows, controls, mirrored
    for bone, motions in character.bone_motions.items():
        found = role_of(bone)
        if found is None:
            continue
        role, named = found
        chans = [by_key.get(Control(BONE, _owner(character, bone), bone, f"location[{i}]").key) for i in range(3)]
        if not any(chans):
            continue
        measured = character.measured_sides.get(next(c.key for c in chans if c), "")
        side = measured or named
        if named and measured and measured != named:
            from .naming import mirrored_note
            mirrored.append(mirrored_note(f'{_owner(character, bone)}:pose.bones["{bone}"]', named, measured))
        for drive in role.drives:
            loc = solve_location(motions, _direction(drive.direction, side), drive.distance * scale)
            if loc is None:
                continue
            for source, share in _sources(drive.source, side):
                if allowed is not None and source not in allowed:
                    continue
                for i, c in enumerate(chans):
                    if c is None or loc[i] == 0.0:
                        continue
                    lo, hi = min(c.minimum, c.maximum), max(c.minimum, c.maximum)
                    gain = float(np.clip(loc[i] * share, lo, hi))
                    rows.append(MappingRow(source, c.key, gain=gain, clamp_min=lo, clamp_max=hi))
                    controls[c.key] = c
    return rows, controls, mirrored


def _owner(character: Character, bone: str) -> str:
    for c in character.controls:
        if c.kind == BONE and c.name == bone:
            return c.object
    return character.name


def add_face_rows(character: Character, mapping: Mapping, sources=None) -> set[str]:
    """Append ``face_rows`` to ``mapping`` (controls it already drives are left alone); returns the
    sources used."""
    taken = set(mapping.targets())
    rows, controls, mirrored = face_rows(character, sources)
    rows = [r for r in rows if r.target not in taken]
    mapping.rows.extend(rows)
    mapping.controls.update({k: c for k, c in controls.items() if k not in taken})
    mapping.mirrored.extend(m for m in mirrored if m not in mapping.mirrored)
    return {r.source for r in rows}


__all__ = ["ROLES", "Role", "Drive", "role_of", "role_bones", "solve_location", "face_rows", "add_face_rows"]
