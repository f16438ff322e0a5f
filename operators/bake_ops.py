"""``mimic.bake``: retarget the current tracks onto every enabled target and key the result.

``BakeJob`` does the work in two phases: ``from_scene`` retargets every target first (mapping
from the target's rows, or auto-matched when it has none; options from the sidebar), so a bad
setting fails before any key is written; then ``step()`` advances ``operators.bake.bake_steps``
a few F-Curves at a time. ``cancel()`` (Esc) and any error revert through ``BakeRecord.revert``:
no action and no key stay behind. ``execute`` bakes at once (scripts, tests, redo); ``invoke``
runs the job modally with a progress bar. ``bl_options`` has UNDO, so one Ctrl+Z removes a bake.
"""
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import bpy
from bpy.props import IntProperty
from bpy.types import Operator

from ..addon.retarget import cliprange
from ..addon.errors import InputError
from ..addon.progress import Progress
from ..addon.retarget.core import TargetCurves, method_class, retarget as core_retarget
from . import api, audio, convert, state, takes
from .bake import BakeRecord, bake_steps, check_curves
from .common import refuse, report_error, report_status, tracks_ready
from .progress_ui import ProgressDisplay
from .properties import face_of
from .scene_data import describe, scene_fps

STEP_SECONDS = 0.05      # baking time per modal timer tick
NAVIGATION = {"MOUSEMOVE", "INBETWEEN_MOUSEMOVE", "MIDDLEMOUSE", "WHEELUPMOUSE", "WHEELDOWNMOUSE",
              "TRACKPADPAN", "TRACKPADZOOM", "MOUSEROTATE", "MOUSESMARTZOOM"}


@dataclass
class BakePlan:
    """One target's retargeted curves, ready to key."""
    target: str
    curves: TargetCurves
    missing: list = field(default_factory=list)     # row targets the object no longer has


def _targets(scene, index: int) -> list:
    s = scene.mimic
    if index >= 0:
        if index >= len(s.targets) or s.targets[index].object is None:
            raise InputError(f"there is no target {index} with an object")
        return [s.targets[index]]
    items = [t for t in s.targets if t.enabled and t.object is not None]
    if not items:
        raise InputError("add a target object first (select it and click Add Selected in the Targets panel)")
    return items


