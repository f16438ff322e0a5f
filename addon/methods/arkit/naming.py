"""Channel-name normalisation and automatic source → control matching for retargeting.

``normalize(name)`` reduces a shape-key / property / channel name to ``(stem, side)``: the stem is
lower case with separators (``_ . - space``) and camelCase boundaries removed, common exporter
prefixes/suffixes stripped, and the side marker (``L``/``R``/``""``) taken out wherever it sits::

    eyeBlinkLeft, EyeBlinkLeft, eyeBlink_L, eyeBlink.L, blendShape1.eyeBlinkLeft -> ("eyeblink", "L")
    h_expressions.LeyeClose_h, eyeLeftClose, Fcl_EYE_Close_L                   -> ("eyeclose", "L")
    h_expressions.LLbrowUp_h (VALID double letter = outer)                      -> ("outerbrowup", "L")

Stripped: dotted prefixes (``h_expressions.``, ``blendShape1.``, ``mesh.`` ...), ``BS_`` /
``blendShape_`` / ``mesh_``, the VALID/Rocketbox ``_h`` suffix, VRoid's ``Fcl_`` whose group is
replaced by its region word (``EYE_`` → eye, ``MTH_`` → mouth, ``BRW_`` → brow, ``HA_`` → teeth,
``ALL_`` → nothing) so that ``Fcl_EYE_Close`` and ``Fcl_MTH_Close`` stay different. Sides are
normalised, never swapped by name: "Left" is the character's / subject's left, as in ARKit (only
geometry overrules a name, see below).

``auto_match(character, sources)`` builds a ``Mapping``. For every shape-key or custom-property
control (``Basis`` excluded), in order:

1. a source with the same ``(stem, side)`` (ARKit, ICT FaceKit, Live Link, ``_L``/``.L`` ...);
2. a sided target fed by the unsided source of the same stem (ICT ``browInnerUp_L``/``_R`` and
   ``cheekPuff_L``/``_R`` ← ``browInnerUp`` / ``cheekPuff``), or an unsided target fed by the
   mean of the L and R sources (``Blink`` ← 0.5 eyeBlinkLeft + 0.5 eyeBlinkRight); not for the
   directional stems ``mouth``/``jaw`` (``mouthLeft`` is a direction, not a side);
3. the synonym table ``SYNONYMS`` (target stem → ARKit stems with gains), resolved with rules 1–2.

Nothing else: no nearest-string guessing. Unmatched targets and sources are reported.
Bone location channels are matched by what the bone moves, not by name: the face-rig role table
of ``rigify.py`` (Rigify's ``lips.L``, ``lid.T.L.002``, ``brow.T.L.002``, ``jaw_master`` ...).

Sides are checked by geometry where the Character carries ``measured_sides`` (``scene_data.describe``
measures where each shape key's displacement lies, and each bone's side): a control whose name
says one side but which moves the other is matched to the other side's source, and the mapping's
``mirrored`` list says so (``koala:eyeBrowLeftUp: named Left, moves the right side: mirrored``; the
Jeeliz animals name their brow keys from the viewer's side). An unsided name, an unmeasured control
(object custom properties) or a symmetric measurement keeps the name's side. Eye bones named
``eye.L`` / ``eye.R`` whose heads sit on the other side are swapped the same way.

Head / eye pose sources (radians, see pose.py: yaw > 0 turns to the subject's left, pitch > 0
chin / gaze down, roll > 0 tilts to the subject's right shoulder) only drive bones the Character
names (``head_bone``, ``eye_bones``). Blender bones are Y-along-the-bone; we assume the head and
eye bones point up (+Z) with zero roll, so local X = the character's left (+X), Y = up, Z =
forward (−Y). Then ``rotation_euler[1]`` (about Y) > 0 turns the face to the character's left,
``rotation_euler[0]`` (about X) > 0 tips the nose down and ``rotation_euler[2]`` (about Z) > 0
tilts the top of the head to the character's right: yaw → [1], pitch → [0], roll → [2], all with
gain +1 and no clamp. (Forward-pointing eye bones would instead need yaw → [2] with gain −1;
edit the rows.) Each channel is driven independently; Blender's XYZ Euler order differs from
pose.py's Ry·Rx·Rz, which is negligible at facial-performance angles.
"""
from __future__ import annotations

import dataclasses
import re

from ...channels import ARKIT_52
from ...retarget.character import PROPERTY, SHAPE_KEY, Character, Control
from .mapping import Mapping, MappingRow
from . import rigify
from ...retarget import rotation
from ...retarget.rotation import POSE_AXIS, POSE_SOURCES

