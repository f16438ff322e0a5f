"""ExprGen learning: the MLP regressor, the thesis's CMLP, ridge baseline, retrieval, the character
critic and the shipped human expression bank."""
from __future__ import annotations

import io

import numpy as np
import pytest

from support import ROOT
from mimic.addon.methods.exprgen import features as F
from mimic.addon.methods.exprgen import learn as L
from mimic.addon.tracking.expression import EMOTIONS

BANK = ROOT / "models" / "trained" / "exprgen_human_bank.npz"


def target(x):
    return np.c_[np.sin(3 * x[:, 0]) * np.cos(2 * x[:, 1]), x[:, 0] * x[:, 1]]


def test_mlp_fits_a_nonlinear_function_and_beats_linear():
    rng = np.random.default_rng(1)
    x = rng.uniform(-1, 1, (3000, 2))
    xt = rng.uniform(-1, 1, (500, 2))
    m = L.MLPRegressor(hidden=32, seed=3).fit(x, target(x))
    err = np.sqrt(((m.predict(xt) - target(xt)) ** 2).mean())
    lin = np.sqrt(((L.LinearRegressor().fit(x, target(x)).predict(xt) - target(xt)) ** 2).mean())
    assert err < 0.06 and lin > 3 * err
    assert m.predict(xt).shape == (500, 2) and m.predict(xt[0]).shape == (2,)
    assert len(m.history) < m.epochs or m.history[-1][1] <= min(h[1] for h in m.history) + 1e-9   # early stopping ran


def test_mlp_deterministic_and_roundtrip_through_npz():
    rng = np.random.default_rng(2)
    x = rng.uniform(-1, 1, (400, 3))
    y = np.tanh(x @ np.array([[1.0], [-2.0], [0.5]]))
    a = L.MLPRegressor(hidden=8, epochs=30, seed=7).fit(x, y)
    b = L.MLPRegressor(hidden=8, epochs=30, seed=7).fit(x, y)
    np.testing.assert_array_equal(a.predict(x), b.predict(x))
    c = L.MLPRegressor(hidden=8, epochs=30, seed=8).fit(x, y)
    assert not np.array_equal(a.predict(x), c.predict(x))
    buf = io.BytesIO()
    np.savez(buf, **a.to_dict("mlp_"))
    buf.seek(0)
    with np.load(buf) as d:
        back = L.MLPRegressor.from_dict(d, "mlp_")
    np.testing.assert_array_equal(back.predict(x), a.predict(x))
    assert back.config() == a.config()
    with pytest.raises(RuntimeError):
        L.MLPRegressor().predict(x)
    with pytest.raises(ValueError):
        L.MLPRegressor().fit(x, y[:10])


def test_cmlp_follows_the_thesis():
    assert L.cmlp_hidden(5, 3) == 4 and L.cmlp_hidden(4, 3) == 4 and L.cmlp_hidden(10, 20) == 15
    m = L.CMLP(6, 4)
    assert (m.hidden, m.batch, m.lr, m.optimizer, m.standardise) == (5, 10, 0.005, "sgd", False)
    rng = np.random.default_rng(0)
    primary = rng.uniform(0, 1, (300, 6))
    secondary = np.c_[primary[:, :2].mean(1), primary[:, 2] * primary[:, 3], 1 - primary[:, 4], primary[:, 5] ** 2]
    m.fit(primary, secondary)
    pred = m.predict(primary)
    base = ((secondary - secondary.mean(0)) ** 2).mean()
    assert ((pred - secondary) ** 2).mean() < 0.25 * base
    assert m.params["w1"].shape == (6, 5) and m.params["w2"].shape == (5, 4)
    d = m.to_dict()
    back = L.CMLP.from_dict(d)
    assert isinstance(back, L.CMLP) and back.hidden == 5
    np.testing.assert_array_equal(back.predict(primary), pred)
    with pytest.raises(ValueError):
        m.fit(primary[:, :5], secondary)


