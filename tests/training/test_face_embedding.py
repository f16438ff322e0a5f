"""dlib's face-recognition ResNet converted by training/dlib_to_onnx.py, checked against dlib itself (dlib-bin).

Faces of the shared stills (and a few obama.mp4 frames) are found with dlib's HOG detector and its 5-point
shape predictor (from the same face-recognition-models sdist); dlib cuts the 150x150 chips
(``dlib.get_face_chip``, padding 0.25) and computes the descriptors (no jitter); the converted model, run in
onnxruntime, must give the same 128 numbers to 1e-4 on the same chips. Then Mimic's run-time alignment
(``addon/tracking/identity.py``): its chip geometry on dlib's own 5 points against dlib's chips, and its chips
from the tracker's MediaPipe landmarks against dlib's, as embedding distances. Last, verification: same-person
and different-person distances over the stills and the clip, separated with a margin around dlib's 0.6.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
SOURCES = ROOT / ".cache" / "model_sources"
sys.path.insert(0, str(ROOT / "training"))
import dlib_to_onnx  # noqa: E402
from support import need  # noqa: E402

ort = pytest.importorskip("onnxruntime")

import embedding_check as check  # noqa: E402

DAT, SHAPE_5, PEOPLE, VIDEO = check.DAT, check.SHAPE_5, check.PEOPLE, check.VIDEO
TOLERANCE = 1e-4                      # max |onnx - dlib| over every descriptor value
MIN_MARGIN = 0.15                     # min different-person distance - max same-person distance


@pytest.fixture(scope="module")
def dlib():
    return pytest.importorskip("dlib", reason="dlib-bin (dev-only reference, requirements.txt)")


@pytest.fixture(scope="module")
def sources() -> Path:
    need(SOURCES / DAT, "the dlib model (training/fetch_sources.py extracts it)")
    return need(SOURCES / SHAPE_5, "dlib's 5-point model (training/fetch_sources.py extracts it)")


@pytest.fixture(scope="module")
def converted(sources, tmp_path_factory) -> Path:
    return dlib_to_onnx.convert(SOURCES / DAT, tmp_path_factory.mktemp("onnx") / "face_embedding.onnx")


@pytest.fixture(scope="module")
def session(converted):
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(str(converted), opts, providers=["CPUExecutionProvider"])


_onnx_embed = check.onnx_embed


@pytest.fixture(scope="module")
def pictures(media) -> list[tuple[str, np.ndarray]]:
    """(name, BGR image): the stills, then every 9th frame of obama.mp4."""
    for name in list(PEOPLE) + [VIDEO]:
        need(media / name, "a shared test photo or clip")
    out = check.pictures(media)
    assert len(out) == len(PEOPLE) + 7, [n for n, _ in out]
    return out


@pytest.fixture(scope="module")
def dlib_faces(dlib, sources, pictures) -> list[dict]:
    """Every face dlib finds: its 5 points, dlib's chip and dlib's descriptor (aligned-chip and whole-image)."""
    faces = check.dlib_faces(dlib, pictures, SOURCES)
    assert len(faces) >= 15, len(faces)
    return faces


# ------------------------------------------------------------------------------------ the converter
def test_reader_reads_the_whole_network(sources):
    layers = dlib_to_onnx.read_dat(SOURCES / DAT)   # raises unless every byte is accounted for
    kinds = [layer.node.kind for layer in layers]
    assert kinds[0] == "input" and kinds[-1] == "loss_metric"
    assert {k: kinds.count(k) for k in ("con", "affine", "relu", "add_prev", "fc")} == \
        {"con": 29, "affine": 29, "relu": 29, "add_prev": 14, "fc": 1}
    np.testing.assert_allclose(layers[0].params["means"], [122.782, 117.001, 104.298], rtol=0, atol=1e-4)
    n_params = sum(v.size for layer in layers for k, v in layer.params.items() if k in ("weight", "bias"))
    assert 5_500_000 < n_params < 5_700_000, n_params


def test_signature(converted):
    import onnx
    model = onnx.load(str(converted))
    onnx.checker.check_model(model, full_check=True)
    assert model.ir_version == 8
    assert [(o.domain, o.version) for o in model.opset_import] == [("", 17)]
    sess = ort.InferenceSession(str(converted), providers=["CPUExecutionProvider"])
    assert [(i.name, i.shape) for i in sess.get_inputs()] == [("image", ["N", 150, 150, 3])]
    assert [(o.name, o.shape) for o in sess.get_outputs()] == [("embedding", ["N", 128])]
    meta = model.metadata_props
    assert {p.key for p in meta} >= {"preprocessing", "license", "source", "distance_threshold"}


def test_embeddings_match_dlib(session, dlib_faces):
    chips = np.stack([f["chip"] for f in dlib_faces])
    ref = np.stack([f["descriptor"] for f in dlib_faces])
    # (dlib's whole-image call cuts the very same chip)
    np.testing.assert_array_equal(ref, np.stack([f["descriptor_image"] for f in dlib_faces]))
    got = _onnx_embed(session, chips)
    diff = float(np.abs(got - ref).max())
    print(f"\nface_embedding vs dlib: {len(chips)} chips, max |diff| {diff:.2e}, "
          f"|descriptor| {np.linalg.norm(ref, axis=1).min():.3f}..{np.linalg.norm(ref, axis=1).max():.3f}")
    assert diff <= TOLERANCE
    # batching does not change the result
    np.testing.assert_allclose(_onnx_embed(session, chips[:1])[0], got[0], rtol=0, atol=1e-6)


def test_built_model_is_current(models_dir, converted):
    built = models_dir / "face_embedding.onnx"
    assert built.exists(), "models/face_embedding.onnx missing: rerun training/build_models.py"
    assert built.read_bytes() == converted.read_bytes(), (
        "models/face_embedding.onnx differs from what training/dlib_to_onnx.py produces now: "
        "rerun training/build_models.py")


# ------------------------------------------------------------------------------ run-time alignment
def test_chip_geometry_matches_dlib(session, dlib_faces):
    """identity.face_chip on dlib's own 5 points cuts dlib's chip (the pyramid filter differs slightly)."""
    from mimic.addon.tracking import identity
    pixel, dist = [], []
    for f in dlib_faces:
        mine = identity.face_chip(f["rgb"], f["points"])
        scale = float(np.hypot(*identity.chip_to_image(f["points"])[:, 0]))
        pixel.append((scale, float(np.abs(mine.astype(np.float64) - f["chip"]).mean())))
        dist.append(float(identity.distance(_onnx_embed(session, mine[None])[0], f["descriptor"])))
    direct = [p for s, p in pixel if s <= 2.0]        # no pyramid level: plain bilinear in both
    print(f"\nchip from dlib's points vs dlib's chip: mean |pixel diff| {max(direct):.2f} max (no pyramid, "
          f"{len(direct)} chips), {max(p for _, p in pixel):.2f} max (all); embedding distance "
          f"mean {np.mean(dist):.4f} max {max(dist):.4f}")
    assert direct and max(direct) < 1.0
    assert max(p for _, p in pixel) < 3.0
    assert max(dist) < 0.06


@pytest.fixture(scope="module")
def mimic_faces(media, models_dir, pictures) -> list[dict]:
    """Every face Mimic's tracker finds on the pictures, with its run-time embedding."""
    return check.mimic_faces(media, pictures)


