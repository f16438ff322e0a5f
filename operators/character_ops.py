"""The Character panel's operators (learned methods ``exprgen`` / ``cmlp``): landmarks, pose
library, training.

``mimic.landmarks_find`` (auto, from a front render), ``mimic.landmark_set`` (the vertex selected
in Edit Mode becomes one named point), ``mimic.landmarks_clear`` (back to automatic),
``mimic.landmarks_load`` / ``mimic.landmarks_save`` (landmark files), ``mimic.landmarks_show``
(marker empties on / off), ``mimic.bone_range_add`` / ``mimic.bone_ranges_clear`` (bone channels
the methods may drive, with ranges), ``mimic.library_build`` (modal: progress, Esc cancels; ``execute``
builds at once) and ``mimic.character_train``. They only translate: the work is in
``operators/landmarks.py``, ``api.pose_library`` / ``api.build_method`` and
``character_analysis``. On bad input they report and leave the scene as it was.

What the panel shows besides the object's own landmark record (the pose library last built or
loaded here, its thumbnails as icons of a preview collection, the last training metrics) is kept
per object for the session in ``_SESSION``.
"""
from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, IntProperty, StringProperty
from bpy.types import Operator
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ..addon.errors import InputError, MimicError
from ..addon.methods.exprgen import library as lib
from ..addon.progress import Progress
from . import api, landmarks
from .common import chosen_file, refuse, report_error, report_status
from .progress_ui import ModalJob
from .properties import active_target, method_settings

LEARNED = ("exprgen", "cmlp")
STEP_SECONDS = 0.05           # library building per modal timer tick
DEFAULT_RENDERS = 16          # thumbnails the sidebar renders into a library
NAVIGATION = {"MOUSEMOVE", "INBETWEEN_MOUSEMOVE", "MIDDLEMOUSE", "WHEELUPMOUSE", "WHEELDOWNMOUSE",
              "TRACKPADPAN", "TRACKPADZOOM", "MOUSEROTATE", "MOUSESMARTZOOM"}
LANDMARK_ITEMS = [(n, n.replace("_", " ").capitalize(), f"Put the landmark '{n}' on the selected vertex")
                  for n in lib.LANDMARK_NAMES]


# ---- what the panel shows, per object, for this session ------------------------------------------

@dataclass
class CharacterInfo:
    library: lib.PoseLibrary | None = None
    path: Path | None = None
    seconds: float = 0.0
    cached: bool = False
    train: dict = field(default_factory=dict)     # the method's build_report
    icons: list = field(default_factory=list)     # preview icon ids of the thumbnails


_SESSION: dict[str, CharacterInfo] = {}
_PREVIEWS = None


def info(obj) -> CharacterInfo | None:
    return _SESSION.get(obj.name) if obj is not None else None


def _previews():
    global _PREVIEWS
    if _PREVIEWS is None:
        import bpy.utils.previews
        _PREVIEWS = bpy.utils.previews.new()
    return _PREVIEWS


def thumbnail_icons(obj_name: str, library: lib.PoseLibrary) -> list[int]:
    """The library's thumbnails as preview icons (ids for ``template_icon``), made once per library."""
    if library.thumbnails is None or not len(library.thumbnails):
        return []
    pcoll = _previews()
    ids = []
    for k, img in enumerate(library.thumbnails):
        key = f"{obj_name}:{library.character_hash[:16]}:{k}"
        preview = pcoll.get(key)
        if preview is None:
            preview = pcoll.new(key)
            h, w = img.shape[:2]
            rgba = np.ones((h, w, 4), np.float32)
            rgba[:, :, :3] = img[::-1].astype(np.float32) / 255.0   # Blender's pixels start bottom left
            preview.image_size = (w, h)
            preview.image_pixels_float = rgba.ravel()
        ids.append(preview.icon_id)
    return ids


def remember(obj_name: str, library, path, seconds=0.0, cached=False) -> CharacterInfo:
    entry = _SESSION.setdefault(obj_name, CharacterInfo())
    entry.library, entry.path, entry.seconds, entry.cached = library, Path(path), seconds, cached
    entry.icons = thumbnail_icons(obj_name, library)
    return entry


def release() -> None:
    """Free the preview collection and forget the session (on unregister)."""
    global _PREVIEWS
    for job in list(_RUNNING):
        job.cancel()
    _RUNNING.clear()
    _SESSION.clear()
    if _PREVIEWS is not None:
        import bpy.utils.previews
        bpy.utils.previews.remove(_PREVIEWS)
        _PREVIEWS = None


# ---- which object -----------------------------------------------------------------------------

