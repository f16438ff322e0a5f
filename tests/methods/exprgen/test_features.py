"""ExprGen geometric features: which features and sides move, invariances, mirrored faces, the human
(MediaPipe) and character (Blender) sides, the per-track neutral, and the real obama track."""
from __future__ import annotations

import numpy as np
import pytest

from mimic.addon.channels import ARKIT_52, INDEX
from mimic.addon.methods.exprgen import features as F

# a neutral face in the face convention (cm; x the face's own left, y up, z forward): the ICT
# neutral at the 20 MediaPipe points (rounded)
from synthetic_face import FACE  # noqa: E402


def face(**moves) -> np.ndarray:
    """(1, 20, 3) FACE with ``name=(dx, dy, dz)`` moves applied."""
    p = np.array([FACE[n] for n in F.LANDMARKS], np.float64)
    for name, d in moves.items():
        p[F.LANDMARKS.index(name)] += d
    return p[None]


def changed(moved) -> dict[str, float]:
    d = (F.geometric_features(moved) - F.geometric_features(face()))[0]
    return {n: float(d[i]) for i, n in enumerate(F.FEATURE_NAMES) if abs(d[i]) > 1e-5}


def test_feature_names_and_landmarks():
    assert len(F.LANDMARKS) == 20 and len(set(F.FEATURE_NAMES)) == len(F.FEATURE_NAMES)
    for needed in ("brow_height_left", "brow_height_right", "eyelid_opening_left", "eyelid_opening_right",
                   "nose_width", "mouth_width", "mouth_opening", "lip_corner_height_left", "lip_corner_height_right"):
        assert needed in F.FEATURE_NAMES
    assert F.geometric_features(face()).shape == (1, len(F.FEATURE_NAMES))
    assert F.geometric_features(face()[0]).shape == (1, len(F.FEATURE_NAMES))   # one frame (20, 3)


def test_open_mouth_changes_only_mouth_opening():
    c = changed(face(lip_lower=(0, -1.0, 0)))
    assert set(c) == {"mouth_opening"} and c["mouth_opening"] > 0.09       # 1 cm of a 9 cm IOD


def test_raise_left_brow_changes_only_left_brow_height():
    c = changed(face(brow_inner_left=(0, 0.5, 0), brow_outer_left=(0, 0.5, 0)))
    assert set(c) == {"brow_height_left"} and c["brow_height_left"] == pytest.approx(0.5 / 9.0, rel=1e-3)


def test_raise_left_inner_brow_and_frown():
    c = changed(face(brow_inner_left=(0, 0.4, 0)))
    assert set(c) == {"brow_height_left", "brow_inner_raise_left"}
    assert c["brow_inner_raise_left"] > 0 and c["brow_height_left"] > 0
    c = changed(face(brow_inner_left=(-0.3, 0, 0), brow_inner_right=(0.3, 0, 0)))
    assert set(c) == {"brow_inner_distance"} and c["brow_inner_distance"] < 0


def test_close_left_eye_changes_only_left_eyelid():
    c = changed(face(eyelid_upper_left=(0, -1.0, 0)))
    assert set(c) == {"eyelid_opening_left"} and -0.115 < c["eyelid_opening_left"] < -0.09   # 1.11 -> 0.17 cm of 9


def test_smile_left_corner_and_sneer():
    c = changed(face(mouth_corner_left=(0, 0.6, 0)))
    assert "lip_corner_height_right" not in c and c["lip_corner_height_left"] == pytest.approx(0.6 / 9.0, rel=1e-3)
    assert set(c) <= {"lip_corner_height_left", "mouth_width"}
    c = changed(face(nostril_left=(0.2, 0, 0), nostril_right=(-0.2, 0, 0)))
    assert set(c) == {"nose_width"} and c["nose_width"] > 0
    c = changed(face(lip_upper=(0, 0.5, 0)))
    assert set(c) == {"upper_lip_height", "mouth_opening"} and c["upper_lip_height"] > 0


def test_invariant_to_scale_translation_yaw_and_roll():
    p = face(lip_lower=(0, -0.7, 0.1), brow_inner_right=(0, 0.3, 0))
    yaw, roll = np.radians(25.0), np.radians(-12.0)
    ry = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
    rz = np.array([[np.cos(roll), -np.sin(roll), 0], [np.sin(roll), np.cos(roll), 0], [0, 0, 1]])
    q = 3.7 * p @ (ry @ rz).T + np.array([10.0, -4.0, 2.0])
    np.testing.assert_allclose(F.geometric_features(q), F.geometric_features(p), atol=1e-5)


