"""The project's own expression network (training/mimic_model.py, train_mimic.py) and the ``mimic`` estimator.

* a few seeded training steps on tiny analytic data reduce the loss;
* the exported ONNX matches the torch network within 1e-4;
* a run from a stages 1-2 checkpoint (``--pretrained``) exports the same model as the run that wrote it;
* the committed model's sha256 is recorded and checked when it is opened;
* the estimator gives 52 channels, tongueOut NaN, the rest in [0, 1]; refine_track keeps the shape;
* the committed model clearly beats the MediaPipe baseline (MAE over all and over active entries) on
  analytic samples made at test time from ../shared.

The training and accuracy checks need ../shared/data/ict_facekit (skip without it, fail under CI=true).
"""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from support import ROOT, SHARED, need

torch = pytest.importorskip("torch")

ICT = SHARED / "ict_facekit" / "ict_face_model.npz"
TRAINED = ROOT / "models" / "trained"
ONNX = TRAINED / "mimic_expression.onnx"
CONFIG = TRAINED / "mimic_expression.json"


@pytest.fixture(scope="module")
def generator():
    need(ICT, "the packed ICT-FaceKit model is needed to make training samples")
    from training.synth_landmarks import Generator
    return Generator()


@pytest.fixture(scope="module")
def config() -> dict:
    return json.loads(CONFIG.read_text())


def _landmarks(n: int = 6, seed: int = 0) -> np.ndarray:
    """Face-like (n, 478, 3) image landmarks without ../shared: the canonical face mesh (models/),
    irises at the eye centres, scaled, shifted, slightly rotated and jittered."""
    from mimic.addon.tracking import pose
    g = pose.geometry().vertices
    iris = []
    for outer, inner, _ in pose.EYES:
        c = (g[outer] + g[inner]) / 2
        iris += [c] + [c + d for d in ([0.5, 0, 0], [0, 0.5, 0], [-0.5, 0, 0], [0, -0.5, 0])]
    base = np.concatenate([g, np.array(iris)])
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        a = rng.uniform(-0.15, 0.15)
        r = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        p = base @ r.T * rng.uniform(8, 14) + rng.normal(0, 0.05, base.shape)
        out.append(np.c_[p[:, 0] + 320, 240 - p[:, 1], -p[:, 2]])
    return np.array(out, np.float32)


def test_training_steps_reduce_loss(generator):
    from training import train_mimic as T
    args = T.parse(["--tiny", "--seed", "3"])
    torch.manual_seed(3)
    tr = T.Trainer(args, generator)
    b = T.prepare(generator.generate(256, seed=3, with_clean=True), args.k, tr.ref, tr.zs)
    tr.net.set_input_stats(b["x"])
    bt = {k: torch.as_tensor(v) for k, v in b.items()}
    tr.net.train()
    opt = torch.optim.Adam(tr.net.parameters(), lr=3e-3)
    first = None
    for _ in range(25):
        loss, _ = tr.loss(bt, 1.0, hint_p=0.0)
        first = float(loss.detach()) if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    last = float(tr.loss(bt, 1.0, hint_p=0.0)[0].detach())
    assert last < 0.8 * first, (first, last)


def test_pretrained_checkpoint_round_trip(generator, tmp_path):
    from training import train_mimic as T
    ckpt = tmp_path / "stages12.pt"
    for out in ("a", "b"):          # a: trains stages 1-2 and writes the checkpoint; b: loads it
        T.main(["--tiny", "--seed", "5", "--out", str(tmp_path / out), "--pretrained", str(ckpt)])
        assert ckpt.exists()
    a, b = (json.loads((tmp_path / o / "mimic_expression.json").read_text()) for o in ("a", "b"))
    assert a["sha256"] == b["sha256"]
    assert a["hint_sigma"] == b["hint_sigma"]
    with pytest.raises(SystemExit, match="other settings"):      # stages 1-2 trained otherwise: not reused
        T.main(["--tiny", "--seed", "6", "--out", str(tmp_path / "c"), "--pretrained", str(ckpt)])


def test_onnx_matches_torch(tmp_path, config):
    import onnxruntime as ort
    from training import mimic_model as M
    regions = {k: np.asarray(v) for k, v in config["regions"].items()}
    torch.manual_seed(0)
    net = M.MimicNet(regions, 8, width_global=48, width_region=32, context=16, mix=24, width_head=16)
    x = _landmarks(16)
    from mimic.addon.tracking.estimators.mimic import normalise
    norm = config["normalisation"]
    xn = normalise(x, np.array(norm["rigid"]), np.array(norm["reference"]), norm["z_scale"])[0]
    net.set_input_stats(xn)
    for p in net.parameters():          # non-trivial weights everywhere
        p.data.normal_(0, 0.2)
    path = tmp_path / "m.onnx"
    M.export_onnx(net, path)
    rng = np.random.default_rng(1)
    hint = rng.standard_normal((16, 8)).astype(np.float32)
    on = (rng.random((16, 1)) < 0.5).astype(np.float32)
    ref = [t.detach().numpy() for t in net.eval()(torch.as_tensor(xn), torch.as_tensor(hint), torch.as_tensor(on))]
    got = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(
        None, {"landmarks": xn, "identity_hint": hint, "hint_on": on})
    for r, g in zip(ref, got):
        assert r.shape == g.shape
        np.testing.assert_allclose(g, r, atol=1e-4)
    rot = got[1]
    np.testing.assert_allclose(rot @ rot.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rot.shape), atol=1e-4)


