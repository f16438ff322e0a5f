"""Accuracy benchmark of the coefficient estimators (``python cli.py bench-accuracy``).

Synthetic, with ground truth: the held-out ``val`` renders (``training/render_ict.py --split val``:
sequences of Cycles renders of ICT faces, each tracked as a video by the project's tracker; the
collected ``.cache/ict_renders/val.npz`` holds the tracker's landmarks, head pose and the
baseline's coefficients). Every estimator reads the same tracked landmarks (an estimator does
not influence tracking), each sequence's found frames being one track (``refine_track`` runs on
it). Scored in ARKit's 52 channels (ICT ``_L``/``_R`` splits of an ARKit channel -> their mean;
tongueOut, which ICT lacks, ignored; left = the subject's left); a frame without a face counts
as all zeros:

- per channel and overall: MAE over all entries, MAE over the active entries (truth > 0.1), and
  the Pearson correlation over time within each sequence (averaged over the sequences where the
  truth moves; a constant prediction scores 0);
- head pose: geodesic angle between the estimated and the true rotation (``mediapipe``: the
  tracker's ``pose.head_pose``; ``mimic``: its own rotation output);
- detection rate: frames where the tracker found the face.

Real clips (no ground truth): on ``obama.mp4`` and ``short_hamilton_clip.mp4`` the main track's
temporal jitter (mean |second difference| over the channels both estimators produce), and on
obama the Pearson r of jawOpen (and of the other lip-gap channels) with the measured inner-lip gap
(landmarks 13/14 distance / 33-263 distance).

Writes docs/benchmarks.md between ``<!-- accuracy -->`` markers and the raw figures to
``.cache/bench/accuracy.json``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
import _package  # noqa: E402

_package.ensure()

from mimic.addon.tracking import estimators  # noqa: E402
from mimic.addon.channels import ARKIT_52, INDEX  # noqa: E402
from mimic.addon.dev.benchmark import write_section  # noqa: E402
from training import ict_params as P  # noqa: E402
from training.ict_model import ict_to_arkit  # noqa: E402

VAL = ROOT / ".cache" / "ict_renders" / "val.npz"
MEDIA = ROOT.parent / "shared" / "data" / "media"
ESTIMATORS = ("mimic", "mediapipe")
SCORED = [j for j, n in enumerate(ARKIT_52) if n != "tongueOut"]
LIP_CHANNELS = ("jawOpen", "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft", "mouthUpperUpRight")
CLIPS = ("obama.mp4", "short_hamilton_clip.mp4")


def geodesic_deg(r1: np.ndarray, r2: np.ndarray) -> np.ndarray:
    tr = np.einsum("nij,nij->n", r1, r2)
    return np.degrees(np.arccos(np.clip((tr - 1) / 2, -1, 1)))


def load_val(path: Path = VAL) -> dict:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def read_val(d: dict, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(N, 52) coefficients (zeros where no face) and (N, 3, 3) rotations (NaN where no face)."""
    est = estimators.create(name)
    found = d["obs_found"].astype(bool) & np.isfinite(d["obs_landmarks"]).all((1, 2))
    n = len(found)
    coeffs = np.zeros((n, len(ARKIT_52)), np.float32)
    rots = np.full((n, 3, 3), np.nan)
    seq = d["sequence"]
    for s in np.unique(seq):
        rows = np.nonzero((seq == s) & found)[0]
        rows = rows[np.argsort(d["sequence_frame"][rows])]
        if not len(rows):
            continue
        lms = d["obs_landmarks"][rows].astype(np.float32)
        if hasattr(est, "predict"):
            out = est.predict(lms)
            c = est.arkit(out["expression"])
            rots[rows] = out["rotation"]
        else:
            from mimic.addon.tracking.estimators import FaceObservation
            c = np.stack([est.estimate(FaceObservation(None, lm, None)) for lm in lms])
            r = d["obs_rotation"][rows].astype(np.float64)
            rots[rows] = P.euler_to_rotation(r[:, 0], r[:, 1], r[:, 2])
        c = est.refine_track(c, lms)
        coeffs[rows] = np.nan_to_num(c, nan=0.0)
    return coeffs, rots


def _pearson(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a - a.mean(), b - b.mean()
    den = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / den) if den > 0 else 0.0


