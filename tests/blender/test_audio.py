"""A video's sound goes into the scene as a sound strip where the keys start (issue 12): the API, the
sidebar's Add Audio option and the CLI's --audio / --no-audio; a silent video adds nothing."""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from support import MEDIA, ROOT, SHARED, need  # noqa: E402

import mimic  # noqa: E402


def obama() -> Path:
    return need(MEDIA / "obama.mp4", "the shared obama clip")


def sound_strips(scene):
    editor = scene.sequence_editor
    return [s for s in editor.strips_all if s.type == "SOUND"] if editor else []


@pytest.fixture
def silent_video(tmp_path) -> Path:
    """An mp4 with a video stream only (OpenCV writes no audio)."""
    import cv2
    path = tmp_path / "silent.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 25, (64, 48))
    for i in range(10):
        writer.write(np.full((48, 64, 3), i * 20, np.uint8))
    writer.release()
    return path


def test_add_audio_places_the_clip_sound_and_moves_it_on_readding():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 25, 1.0
    scene.frame_start = 5
    added = mimic.api.add_audio(obama(), scene)
    assert added["frame_start"] == 5.0 and added["samplerate"] == 44100 and not added["replaced"]
    (strip,) = sound_strips(scene)
    assert strip.frame_start == 5.0
    # obama.mp4's sound lasts as long as its 55 decoded frames at 25 fps (2.2 s)
    assert abs(strip.frame_final_duration - 55) <= 1
    again = mimic.api.add_audio(obama(), scene, frame_start=12.5)
    assert again["replaced"] and again["strip"] == added["strip"]
    (strip,) = sound_strips(scene)
    # whole-frame strip start; the half frame of sound before frame 13 is skipped (0.5 / 25 s)
    assert strip.frame_start == 13 and strip.sound_offset == pytest.approx(0.02)


def test_hamilton_clip_has_audio():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    path = need(MEDIA / "short_hamilton_clip.mp4", "the shared hamilton clip")
    added = mimic.api.add_audio(path)
    assert added["samplerate"] == 44100 and added["channels"] == "STEREO"


def test_silent_video_adds_nothing(silent_video):
    from mimic.operators.audio import NoAudioError
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    sounds = len(bpy.data.sounds)
    with pytest.raises(NoAudioError, match="no audio stream"):
        mimic.api.add_audio(silent_video, scene)
    assert sound_strips(scene) == [] and len(bpy.data.sounds) == sounds
    with pytest.raises(mimic.api.InputError, match="not found"):
        mimic.api.add_audio(silent_video.with_name("missing.mp4"), scene)


def test_retarget_with_audio_starts_the_strip_with_the_keys(obama_tracks):
    bpy.ops.wm.open_mainfile(filepath=str(need(SHARED / "characters" / "koala.blend", "the shared koala")))
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 25, 1.0
    report = mimic.api.retarget(obama_tracks, "koala", frame_offset=10, audio=True)
    (strip,) = sound_strips(scene)
    assert report["audio"]["strip"] == strip.name
    assert strip.frame_start == scene.frame_start + 10
    assert "audio" not in mimic.api.retarget(obama_tracks, "koala")      # off unless asked


def test_sidebar_bake_adds_audio_by_default():
    from test_blender_ui import ready_to_bake, synthetic_tracks, with_tracks
    from mimic.operators import state
    bpy.ops.wm.read_factory_settings(use_empty=True)
    mimic.register()
    try:
        scene = bpy.context.scene
        assert scene.mimic.add_audio is True
        ready_to_bake(scene)
        with_tracks(scene, synthetic_tracks(source=str(obama())))
        scene.mimic.frame_offset = 3
        assert bpy.ops.mimic.bake() == {"FINISHED"}
        (strip,) = sound_strips(scene)
        assert strip.frame_start == scene.frame_start + 3
        assert "audio from frame 4" in scene.mimic.status
        assert bpy.ops.mimic.bake() == {"FINISHED"}         # a re-bake moves it, never piles up
        assert len(sound_strips(scene)) == 1
        scene.sequence_editor_clear()
        scene.mimic.add_audio = False
        assert bpy.ops.mimic.bake() == {"FINISHED"}
        assert sound_strips(scene) == []
    finally:
        mimic.unregister()
        state.forget_all()


def _cli(*args):
    return subprocess.run([sys.executable, str(ROOT / "cli.py"), *args], capture_output=True, text=True, timeout=300)


def _strips_in(blend: Path) -> list[tuple[str, float]]:
    code = ("import bpy, json; bpy.ops.wm.open_mainfile(filepath=%r); e = bpy.context.scene.sequence_editor; "
            "print(json.dumps([[s.sound.filepath, s.frame_start] for s in (e.strips_all if e else []) "
            "if s.type == 'SOUND']))" % str(blend))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_cli_audio_default_on_and_no_audio(tmp_path, obama_tracks, silent_video):
    from mimic.addon import save_tracks
    koala = need(SHARED / "characters" / "koala.blend", "the shared koala")
    tracks_file = tmp_path / "obama.json"
    save_tracks(obama_tracks, tracks_file)
    common = ["retarget", "--blend", str(koala), "--tracks", str(tracks_file), "--target", "koala"]
    proc = _cli(*common, "--frame-offset", "7", "--out", str(tmp_path / "a.blend"), "--report", str(tmp_path / "r.json"))
    assert proc.returncode == 0, proc.stderr
    strips = _strips_in(tmp_path / "a.blend")
    assert len(strips) == 1 and Path(strips[0][0]).name == "obama.mp4" and strips[0][1] == 1 + 7
    assert json.loads((tmp_path / "r.json").read_text())["audio"]["frame_start"] == 8
    proc = _cli(*common, "--no-audio", "--out", str(tmp_path / "b.blend"))
    assert proc.returncode == 0, proc.stderr
    assert _strips_in(tmp_path / "b.blend") == []
    # a video without sound: --audio warns, still bakes
    save_tracks(dataclasses.replace(obama_tracks, source=str(silent_video)), tmp_path / "silent.json")
    proc = _cli("retarget", "--blend", str(koala), "--tracks", str(tmp_path / "silent.json"), "--target",
                "koala", "--audio", "--out", str(tmp_path / "c.blend"))
    assert proc.returncode == 0, proc.stderr
    assert "warning: --audio: silent.mp4 has no audio stream" in proc.stderr
    assert _strips_in(tmp_path / "c.blend") == []
