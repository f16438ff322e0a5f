"""Blender UI: the 3D View sidebar tab "Mimic" (``sidebar.py``) and its lists (``lists.py``).

Submodules are imported on ``register()`` only (they need bpy).
"""
from ..operators.registration import register_modules

MODULES = ("lists", "sidebar")
CLASSES: tuple = ()
_unregister_classes = None


def register():
    global CLASSES, _unregister_classes
    CLASSES, _unregister_classes = register_modules(__package__, MODULES)


def unregister():
    if _unregister_classes is not None:
        _unregister_classes()
