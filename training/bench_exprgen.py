"""ExprGen / C-MLP benchmark (issue 9 gates): ``python cli.py bench-exprgen``.

For each shared character (ICT head, VALID head, a Jeeliz animal) and each real clip (obama,
the hamilton clip; main track, the default ``mediapipe`` estimator):

- **arkit, original names**: the character as shipped, driven by name matching;
- **exprgen, name-blind**: every shape key renamed to a meaningless name in shuffled order
  (``k07``, ``k31``, ...), then driven by ExprGen (pose library + training from scratch in a fresh
  cache folder, timed);
- **cmlp**: the name-blind ICT head as primary, each Jeeliz animal (lapin, koala, tiger, kangaroo) as secondary.

Each run's per-frame control values (at the clip's frame times, after the shared filter) are put
on the character's mesh (evaluated through the depsgraph) and the landmark vertices give the same
geometric signals as the human's landmarks (``addon/methods/exprgen/features.py``: mouth opening,
each eyelid's opening, each lip corner's height, each brow's height, relative to the neutral).
Scored: Pearson r per signal between the human's and the character's signal over the frames with
a face; eye signals only where the clip has blinks (the human's eyelid opening drops below half
its neutral opening); "sides": the actor's left signal correlates with the character's left at
least as well as with its right. The character's landmark vertices for measuring are the
automatic ones of the original character, as the pose library checks them (the same for every method). Timing: prepare + train
wall time per character, and inference per frame per character (the model's prediction; the
feature extraction from the track's landmarks is listed apart; each character's solve does it again,
so a character's full cost per frame is the two added).

Writes docs/benchmarks.md between ``<!-- exprgen -->`` markers and the raw figures to
``.cache/bench/exprgen.json``.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
import _package  # noqa: E402

_package.ensure()

from mimic.addon.dev.benchmark import write_section  # noqa: E402
from mimic.addon.methods.exprgen import features as F  # noqa: E402
from mimic.addon.retarget import core  # noqa: E402
from mimic.addon.dev.metrics import pearson  # noqa: E402

SHARED = ROOT.parent / "shared" / "data"
CHARACTERS = (("ict_head", "ict_head.blend"), ("valid_asian_f1_head", "valid_asian_f1_head.blend"),
              ("lapin", "lapin.blend"), ("koala", "koala.blend"), ("tiger", "tiger.blend"),
              ("kangaroo", "kangaroo.blend"), ("robot_expressive", "robot_expressive.blend"))
HAND_LANDMARKS = {"robot_expressive": "training.robot_landmarks"}   # its screen face has no face for the landmark model
SECONDARIES = ("lapin", "koala", "tiger", "kangaroo")    # every Jeeliz animal, each its own C-MLP
FER_CHARACTERS = ("ict_head", "valid_asian_f1_head")
OPTS_OVERRIDE: dict = {}      # exprgen options for experiments (python -c ...; the command uses the defaults)
CLIPS = ("obama.mp4", "short_hamilton_clip.mp4")
SIGNALS = ("mouth_opening", "eyelid_opening_left", "eyelid_opening_right", "lip_corner_height_left",
           "lip_corner_height_right", "brow_height_left", "brow_height_right")
EYES = ("eyelid_opening_left", "eyelid_opening_right")
SIDE_MOTION = 0.01       # inter-ocular distances: least std of both of the actor's signals for a side check
PAIRS = (("eyelid_opening_left", "eyelid_opening_right"), ("lip_corner_height_left", "lip_corner_height_right"),
         ("brow_height_left", "brow_height_right"))



def human_signals(tracks) -> tuple[dict, dict]:
    """Per signal the human's per-frame series (relative to the track's neutral) and clip facts."""
    track = tracks.main_track()
    channels, present = core.source_values(tracks, track)
    src = core.Source(tracks, track, channels, present)
    pts = F.human_points(src.landmarks())
    feats = F.geometric_features(pts)
    neutral = F.track_neutral(feats, src.coefficients())
    rel = F.relative(feats, neutral)
    series = {s: rel[:, F.F_INDEX[s]].astype(np.float64) for s in SIGNALS}
    blinks = {}
    for eye in EYES:
        opening = neutral[F.F_INDEX[eye]]
        blinks[eye] = bool(np.nanmin(rel[:, F.F_INDEX[eye]]) < -0.5 * opening)
    motion = {s: float(np.nanstd(series[s])) for s in SIGNALS}
    return series, {"frames": int(present.sum()), "blinks": blinks, "track": track.id, "motion": motion}


def character_signals(obj, controls, values: np.ndarray, landmark_ids: np.ndarray) -> dict:
    """The same signals on the character's evaluated mesh for per-frame control values."""
    from mimic.operators.character_analysis import evaluate_poses
    n = len(values)
    ok = np.isfinite(values).all(1)
    from mimic.addon.methods.exprgen.library import neutral_values
    neutral = neutral_values(controls)[None].astype(np.float64)
    rows = np.concatenate([neutral, values[ok]]) if ok.any() else neutral
    ids = np.asarray(landmark_ids)
    have = ids >= 0
    pos = np.full((len(rows), len(ids), 3), np.nan, np.float32)
    pos[:, have] = evaluate_poses(obj, controls, rows.astype(np.float32), ids[have])
    with np.errstate(all="ignore"):
        feats = F.geometric_features(F.character_points(pos))
    rel = F.relative(feats[1:], feats[0])
    out = np.full((n, feats.shape[1]), np.nan)
    out[ok] = rel
    return {s: out[:, F.F_INDEX[s]] for s in SIGNALS}


