"""The sidebar's UI lists: the targets, and the active target's mapping rows."""
from bpy.types import UIList

from ..operators.convert import short_name
from ..operators.properties import face_of

TARGET_ICONS = {"MESH": "OUTLINER_OB_MESH", "ARMATURE": "OUTLINER_OB_ARMATURE"}


class MIMIC_UL_targets(UIList):
    """Targets: bake checkbox, object, the track it follows."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        obj = item.object
        row = layout.row(align=True)
        row.prop(item, "enabled", text="")
        if obj is None:
            row.label(text="(object deleted)", icon="ERROR")
            return
        row.label(text=obj.name, icon=TARGET_ICONS.get(obj.type, "OBJECT_DATA"))
        sub = row.row()
        sub.alignment = "RIGHT"
        face = face_of(item)
        sub.label(text=face if isinstance(face, str) else "main face" if face < 0 else f"face {face}")


class MIMIC_UL_mapping(UIList):
    """Mapping rows: enabled, source → target, gain (details of the active row below the list)."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        obj_name = data.object.name if data.object is not None else ""
        row = layout.row(align=True)
        row.prop(item, "enabled", text="")
        split = row.split(factor=0.45, align=True)
        split.label(text=item.source or "(no source)")
        right = split.row(align=True)
        right.label(text=short_name(item.target, obj_name) or "(no target)",
                    icon="ARROW_LEFTRIGHT" if item.invert else "FORWARD")
        right.prop(item, "gain", text="", emboss=False)

    def filter_items(self, context, data, propname):
        rows = getattr(data, propname)
        text = self.filter_name.lower()
        flags = [self.bitflag_filter_item] * len(rows)
        if text:
            flags = [self.bitflag_filter_item if text in r.source.lower() or text in r.target.lower() else 0
                     for r in rows]
        return flags, []


CLASSES = (MIMIC_UL_targets, MIMIC_UL_mapping)