def test_mediapipe_alignment_close_to_dlib(dlib_faces, mimic_faces):
    """The chip from the tracker's landmarks embeds close to dlib's own chip of the same face."""
    from mimic.addon.tracking import identity
    dist = []
    for f in dlib_faces:
        centre = f["points"].mean(0)
        near = [m for m in mimic_faces if m["name"] == f["name"]]
        m = min(near, key=lambda m: np.linalg.norm(identity.five_points(m["landmarks"]).mean(0) - centre))
        eyes = np.linalg.norm(f["points"][0] - f["points"][2])
        assert np.linalg.norm(identity.five_points(m["landmarks"]).mean(0) - centre) < 0.3 * eyes, f["name"]
        dist.append(float(identity.distance(m["embedding"], f["descriptor"])))
    worst = int(np.argmax(dist))
    print(f"\nMediaPipe-aligned chip vs dlib's chip ({len(dist)} faces): embedding distance "
          f"mean {np.mean(dist):.3f} median {np.median(dist):.3f} max {max(dist):.3f} ({dlib_faces[worst]['name']})")
    # (the worst is emma_input.jpg's turned head: dlib's own descriptor of that face moves by 0.24 when only its
    # detector's upsampling changes from 0 to 1, so a different landmark model moves it more)
    assert np.mean(dist) < 0.15 and max(dist) < 0.45


def test_verification_separates_people(mimic_faces):
    from mimic.addon.tracking.identity import SAME_PERSON_DISTANCE
    v = check.verification(mimic_faces)
    same, diff = v["same_max"], v["different_min"]
    print(f"\nverification ({v['faces']} faces, {v['same_pairs']} same-person / {v['different_pairs']} different "
          f"pairs): same max {same[0]:.3f} ({same[1]} / {same[2]}), different min {diff[0]:.3f} ({diff[1]} / "
          f"{diff[2]}), margin {v['margin']:.3f}; obama.jpg-biden.jpg {v['obama_biden']:.3f}, obama.jpg-obama.mp4 "
          f"{v['obama_video'][0]:.3f}..{v['obama_video'][1]:.3f}")
    assert same[0] < SAME_PERSON_DISTANCE <= diff[0]
    assert v["margin"] >= MIN_MARGIN
    assert v["obama_video"][1] < 0.5 and v["obama_biden"] > 0.7
