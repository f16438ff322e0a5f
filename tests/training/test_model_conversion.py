"""The project's TFLite -> ONNX converter (training/tflite_to_onnx.py) against the reference interpreter.

Each face model is converted afresh into a temporary folder and run in onnxruntime (CPU provider, one
thread) and in ai-edge-litert on real inputs made from the shared media: whole letterboxed images for the
two detectors, a face crop (found with the converted detector) for the landmark model, that model's
landmarks for the blendshape model, and eye crops for the iris model. Every output must agree to
``1e-3 x (max - min)`` of the reference output, the range taken over all samples of that output (so the
single-value presence outputs have a range too). A last test checks that models/ holds what the converter
produces now.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
SOURCES = ROOT / ".cache" / "model_sources"
sys.path.insert(0, str(ROOT / "training"))
import tflite_to_onnx  # noqa: E402

ort = pytest.importorskip("onnxruntime")
litert = pytest.importorskip("ai_edge_litert.interpreter")

TOLERANCE = 1e-3  # of the reference output's range
IMAGES = ("obama.jpg", "biden.jpg", "two_people.jpg", "emma_input.jpg")
VIDEO_FRAMES = ("obama.mp4", (0, 20, 40))


# ---------------------------------------------------------------------- fixtures
from support import need as _need  # noqa: E402


class Pair:
    """One model converted to ONNX, run in onnxruntime and (as reference) in LiteRT."""

    def __init__(self, tflite_path: Path, onnx_path: Path):
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        self.onnx_path = onnx_path
        self.session = ort.InferenceSession(str(onnx_path), opts, providers=["CPUExecutionProvider"])
        self.interp = litert.Interpreter(model_path=str(tflite_path), num_threads=1)
        self.interp.allocate_tensors()
        self.input = self.interp.get_input_details()[0]
        self.outputs = self.interp.get_output_details()
        self.got: list[dict[str, np.ndarray]] = []
        self.ref: list[dict[str, np.ndarray]] = []

    def run(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """Run both engines on ``x``, keep both results, return the reference outputs by name."""
        x = np.ascontiguousarray(x, dtype=np.float32).reshape(self.input["shape"])
        names = [o.name for o in self.session.get_outputs()]
        self.got.append(dict(zip(names, self.session.run(None, {self.session.get_inputs()[0].name: x}))))
        self.interp.set_tensor(self.input["index"], x)
        self.interp.invoke()
        self.ref.append({o["name"]: self.interp.get_tensor(o["index"]).copy() for o in self.outputs})
        return self.ref[-1]

    def ratios(self) -> dict[str, float]:
        """max |onnx - reference| / (max - min of the reference) per output, over all runs so far."""
        out = {}
        for name in self.ref[0]:
            ref = np.stack([r[name] for r in self.ref])
            got = np.stack([g[name] for g in self.got])
            assert got.shape == ref.shape, (name, got.shape, ref.shape)
            span = float(ref.max() - ref.min())
            assert span > 0, f"{name}: reference output is constant over the samples"
            out[name] = float(np.abs(got - ref).max()) / span
        return out

    def assert_agree(self) -> None:
        ratios = self.ratios()
        print(f"\n{self.onnx_path.stem}: {len(self.ref)} samples, max|diff|/range " +
              ", ".join(f"{k} {v:.2e}" for k, v in ratios.items()))
        bad = {k: v for k, v in ratios.items() if not v <= TOLERANCE}
        assert not bad, f"{self.onnx_path.name}: max|diff| / range above {TOLERANCE}: {bad} (all: {ratios})"


@pytest.fixture(scope="module")
def sources() -> Path:
    return _need(SOURCES, "the TFLite sources (training/fetch_sources.py extracts them)")


@pytest.fixture(scope="module")
def converted(sources, tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("onnx")
    paths = {}
    for stem in tflite_to_onnx.FACE_MODELS:
        paths[stem] = out / f"{stem}.onnx"
        tflite_to_onnx.convert(sources / f"{stem}.tflite", paths[stem])
    return paths


def _pair(sources, converted, stem) -> Pair:
    return Pair(sources / f"{stem}.tflite", converted[stem])


@pytest.fixture(scope="module")
def frames(shared_data) -> list[tuple[str, np.ndarray]]:
    """The real test pictures as RGB uint8: four photos and a few frames of obama.mp4."""
    media = _need(shared_data / "media", "the shared test media")
    out = []
    for name in IMAGES:
        bgr = cv2.imread(str(_need(media / name, "a shared test photo")))
        assert bgr is not None, name
        out.append((name, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)))
    video, wanted = VIDEO_FRAMES
    cap = cv2.VideoCapture(str(_need(media / video, "the shared test clip")))
    index = 0
    while index <= max(wanted):
        ok, bgr = cap.read()
        if not ok:
            break
        if index in wanted:
            out.append((f"{video}#{index}", cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)))
        index += 1
    cap.release()
    assert len(out) == len(IMAGES) + len(wanted), [n for n, _ in out]
    return out


@pytest.fixture(scope="module")
def subset_146(shared_data) -> np.ndarray:
    facts = json.loads(_need(shared_data / "mediapipe" / "facts.json", "MediaPipe facts").read_text())
    subset = np.array(facts["blendshape_model"]["landmark_subset_146"])
    assert subset.shape == (146,)
    return subset


# ---------------------------------------------------------------------- image helpers
def letterbox(rgb: np.ndarray, size: int):
    """Pad to a centred square, resize to ``size``; return the image and the map back (scale, ox, oy)."""
    h, w = rgb.shape[:2]
    side = max(h, w)
    ox, oy = (side - w) // 2, (side - h) // 2
    square = np.zeros((side, side, 3), np.uint8)
    square[oy:oy + h, ox:ox + w] = rgb
    return cv2.resize(square, (size, size), interpolation=cv2.INTER_AREA), side / size, ox, oy


def square_crop(rgb: np.ndarray, cx: float, cy: float, side: float, size: int) -> np.ndarray:
    """An axis-aligned square of ``side`` pixels centred on (cx, cy), resized to ``size`` (black outside)."""
    k = side / size
    affine = np.float32([[k, 0, cx - side / 2], [0, k, cy - side / 2]])
    return cv2.warpAffine(rgb, affine, (size, size), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_CONSTANT)


def short_range_anchors() -> np.ndarray:
    """Anchor centres of the 128-px detector (strides 8, 16, 16, 16; 2 anchors per layer and cell)."""
    centres = []
    for grid, per_cell in ((16, 2), (8, 6)):
        for y in range(grid):
            for x in range(grid):
                centres += [((x + 0.5) / grid, (y + 0.5) / grid)] * per_cell
    return np.array(centres)


def detector_input(rgb: np.ndarray, size: int):
    img, scale, ox, oy = letterbox(rgb, size)
    return (img.astype(np.float32) / 127.5 - 1.0)[None], scale, ox, oy


def face_crop(detector, rgb: np.ndarray) -> np.ndarray:
    """256-px crop around the converted detector's best face (box scaled 1.5x, made square)."""
    x, scale, ox, oy = detector_input(rgb, 128)
    regressors, scores = detector.run(None, {detector.get_inputs()[0].name: x})
    best = int(scores[0, :, 0].argmax())
    assert scores[0, best, 0] > 0, "no face above 0.5 in a picture that has one"
    box = regressors[0, best]
    anchor = short_range_anchors()[best] * 128
    cx, cy = (anchor + box[:2]) * scale - (ox, oy)
    return square_crop(rgb, cx, cy, 1.5 * max(box[2], box[3]) * scale, 256)


