"""Load this folder as the package ``mimic`` when it is run as a script (``python cli.py``, pytest).

Inside Blender the extension is imported as ``bl_ext.<repo>.mimic`` and this is not needed.
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent


def ensure(name: str = "mimic"):
    """Import the repository root as package ``name`` (once) and return it."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "__init__.py",
                                                  submodule_search_locations=[str(ROOT)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module
