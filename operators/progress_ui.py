"""Progress display shared by the modal operators: progress bar, status bar text, sidebar status.

A ``ProgressDisplay`` owns the window-manager timer of one modal operator, the progress bar
(``window_manager.progress_begin/update/end``, in percent) and the workspace status text;
``update`` takes an ``addon.progress.Progress`` so tracking and baking show the same line
(frames done, frames/s, ETA). ``end`` removes all of it, puts back the sidebar status the job
found (a failed or cancelled job leaves no stale progress line; a finished one then reports its
own) and redraws the sidebar.
"""
from __future__ import annotations

from ..addon.progress import Progress

TIMER_INTERVAL = 0.1     # seconds between modal updates


def redraw_sidebar(context) -> None:
    screen = getattr(context, "screen", None)
    if screen is None:
        return
    for area in screen.areas:
        if area.type in {"VIEW_3D", "IMAGE_EDITOR"}:
            area.tag_redraw()


def set_status(context, text: str | None) -> None:
    """The workspace status bar text (None clears it)."""
    workspace = getattr(context, "workspace", None)
    if workspace is not None:
        try:
            workspace.status_text_set(text)
        except (RuntimeError, TypeError):       # no status bar (background mode)
            pass


class ProgressDisplay:
    def __init__(self, context, label: str):
        self.label = label
        self.wm = context.window_manager
        self.timer = self.wm.event_timer_add(TIMER_INTERVAL, window=context.window)
        self.wm.progress_begin(0, 100)
        self.percent = 0
        settings = getattr(context.scene, "mimic", None)
        self.status_before = settings.status if settings is not None else ""
        self.line = None                  # the last progress line shown in the sidebar's status
        set_status(context, f"{label}: starting (Esc to cancel)")

    def update(self, context, progress: Progress | None) -> str:
        if progress is None:
            return ""
        if progress.total:
            self.percent = max(0, min(100, int(100 * progress.done / progress.total)))
            self.wm.progress_update(self.percent)
        line = f"{self.label} — {progress.line()}"
        set_status(context, line + "  (Esc to cancel)")
        context.scene.mimic.status = self.line = line
        redraw_sidebar(context)
        return line

    def end(self, context) -> None:
        if self.timer is not None:
            self.wm.event_timer_remove(self.timer)
            self.timer = None
        self.wm.progress_end()
        set_status(context, None)
        settings = getattr(context.scene, "mimic", None)
        if settings is not None and self.line is not None and settings.status == self.line:
            settings.status = self.status_before      # no stale progress line after a failure or Esc
        redraw_sidebar(context)


class ModalJob:
    """Mixin for the modal operators that run one job with a progress display: ``start_modal``
    registers the job (``running``: the module's list of running jobs, so unregistering can cancel
    them) and the timer; ``_end`` removes both."""

    def start_modal(self, context, job, running: list, title: str):
        self.job, self._running = job, running
        running.append(job)
        self.display = ProgressDisplay(context, title)
        context.window_manager.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def _end(self, context):
        self.display.end(context)
        if self.job in self._running:
            self._running.remove(self.job)

    def timer_step(self, context, failed: str, cancelled: str = ""):
        """A job's modal TIMER event: one ``job.step()`` and its ``job.progress`` shown; when it is done,
        ``job.finish(op, context)``. An error stops the job (``job.cancel()``) and is reported under
        ``failed``; a ``Cancelled`` one (the job's own cancel) as ``cancelled``."""
        from ..addon.progress import Cancelled
        from .common import report_error
        try:
            done = self.job.step()
        except Exception as exc:
            self.job.cancel()
            self._end(context)
            if isinstance(exc, Cancelled) and cancelled:
                self.report({'INFO'}, cancelled)
                return {'CANCELLED'}
            return report_error(self, exc, failed)
        self.display.update(context, self.job.progress)
        if done:
            self._end(context)
            return self.job.finish(self, context)
        return {'RUNNING_MODAL'}