def jitter(series: dict) -> float:
    """Mean |second difference| of the signals over consecutive frames (inter-ocular units)."""
    vals = [np.nanmean(np.abs(np.diff(series[s], 2))) for s in SIGNALS if np.isfinite(series[s]).sum() > 3]
    return float(np.nanmean(vals)) if vals else float("nan")


def score(human: dict, char: dict, facts: dict) -> dict:
    r = {s: pearson(human[s], char[s]) for s in SIGNALS}
    used = [s for s in SIGNALS if s not in EYES or facts["blinks"][s]]
    sides = {}
    for left, right in PAIRS:
        if left in EYES and not (facts["blinks"][left] or facts["blinks"][right]):
            continue
        if min(np.nanstd(human[left]), np.nanstd(human[right])) < SIDE_MOTION:
            continue                 # the actor barely moves this pair: no side to tell
        same = np.nanmean([pearson(human[left], char[left]), pearson(human[right], char[right])])
        cross = np.nanmean([pearson(human[left], char[right]), pearson(human[right], char[left])])
        sides[left.rsplit("_", 1)[0]] = {"same": float(same), "cross": float(cross), "swapped": bool(cross > same + 0.05)}
    return {"r": r, "mean_r": float(np.nanmean([r[s] for s in used])), "signals_used": used, "sides": sides,
            "jitter": jitter(char)}


FER_FRAMES = 24          # frames per clip scored with FER (evenly spaced over the frames with the face)
FER_SIZE = 160


def fer_frames(tracks) -> np.ndarray:
    track = tracks.main_track()
    pick = np.linspace(0, len(track.frames) - 1, min(FER_FRAMES, len(track.frames))).round().astype(int)
    return track.frames[np.unique(pick)]


def fer_human(path: Path, tracks, frames: np.ndarray, classifier, track=None) -> np.ndarray:
    """FER's class on the human frames (the tracker's face box of ``track``, default the main track,
    cropped as fer does)."""
    from mimic.addon.io.video import open_source
    from mimic.addon.tracking.expression import crop_face_like_fer
    track = track if track is not None else tracks.main_track()
    row = {int(f): i for i, f in enumerate(track.frames)}
    wanted, crops = set(int(f) for f in frames), {}
    for fr in open_source(path):
        if fr.index in wanted:
            x0, y0, x1, y1 = track.box[row[fr.index]]
            crops[fr.index] = crop_face_like_fer(fr.image, (x0, y0, x1 - x0, y1 - y0))
        if fr.index >= max(wanted):
            break
    return np.argmax(classifier.predict([crops[int(f)] for f in frames]), 1)


def fer_character(obj, controls, values: np.ndarray, box, classifier) -> np.ndarray:
    """FER's class on front renders of the character at those control values."""
    from mimic.addon.tracking.expression import crop_face_like_fer
    from mimic.operators.character_analysis import render_poses
    ok = np.nan_to_num(values, nan=0.0).astype(np.float32)
    imgs = render_poses(obj, controls, ok, list(range(len(ok))), size=FER_SIZE)
    return np.argmax(classifier.predict([crop_face_like_fer(im[:, :, ::-1], box) for im in imgs]), 1)


