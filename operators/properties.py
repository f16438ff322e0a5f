"""The settings the Mimic sidebar edits, stored on the scene as ``scene.mimic``.

Layout (``MIMIC_PG_settings``): the source to track (path, image-sequence fps, the clip range to
bake, estimator), what the last tracking produced (``tracked``), the targets (each an object, the
track it follows, its head bone and its own mapping rows), calibration, per-region
expressiveness, the temporal filter, frame offset, key reduction and a status line. The tracks
themselves are not stored here (they are large): see ``state.py``.

``attach()`` / ``detach()`` add and remove the ``Scene.mimic`` pointer; the classes themselves
are registered by ``operators/__init__.py``. No ``from __future__ import annotations`` here:
Blender reads the property annotations at class registration.
"""
import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, IntProperty,
                       PointerProperty, StringProperty)
from bpy.types import PropertyGroup

from ..addon.tracking import estimators
from ..addon.retarget.filters import FILTERS
from ..addon.methods.arkit.naming import DEFAULT_SOURCES
from ..addon.retarget.core import method_class, methods

_FILTER_LABELS = {
    "oneeuro": ("One Euro", "Adaptive low-pass filter: smooths jitter, keeps fast motion (default)"),
    "kalman": ("Kalman", "Kalman smoother over the whole clip: smoothest curves, slight lag on fast motion"),
    "none": ("None", "Bake the tracked values unfiltered"),
}
FILTER_ITEMS = [(n, *_FILTER_LABELS.get(n, (n.title(), n))) for n in FILTERS]


def _estimator_items():
    return [(name, name.replace("_", " ").title(), f"Estimate the expression coefficients with '{name}'")
            for name in estimators.names()]


ESTIMATOR_ITEMS = _estimator_items()
_DEFAULT_ESTIMATOR = estimators.DEFAULT if estimators.DEFAULT in estimators.names() else ESTIMATOR_ITEMS[0][0]
METHOD_ITEMS = [(m, method_class(m).label, method_class(m).description) for m in methods()]
CALIBRATION_ITEMS = [
    ("NONE", "None", "Use the tracked values as they are"),
    ("AUTO", "Auto", "Subtract the most neutral frame of the clip (found automatically)"),
    ("FRAME", "Frame", "Subtract the chosen clip frame (the actor's neutral face)"),
]


def _object_poll(self, obj):
    return obj.type in {"MESH", "ARMATURE"}


def _source_search(self, context, edit_text):
    text = edit_text.lower()
    return [s for s in DEFAULT_SOURCES if text in s.lower()]


def _target_search(self, context, edit_text):
    """Control keys of the active target's object (for typing a row's target)."""
    from .scene_data import describe
    item = active_target(context.scene)
    if item is None or item.object is None:
        return []
    try:
        from .convert import describe_target
        controls = describe_target(item).controls
    except Exception:
        return []
    text = edit_text.lower()
    return [c.key for c in controls if text in c.key.lower()]


class MIMIC_PG_mapping_row(PropertyGroup):
    """One mapping row: ``target += offset + gain * (±source)``, then clamped."""
    source: StringProperty(name="Source", description="Tracked channel (ARKit coefficient or head/eye pose)",
                           search=_source_search)
    target: StringProperty(name="Target", description="Control of the target object (object:shape key, "
                           "object:pose.bones[...]...)", search=_target_search)
    gain: FloatProperty(name="Gain", default=1.0, soft_min=-2.0, soft_max=2.0, description="Multiplier on the source")
    offset: FloatProperty(name="Offset", default=0.0, soft_min=-1.0, soft_max=1.0, description="Added after the gain")
    use_clamp_min: BoolProperty(name="Clamp Min", default=True, description="Limit the target from below")
    clamp_min: FloatProperty(name="Min", default=0.0, description="Lowest value the target gets")
    use_clamp_max: BoolProperty(name="Clamp Max", default=True, description="Limit the target from above")
    clamp_max: FloatProperty(name="Max", default=1.0, description="Highest value the target gets")
    invert: BoolProperty(name="Invert", default=False, description="Use the negated source")
    enabled: BoolProperty(name="Enabled", default=True, description="Bake this row")


def _option_property(opt):
    """The bpy property for one declared method option (``addon.retarget.core.Option``)."""
    common = {"name": opt.title, "description": opt.help}
    limits = {k: v for k, v in (("min", opt.minimum), ("max", opt.maximum)) if v is not None}
    if opt.kind == "float":
        return FloatProperty(default=float(opt.default), **limits, **common)
    if opt.kind == "int":
        return IntProperty(default=int(opt.default), **{k: int(v) for k, v in limits.items()}, **common)
    if opt.kind == "bool":
        return BoolProperty(default=bool(opt.default), **common)
    if opt.kind == "enum":
        return EnumProperty(items=[tuple(c) for c in opt.choices], default=opt.default, **common)
    return StringProperty(default=str(opt.default), subtype="DIR_PATH" if opt.kind == "path" else "NONE", **common)


