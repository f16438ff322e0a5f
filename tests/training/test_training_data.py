"""The ICT training-data tools (training/ict_model.py, ict_params.py, render_ict.py, correspondence.py,
synth_landmarks.py): model algebra, camera/pose conventions, samplers, the generator and the tables.

Needs ../shared/data/ict_facekit (skips without it, fails under CI=true). Fast and seeded.
"""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from support import ROOT, SHARED, need

ICT = SHARED / "ict_facekit" / "ict_face_model.npz"
TABLE = ROOT / "training" / "data" / "ict_landmark_correspondence.npz"
NOISE = ROOT / "training" / "data" / "ict_landmark_noise.npz"


@pytest.fixture(scope="module")
def model():
    need(ICT, "the packed ICT-FaceKit model is needed for the training-data tests")
    from training.ict_model import ICTModel
    return ICTModel(ICT)


@pytest.fixture(scope="module")
def generator(model):
    need(TABLE, "the landmark correspondence table (python training/correspondence.py)")
    need(NOISE, "the landmark noise model (python training/synth_landmarks.py --fit)")
    from training.synth_landmarks import Generator
    return Generator(model=model)


# -- the morphable model -------------------------------------------------------------------------
def test_mesh_shapes_and_linearity(model):
    from training.ict_model import EXPRESSIONS
    assert len(EXPRESSIONS) == 53 and len(model.expression_names) == 53
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal(100), rng.standard_normal(100)
    ea, eb = rng.uniform(0, 1, 53), rng.uniform(0, 1, 53)
    m0 = model.mesh()
    ma, mb, mab = model.mesh(a, ea), model.mesh(b, eb), model.mesh(a + b, ea + eb)
    assert m0.shape == (26719, 3) and ma.dtype == np.float32
    np.testing.assert_allclose(mab - m0, (ma - m0) + (mb - m0), atol=2e-4)
    # batched == one by one; fewer identity weights == zero-padded
    batch = model.mesh(np.stack([a, b]), np.stack([ea, eb]))
    assert batch.shape == (2, 26719, 3)
    np.testing.assert_allclose(batch[1], mb, atol=1e-4)
    np.testing.assert_allclose(model.mesh(a[:10]), model.mesh(np.r_[a[:10], np.zeros(90)]), atol=1e-5)
    # jawOpen moves the chin down
    jaw = np.zeros(53)
    jaw[EXPRESSIONS.index("jawOpen")] = 1
    chin = model.landmarks68[8]
    assert model.mesh(None, jaw)[chin, 1] < m0[chin, 1] - 1.0


def test_identity_scale(model):
    """ICT's identity deltas are unit-variance modes: N(0, 1) weights give cm-scale changes."""
    rms = np.sqrt((model.identity_deltas ** 2).mean(axis=(1, 2)))
    assert 0.1 < rms[0] < 0.5 and (np.diff(rms[:20]) <= 1e-3).all()


def test_triangles_parts_and_basis(model):
    tris, src = model.triangles()
    assert tris.shape == (2 * (model.face_sizes == 4).sum() + (model.face_sizes == 3).sum(), 3)
    assert tris.min() >= 0 and tris.max() < model.n_vertices and (np.diff(src) >= 0).all()
    assert model.part("Face")[0] == 0 and len(model.part("Iris left")) == 800
    ids = np.array([[0, 1, 2], [5, 6, 7]])
    w = np.array([[0.2, 0.3, 0.5], [1.0, 0.0, 0.0]], np.float32)
    rng = np.random.default_rng(1)
    idw, ex = rng.standard_normal((4, 100)), rng.uniform(0, 1, (4, 53))
    pts = model.basis(ids, w).points(idw, ex)
    full = model.mesh(idw, ex)
    np.testing.assert_allclose(pts, (full[:, ids] * w[..., None]).sum(2), atol=1e-4)


