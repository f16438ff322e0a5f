"""The sidebar's CycleGAN training (``mimic.cyclegan_train``, Character panel of a ``cyclegan`` target).

A modal job in four steps, one per timer tick while Blender stays responsive between them: domain B
(the target's position maps from its pose library, ``cyclegan_data.character_set``), domain A (the
face crops of the scene's tracked clip, the target's person, ``cyclegan_data.human_set``), the
training data file, then the torch trainer as a subprocess (outside Blender, which ships no torch:
``cyclegan_data.trainer_command``, the same the CLI's ``character train-cyclegan`` runs), its
progress line shown in the status bar. **Esc stops the trainer early**: it handles SIGTERM by
exporting the best checkpoint so far, as at the end of its budget, so a stopped training still
leaves a usable model (said in the report); before the trainer starts, Esc writes nothing. On
success the target's *Model* option points at the folder. The work is in ``cyclegan_data``; this
module only runs it step by step.
"""
from __future__ import annotations

import collections
import subprocess
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import bpy
from bpy.props import FloatProperty, IntProperty, StringProperty
from bpy.types import Operator

from ..addon.errors import InputError
from ..addon.methods.cyclegan.model import missing_files
from ..addon.progress import Progress
from . import cyclegan_data as cd
from . import state
from .character_ops import NAVIGATION, _ForObject, _item_for, _mesh_of
from .common import refuse, report_error, report_status
from .progress_ui import ModalJob
from .properties import face_of

_RUNNING: list = []


@dataclass
class _TrainProgress(Progress):
    text: str = ""

    def line(self) -> str:
        return self.text


def default_folder(obj_name: str) -> Path:
    """Blender's user cache folder / mimic / cyclegan / <object>."""
    from .character_analysis import default_cache_dir
    return default_cache_dir() / "cyclegan" / obj_name