LANDMARK_SIZE = 448


def render_face_box(landmarks) -> tuple[int, int, int, int]:
    """The face box (x, y, w, h) at FER_SIZE px from the auto-landmark render's 478 points (the same
    auto-framed front camera renders both)."""
    pts = landmarks.points[:, :2] * (FER_SIZE / float(LANDMARK_SIZE))
    x0, y0 = np.maximum(pts.min(0), 0)
    x1, y1 = np.minimum(pts.max(0), FER_SIZE)
    return int(x0), int(y0), int(x1 - x0), int(y1 - y0)


def agreement(human: np.ndarray, char: np.ndarray) -> dict:
    from mimic.addon.tracking.expression import EMOTIONS
    conf = np.zeros((len(EMOTIONS), len(EMOTIONS)), int)
    for a, b in zip(human, char):
        conf[a, b] += 1
    return {"agree": float(np.mean(human == char)), "frames": int(len(human)), "confusion": conf.tolist()}


def _clip_values(method, tracks, options) -> tuple[list, np.ndarray]:
    sol = core.solve_track(method, tracks, tracks.main_track(), options)
    keep = [j for j, c in enumerate(sol.controls) if c.kind == "shape_key"]
    return [sol.controls[j] for j in keep], sol.values[:, keep].astype(np.float64)


def name_blind(obj, seed: int = 0) -> dict:
    """Rename every shape key (Basis excepted) to a meaningless name in shuffled order; {new: old}."""
    blocks = [kb for kb in obj.data.shape_keys.key_blocks if kb != obj.data.shape_keys.reference_key]
    rng = np.random.default_rng(seed)
    numbers = rng.permutation(len(blocks) * 3)[:len(blocks)]
    mapping = {}
    for kb, k in zip(blocks, numbers):
        old = kb.name
        kb.name = f"k{k:02d}"
        mapping[kb.name] = old
    return mapping