def test_ict_to_arkit():
    from mimic.addon.channels import ARKIT_52, INDEX
    from training.ict_model import EXPRESSION_INDEX, ict_to_arkit
    e = np.zeros(53)
    e[EXPRESSION_INDEX["eyeBlink_L"]] = 1.0
    e[EXPRESSION_INDEX["browInnerUp_L"]] = 0.6
    a = ict_to_arkit(e)
    assert a.shape == (len(ARKIT_52),) and a[INDEX["eyeBlinkLeft"]] == 1.0 and a[INDEX["eyeBlinkRight"]] == 0.0
    assert a[INDEX["browInnerUp"]] == pytest.approx(0.3) and np.isnan(a[INDEX["tongueOut"]])


def test_eye_rig(model):
    from training.ict_model import EyeRig
    rig = EyeRig(model)
    idw = np.random.default_rng(2).standard_normal(100)
    v = model.mesh(idw)
    same = rig.apply(v.copy(), idw, np.zeros((2, 2)))
    np.testing.assert_allclose(same, v, atol=1e-5)
    turned = rig.apply(v.copy(), idw, np.radians([[20.0, 0.0], [20.0, 0.0]]))
    c = rig.centres(idw)
    left = rig.eyeballs[1]
    np.testing.assert_allclose(np.linalg.norm(turned[left] - c[1], axis=1),
                               np.linalg.norm(v[left] - c[1], axis=1), atol=1e-4)
    # gaze yaw > 0 (towards the subject's left) moves the iris towards +x
    iris = model.part("Iris left")
    front = iris[v[iris, 2] > c[1, 2] + 1.0]
    assert turned[front, 0].mean() > v[front, 0].mean() + 0.3
    assert np.abs(turned[: model.part("Face")[-1]] - v[: model.part("Face")[-1]]).max() == 0


# -- conventions ------------------------------------------------------------------------------------
def _nose_and_eyes(model, rotation):
    from training import ict_params as P
    pts = model.neutral[[model.landmarks68[30], model.landmarks68[36], model.landmarks68[45]]]
    t = np.array([0.0, 0.0, -60.0]) - P.euler_to_rotation(*rotation) @ P.FACE_CENTRE
    cam = P.head_to_camera(pts, rotation, t)
    return P.project(cam, 500.0, 256, 256)


def test_projection_conventions(model):
    """yaw > 0: nose to image right; pitch > 0: nose down; roll > 0: image-right side up (pose.py)."""
    from mimic.addon.tracking import pose
    from training import ict_params as P
    for angles in ((0.3, -0.2, 0.1), (-0.5, 0.4, -0.2)):
        np.testing.assert_allclose(P.euler_to_rotation(*angles), pose.euler_to_rotation(*angles), atol=1e-12)
    front = _nose_and_eyes(model, (0.0, 0.0, 0.0))
    assert front[0, 0] == pytest.approx(127.5, abs=0.5)          # centred: cx = W/2 - 0.5
    yaw = _nose_and_eyes(model, (np.radians(20), 0.0, 0.0))
    pitch = _nose_and_eyes(model, (0.0, np.radians(15), 0.0))
    roll = _nose_and_eyes(model, (0.0, 0.0, np.radians(10)))
    eyes_mid = lambda p: p[1:, :2].mean(0)  # noqa: E731
    assert yaw[0, 0] - eyes_mid(yaw)[0] > front[0, 0] - eyes_mid(front)[0] + 3
    assert pitch[0, 1] - eyes_mid(pitch)[1] > front[0, 1] - eyes_mid(front)[1] + 2
    # landmarks68[45] is the subject's left eye: image right; roll > 0 raises it (smaller y)
    assert front[2, 0] > front[1, 0] and roll[2, 1] < roll[1, 1] - 3
    # nearer = smaller depth (the nose is in front of the eyes)
    assert front[0, 2] < front[1, 2]


def test_pose_recovered_by_project_solver(model):
    """pose.head_pose on clean generated landmarks recovers the sampled rotation (same conventions)."""
    need(TABLE, "the landmark correspondence table")
    from mimic.addon.tracking import pose
    from training.synth_landmarks import Generator
    gen = Generator(model=model, noise=None)
    params = gen.sample_params(6, np.random.default_rng(3))
    params["expression"][:] = 0
    lm = gen.clean(params)["landmarks"]
    for i in range(6):
        est = pose.head_pose(lm[i], 256, 256).rotation
        assert np.abs(np.degrees(est - params["rotation"][i])).max() < 6.0


