"""What the sidebar's operators share: their polls, the file a file browser gave them, how they end.

Polls grey a button out and say why in its tooltip (``refuse``); ``NeedsTracks`` / ``NeedsTarget``
are the polls of operators that need only tracks or only a target. ``chosen_file`` refuses a
file-browser operator's empty path (or a folder) with a plain message. An operator ends with
``report_status`` (the sidebar's status line and a report) or ``report_error`` (an error report,
nothing changed).
"""
from __future__ import annotations

import os
import traceback

from ..addon.errors import InputError, MimicError
from . import state
from .progress_ui import redraw_sidebar
from .properties import active_target


# ---- polls --------------------------------------------------------------------------------------

def refuse(cls, reason: str) -> bool:
    """A poll's False, with ``reason`` shown in the greyed-out button's tooltip."""
    cls.poll_message_set(reason)
    return False


def tracks_ready(cls, context, reason: str = "Track a clip first") -> bool:
    """Poll check: the scene has tracks (in memory or in their saved file)."""
    if getattr(context.scene, "mimic", None) is None or not state.has_tracks(context.scene):
        return refuse(cls, reason)
    return True


def target_ready(cls, context) -> bool:
    """Poll check: there is an active target and its object still exists."""
    item = active_target(context.scene)
    if item is None or item.object is None:
        return refuse(cls, "Add a target object first")
    return True


class NeedsTracks:
    """Operator mixin: greyed out until something is tracked."""

    @classmethod
    def poll(cls, context):
        return tracks_ready(cls, context)


class NeedsTarget:
    """Operator mixin: greyed out until the active target has an object."""

    @classmethod
    def poll(cls, context):
        return target_ready(cls, context)


# ---- file browser -------------------------------------------------------------------------------

def chosen_file(op) -> str:
    """``op.filepath`` of an Import/ExportHelper operator; ``InputError`` when no file was chosen.

    No file is an empty path or a folder (the file browser passes its folder when no file name
    was entered), which would otherwise fail as a confusing read or write error on the folder.
    """
    path = op.filepath
    if not path or not os.path.basename(path):
        raise InputError(f"no file chosen: choose a {op.filename_ext} file")
    if os.path.isdir(path):
        raise InputError(f"no file chosen ('{path}' is a folder): choose a {op.filename_ext} file")
    return path


# ---- how an operator ends -----------------------------------------------------------------------

def report_status(op, context, line: str, kind: str = 'INFO') -> set:
    """Show ``line`` as the sidebar's status line and report it (``kind``: INFO, WARNING); FINISHED."""
    context.scene.mimic.status = line
    op.report({kind}, line)
    redraw_sidebar(context)
    return {'FINISHED'}


def report_error(op, error: BaseException | str, unexpected: str = "Failed") -> set:
    """Report ``error`` and return CANCELLED.

    A message or a ``MimicError`` (written for users) is reported as it is; any other exception
    is a bug: its traceback goes to the console and the report reads ``"<unexpected>: <error>"``.
    """
    if isinstance(error, BaseException) and not isinstance(error, MimicError):
        traceback.print_exception(error)
        error = f"{unexpected}: {error}"
    op.report({'ERROR'}, str(error))
    return {'CANCELLED'}