def run(media: Path, characters: Path, cache: Path, clips=CLIPS, chars=CHARACTERS, samples: int | None = None,
        log=print) -> dict:
    import bpy

    from mimic.addon.errors import InputError
    from mimic.operators import api
    from mimic.operators.character_analysis import auto_landmarks
    from mimic.operators.scene_data import describe

    options = core.RetargetOptions()                     # the defaults: One Euro filter
    opts = {"samples": samples} if samples else {}
    opts.update(OPTS_OVERRIDE)
    tracks = {}
    human = {}
    track_s = {}
    for clip in clips:
        t0 = time.perf_counter()
        tracks[clip] = api.track(media / clip)
        track_s[clip] = time.perf_counter() - t0
        human[clip] = human_signals(tracks[clip])
        log(f"{clip}: tracked in {time.perf_counter() - t0:.1f} s, blinks {human[clip][1]['blinks']}")
    out = {"clips": {c: {**human[c][1], "jitter": jitter(human[c][0]),
                         "tracking_ms_per_frame": track_s[c] / max(tracks[c].frame_count, 1) * 1e3} for c in clips},
           "characters": {}, "cmlp": {}}
    from mimic.addon import runtime
    from mimic.addon.tracking.expression import ExpressionClassifier
    fer = ExpressionClassifier(runtime.model_path("fer_emotion"))
    picks = {c: fer_frames(tracks[c]) for c in clips}
    fer_h = {c: fer_human(media / c, tracks[c], picks[c], fer) for c in clips}
    for c in clips:
        out["clips"][c]["fer_classes"] = np.bincount(fer_h[c], minlength=7).tolist()
    built = {}
    for name, blend in chars:
        bpy.ops.wm.open_mainfile(filepath=str(characters / blend))
        obj = next(o for o in bpy.data.objects if o.type == "MESH" and o.data.shape_keys is not None)
        given = None
        if name in HAND_LANDMARKS:                   # no face on the render: landmarks from its geometry
            from mimic.addon.methods.exprgen import library as lib
            vertices = __import__(HAND_LANDMARKS[name], fromlist=["find"]).find(obj)[0]
            given = {obj.name: str(lib.save_landmarks(cache / f"{name}.landmarks.json", vertices))}
            ids, box = lib.landmark_array(vertices), None
        else:
            found = auto_landmarks(obj, size=LANDMARK_SIZE)
            box = render_face_box(found)
            # measured on the landmark vertices exprgen itself would use (the automatic ones, the lower
            # lip checked by what the controls do), for both methods alike
            shutil.rmtree(cache / f"{name}-measure", ignore_errors=True)      # found again in this run
            ids = api.pose_library(obj, describe(obj), cache_dir=cache / f"{name}-measure", samples=50)[0].landmark_ids
        with_fer = name in FER_CHARACTERS
        res = {"keys": len(obj.data.shape_keys.key_blocks) - 1, "arkit": {}, "exprgen": {}, "fer": {}}
        character = describe(obj)
        try:
            arkit = api.build_method(obj, character, "arkit")
        except InputError as exc:                     # e.g. emotion keys: no name to match
            arkit, res["arkit_refused"] = None, str(exc).split(":")[0]
        for clip in clips if arkit is not None else ():
            controls, values = _clip_values(arkit, tracks[clip], options)
            res["arkit"][clip] = score(human[clip][0], character_signals(obj, controls, values, ids), human[clip][1])
            if with_fer:
                res["fer"].setdefault(clip, {})["arkit"] = agreement(
                    fer_h[clip], fer_character(obj, controls, values[picks[clip]], box, fer))
        mapping = name_blind(obj)
        character = describe(obj)
        folder = cache / name
        shutil.rmtree(folder, ignore_errors=True)
        t0 = time.perf_counter()
        method = api.build_method(obj, character, "exprgen", opts, cache_dir=folder, landmarks=given)
        res["prepare_train_s"] = time.perf_counter() - t0
        res["train"] = {k: v for k, v in method.build_report["exprgen"].items() if k != "controls"}
        res["controls"] = {k.split(":", 1)[1] + f" ({mapping[k.split(':', 1)[1]]})": v
                           for k, v in method.build_report["exprgen"]["controls"].items()}
        for clip in clips:
            controls, values = _clip_values(method, tracks[clip], options)
            res["exprgen"][clip] = score(human[clip][0], character_signals(obj, controls, values, ids),
                                         human[clip][1])
            if with_fer:
                res["fer"][clip]["exprgen"] = agreement(
                    fer_h[clip], fer_character(obj, controls, values[picks[clip]], box, fer))
        # inference: the model's prediction per frame; the features from the landmarks are timed apart
        track = tracks[clips[-1]].main_track()
        channels, present = core.source_values(tracks[clips[-1]], track)
        src = core.Source(tracks[clips[-1]], track, channels, present)
        t0 = time.perf_counter()
        feats, coeffs = __import__("mimic.addon.methods.exprgen.method", fromlist=["x"]).human_features(src)
        t_feat = time.perf_counter() - t0
        reps = 20
        t0 = time.perf_counter()
        for _ in range(reps):
            method.model.predict(feats, coeffs)
        res["inference_ms_per_frame"] = (time.perf_counter() - t0) / reps / len(feats) * 1e3
        res["features_ms_per_frame"] = t_feat / len(feats) * 1e3
        out["characters"][name] = res
        built[name] = (method, blend, ids)
        log(f"{name}: prepare + train {res['prepare_train_s']:.1f} s; mean r arkit "
            f"{[round(res['arkit'][c]['mean_r'], 3) for c in clips if c in res['arkit']]} exprgen "
            f"{[round(res['exprgen'][c]['mean_r'], 3) for c in clips]}")
    # C-MLP: the name-blind ICT head -> each animal (its own file reopened: primary data stay in the model)
    out["cmlp"] = []
    for secondary in (n for n in SECONDARIES if n in built and "ict_head" in built):
        primary = built["ict_head"][0]
        _, blend, ids = built[secondary]
        bpy.ops.wm.open_mainfile(filepath=str(characters / blend))
        obj = next(o for o in bpy.data.objects if o.type == "MESH" and o.data.shape_keys is not None)
        name_blind(obj)
        character = describe(obj)
        t0 = time.perf_counter()
        sec = api.build_method(obj, character, "cmlp", cache_dir=cache / f"cmlp-{secondary}", primary=primary)
        res = {"train_s": time.perf_counter() - t0, "train": {k: v for k, v in sec.build_report["cmlp"].items()
                                                               if k != "controls"}}
        for clip in clips:
            controls, values = _clip_values(sec, tracks[clip], core.RetargetOptions(method="cmlp"))
            res[clip] = score(human[clip][0], character_signals(obj, controls, values, ids), human[clip][1])
        out["cmlp"].append({"primary": "ict_head", "secondary": secondary, **res})
        log(f"cmlp ict_head -> {secondary}: mean r {[round(res[c]['mean_r'], 3) for c in clips]}")
    return out