def test_gaze_expression_roundtrip():
    from training import ict_params as P
    g = np.radians([[12.0, -8.0], [9.0, -8.0]])
    e = P.gaze_to_expression(g, np.zeros(53))
    np.testing.assert_allclose(P.expression_to_gaze(e), g, atol=1e-6)
    np.testing.assert_allclose(P.gazes_to_expressions(g[None], np.zeros((1, 53)))[0], e)


def test_samplers_deterministic_and_batched_matches():
    from training import ict_params as P
    a = P.sample_frame(np.random.default_rng(5), 256)
    b = P.sample_frame(np.random.default_rng(5), 256)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    rng = np.random.default_rng(6)
    one = np.stack([P.sample_expression(rng) for _ in range(3000)])
    many = P.sample_expressions(np.random.default_rng(7), 3000)
    assert np.abs((one > 0.05).mean(0) - (many > 0.05).mean(0)).max() < 0.05
    assert np.abs(one.mean(0) - many.mean(0)).max() < 0.03
    seq = P.sample_sequence(np.random.default_rng(8), 40, 256)
    ex = np.stack([f["expression"] for f in seq])
    assert len(seq) == 40 and np.abs(np.diff(ex, axis=0)).max() <= 0.6    # smooth (blinks are the fastest)


def test_render_samples_deterministic():
    from training.render_ict import sample
    f1, a1 = sample("train", 17, 0, 256)
    f2, a2 = sample("train", 17, 0, 256)
    f3, _ = sample("train", 18, 0, 256)
    np.testing.assert_array_equal(f1["identity"], f2["identity"])
    np.testing.assert_array_equal(a1["skin"], a2["skin"])
    assert not np.array_equal(f1["identity"], f3["identity"])
    v1, _ = sample("val", 41, 0, 256)
    v2, _ = sample("val", 42, 0, 256)
    np.testing.assert_array_equal(v1["identity"], v2["identity"])       # one sequence, one identity


# -- tables and the generator -------------------------------------------------------------------------
def test_correspondence_table(model):
    need(TABLE, "the landmark correspondence table (python training/correspondence.py)")
    from training.correspondence import REGION_NAMES, load_table
    t = load_table(TABLE)
    assert t["vertices"].shape == (478, 3) and t["weights"].shape == (478, 3)
    np.testing.assert_allclose(t["weights"].sum(1), 1.0, atol=1e-5)
    assert (t["weights"] >= -1e-6).all()
    face_last = model.part("Face")[-1]
    assert (t["vertices"][:468] <= face_last).all()
    eyes = np.concatenate([model.part("Eyeball right"), model.part("Eyeball left")])
    assert np.isin(t["vertices"][468:], eyes).all()
    assert len(t["region"]) == 478 and t["region"].max() < len(REGION_NAMES)
    assert np.median(t["median_px"]) < 4.0


def test_generator_shapes_and_determinism(generator):
    a = generator.generate(64, seed=11)
    b = generator.generate(64, seed=11)
    c = generator.generate(64, seed=12)
    assert a["landmarks"].shape == (64, 478, 3) and a["landmarks"].dtype == np.float32
    assert a["expression"].shape == (64, 53) and a["identity"].shape == (64, 100)
    assert a["rotation"].shape == (64, 3) and a["translation"].shape == (64, 3)
    assert a["image_size"].shape == (64, 2) and a["scale"].shape == (64,) and a["gaze"].shape == (64, 2, 2)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert not np.array_equal(a["landmarks"], c["landmarks"])
    assert np.isfinite(a["landmarks"]).all()
    np.testing.assert_allclose(a["landmarks"][:, :468, 2].mean(1), 0.0, atol=1e-3)
    assert (np.abs(a["rotation"]) <= np.radians([45, 25, 15]) + 1e-6).all()


