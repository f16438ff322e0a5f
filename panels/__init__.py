"""Blender UI: the 3D View sidebar tab "Mimic" (``sidebar.py``) and its lists (``lists.py``).

Submodules are imported on ``register()`` only (they need bpy).
"""
import importlib

MODULES = ("lists", "sidebar")
CLASSES: tuple = ()
_unregister_classes = None


def register():
    import bpy
    global CLASSES, _unregister_classes
    CLASSES = tuple(cls for name in MODULES for cls in importlib.import_module(f".{name}", __package__).CLASSES)
    register_classes, _unregister_classes = bpy.utils.register_classes_factory(CLASSES)
    register_classes()


def unregister():
    if _unregister_classes is not None:
        _unregister_classes()
