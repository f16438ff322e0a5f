"""``cli.py bench-cyclegan``: a trained ``cyclegan`` model against issue 10's gates (dev-only, bpy-free).

On a clip (default obama.mp4) the model's generator turns each tracked frame's aligned crop into the
character's mesh (the mesh-cache output: every vertex decoded from the map) and its shape-key
projection (the keys output). Measured:

- **mouth**: the character's mouth opening on the output mesh (its lip_upper - lip_lower landmark
  vertices, in its inter-ocular distances) against the human's inner-lip gap (MediaPipe 13 - 14 over
  the outer eye corners 33 - 263, in the image): Pearson r (gate ≥ 0.7 on obama);
- **eyes** (default hamilton clip): each eyelid's opening on the output mesh against the human's same
  side and the other side (sides never swapped: the same side must correlate better);
- **projection**: the shape-key output's distance to the mesh output per frame, as a fraction of the
  mesh output's displacement norm (gate ≤ 10 %, median);
- **validity**: per frame the median relative edge-length change of the output mesh against the
  shape-key projection (the nearest mesh the rig itself can make; gate ≤ 5 %) and flipped triangles;
- **speed**: generator inference per frame on one onnxruntime thread at the model's size (and at
  128 px where the network is fully convolutional; gate ≤ 5 ms at 128 px);
- **side by side** (with bpy, unless ``--no-compare``): the same signals on the mesh the ``arkit`` and
  ``exprgen`` methods make on the same character from the same tracks (their key values through the
  character's linear shape-key basis, the shared default filter on), beside cyclegan's.

Writes the section ``cyclegan`` of docs/benchmarks.md (``--write``).
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
import _package  # noqa: E402

_package.ensure()

from mimic.addon.methods.cyclegan import crops as C  # noqa: E402
from mimic.addon.methods.cyclegan.model import CycleganModel  # noqa: E402
from mimic.addon.methods.exprgen import features as F  # noqa: E402
from mimic.addon.dev.metrics import pearson  # noqa: E402



def _pt(model: CycleganModel, verts: np.ndarray, name: str) -> np.ndarray:
    i = int(model.landmark_ids[F.L[name]])
    return verts[:, i] if i >= 0 else np.full((len(verts), 3), np.nan)


def character_openings(model: CycleganModel, verts: np.ndarray) -> dict:
    iod = np.linalg.norm(_pt(model, verts, "eye_outer_left") - _pt(model, verts, "eye_outer_right"), axis=1)
    d = lambda a, b: np.linalg.norm(_pt(model, verts, a) - _pt(model, verts, b), axis=1) / iod   # noqa: E731
    return {"mouth": d("lip_upper", "lip_lower"), "eye_left": d("eyelid_upper_left", "eyelid_lower_left"),
            "eye_right": d("eyelid_upper_right", "eyelid_lower_right")}


def human_openings(lm: np.ndarray) -> dict:
    lm = np.asarray(lm, np.float64)[..., :2]
    iod = np.linalg.norm(lm[:, 263] - lm[:, 33], axis=1)
    d = lambda a, b: np.linalg.norm(lm[:, a] - lm[:, b], axis=1) / iod   # noqa: E731
    return {"mouth": d(13, 14), "eye_left": d(386, 374), "eye_right": d(159, 145)}


def _edges(tri: np.ndarray) -> np.ndarray:
    e = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def validity(model: CycleganModel, mesh: np.ndarray, ref: np.ndarray) -> tuple[float, int]:
    tri = np.asarray(model.codec.mesh.triangle_vertices)
    e = _edges(tri)
    ln = lambda v: np.linalg.norm(v[:, e[:, 0]] - v[:, e[:, 1]], axis=2)   # noqa: E731
    lr = ln(ref)
    rel = np.abs(ln(mesh) / np.maximum(lr, 1e-12) - 1.0)
    n = lambda v: np.cross(v[:, tri[:, 1]] - v[:, tri[:, 0]], v[:, tri[:, 2]] - v[:, tri[:, 0]])   # noqa: E731
    flipped = int(((n(mesh) * n(ref)).sum(2) < 0).sum())
    return float(np.median(np.median(rel, axis=1))), flipped


def timing(model: CycleganModel, size: int, runs: int = 60) -> float:
    """Median ms of one generator call on one crop of ``size`` px."""
    x = np.random.default_rng(0).uniform(-1, 1, (1, 3, size, size)).astype(np.float32)
    for _ in range(5):
        model.session.run(None, {model.input_name: x})
    t = []
    for _ in range(runs):
        t0 = time.perf_counter()
        model.session.run(None, {model.input_name: x})
        t.append(time.perf_counter() - t0)
    return 1000 * float(np.median(t))


def run_clip(model: CycleganModel, video: Path) -> dict:
    from mimic.addon import track_video
    tracks = track_video(video)
    track = tracks.face_track(None)
    frames, crops = C.track_crops(tracks, track, model.crop_size)
    ok = np.isfinite(track.landmarks).all((1, 2))
    mesh = model.vertices(model.maps(crops))
    values = model.project(mesh)
    keys = model.reconstruct(values)
    disp = np.linalg.norm((mesh - model.codec.neutral[None]).reshape(len(mesh), -1), axis=1)
    proj = np.linalg.norm((keys - mesh).reshape(len(mesh), -1), axis=1) / np.maximum(disp, 1e-12)
    h = human_openings(track.landmarks[ok])
    c, ck = character_openings(model, mesh), character_openings(model, keys)
    edge, flipped = validity(model, mesh, keys)
    return {"video": video.name, "frames": int(len(frames)), "human": h, "mesh": c, "keys": ck,
            "projection_median": float(np.median(proj)), "edge_median": edge, "flipped": flipped,
            "flipped_frames": int(flipped_frames(model, mesh, keys)), "values": values, "tracks": tracks,
            "track": track}


def flipped_frames(model: CycleganModel, mesh: np.ndarray, ref: np.ndarray) -> int:
    tri = np.asarray(model.codec.mesh.triangle_vertices)
    n = lambda v: np.cross(v[:, tri[:, 1]] - v[:, tri[:, 0]], v[:, tri[:, 2]] - v[:, tri[:, 0]])   # noqa: E731
    return int(((n(mesh) * n(ref)).sum(2) < 0).any(1).sum())


def compare(model: CycleganModel, clips: list[dict], cache_dir: Path) -> dict:
    """{method: {clip name: openings}} of ``arkit`` and ``exprgen`` on the model's character (bpy)."""
    import bpy
    from mimic.addon.retarget import core
    from mimic.operators import api
    blend = model.meta.get("blend")
    if not blend or not Path(blend).is_file():
        raise FileNotFoundError(f"the model's .blend {blend!r} is not here")
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    out: dict = {}
    for method in ("arkit", "exprgen"):
        t0 = time.perf_counter()
        _, _, built = api.prepare(model.character, method=method, cache_dir=cache_dir)
        out[method] = {}
        for clip in clips:
            tracks, track = clip["tracks"], clip["track"]
            sol = core.solve_track(built, tracks, track, core.RetargetOptions(method=method))
            col = {c.key: j for j, c in enumerate(sol.controls)}
            ok = np.isfinite(track.landmarks).all((1, 2))
            rows = np.asarray(track.frames)[ok]
            v = np.zeros((len(rows), len(model.keys)))
            for k, key in enumerate(model.keys):
                if key in col:
                    v[:, k] = np.nan_to_num(sol.values[rows, col[key]])
            out[method][clip["video"]] = character_openings(model, model.reconstruct(v))
        print(f"{method}: built and solved in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return out


def report(model: CycleganModel, mouth: dict, eyes: dict | None, ms: dict, others: dict | None = None) -> str:
    r_mesh = pearson(mouth["mesh"]["mouth"], mouth["human"]["mouth"])
    r_keys = pearson(mouth["keys"]["mouth"], mouth["human"]["mouth"])
    t = model.meta.get("training", {})
    lines = ["<!-- cyclegan -->", "## CycleGAN method (issue 10)", "",
             f"`python cli.py bench-cyclegan --model DIR` on the model of `{model.character}` in "
             f"`{Path(model.folder).name}` ({model.size} px maps; trained {t.get('steps')} steps, "
             f"{t.get('minutes')} min on {t.get('threads')} thread(s), on {', '.join(Path(v).name for v in model.meta.get('videos', []))}). "
             "Signals on the output mesh (every vertex decoded from the map) and on its shape-key projection.",
             "", "| measure | value | gate |", "|---|---|---|",
             f"| mouth opening vs the human's inner-lip gap, {mouth['video']} ({mouth['frames']} frames), mesh | "
             f"r = {r_mesh:.2f} | ≥ 0.7 {'met' if r_mesh >= 0.7 else 'not met'} |",
             f"| the same, shape-key output | r = {r_keys:.2f} | |"]
    if eyes is not None:
        both = pearson(eyes["human"]["eye_left"], eyes["human"]["eye_right"])
        lines.append(f"| the human's own left vs right eyelid opening, {eyes['video']} | r = {both:.2f} | "
                     "(near 1: the eyes move together and 'same side higher' cannot tell the sides apart) |")
        for side, other in (("left", "right"), ("right", "left")):
            same = pearson(eyes["mesh"][f"eye_{side}"], eyes["human"][f"eye_{side}"])
            cross = pearson(eyes["mesh"][f"eye_{side}"], eyes["human"][f"eye_{other}"])
            lines.append(f"| {side} eyelid opening vs the human's {side} / {other}, {eyes['video']} | "
                         f"r = {same:.2f} / {cross:.2f} | follows; same side higher: "
                         f"{'yes' if same > cross else 'no'} |")
    for clip in [mouth] + ([eyes] if eyes is not None else []):
        lines.append(f"| shape-key output vs mesh output, {clip['video']} (median per frame, of the displacement) | "
                     f"{100 * clip['projection_median']:.1f} % | ≤ 10 % "
                     f"{'met' if clip['projection_median'] <= 0.10 else 'not met'} |")
        lines.append(f"| edge-length change vs the shape-key projection, {clip['video']} (median) | "
                     f"{100 * clip['edge_median']:.1f} %; flipped: {clip['flipped']} triangle-frames in "
                     f"{clip.get('flipped_frames', '?')} of {clip['frames']} frames | ≤ 5 %, none "
                     f"{'met' if clip['edge_median'] <= 0.05 and clip['flipped'] == 0 else 'not met'} |")
    for size, v in ms.items():
        lines.append(f"| generator, one onnxruntime thread, {size} px maps ({model.crop_size} px crops) | {v:.2f} ms / frame | "
                     f"{'≤ 5 ms ' + ('met' if v <= 5 else 'not met') if size == 128 else ''} |")
    if others:
        lines += ["", f"Side by side on `{model.character}`, the same tracks and signals (arkit: the name-matched "
                  "mapping; exprgen: its pose-library model; both with the default One Euro filter, their keys "
                  "through the character's shape-key basis; cyclegan: the mesh output, unfiltered, and its "
                  "shape-key projection):", "",
                  f"| method | mouth r, {mouth['video']} | " + (f"left eyelid r same / other side, {eyes['video']} | "
                                                             f"right eyelid r same / other side, {eyes['video']} |"
                                                             if eyes is not None else ""),
                  "|---|---|" + ("---|---|" if eyes is not None else "")]

        def row(name, m_open, e_open):
            cells = [name, f"{pearson(m_open['mouth'], mouth['human']['mouth']):.2f}"]
            if eyes is not None:
                for side, other in (("left", "right"), ("right", "left")):
                    cells.append(f"{pearson(e_open[f'eye_{side}'], eyes['human'][f'eye_{side}']):.2f} / "
                                 f"{pearson(e_open[f'eye_{side}'], eyes['human'][f'eye_{other}']):.2f}")
            return "| " + " | ".join(cells) + " |"
        lines.append(row("cyclegan (mesh)", mouth["mesh"], eyes["mesh"] if eyes else None))
        lines.append(row("cyclegan (shape keys)", mouth["keys"], eyes["keys"] if eyes else None))
        for method, per in others.items():
            lines.append(row(method, per[mouth["video"]], per.get(eyes["video"]) if eyes else None))
        signals = [("mouth", mouth, "mouth")] + ([("left eyelid", eyes, "eye_left"), ("right eyelid", eyes, "eye_right")]
                                                  if eyes is not None else [])
        wins, losses = [], []
        for label, clip, key in signals:
            mine = pearson(clip["mesh"][key], clip["human"][key])
            for method, per in others.items():
                theirs = pearson(per[clip["video"]][key], clip["human"][key])
                (wins if mine > theirs else losses).append(f"{label} vs {method} ({mine:.2f} against {theirs:.2f})")
        lines += ["", "Where cyclegan wins: " + ("; ".join(wins) or "nowhere") + ". Where it loses: " +
                  ("; ".join(losses) or "nowhere") + "."]
    lines += ["", "Not measured yet: FER agreement on renders. The edge-length and flip reference is the shape-key "
              "projection (the nearest mesh the rig makes), not the nearest pose-library mesh.", "<!-- /cyclegan -->", ""]
    return "\n".join(lines)


def main(args) -> int:
    from mimic.addon.dev.benchmark import write_section
    model = CycleganModel.load(args.model, threads=1)
    mouth = run_clip(model, Path(args.video))
    eyes = run_clip(model, Path(args.eyes_video)) if args.eyes_video else None
    ms = {model.size: timing(model, model.crop_size)}
    if model.size != 128:
        try:
            ms[128] = timing(model, 128)
        except Exception as exc:   # noqa: BLE001  (an export with fixed spatial dimensions)
            print(f"note: cannot time the generator at 128 px ({exc})", file=sys.stderr)
    others = None
    if not getattr(args, "no_compare", False):
        import os
        sys.stdout.flush()
        saved = os.dup(1)
        os.dup2(2, 1)                 # Blender's own lines (file reads, exprgen's renders) to stderr
        try:
            others = compare(model, [c for c in (mouth, eyes) if c is not None],
                             Path(getattr(args, "cache", None) or ROOT / ".cache" / "cyclegan"))
        except (ImportError, FileNotFoundError) as exc:
            print(f"note: no side-by-side with arkit / exprgen ({exc})", file=sys.stderr)
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)
    section = report(model, mouth, eyes, ms, others)
    print(section)
    card = Path(model.folder) / "model_card.md"
    if card.is_file():             # the model card carries its own benchmark figures
        text = card.read_text().split("\n## Benchmark (bench-cyclegan)")[0].rstrip("\n")
        body = [ln for ln in section.splitlines() if not ln.startswith("<!--") and not ln.startswith("## ")]
        card.write_text(text + "\n\n## Benchmark (bench-cyclegan)\n" + "\n".join(body).strip("\n") + "\n")
    if args.write:
        write_section(Path(args.write), section, tag="cyclegan")
        print(f"wrote {args.write}", file=sys.stderr)
    return 0