def test_ridge_recovers_a_linear_map():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(200, 4))
    w = rng.normal(size=(4, 2))
    y = x @ w + np.array([0.5, -1.0])
    m = L.LinearRegressor(l2=1e-8).fit(x, y)
    np.testing.assert_allclose(m.predict(x), y, atol=1e-4)
    np.testing.assert_allclose(L.LinearRegressor.from_dict(m.to_dict()).predict(x), m.predict(x))


def test_retrieve_picks_the_same_class_nearest_in_normalised_space():
    lib = np.array([[0.0, 0.0], [1.0, 0.0], [0.9, 0.1], [0.0, 1.0], [0.5, 0.5]])
    lib_cls = np.array([6, 3, 5, 5, 3])
    human = np.array([[0.95, 0.05], [0.95, 0.05], [0.0, 0.0], [0.0, 0.9]])
    hum_cls = np.array([3, 5, 6, 2])          # class 2: not in the library -> all poses
    idx, dist = L.retrieve(human, hum_cls, lib, lib_cls, np.ones(2), np.ones(2), return_distance=True)
    assert idx.tolist() == [1, 2, 0, 3]
    assert dist[2] == pytest.approx(0.0) and dist[3] == pytest.approx(0.1)
    # the character's features are 10x / 0.5x larger; normalising each side by its own spread undoes it
    scaled = lib * np.array([10.0, 0.5])
    assert L.retrieve(human, hum_cls, scaled, lib_cls, np.ones(2), np.array([10.0, 0.5])).tolist() == idx.tolist()
    assert L.retrieve(human, hum_cls, scaled, lib_cls, np.ones(2), np.ones(2)).tolist() != idx.tolist()
    np.testing.assert_allclose(L.feature_scale(np.array([[1.0, -4.0]] * 3 + [[0.0, 0.0]]), q=100), [1.0, 4.0])


def test_single_reach_is_how_far_one_control_alone_moves_each_feature():
    # pose 0 neutral; poses 1-3 move one control each (2 at two strengths); pose 4 mixes both and
    # moves the features further than either alone: it does not count
    values = np.array([[0, 0], [1, 0], [0, 0.5], [0, 1], [1, 1]], np.float64)
    feats = np.array([[0, 0], [0.3, -0.02], [0.0, -0.1], [0.01, -0.2], [0.9, -0.9]], np.float64)
    np.testing.assert_allclose(L.single_reach(feats, values), [0.3, 0.2], rtol=1e-6)
    # no single-control pose: the percentile spread over all poses
    mixed = np.array([[0, 0], [1, 1], [0.5, 0.5]], np.float64)
    np.testing.assert_allclose(L.single_reach(feats[[0, 4, 4]], mixed), L.feature_scale(feats[[0, 4, 4]]))


def test_human_reach_is_the_largest_single_coefficient_change_on_ict():
    from mimic.addon.methods.exprgen import features as F   # noqa: PLC0415
    from mimic.addon.channels import INDEX   # noqa: PLC0415
    reach = F.coefficient_reach()
    one = F.coefficient_features(np.eye(52))
    np.testing.assert_allclose(reach, np.abs(one).max(0), rtol=1e-6)
    # the jaw is what opens the mouth farthest, a blink what closes an eye
    assert np.argmax(np.abs(one[:, F.F_INDEX["mouth_opening"]])) == INDEX["jawOpen"]
    assert np.argmax(np.abs(one[:, F.F_INDEX["eyelid_opening_left"]])) == INDEX["eyeBlinkLeft"]


def test_character_classes_by_nearest_bank_centroid():
    bank = {"features": np.array([[0.0, 0.0], [0.1, 0.0], [2.0, 0.0], [2.2, 0.0], [0.0, -2.0]]),
            "classes": np.array([6, 6, 3, 3, 4]), "scale": np.array([2.0, 2.0]), "class_names": np.array(EMOTIONS)}
    poses = np.array([[0.9, 0.1], [0.05, 0.0], [0.0, -0.8]])      # already normalised by the character's spread
    assert L.character_classes(poses, bank, scale=bank["scale"]).tolist() == [3, 6, 4]


@pytest.fixture(scope="module")
def bank():
    assert BANK.exists(), f"{BANK} is missing: python training/build_exprgen_bank.py"
    return L.load_bank(BANK)


