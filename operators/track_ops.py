"""``mimic.track``: track the source clip, in a background thread with progress and Esc to cancel.

Tracking is pure numpy / onnxruntime / OpenCV and never touches bpy, so ``TrackJob`` runs it in
a Python thread; the modal operator polls the job on a window-manager timer, shows progress
(frames, frames/s, ETA) and on Esc sets the job's cancel flag, which the progress callback
returns to the core (it then raises ``Cancelled`` between frames). Only a finished run changes
the scene: the result goes to ``state``'s cache and to a TRACKS.json in the tracks cache folder
(Blender's user cache folder, or the sidebar's Tracks Cache; named by clip and estimator).
``execute`` (scripts) runs the same job synchronously.
"""
from __future__ import annotations

import os
import threading
from pathlib import Path

import bpy
from bpy.types import Operator

from ..addon.io import tracks as tracks_mod
from ..addon.errors import InputError, MimicError, OutputError
from ..addon.progress import Cancelled, Progress
from ..addon.io.video import IMAGE_EXTENSIONS
from . import api, state
from .common import refuse, report_error, report_status, tracks_ready
from .progress_ui import ModalJob

_RUNNING: list["TrackJob"] = []      # the job of the running modal operator (at most one)


class TrackJob:
    """One tracking run: ``start()`` in a thread (or ``run()`` here), then read ``tracks`` / ``error``."""

    def __init__(self, path: str, estimator: str | None = None, fps: float | None = None,
                 save_to: str | os.PathLike | None = None):
        self.path, self.estimator, self.fps = path, estimator, fps
        self.save_to = Path(save_to) if save_to else None
        self.progress: Progress | None = None
        self.tracks = None
        self.error: BaseException | None = None
        self.saved: Path | None = None
        self.save_error = ""
        self._cancel = threading.Event()
        self._thread: threading.Thread | None = None

    def _on_progress(self, progress: Progress) -> bool:
        self.progress = progress
        return not self._cancel.is_set()

    def run(self) -> None:
        try:
            tracks = api.track(self.path, estimator=self.estimator, fps=self.fps, progress=self._on_progress)
            if self._cancel.is_set():
                raise Cancelled("tracking cancelled")
            if tracks.tracks and self.save_to is not None:
                try:
                    self.saved = tracks_mod.save(tracks, self.save_to)
                except OutputError as exc:
                    self.save_error = str(exc)
            self.tracks = tracks
        except BaseException as exc:        # handed to the main thread, which reports it
            self.error = exc

    def start(self) -> "TrackJob":
        self._thread = threading.Thread(target=self.run, name="mimic-track", daemon=True)
        self._thread.start()
        return self

    def cancel(self) -> None:
        self._cancel.set()

    @property
    def cancelled(self) -> bool:
        return self._cancel.is_set()

    @property
    def finished(self) -> bool:
        return self._thread is None or not self._thread.is_alive()

    def join(self, timeout: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout)


def cancel_running() -> None:
    """Stop a tracking thread still running (used on unregister)."""
    for job in _RUNNING:
        job.cancel()
        job.join(5.0)
    _RUNNING.clear()


def is_image_source(path: str) -> bool:
    """``path`` (Blender's ``//`` allowed) is an image-sequence folder or an image, not a video."""
    p = bpy.path.abspath(path) if path else ""
    return bool(p) and (os.path.isdir(p) or Path(p).suffix.lower() in IMAGE_EXTENSIONS)


def make_job(scene) -> TrackJob:
    """A job for the scene's source, checked enough to fail at once on a missing path."""
    s = scene.mimic
    if not s.source_path:
        raise InputError("choose a video file or an image-sequence folder first")
    path = bpy.path.abspath(s.source_path)
    if not os.path.exists(path):
        raise InputError(f"Input not found: '{path}' does not exist")
    return TrackJob(path, estimator=s.estimator or None, fps=float(s.sequence_fps) if is_image_source(path) else None,
                    save_to=state.tracks_file_for(path, s.estimator, getattr(s, "tracks_cache_dir", "")))


def finish(op: Operator, context, job: TrackJob) -> set:
    """Report the job's outcome; a successful run becomes the scene's current tracks."""
    name = Path(job.path).name
    if isinstance(job.error, Cancelled) or job.cancelled:
        op.report({'INFO'}, f"Tracking of '{name}' cancelled; nothing was changed")
        return {'CANCELLED'}
    if job.error is not None:
        return report_error(op, job.error, f"Tracking '{name}' failed")
    tracks = job.tracks
    if not tracks.tracks:
        return report_error(op, f"No face found in '{name}' ({tracks.frame_count} frames): "
                            "check that the face is visible and not too small")
    state.remember(context.scene, tracks, job.saved, key=state.key_for(job.path))
    rate = f", {job.progress.rate:.0f} frames/s" if job.progress is not None else ""
    result = report_status(op, context, f"Tracked {tracks.frame_count} frames of '{name}': {len(tracks.tracks)} "
                           f"face{'s' if len(tracks.tracks) != 1 else ''}{rate}")
    if job.save_error:
        op.report({'WARNING'}, f"{job.save_error} (the tracks are kept for this session only)")
    return result


class MIMIC_OT_track(ModalJob, Operator):
    """Track every face in the source clip (Esc cancels)"""
    bl_idname = "mimic.track"
    bl_label = "Track"
    bl_options = {'REGISTER'}

    @classmethod
    def poll(cls, context):
        s = getattr(context.scene, "mimic", None)
        if s is None or not s.source_path:
            return refuse(cls, "Choose a video file or an image-sequence folder first")
        if _RUNNING:
            return refuse(cls, "Tracking is already running")
        return True

    def execute(self, context):
        try:
            job = make_job(context.scene)
        except MimicError as exc:
            return report_error(self, exc)
        job.run()
        return finish(self, context, job)

    def invoke(self, context, event):
        try:
            self.job = make_job(context.scene)
        except MimicError as exc:
            return report_error(self, exc)
        self.job.start()
        return self.start_modal(context, self.job, _RUNNING, f"Tracking {Path(self.job.path).name}")

    def modal(self, context, event):
        if event.type == 'ESC' and event.value == 'PRESS':
            self.job.cancel()
            self.job.join(5.0)
            self._end(context)
            return self._cancelled()
        if event.type == 'TIMER':
            self.display.update(context, self.job.progress)
            if self.job.finished:
                self._end(context)
                return finish(self, context, self.job)
        return {'PASS_THROUGH'}

    def _cancelled(self):
        self.report({'INFO'}, "Tracking cancelled; nothing was changed")
        return {'CANCELLED'}

    def cancel(self, context):          # Blender ends the modal (file loaded, window closed)
        self.job.cancel()
        self._end(context)


class MIMIC_OT_people_faces(Operator):
    """Show each tracked person's face beside their line (cut from the clip)"""
    bl_idname = "mimic.people_faces"
    bl_label = "Show Faces"
    bl_options = {'REGISTER'}

    @classmethod
    def poll(cls, context):
        return tracks_ready(cls, context)

    def execute(self, context):
        try:
            n = state.load_thumbnails(context.scene)
        except MimicError as exc:
            return report_error(self, exc)
        self.report({'INFO'}, f"{n} face{'s' if n != 1 else ''} cut from the clip")
        return {'FINISHED'}


CLASSES = (MIMIC_OT_track, MIMIC_OT_people_faces)
