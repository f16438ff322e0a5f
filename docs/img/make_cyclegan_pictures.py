"""Render docs/img/cyclegan_actor_exprgen_cyclegan.png: actor frame | ExprGen | CycleGAN on the koala.

    .venv/bin/python docs/img/make_cyclegan_pictures.py [--model DIR] [--keep DIR]

The actor is the synthetic ICT FaceKit performance of ``make_exprgen_pictures.py`` (MIT head,
rendered here; no photo or video is redistributed): six key poses, tracked by Mimic's own tracker.
Per shown frame, beside the actor:

1. ``exprgen`` onto a name-blind copy of koala.blend (landmarks, pose library and training from
   scratch in a temporary cache, as in ``make_exprgen_pictures.py``);
2. ``cyclegan`` with the model in ``--model``: the shape-key projection that is baked (*Shape Keys*
   output), and the network's own vertices (*Mesh Cache* output), put on the mesh through a temporary
   shape key for the render (removed afterwards; the file is never saved).

The method trains per actor on the actor's footage. ``--train-minutes M`` does that here: a separate,
longer synthetic performance of the same ICT actor (``TRAIN_POSES`` random key poses at random
strengths, none of them the shown frames, rendered at 160 px) is rendered and ``cli.py character
train-cyclegan --size 64 --minutes M`` trains the koala's model on it into ``--model``; the picture's
frames are then held out. Without it an existing model is used (e.g. ``.cache/cyclegan/koala128``,
trained on two real actors' footage, which barely moves the koala on this synthetic face: measured, the
caption says which model it is).
"""
import argparse
import sys
import time
from pathlib import Path

import bpy
import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import make_exprgen_pictures as X  # noqa: E402  (its ICT performance, renders and grid helpers)

from mimic.addon.retarget import core  # noqa: E402
from mimic.addon.retarget.character import SHAPE_KEY, Control  # noqa: E402
from mimic.operators import api  # noqa: E402
from mimic.operators.character_analysis import render_poses  # noqa: E402
from mimic.operators.scene_data import describe  # noqa: E402

OUT = X.ROOT / "docs" / "img" / "cyclegan_actor_exprgen_cyclegan.png"
MODEL = X.ROOT / ".cache" / "cyclegan" / "koala-ict64"
TRAIN_POSES, TRAIN_SIZE = 50, 160          # the training performance: poses, frame size
COLUMNS = ("actor (ICT head)", "koala: exprgen", "koala: cyclegan keys", "koala: cyclegan mesh")


def cyclegan(tracks, model: Path, log) -> tuple[np.ndarray, np.ndarray, dict]:
    """Renders of the SHOWN frames: (shape-key projection, the network's own vertices), and the report."""
    bpy.ops.wm.open_mainfile(filepath=str(X.CHARACTERS / "koala.blend"))
    obj = bpy.data.objects["koala"]
    opts = {"model": str(model), "cyclegan_output": "meshcache"}
    method = api.build_method(obj, describe(obj), "cyclegan", opts)
    t0 = time.perf_counter()
    sol = core.solve_track(method, tracks, tracks.main_track(), core.RetargetOptions(method="cyclegan",
                                                                                     method_options=opts))
    keys = [c for c in sol.controls if c.kind == SHAPE_KEY]
    values = np.nan_to_num(np.asarray(sol.values[:, [sol.controls.index(c) for c in keys]], np.float32))
    log(f"cyclegan: solved in {time.perf_counter() - t0:.1f} s; {sol.report['cyclegan']}")
    projected = render_poses(obj, keys, values, X.SHOWN, size=X.TILE, samples=12)
    tmp = obj.shape_key_add(name="mimic_picture_tmp", from_mix=False)
    raw = []
    try:
        for f in X.SHOWN:
            v = sol.vertices[f]
            if not np.isfinite(v).all():
                v = np.asarray(method.model.codec.neutral, np.float32)
            tmp.data.foreach_set("co", np.asarray(v, np.float32).ravel())
            raw.append(render_poses(obj, [Control(SHAPE_KEY, obj.name, tmp.name)], np.ones((1, 1), np.float32), [0],
                                    size=X.TILE, samples=12)[0])
    finally:
        obj.shape_key_remove(tmp)
    return projected, np.stack(raw), sol.report