# ---------------------------------------------------------------------- tests
@pytest.mark.parametrize("stem", tflite_to_onnx.FACE_MODELS)
def test_signature_is_drop_in(sources, converted, stem):
    import onnx

    model = onnx.load(str(converted[stem]))
    onnx.checker.check_model(model, full_check=True)
    assert model.ir_version == 8
    assert [(o.domain, o.version) for o in model.opset_import] == [("", 17)]
    pair = _pair(sources, converted, stem)
    tfl_in = [(d["name"], list(d["shape"])) for d in pair.interp.get_input_details()]
    tfl_out = [(d["name"], list(d["shape"])) for d in pair.outputs]
    assert [(i.name, i.shape) for i in pair.session.get_inputs()] == tfl_in
    assert [(o.name, o.shape) for o in pair.session.get_outputs()] == tfl_out
    ops = {n.op_type for n in model.graph.node}
    assert not ops & {"Cast", "DequantizeLinear"}, "weights must be folded to float32 constants"
    # layout tracking: Transposes only at the NHWC boundary and for layout-sensitive ops
    assert sum(n.op_type == "Transpose" for n in model.graph.node) <= 5


def test_face_detector_matches_on_whole_images(sources, converted, frames):
    pair = _pair(sources, converted, "face_detector")
    for name, rgb in frames:
        ref = pair.run(detector_input(rgb, 128)[0])
        assert ref["classificators"].max() > 0, f"{name}: reference finds no face"
    pair.assert_agree()