DEFAULT_SOURCES: tuple[str, ...] = tuple(ARKIT_52) + POSE_SOURCES

_SIDE_WORDS = {"l": "L", "left": "L", "r": "R", "right": "R"}
# VALID/Rocketbox glue the side letter to a lower-case facial word: LeyeClose, RRbrowUp, Lsmile.
_VALID_WORDS = ("eye", "brow", "smile", "mouth", "lip", "jaw", "blow", "nostril", "squint", "low", "sad",
                "pity", "neck", "disgust", "cheek", "nose")
_VALID_PREFIX = re.compile(r"([LR])(\1?)(?=(?:%s))" % "|".join(_VALID_WORDS), re.I)
_FCL_GROUPS = {"eye": "eye", "mth": "mouth", "brw": "brow", "ha": "teeth", "all": ""}
_FCL = re.compile(r"^fcl_(?:(%s)_)?" % "|".join(_FCL_GROUPS), re.I)
_PREFIX = re.compile(r"^(?:bs|blend_?shapes?\d*|mesh)[_\s-]+", re.I)
_SUFFIX_H = re.compile(r"[_\s-]h$")
_TOKEN = re.compile(r"[A-Z]+(?![a-z])|[A-Z]?[a-z]+|\d+|[^\W\d_A-Za-z]+")
# "left"/"right" inside an unsplittable token (all lower / upper case names); not cleft, bright, fright
_SIDE_IN_WORD = re.compile(r"(?<!c)left|(?<![bf])right")
_DIRECTIONAL = frozenset({"mouth", "jaw"})

# target stem -> [(ARKit stem, gain)]; resolved with the side rules, so one entry serves
# eyeClose_L, LeyeClose_h, eyeLeftClose, Fcl_EYE_Close_L and Fcl_EYE_Close (both eyes, 0.5 each).
SYNONYMS: dict[str, tuple[tuple[str, float], ...]] = {
    # eyes
    "blink": (("eyeblink", 1.0),),                     # VRM Blink, Blink_L, blinkLeft
    "eyeclose": (("eyeblink", 1.0),),                  # VALID LeyeClose, Jeeliz eyeLeftClose, Fcl_EYE_Close
    "eyeclosed": (("eyeblink", 1.0),),
    "eyesclosed": (("eyeblink", 1.0),),
    "eyeopen": (("eyewide", 1.0),),                    # VALID LeyeOpen
    "squint": (("eyesquint", 1.0),),                   # VALID Lsquint
    "lookup": (("eyelookup", 1.0),),                   # VRM LookUp: both eyes
    "lookdown": (("eyelookdown", 1.0),),
    # brows
    "browup": (("browinnerup", 1.0),),                 # VALID LbrowUp (inner brow), Fcl_BRW_Up
    "outerbrowup": (("browouterup", 1.0),),            # VALID LLbrowUp
    "outerbrowdown": (("browdown", 1.0),),             # VALID LLbrowDown
    "eyebrowup": (("browouterup", 0.5), ("browinnerup", 0.5)),   # Jeeliz eyeBrowLeftUp
    "eyebrowdown": (("browdown", 1.0),),               # Jeeliz eyeBrowLeftDown
    "browraiseinner": (("browinnerup", 1.0),),         # Character Creator Brow_Raise_Inner_L
    "browraiseouter": (("browouterup", 1.0),),
    "browdrop": (("browdown", 1.0),),
    # jaw
    "mouthopen": (("jawopen", 1.0),),                  # VALID MouthOpen, Jeeliz mouthOpen
    "a": (("jawopen", 1.0),),                          # VRM 0.x A
    "aa": (("jawopen", 1.0),),                         # VRM 1.0 aa
    "moutha": (("jawopen", 1.0),),                     # VRoid Fcl_MTH_A
    "jawfront": (("jawforward", 1.0),),                # VALID JawFront
    # mouth (VRM I / E / ih / ee have no sound ARKit equivalent and stay unmatched)
    "o": (("mouthfunnel", 1.0),), "oh": (("mouthfunnel", 1.0),), "moutho": (("mouthfunnel", 1.0),),
    "u": (("mouthpucker", 1.0),), "ou": (("mouthpucker", 1.0),), "mouthu": (("mouthpucker", 1.0),),
    "smile": (("mouthsmile", 1.0),),                   # Jeeliz smileLeft, plain Smile (0.5 L + 0.5 R)
    "smileclose": (("mouthsmile", 1.0),),              # VALID LsmileClose
    "smileopen": (("mouthsmile", 1.0),),               # VALID LsmileOpen
    "mouthsad": (("mouthfrown", 1.0),),                # VALID LmouthSad
    "kiss": (("mouthpucker", 1.0),),                   # VALID Kiss
    "mouthround": (("mouthpucker", 1.0),),             # Jeeliz mouthRound
    "lipup": (("mouthupperup", 1.0),),                 # VALID LlipUp
    "lipdown": (("mouthlowerdown", 1.0),),             # VALID LlipDown
    "mouthnasty": (("mouthupperup", 0.5), ("nosesneer", 0.5)),   # Jeeliz: 4 rows x 0.25
    # cheeks, nose
    "blow": (("cheekpuff", 1.0),),                     # VALID Lblow
    "nostril": (("nosesneer", 1.0),),                  # VALID Lnostril
}

