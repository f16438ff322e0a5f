"""Issue 12 in the sidebar: the Source box shows decoded vs declared frames and a Live Link CSV's start
timecode; Source › Align to Timecode places a CSV's keys where their timecodes fall."""
from __future__ import annotations

import dataclasses

import pytest

bpy = pytest.importorskip("bpy")

import mimic  # noqa: E402
from test_blender_ui import draw_all, keyed, ready_to_bake, scene, synthetic_tracks, with_tracks  # noqa: E402,F401


def test_source_box_shows_declared_and_decoded_frames(scene):
    tracks = dataclasses.replace(synthetic_tracks(), declared_frame_count=60)     # as obama.mp4: 55 vs 158
    with_tracks(scene, tracks)
    assert scene.mimic.tracked.frames == 20 and scene.mimic.tracked.declared_frames == 60
    assert ("label", "20 decoded, 60 declared by the container") in draw_all(bpy.context)
    with_tracks(scene, synthetic_tracks())          # the container agrees: no extra line
    assert not any("declared" in text for kind, text in draw_all(bpy.context) if kind == "label")


def livelink_take(start_seconds=3602.0, timecode="01:00:02:00.000"):
    tracks = synthetic_tracks(source="take.csv", kind="livelink")
    tracks.start_time, tracks.start_timecode = start_seconds, timecode
    return tracks


def test_align_to_timecode_places_csv_keys(scene):
    obj = ready_to_bake(scene)
    with_tracks(scene, livelink_take())
    s = scene.mimic
    assert s.tracked.start_timecode == "01:00:02:00.000"
    calls = draw_all(bpy.context)
    assert ("prop", "timecode_start") in calls and ("label", "Starts at timecode 01:00:02:00.000") in calls
    assert bpy.ops.mimic.bake() == {"FINISHED"}                 # off by default: the take starts at the scene start
    path = 'key_blocks["jawOpen"].value'
    assert keyed(obj.data.shape_keys, path)[0, 0] == scene.frame_start
    obj.data.shape_keys.animation_data_clear()
    s.use_timecode_start, s.timecode_start, s.frame_offset = True, "01:00:00:00", 5
    assert bpy.ops.mimic.bake() == {"FINISHED"}
    k = keyed(obj.data.shape_keys, path)
    assert k[0, 0] == scene.frame_start + 60 + 5 and len(k) == 20     # 2 s at 30 fps after the scene's timecode
    # with a range, the keys stay where their timecodes say (the range only trims)
    obj.data.shape_keys.animation_data_clear()
    s.use_range, s.range_start, s.range_end = True, 4, 9
    assert bpy.ops.mimic.bake() == {"FINISHED"}
    k = keyed(obj.data.shape_keys, path)
    assert list(k[:, 0]) == [scene.frame_start + 65 + i for i in range(4, 10)]
    s.timecode_start = "noon"
    with pytest.raises(RuntimeError, match="not a timecode"):
        bpy.ops.mimic.bake()