def test_full_range_detector_matches_on_whole_images(sources, converted, frames):
    pair = _pair(sources, converted, "face_detection_full_range_sparse")
    for name, rgb in frames:
        ref = pair.run(detector_input(rgb, 192)[0])
        assert ref["Identity_1"].max() > 0, f"{name}: reference finds no face"
    pair.assert_agree()


@pytest.fixture(scope="module")
def face_crops(converted, frames) -> list[tuple[str, np.ndarray]]:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    detector = ort.InferenceSession(str(converted["face_detector"]), opts, providers=["CPUExecutionProvider"])
    return [(name, face_crop(detector, rgb)) for name, rgb in frames]


@pytest.fixture(scope="module")
def landmark_pair(sources, converted, frames, face_crops) -> Pair:
    """The landmark model run on every face crop, then on one non-face crop (a photo's corner)."""
    pair = _pair(sources, converted, "face_landmarks_detector")
    for _, crop in face_crops:
        pair.run(crop.astype(np.float32)[None] / 255.0)
    rgb = dict(frames)["obama.jpg"]
    corner = square_crop(rgb, 0.12 * rgb.shape[1], 0.12 * rgb.shape[0], 0.22 * min(rgb.shape[:2]), 256)
    pair.run(corner.astype(np.float32)[None] / 255.0)
    return pair


def test_landmarks_match_on_face_crops(landmark_pair):
    landmark_pair.assert_agree()
    presence = np.array([r["Identity_1"].item() for r in landmark_pair.ref])
    assert (presence[:-1] > 5).all() and presence[-1] < -5, presence  # face-presence logit: faces vs corner
    points = landmark_pair.ref[0]["Identity"].reshape(478, 3)
    assert (points[:, :2] > 0).all() and (points[:, :2] < 256).all()  # x, y in 256-px crop pixels


def test_blendshapes_match_on_real_landmarks(sources, converted, landmark_pair, subset_146):
    pair = _pair(sources, converted, "face_blendshapes")
    for ref in landmark_pair.ref[:-1]:  # face crops only
        points = ref["Identity"].reshape(478, 3)[subset_146, :2]
        scores = pair.run(points[None])["StatefulPartitionedCall:0"]
        assert scores.shape == (52,) and (scores >= 0).all() and (scores <= 1).all()
    pair.assert_agree()


def test_iris_matches_on_eye_crops(sources, converted, face_crops, landmark_pair):
    pair = _pair(sources, converted, "iris_landmark")
    for (name, crop), ref in zip(face_crops, landmark_pair.ref):
        points = ref["Identity"].reshape(478, 3)
        for corners, iris_centre in (((33, 133), 468), ((362, 263), 473)):
            a, b = points[list(corners), :2]
            centre, side = (a + b) / 2, 2.3 * float(np.linalg.norm(a - b))
            eye = square_crop(crop, centre[0], centre[1], side, 64)
            out = pair.run(eye.astype(np.float32)[None] / 255.0)
            # cross-check: the iris model's iris centre lands where the landmark model put it
            expected = (points[iris_centre, :2] - centre) / side * 64 + 32
            assert np.abs(out["output_iris"][0, :2] - expected).max() < 4, (name, out["output_iris"][0, :2], expected)
    pair.assert_agree()


@pytest.mark.parametrize("stem", tflite_to_onnx.FACE_MODELS)
def test_built_models_are_current(models_dir, converted, stem):
    built = models_dir / f"{stem}.onnx"
    assert built.read_bytes() == converted[stem].read_bytes(), (
        f"models/{built.name} differs from what training/tflite_to_onnx.py produces now: "
        "rerun training/build_models.py")