# One source, two alternative shapes of one character (VALID LsmileClose / LsmileOpen both sculpt
# the whole smile, the open one with the jaw dropped): driving both doubles the grin. The variant
# (key) gets its row disabled when the character also has the default (value) on the same side, so
# the enabled gains of a source sum to 1; enable the open row in the mapping to blend by hand.
VARIANTS: dict[str, str] = {"smileopen": "smileclose"}

# normalised pose source -> (which bone: "head" | "L" | "R", rotation_euler index)
_POSE_TARGETS = {
    (f"{part}{angle}", side): (part if part == "head" else side, axis)
    for part, side in (("head", ""), ("eye", "L"), ("eye", "R"))
    for angle, axis in POSE_AXIS.items()
}


def _strip(name: str) -> str:
    s = name.strip()
    while "." in s:                      # dotted prefixes: h_expressions.X, blendShape1.X, mesh.X
        head, tail = s.split(".", 1)
        if not re.search(r"[^\W\d_]", tail) or tail.lower() in _SIDE_WORDS:
            break                        # keep eyeBlink.L and jawOpen.001 whole
        s = tail
    s = _PREFIX.sub("", s)
    m = _FCL.match(s)
    if m:
        group = _FCL_GROUPS[m.group(1).lower()] if m.group(1) else ""
        s = group + "_" + s[m.end():]
    return _SUFFIX_H.sub("", s)


def normalize(name: str) -> tuple[str, str]:
    """``(stem, side)``: canonical lower-case stem and side ``"L"``, ``"R"`` or ``""``."""
    s = _strip(name)
    side_hint, outer = "", False
    m = _VALID_PREFIX.match(s)
    if m:
        side_hint, outer = m.group(1).upper(), bool(m.group(2))
        s = s[m.end():]
    tokens = [t.lower() for t in _TOKEN.findall(re.sub(r"[_\s.\-]+", " ", s))]
    sides = [side_hint] if side_hint else []
    kept = []
    for t in tokens:
        if t in _SIDE_WORDS and (len(tokens) > 1 or side_hint):
            sides.append(_SIDE_WORDS[t])
        else:
            kept.append(t)
    if not sides:                        # all-lower/upper names: eyeblinkleft
        joined = "".join(kept)
        hits = _SIDE_IN_WORD.findall(joined)
        if len(hits) == 1 and len(joined) > len(hits[0]):
            sides = [_SIDE_WORDS[hits[0]]]
            kept = [_SIDE_IN_WORD.sub("", joined)]
    stem = ("outer" if outer else "") + "".join(kept)
    if len(set(sides)) > 1:              # contradictory markers: keep them in the stem, no side
        return stem + "".join(sorted(set(sides))).lower(), ""
    return stem, (sides[0] if sides else "")


def is_reference_key(control: Control) -> bool:
    """The Basis (reference) shape key is never a retarget target."""
    return control.kind == SHAPE_KEY and control.name.strip().lower() == "basis"


def _lookup(stem: str, side: str, index: dict) -> list[tuple[str, float]]:
    if (stem, side) in index:
        return [(s, 1.0) for s in index[(stem, side)]]
    if stem in _DIRECTIONAL:
        return []
    if side and (stem, "") in index:
        return [(s, 1.0) for s in index[(stem, "")]]
    if not side and (stem, "L") in index and (stem, "R") in index:
        return [(s, 0.5) for s in index[(stem, "L")]] + [(s, 0.5) for s in index[(stem, "R")]]
    return []


def match_name(label: str, sources) -> list[tuple[str, float]]:
    """``(source, gain)`` pairs that feed a control called ``label`` (empty: no match)."""
    index: dict[tuple[str, str], list[str]] = {}
    for s in dict.fromkeys(sources):
        index.setdefault(normalize(s), []).append(s)
    return _match(label, index)


