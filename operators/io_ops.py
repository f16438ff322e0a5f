"""Live Link Face CSV import and export of a track (``mimic.import_livelink_csv`` / ``export_livelink_csv``).

An imported take becomes the scene's current tracks (one face, no landmarks: the CSV has none),
exactly as if it had been tracked; an export writes one track of the current tracks in the
layout Live Link Face itself writes (``addon/livelink.py``).
"""
from pathlib import Path

from bpy.props import FloatProperty, IntProperty, StringProperty
from bpy.types import Operator
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ..addon import livelink
from ..addon.errors import MimicError
from . import api, state
from .progress_ui import redraw_sidebar


class MIMIC_OT_import_livelink_csv(Operator, ImportHelper):
    """Use a Live Link Face CSV take as the tracked performance"""
    bl_idname = "mimic.import_livelink_csv"
    bl_label = "Import Live Link CSV"
    bl_options = {'REGISTER'}

    filename_ext = ".csv"
    filter_glob: StringProperty(default="*.csv", options={'HIDDEN'})
    fps: FloatProperty(name="FPS", default=0.0, min=0.0, max=1000.0,
                       description="Frame rate of the take (0: read it from the timecodes)")

    def execute(self, context):
        path = self.filepath
        try:
            tracks = api.load_tracks(path, fps=self.fps or None)
        except MimicError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        name = Path(path).name
        if not tracks.tracks:
            self.report({'ERROR'}, f"'{name}' has no frame with face values ({tracks.frame_count} rows)")
            return {'CANCELLED'}
        state.remember(context.scene, tracks, saved_path=path, key=state.key_for(path))
        line = f"Imported {tracks.frame_count} frames at {tracks.fps:g} fps from '{name}'"
        context.scene.mimic.status = line
        self.report({'INFO'}, line)
        redraw_sidebar(context)
        return {'FINISHED'}


class MIMIC_OT_export_livelink_csv(Operator, ExportHelper):
    """Write one tracked face as a Live Link Face CSV"""
    bl_idname = "mimic.export_livelink_csv"
    bl_label = "Export Live Link CSV"
    bl_options = {'REGISTER'}

    filename_ext = ".csv"
    filter_glob: StringProperty(default="*.csv", options={'HIDDEN'})
    track: IntProperty(name="Track", default=-1, min=-1,
                       description="Tracked face to write (-1: the active target's, else the main face)")

    @classmethod
    def poll(cls, context):
        if not state.has_tracks(context.scene):
            cls.poll_message_set("Track a clip first")
            return False
        return True

    def invoke(self, context, event):
        if not self.filepath:
            source = Path(context.scene.mimic.tracked.source)
            self.filepath = str(source.with_name(f"{source.stem}_track.csv"))
        return ExportHelper.invoke(self, context, event)

    def execute(self, context):
        from .properties import active_target
        try:
            tracks = state.current_tracks(context.scene)
            track_id = self.track
            if track_id < 0:
                item = active_target(context.scene)
                track_id = item.track_id if item is not None else -1
            track = state.track_for(tracks, track_id)
            livelink.write_track_csv(self.filepath, tracks.fps, tracks.dense(track))
        except MimicError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Wrote track {track.id} ({tracks.frame_count} frames) to '{Path(self.filepath).name}'")
        return {'FINISHED'}


CLASSES = (MIMIC_OT_import_livelink_csv, MIMIC_OT_export_livelink_csv)
