"""Blender UI: the 3D View sidebar tab "Mimic" (panels arrive with the Blender-extension issue)."""

CLASSES: tuple = ()


def register():
    import bpy
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    import bpy
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