def _match(label: str, index: dict, side: str | None = None) -> list[tuple[str, float]]:
    stem, named = normalize(label)
    side = named if side is None else side
    if not stem:
        return []
    found = _lookup(stem, side, index)
    if not found:
        for canon, gain in SYNONYMS.get(stem, ()):
            found += [(s, gain * g) for s, g in _lookup(canon, side, index)]
    return found


def auto_match(character: Character, sources=None) -> Mapping:
    """Match source channels (default ``DEFAULT_SOURCES``) to the character's controls."""
    sources = list(dict.fromkeys(DEFAULT_SOURCES if sources is None else sources))
    pose = {s: _POSE_TARGETS[normalize(s)] for s in sources if normalize(s) in _POSE_TARGETS}
    index: dict[tuple[str, str], list[str]] = {}
    for s in sources:
        if s not in pose:
            index.setdefault(normalize(s), []).append(s)

    mapping = Mapping()
    used: set[str] = set()
    measured = character.measured_sides
    present = {_side_of(c, measured) for c in character.controls if c.kind in (SHAPE_KEY, PROPERTY)}
    for c in character.controls:
        if c.kind not in (SHAPE_KEY, PROPERTY) or is_reference_key(c):
            continue
        stem, side = _side_of(c, measured)
        if side != normalize(c.label)[1]:
            mapping.mirrored.append(mirrored_note(c.key, normalize(c.label)[1], side))
        found = _match(c.label, index, side)
        variant_of = VARIANTS.get(stem)
        if found and variant_of and (variant_of, side) in present:
            mapping.controls[c.key] = c          # an alternative shape: offered, not driven by default
            for source, gain in found:
                mapping.rows.append(MappingRow(source, c.key, gain=gain, enabled=False))
            continue
        if not found:
            if c.key not in mapping.unmatched_targets:
                mapping.unmatched_targets.append(c.key)
            continue
        mapping.controls[c.key] = c
        for source, gain in found:
            mapping.rows.append(MappingRow(source, c.key, gain=gain))
            used.add(source)

    # face-rig bones (Rigify lips / lids / brows / jaw) by what they measurably move (rigify.py)
    used |= rigify.add_face_rows(character, mapping, [s for s in sources if s not in pose])

    for source, control in rotation.default_rows(_eyes_by_geometry(character, mapping), list(pose)):
        mapping.controls[control.key] = control
        mapping.rows.append(MappingRow(source, control.key, clamp_min=None, clamp_max=None))
        used.add(source)

    mapping.unmatched_sources = [s for s in sources if s not in used]
    return mapping


_SIDE_NAMES = {"L": "Left", "R": "Right"}


def mirrored_note(key: str, named: str, moves: str) -> str:
    """``"koala:eyeBrowLeftUp: named Left, moves the right side: mirrored"``."""
    return f"{key}: named {_SIDE_NAMES[named]}, moves the {_SIDE_NAMES[moves].lower()} side: mirrored"


def _side_of(control: Control, measured: dict) -> tuple[str, str]:
    """``(stem, side)`` of a control: the name's side, or the measured one where a sided name
    contradicts a clearly one-sided measurement."""
    stem, side = normalize(control.label)
    geo = measured.get(control.key, "")
    if side and geo and geo != side:
        return stem, geo
    return stem, side


def _eyes_by_geometry(character: Character, mapping: Mapping) -> Character:
    """The character with its (right, left) eye bones swapped when both sit on the other side."""
    right, left = character.eye_bones
    if not (right and left):
        return character

    def side(bone: str) -> str:
        for c in character.controls:
            if c.name == bone and c.key in character.measured_sides:
                return character.measured_sides[c.key]
        return ""

    if side(right) == "L" and side(left) == "R":
        for bone, named, moves in ((right, "R", "L"), (left, "L", "R")):
            mapping.mirrored.append(mirrored_note(f'{_armature_name(character)}:pose.bones["{bone}"]', named, moves))
        return dataclasses.replace(character, eye_bones=(left, right))
    return character


def _armature_name(character: Character) -> str:
    for c in character.controls:
        if c.name in character.eye_bones and c.kind != SHAPE_KEY:
            return c.object
    return character.name


__all__ = ["normalize", "auto_match", "mirrored_note", "match_name", "is_reference_key", "SYNONYMS", "POSE_SOURCES",
           "DEFAULT_SOURCES"]
