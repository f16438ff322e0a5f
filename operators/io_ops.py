"""Live Link Face CSV import and export of a track (``mimic.import_livelink_csv`` / ``export_livelink_csv``).

An imported take becomes the scene's current tracks (one face, no landmarks: the CSV has none),
exactly as if it had been tracked; an export writes one track of the current tracks in the
layout Live Link Face itself writes (``addon/io/livelink.py``).
"""
from pathlib import Path

from bpy.props import FloatProperty, IntProperty, StringProperty
from bpy.types import Operator
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ..addon.io import livelink
from ..addon.errors import MimicError
from . import api, state
from .common import NeedsTracks, chosen_file, report_error, report_status
from .properties import active_track_id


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
        try:
            path = chosen_file(self)
            tracks = api.load_tracks(path, fps=self.fps or None)
        except MimicError as exc:
            return report_error(self, exc)
        name = Path(path).name
        if not tracks.tracks:
            return report_error(self, f"'{name}' has no frame with face values ({tracks.frame_count} rows)")
        state.remember(context.scene, tracks, saved_path=path, key=state.key_for(path))
        return report_status(self, context, f"Imported {tracks.frame_count} frames at {tracks.fps:g} fps from '{name}'")


class MIMIC_OT_export_livelink_csv(NeedsTracks, Operator, ExportHelper):
    """Write one tracked face as a Live Link Face CSV"""
    bl_idname = "mimic.export_livelink_csv"
    bl_label = "Export Live Link CSV"
    bl_options = {'REGISTER'}

    filename_ext = ".csv"
    filter_glob: StringProperty(default="*.csv", options={'HIDDEN'})
    track: IntProperty(name="Track", default=-1, min=-1,
                       description="Tracked face to write (-1: the active target's, else the main face)")

    def invoke(self, context, event):
        if not self.filepath:
            source = Path(context.scene.mimic.tracked.source)
            self.filepath = str(source.with_name(f"{source.stem}_track.csv"))
        return ExportHelper.invoke(self, context, event)

    def execute(self, context):
        try:
            tracks = state.current_tracks(context.scene)
            track = state.track_for(tracks, self.track if self.track >= 0 else active_track_id(context.scene))
            path = chosen_file(self)
            livelink.write_track_csv(path, tracks.fps, tracks.dense(track))
        except MimicError as exc:
            return report_error(self, exc)
        self.report({'INFO'}, f"Wrote track {track.id} ({tracks.frame_count} frames) to '{Path(path).name}'")
        return {'FINISHED'}


CLASSES = (MIMIC_OT_import_livelink_csv, MIMIC_OT_export_livelink_csv)
