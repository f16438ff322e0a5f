"""The crop and eye-frame geometry of training/diagnose_gap.py (the image second-stage experiment).

* ``similarity`` takes the two source points exactly onto the targets;
* ``face_crops`` puts each eye's outer corner on the crop's left (the subject's left eye mirrored):
  a bright dot painted at both outer corners lands on the same crop pixel;
* ``eye_frame`` puts the corners at (-0.5, 0) and (0.5, 0) whatever the eye's position, size and roll.
"""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch")
cv2 = pytest.importorskip("cv2")


def _landmarks(centre=(128.0, 120.0), eye_dist=60.0, roll_deg=12.0) -> np.ndarray:
    """478 points with plausible eye and mouth corners (image px), rolled about the face centre."""
    lm = np.zeros((478, 3))
    c = np.asarray(centre)
    pts = {33: (-eye_dist / 2 - 14, 0), 133: (-eye_dist / 2 + 14, 0), 362: (eye_dist / 2 - 14, 0),
           263: (eye_dist / 2 + 14, 0), 61: (-22, 55), 291: (22, 55)}
    a = np.radians(roll_deg)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    for i, p in pts.items():
        lm[i, :2] = c + rot @ np.asarray(p, float)
    return lm


def test_similarity_maps_the_two_points():
    from training.diagnose_gap import similarity
    src = np.array([[10.0, 20.0], [50.0, 35.0]])
    dst = np.array([[5.0, 13.2], [27.0, 13.2]])
    m = similarity(src, dst)
    got = src @ m[:, :2].T + m[:, 2]
    assert np.allclose(got, dst, atol=1e-9)


def test_eye_crops_are_mirrored_onto_one_layout():
    from training.diagnose_gap import EYE_CROP, MOUTH_CROP, face_crops
    lm = _landmarks()
    grey = np.zeros((256, 256), np.float32)
    for i in (33, 263):                       # the outer corners of both eyes
        cv2.circle(grey, (int(round(lm[i, 0])), int(round(lm[i, 1]))), 2, 1.0, -1)
    eyes, mouth = face_crops(grey, lm)
    assert eyes.shape == (2,) + EYE_CROP and mouth.shape == MOUTH_CROP
    peaks = [np.unravel_index(np.argmax(e), e.shape) for e in eyes]
    # the dot is on the left of both crops, at the corner's target (x = 5, y = 0.55 h), within a pixel
    for y, x in peaks:
        assert abs(x - 5) <= 1 and abs(y - EYE_CROP[0] * 0.55) <= 1.5
    assert eyes[0].max() > 0.3 and eyes[1].max() > 0.3


@pytest.mark.parametrize("roll", [0.0, 25.0, -40.0])
def test_eye_frame_normalises_position_size_and_roll(roll):
    from training.diagnose_gap import eye_frame
    lm = _landmarks(centre=(90.0, 140.0), eye_dist=45.0, roll_deg=roll)[None]
    pts = lm[:, [33, 133], :2]
    f = eye_frame(pts, lm, 33, 133)           # (1, 4): x of both points, then y of both
    assert np.allclose(f[0], [-0.5, 0.5, 0.0, 0.0], atol=1e-9)


def test_recalibration_undoes_a_halved_output():
    """A network that reports half of every expression: the per-channel gain found on ``fit``
    brings the dev error down; the scores are in ARKit channels like the benchmark."""
    from training.diagnose_gap import recalibration
    from training.ict_model import EXPRESSIONS
    rng = np.random.default_rng(0)
    n = 400
    truth = np.where(rng.random((n, len(EXPRESSIONS))) < 0.2, rng.uniform(0.3, 1.0, (n, len(EXPRESSIONS))), 0.0)
    first = 0.5 * truth
    base = np.zeros((n, 52))
    fit = np.arange(n) % 5 != 4
    out = recalibration(first.astype(np.float32), base, truth.astype(np.float32), fit)
    net, cal = out["network"], out["per-channel gain + dead zone"]
    assert cal[1] < 0.2 * net[1] and cal[0] < net[0]


def test_correction_from_features_that_carry_the_error():
    """Features that encode what the network missed let the ridge correction remove most of its
    error; features of pure noise leave it about where it was."""
    from training.diagnose_gap import correction_scores
    from training.ict_model import EXPRESSIONS
    rng = np.random.default_rng(1)
    n, k = 600, len(EXPRESSIONS)
    truth = np.where(rng.random((n, k)) < 0.2, rng.uniform(0.3, 1.0, (n, k)), 0.0).astype(np.float32)
    first = (truth * rng.uniform(0.2, 0.8, (n, 1))).astype(np.float32)   # shrunk by a per-frame factor
    fit = np.arange(n) % 5 != 4
    informative = np.c_[truth - first, rng.standard_normal((n, 8))]
    noise = rng.standard_normal((n, 40))
    good = correction_scores(informative, first, truth, fit)
    bad = correction_scores(noise, first, truth, fit)
    assert good[1] < 0.3 * bad[1]


def test_face_crop_puts_the_eye_centres_in_place():
    from training.diagnose_gap import FACE_CROP, face_crop
    lm = _landmarks(centre=(120.0, 130.0), eye_dist=70.0, roll_deg=-15.0)
    grey = np.zeros((256, 256), np.float32)
    for a, b in ((33, 133), (263, 362)):
        c = lm[[a, b], :2].mean(0)
        cv2.circle(grey, (int(round(c[0])), int(round(c[1]))), 3, 1.0, -1)
    crop = face_crop(grey, lm)
    assert crop.shape == (FACE_CROP, FACE_CROP)
    y = np.arange(FACE_CROP)[:, None]
    for x0 in (0.3, 0.7):                   # each half holds one dot, centred on its target
        half = crop * ((np.arange(FACE_CROP)[None] < FACE_CROP / 2) == (x0 < 0.5))
        cy = (half * y).sum() / half.sum()
        cx = (half * np.arange(FACE_CROP)[None]).sum() / half.sum()
        assert abs(cx - x0 * FACE_CROP) <= 1.0 and abs(cy - 0.36 * FACE_CROP) <= 1.0
