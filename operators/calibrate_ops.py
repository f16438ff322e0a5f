"""``mimic.calibrate``: find (Auto) or check (Frame) the actor's neutral frame and show it.

The neutral frame's coefficients are subtracted at bake time (``addon/retarget/calibration.py``). Auto
picks the most neutral frame of the whole clip for the active target's track (the same frame the
bake picks); Frame checks that the chosen frame has a face. Either way the frame number goes to
``calibration_frame`` and, when the frame is inside the baked range, the playhead moves there so
Preview shows it.
"""
import math

from bpy.props import BoolProperty
from bpy.types import Operator

from ..addon.retarget import calibration, cliprange
from ..addon.errors import InputError, MimicError
from . import state
from .common import refuse, report_error, report_status, tracks_ready
from .properties import active_track_id
from .scene_data import scene_fps


def neutral_frame(scene) -> tuple[int, int]:
    """(clip frame, track id) of the neutral frame the settings ask for."""
    s = scene.mimic
    tracks = state.current_tracks(scene)
    track = state.track_for(tracks, active_track_id(scene))
    dense = tracks.dense(track)
    if s.calibration_mode == "AUTO":
        return calibration.auto_neutral_frame(dense["coefficients"], dense["present"]), track.id
    frame = int(s.calibration_frame)
    if not 0 <= frame < tracks.frame_count:
        raise InputError(f"neutral frame {frame} is outside the clip (frames 0 to {tracks.frame_count - 1})")
    if not dense["present"][frame]:
        raise InputError(f"frame {frame} has no tracked face (track {track.id}): choose another neutral frame")
    return frame, track.id


def scene_frame_of(scene, clip_frame: int) -> int | None:
    """The scene frame showing ``clip_frame`` in the bake, None outside the baked range."""
    s = scene.mimic
    tracks = state.current_tracks(scene)
    start, end = cliprange.resolve(tracks.frame_count, s.range_start if s.use_range else 0,
                                   s.range_end if s.use_range else None)
    if not start <= clip_frame <= end:
        return None
    f = scene.frame_start + s.frame_offset + (tracks.times[clip_frame] - tracks.times[start]) * scene_fps(scene)
    return int(math.floor(f + 0.5))


class MIMIC_OT_calibrate(Operator):
    """Find the most neutral frame (Auto) or check the chosen one (Frame), and go to it"""
    bl_idname = "mimic.calibrate"
    bl_label = "Find Neutral Frame"
    bl_options = {'REGISTER'}

    show: BoolProperty(name="Go to Frame", default=True, description="Move the playhead to the neutral frame")

    @classmethod
    def poll(cls, context):
        if not tracks_ready(cls, context):
            return False
        if context.scene.mimic.calibration_mode == "NONE":
            return refuse(cls, "Calibration is off: choose Auto or Frame")
        return True

    def execute(self, context):
        scene = context.scene
        s = scene.mimic
        try:
            frame, track_id = neutral_frame(scene)
            at = scene_frame_of(scene, frame)
        except MimicError as exc:
            return report_error(self, exc)
        s.calibration_frame = frame
        how = "most neutral frame" if s.calibration_mode == "AUTO" else "chosen frame"
        line = f"Neutral frame: clip frame {frame} ({how} of track {track_id})"
        if at is not None:
            line += f", scene frame {at}"
            if self.show:
                scene.frame_set(at)
        else:
            line += " (outside the baked range)"
        return report_status(self, context, line)


CLASSES = (MIMIC_OT_calibrate,)
