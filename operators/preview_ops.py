"""``mimic.preview_frame``: the source frame under the playhead with its tracked landmarks.

The scene frame is mapped to a clip frame the way the bake places keys (range start, frame
offset, scene fps), the frame is read and drawn by the bpy-free ``addon/io/preview.py``, and the
result goes into the image datablock "Mimic Preview", shown in every visible Image Editor.
"""
from __future__ import annotations

import bpy
from bpy.types import Operator

from ..addon.retarget import cliprange
from ..addon.io import preview
from ..addon.errors import InputError, MimicError
from . import state
from .common import NeedsTracks, report_error
from .scene_data import scene_fps

IMAGE_NAME = "Mimic Preview"


def preview_image(width: int, height: int) -> bpy.types.Image:
    """The "Mimic Preview" image, created or resized to ``width`` x ``height``."""
    img = bpy.data.images.get(IMAGE_NAME)
    if img is not None and tuple(img.size) != (width, height):
        if img.source == "GENERATED":
            img.generated_width, img.generated_height = width, height
        else:
            img.scale(width, height)
    if img is None:
        img = bpy.data.images.new(IMAGE_NAME, width, height, alpha=True)
    return img


def show_in_image_editors(context, img) -> int:
    shown = 0
    screen = getattr(context, "screen", None)
    for area in (screen.areas if screen is not None else ()):
        if area.type == "IMAGE_EDITOR":
            area.spaces.active.image = img
            area.tag_redraw()
            shown += 1
    return shown


def render_preview(scene) -> tuple[bpy.types.Image, int, int]:
    """(image, clip frame, faces drawn) for the scene's current frame."""
    s = scene.mimic
    tracks = state.current_tracks(scene)
    if tracks.kind == "livelink":
        raise InputError("a Live Link take has no video frames to preview")
    start = s.range_start if s.use_range else 0
    start = min(start, max(tracks.frame_count - 1, 0))
    index = cliprange.clip_frame(tracks.times, scene.frame_current, scene_fps(scene), scene.frame_start,
                                 s.frame_offset, start)
    if index is None:
        raise InputError(f"scene frame {scene.frame_current} is outside the clip (it starts at scene frame "
                         f"{scene.frame_start + s.frame_offset})")
    image = preview.read_frame(tracks.source, index)
    faces = 0
    for track in tracks.tracks:
        at = (track.frames == index).nonzero()[0]
        if len(at):
            image = preview.draw_landmarks(image, track.landmarks[at[0]], track.box[at[0]])
            faces += 1
    h, w = image.shape[:2]
    img = preview_image(w, h)
    img.pixels.foreach_set(preview.to_rgba_pixels(image))
    img.update()
    return img, index, faces


class MIMIC_OT_preview_frame(NeedsTracks, Operator):
    """Show the source frame under the playhead with the tracked landmarks (image "Mimic Preview")"""
    bl_idname = "mimic.preview_frame"
    bl_label = "Preview Frame"
    bl_options = {'REGISTER'}

    def execute(self, context):
        try:
            img, index, faces = render_preview(context.scene)
        except MimicError as exc:
            return report_error(self, exc)
        where = "" if show_in_image_editors(context, img) else f"; open an Image Editor to see '{IMAGE_NAME}'"
        self.report({'INFO'} if faces else {'WARNING'},
                    f"Clip frame {index}: {faces} face{'s' if faces != 1 else ''} tracked{where}")
        return {'FINISHED'}


CLASSES = (MIMIC_OT_preview_frame,)
