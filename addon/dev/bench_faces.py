"""Many-faces benchmark (``python cli.py bench-faces``, issue 11): what a crowd clip gives an animator to cast
from, and what each extra face costs; written to docs/benchmarks.md between ``<!-- faces -->`` markers.

On short_hamilton_clip.mp4 (tracked once, people included):

- **tracks**: per shot, every track's frames; fragments (tracks under 5 frames that do not fill their shot);
  the fragments the tracker left out (``FaceTracker.fragment``);
- **people**: the performer of the close shots 82-119 and 120-210 (the person of each shot's longest track) is
  one person, the main person is that performer (also in the far shot 0-19) with >= 125 of 275 frames;
- **audience shot** (211-274): per person the fraction of the shot's frames tracked; >= 3 people on >= 80 %;
- **hidden eye**: the turned-head tracks' blink gate, from ``bench_visibility``;
- **identity**: the converted embedding against dlib (when dlib-bin is installed) and same / different-person
  verification with Mimic's run-time embeddings (``training/embedding_check.py``, shared with the tests);
- **cost**: the audience shot's frames decoded once, then tracked in one process with at most one face and with
  every face, alternating, best of ``REPEATS``: wall ms per frame, faces per frame, landmark-model runs per face
  and the cost of each extra face (ms per face-frame beyond the first); beside it the stage figures on their own
  (one landmark-model run, the coefficient estimator and head pose per face) and, when it can run here,
  MediaPipe's own Face Landmarker (``mediapipe`` package, ``num_faces`` 1 and 8) on the same frames, with the
  faces it finds;
- **end to end**: ``track_video`` on the whole clip (frames/s, seconds per stage).
Figures are this machine's, side by side in one run; ratios (all faces / one face, Mimic / MediaPipe) travel
between machines, absolute figures do not.

Where the cost gate (<= 4 ms an extra face) stands: one run of the 478-point landmark model alone takes 5.5-7 ms
on this machine (single thread), so no schedule of it meets the gate. Tried on 2026-12-21 and not adopted: the
model converted with a batch of 4 faces (5.46 ms a face against 5.50 one at a time: onnxruntime's CPU kernels gain
nothing from the batch); static int8 quantisation (onnxruntime.quantization, QDQ, per channel, calibrated on 55
hamilton face crops: 10.5 ms, slower, and landmarks off by 16 % of the face size); MediaPipe's older 468-point
model (face_landmark.tflite, 192 px: 1.3 ms, but on the audience shot's near-profiles its face presence has medians
0.09-0.16, so it would drop the very faces this issue is about). What the tracker does instead is spend fewer
runs per face: a detector box whose every crop failed gets two crops, not thirteen, for ``retry_interval`` frames
(runs per face-frame on the audience shot 4.65 -> 2.95).
"""
from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np

from ..io.tracks import Tracks
from . import bench_visibility
from .benchmark import ms_per_item, write_section

CLIP = "short_hamilton_clip.mp4"
MIN_FRAMES = 5                          # issue 11: no track under 5 frames outside a shot that short
PERFORMER_SHOTS = (82, 120)             # first frames of the close shots of the performer
FAR_SHOT = 0                            # his far shot
AUDIENCE_SHOT = 211
AUDIENCE_PEOPLE, AUDIENCE_FRACTION = 3, 0.8
MAIN_MIN_FRAMES = 125
EXTRA_FACE_MS = 4.0                     # issue 11: cost per extra face per frame (landmarks + estimator)
REPEATS = 2


def shots(tracks: Tracks) -> list[tuple[int, int]]:
    return bench_visibility.shots(tracks)


def _shot_of(spans, frame: int) -> tuple[int, int]:
    return next(s for s in spans if s[0] <= frame <= s[1])


