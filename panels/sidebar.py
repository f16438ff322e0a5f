"""The "Mimic" tab of the 3D View sidebar: Source → Targets → Mapping → Calibrate → Filter → Bake.

The panels follow the workflow top to bottom and only draw settings; every action is an operator
(``operators/*_ops.py``), whose poll greys its button out while the step cannot run yet (Bake
without tracks or targets, Export without tracks, ...) and explains why in the tooltip.
"""
from pathlib import Path

import bpy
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
        layout.prop(s, "tracks_cache_dir")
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
            if t.declared_frames and t.declared_frames != t.frames:
                col.label(text=f"{t.frames} decoded, {t.declared_frames} declared by the container",
                          icon="INFO")
            if t.start_timecode:
                col.label(text=f"Starts at timecode {t.start_timecode}")
            lines = t.people.splitlines()
            faces = False
            for n, (line, pid) in enumerate(zip(lines[:6], t.people_ids)):   # main first; a Face of -1 follows them
                icon = state.thumbnail_icon(context.scene, pid.name)
                faces = faces or bool(icon)
                text = line + ("  (main)" if n == 0 else "")
                if icon:
                    row = col.row(align=True)
                    row.template_icon(icon_value=icon, scale=2.0)
                    row.label(text=text)
                else:
                    col.label(text=text, icon="USER" if n == 0 else "BLANK1")
            if len(lines) > 6:
                col.label(text=f"... and {len(lines) - 6} more (cli.py people TRACKS.json)", icon="BLANK1")
            if lines and not faces:
                col.operator("mimic.people_faces", icon="COMMUNITY")
            if not state.has_tracks(context.scene):
                col.label(text="Tracks file missing: track again", icon="ERROR")
        sub = _switched(layout, s, "use_timecode_start", "Timecode", text="Align to Timecode")
        sub.active = s.use_timecode_start and t.kind == "livelink"
        sub.prop(s, "timecode_start")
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
        if s.tracked.people_ids:
            layout.prop_search(item, "person", s.tracked, "people_ids", text="Person", icon="USER")
        row = layout.row()
        row.active = not item.person.strip()       # a Person comes first
        row.prop(item, "track_id", text="Face")
        if item.object is not None and item.object.type == "ARMATURE":
            layout.prop_search(item, "head_bone", item.object.data, "bones", text="Head Bone")
        layout.prop(item, "head_object")
        layout.prop(item, "method")
        if item.method == "cmlp":
            layout.prop(item, "primary")
        draw_method_options(layout, item)


LEARNED = ("exprgen", "cmlp")


def _landmark_source(record) -> str:
    if record is None:
        return "Landmarks: automatic (found when the library is built)"
    how = {"auto": "found automatically", "file": f"from {Path(record.get('file', 'a file')).name}",
           "manual": "set by hand"}.get(record["source"], record["source"])
    manual = f", {len(record['manual'])} set by hand" if record["manual"] and record["source"] != "manual" else ""
    return f"Landmarks: {how}{manual}"


def _draw_character(layout, obj, method: str, full: bool) -> None:
    """One character's box in the Character panel: landmarks, library (thumbnails), training."""
    from ..operators import api, character_ops, landmarks
    box = layout.box()
    box.label(text=f"{obj.name} ({method_class(method).label})",
              icon="OUTLINER_OB_MESH" if obj.type == "MESH" else "ERROR")
    if obj.type != "MESH":
        box.label(text="ExprGen and C-MLP need a mesh", icon="ERROR")
        return
    entry = character_ops.info(obj)
    library = entry.library if entry is not None else None
    try:
        record = landmarks.stored(obj)
        rows = landmarks.status(obj, library)
    except Exception as exc:                   # a broken custom property: say so, draw the buttons
        box.label(text=str(exc), icon="ERROR")
        record, rows = None, []
    col = box.column(align=True)
    col.label(text=_landmark_source(record), icon="EMPTY_AXIS")
    weak = set(landmarks.unreliable(rows))
    known = [r for r in rows if r[1] is not None]
    if known:
        col.label(text=f"{len(known) - len(weak & {r[0] for r in known})} of {len(rows)} reliable")
    for name, vertex, conf, how in rows if (full and known) else [r for r in rows if r[0] in weak and known]:
        line = col.row(align=True)
        line.alert = name in weak
        text = "missing" if vertex is None else f"{vertex}  " + ("set" if how == "manual" else
                                                                 "file" if how == "file" else
                                                                 f"{conf:.2f}" if conf is not None else "")
        line.label(text=name.replace("_", " "), icon="ERROR" if name in weak else "DOT")
        line.label(text=text)
    row = box.row(align=True)
    row.operator("mimic.landmarks_find", text="Find", icon="VIEWZOOM").object_name = obj.name
    row.operator_menu_enum("mimic.landmark_set", "landmark", text="Set Landmark", icon="VERTEXSEL")
    shown = bool(landmarks.markers(obj))
    op = row.operator("mimic.landmarks_show", text="", icon="HIDE_OFF" if not shown else "HIDE_ON",
                      depress=shown)
    op.object_name, op.show = obj.name, not shown
    row = box.row(align=True)
    row.operator("mimic.landmarks_load", text="Load File", icon="FILEBROWSER").object_name = obj.name
    row.operator("mimic.landmarks_save", text="Save File", icon="FILE_TICK").object_name = obj.name
    row.operator("mimic.landmarks_clear", text="", icon="X").object_name = obj.name
    try:
        declared = api.bone_ranges(obj)
    except Exception as exc:
        box.label(text=str(exc), icon="ERROR")
        declared = []
    col = box.column(align=True)
    for text in declared:
        col.label(text=text.split(":", 1)[1].replace("pose.bones", ""), icon="BONE_DATA")
    row = box.row(align=True)
    row.operator("mimic.bone_range_add", icon="ADD").object_name = obj.name
    if declared:
        row.operator("mimic.bone_ranges_clear", text="", icon="X").object_name = obj.name
    box.operator("mimic.library_build", icon="RENDER_STILL").object_name = obj.name
    if library is not None:
        col = box.column(align=True)
        how = "from the cache" if entry.cached else f"built in {entry.seconds:.1f} s"
        col.label(text=f"{library.pose_count} poses × {len(library.keys)} controls, {how}", icon="CHECKMARK")
        col.label(text=entry.path.name if entry.path else "")
        if entry.icons:
            grid = box.grid_flow(row_major=True, columns=4, even_columns=True, even_rows=True, align=True)
            for icon in entry.icons:
                grid.template_icon(icon_value=icon, scale=3.0)
    else:
        box.label(text="No pose library built in this session", icon="INFO")
    box.operator("mimic.character_train", icon="SHADERFX").object_name = obj.name
    rep = (entry.train.get("exprgen") or entry.train.get("cmlp")) if entry is not None and entry.train else None
    if rep:
        col = box.column(align=True)
        loss = rep.get("validation_loss")
        col.label(text=("Model from the cache" if rep.get("cached") else "Model trained") +
                  (f", validation loss {loss:.3f}" if isinstance(loss, float) else ""), icon="CHECKMARK")


