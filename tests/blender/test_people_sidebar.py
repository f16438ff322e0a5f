"""The sidebar's people (real bpy, synthetic tracks): the Source box lists them, main first, and a target whose
Face is -1 follows the main person, all their tracks (bake, calibration, CSV export use ``state.track_for``)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

bpy = pytest.importorskip("bpy", reason="bpy (Blender as a Python module) is not installed in this Python")

from mimic.addon.io.tracks import Person, Tracks  # noqa: E402
from support import registered_scene, synthetic_track  # noqa: E402


_track = synthetic_track


@pytest.fixture
def scene():
    yield from registered_scene()


class _Layout:
    def __init__(self, calls):
        self.calls = calls

    def __getattr__(self, name):
        return lambda *a, **kw: _Layout(self.calls)

    def __setattr__(self, name, value):
        object.__setattr__(self, name, value)

    def label(self, **kw):
        self.calls.append(kw.get("text", ""))


def test_source_box_lists_people_and_face_minus_one_is_the_main_person(scene):
    from mimic.operators import state
    from mimic.panels import sidebar
    tracks = Tracks("clip.mp4", "video", 30.0, 64, 48, 40, 40, np.arange(40) / 30.0, [20], 0, "",
                    [_track(0, range(0, 15)), _track(1, range(20, 40)), _track(2, range(25, 30))])
    tracks.people = [Person("P1", [0, 1], 35), Person("P2", [2], 5)]
    state.remember(scene, tracks)
    assert scene.mimic.tracked.people.splitlines() == ["P1: 35 frames, tracks 0, 1", "P2: 5 frames, track 2"]
    calls = []
    sidebar.MIMIC_PT_source.draw(SimpleNamespace(layout=_Layout(calls)), bpy.context)
    assert "P1: 35 frames, tracks 0, 1  (main)" in calls and "P2: 5 frames, track 2" in calls
    followed = state.track_for(tracks, -1)
    assert followed.person == "P1" and followed.members == (0, 1) and len(followed) == 35
    assert state.track_for(tracks, 2).id == 2 and state.track_for(tracks, 2).person == ""
    # without people: the longest track, and no people lines
    tracks.people = None
    state.remember(scene, tracks)
    assert scene.mimic.tracked.people == "" and state.track_for(tracks, -1).id == 1


def _two_people(source="clip.mp4"):
    """P1 (main: tracks 0 and 1, jawOpen 0.2) and P2 (track 2, on frames 25-29 beside P1, jawOpen 0.9)."""
    from mimic.addon.channels import INDEX
    from mimic.addon.io.tracks import Thumbnail

    def face(tid, frames, jaw, box):
        frames = list(frames)
        coeffs = np.zeros((len(frames), 52), np.float32)
        coeffs[:, INDEX["jawOpen"]] = jaw
        return _track(tid, frames, coefficients=coeffs, box=np.tile(np.float32(box), (len(frames), 1)))
    tracks = Tracks(source, "video", 30.0, 64, 48, 40, 40, np.arange(40) / 30.0, [20], 0, "",
                    [face(0, range(0, 15), 0.2, [4, 4, 28, 28]), face(1, range(20, 40), 0.2, [4, 4, 28, 28]),
                     face(2, range(25, 30), 0.9, [34, 8, 58, 32])])
    tracks.people = [Person("P1", [0, 1], 35, thumbnail=Thumbnail(1, 30, np.float32([4, 4, 28, 28]))),
                     Person("P2", [2], 5, thumbnail=Thumbnail(2, 27, np.float32([34, 8, 58, 32])))]
    return tracks


def test_a_target_cast_as_a_person_follows_all_their_tracks_and_bakes_them(scene):
    from test_blender_ui import face_mesh, keyed
    from mimic.operators import state
    from mimic.operators.properties import face_of
    from mimic.panels import lists, sidebar
    face_mesh()
    state.remember(scene, _two_people())
    scene.mimic.filter = "none"
    assert [p.name for p in scene.mimic.tracked.people_ids] == ["P1", "P2"]
    assert bpy.ops.mimic.target_add() == {"FINISHED"}
    item = scene.mimic.targets[0]
    assert face_of(item) == -1                               # the main person by default
    item.person = "p2"                                       # typed by hand: case does not matter
    assert face_of(item) == "P2" and state.track_for(state.current_tracks(scene), face_of(item)).members == (2,)
    calls = []
    layout = _Layout(calls)
    lists.MIMIC_UL_targets.draw_item(None, bpy.context, layout, scene.mimic, item, 0, None, "", 0)
    assert "P2" in calls
    assert bpy.ops.mimic.bake() == {"FINISHED"}
    co = keyed(item.object.data.shape_keys, 'key_blocks["jawOpen"].value')
    assert np.allclose(co[:, 1], 0.9, atol=1e-3) and len(co) >= 2       # P2's jaw, not the main person's 0.2
    # a person the clip does not have: a clear error, nothing baked
    item.person = "P9"
    with pytest.raises(RuntimeError, match=r"no person P9 \(people: P1, P2\)"):
        bpy.ops.mimic.bake()


def test_show_faces_cuts_each_person_from_the_clip(scene, tmp_path):
    import cv2
    from mimic.operators import state
    from mimic.panels import sidebar
    clip = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (64, 48))
    for i in range(40):
        frame = np.zeros((48, 64, 3), np.uint8)
        frame[4:28, 4:28] = (0, 0, 255)                      # P1's box red, P2's green
        frame[8:32, 34:58] = (0, 255, 0)
        writer.write(frame)
    writer.release()
    state.remember(scene, _two_people(str(clip)))
    calls = []
    sidebar.MIMIC_PT_source.draw(SimpleNamespace(layout=_Layout(calls)), bpy.context)
    assert state.thumbnail(scene, "P1") is None              # none until asked for
    assert bpy.ops.mimic.people_faces() == {"FINISHED"}
    for pid, colour in (("P1", (1.0, 0.0, 0.0)), ("P2", (0.0, 1.0, 0.0))):
        preview = state.thumbnail(scene, pid)
        w, h = preview.image_size
        px = np.empty(w * h * 4, np.float32)
        preview.image_pixels_float.foreach_get(px)
        rgb = px.reshape(h, w, 4)[h // 4:3 * h // 4, w // 4:3 * w // 4, :3].mean(axis=(0, 1))
        assert np.abs(rgb - colour).max() < 0.25, (pid, rgb)       # each person's own face (RGB, not BGR)
    # the sidebar draws them (as icons in the UI; in background mode Blender makes no icons: plain lines)
    calls.clear()
    sidebar.MIMIC_PT_source.draw(SimpleNamespace(layout=_Layout(calls)), bpy.context)
    assert "P2: 5 frames, track 2" in calls
    # new tracks drop the faces; a clip that is gone is a clear error
    state.remember(scene, _two_people(str(tmp_path / "gone.avi")))
    assert state.thumbnail(scene, "P1") is None
    with pytest.raises(RuntimeError, match="gone.avi"):
        bpy.ops.mimic.people_faces()
