"""Unit tests for the maths: anchors, NMS, ROI mapping, head pose and gaze, shot cuts, tracks files."""
from __future__ import annotations

import numpy as np
import pytest

from mimic.addon.tracking import detection, pose, roi as roi_mod, shots
from mimic.addon.io import tracks as tracks_mod
from mimic.addon.channels import ARKIT_52


def test_anchor_counts_match_models():
    assert detection.anchors(detection.SHORT_RANGE).shape == (896, 2)
    assert detection.anchors(detection.FULL_RANGE).shape == (2304, 2)
    a = detection.anchors(detection.SHORT_RANGE)
    assert a[0] == pytest.approx([0.5 / 16, 0.5 / 16]) and a[1] == pytest.approx(a[0])
    assert a[512] == pytest.approx([0.5 / 8, 0.5 / 8])


def test_weighted_nms_merges_clusters():
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [50, 50, 60, 60]], float)
    kps = np.zeros((3, 6, 2))
    kps[1] += 2.0
    out = detection.weighted_nms(boxes, kps, np.array([0.9, 0.3, 0.8]), 0.3)
    assert len(out) == 2
    assert out[0].score == pytest.approx(0.9)
    assert out[0].box[0] == pytest.approx(0.3 / 1.2)          # score-weighted mean
    assert out[0].keypoints[0, 0] == pytest.approx(2 * 0.3 / 1.2)


def test_roi_crop_maps_points_back():
    img = np.zeros((200, 300, 3), np.uint8)
    img[90:110, 140:160] = 255                                   # a white square at (150, 100)
    r = roi_mod.Roi(150.0, 100.0, 80.0, np.radians(30))
    crop = r.crop(img, 64)
    ys, xs = np.nonzero(crop[:, :, 0] > 128)
    centre = np.array([[xs.mean(), ys.mean(), 0.0]])
    back = r.points_to_image(centre, 64)
    assert back[0, :2] == pytest.approx([150, 100], abs=1.0)
    assert r.points_to_image(np.array([[0.0, 0.0, 64.0]]), 64)[0, 2] == pytest.approx(80.0)


def _project(rotation: np.ndarray, scale: float, shift) -> np.ndarray:
    g = pose.geometry()
    cam = scale * g.vertices @ rotation.T + np.asarray(shift, float)
    return np.stack([cam[:, 0], -cam[:, 1], -cam[:, 2]], axis=1)   # back to image conventions


@pytest.mark.parametrize("ypr", [(0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (0.0, 0.3, 0.0), (0.0, 0.0, -0.25),
                                 (-0.6, 0.2, 0.1)])
def test_head_pose_recovers_rotation(models_dir, ypr):
    r = pose.euler_to_rotation(*ypr)
    lm = _project(r, 10.0, (640, -360, 0))
    hp = pose.head_pose(lm, 1280, 720)
    assert hp.rotation == pytest.approx(ypr, abs=1e-6)
    assert hp.scale == pytest.approx(10.0)
    assert hp.translation[:2] == pytest.approx([0, 0], abs=1e-6)


def test_head_yaw_sign_convention(models_dir):
    # turning towards the subject's left moves the nose tip (landmark 1) to image right
    lm = _project(pose.euler_to_rotation(0.4, 0, 0), 10.0, (640, -360, 0))
    assert lm[1, 0] > 640


def test_gaze_follows_iris(models_dir):
    lm = _project(np.eye(3), 10.0, (640, -360, 0))
    eyes = np.zeros((10, 3))
    lm = np.concatenate([lm, eyes])
    for outer, inner, iris in pose.EYES:
        lm[iris] = (lm[outer] + lm[inner]) / 2
    straight = pose.head_pose(lm, 1280, 720).gaze
    lm[468, 0] += 3.0   # right iris 3 px (0.3 cm) towards image right = the subject's left
    moved = pose.head_pose(lm, 1280, 720).gaze
    assert moved[0, 0] - straight[0, 0] == pytest.approx(np.arcsin(0.3 / pose.EYEBALL_RADIUS_CM), abs=1e-3)
    assert moved[1] == pytest.approx(straight[1])


def _frames_with_cut(n=30, cut=15, seed=0):
    import cv2
    rng = np.random.default_rng(seed)
    a, b = (cv2.resize(rng.integers(0, 255, (9, 16, 3), dtype=np.uint8), (128, 72), interpolation=cv2.INTER_CUBIC)
            for _ in range(2))   # smooth "scenes"
    out = []
    for i in range(n):
        base = a if i < cut else b
        out.append(np.roll(base, i, axis=1))          # slow pan: continuous motion
    return out


def test_shot_cut_detector_finds_the_cut():
    det = shots.ShotCutDetector()
    found = []
    for i, img in enumerate(_frames_with_cut()):
        if det.push(img):
            found.append(i - 1)
    if det.flush():
        found.append(29)
    assert found == [15]


def test_tracks_roundtrip(tmp_path):
    k = 4
    rng = np.random.default_rng(1)
    coeffs = rng.random((k, 52)).astype(np.float32)
    coeffs[:, -1] = np.nan
    t = tracks_mod.Track(3, np.array([0, 1, 2, 5], np.int32), rng.random((k, 4)).astype(np.float32),
                         np.ones(k, np.float32), np.array([1, 0, 0, 1], bool),
                         rng.random((k, 478, 3)).astype(np.float32), rng.random((k, 3)).astype(np.float32),
                         rng.random((k, 3)).astype(np.float32), rng.random((k, 2, 2)).astype(np.float32), coeffs)
    tr = tracks_mod.Tracks("clip.mp4", "video", 25.0, 64, 48, 6, 8, np.arange(6) / 25.0, [3], 2, "mediapipe", [t])
    path = tracks_mod.save(tr, tmp_path / "t.json")
    back = tracks_mod.load(path)
    assert back.cuts == [3] and back.frame_count == 6 and back.declared_frame_count == 8
    b = back.tracks[0]
    assert b.id == 3 and b.frames.tolist() == [0, 1, 2, 5] and b.detected.tolist() == [True, False, False, True]
    np.testing.assert_allclose(b.coefficients, coeffs, rtol=1e-6, equal_nan=True)
    np.testing.assert_array_equal(b.landmarks, t.landmarks)
    dense = back.dense(b)
    assert dense["present"].tolist() == [True, True, True, False, False, True]
    assert np.isnan(dense["coefficients"][3]).all()
    assert len(ARKIT_52) == dense["coefficients"].shape[1]


def test_tracks_load_rejects_other_files(tmp_path):
    from mimic.addon.errors import InputError
    p = tmp_path / "x.json"
    p.write_text('{"hello": 1}')
    with pytest.raises(InputError, match="not a Mimic tracks file"):
        tracks_mod.load(p)
    with pytest.raises(InputError, match="not found"):
        tracks_mod.load(tmp_path / "missing.json")