def test_generator_yaw_moves_nose_right(generator):
    from training import ict_params as P
    params = generator.sample_params(2, np.random.default_rng(4))
    params["rotation"][:] = [[-0.4, 0, 0], [0.4, 0, 0]]
    params["translation"] = np.array([[0, 0, -80.0]] * 2) - P.euler_to_rotation(
        params["rotation"][:, 0], params["rotation"][:, 1], params["rotation"][:, 2]) @ P.FACE_CENTRE
    lm = generator.clean(params)["landmarks"]
    nose, eyes = lm[:, 1, 0], lm[:, [33, 263], 0].mean(1)
    assert nose[1] - eyes[1] > 5 and nose[0] - eyes[0] < -5
    # the landmark model's z: zero mean over the 468 mesh points, smaller = nearer (nose tip vs cheek contour)
    np.testing.assert_allclose(lm[:, :468, 2].mean(1), 0.0, atol=1e-6)
    assert (lm[:, 1, 2] < lm[:, [234, 454], 2].min(1) - 5).all()


def test_generator_noise_matches_scale(generator):
    """Generated noise has the magnitude the renders measured (median |noise| px at 256 px)."""
    out = generator.generate(256, seed=3, with_clean=True)
    err = np.linalg.norm(out["landmarks"][..., :2] - out["landmarks_clean"][..., :2], axis=-1)
    assert 0.5 < np.median(err) < 5.0


def test_render_matches_projection(tmp_path, model):
    """A tiny Cycles render of the grey face: its silhouette matches ict_params.project (subprocess,
    so bpy's factory reset stays out of this process)."""
    pytest.importorskip("bpy")
    script = f"""
import sys; sys.path.insert(0, {str(ROOT)!r})
import numpy as np, cv2
from training import render_ict as R, ict_params as P
from training.ict_model import ICTModel, EyeRig
m = ICTModel({str(ICT)!r}); rig = EyeRig(m)
frame, app = R.sample("grey", 1, 0, 64)
frame["rotation"] = np.array([0.3, 0.1, 0.1])
frame["translation"] = np.array([8.0, 5.0, -90.0]) - P.euler_to_rotation(*frame["rotation"]) @ P.FACE_CENTRE
app["background"] = np.array([0.0, 0.0, 0.0]); app["ambient"] = np.array(1.0)
cam = P.camera_vertices(m, rig, frame)
s = R.Scene(m, 64, samples=2, threads=1)
s.set_sample(cam, frame, app)
s.render({str(tmp_path / 'r.png')!r})
img = cv2.imread({str(tmp_path / 'r.png')!r})
uv = P.project(cam[m.part('Face')], frame['focal'], 64, 64)
x, y = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
ok = (x >= 0) & (x < 64) & (y >= 0) & (y < 64)
print('FRACTION', (img[y[ok], x[ok]].max(1) > 20).mean())
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    frac = float(out.stdout.split("FRACTION")[-1])
    assert frac > 0.97


def test_lash_option_adds_the_eyelash_cards(model):
    """``Scene(lashes=a)`` renders ICT's eyelash cards with their own material (alpha ``a``); the
    default leaves them out, as in the committed datasets (subprocess: bpy's factory reset)."""
    pytest.importorskip("bpy")
    script = f"""
import sys; sys.path.insert(0, {str(ROOT)!r})
import numpy as np
from training import render_ict as R
from training.ict_model import ICTModel
m = ICTModel({str(ICT)!r})
for lashes in (0.0, 0.35):
    s = R.Scene(m, 32, samples=1, threads=1, lashes=lashes)
    idx = np.zeros(len(s.mesh.polygons), np.int32)
    s.mesh.polygons.foreach_get("material_index", idx)
    lash = [i for i, mat in enumerate(s.mesh.materials) if mat.name.startswith("lash")][0]
    alpha = s.mesh.materials[lash].node_tree.nodes["Principled BSDF"].inputs["Alpha"].default_value
    print("LASH", lashes, int((idx == lash).sum()), round(alpha, 3), s.scene.cycles.transparent_max_bounces)
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    rows = [line.split()[1:] for line in out.stdout.splitlines() if line.startswith("LASH")]
    (a0, n0, al0, tb0), (a1, n1, al1, tb1) = rows
    assert int(n0) == 0 and int(n1) > 100          # the cards' faces appear only when asked for
    assert float(al1) == 0.35 and int(tb1) > 0 and int(tb0) == 0
