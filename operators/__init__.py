"""Blender operators: the thin layer translating between Blender data and the bpy-free core.

``api`` (the Python API), ``scene_data`` and ``bake`` serve scripts and the CLI too; the UI's
operators live in ``*_ops.py`` and its settings in ``properties.py``. Submodules are imported
on ``register()`` only, so ``mimic.api`` does not load the UI.
"""
from .registration import register_modules

# registration order: property groups first (the settings need the row and target groups)
MODULES = ("properties", "track_ops", "io_ops", "target_ops", "mapping_ops", "calibrate_ops",
           "bake_ops", "preview_ops", "character_ops", "cyclegan_ops")
CLASSES: tuple = ()
_unregister_classes = None


def register():
    global CLASSES, _unregister_classes
    CLASSES, _unregister_classes = register_modules(__package__, MODULES)
    from . import properties
    properties.attach()


def unregister():
    from . import character_ops, cyclegan_ops, properties, state, track_ops
    track_ops.cancel_running()
    cyclegan_ops.stop_all()
    character_ops.release()
    state.forget_all()          # the module stays loaded: free the cached tracks (~100 MB for 10 minutes)
    properties.detach()
    if _unregister_classes is not None:
        _unregister_classes()