def _method_groups():
    """One PropertyGroup per method with its sidebar options (as Rigify's ``add_parameters``), and the
    group holding one of each: the properties come from the methods' own declarations."""
    groups, pointers = [], {}
    for name in methods():
        opts = [o for o in method_class(name).options if o.ui]
        if not opts:
            continue
        cls = type(f"MIMIC_PG_method_{name}", (PropertyGroup,),
                   {"__annotations__": {o.name: _option_property(o) for o in opts},
                    "__doc__": f"Options of the '{name}' retargeting method"})
        groups.append(cls)
        pointers[name] = PointerProperty(type=cls)
    holder = type("MIMIC_PG_method_options", (PropertyGroup,),
                  {"__annotations__": pointers, "__doc__": "Every method's options for one target"})
    return tuple(groups), holder


METHOD_GROUPS, MIMIC_PG_method_options = _method_groups()


def method_settings(item) -> dict:
    """The target's chosen method's sidebar options, by option name."""
    group = getattr(item.options, item.method, None)
    if group is None:
        return {}
    return {o.name: getattr(group, o.name) for o in method_class(item.method).options if o.ui}


def _secondary_poll(self, obj):
    return obj.type == "MESH"


class MIMIC_PG_target(PropertyGroup):
    """A character object to bake onto, the track it follows and its mapping table."""
    object: PointerProperty(name="Object", type=bpy.types.Object, poll=_object_poll,
                            description="Mesh with shape keys or armature to animate")
    enabled: BoolProperty(name="Bake", default=True, description="Bake this target")
    track_id: IntProperty(name="Track", default=-1, min=-1,
                          description="Tracked face to follow: a track id, or -1: the main person (the one with the "
                                      "most frames, all their tracks over the clip; without people: the longest "
                                      "track). A Person, when set, comes first")
    person: StringProperty(name="Person",
                           description="A tracked person (P1, P2, ...: the Source box lists them) this character "
                                       "follows, all their tracks over the clip; empty: Face decides")
    head_bone: StringProperty(name="Head Bone", description="Armature bone driven by head rotation "
                              "(empty: found by name)")
    head_object: PointerProperty(name="Head Object", type=bpy.types.Object,
                                 description="Object whose own rotation head rotation drives, e.g. a mesh-only "
                                             "head itself or its parent empty (empty: none; re-run Auto-match "
                                             "after setting it when the target has rows)")
    method: EnumProperty(name="Method", items=METHOD_ITEMS, description="How this target's controls are driven")
    options: PointerProperty(type=MIMIC_PG_method_options)
    primary: PointerProperty(name="Primary", type=bpy.types.Object, poll=_secondary_poll,
                             description="C-MLP: the primary character (driven by ExprGen) this one follows")
    rows: CollectionProperty(type=MIMIC_PG_mapping_row)
    active_row: IntProperty(name="Active Row", default=0)
    unmatched_sources: CollectionProperty(type=PropertyGroup, description="Tracked channels no row uses")
    unmatched_targets: CollectionProperty(type=PropertyGroup, description="Controls no row drives")
    mirrored: CollectionProperty(type=PropertyGroup, description="Controls matched to the other side's "
                                 "channel because their geometry contradicts their name")


class MIMIC_PG_tracked(PropertyGroup):
    """What the last tracking (or Live Link import) produced; the data are in ``state.py``'s cache."""
    source: StringProperty(name="Source", description="Tracked video, image folder or Live Link CSV")
    kind: StringProperty(name="Kind")
    frames: IntProperty(name="Frames", min=0, description="Frames decoded (what was tracked)")
    declared_frames: IntProperty(name="Declared Frames", min=0,
                                 description="Frame count the video container claims (0: unknown); often "
                                             "wrong, the decoded count is what is baked")
    start_timecode: StringProperty(name="Start Timecode", description="A Live Link CSV's first Timecode")
    faces: IntProperty(name="Faces", min=0, description="Faces (tracks) found")
    track_ids: StringProperty(name="Track IDs")
    people: StringProperty(name="People", description="One line per person (main first): id, frames, tracks")
    people_ids: CollectionProperty(type=PropertyGroup, description="The people's ids (main first), to pick from")
    fps: FloatProperty(name="FPS", min=0.0)
    estimator: StringProperty(name="Estimator")
    path: StringProperty(name="Tracks File", subtype="FILE_PATH",
                         description="TRACKS.json (or CSV) the result was saved to; reloaded after reopening")


