"""The face-embedding checks of issue 11, shared by the tests (tests/training/test_face_embedding.py) and the
benchmark (``cli.py bench-faces``): the converted dlib ResNet against dlib itself on dlib's own chips, and
verification with Mimic's run-time embeddings on the shared stills and obama.mp4 frames.

Development-only (dlib-bin is the dev-only reference runtime; nothing here ships).
"""
from __future__ import annotations

import itertools
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SOURCES = ROOT / ".cache" / "model_sources"
DAT = "dlib_face_recognition_resnet_model_v1.dat"
SHAPE_5 = "shape_predictor_5_face_landmarks.dat"
# people on the shared stills, faces in left-to-right order (as the photos show them)
PEOPLE = {"obama.jpg": ["obama"], "biden.jpg": ["biden"], "two_people.jpg": ["obama", "biden"],
          "trump_hillary.jpg": ["trump", "clinton"], "emma_input.jpg": ["emma", "emma", "emma"],
          "JianzhuGuo.jpg": ["guo"]}
VIDEO, VIDEO_STEP = "obama.mp4", 9    # obama.mp4 frames 0, 9, ..., 54: Obama


def pictures(media: Path) -> list[tuple[str, np.ndarray]]:
    """(name, BGR image): the stills, then every VIDEO_STEP-th frame of obama.mp4 (``name#index``)."""
    out = []
    for name in PEOPLE:
        bgr = cv2.imread(str(media / name))
        if bgr is None:
            raise FileNotFoundError(media / name)
        out.append((name, bgr))
    from mimic.addon.io.video import open_source
    out += [(f"{VIDEO}#{f.index}", f.image) for f in open_source(media / VIDEO).iter_frames()
            if f.index % VIDEO_STEP == 0]
    return out


def dlib_faces(dlib, pics, sources: Path = SOURCES) -> list[dict]:
    """Every face dlib finds: its 5 points, dlib's chip and dlib's descriptor (aligned-chip and whole-image)."""
    detector = dlib.get_frontal_face_detector()
    shape_predictor = dlib.shape_predictor(str(sources / SHAPE_5))
    recogniser = dlib.face_recognition_model_v1(str(sources / DAT))
    faces = []
    for name, bgr in pics:
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        for rect in sorted(detector(rgb, 0), key=lambda r: r.left()):
            shape = shape_predictor(rgb, rect)
            chip = dlib.get_face_chip(rgb, shape, size=150, padding=0.25)
            faces.append({
                "name": name, "rgb": rgb,
                "points": np.array([[shape.part(i).x, shape.part(i).y] for i in range(5)], np.float64),
                "chip": chip,
                "descriptor": np.array(recogniser.compute_face_descriptor(chip, 0)),
                "descriptor_image": np.array(recogniser.compute_face_descriptor(rgb, shape, 0)),
            })
    return faces


def mimic_faces(media: Path, pics) -> list[dict]:
    """Every face Mimic's tracker finds on the pictures, with its run-time embedding (identity.FaceEmbedder)."""
    from mimic.addon import track_video
    from mimic.addon.tracking.identity import FaceEmbedder
    embedder = FaceEmbedder()
    video = track_video(media / VIDEO)
    if len(video.tracks) != 1:
        raise AssertionError(f"{VIDEO}: {len(video.tracks)} tracks, expected 1")
    track = video.tracks[0]
    faces = []
    for name, bgr in pics:
        if "#" in name:
            rows = np.flatnonzero(track.frames == int(name.split("#")[1]))
            if len(rows) != 1:
                raise AssertionError(f"{name}: not tracked")
            landmarks = [track.landmarks[rows[0]]]
            people = ["obama"]
        else:
            landmarks = sorted((t.landmarks[0] for t in track_video(media / name).tracks),
                               key=lambda lms: float(lms[:, 0].mean()))
            people = PEOPLE[name]
        if len(landmarks) != len(people):
            raise AssertionError(f"{name}: {len(landmarks)} faces tracked, {len(people)} expected")
        emb = embedder.embed_many(bgr, landmarks)
        for lms, person, e in zip(landmarks, people, emb):
            faces.append({"name": name, "person": person, "landmarks": lms, "embedding": e})
    return faces


def onnx_embed(session, chips_rgb) -> np.ndarray:
    return session.run(None, {"image": np.asarray(chips_rgb, np.float32)})[0]


def separation(faces: list[dict], key: str = "embedding") -> tuple[list, list]:
    """Sorted (distance, name, name) of the same-person pairs and of the different-person pairs."""
    same, diff = [], []
    for a, b in itertools.combinations(faces, 2):
        d = float(np.linalg.norm(a[key] - b[key]))
        (same if a["person"] == b["person"] else diff).append((d, a["name"], b["name"]))
    return sorted(same), sorted(diff)


def verification(faces: list[dict]) -> dict:
    """Same / different-person figures of ``mimic_faces``: worst pairs, margin, obama.jpg to biden.jpg and to
    the obama.mp4 frames."""
    same, diff = separation(faces)
    by = {m["name"]: m["embedding"] for m in faces if m["name"] in ("obama.jpg", "biden.jpg")}
    video = [m["embedding"] for m in faces if m["name"].startswith(VIDEO)]
    to_video = np.linalg.norm(np.stack(video) - by["obama.jpg"], axis=1)
    return {"faces": len(faces), "same_pairs": len(same), "different_pairs": len(diff), "same_max": same[-1],
            "different_min": diff[0], "margin": diff[0][0] - same[-1][0],
            "obama_biden": float(np.linalg.norm(by["obama.jpg"] - by["biden.jpg"])),
            "obama_video": (float(to_video.min()), float(to_video.max()))}


def dlib_agreement(media: Path, model: Path, sources: Path = SOURCES) -> dict | str:
    """max |converted - dlib| over the descriptors of every face dlib finds on the pictures, or why it cannot
    be measured here (no dlib-bin, no dlib model files)."""
    try:
        import dlib  # noqa: PLC0415
    except ImportError:
        return "dlib-bin (the dev-only reference) is not installed"
    if not (sources / DAT).exists() or not (sources / SHAPE_5).exists():
        return f"dlib's model files are not in {sources} (training/fetch_sources.py extracts them)"
    import onnxruntime as ort  # noqa: PLC0415
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    session = ort.InferenceSession(str(model), opts, providers=["CPUExecutionProvider"])
    faces = dlib_faces(dlib, pictures(media), sources)
    got = onnx_embed(session, np.stack([f["chip"] for f in faces]))
    ref = np.stack([f["descriptor"] for f in faces])
    return {"chips": len(faces), "max_diff": float(np.abs(got - ref).max())}
