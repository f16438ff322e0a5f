"""The "Mimic" tab of the 3D View sidebar: Source → Targets → Mapping → Calibrate → Filter → Bake.

The panels follow the workflow top to bottom and only draw settings; every action is an operator
(``operators/*_ops.py``), whose poll greys its button out while the step cannot run yet (Bake
without tracks or targets, Export without tracks, ...) and explains why in the tooltip.
"""
from pathlib import Path

from bpy.types import Panel

from ..operators import state
from ..operators.convert import short_name
from ..operators.properties import REGIONS, active_target
from ..operators.track_ops import is_image_source
from ..addon.retarget.core import method_class

LISTED = 8


class _MimicPanel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Mimic"

    @classmethod
    def poll(cls, context):
        return getattr(context.scene, "mimic", None) is not None


def _property_split(layout):
    """``layout`` with labels left of the values (and no keyframe dots), as Blender's own panels."""
    layout.use_property_split = True
    layout.use_property_decorate = False
    return layout


def _switched(layout, data, switch: str, heading: str, text: str = ""):
    """A heading with ``data``'s checkbox ``switch``; returns the column below it, greyed out while off."""
    col = layout.column(heading=heading)
    col.prop(data, switch, text=text)
    sub = col.column(align=True)
    sub.active = getattr(data, switch)
    return sub


def _names(items, obj_name: str) -> str:
    names = [short_name(i.name, obj_name) for i in items]
    more = f" +{len(names) - LISTED}" if len(names) > LISTED else ""
    return ", ".join(names[:LISTED]) + more


class MIMIC_PT_source(_MimicPanel, Panel):
    bl_idname = "MIMIC_PT_source"
    bl_label = "Source"

    def draw(self, context):
        s = context.scene.mimic
        layout = _property_split(self.layout)
        layout.prop(s, "source_path", text="Clip")
        row = layout.row()
        row.active = is_image_source(s.source_path)
        row.prop(s, "sequence_fps")
        layout.prop(s, "estimator")
        layout.operator("mimic.track", icon="TRACKING")
        row = layout.row(align=True)
        row.operator("mimic.import_livelink_csv", text="Import CSV", icon="IMPORT")
        row.operator("mimic.export_livelink_csv", text="Export CSV", icon="EXPORT")

        t = s.tracked
        box = layout.box()
        if not t.source:
            box.label(text="Nothing tracked yet", icon="INFO")
        else:
            col = box.column(align=True)
            col.label(text=Path(t.source).name, icon="FILE_MOVIE" if t.kind == "video" else "FILE")
            faces = f"{t.faces} face{'s' if t.faces != 1 else ''}" + (f" (ids {t.track_ids})" if t.faces > 1 else "")
            col.label(text=f"{t.frames} frames at {t.fps:g} fps, {faces}")
            if not state.has_tracks(context.scene):
                col.label(text="Tracks file missing: track again", icon="ERROR")
        sub = _switched(layout, s, "use_range", "Bake Range", text="Part of the Clip")
        sub.prop(s, "range_start")
        sub.prop(s, "range_end")
        layout.operator("mimic.preview_frame", icon="IMAGE_DATA")


class MIMIC_PT_targets(_MimicPanel, Panel):
    bl_idname = "MIMIC_PT_targets"
    bl_label = "Targets"

    def draw(self, context):
        s = context.scene.mimic
        layout = self.layout
        row = layout.row()
        row.template_list("MIMIC_UL_targets", "", s, "targets", s, "active_target", rows=3)
        col = row.column(align=True)
        col.operator("mimic.target_add", text="", icon="ADD")
        col.operator("mimic.target_remove", text="", icon="REMOVE")
        item = active_target(context.scene)
        if item is None:
            layout.label(text="Select a character's mesh or armature and click +", icon="INFO")
            return
        _property_split(layout)
        layout.prop(item, "object")
        layout.prop(item, "track_id", text="Face")
        if item.object is not None and item.object.type == "ARMATURE":
            layout.prop_search(item, "head_bone", item.object.data, "bones", text="Head Bone")
        layout.prop(item, "method")
        if item.method == "cmlp":
            layout.prop(item, "primary")
        draw_method_options(layout, item)


def draw_method_options(layout, item) -> None:
    """The target's method options, drawn from the method's own declaration (``Method.options``)."""
    group = getattr(item.options, item.method, None)
    if group is None:
        return
    for opt in method_class(item.method).options:
        if opt.ui:
            layout.prop(group, opt.name)


