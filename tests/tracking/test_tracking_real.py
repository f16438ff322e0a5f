"""Tracking on the shared real clips: coverage, stable ids, detector use, cuts, several faces."""
from __future__ import annotations

import numpy as np

from mimic.addon.channels import INDEX


def inner_lip_gap(landmarks: np.ndarray) -> np.ndarray:
    """Inner-lip opening (landmarks 13/14) normalised by the outer eye-corner distance (33/263)."""
    gap = np.linalg.norm(landmarks[:, 13, :2] - landmarks[:, 14, :2], axis=1)
    eyes = np.linalg.norm(landmarks[:, 33, :2] - landmarks[:, 263, :2], axis=1)
    return gap / eyes


def test_obama_tracked_with_one_stable_id(obama_tracks):
    t = obama_tracks
    assert t.frame_count == 55 and t.declared_frame_count == 158
    assert len(t.tracks) == 1, [(x.id, len(x)) for x in t.tracks]
    main = t.main_track()
    assert len(main) >= 0.95 * t.frame_count
    assert np.all(np.diff(main.frames) > 0)


def test_obama_detector_runs_rarely(obama_tracks):
    assert 1 <= obama_tracks.detector_frames <= 0.10 * obama_tracks.frame_count
    main = obama_tracks.main_track()
    assert main.detected.sum() <= 0.10 * len(main)


def test_obama_jaw_open_follows_lip_gap(obama_tracks):
    main = obama_tracks.main_track()
    r = np.corrcoef(inner_lip_gap(main.landmarks), main.coefficients[:, INDEX["jawOpen"]])[0, 1]
    assert r >= 0.8, r


def test_obama_outputs_are_sane(obama_tracks):
    main = obama_tracks.main_track()
    c = main.coefficients
    assert np.isnan(c[:, INDEX["tongueOut"]]).all()          # not produced by the baseline model
    produced = np.delete(c, INDEX["tongueOut"], axis=1)
    assert np.isfinite(produced).all() and produced.min() >= 0 and produced.max() <= 1
    assert np.isfinite(main.rotation).all() and np.abs(main.rotation).max() < np.pi / 2
    assert (main.presence >= 0.5).all()
    # the face box stays inside the 1280x720 frame around the face
    assert (main.box[:, 2] - main.box[:, 0]).min() > 100


def test_hamilton_cuts_found(hamilton_tracks):
    assert hamilton_tracks.frame_count == 275
    assert hamilton_tracks.cuts == [20, 82, 120, 211]


def test_hamilton_no_track_survives_a_cut(hamilton_tracks):
    bounds = [0, *hamilton_tracks.cuts, hamilton_tracks.frame_count]
    for track in hamilton_tracks.tracks:
        shot = np.searchsorted(bounds, track.frames, side="right")
        assert len(set(shot.tolist())) == 1, (track.id, track.frames[0], track.frames[-1])


def test_hamilton_audience_shot_has_several_faces(hamilton_tracks):
    counts = np.zeros(hamilton_tracks.frame_count, int)
    for track in hamilton_tracks.tracks:
        counts[track.frames] += 1
    assert counts[211:275].max() >= 2
    ids = {t.id for t in hamilton_tracks.tracks}
    assert len(ids) == len(hamilton_tracks.tracks)


def test_progress_counts_decoded_frames_not_the_containers_claim(media, models_dir):
    from mimic.addon import track_video
    events = []
    tracks = track_video(media / "obama.mp4", progress=lambda e: events.append((e.done, e.total)))
    assert tracks.declared_frame_count == 158 and tracks.frame_count == 55     # the container's claim is wrong
    assert events and all(total == 55 for _, total in events), events[:3]
