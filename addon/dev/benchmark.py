"""Speed benchmark of the tracking pipeline (``python cli.py bench``).

Builds a 600-frame 720p mp4v clip by looping obama.mp4's decoded frames (cheap to decode, so it
measures the pipeline), times each stage on its own (single thread) and the whole ``cli.py
track`` command end to end in a fresh process (start-up included), and writes the figures to
docs/benchmarks.md between ``<!-- speed -->`` markers.
"""
from __future__ import annotations

import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2

from ..tracking import pose, roi as roi_mod
from .. import runtime
from ..tracking.detection import FULL_RANGE, SHORT_RANGE, FaceDetector
from ..tracking.estimators import FaceObservation, create
from ..errors import InputError
from ..tracking.landmarker import FaceLandmarker
from ..tracking.pipeline import RunStats, track_video
from ..tracking.shots import ShotCutDetector
from ..io.video import open_source, write_video

ROOT = Path(__file__).resolve().parents[2]
# the own estimator's network (``--estimator mimic``, in place of the blendshapes): timed, not in the default pipeline
OWN_ESTIMATOR = "mimic estimator (instead of blendshapes)"


def ms_per_item(fn, items, repeat: int = 3, pick=min) -> float:
    """ms per item of ``fn`` over ``items``, run ``repeat`` times: ``pick`` of the runs (default the best)."""
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for it in items:
            fn(it)
        runs.append((time.perf_counter() - t0) / max(len(items), 1) * 1000)
    return float(pick(runs))


def make_clip(media: Path, frames: int, cache: Path) -> Path:
    src = media / "obama.mp4"
    if not src.exists():
        raise InputError(f"benchmark media not found: {src}")
    cache.mkdir(parents=True, exist_ok=True)
    path = cache / f"obama_loop_{frames}.mp4"
    if not path.exists():
        decoded = [f.image for f in open_source(src)]
        write_video(path, (decoded[i % len(decoded)] for i in range(frames)), fps=25)
    return path


def stage_times(clip: Path, sample: int = 120) -> dict[str, float]:
    """Per-stage single-threaded ms/frame on the first ``sample`` frames of ``clip``."""
    runtime.set_threads(1)
    cv2.setNumThreads(1)
    t0 = time.perf_counter()
    n = 0
    for _ in open_source(clip, decode_threads=1):
        n += 1
    decode_ms = (time.perf_counter() - t0) / n * 1000
    frames = []
    for f in open_source(clip):
        frames.append(f.image)
        if len(frames) >= sample:
            break
    lm = FaceLandmarker()
    est = create("mediapipe")
    own = create("mimic")
    # landmarks tracked from frame to frame, as in the pipeline
    first = FaceDetector(SHORT_RANGE)(frames[0])[0]
    rois, results, current = [], [], roi_mod.from_detection(first.box, first.keypoints)
    for img in frames:
        res = lm(img, current)
        rois.append(current)
        results.append(res)
        current = roi_mod.from_landmarks(res.landmarks)
    pairs = list(zip(frames, rois, results))
    out = {
        "decode (720p mp4v, 1 thread)": decode_ms,
        "shot-cut features": ms_per_item(lambda img: ShotCutDetector().push(img), frames),
        "crop 256 + landmarks": ms_per_item(lambda p: lm(p[0], p[1]), pairs),
        "blendshapes": ms_per_item(lambda p: est.estimate(FaceObservation(p[0], p[2].landmarks, p[1])), pairs),
        OWN_ESTIMATOR: ms_per_item(lambda p: own.estimate(FaceObservation(p[0], p[2].landmarks, p[1])), pairs),
        "head pose + gaze": ms_per_item(lambda p: pose.head_pose(p[2].landmarks, 1280, 720), pairs),
        "detection, short range": ms_per_item(FaceDetector(SHORT_RANGE), frames[:30]),
        "detection, full range": ms_per_item(FaceDetector(FULL_RANGE), frames[:30]),
    }
    return out


