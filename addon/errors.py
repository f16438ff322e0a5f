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


def read_json(path, what: str):
    """Parse the JSON file ``path``; a missing or unreadable file raises ``InputError`` naming ``what``."""
    import json
    from pathlib import Path

    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{what} not found: {path}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path} is not a {what} ({exc})") from None