class BakeJob:
    """Retargeted curves for one or more targets, keyed a few F-Curves per ``step()``."""

    def __init__(self, plans: list[BakePlan], clip: str, reduce: float | None = None, take: str | None = None,
                 replace: bool = False, skipped: list | None = None):
        self.plans, self.clip, self.reduce = plans, clip, reduce
        self.skipped = list(skipped or [])      # (target, reason): targets that could not be baked
        if take is None and not replace:        # one take name for every target of this bake
            take = takes.default_name(clip)
        self.record = BakeRecord(take=take, replace=replace)
        self.audio_source, self.audio_start = None, 0.0     # set by from_scene when audio is wanted
        self.audio_line = ""
        self.total = sum(len(p.curves.controls) for p in plans)
        self.frames = sum(len(p.curves.frames) * len(p.curves.controls) for p in plans)
        self.done = 0
        self.finished = self.cancelled = False
        self.started = time.perf_counter()
        self._steps = self._iterate()

    @classmethod
    def from_scene(cls, scene, target: int = -1) -> "BakeJob":
        """Retarget the scene's current tracks onto its targets (all enabled ones, or index ``target``)."""
        s = scene.mimic
        tracks = state.current_tracks(scene)
        items = _targets(scene, target)
        fps = scene_fps(scene)
        start, end = cliprange.resolve(tracks.frame_count, s.range_start if s.use_range else 0,
                                       s.range_end if s.use_range else None)
        if getattr(s, "use_timecode_start", False) and tracks.kind == "livelink":
            # keys where their timecodes fall (the range only trims): clip time 0 at its own timecode
            offset = s.frame_offset + api.timecode_offset(tracks, s.timecode_start, fps)
            shift = offset + float(tracks.times[start]) * fps
        else:                                   # the range's first frame at the scene start + Frame Offset
            offset = cliprange.retarget_offset(tracks.times, start, fps, s.frame_offset)
            shift = float(s.frame_offset)
        plans, skipped, errors = [], [], []
        built = {}
        for item in sorted(items, key=lambda i: i.method == "cmlp"):   # primaries before their secondaries
            try:
                plans.append(cls._plan(scene, tracks, item, offset, shift, start, end, fps, built))
            except InputError as exc:           # one unusable target does not block the others
                skipped.append((item.object.name, str(exc)))
                errors.append(exc)
        if not plans:
            if len(errors) == 1:
                raise errors[0]
            raise InputError("nothing could be baked: " + "; ".join(f"{n}: {r}" for n, r in skipped))
        job = cls(plans, Path(tracks.source).stem or "mimic", convert.reduce_tolerance(s),
                  take=getattr(s, "take_name", "").strip() or None, replace=getattr(s, "replace_take", False),
                  skipped=skipped)
        if getattr(s, "add_audio", False) and audio.wants_audio(tracks):
            job.audio_source, job.audio_start = tracks.source, scene.frame_start + offset
        return job

    @staticmethod
    def _plan(scene, tracks, item, offset, shift, start, end, fps, built) -> BakePlan:
        """One target retargeted (``built``: the methods built so far, by object name, for C-MLP)."""
        s = scene.mimic
        options = convert.retarget_options(s, scene.frame_start, frame_offset=offset, item=item)
        character = convert.describe_target(item)
        mapping = convert.mapping_from_rows(item, character) if item.method == "arkit" else None
        primary = None
        if item.method == "cmlp":
            if item.primary is None:
                raise InputError(f"target '{item.object.name}' uses C-MLP: choose its primary character")
            primary = built.get(item.primary.name)
            if primary is None:
                raise InputError(f"C-MLP target '{item.object.name}': its primary '{item.primary.name}' "
                                 f"must be a target driven by ExprGen")
        method = api.build_method(item.object, character, item.method,
                                  options.settings(method_class(item.method)), mapping=mapping,
                                  primary=primary)
        built[item.object.name] = method
        curves = core_retarget(tracks, method, track_id=state.face_arg(face_of(item)), options=options,
                               scene_fps=fps)
        if s.use_range:
            first, last = cliprange.scene_window(tracks.times, start, end, fps, scene.frame_start, shift)
            curves = cliprange.trim_curves(curves, first, last, (start, end))
        check_curves(curves)        # keys F-Curves can hold, inside Blender's frame range (as the CLI's bake)
        if curves.mesh_cache is not None and not bpy.data.filepath:
            raise InputError(f"'{item.object.name}': the Mesh Cache output writes a PC2 file next to the .blend: "
                             f"save the .blend first (or choose the Shape Keys output)")
        missing = convert.missing_targets(mapping, character) if mapping is not None else []
        return BakePlan(item.object.name, curves, missing)

    def add_audio(self, scene) -> None:
        """After a finished bake: the clip's sound as a strip where its first frame is keyed."""
        if self.audio_source is None or not self.finished:
            return
        try:
            added = audio.add_audio(self.audio_source, scene, self.audio_start)
            self.audio_line = f"audio from frame {added['frame_start']:g}"
        except InputError as exc:
            self.audio_line = str(exc)

    def _iterate(self):
        for plan in self.plans:
            for _ in bake_steps(plan.curves, self.clip, self.record, self.reduce):
                self.done += 1
                yield

    def step(self, budget: float | None = None, max_curves: int | None = None) -> bool:
        """Key F-Curves for about ``budget`` seconds (default ``STEP_SECONDS``; at least one F-Curve)
        or ``max_curves`` of them; True once every F-Curve is keyed.

        An error reverts everything this job wrote, then propagates.
        """
        if self.finished or self.cancelled:
            return True
        budget = STEP_SECONDS if budget is None else budget
        t0 = time.perf_counter()
        count = 0
        try:
            while True:
                next(self._steps)
                count += 1
                if self.done >= self.total:
                    self._steps.close()
                    break
                if (max_curves is not None and count >= max_curves) or time.perf_counter() - t0 >= budget:
                    return False
        except StopIteration:
            pass
        except BaseException:
            self.record.revert()
            self.cancelled = True
            raise
        try:                        # every key written: the bake becomes a take in the NLA
            self.record.commit(self.clip)
        except BaseException:       # (commit reverts what it and the keys did)
            self.cancelled = True
            raise
        self.finished = True
        take = next(iter(self.record.takes.names.values()), None)
        for plan in self.plans:     # a whole-mesh method's cache, played over the keys just baked
            if plan.curves.mesh_cache is not None:
                from . import meshcache
                plan.curves.report["mesh_cache"] = meshcache.apply(bpy.data.objects[plan.target],
                                                                   *plan.curves.mesh_cache, take=take)
        return True

    def run(self) -> "BakeJob":
        while not self.step(budget=math.inf):
            pass
        return self

    def cancel(self) -> None:
        """Remove every action and key this job created (the scene is as before the bake)."""
        if not self.cancelled:
            self._steps.close()
            self.record.revert()
            self.cancelled = True
            self.record.cancelled = True

    def progress(self) -> Progress:
        """Keyed frames (summed over F-Curves) so far, as a ``Progress`` (frames/s, ETA)."""
        done = round(self.frames * self.done / self.total) if self.total else 0
        return Progress("baking", done, self.frames, time.perf_counter() - self.started)

    def summary(self) -> str:
        parts = []
        for plan in self.plans:
            rep = plan.curves.report
            text = f"{plan.target}: {len(rep['channels_keyed'])} channels × {rep['frames_keyed']} frames"
            if rep.get("neutral_frame") is not None:
                text += f", neutral frame {rep['neutral_frame']}"
            if rep.get("mirrored"):
                text += f", {len(rep['mirrored'])} mirrored names matched by side"
            if rep.get("unknown_sources"):
                text += f", unknown source channels {', '.join(rep['unknown_sources'][:6])} (drive nothing)"
            if rep.get("mesh_cache"):
                text += f", mesh cache {Path(rep['mesh_cache']['file']).name}"
            if plan.missing:
                text += f", missing controls {', '.join(convert.short_name(k) for k in plan.missing[:6])}"
            parts.append(text)
        for name, reason in self.skipped:
            parts.append(f"skipped {name}: {reason}")
        keys = f", {self.record.keys} keys" if self.record.keys else ""
        sound = f"; {self.audio_line}" if self.audio_line else ""
        take = next(iter(self.record.takes.names.values()), None)
        take = f" as take '{take}'" if take else ""
        return f"Baked '{self.clip}'{take} — " + "; ".join(parts) + keys + sound