def test_bank_shapes_and_statistics(bank):
    n = len(bank["features"])
    assert 3000 <= n <= 10000 and BANK.stat().st_size < 2_000_000
    assert bank["coefficients"].shape == (n, 52) and bank["coefficients"].dtype == np.float16
    assert bank["features"].shape == (n, len(F.FEATURE_NAMES)) and bank["features"].dtype == np.float32
    assert tuple(bank["feature_names"]) == F.FEATURE_NAMES and tuple(bank["class_names"]) == EMOTIONS
    assert np.isfinite(bank["features"]).all()
    counts = np.bincount(bank["classes"], minlength=7)
    assert (counts >= 0.05 * n).all(), counts
    np.testing.assert_allclose(bank["scale"], np.percentile(np.abs(bank["features"]), 95, 0), rtol=1e-4)
    f, c = bank["features"], bank["classes"]
    neutral_views = f[bank["kind"] == 0]
    assert np.abs(np.median(neutral_views, 0)).max() < 0.01       # relative to the identity's neutral
    mean = {k: f[c == EMOTIONS.index(k)].mean(0) for k in EMOTIONS}
    i = F.F_INDEX
    assert mean["surprise"][i["mouth_opening"]] > 0.05 and mean["surprise"][i["brow_height_left"]] > 0.02
    assert mean["happy"][i["mouth_width"]] > 0.05
    assert mean["happy"][i["lip_corner_height_left"]] > 0 and mean["happy"][i["lip_corner_height_right"]] > 0
    assert mean["sad"][i["brow_inner_raise_left"]] > 0.01 and mean["angry"][i["brow_inner_distance"]] < 0
    assert mean["disgust"][i["upper_lip_height"]] > 0.03


def test_bank_classes_follow_the_documented_rules(bank):
    from training.build_exprgen_bank import classify   # noqa: PLC0415
    np.testing.assert_array_equal(classify(bank["coefficients"].astype(np.float32)), bank["classes"])


def test_bank_features_predict_coefficients_and_classes(bank):
    """Held-out identities: an MLP from the bank's features reads jawOpen, and the centroid critic
    labels most entries with their rule class."""
    from mimic.addon.channels import INDEX   # noqa: PLC0415
    test = bank["identity"] >= 270
    y = bank["coefficients"][:, [INDEX["jawOpen"], INDEX["mouthSmileLeft"]]].astype(np.float32)
    m = L.MLPRegressor(hidden=32, seed=0).fit(bank["features"][~test], y[~test])
    err = ((m.predict(bank["features"][test]) - y[test]) ** 2).mean(0)
    assert (err < 0.3 * y[test].var(0)).all(), err
    from mimic.addon.methods.exprgen.features import coefficient_reach   # noqa: PLC0415
    cls = L.character_classes(bank["features"][test] / coefficient_reach(), bank)
    assert (cls == bank["classes"][test]).mean() > 0.6


def test_shipped_data_files_are_checked_against_their_sha256(tmp_path, monkeypatch):
    import hashlib
    import json

    from mimic.addon import runtime
    from mimic.addon.errors import ModelError

    np.savez(tmp_path / "bank.npz", x=np.arange(3))
    digest = hashlib.sha256((tmp_path / "bank.npz").read_bytes()).hexdigest()
    (tmp_path / "bank.json").write_text(json.dumps({"sha256": digest}))
    monkeypatch.setattr(runtime, "MODELS_DIR", tmp_path)
    monkeypatch.setattr(runtime, "_checked", set())
    assert runtime.data_file("bank") == tmp_path / "bank.npz"
    np.savez(tmp_path / "other.npz", x=np.arange(4))
    (tmp_path / "other.json").write_text(json.dumps({"sha256": digest}))     # the wrong hash
    with pytest.raises(ModelError, match="does not match its recorded sha256"):
        runtime.data_file("other")
    with pytest.raises(ModelError, match="missing"):
        runtime.data_file("absent")
    # the committed bank and ICT points match their sidecars
    monkeypatch.setattr(runtime, "MODELS_DIR", ROOT / "models")
    runtime.data_file("trained/exprgen_human_bank")
    runtime.data_file("trained/exprgen_ict_points")
