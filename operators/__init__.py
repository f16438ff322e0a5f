"""Blender operators: the thin layer translating between Blender data and the bpy-free core.

The retargeting operators (import Live Link CSV, track, calibrate, bake) arrive with the
Blender-extension issue; until then the extension registers no classes.
"""

CLASSES: tuple = ()


def register():
    import bpy
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    import bpy
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