def _item_for(scene, name: str = ""):
    """The target row for object ``name`` (default: the active target)."""
    s = scene.mimic
    if name:
        for item in s.targets:
            if item.object is not None and item.object.name == name:
                return item
        raise InputError(f"'{name}' is not a target: add it in the Targets panel first")
    item = active_target(scene)
    if item is None or item.object is None:
        raise InputError("add a target object first")
    return item


def _mesh_of(item):
    obj = item.object
    if obj.type != "MESH":
        raise InputError(f"'{obj.name}' is a {obj.type.lower()}: ExprGen and C-MLP drive a mesh's shape keys "
                         f"and properties")
    return obj


def _target_poll(cls, context) -> bool:
    item = active_target(context.scene) if getattr(context.scene, "mimic", None) is not None else None
    if item is None or item.object is None:
        return refuse(cls, "Add a target object first")
    if item.object.type != "MESH":
        return refuse(cls, "The target is not a mesh")
    return True


class _ForObject:
    object_name: StringProperty(name="Object", default="", options={'SKIP_SAVE', 'HIDDEN'},
                                description="Target object to work on (empty: the active target)")

    @classmethod
    def poll(cls, context):
        return _target_poll(cls, context)


def _warnings_text(caught) -> list[str]:
    return [str(w.message) for w in caught if issubclass(w.category, UserWarning)]


# ---- landmarks ---------------------------------------------------------------------------------

class MIMIC_OT_landmarks_find(_ForObject, Operator):
    """Find the 20 landmark vertices on a front render of the character and keep them on the object"""
    bl_idname = "mimic.landmarks_find"
    bl_label = "Find Landmarks"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        try:
            obj = _mesh_of(_item_for(context.scene, self.object_name))
            if obj.mode == "EDIT":
                raise InputError("leave Edit Mode first (the render needs the object's evaluated mesh)")
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", UserWarning)
                found = landmarks.find(obj)
        except Exception as exc:
            return report_error(self, exc, "Finding landmarks failed")
        weak = [n for n in lib.LANDMARK_NAMES if found.confidence.get(n, 0.0) < landmarks.LOW_CONFIDENCE]
        line = f"{obj.name}: {len(found.vertices)} landmarks found (face presence {found.presence:.2f})"
        if weak:
            line += f"; check {', '.join(weak)}"
        for text in _warnings_text(caught):
            print(f"Mimic: {text}")
        return report_status(self, context, line, 'WARNING' if weak else 'INFO')


class MIMIC_OT_landmark_set(Operator):
    """Put the chosen landmark on the vertex selected in Edit Mode (stored on the object)"""
    bl_idname = "mimic.landmark_set"
    bl_label = "Set Landmark"
    bl_options = {'REGISTER', 'UNDO'}

    landmark: EnumProperty(name="Landmark", items=LANDMARK_ITEMS, description="Which landmark the vertex is")

    @classmethod
    def poll(cls, context):
        obj = context.edit_object
        if obj is None or obj.type != "MESH":
            return refuse(cls, "Select one vertex of the character in Edit Mode")
        return True

    def execute(self, context):
        obj = context.edit_object
        try:
            vertex = landmarks.selected_vertex(obj)
            landmarks.set_point(obj, self.landmark, vertex)
        except Exception as exc:
            return report_error(self, exc, "Setting the landmark failed")
        if landmarks.markers(obj):                     # markers follow the change
            landmarks.show_markers(obj, _library_of(obj))
        return report_status(self, context, f"{obj.name}: landmark {self.landmark} set to vertex {vertex}")


def _library_of(obj):
    entry = info(obj)
    return entry.library if entry is not None else None


class MIMIC_OT_landmarks_clear(_ForObject, Operator):
    """Forget the landmarks stored on the object: the pose library finds them automatically again"""
    bl_idname = "mimic.landmarks_clear"
    bl_label = "Use Automatic Landmarks"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        try:
            obj = _mesh_of(_item_for(context.scene, self.object_name))
        except Exception as exc:
            return report_error(self, exc)
        if not landmarks.clear(obj):
            self.report({'INFO'}, f"{obj.name} has no stored landmarks")
            return {'CANCELLED'}
        landmarks.remove_markers(obj)
        return report_status(self, context, f"{obj.name}: stored landmarks removed (automatic again)")


