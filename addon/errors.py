"""Typed errors raised by the core, with messages written for users.

The CLI maps ``MimicError`` subclasses to exit code 2 and prints ``str(error)`` as its last
stderr line; the Blender layer shows the same text in the UI.
"""
from __future__ import annotations


class MimicError(Exception):
    """Base class: a problem with the user's input or environment, not a bug."""


class InputError(MimicError):
    """The input could not be read: missing file, not a video or image, no decodable frames."""


class OutputError(MimicError):
    """An output file or folder cannot be written."""


class NoFaceError(MimicError):
    """No face was found where one is required."""


class ModelError(MimicError):
    """A bundled model is missing or does not match its recorded hash."""
