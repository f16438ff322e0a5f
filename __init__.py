"""Mimic: retarget filmed facial performances onto Blender characters (extension entry point).

Only ``register``/``unregister`` live here; the bpy-free core is in ``addon/``, the Blender
layer in ``operators/`` and ``panels/``. Importing this package does not import bpy.
"""


def register():
    from . import operators, panels
    operators.register()
    panels.register()


def unregister():
    from . import operators, panels
    panels.unregister()
    operators.unregister()