def test_mirrored_face_swaps_sides():
    """A face mirrored in x (with the names swapped so that left is again the own left) swaps every
    left / right feature and negates the sideways shift; unswapped, the frame refuses it."""
    p = face(brow_inner_left=(0, 0.6, 0), brow_outer_left=(0, 0.3, 0), eyelid_upper_right=(0, -0.8, 0),
             mouth_corner_left=(0.3, 0.5, 0), lip_lower=(0.4, -0.5, 0))
    mirrored = p * np.array([-1.0, 1.0, 1.0])
    swap = [F.LANDMARKS.index(n.replace("left", "#").replace("right", "left").replace("#", "right"))
            for n in F.LANDMARKS]
    a, b = F.geometric_features(p)[0], F.geometric_features(mirrored[:, swap])[0]
    for i, n in enumerate(F.FEATURE_NAMES):
        j = F.FEATURE_NAMES.index(n.replace("left", "#").replace("right", "left").replace("#", "right"))
        expected = -a[j] if n == "mouth_shift" else a[j]
        assert b[i] == pytest.approx(expected, abs=1e-5), n
    assert a[F.F_INDEX["brow_height_left"]] > a[F.F_INDEX["brow_height_right"]]
    assert a[F.F_INDEX["eyelid_opening_right"]] < a[F.F_INDEX["eyelid_opening_left"]]
    with pytest.raises(ValueError, match="swapped"):
        F.geometric_features(mirrored)


def test_dict_input_relative_and_nan_frames():
    p = np.concatenate([face(), face(lip_lower=(0, -1, 0)), np.full((1, 20, 3), np.nan)])
    d = {n: p[:, i] for i, n in enumerate(F.LANDMARKS)}
    f = F.geometric_features(d)
    np.testing.assert_allclose(f[:2], F.geometric_features(p[:2]), atol=1e-6)
    assert np.isnan(f[2]).all()
    r = F.relative(f[:2], f[0])
    assert np.abs(r[0]).max() == 0 and r[1, F.F_INDEX["mouth_opening"]] > 0.1
    with pytest.raises(KeyError):
        F.geometric_features({k: v for k, v in d.items() if k != "chin"})


def test_character_points_from_blender_axes():
    """Blender: Z up, the face looking along -Y, +X = the character's left."""
    p = face(mouth_corner_left=(0, 0.5, 0))[0]
    blender = np.stack([p[:, 0], -p[:, 2], p[:, 1]], -1)[None] * 0.01 + np.array([0.2, 0.0, 1.6])
    q = F.character_points(blender)
    assert q.shape == (1, 20, 3)
    np.testing.assert_allclose(F.geometric_features(q), F.geometric_features(p), atol=1e-4)
    assert q[0, F.LANDMARKS.index("eye_outer_left"), 0] > q[0, F.LANDMARKS.index("eye_outer_right"), 0]
    assert q[0, F.LANDMARKS.index("nose_tip"), 2] > q[0, F.LANDMARKS.index("eye_outer_left"), 2]   # nose forward


def test_track_neutral_uses_least_expressive_frames():
    rng = np.random.default_rng(0)
    n = 100
    coeffs = np.zeros((n, len(ARKIT_52)), np.float32)
    coeffs[:, INDEX["tongueOut"]] = np.nan
    expressive = np.arange(n) >= 20
    coeffs[expressive, INDEX["jawOpen"]] = rng.uniform(0.3, 1.0, expressive.sum())
    coeffs[:, INDEX["eyeLookInLeft"]] = np.where(expressive, 0.0, 1.0)          # gaze does not count
    feats = rng.normal(0, 0.01, (n, 3)).astype(np.float32)
    feats[expressive, 0] += 1.0
    feats[5] = np.nan
    neutral = F.track_neutral(feats, coeffs)
    assert np.abs(neutral).max() < 0.02