def score_val(d: dict, coeffs: np.ndarray, rots: np.ndarray) -> dict:
    truth = ict_to_arkit(d["expression"])
    seq = d["sequence"]
    per = {}
    for j in SCORED:
        g, p = truth[:, j], coeffs[:, j]
        err = np.abs(p - g)
        act = g > 0.1
        rs = [_pearson(g[seq == s], p[seq == s]) for s in np.unique(seq) if g[seq == s].std() > 1e-3]
        per[ARKIT_52[j]] = {"mae": float(err.mean()), "mae_active": float(err[act].mean()) if act.any() else None,
                            "n_active": int(act.sum()), "r": float(np.mean(rs)) if rs else None}
    err = np.abs(coeffs[:, SCORED] - truth[:, SCORED])
    act = truth[:, SCORED] > 0.1
    rot = np.asarray(d["rotation"], np.float64)
    r_true = P.euler_to_rotation(rot[:, 0], rot[:, 1], rot[:, 2])
    ok = np.isfinite(rots).all((1, 2))
    pose = geodesic_deg(rots[ok], r_true[ok])
    rs = [v["r"] for v in per.values() if v["r"] is not None]
    return {"channels": per, "mae": float(err.mean()), "mae_active": float(err[act].mean()),
            "mean_r": float(np.mean(rs)), "pose_deg_mean": float(pose.mean()), "pose_deg_median": float(np.median(pose)),
            "pose_deg_p90": float(np.percentile(pose, 90)),
            "detection": float(np.mean(d["obs_found"].astype(bool))), "frames": int(len(seq)),
            "sequences": int(len(np.unique(seq)))}


def inner_lip_gap(landmarks: np.ndarray) -> np.ndarray:
    gap = np.linalg.norm(landmarks[:, 13, :2] - landmarks[:, 14, :2], axis=1)
    return gap / np.linalg.norm(landmarks[:, 33, :2] - landmarks[:, 263, :2], axis=1)


def jitter(c: np.ndarray, frames: np.ndarray, channels: np.ndarray) -> float:
    """Mean |second difference| over consecutive frame triples and the given channels."""
    c = c[:, channels]
    ok = (frames[2:] - frames[:-2]) == 2
    d2 = c[2:] - 2 * c[1:-1] + c[:-2]
    return float(np.nanmean(np.abs(d2[ok])))


def real_clips(media: Path) -> dict:
    from mimic.addon.tracking.estimators import FaceObservation
    from mimic.addon.tracking.pipeline import track_video
    out = {}
    ests = {n: estimators.create(n) for n in ESTIMATORS}
    both = np.ones(len(ARKIT_52), bool)
    for e in ests.values():
        both &= e.produces
    channels = np.nonzero(both)[0]
    for clip in CLIPS:
        path = media / clip
        if not path.exists():
            print(f"skipping {clip}: {path} missing", file=sys.stderr)
            continue
        tracks = track_video(path, estimator="mediapipe")
        t = tracks.main_track()
        res = {"frames": int(len(t)), "clip_frames": int(tracks.frame_count)}
        gap = inner_lip_gap(t.landmarks)
        for name, est in ests.items():
            c = np.stack([est.estimate(FaceObservation(None, lm, None)) for lm in t.landmarks])
            c = est.refine_track(c, t.landmarks)
            r = {"jitter": jitter(c, t.frames, channels)}
            if clip == "obama.mp4":
                for ch in LIP_CHANNELS:
                    r["r_" + ch] = _pearson(gap, c[:, INDEX[ch]])
            res[name] = r
        out[clip] = res
    return out


def gates(v: dict, real: dict) -> list[tuple[str, bool, str]]:
    m, b = v["mimic"], v["mediapipe"]
    worst = max(((m["channels"][n]["mae"] - b["channels"][n]["mae"], n) for n in m["channels"]))
    g = [("MAE on active entries ≤ 0.5 × baseline", m["mae_active"] <= 0.5 * b["mae_active"],
          f"{m['mae_active']:.4f} vs 0.5 × {b['mae_active']:.4f} = {0.5 * b['mae_active']:.4f}"),
         ("MAE over all entries ≤ baseline", m["mae"] <= b["mae"], f"{m['mae']:.4f} vs {b['mae']:.4f}"),
         ("mean per-channel correlation clearly higher (≥ baseline + 0.05)", m["mean_r"] >= b["mean_r"] + 0.05,
          f"{m['mean_r']:.3f} vs {b['mean_r']:.3f}"),
         ("no channel's MAE worse than the baseline's by > 0.02", worst[0] <= 0.02,
          f"worst: {worst[1]} {worst[0]:+.4f}"),
         ("head-pose error ≤ 3°", m["pose_deg_mean"] <= 3.0, f"mean {m['pose_deg_mean']:.2f}°"),
         ("detection ≥ 98 % of frames", m["detection"] >= 0.98, f"{100 * m['detection']:.1f} %")]
    ob = real.get("obama.mp4")
    if ob:
        for ch in LIP_CHANNELS:      # the issue: "its jawOpen (and lip-gap channels) follow the lip gap"
            a, c = ob["mimic"]["r_" + ch], ob["mediapipe"]["r_" + ch]
            g.append((f"obama: {ch} vs lip gap r ≥ baseline", a >= c, f"{a:.3f} vs {c:.3f}"))
        g.append(("obama: jitter ≤ baseline", ob["mimic"]["jitter"] <= ob["mediapipe"]["jitter"],
                  f"{ob['mimic']['jitter']:.4f} vs {ob['mediapipe']['jitter']:.4f}"))
    return g