def measure_tracks(tracks: Tracks, dropped=()) -> dict:
    """The issue's track and people figures of ``tracks`` (see the module docstring)."""
    spans = shots(tracks)
    rows, fragments = [], []
    for t in tracks.tracks:
        span = _shot_of(spans, int(t.frames[0]))
        person = tracks.person_of(t.id)
        rows.append({"track": t.id, "shot": span, "frames": len(t.frames), "first": int(t.frames[0]),
                     "last": int(t.frames[-1]), "person": person.id if person else None})
        whole = int(t.frames[0]) == span[0] and int(t.frames[-1]) == span[1]
        if len(t.frames) < MIN_FRAMES and not whole:
            fragments.append(t.id)
    by_start = {s[0]: s for s in spans}
    out = {"rows": rows, "fragments": fragments, "dropped": list(dropped), "shots": spans}

    def longest(start):
        span = by_start.get(start)
        inside = [r for r in rows if span and r["shot"] == span]
        return max(inside, key=lambda r: r["frames"]) if inside else None

    close = [longest(s) for s in PERFORMER_SHOTS]
    performer = {r["person"] for r in close if r} if all(close) else set()
    out["performer"] = sorted(p for p in performer if p) if performer else []
    out["performer_one"] = len(performer) == 1 and None not in performer
    main = tracks.main_person()
    out["main"] = main.id if main else None
    out["main_frames"] = main.frames if main else 0
    far = longest(FAR_SHOT)
    out["main_in_far_shot"] = bool(main and far and far["person"] == main.id)
    out["main_ok"] = bool(out["performer_one"] and main and main.id in performer
                          and main.frames >= MAIN_MIN_FRAMES)
    aud = by_start.get(AUDIENCE_SHOT)
    audience = []
    if aud:
        n = aud[1] - aud[0] + 1
        per: dict = {}
        for r in rows:
            if r["shot"] == aud:
                key = r["person"] or f"track {r['track']}"
                per.setdefault(key, []).append(r)
        for key, rs in per.items():
            frames = sum(r["frames"] for r in rs)
            audience.append({"who": key, "tracks": [r["track"] for r in rs], "frames": frames, "fraction": frames / n})
        audience.sort(key=lambda a: -a["frames"])
        out["audience_frames"] = n
    out["audience"] = audience
    out["audience_ok"] = sum(a["fraction"] >= AUDIENCE_FRACTION for a in audience) >= AUDIENCE_PEOPLE
    return out


# -- cost -------------------------------------------------------------------------------------------------------
def _frames(clip: Path, first: int, last: int) -> list[np.ndarray]:
    from ..io.video import open_source
    out = []
    for f in open_source(clip):
        if f.index > last:
            break
        if f.index >= first:
            out.append(f.image)
    return out


def _track_frames(frames, max_faces: int, follow_threads: int | None = None) -> dict:
    from ..tracking.tracker import FaceTracker, TrackerOptions
    opts = TrackerOptions(max_faces=max_faces)
    if follow_threads is not None:
        opts.follow_threads = follow_threads
    tracker = FaceTracker(options=opts)
    t0 = time.perf_counter()
    for i, image in enumerate(frames):
        tracker.update(i, image, cut=i == 0)
    tracks = tracker.finish()
    wall = time.perf_counter() - t0
    face_frames = sum(len(t.frames) for t in tracks) + sum(n for _, n in tracker.stats.dropped)
    return {"wall_ms": wall / len(frames) * 1000, "faces": face_frames / len(frames), "face_frames": face_frames,
            "landmark_runs": tracker.stats.landmark_runs, "detector_frames": tracker.stats.detector_frames,
            "seconds": dict(tracker.stats.seconds)}


def stage_ms(frames) -> dict:
    """Single-thread ms of one landmark-model run, the coefficient estimator and head pose, per face."""
    from ..tracking import pose, roi as roi_mod
    from ..tracking.detection import FULL_RANGE, FaceDetector
    from ..tracking.estimators import FaceObservation, create
    from ..tracking.landmarker import FaceLandmarker
    lm, est, det = FaceLandmarker(), create("mediapipe"), FaceDetector(FULL_RANGE)
    pairs = []
    for image in frames[::4]:
        for d in det(image)[:4]:
            roi = roi_mod.from_detection(d.box, d.keypoints)
            pairs.append((image, roi, lm(image, roi)))

    def median_ms(fn):
        return ms_per_item(fn, pairs, pick=statistics.median)
    h, w = frames[0].shape[:2]
    return {"landmarks": median_ms(lambda p: lm(p[0], p[1])),
            "estimator": median_ms(lambda p: est.estimate(FaceObservation(p[0], p[2].landmarks, p[1]))),
            "pose": median_ms(lambda p: pose.head_pose(p[2].landmarks, w, h)), "samples": len(pairs)}


def peer(frames) -> dict | str:
    """MediaPipe's own Face Landmarker on ``frames`` (num_faces 1 and 8), or why it cannot run here."""
    from . import peer as peer_mod
    try:
        return peer_mod.face_landmarker_times(frames, (1, 8))
    except peer_mod.PeerUnavailable as exc:
        return str(exc)


def measure_cost(clip: Path, shot: tuple[int, int]) -> dict:
    frames = _frames(clip, *shot)
    configs = {"one": (1, None), "all": (8, None), "serial": (8, 1)}     # (max faces, follow threads)
    runs = {k: [] for k in configs}
    for _ in range(REPEATS):
        for k, (n, threads) in configs.items():
            runs[k].append(_track_frames(frames, n, threads))
    best = {k: min(rs, key=lambda r: r["wall_ms"]) for k, rs in runs.items()}
    one, many, serial = best["one"], best["all"], best["serial"]
    extra = (many["wall_ms"] - one["wall_ms"]) / max(many["faces"] - one["faces"], 1e-9)
    extra_serial = (serial["wall_ms"] - one["wall_ms"]) / max(serial["faces"] - one["faces"], 1e-9)
    return {"frames": len(frames), "one": one, "all": many, "serial": serial, "extra_ms": extra,
            "extra_serial_ms": extra_serial, "stages": stage_ms(frames), "peer": peer(frames)}


