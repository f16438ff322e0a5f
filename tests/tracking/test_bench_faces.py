"""The issue-11 figures of ``cli.py bench-faces`` (addon/dev/bench_faces.measure_tracks) on scripted tracks with the
hamilton clip's shot layout: each gate can pass and can fail."""
from __future__ import annotations

import numpy as np

from support import synthetic_track
from mimic.addon.dev import bench_faces
from mimic.addon.io.tracks import Person, Tracks

CUTS = [20, 82, 120, 211]            # hamilton: shots 0-19, 20-81, 82-119, 120-210, 211-274
N = 275


def clip(spans, people):
    """Tracks with ``spans`` {track id: (first, last)} and ``people`` {person id: [track ids]}."""
    tracks = [synthetic_track(tid, range(a, b + 1)) for tid, (a, b) in spans.items()]
    table = [Person(pid, ids, sum(spans[i][1] - spans[i][0] + 1 for i in ids)) for pid, ids in people.items()]
    return Tracks("clip.mp4", "video", 30.0, 640, 360, N, N, np.arange(N) / 30.0, CUTS, 0, "mediapipe", tracks,
                  people=sorted(table, key=lambda p: -p.frames))


GOOD = {0: (0, 19), 1: (20, 81), 2: (82, 119), 3: (120, 210), 4: (211, 274), 5: (213, 274), 6: (220, 274),
        7: (240, 260)}
GOOD_PEOPLE = {"P1": [0, 2, 3], "P2": [1], "P3": [4], "P4": [5], "P5": [6], "P6": [7]}


def test_the_hamilton_gates_pass_on_complete_tracks():
    t = bench_faces.measure_tracks(clip(GOOD, GOOD_PEOPLE), dropped=[(9, 2)])
    assert t["fragments"] == [] and t["dropped"] == [(9, 2)]
    assert t["performer_one"] and t["performer"] == ["P1"]
    assert t["main"] == "P1" and t["main_frames"] == 149 and t["main_ok"] and t["main_in_far_shot"]
    assert [a["frames"] for a in t["audience"]] == [64, 62, 55, 21] and t["audience_ok"]


def test_each_gate_fails_when_its_figure_does():
    # a 3-frame track inside the 62-frame shot 20-81 is a fragment; a 3-frame shot filled by one track would not be
    spans = {**GOOD, 8: (40, 42)}
    t = bench_faces.measure_tracks(clip(spans, dict(GOOD_PEOPLE, P7=[8])))
    assert t["fragments"] == [8]
    # the performer's two close shots as two people: not one, and the main person is no longer him
    people = {"P1": [3], "P2": [1], "P3": [4], "P4": [5], "P5": [6], "P6": [7], "P7": [0, 2]}
    t = bench_faces.measure_tracks(clip(GOOD, people))
    assert not t["performer_one"] and not t["main_ok"]
    # the third audience face tracked on 51 of 64 frames (< 80 %): two people only
    spans = {**GOOD, 6: (224, 274)}
    t = bench_faces.measure_tracks(clip(spans, GOOD_PEOPLE))
    assert sum(a["fraction"] >= 0.8 for a in t["audience"]) == 2 and not t["audience_ok"]
    # two tracks of one person in the audience shot count together
    spans = {**GOOD, 6: (220, 240), 8: (243, 274)}
    t = bench_faces.measure_tracks(clip(spans, dict(GOOD_PEOPLE, P5=[6, 8])))
    p5 = next(a for a in t["audience"] if a["who"] == "P5")
    assert p5["frames"] == 53 and p5["tracks"] == [6, 8] and t["audience_ok"]