def report(res: dict) -> str:
    v, real = res["val"], res["real"]
    m, b = v["mimic"], v["mediapipe"]
    lines = ["<!-- accuracy -->", "## Coefficient accuracy (`python cli.py bench-accuracy`)", "",
             f"Measured {time.strftime('%Y-%m-%d')}. Synthetic: the held-out val renders ({m['sequences']} sequences, "
             f"{m['frames']} frames of Cycles-rendered ICT faces tracked as videos); truth = the ICT weights in "
             "ARKit's channels (_L/_R splits averaged; tongueOut ignored; a frame without a face counts as all "
             "zeros). r = Pearson correlation over time within a sequence, averaged over the sequences where the "
             "channel moves. Pose: geodesic error of the head rotation (mediapipe: the tracker's pose.py fit; "
             "mimic: its own rotation output).", "",
             "| figure | mimic | mediapipe |", "|---|---:|---:|",
             f"| MAE, all entries | {m['mae']:.4f} | {b['mae']:.4f} |",
             f"| MAE, active entries (truth > 0.1) | {m['mae_active']:.4f} | {b['mae_active']:.4f} |",
             f"| mean per-channel r | {m['mean_r']:.3f} | {b['mean_r']:.3f} |",
             f"| head pose error, mean / median / p90 (°) | {m['pose_deg_mean']:.2f} / {m['pose_deg_median']:.2f} / "
             f"{m['pose_deg_p90']:.2f} | {b['pose_deg_mean']:.2f} / {b['pose_deg_median']:.2f} / {b['pose_deg_p90']:.2f} |",
             f"| detection rate | {100 * m['detection']:.1f} % | {100 * b['detection']:.1f} % |"]
    if "mimic_per_frame" in v:
        f = v["mimic_per_frame"]
        lines.append(f"| mimic per frame (no per-track personalisation or smoothing): MAE all / active, mean r | {f['mae']:.4f} / "
                     f"{f['mae_active']:.4f}, {f['mean_r']:.3f} | |")
    for clip, r in real.items():
        lines.append(f"| {clip}: jitter (mean \\|2nd difference\\|, {r['frames']} frames) | {r['mimic']['jitter']:.4f} | "
                     f"{r['mediapipe']['jitter']:.4f} |")
        if clip == "obama.mp4":
            for ch in LIP_CHANNELS:
                lines.append(f"| obama: r({ch}, inner-lip gap) | {r['mimic']['r_' + ch]:.3f} | "
                             f"{r['mediapipe']['r_' + ch]:.3f} |")
    lines += ["", "| gate | pass | figures |", "|---|---|---|"]
    for name, ok, fig in gates(v, real):
        lines.append(f"| {name} | {'yes' if ok else '**no**'} | {fig} |")
    lines += ["", "Per channel (val renders): MAE all entries, MAE active entries (n active), r.", "",
              "| channel | n active | mimic MAE | mediapipe MAE | mimic MAE active | mediapipe MAE active | mimic r | "
              "mediapipe r |", "|---|---:|---:|---:|---:|---:|---:|---:|"]

    def f(x, p=3):
        return "–" if x is None else f"{x:.{p}f}"
    for n in m["channels"]:
        a, c = m["channels"][n], b["channels"][n]
        lines.append(f"| {n} | {a['n_active']} | {f(a['mae'])} | {f(c['mae'])} | {f(a['mae_active'])} | "
                     f"{f(c['mae_active'])} | {f(a['r'], 2)} | {f(c['r'], 2)} |")
    lines.append("<!-- /accuracy -->")
    return "\n".join(lines) + "\n"


def run(val: Path = VAL, media: Path = MEDIA) -> dict:
    if not val.exists():
        from mimic.addon.errors import InputError
        raise InputError(f"{val} is missing: render and collect the val split "
                         "(python training/render_ict.py --split val; --split val --collect)")
    d = load_val(val)
    res = {"val": {}, "real": {}}
    for name in ESTIMATORS:
        c, r = read_val(d, name)
        res["val"][name] = score_val(d, c, r)
    est = estimators.create("mimic")
    est.personalise = False
    found = d["obs_found"].astype(bool) & np.isfinite(d["obs_landmarks"]).all((1, 2))
    c = np.zeros((len(found), len(ARKIT_52)), np.float32)
    c[found] = np.nan_to_num(est.arkit(est.predict(d["obs_landmarks"][found])["expression"]))
    per_frame = score_val(d, c, np.repeat(np.eye(3)[None], len(found), 0))
    res["val"]["mimic_per_frame"] = {k: per_frame[k] for k in ("mae", "mae_active", "mean_r")}
    res["real"] = real_clips(media)
    return res


def main(args=None) -> int:
    if args is None or isinstance(args, list):
        ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
        ap.add_argument("--val", default=str(VAL))
        ap.add_argument("--media", default=str(MEDIA))
        ap.add_argument("--write", default=str(ROOT / "docs" / "benchmarks.md"))
        args = ap.parse_args(args)
    res = run(Path(args.val), Path(args.media))
    section = report(res)
    print(section)
    out = ROOT / ".cache" / "bench" / "accuracy.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1))
    write_section(Path(args.write), section, tag="accuracy")
    print(f"wrote {args.write} and {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