def training_performance(seed: int = 7) -> tuple[list[str], np.ndarray]:
    """TRAIN_POSES random poses (each a KEY_POSES expression, sometimes two mixed, at 0.4-1 of its
    strength), eased in and held like the shown performance."""
    names = sorted({n for _, pose in X.KEY_POSES for n in pose})
    rng = np.random.default_rng(seed)
    poses = [np.zeros(len(names), np.float32)]
    for _ in range(TRAIN_POSES):
        row = np.zeros(len(names), np.float32)
        for k in rng.choice(np.arange(1, len(X.KEY_POSES)), size=int(rng.integers(1, 3)), replace=False):
            s = float(rng.uniform(0.4, 1.0))
            for n, v in X.KEY_POSES[k][1].items():
                row[names.index(n)] = max(row[names.index(n)], s * v)
        poses.append(row)
    rows = []
    for k in range(1, len(poses)):
        for f in range(X.RAMP + X.HOLD):
            t = min((f + 1) / X.RAMP, 1.0)
            rows.append(poses[k - 1] + t * t * (3 - 2 * t) * (poses[k] - poses[k - 1]))
    return names, np.array(rows, np.float32)


def train(work: Path, model: Path, minutes: float, log) -> None:
    import subprocess
    folder = work / "train_actor"
    folder.mkdir(parents=True, exist_ok=True)
    perf = training_performance()
    if not all((folder / f"frame_{i:04d}.png").exists() for i in range(len(perf[1]))):
        X.render_actor(folder, perf, size=TRAIN_SIZE, samples=8)
    log(f"training performance: {len(perf[1])} frames in {folder}")
    cmd = [sys.executable, str(X.ROOT / "cli.py"), "character", "train-cyclegan", "--blend",
           str(X.CHARACTERS / "koala.blend"), "--target", "koala", "--video", str(folder), "--out", str(model),
           "--minutes", f"{minutes:g}", "--size", "64", "--cache", str(work / "cache-train")]
    subprocess.run(cmd, check=True)
    log(f"trained {model}")


def _trained_on(model: Path) -> str:
    import json
    meta = json.loads((model / "cyclegan.json").read_text())
    t = meta.get("training", {})
    videos = meta.get("videos") or meta.get("sources") or []
    where = ", ".join(Path(str(v)).name for v in videos) if videos else "its training clips"
    return f"{t.get('minutes', '?')} min on {where}"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", type=Path, default=MODEL, help="trained cyclegan model folder for the koala")
    ap.add_argument("--keep", type=Path, help="keep the actor frames and caches in this folder")
    ap.add_argument("--train-minutes", type=float, default=0.0,
                    help="first train --model on a separate synthetic performance of the same actor")
    args = ap.parse_args()
    if not args.train_minutes and not (args.model / "generator.onnx").exists():
        sys.exit(f"no cyclegan model in {args.model}: give --train-minutes M (see this script's docstring)")
    with X.picture_run(args.keep, "mimic-cyclegan-pictures-") as (work, frames_dir, log):
        if args.train_minutes:
            train(work, args.model, args.train_minutes, log)
        actor = X.actor_frames(frames_dir, args.keep is not None, log)
        tracks = api.track(frames_dir, fps=X.FPS)
        exprgen = X.retarget(tracks, "koala.blend", "koala", work / "cache-koala", 1, log, sheet=False)
        projected, raw, report = cyclegan(tracks, args.model, log)
        header = [X.caption(X.TILE, [(t, (235, 235, 235))], 24, 0.5) for t in COLUMNS]
        rows = [np.concatenate(header, axis=1)]
        for k, f in enumerate(X.SHOWN):
            a = cv2.resize(actor[f], (X.TILE, X.TILE), interpolation=cv2.INTER_AREA)
            row = np.concatenate([a, exprgen["shown"][k][:, :, ::-1], projected[k][:, :, ::-1], raw[k][:, :, ::-1]],
                                 axis=1).copy()
            label = f"frame {f}: {X.KEY_POSES[k + 1][0]}"
            cv2.rectangle(row, (0, 0), (cv2.getTextSize(label, X.FONT, 0.42, 1)[0][0] + 10, 20), X.BG, -1)
            cv2.putText(row, label, (5, 14), X.FONT, 0.42, (235, 235, 235), 1, cv2.LINE_AA)
            rows.append(row)
        note = X.caption(rows[0].shape[1], [
            (f"cyclegan: model {args.model.name} ({_trained_on(args.model)}); the frames shown are held out;", (200, 200, 200)),
            (f"projection residual {report['cyclegan'].get('projection_residual_median', 0):.2f} of the "
             f"displacement; network {report['cyclegan'].get('network_ms_per_frame')} ms/frame; fold guard: "
             f"{report['cyclegan'].get('unfolded_frames')} of {report['cyclegan'].get('frames')} frames", (200, 200, 200))])
        sep = np.full((2, rows[0].shape[1], 3), 20, np.uint8)
        out = []
        for r in rows + [note]:
            out += [r, sep]
        X.write_png(OUT, np.concatenate(out[:-1], axis=0))
        log(f"wrote {OUT}")


if __name__ == "__main__":
    main()