class MIMIC_OT_landmarks_load(_ForObject, Operator, ImportHelper):
    """Read a character landmark file (docs/character-landmarks.md) into the object"""
    bl_idname = "mimic.landmarks_load"
    bl_label = "Load Landmark File"
    bl_options = {'REGISTER', 'UNDO'}
    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={'HIDDEN'})

    def execute(self, context):
        try:
            obj = _mesh_of(_item_for(context.scene, self.object_name))
            record = landmarks.load_file(obj, chosen_file(self))
        except Exception as exc:
            return report_error(self, exc, "Loading the landmark file failed")
        return report_status(self, context, f"{obj.name}: {len(record['vertices'])} landmarks from "
                                            f"{Path(self.filepath).name}")


class MIMIC_OT_landmarks_save(_ForObject, Operator, ExportHelper):
    """Write the object's landmarks as a landmark file (to edit, or for cli.py --landmarks)"""
    bl_idname = "mimic.landmarks_save"
    bl_label = "Save Landmark File"
    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={'HIDDEN'})

    def execute(self, context):
        try:
            obj = _mesh_of(_item_for(context.scene, self.object_name))
            path = landmarks.save_file(obj, chosen_file(self))
        except Exception as exc:
            return report_error(self, exc, "Saving the landmark file failed")
        return report_status(self, context, f"Wrote {path.name}")


class MIMIC_OT_landmarks_show(_ForObject, Operator):
    """Show an empty at each landmark vertex (cubes: unreliable points), or remove them"""
    bl_idname = "mimic.landmarks_show"
    bl_label = "Show Landmarks"
    bl_options = {'REGISTER', 'UNDO'}

    show: BoolProperty(name="Show", default=True, description="Add the markers (off: remove them)")

    def execute(self, context):
        try:
            obj = _mesh_of(_item_for(context.scene, self.object_name))
            if not self.show:
                n = landmarks.remove_markers(obj)
                return report_status(self, context, f"{obj.name}: {n} landmark markers removed")
            made = landmarks.show_markers(obj, _library_of(obj))
        except Exception as exc:
            return report_error(self, exc, "Showing the landmarks failed")
        return report_status(self, context, f"{obj.name}: {len(made)} landmark markers (in the collection "
                                            f"'Mimic Landmarks {obj.name}')")


# ---- the pose library ---------------------------------------------------------------------------

_RUNNING: list["LibraryJob"] = []


class LibraryJob:
    """One pose-library build, a few poses per ``step()`` (``api.pose_library(steps=True)``)."""

    def __init__(self, obj, method: str, options: dict, cache_dir: str = "", renders: int = DEFAULT_RENDERS,
                 samples: int = -1):
        self.name = obj.name
        self.progress: Progress | None = None
        self.library = None
        self.finished = self.cancelled = False
        self.started = time.perf_counter()
        self._steps, self.path = api.pose_library(
            obj, method=method, method_options=options, cache_dir=cache_dir or None, renders=renders,
            samples=None if samples < 0 else samples, progress=self._on_progress, steps=True)
        self.cached = self.path.exists()

    @classmethod
    def from_scene(cls, scene, name: str = "", cache_dir: str = "", renders: int = DEFAULT_RENDERS,
                   samples: int = -1) -> "LibraryJob":
        item = _item_for(scene, name)
        obj = _mesh_of(item)
        if obj.mode == "EDIT":
            raise InputError("leave Edit Mode first (the library needs the object's evaluated mesh)")
        return cls(obj, item.method if item.method in LEARNED else "exprgen",
                   method_settings(item) if item.method in LEARNED else {}, cache_dir, renders, samples)

    def _on_progress(self, progress: Progress):
        self.progress = progress

    def step(self, budget: float | None = None) -> bool:
        """Work for about ``budget`` seconds (at least one step); True when done. An error closes the
        build (controls and scene restored, no file written) and propagates."""
        if self.finished or self.cancelled:
            return True
        budget = STEP_SECONDS if budget is None else budget
        t0 = time.perf_counter()
        try:
            while True:
                next(self._steps)
                if time.perf_counter() - t0 >= budget:
                    return False
        except StopIteration as stop:
            self.library = stop.value
            self.finished = True
            return True
        except BaseException:
            self.cancelled = True
            self._steps.close()
            raise

    def run(self) -> "LibraryJob":
        while not self.step(budget=math.inf):
            pass
        return self

    def cancel(self) -> None:
        """Stop: every control value and render setting comes back; no library file is written."""
        if not self.finished and not self.cancelled:
            self._steps.close()
            self.cancelled = True

    def summary(self) -> str:
        libr = self.library
        weak = [n for n, c, i in zip(lib.LANDMARK_NAMES, libr.landmark_confidence, libr.landmark_ids)
                if i < 0 or c < landmarks.LOW_CONFIDENCE]
        how = "loaded from the cache" if self.cached else f"built in {time.perf_counter() - self.started:.1f} s"
        text = f"{self.name}: pose library {libr.pose_count} poses × {len(libr.keys)} controls, {how}"
        if weak:
            text += f"; check landmarks {', '.join(weak)}"
        return text

    def finish(self, op, context) -> set:
        remember(self.name, self.library, self.path, time.perf_counter() - self.started, self.cached)
        return report_status(op, context, self.summary())