def measure_identity(media: Path) -> dict:
    """The embedding gates: the converted model vs dlib on dlib's chips, and verification with Mimic's own
    run-time embeddings on the shared stills and obama.mp4 (``training/embedding_check.py``, as the tests)."""
    from training import embedding_check as check  # noqa: PLC0415  (the checkout's root is on sys.path)
    from .. import runtime  # noqa: PLC0415
    model = runtime.MODELS_DIR / "face_embedding.onnx"
    return {"dlib": check.dlib_agreement(media, model), "verification": check.verification(
        check.mimic_faces(media, check.pictures(media)))}


def end_to_end(clip: Path):
    from ..tracking.pipeline import RunStats, track_video
    run = RunStats()
    tracks = track_video(clip, stats=run)
    return tracks, run


# -- report ------------------------------------------------------------------------------------------------------
def _ok(flag: bool) -> str:
    return "pass" if flag else "FAIL"


def report(t: dict, vis_rows: list, cost: dict | None, run, clip: str = CLIP, identity: dict | None = None) -> str:
    import platform
    from .benchmark import _cpus, _ort_version
    L = ["<!-- faces -->", "## Many faces, one cast (`python cli.py bench-faces`)", "",
         f"Measured {time.strftime('%Y-%m-%d')} on {platform.machine()} with {_cpus()} CPU cores, Python "
         f"{platform.python_version()}, onnxruntime {_ort_version()}; clip {clip} ({run.frames} frames, shots "
         + ", ".join(f"{a}–{b}" for a, b in t["shots"]) + ").", "",
         "| shot | track | frames | person |", "|---|---|---|---|"]
    for r in t["rows"]:
        L.append(f"| {r['shot'][0]}–{r['shot'][1]} | {r['track']} | {r['frames']} ({r['first']}–{r['last']}) | "
                 f"{r['person'] or '-'} |")
    dropped = ", ".join(f"track {i} ({n} frame{'s' * (n != 1)})" for i, n in t["dropped"]) or "none"
    L += ["", f"Fragments left out by the tracker (under {MIN_FRAMES} frames, not a whole shot): {dropped}.", ""]
    aud = t["audience"]
    if aud:
        L.append(f"Audience shot {AUDIENCE_SHOT}–{AUDIENCE_SHOT + t['audience_frames'] - 1} ({t['audience_frames']} "
                 "frames), frames tracked per person: " + "; ".join(
                     f"{a['who']} (tracks {', '.join(map(str, a['tracks']))}) {a['frames']} = {a['fraction']:.0%}"
                     for a in aud) + ".")
        L.append("")
    turned = [r for r in vis_rows if r["turned"] and r["frames"] >= MIN_FRAMES]
    vis_max = max((r["max_after"] for r in turned), default=float("nan"))
    gates = [
        (f"no fragment track (< {MIN_FRAMES} frames) outside a shot that short",
         f"{len(t['fragments'])} fragments", not t["fragments"]),
        ("the performer of shots 82–119 and 120–210 is one person",
         ", ".join(t["performer"]) or "-", t["performer_one"]),
        (f"audience shot: ≥ {AUDIENCE_PEOPLE} people tracked on ≥ {AUDIENCE_FRACTION:.0%} of its frames",
         f"{sum(a['fraction'] >= AUDIENCE_FRACTION for a in aud)} people", t["audience_ok"]),
        (f"main person = the performer, ≥ {MAIN_MIN_FRAMES} of {run.frames} frames",
         f"{t['main']} {t['main_frames']} frames" + (", far shot 0–19 included" if t["main_in_far_shot"] else
                                                     ", far shot 0–19 not included"), t["main_ok"]),
        ("turned-head tracks: hidden eye's blink within 0.1 of the visible eye's (every frame)",
         f"max {vis_max:.3f} over {len(turned)} tracks", bench_visibility.gate_ok(vis_rows)),
    ]
    if identity:
        d, v = identity["dlib"], identity["verification"]
        gates.append(("converted embedding vs dlib: max difference ≤ 1e-4",
                      f"{d['max_diff']:.1e} over {d['chips']} chips" if isinstance(d, dict) else f"not measured: {d}",
                      isinstance(d, dict) and d["max_diff"] <= 1e-4))
        gates.append(("same / different person on the stills and obama.mp4, separated with margin",
                      f"same max {v['same_max'][0]:.3f} ({v['same_max'][1]} / {v['same_max'][2]}), different min "
                      f"{v['different_min'][0]:.3f} ({v['different_min'][1]} / {v['different_min'][2]}): margin "
                      f"{v['margin']:.3f}; obama.jpg–biden.jpg {v['obama_biden']:.3f}, obama.jpg–obama.mp4 "
                      f"{v['obama_video'][0]:.3f}–{v['obama_video'][1]:.3f}", v["margin"] >= 0.15))
    if cost:
        gates.append((f"cost per extra face ≤ {EXTRA_FACE_MS:g} ms a frame (landmarks + estimator)",
                      f"{cost['extra_ms']:.1f} ms", cost["extra_ms"] <= EXTRA_FACE_MS))
    L += ["| gate (issue 11) | measured | |", "|---|---|---|"]
    L += [f"| {g} | {m} | {_ok(ok)} |" for g, m, ok in gates]
    if cost:
        one, many, st = cost["one"], cost["all"], cost["stages"]
        L += ["", f"Cost on the audience shot ({cost['frames']} frames decoded once, tracked in this process, best of "
              f"{REPEATS}, one face vs every face, side by side):", "",
              "| run | ms / frame | faces / frame | landmark runs / face-frame | detector frames | frames/s |",
              "|---|---:|---:|---:|---:|---:|"]
        for name, r in (("at most 1 face", one), ("every face (max 8), two followed at once", many),
                        ("every face, followed one at a time", cost["serial"])):
            L.append(f"| {name} | {r['wall_ms']:.1f} | {r['faces']:.2f} | "
                     f"{r['landmark_runs'] / max(r['face_frames'], 1):.2f} | {r['detector_frames']} | "
                     f"{1000 / r['wall_ms']:.0f} |")
        L += ["", f"Each extra face: **{cost['extra_ms']:.1f} ms** a frame ({many['wall_ms'] / one['wall_ms']:.2f}× the "
              f"one-face run for {many['faces'] / max(one['faces'], 1e-9):.2f}× the faces; "
              f"{cost['extra_serial_ms']:.1f} ms with the faces followed one at a time). Stage figures alone, "
              f"single thread, {st['samples']} audience faces: one landmark-model run {st['landmarks']:.2f} ms, "
              f"coefficient estimator {st['estimator']:.2f} ms, head pose {st['pose']:.2f} ms: a face costs at least "
              f"{st['landmarks'] + st['estimator'] + st['pose']:.2f} ms before any retry (near-profile faces need "
              "several crops: the runs per face-frame above)."]
        p = cost["peer"]
        if isinstance(p, dict):
            L += ["", "MediaPipe's own Face Landmarker (the `mediapipe` package, VIDEO mode, blendshapes on) on the "
                  "same frames:", "", "| num_faces | ms / frame | faces / frame | Mimic every-face ms / MediaPipe ms |",
                  "|---:|---:|---:|---:|"]
            for n, r in sorted(p.items()):
                L.append(f"| {n} | {r['ms']:.1f} | {r['faces']:.2f} | {many['wall_ms'] / r['ms']:.2f} |")
        else:
            L += ["", f"MediaPipe's own Face Landmarker: not measured ({p})."]
    L += ["", f"End to end (`track_video`, whole clip, people included): {run.frames / run.total:.0f} frames/s "
          f"({run.total:.1f} s; landmarks {run.stages.get('landmarks', 0):.1f} s, detection "
          f"{run.stages.get('detect', 0) + run.background.get('detect', 0):.1f} s, estimator "
          f"{run.stages.get('estimate', 0):.1f} s in its worker thread; {run.landmark_runs} landmark runs, "
          f"detector on {run.detector_frames} frames).", "<!-- /faces -->"]
    return "\n".join(L) + "\n"


def main(args) -> int:
    clip = Path(args.media) / CLIP
    if not clip.is_file():
        from ..errors import InputError
        raise InputError(f"bench-faces needs {clip} (the shared media; --media FOLDER)")
    print(f"tracking {clip} ...", file=sys.stderr)
    tracks, run = end_to_end(clip)
    t = measure_tracks(tracks, run.dropped)
    vis_rows = bench_visibility.measure(tracks)
    cost = None
    aud = next((s for s in t["shots"] if s[0] == AUDIENCE_SHOT), None)
    if aud and not getattr(args, "no_cost", False):
        print("measuring the cost per face on the audience shot ...", file=sys.stderr)
        cost = measure_cost(clip, aud)
    print("measuring the identity embedding ...", file=sys.stderr)
    identity = measure_identity(Path(args.media))
    section = report(t, vis_rows, cost, run, clip.name, identity)
    print(section)
    write_section(Path(args.write), section, tag="faces")
    print(f"wrote {args.write}", file=sys.stderr)
    return 0
