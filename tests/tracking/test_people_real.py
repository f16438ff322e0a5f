"""People on the shared hamilton clip (issue 11's identity gates), from the session's cached tracks
(tests/conftest.py ``hamilton_tracks``: ``track_video`` groups the tracks into people).

Measured (this machine, the tracker of an earlier commit: 12 tracks): 10 people; the performer is P1 = tracks 0
(shot 0-19, far, 50 px), 6 (82-119) and 7 (120-210), 149 of 275 frames; his close-ups join first (average
distance 0.480), then his far shot at 0.538 (threshold 0.55: a thin margin). The closest pair of different
people among tracks with reliable embeddings is 0.706 apart (his far shot and the woman of track 10). Tracks with no reliable frame (the dark
background of shot 2, the audience's near-profiles) are people of their own. Cost: 5 embeddings per reliable
track (20 in all, 13 chips dropped as too flat), 0.17 s choosing and cutting chips while tracking and 0.14 s
for the model, against 10.5 s of tracking.
"""
from __future__ import annotations

import numpy as np

from mimic.addon.tracking import casting


def _longest_in(tracks, first, last):
    inside = [t for t in tracks.tracks if len(t) and t.frames[0] >= first and t.frames[-1] <= last]
    return max(inside, key=len)


def test_the_performer_is_one_person_across_cuts(hamilton_tracks):
    tracks = hamilton_tracks
    assert tracks.people is not None and tracks.cuts == [20, 82, 120, 211]
    close_a, close_b = _longest_in(tracks, 82, 119), _longest_in(tracks, 120, 210)
    far = _longest_in(tracks, 0, 19)
    performer = tracks.person_of(close_a.id)
    print("\n" + "\n".join(casting.describe(tracks)))
    assert tracks.person_of(close_b.id).id == performer.id            # gate: shots 82-119 and 120-210, one person
    main = tracks.main_person()
    assert main.id == performer.id                                    # gate: the main person is the performer
    assert main.frames >= 125, main                                   # gate: >= 125 of 275 frames (measured 149)
    assert far.id in main.tracks                                      # far away in 0-19 too (joined at 0.538)
    # no one else's shot in the performer: not the dark background shot, not the audience
    shot = np.searchsorted(tracks.cuts, [tracks.track(t).frames[0] for t in main.tracks], side="right") + 1
    assert set(shot.tolist()) == {1, 3, 4}
    # his merged track drives a plain --target: every frame of his three shots
    merged = tracks.face_track()
    assert merged.person == main.id and len(merged) == main.frames
    assert np.isin(np.r_[82:211], merged.frames).mean() > 0.95


def test_embeddings_are_few_per_track(hamilton_tracks):
    tracks = hamilton_tracks
    per_track = {t.id: 0 for t in tracks.tracks}
    for p in tracks.people:
        for s in p.samples:
            per_track[s.track] += 1
            assert s.frame in tracks.track(s.track).frames
    assert max(per_track.values()) <= casting.SAMPLES_PER_TRACK
    assert sum(per_track.values()) < 0.1 * sum(len(t) for t in tracks.tracks)      # never every frame
    # the performer's close-ups are embedded (large, frontal enough), each a few times
    main = tracks.main_person()
    assert all(per_track[t] >= 3 for t in main.tracks)
    # every person has a thumbnail on one of their own frames
    for p in tracks.people:
        assert p.thumbnail is not None and p.thumbnail.track in p.tracks
    # chosen while tracking = what the saved tracks give when embedded again (cli.py people --compute)
    online = {s.track: [] for p in tracks.people for s in p.samples}
    for p in tracks.people:
        for s in p.samples:
            online[s.track].append(s)
    offline = casting.embed_tracks(tracks)
    assert {t: [s.frame for s in v] for t, v in offline.items() if v} == \
        {t: [s.frame for s in sorted(v, key=lambda s: s.frame)] for t, v in online.items()}
    for t, v in online.items():
        for a, b in zip(sorted(v, key=lambda s: s.frame), offline[t]):
            np.testing.assert_allclose(a.embedding, b.embedding, atol=1e-5)


def test_the_crowd_is_tracked_whole(hamilton_tracks):
    """Issue 11's track gates on the real clip, as ``cli.py bench-faces`` measures them: no fragment under 5
    frames outside a shot that short, and >= 3 people of the audience shot (211-274) tracked on >= 80 % of its
    frames (measured: 64, 64, 53 and 42 of 64; before the upright crops and the lost-face detector runs 53, 49, 12)."""
    from mimic.addon.dev import bench_faces
    t = bench_faces.measure_tracks(hamilton_tracks)
    print("\n" + "\n".join(f"{a['who']}: tracks {a['tracks']} {a['frames']} frames" for a in t["audience"]))
    assert t["fragments"] == []
    assert t["audience_ok"], t["audience"]
    # each of those people is one track, not pieces
    assert all(len(a["tracks"]) == 1 for a in t["audience"] if a["fraction"] >= bench_faces.AUDIENCE_FRACTION)
    # their landmark boxes stay face-sized: no fit collapsed onto an ear (largest frame-to-frame size change 12 %)
    for tr in hamilton_tracks.tracks:
        side = np.maximum(tr.box[:, 2] - tr.box[:, 0], tr.box[:, 3] - tr.box[:, 1])
        step = np.abs(np.diff(side) / side[:-1])[(np.diff(tr.frames) == 1) & ~tr.detected[1:]]
        assert step.size == 0 or step.max() <= 0.12 + 1e-6, (tr.id, step.max())