class MIMIC_OT_library_build(ModalJob, _ForObject, Operator):
    """Build the target's pose library (what each control does to the face), or load it from the
    cache; Esc cancels"""
    bl_idname = "mimic.library_build"
    bl_label = "Build Pose Library"
    bl_options = {'REGISTER'}

    cache_dir: StringProperty(name="Cache", default="", subtype="DIR_PATH", options={'SKIP_SAVE'},
                              description="Folder for pose libraries and models (empty: Blender's user cache)")
    renders: IntProperty(name="Thumbnails", default=DEFAULT_RENDERS, min=0, max=256,
                         description="Poses rendered as thumbnails for the preview grid")
    samples: IntProperty(name="Mixtures", default=-1, min=-1, options={'SKIP_SAVE'},
                         description="Random control mixtures (-1: the method's Library Mixtures option)")

    @classmethod
    def poll(cls, context):
        if _RUNNING:
            return refuse(cls, "A pose library is already being built")
        return _target_poll(cls, context)

    def _job(self, context):
        return LibraryJob.from_scene(context.scene, self.object_name, bpy.path.abspath(self.cache_dir),
                                     self.renders, self.samples)

    def execute(self, context):
        try:
            job = self._job(context).run()
        except Exception as exc:
            return report_error(self, exc, "Building the pose library failed")
        return job.finish(self, context)

    def invoke(self, context, event):
        try:
            self.job = self._job(context)
        except Exception as exc:
            return report_error(self, exc, "Building the pose library failed")
        return self.start_modal(context, self.job, _RUNNING, f"Pose library of {self.job.name}")

    def modal(self, context, event):
        if event.type == 'ESC' and event.value == 'PRESS':
            self.job.cancel()
            self._end(context)
            self.report({'INFO'}, "Pose library cancelled; nothing was changed or written")
            return {'CANCELLED'}
        if event.type == 'TIMER':
            return self.timer_step(context, "Building the pose library failed",
                                   "Pose library cancelled; nothing was changed or written")
        return {'PASS_THROUGH'} if event.type in NAVIGATION else {'RUNNING_MODAL'}

    def cancel(self, context):
        self.job.cancel()
        self._end(context)


# ---- training ----------------------------------------------------------------------------------

def train(scene, name: str = "", cache_dir: str = "", retrain: bool = False):
    """Build (or load) the ExprGen model of the target ``name`` (default: the active one); for a
    C-MLP target its primary's first, then its own network. Returns (object name, the method)."""
    from .scene_data import describe
    item = _item_for(scene, name)
    obj = _mesh_of(item)
    if obj.mode == "EDIT":
        raise InputError("leave Edit Mode first (training needs the object's evaluated mesh)")
    if item.method not in LEARNED:
        raise InputError(f"'{obj.name}' uses the {item.method} method: choose ExprGen (or C-MLP) to train")
    cache = cache_dir or None
    primary = None
    if item.method == "cmlp":
        if item.primary is None:
            raise InputError(f"'{obj.name}' uses C-MLP: choose its primary character first")
        p_item = _item_for(scene, item.primary.name)
        if p_item.method != "exprgen":
            raise InputError(f"C-MLP target '{obj.name}': its primary '{item.primary.name}' must use ExprGen")
        primary = api.build_method(item.primary, describe(item.primary), "exprgen", method_settings(p_item),
                                   cache_dir=cache)
    options = dict(method_settings(item))
    if item.method == "exprgen" and retrain:
        options["retrain"] = True
    method = api.build_method(obj, describe(obj), item.method, options, primary=primary, cache_dir=cache)
    return obj.name, method


