"""Blender operators: the thin layer translating between Blender data and the bpy-free core.

``api`` (the Python API), ``scene_data`` and ``bake`` serve scripts and the CLI too; the UI's
operators live in ``*_ops.py`` and its settings in ``properties.py``. Submodules are imported
on ``register()`` only, so ``mimic.api`` does not load the UI.
"""
import importlib

# registration order: property groups first (the settings need the row and target groups)
MODULES = ("properties", "track_ops", "io_ops", "target_ops", "mapping_ops", "calibrate_ops",
           "bake_ops", "preview_ops")
CLASSES: tuple = ()
_unregister_classes = None


def _modules():
    return [importlib.import_module(f".{name}", __package__) for name in MODULES]


def register():
    import bpy
    global CLASSES, _unregister_classes
    modules = _modules()
    CLASSES = tuple(cls for m in modules for cls in m.CLASSES)
    register_classes, _unregister_classes = bpy.utils.register_classes_factory(CLASSES)
    register_classes()
    modules[0].attach()


def unregister():
    from . import properties, track_ops
    track_ops.cancel_running()
    properties.detach()
    if _unregister_classes is not None:
        _unregister_classes()