class MIMIC_PT_mapping(_MimicPanel, Panel):
    bl_idname = "MIMIC_PT_mapping"
    bl_label = "Mapping"

    def draw(self, context):
        layout = self.layout
        item = active_target(context.scene)
        if item is None or item.object is None:
            layout.label(text="Add a target first", icon="INFO")
            return
        obj_name = item.object.name
        row = layout.row(align=True)
        row.operator("mimic.automap", icon="LINKED")
        row.operator("mimic.mapping_preset_load", text="", icon="FILEBROWSER")
        row.operator("mimic.mapping_preset_save", text="", icon="FILE_TICK")
        if not len(item.rows):
            layout.label(text="No rows: Bake matches by name.", icon="INFO")
            layout.label(text="Click Auto-match to review and edit.")
            return
        row = layout.row()
        row.template_list("MIMIC_UL_mapping", "", item, "rows", item, "active_row", rows=6)
        col = row.column(align=True)
        col.operator("mimic.mapping_row_add", text="", icon="ADD")
        col.operator("mimic.mapping_row_remove", text="", icon="REMOVE")
        if 0 <= item.active_row < len(item.rows):
            r = item.rows[item.active_row]
            col = _property_split(layout.box().column())
            col.prop(r, "source")
            col.prop(r, "target")
            col.prop(r, "gain")
            col.prop(r, "offset")
            for flag, value in (("use_clamp_min", "clamp_min"), ("use_clamp_max", "clamp_max")):
                line = col.row(heading="Clamp Min" if flag == "use_clamp_min" else "Clamp Max")
                line.prop(r, flag, text="")
                sub = line.row()
                sub.active = getattr(r, flag)
                sub.prop(r, value, text="")
            col.prop(r, "invert")
            col.prop(r, "enabled")
        col = layout.column(align=True)
        if len(item.unmatched_targets):
            col.label(text=f"Unmatched controls ({len(item.unmatched_targets)}):", icon="ERROR")
            col.label(text=_names(item.unmatched_targets, obj_name))
        else:
            col.label(text="Every control is driven", icon="CHECKMARK")
        if len(item.unmatched_sources):
            col.label(text=f"{len(item.unmatched_sources)} tracked channels unused")


class MIMIC_PT_calibrate(_MimicPanel, Panel):
    bl_idname = "MIMIC_PT_calibrate"
    bl_label = "Calibrate"

    def draw(self, context):
        s = context.scene.mimic
        layout = self.layout
        layout.row().prop(s, "calibration_mode", expand=True)
        row = layout.row(align=True)
        sub = row.row(align=True)
        sub.active = s.calibration_mode == "FRAME"
        sub.prop(s, "calibration_frame")
        row.operator("mimic.calibrate", text="", icon="VIEWZOOM")
        col = layout.column(align=True)
        col.label(text="Expressiveness")
        for region in REGIONS:
            col.prop(s, region, slider=True)


class MIMIC_PT_filter(_MimicPanel, Panel):
    bl_idname = "MIMIC_PT_filter"
    bl_label = "Filter"

    def draw(self, context):
        s = context.scene.mimic
        layout = _property_split(self.layout)
        layout.prop(s, "filter")
        row = layout.row()
        row.enabled = s.filter != "none"
        row.prop(s, "filter_strength", slider=True)
        _switched(layout, s, "use_reduce", "Reduce Keys").prop(s, "reduce_tolerance")


class MIMIC_PT_bake(_MimicPanel, Panel):
    bl_idname = "MIMIC_PT_bake"
    bl_label = "Bake"

    def draw(self, context):
        s = context.scene.mimic
        layout = self.layout
        col = _property_split(layout.column())
        col.prop(s, "frame_offset")
        scene = context.scene
        col.label(text=f"Clip starts at scene frame {scene.frame_start + s.frame_offset}")
        layout.operator("mimic.bake", icon="KEYINGSET")
        if s.status:
            box = layout.box()
            col = box.column(align=True)
            for i, part in enumerate(s.status.split("; ")):
                col.label(text=part, icon="INFO" if i == 0 else "BLANK1")


CLASSES = (MIMIC_PT_source, MIMIC_PT_targets, MIMIC_PT_mapping, MIMIC_PT_calibrate, MIMIC_PT_filter,
           MIMIC_PT_bake)