class TrainJob:
    """One training: ``step()`` does the next stage (True when the trainer has exited)."""

    STAGES = ("domain B: the character's position maps", "domain A: the actor's face crops", "writing the data",
              "training")

    def __init__(self, scene, name: str = "", folder: str = "", minutes: float = 30.0, size: int = 64,
                 samples: int = 1000, steps: int = 0):
        item = _item_for(scene, name)
        obj = _mesh_of(item)
        if obj.mode == "EDIT":
            raise InputError("leave Edit Mode first (the position maps need the object's evaluated mesh)")
        cd.check_training(size, minutes, "the map size", "the training budget (minutes)")
        cd.trainer_module()                             # an installed extension cannot train: said now
        self.tracks = state.current_tracks(scene)
        if self.tracks.kind == "livelink":
            raise InputError("a Live Link take has no face images: track a video for CycleGAN's domain A")
        self.face = state.face_arg(face_of(item))
        self.name = obj.name
        self.out = Path(folder) if folder else default_folder(obj.name)
        self.minutes, self.size, self.samples, self.steps = float(minutes), int(size), int(samples), int(steps)
        self.stage = 0
        self.started = time.perf_counter()
        self.proc: subprocess.Popen | None = None
        self.lines: collections.deque = collections.deque(maxlen=40)
        self.stopping = self.finished = False
        self.returncode: int | None = None
        self.progress: Progress | None = _TrainProgress(self.STAGES[0], 0, 4, 0.0, f"{self.STAGES[0]} ...")

    def _show(self, text: str, done: float, total: float) -> None:
        self.progress = _TrainProgress(self.STAGES[min(self.stage, 3)], int(done), int(total),
                                       time.perf_counter() - self.started, text)

    def _read(self, stream) -> None:
        for raw in stream:
            line = raw.rstrip()
            if line:
                self.lines.append(line)

    def step(self) -> bool:
        if self.finished:
            return True
        obj = bpy.data.objects[self.name]
        if self.stage == 0:
            from .scene_data import describe
            self.character = cd.character_set(obj, describe(obj), self.size, self.samples)
            self.stage = 1
            self._show(f"{len(self.character['maps'])} position maps; {self.STAGES[1]} ...", 1, 4)
        elif self.stage == 1:
            self.human = cd.human_set([self.tracks], self.size, face=self.face)
            self.stage = 2
            self._show(f"{len(self.human['crops'])} face crops; {self.STAGES[2]} ...", 2, 4)
        elif self.stage == 2:
            self.out.mkdir(parents=True, exist_ok=True)
            data = self.out / "data.npz"
            cd.write_training_data(data, self.character, self.human, bpy.data.filepath)
            cmd, cwd = cd.trainer_command(data, self.out, self.minutes, steps=self.steps)
            self.proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                         text=True, bufsize=1)
            threading.Thread(target=self._read, args=(self.proc.stderr,), daemon=True).start()
            self.stage = 3
            self.trained_from = time.perf_counter()
            self._show("trainer started (torch, in its own process)", 0, self.minutes * 60)
        else:
            rc = self.proc.poll()
            last = self.lines[-1] if self.lines else "trainer starting ..."
            self._show(last, min(time.perf_counter() - self.trained_from, self.minutes * 60), self.minutes * 60)
            if rc is None:
                return False
            self.returncode, self.finished = rc, True
            return True
        return False

    def stop(self) -> None:
        """Esc: before the trainer, nothing more is written; during it, SIGTERM (it exports the best)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            self.stopping = True
        elif self.proc is None:
            self.finished = True

    def cancel(self) -> None:
        """Unregister / operator cancelled: stop the trainer and wait for it."""
        self.stop()
        if self.proc is not None:
            try:
                self.proc.wait(timeout=120)
            except subprocess.TimeoutExpired:
                self.proc.kill()

    def finish(self, op, context) -> set:
        if self.returncode != 0 or missing_files(self.out):
            tail = " | ".join(list(self.lines)[-3:])
            return report_error(op, InputError(f"the trainer failed (exit {self.returncode}): {tail}"),
                                "CycleGAN training failed")
        item = _item_for(context.scene, self.name)
        item.options.cyclegan.model = str(self.out)
        how = "stopped early (Esc); the best checkpoint so far was exported" if self.stopping else "trained"
        return report_status(op, context, f"{self.name}: CycleGAN model {how} in "
                                          f"{time.perf_counter() - self.started:.0f} s; Model set to {self.out}")


class MIMIC_OT_cyclegan_train(ModalJob, _ForObject, Operator):
    """Train the target's CycleGAN model on the tracked clip (torch, in its own process); Esc stops
    early and keeps the best checkpoint so far"""
    bl_idname = "mimic.cyclegan_train"
    bl_label = "Train CycleGAN"
    bl_options = {'REGISTER'}

    folder: StringProperty(name="Folder", default="", subtype="DIR_PATH", options={'SKIP_SAVE'},
                           description="Model folder (empty: Blender's user cache / mimic / cyclegan / object)")
    minutes: FloatProperty(name="Minutes", default=30.0, min=0.1, max=24 * 60.0,
                           description="Wall-clock budget: training stops after it and exports the best checkpoint")
    size: IntProperty(name="Map Size", default=64, min=64, max=128, description="Position-map size in pixels")
    samples: IntProperty(name="Mixtures", default=1000, min=0, max=50000,
                         description="Random control mixtures for the character's domain")
    steps: IntProperty(name="Steps", default=0, min=0, options={'HIDDEN', 'SKIP_SAVE'},
                       description="Stop after this many steps (0: the budget only)")

    @classmethod
    def poll(cls, context):
        if _RUNNING:
            return refuse(cls, "A CycleGAN model is already being trained")
        from .character_ops import _target_poll
        return _target_poll(cls, context)

    def _job(self, context) -> TrainJob:
        return TrainJob(context.scene, self.object_name, bpy.path.abspath(self.folder), self.minutes, self.size,
                        self.samples, self.steps)

    def invoke(self, context, event):
        try:
            self.job = self._job(context)
        except Exception as exc:
            return report_error(self, exc, "CycleGAN training failed")
        return self.start_modal(context, self.job, _RUNNING, f"CycleGAN of {self.job.name}")

    def execute(self, context):
        try:
            job = self._job(context)
            while not job.step():
                time.sleep(0.2 if job.stage == 3 else 0.0)
        except Exception as exc:
            return report_error(self, exc, "CycleGAN training failed")
        return job.finish(self, context)

    def modal(self, context, event):
        if event.type == 'ESC' and event.value == 'PRESS':
            before = self.job.proc is None
            self.job.stop()
            if before:
                self._end(context)
                self.report({'INFO'}, "CycleGAN training cancelled before the trainer started")
                return {'CANCELLED'}
            self.report({'INFO'}, "Stopping the trainer: it exports the best checkpoint so far")
            return {'RUNNING_MODAL'}
        if event.type == 'TIMER':
            return self.timer_step(context, "CycleGAN training failed")
        return {'PASS_THROUGH'} if event.type in NAVIGATION else {'RUNNING_MODAL'}

    def cancel(self, context):
        self.job.cancel()
        self._end(context)


def stop_all() -> None:
    """On unregister: stop running trainers."""
    for job in list(_RUNNING):
        job.cancel()
    _RUNNING.clear()


CLASSES = (MIMIC_OT_cyclegan_train,)
