"""A tracked video's sound in the scene: a sound strip in the sequencer, so playback shows lip sync.

The strip starts at the scene frame where the clip's first frame was keyed (the scene's start frame
plus the bake's frame offset; a fractional start becomes the next whole frame with the sound's first
fraction of a frame skipped through ``sound_offset``). Re-baking the same clip moves its strip instead of adding another.
A file without an audio stream (a silent video, an image) is refused with ``NoAudioError``; nothing
stays behind in the scene or in ``bpy.data.sounds``.
"""
from __future__ import annotations

import math
from pathlib import Path

import bpy

from ..addon.errors import InputError
from .scene_data import scene_fps

STRIP_PREFIX = "Mimic Audio"


class NoAudioError(InputError):
    """The source has no audio stream Blender can read."""


def _strips(editor):
    return editor.strips if hasattr(editor, "strips") else editor.sequences      # 4.4+: strips


def _all_strips(editor):
    return editor.strips_all if hasattr(editor, "strips_all") else editor.sequences_all


def _same_file(a: str, b: str) -> bool:
    try:
        return Path(bpy.path.abspath(a)).resolve() == Path(b).resolve()
    except (OSError, ValueError):
        return False


def existing_strip(scene, path):
    """The sound strip of ``path`` that Mimic added to ``scene`` before (None if none)."""
    editor = scene.sequence_editor
    if editor is None:
        return None
    for strip in _all_strips(editor):
        if strip.type == "SOUND" and strip.name.startswith(STRIP_PREFIX) and strip.sound is not None \
                and _same_file(strip.sound.filepath, str(path)):
            return strip
    return None


def _free_channel(editor) -> int:
    used = {s.channel for s in _all_strips(editor)}
    return next(c for c in range(1, 129) if c not in used)


def add_audio(path, scene=None, frame_start: float | None = None) -> dict:
    """Put ``path``'s audio into ``scene``'s sequencer as a sound strip starting at ``frame_start``
    (default: the scene's start frame). Returns ``{"strip", "frame_start", "channel", "samplerate",
    "channels", "replaced"}``; raises ``NoAudioError`` when the file has no audio stream and
    ``InputError`` when it does not exist."""
    scene = scene or bpy.context.scene
    path = Path(path)
    if not path.is_file():
        raise InputError(f"cannot add audio: {path} not found")
    start = float(scene.frame_start if frame_start is None else frame_start)
    strip = existing_strip(scene, path)
    replaced = strip is not None
    if strip is None:
        editor = scene.sequence_editor or scene.sequence_editor_create()
        strip = _strips(editor).new_sound(f"{STRIP_PREFIX} {path.stem}", str(path), _free_channel(editor),
                                          int(round(start)))
        sound = strip.sound
        if sound is None or sound.samplerate <= 0 or sound.channels == "INVALID":
            _strips(editor).remove(strip)
            if sound is not None and sound.users == 0:
                bpy.data.sounds.remove(sound)
            raise NoAudioError(f"{path.name} has no audio stream: no sound strip added")
    # strips start on whole frames: a fractional start skips the first part of a frame of sound instead
    whole = math.ceil(start - 1e-9)
    strip.frame_start = whole
    strip.sound_offset = (whole - start) / scene_fps(scene)
    return {"strip": strip.name, "frame_start": start, "channel": strip.channel,
            "samplerate": strip.sound.samplerate, "channels": strip.sound.channels, "replaced": replaced}


def wants_audio(tracks) -> bool:
    """Whether the tracks come from a video file that still exists (the default for adding audio)."""
    return getattr(tracks, "kind", "") == "video" and bool(tracks.source) and Path(tracks.source).is_file()


__all__ = ["add_audio", "existing_strip", "wants_audio", "NoAudioError", "STRIP_PREFIX"]