class MIMIC_OT_bake(Operator):
    """Retarget the tracked performance onto the targets and key it into new actions (Esc cancels)"""
    bl_idname = "mimic.bake"
    bl_label = "Bake"
    bl_options = {'REGISTER', 'UNDO'}

    target: IntProperty(name="Target", default=-1, min=-1,
                        description="Index of the target to bake (-1: every enabled target)")

    @classmethod
    def poll(cls, context):
        if not tracks_ready(cls, context, "Track a clip (or import a Live Link CSV) first"):
            return False
        if not any(t.enabled and t.object is not None for t in context.scene.mimic.targets):
            return refuse(cls, "Add a target object first")
        return True

    def execute(self, context):
        try:
            job = BakeJob.from_scene(context.scene, self.target).run()
            job.add_audio(context.scene)
        except Exception as exc:
            return report_error(self, exc, "Bake failed")
        return report_status(self, context, job.summary(), 'WARNING' if job.skipped else 'INFO')

    def invoke(self, context, event):
        try:
            self.job = BakeJob.from_scene(context.scene, self.target)
        except Exception as exc:
            return report_error(self, exc, "Bake failed")
        self.display = ProgressDisplay(context, f"Baking {self.job.clip}")
        context.window_manager.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        if event.type == 'ESC' and event.value == 'PRESS':
            self.job.cancel()
            self.display.end(context)
            self.report({'INFO'}, "Bake cancelled; nothing was changed")
            return {'CANCELLED'}
        if event.type == 'TIMER':
            try:
                finished = self.job.step()
            except Exception as exc:
                self.display.end(context)
                return report_error(self, exc, "Bake failed")
            self.display.update(context, self.job.progress())
            if finished:
                self.display.end(context)
                self.job.add_audio(context.scene)
                return report_status(self, context, self.job.summary(), 'WARNING' if self.job.skipped else 'INFO')
            return {'RUNNING_MODAL'}
        return {'PASS_THROUGH'} if event.type in NAVIGATION else {'RUNNING_MODAL'}

    def cancel(self, context):
        self.job.cancel()
        self.display.end(context)


CLASSES = (MIMIC_OT_bake,)
