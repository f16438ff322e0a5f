"""Registering the classes of a package's submodules with Blender (``operators/`` and ``panels/``).

The submodules are imported here, on ``register()``, not when the package is imported: so
``mimic.api`` does not load the UI, and nothing imports bpy before Blender registers the add-on.
"""
import importlib
from typing import Callable


def register_modules(package: str, names) -> tuple[tuple, Callable[[], None]]:
    """Import submodules ``names`` of ``package`` and register their ``CLASSES``, in that order.

    Returns (the registered classes, the function that unregisters them in reverse order).
    """
    import bpy
    classes = tuple(cls for name in names for cls in importlib.import_module(f".{name}", package).CLASSES)
    register_classes, unregister_classes = bpy.utils.register_classes_factory(classes)
    register_classes()
    return classes, unregister_classes