class MIMIC_PG_settings(PropertyGroup):
    # source
    source_path: StringProperty(name="Source", subtype="FILE_PATH",
                                description="Video file, image-sequence folder or image to track")
    sequence_fps: FloatProperty(name="Sequence FPS", default=30.0, min=1.0, max=1000.0,
                                description="Frame rate of image sequences (videos use their own)")
    use_range: BoolProperty(name="Range", default=False, description="Bake only part of the clip")
    range_start: IntProperty(name="Start", default=0, min=0, description="First clip frame to bake (0-based)")
    range_end: IntProperty(name="End", default=0, min=0, description="Last clip frame to bake (0-based, included)")
    estimator: EnumProperty(name="Estimator", items=ESTIMATOR_ITEMS,
                            default=_DEFAULT_ESTIMATOR,
                            description="How facial expression coefficients are estimated")
    tracks_cache_dir: StringProperty(name="Tracks Cache", subtype="DIR_PATH", default="",
                                     description="Folder the Track button saves each clip's TRACKS.json in "
                                                 "(empty: Blender's user cache folder; never the .blend's folder)")
    tracked: PointerProperty(type=MIMIC_PG_tracked)
    use_timecode_start: BoolProperty(name="Align Timecode", default=False,
                                     description="Place a Live Link CSV's keys where their timecodes fall, the "
                                                 "scene's start frame being the Scene Start timecode")
    timecode_start: StringProperty(name="Scene Start", default="00:00:00:00",
                                   description="Timecode of the scene's start frame (HH:MM:SS:FF at the scene's "
                                               "frame rate, or drop-frame HH:MM:SS;FF)")
    # the Character panel's CycleGAN training (mimic.cyclegan_train)
    cyclegan_minutes: FloatProperty(name="Minutes", default=30.0, min=0.1, max=24 * 60.0,
                                    description="CycleGAN training budget: it stops after this and exports the "
                                                "best checkpoint (Esc stops earlier, keeping the best so far)")
    # targets
    targets: CollectionProperty(type=MIMIC_PG_target)
    active_target: IntProperty(name="Active Target", default=0)
    # retargeting
    calibration_mode: EnumProperty(name="Calibration", items=CALIBRATION_ITEMS, default="NONE")
    calibration_frame: IntProperty(name="Neutral Frame", default=0, min=0,
                                   description="Clip frame (0-based) with the actor's neutral face")
    brows: FloatProperty(name="Brows", default=1.0, min=0.0, max=2.0, description="Brow expressiveness")
    eyes: FloatProperty(name="Eyes", default=1.0, min=0.0, max=2.0, description="Eye expressiveness (blinks, squints)")
    mouth: FloatProperty(name="Mouth", default=1.0, min=0.0, max=2.0, description="Mouth, cheek and nose expressiveness")
    jaw: FloatProperty(name="Jaw", default=1.0, min=0.0, max=2.0, description="Jaw expressiveness")
    filter: EnumProperty(name="Filter", items=FILTER_ITEMS, default="oneeuro",
                         description="Temporal filter against tracking jitter")
    filter_strength: FloatProperty(name="Strength", default=1.0, min=0.0, soft_max=3.0,
                                   description="How much the filter smooths (1: default, keeps speech peaks "
                                               "within 5 %; higher: steadier; 0: unfiltered)")
    frame_offset: IntProperty(name="Frame Offset", default=0,
                              description="Scene frames added to every key (0: the clip starts at the scene start)")
    add_audio: BoolProperty(name="Add Audio", default=True,
                            description="After baking a video, put its sound into the scene as a sound strip "
                                        "starting where the keys start, for lip-sync playback")
    take_name: StringProperty(name="Take", default="",
                              description="Name of the take the bake makes (an NLA track per animated datablock; "
                                          "empty: the clip and the date and time)")
    replace_take: BoolProperty(name="Replace Take", default=False,
                               description="Overwrite the take of that name (empty name: the current take) instead "
                                           "of adding a new one")
    use_reduce: BoolProperty(name="Reduce Keys", default=False,
                             description="Keep only the keys needed to stay within the tolerance")
    reduce_tolerance: FloatProperty(name="Tolerance", default=0.005, min=0.0, soft_max=0.1, precision=4,
                                    description="Largest allowed difference from the unreduced curve")
    status: StringProperty(name="Status")


CLASSES = (MIMIC_PG_mapping_row, *METHOD_GROUPS, MIMIC_PG_method_options, MIMIC_PG_target, MIMIC_PG_tracked, MIMIC_PG_settings)
REGIONS = ("brows", "eyes", "mouth", "jaw")


def attach():
    bpy.types.Scene.mimic = PointerProperty(type=MIMIC_PG_settings)


def detach():
    if hasattr(bpy.types.Scene, "mimic"):
        del bpy.types.Scene.mimic


def settings(scene=None) -> MIMIC_PG_settings:
    return (scene or bpy.context.scene).mimic


def active_target(scene=None):
    s = settings(scene)
    if 0 <= s.active_target < len(s.targets):
        return s.targets[s.active_target]
    return None


def face_of(item) -> int | str:
    """What a target follows: its Person id (``"P2"``) when set, else its Face (a track id; -1: the main person)."""
    return item.person.strip().upper() if item.person.strip() else item.track_id


def active_track_id(scene=None) -> int | str:
    """What the active target follows (``face_of``; -1, the main person, when there is no target)."""
    item = active_target(scene)
    return face_of(item) if item is not None else -1