def _f(x, nd=3) -> str:
    return "–" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def report(r: dict) -> str:
    clips = list(r["clips"])
    lines = ["<!-- exprgen -->", "## ExprGen and C-MLP on name-blind characters (`python cli.py bench-exprgen`)", "",
             "Per clip (main track, `mediapipe` estimator, default One Euro filter) the Pearson r between the "
             "human's geometric signal and the same signal measured on the character's evaluated mesh. "
             "*arkit*: original names; *exprgen*: every shape key renamed `k07`, `k31`, ... in shuffled order. "
             "Eye signals count only where the clip has blinks; 'sides' compares the same-side and crossed correlations of each left/right pair the actor moves (both signals' std ≥ 0.01 inter-ocular distances). Gates (issue 9): mouth r ≥ 0.8, eyes r ≥ 0.7 "
             "where the clip blinks, sides never swapped, exprgen mean r ≥ arkit mean r per character; "
             "C-MLP r ≥ 0.7 and within 0.1 of exprgen on the animal; prepare + train ≤ 3 min (11 keys), "
             "≤ 10 min (65 keys); inference ≤ 0.2 ms per frame per character.", "",
             f"Tuned on these clips (there is no held-out real clip): the mouth opening's matching weight "
             f"({F.MOUTH_WEIGHT:g} times the other primary signals', `features.MOUTH_WEIGHT`) was chosen here, on "
             "the lapin and the hamilton clip, among 1, 1.3, 1.5, 1.6, 2 and 3: at 1 the lapin, whose only "
             "mouth-opening shape lifts its lip corners, kept its mouth nearly shut to keep the corners down "
             "(hamilton mouth r 0.70, corners 0.79 / 0.78); at 1.5 it opens (0.96) and the corners follow less "
             "(0.50 / 0.53). The animals' mean r drops by 0.01-0.06 with it; every character's mouth r rises.", ""]
    for c in clips:
        f = r["clips"][c]
        lines.append(f"- {c}: {f['frames']} frames with the face; blinks: left {f['blinks']['eyelid_opening_left']}, "
                     f"right {f['blinks']['eyelid_opening_right']}; the human signals' own jitter {_f(f['jitter'], 4)}; "
                     f"their std (inter-ocular distances): " + ", ".join(f"{k} {v:.3f}" for k, v in f["motion"].items()))
    lines += ["", "| character | keys | clip | method | mouth | eye L | eye R | corner L | corner R | brow L | brow R "
              "| mean r | jitter | sides |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, res in r["characters"].items():
        for c in clips:
            for m in ("arkit", "exprgen"):
                if c not in res[m]:
                    lines.append(f"| {name} | {res['keys']} | {c} | {m} | " + " | ".join("–" for _ in SIGNALS)
                                 + f" | – | – | refused: {res.get('arkit_refused', '?')} |")
                    continue
                s = res[m][c]
                sw = "swapped: " + ", ".join(k for k, v in s["sides"].items() if v["swapped"]) \
                    if any(v["swapped"] for v in s["sides"].values()) else "ok"
                lines.append(f"| {name} | {res['keys']} | {c} | {m} | " + " | ".join(_f(s['r'][x]) for x in SIGNALS)
                             + f" | **{_f(s['mean_r'])}** | {_f(s['jitter'], 4)} | {sw} |")
    for cm in r.get("cmlp") or ():
        for c in clips:
            s = cm[c]
            lines.append(f"| {cm['secondary']} ← {cm['primary']} | – | {c} | cmlp | "
                         + " | ".join(_f(s['r'][x]) for x in SIGNALS) + f" | **{_f(s['mean_r'])}** | {_f(s['jitter'], 4)} | – |")
    track_ms = r["clips"][clips[-1]]["tracking_ms_per_frame"]
    lines += ["", f"Speed, measured in this run beside tracking the clip itself ({clips[-1]}: "
              f"{track_ms:.1f} ms a frame end to end, every face): inference is the model's prediction per frame "
              "and character; the features from the track's landmarks are timed apart (each character's solve "
              "computes them again: a character costs the two added).", "",
              "| character | keys | prepare + train (s) | inference ms / frame | ÷ tracking | features ms / frame (per character solve) "
              "| library poses | fit rms (range) |", "|---|---|---|---|---|---|---|---|"]
    for name, res in r["characters"].items():
        t = res["train"]
        lines.append(f"| {name} | {res['keys']} | {res['prepare_train_s']:.1f} | {res['inference_ms_per_frame']:.4f} | "
                     f"{res['inference_ms_per_frame'] / track_ms:.5f} | "
                     f"{res['features_ms_per_frame']:.4f} | {t['library_poses']} | {_f(t['regression_rms_units'])} |")
    if r.get("cmlp"):
        lines.append("")
    for cm in r.get("cmlp") or ():
        res = r["characters"][cm["secondary"]]["exprgen"]
        short = [f"{x} {c.split('.')[0].split('_')[-1]} {cm[c]['r'][x]:.2f}" for c in clips
                 for x in cm[c]["signals_used"] if not cm[c]["r"][x] >= 0.7]
        far = [f"{x} {c.split('.')[0].split('_')[-1]} {cm[c]['r'][x]:.2f} vs {res[c]['r'][x]:.2f}" for c in clips
               for x in cm[c]["signals_used"] if not cm[c]["r"][x] >= res[c]["r"][x] - 0.1]
        lines.append(f"- C-MLP {cm['secondary']} ← {cm['primary']}: trained in {cm['train_s']:.1f} s on "
                     f"{cm['train']['pairs']} pose pairs, {cm['train']['hidden']} hidden units; r ≥ 0.7 on every "
                     f"signal: {'met' if not short else 'NOT met (' + ', '.join(short) + ')'}; within 0.1 of exprgen "
                     f"on that animal: {'met' if not far else 'NOT met (' + ', '.join(far) + ')'}")
    from mimic.addon.tracking.expression import EMOTIONS
    fer_rows = [(n, c, m, res["fer"][c][m]) for n, res in r["characters"].items() for c in res.get("fer", {})
                for m in ("arkit", "exprgen")]
    if fer_rows:
        lines += ["", f"FER's class (7 classes) on front renders of the retargeted character vs on the human frame, "
                  f"{FER_FRAMES} frames per clip (gate: exprgen agrees at least as often as arkit):", "",
                  "| character | clip | method | agreement | confusion (rows: human " + "/".join(e[:3] for e in EMOTIONS)
                  + "; columns: character) |", "|---|---|---|---|---|"]
        for n, c, m, a in fer_rows:
            conf = "; ".join(" ".join(str(x) for x in row) for row in a["confusion"])
            lines.append(f"| {n} | {c} | {m} | {a['agree']:.2f} | {conf} |")
        lines.append("")
        lines.append("Human frames' FER classes per clip: " + "; ".join(
            f"{c}: " + ", ".join(f"{EMOTIONS[i]} {k}" for i, k in enumerate(r["clips"][c]["fer_classes"]) if k)
            for c in clips))
    lines += ["", "What each name-blind control was found to do (first character, from its forward model):", ""]
    first = next(iter(r["characters"].values()), None)
    if first:
        for k, v in list(first["controls"].items())[:12]:
            lines.append(f"- `{k}`: {v}")
    lines += ["", "<!-- /exprgen -->"]
    return "\n".join(lines)


def main(args=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--media", default=str(SHARED / "media"))
    p.add_argument("--characters", default=str(SHARED / "characters"))
    p.add_argument("--cache", default=str(ROOT / ".cache" / "bench" / "exprgen_cache"))
    p.add_argument("--samples", type=int, default=None, help="library mixtures (default: the method's)")
    p.add_argument("--write", default=str(ROOT / "docs" / "benchmarks.md"))
    a = p.parse_args(args) if not isinstance(args, argparse.Namespace) else args
    from mimic.addon.errors import InputError
    for d in (Path(a.media), Path(a.characters)):
        if not d.is_dir():
            raise InputError(f"{d} not found: the shared media and characters are needed")
    r = run(Path(a.media), Path(a.characters), Path(a.cache), samples=a.samples,
            log=lambda m: print(m, file=sys.stderr))
    out = ROOT / ".cache" / "bench" / "exprgen.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(r, indent=1, default=float))
    section = report(r)
    print(section)
    write_section(Path(a.write), section, tag="exprgen")
    print(f"wrote {a.write}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