def _mediapipe_canonical(models_dir) -> np.ndarray:
    """(478, 3) image-space landmarks of MediaPipe's canonical face seen frontally (irises: eye centres)."""
    g = np.load(models_dir / "face_geometry.npz")["canonical_vertices"].astype(np.float64)   # x left, y up, z toward viewer
    iris = np.repeat([g[[33, 133]].mean(0), g[[263, 362]].mean(0)], 5, 0)
    head = np.concatenate([g, iris])
    return np.stack([200 + 12 * head[:, 0], 200 - 12 * head[:, 1], -12 * head[:, 2]], -1)


def test_human_points_sides_on_canonical_face(models_dir):
    lm = _mediapipe_canonical(models_dir)
    # a frontal face: the subject's left (MediaPipe 263, 285, 291 ...) is on the image right
    assert lm[263, 0] > lm[33, 0] and lm[291, 0] > lm[61, 0] and lm[285, 0] > lm[55, 0]
    hp = F.human_points(lm)
    assert hp.shape == (1, 20, 3)
    for name in F.LANDMARKS:
        if name.endswith("_left"):
            assert hp[0, F.LANDMARKS.index(name), 0] > hp[0, F.LANDMARKS.index(name.replace("left", "right")), 0], name
    raised = lm.copy()
    raised[[285, 276], 1] -= 8.0                      # the subject's left brow up (image y down)
    shut = lm.copy()
    shut[386, 1] = shut[374, 1]                       # the subject's left eye closed
    f0, fb, fe = (F.geometric_features(F.human_points(x))[0] for x in (lm, raised, shut))
    assert fb[F.F_INDEX["brow_height_left"]] - f0[F.F_INDEX["brow_height_left"]] > 0.05
    assert abs(fb[F.F_INDEX["brow_height_right"]] - f0[F.F_INDEX["brow_height_right"]]) < 0.02
    assert fe[F.F_INDEX["eyelid_opening_left"]] < 0.3 * f0[F.F_INDEX["eyelid_opening_left"]]
    assert abs(fe[F.F_INDEX["eyelid_opening_right"]] - f0[F.F_INDEX["eyelid_opening_right"]]) < 0.01
    nan = np.full((478, 3), np.nan)
    assert np.isnan(F.human_points(np.stack([lm, nan]))[1]).all()


def test_human_points_on_obama(obama_tracks):
    t = obama_tracks.main_track()
    lm, coeffs = t.landmarks, t.coefficients
    hp = F.human_points(lm)
    f = F.geometric_features(hp)
    assert np.isfinite(f).all()
    # sides: the subject's left eye is on the image right and at +x of the frontalised head
    assert (lm[:, 263, 0] > lm[:, 33, 0]).all()
    assert (hp[:, F.LANDMARKS.index("eye_outer_left"), 0] > 3.0).all()
    assert (hp[:, F.LANDMARKS.index("eye_outer_right"), 0] < -3.0).all()
    # mouth_opening follows the inner-lip gap measured in the image at other points (82/87, 312/317)
    iod = np.linalg.norm(lm[:, 263, :2] - lm[:, 33, :2], axis=1)
    gap = 0.5 * (np.linalg.norm(lm[:, 82, :2] - lm[:, 87, :2], axis=1)
                 + np.linalg.norm(lm[:, 312, :2] - lm[:, 317, :2], axis=1)) / iod
    assert np.corrcoef(f[:, F.F_INDEX["mouth_opening"]], gap)[0, 1] > 0.9
    assert np.corrcoef(f[:, F.F_INDEX["mouth_opening"]], coeffs[:, INDEX["jawOpen"]])[0, 1] > 0.6
    for side, arkit in (("left", "eyeBlinkLeft"), ("right", "eyeBlinkRight")):
        assert np.corrcoef(f[:, F.F_INDEX[f"eyelid_opening_{side}"]], coeffs[:, INDEX[arkit]])[0, 1] < -0.6
    neutral = F.track_neutral(f, coeffs)
    rel = F.relative(f, neutral)
    mouth = F.F_INDEX["mouth_opening"]
    assert neutral[mouth] <= np.percentile(f[:, mouth], 25)        # the neutral has the mouth closed
    assert np.mean(rel[:, mouth] > -0.03) > 0.9
    assert np.abs(np.median(rel, 0)[[F.F_INDEX["brow_height_left"], F.F_INDEX["eyelid_opening_left"]]]).max() < 0.03