def end_to_end(clip: Path, frames: int, runs: int = 3) -> tuple[list[float], RunStats]:
    """Wall seconds of ``cli.py track`` in a fresh process (imports, model loading included)."""
    walls = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(runs):
            t0 = time.perf_counter()
            proc = subprocess.run([sys.executable, str(ROOT / "cli.py"), "track", str(clip), "--quiet",
                                   "--out", str(Path(tmp) / "t.json")], capture_output=True, text=True)
            walls.append(time.perf_counter() - t0)
            if proc.returncode != 0:
                raise RuntimeError(proc.stderr)
    stats = RunStats()
    track_video(clip, stats=stats)
    return walls, stats


def run(media: Path, frames: int = 600) -> dict:
    clip = make_clip(media, frames, ROOT / ".cache" / "bench")
    stages = stage_times(clip)
    walls, stats = end_to_end(clip, frames)
    wall = statistics.median(walls)
    fps = frames / wall
    per_frame = {k: v for k, v in stages.items() if not k.startswith("detection") and k != OWN_ESTIMATOR}
    slowest = max(per_frame, key=per_frame.get)
    slowest_rate = 1000.0 / per_frame[slowest]
    return {"clip": clip, "frames": frames, "stages": stages, "walls": walls, "fps": fps,
            "slowest": slowest, "slowest_rate": slowest_rate, "ratio": fps / slowest_rate,
            "in_process_fps": stats.frames / stats.total, "detector_frames": stats.detector_frames}


def report(r: dict) -> str:
    lines = ["<!-- speed -->", "## Tracking speed (`python cli.py bench`)", "",
             f"Measured {time.strftime('%Y-%m-%d')} on {platform.machine()} with {_cpus()} CPU cores, "
             f"Python {platform.python_version()}, onnxruntime {_ort_version()}. Clip: {r['frames']} frames of "
             "1280x720 mp4v made by looping obama.mp4's 55 decoded frames.", "",
             "| stage (single thread, alone) | ms/frame | frames/s |", "|---|---:|---:|"]
    for k, v in r["stages"].items():
        lines.append(f"| {k} | {v:.2f} | {1000 / v:.0f} |")
    lines += ["", "| end to end | value |", "|---|---:|",
              f"| `cli.py track` wall time, fresh process, median of {len(r['walls'])} | "
              f"{statistics.median(r['walls']):.2f} s ({', '.join(f'{w:.2f}' for w in r['walls'])}) |",
              f"| **end-to-end frames/s, start-up included** (target ≥ 150) | **{r['fps']:.0f}** |",
              f"| in-process frames/s (models already loaded) | {r['in_process_fps']:.0f} |",
              f"| slowest single stage | {r['slowest']} ({r['slowest_rate']:.0f} frames/s) |",
              f"| end-to-end / slowest stage (aim ≥ 0.8) | {r['ratio']:.2f} |",
              f"| frames on which the detector ran | {r['detector_frames']} of {r['frames']} |",
              "", "Decoding runs in a background thread and overlaps inference; the per-frame stages in the "
              "main thread are crop + landmarks, blendshapes, head pose and shot-cut features.",
              "<!-- /speed -->"]
    return "\n".join(lines) + "\n"


def _cpus() -> int:
    import os
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


def _ort_version() -> str:
    import onnxruntime
    return onnxruntime.__version__


def write_section(path: Path, section: str, tag: str = "speed") -> None:
    start, end = f"<!-- {tag} -->", f"<!-- /{tag} -->"
    text = path.read_text() if path.exists() else "# Benchmarks\n\nFigures written by the project's benchmark commands; do not edit by hand.\n\n"
    if start in text and end in text:
        a, b = text.index(start), text.index(end) + len(end)
        text = text[:a] + section.strip() + text[b:]
    else:
        text = text.rstrip() + "\n\n" + section
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text if text.endswith("\n") else text + "\n")


def main(args, bake_bench=None) -> int:
    """Tracking speed, then (when ``bake_bench`` — the bpy layer's benchmark — is given) bake speed."""
    r = run(Path(args.media), args.frames)
    section = report(r)
    print(section)
    write_section(Path(args.write), section)
    if bake_bench is not None:
        run_bake, report_bake = bake_bench
        section = report_bake(run_bake())
        print(section)
        write_section(Path(args.write), section, tag="bake")
    print(f"wrote {args.write}", file=sys.stderr)
    return 0