def _draw_cyclegan(layout, settings, item) -> None:
    """A cyclegan target's box: its model folder and the training button (Esc stops it early)."""
    obj = item.object
    box = layout.box()
    box.label(text=f"{obj.name} (CycleGAN)", icon="OUTLINER_OB_MESH" if obj.type == "MESH" else "ERROR")
    from ..addon.methods.cyclegan.model import missing_files
    folder = bpy.path.abspath(item.options.cyclegan.model) if item.options.cyclegan.model else ""
    missing = missing_files(folder) if folder else []
    ready = bool(folder) and not missing
    box.label(text=f"Model: {Path(folder).name}" if ready else
              (f"Model: not a finished model ({', '.join(missing)} missing)" if folder else "No model yet: train one"),
              icon="CHECKMARK" if ready else "INFO")
    row = box.row(align=True)
    row.prop(settings, "cyclegan_minutes")
    op = row.operator("mimic.cyclegan_train", icon="SHADERFX")
    op.object_name, op.minutes = obj.name, settings.cyclegan_minutes
    box.label(text="Needs the development checkout and a Python with torch", icon="INFO")


class MIMIC_PT_character(_MimicPanel, Panel):
    """The learned methods' per-character set-up: landmarks, pose library, training (ExprGen / C-MLP)."""
    bl_idname = "MIMIC_PT_character"
    bl_label = "Character"

    @classmethod
    def poll(cls, context):
        if not super().poll(context):
            return False
        item = active_target(context.scene)
        return item is not None and item.object is not None and (item.method in LEARNED or item.method == "cyclegan")

    def draw(self, context):
        s = context.scene.mimic
        layout = self.layout
        item = active_target(context.scene)
        if item is not None and item.object is not None and item.method == "cyclegan":
            _draw_cyclegan(layout, s, item)
            return
        if item is None or item.object is None or item.method not in LEARNED:
            layout.label(text="Choose ExprGen or C-MLP for a target", icon="INFO")
            return
        primary = item.object if item.method == "exprgen" else item.primary
        if primary is None:
            layout.label(text="Choose this C-MLP target's primary character", icon="ERROR")
            _draw_character(layout, item.object, item.method, True)
            return
        p_item = next((t for t in s.targets if t.object == primary), None)
        _draw_character(layout, primary, p_item.method if p_item is not None else "exprgen",
                        item.object == primary)
        secondaries = [t for t in s.targets if t.method == "cmlp" and t.object is not None and t.primary == primary]
        if secondaries:
            col = layout.column()
            col.label(text=f"Secondaries of {primary.name} (C-MLP)", icon="LINKED")
            split = col.split(factor=0.05)
            split.label(text="")
            sub = split.column()
            for t in secondaries:
                _draw_character(sub, t.object, "cmlp", t == item)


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
        if len(item.mirrored):
            col.label(text=f"Matched by side, not name ({len(item.mirrored)}):", icon="MOD_MIRROR")
            for note in item.mirrored[:LISTED]:
                col.label(text=short_name(note.name, obj_name), icon="BLANK1")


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
        row = col.row()
        row.active = s.tracked.kind == "video"
        row.prop(s, "add_audio")
        col.prop(s, "take_name")
        col.prop(s, "replace_take")
        layout.operator("mimic.bake", icon="KEYINGSET")
        if s.status:
            box = layout.box()
            col = box.column(align=True)
            for i, part in enumerate(s.status.split("; ")):
                col.label(text=part, icon="INFO" if i == 0 else "BLANK1")


CLASSES = (MIMIC_PT_source, MIMIC_PT_targets, MIMIC_PT_character, MIMIC_PT_mapping, MIMIC_PT_calibrate, MIMIC_PT_filter,
           MIMIC_PT_bake)
