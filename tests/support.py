"""Helpers shared by the tests (importable as ``support``; pytest puts tests/ on sys.path)."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
MEDIA = SHARED / "media"


def need(path: Path, what: str) -> Path:
    """Return ``path`` if it exists; otherwise skip (or fail under CI=true) naming what is missing."""
    if path.exists():
        return path
    message = f"{path} not found: {what}"
    if os.environ.get("CI") == "true":
        pytest.fail(message + " (required when CI=true)")
    pytest.skip(message)


def open_blend(path: Path):
    """Open a .blend file in the bpy module (the shared characters are read, never written)."""
    import bpy
    bpy.ops.wm.open_mainfile(filepath=str(path))