class MIMIC_OT_character_train(_ForObject, Operator):
    """Train the target's ExprGen model (or its C-MLP network from its primary), or load it from the cache"""
    bl_idname = "mimic.character_train"
    bl_label = "Train"
    bl_options = {'REGISTER'}

    cache_dir: StringProperty(name="Cache", default="", subtype="DIR_PATH", options={'SKIP_SAVE'},
                              description="Folder for pose libraries and models (empty: Blender's user cache)")
    retrain: BoolProperty(name="Retrain", default=False, options={'SKIP_SAVE'},
                          description="Train again even when a valid model is cached")

    @classmethod
    def poll(cls, context):
        if not _target_poll(cls, context):
            return False
        if active_target(context.scene).method not in LEARNED:
            return refuse(cls, "Choose the ExprGen or C-MLP method for this target")
        return True

    def execute(self, context):
        t0 = time.perf_counter()
        try:
            name, method = train(context.scene, self.object_name, bpy.path.abspath(self.cache_dir), self.retrain)
        except Exception as exc:
            return report_error(self, exc, "Training failed")
        entry = _SESSION.setdefault(name, CharacterInfo())
        entry.train = dict(method.build_report)
        rep = method.build_report.get("exprgen") or method.build_report.get("cmlp") or {}
        how = "loaded from the cache" if rep.get("cached") else f"trained in {time.perf_counter() - t0:.1f} s"
        loss = rep.get("validation_loss")
        text = f"{name}: {method.label} model {how}"
        if isinstance(loss, float):
            text += f", validation loss {loss:.3f}"
        return report_status(self, context, text)


def _pose_bone_items(self, context):
    """The pose bones of the armatures deforming the chosen target (enum items)."""
    from .scene_data import deforming_armatures
    try:
        obj = _mesh_of(_item_for(context.scene, self.object_name))
    except Exception:
        return [("", "(no mesh target)", "")]
    items = [(f"{arm}\t{b.name}", f"{arm}: {b.name}", "") for arm in deforming_armatures(obj)
             for b in bpy.data.objects[arm].pose.bones]
    _pose_bone_items.cache = items or [("", "(no armature deforms it)", "")]   # Blender needs the strings kept
    return _pose_bone_items.cache


class MIMIC_OT_bone_range_add(_ForObject, Operator):
    """Let the learned methods drive one channel of a bone that deforms the target, within a range
    (a rig may have no limits set; rotations in degrees here)"""
    bl_idname = "mimic.bone_range_add"
    bl_label = "Add Bone Range"
    bl_options = {'REGISTER', 'UNDO'}
    bone: EnumProperty(name="Bone", items=_pose_bone_items)
    channel: EnumProperty(name="Channel", items=[(f"{a}[{i}]", f"{label} {'XYZ'[i]}", "")
                                                 for a, label in (("location", "Location"),
                                                                  ("rotation_euler", "Rotation"),
                                                                  ("scale", "Scale")) for i in range(3)])
    minimum: bpy.props.FloatProperty(name="Min", default=-1.0)
    maximum: bpy.props.FloatProperty(name="Max", default=1.0)

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        from ..addon.retarget.character import Control, BONE, format_bone_range, parse_bone_range
        try:
            obj = _mesh_of(_item_for(context.scene, self.object_name))
            declared = api.bone_ranges(obj)            # a broken stored declaration: said first
            arm, _, bone = self.bone.partition("\t")
            if not bone:
                raise InputError(f"no armature deforms '{obj.name}': add an Armature modifier first")
            lo, hi = self.minimum, self.maximum
            if self.channel.startswith("rotation"):
                lo, hi = math.radians(lo), math.radians(hi)
            new = Control(BONE, arm, bone, channel=self.channel, minimum=lo, maximum=hi)
            keep = [t for t in declared if parse_bone_range(t).key != new.key]     # the same channel: replaced
            text = format_bone_range(new)
            stored = api.set_bone_ranges(obj, keep + [text])
        except Exception as exc:
            return report_error(self, exc)
        return report_status(self, context, f"{obj.name}: {len(stored)} bone channel(s) declared")


class MIMIC_OT_bone_ranges_clear(_ForObject, Operator):
    """Drive no bone channels of the target any more (its shape keys and properties only)"""
    bl_idname = "mimic.bone_ranges_clear"
    bl_label = "Clear Bone Ranges"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        try:
            obj = _mesh_of(_item_for(context.scene, self.object_name))
            api.set_bone_ranges(obj, [])
        except Exception as exc:
            return report_error(self, exc)
        return report_status(self, context, f"{obj.name}: no bone channels declared")


CLASSES = (MIMIC_OT_landmarks_find, MIMIC_OT_landmark_set, MIMIC_OT_landmarks_clear, MIMIC_OT_landmarks_load,
           MIMIC_OT_landmarks_save, MIMIC_OT_landmarks_show, MIMIC_OT_library_build, MIMIC_OT_character_train,
           MIMIC_OT_bone_range_add, MIMIC_OT_bone_ranges_clear)