def test_committed_model_hash_and_size(tmp_path, config, monkeypatch):
    import hashlib

    from mimic.addon import runtime
    from mimic.addon.errors import ModelError
    data = ONNX.read_bytes()
    assert hashlib.sha256(data).hexdigest() == config["sha256"] == runtime.expected_sha256("trained/mimic_expression")
    assert len(data) <= 5_000_000
    assert config["onnx_max_abs_diff_vs_torch"] <= 1e-4
    # a file that does not match its recorded hash is refused
    (tmp_path / "trained").mkdir()
    bad = bytearray(data)
    bad[-1] ^= 1
    (tmp_path / "trained" / "mimic_expression.onnx").write_bytes(bytes(bad))
    shutil.copy(CONFIG, tmp_path / "trained" / "mimic_expression.json")
    monkeypatch.setattr(runtime, "MODELS_DIR", tmp_path)
    with pytest.raises(ModelError, match="sha256"):
        runtime.load("trained/mimic_expression", threads=3)


def test_estimator_channels():
    from mimic.addon.tracking import estimators
    from mimic.addon.channels import ARKIT_52, INDEX
    from mimic.addon.tracking.estimators import FaceObservation
    assert "mimic" in estimators.names()
    est = estimators.create("mimic")
    lms = _landmarks(6)
    c = np.stack([est.estimate(FaceObservation(None, lm, None)) for lm in lms])
    assert c.shape == (6, 52) and c.dtype == np.float32
    assert np.isnan(c[:, INDEX["tongueOut"]]).all()
    rest = np.delete(c, INDEX["tongueOut"], axis=1)
    assert np.isfinite(rest).all() and (rest >= 0).all() and (rest <= 1).all()
    assert int(est.produces.sum()) == len(ARKIT_52) - 1
    refined = est.refine_track(c, lms)
    assert refined.shape == c.shape and np.isnan(refined[:, INDEX["tongueOut"]]).all()
    out = est.predict(lms)
    r = out["rotation"]
    np.testing.assert_allclose(r @ r.transpose(0, 2, 1), np.broadcast_to(np.eye(3), r.shape), atol=1e-4)
    assert out["identity"].shape == (6, est.k)


def test_bundled_model_beats_baseline(generator):
    """Analytic samples (the ICT model + the measured landmark noise), made now, never seen in training."""
    from mimic.addon.tracking import estimators
    from mimic.addon.tracking.estimators import FaceObservation
    from training.ict_model import ict_to_arkit
    d = generator.generate(600, seed=20240611)
    truth = np.nan_to_num(ict_to_arkit(d["expression"]))[:, :51]
    ours = estimators.create("mimic")
    base = estimators.create("mediapipe")
    lm = d["landmarks"]
    c_ours = ours.arkit(ours.predict(lm)["expression"])[:, :51]
    c_base = np.nan_to_num(np.stack([base.estimate(FaceObservation(None, x, None)) for x in lm]))[:, :51]
    act = truth > 0.1
    mae = {n: np.abs(c - truth).mean() for n, c in (("mimic", c_ours), ("mediapipe", c_base))}
    mae_act = {n: np.abs(c - truth)[act].mean() for n, c in (("mimic", c_ours), ("mediapipe", c_base))}
    assert mae["mimic"] <= 0.75 * mae["mediapipe"], mae
    # a clear win per frame, without the per-track personalisation and smoothing (the gate of
    # 0.5x on the val renders is scored by bench_accuracy.py, docs/benchmarks.md)
    assert mae_act["mimic"] <= 0.7 * mae_act["mediapipe"], mae_act


def test_rendered_dev_sequences_group_and_order(monkeypatch):
    """``seqdev`` renders become one sequence each, frames in order, frames without a face left out."""
    from training import correspondence, train_mimic
    rng = np.random.default_rng(3)
    seq = np.array([1, 0, 1, 0, 1, 0])
    frame = np.array([2, 1, 0, 0, 1, 2])
    found = np.array([True, True, True, True, False, True])
    lms = rng.normal(size=(6, 478, 3)).astype(np.float32)
    expr = rng.random((6, 53)).astype(np.float32)
    fake = {"sequence": seq, "sequence_frame": frame, "obs_found": found, "obs_landmarks": lms, "expression": expr}
    monkeypatch.setattr(correspondence, "load_split", lambda split: fake if split == "seqdev" else {})
    out = train_mimic.rendered_dev_sequences()
    assert len(out) == 2
    np.testing.assert_array_equal(out[0]["landmarks"], lms[[3, 1, 5]])      # sequence 0: frames 0, 1, 2
    np.testing.assert_array_equal(out[1]["landmarks"], lms[[2, 0]])         # sequence 1: frame 1 had no face
    np.testing.assert_array_equal(out[1]["expression"], expr[[2, 0]])


def test_rendered_dev_sequences_absent(monkeypatch):
    from training import correspondence, train_mimic

    def missing(split):
        raise FileNotFoundError(split)
    monkeypatch.setattr(correspondence, "load_split", missing)
    assert train_mimic.rendered_dev_sequences() == []


def test_index_ranges():
    from training.train_mimic import index_ranges
    assert index_ranges(np.array([5, 0, 1, 2, 4000, 4001, 7, 6])) == [[0, 2], [5, 7], [4000, 4001]]
    assert index_ranges(np.array([], int)) == []
