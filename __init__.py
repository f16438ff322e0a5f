"""Mimic: retarget filmed facial performances onto Blender characters (extension entry point).

Only ``register``/``unregister`` live here; the bpy-free core is in ``addon/``, the Blender
layer in ``operators/`` and ``panels/``. Importing this package does not import bpy.
"""


def __getattr__(name):
    """``mimic.api``: the Python API (operators/api.py), loaded on first use."""
    if name == "api":
        from .operators import api
        return api
    raise AttributeError(name)


def register():
    from . import operators, panels
    operators.register()
    panels.register()


def unregister():
    from . import operators, panels
    panels.unregister()
    operators.unregister()
