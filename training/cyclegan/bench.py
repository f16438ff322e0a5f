"""``cli.py bench-cyclegan``: a trained ``cyclegan`` model against issue 10's gates (dev-only, bpy-free).

On a clip (default obama.mp4) the model's generator turns each tracked frame's aligned crop into the
character's mesh (the mesh-cache output: every vertex decoded from the map) and its shape-key
projection (the keys output). Measured:

- **mouth**: the character's mouth opening on the output mesh (its lip_upper - lip_lower landmark
  vertices, in its inter-ocular distances) against the human's inner-lip gap (MediaPipe 13 - 14 over
  the outer eye corners 33 - 263, in the image): Pearson r (gate ≥ 0.7 on obama);
- **eyes** (default hamilton clip): each eyelid's opening on the output mesh against the human's same
  side and the other side: follows at r ≥ 0.7 (issue 9's eye gate), sides never swapped (the same side
  must correlate better); whether the clip blinks at all (an eye below half its median opening) and
  the same figures on the mouth clip (obama, which blinks) for information;
- **projection**: the shape-key output's distance to the mesh output per frame, as a fraction of the
  mesh output's displacement norm (gate ≤ 10 %, median);
- **validity**: per frame the median relative edge-length change of the output mesh against the
  nearest pose-library mesh (of the poses domain B was made of, kept with the model;
  gate ≤ 5 %) and the triangles flipped against it;
- **FER** (with the side by side): FER's class on the actor's frames against renders of the character
  at each method's values, and whether FER reads the character at all;
- **speed**: generator inference per frame on one onnxruntime thread at the model's size (and at
  128 px where the network is fully convolutional; gate ≤ 5 ms at 128 px), and as a ratio to the
  tracking of the mouth clip timed in the same run;
- **side by side** (with bpy, unless ``--no-compare``): the same signals on the mesh the ``arkit`` and
  ``exprgen`` methods make on the same character from the same tracks (their key values through the
  character's linear shape-key basis, the shared default filter on), beside cyclegan's.

Writes the section ``cyclegan`` of docs/benchmarks.md (``--write``; ``--section NAME`` another one, e.g.
for a second character's model).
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
from mimic.addon.methods.cyclegan.model import CycleganModel, flipped  # noqa: E402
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


def validity(model: CycleganModel, mesh: np.ndarray, ref: np.ndarray) -> tuple[float, int, int]:
    """(median over frames of the median relative edge-length change against ``ref``, flipped
    triangle-frames, frames with a flipped triangle)."""
    tri = np.asarray(model.codec.mesh.triangle_vertices)
    e = _edges(tri)
    ln = lambda v: np.linalg.norm(v[:, e[:, 0]] - v[:, e[:, 1]], axis=2)   # noqa: E731
    rel = np.abs(ln(mesh) / np.maximum(ln(ref), 1e-12) - 1.0)
    flips = flipped(tri, mesh, ref)
    return float(np.median(np.median(rel, axis=1))), int(flips.sum()), int(flips.any(1).sum())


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


def has_blinks(opening: np.ndarray) -> bool:
    """Whether an eyelid-opening series blinks: drops below half its median (exprgen bench's rule)."""
    o = np.asarray(opening, np.float64)
    o = o[np.isfinite(o)]
    return bool(len(o) and o.min() < 0.5 * np.median(o))


EYE_R = 0.7      # "follows": the eye gate of issue 9 (r >= 0.7 where the clip blinks), used here the same way


def run_clip(model: CycleganModel, video: Path) -> dict:
    from mimic.addon import track_video
    t0 = time.perf_counter()
    tracks = track_video(video)
    track_ms = (time.perf_counter() - t0) / max(tracks.frame_count, 1) * 1000
    track = tracks.face_track(None)
    frames, crops = C.track_crops(tracks, track, model.crop_size)
    ok = np.isfinite(track.landmarks).all((1, 2))
    mesh, values, unfolded = model.solve_maps(model.maps(crops))
    keys = model.reconstruct(values)
    disp = np.linalg.norm((mesh - model.codec.neutral[None]).reshape(len(mesh), -1), axis=1)
    proj = np.linalg.norm((keys - mesh).reshape(len(mesh), -1), axis=1) / np.maximum(disp, 1e-12)
    h = human_openings(track.landmarks[ok])
    c, ck = character_openings(model, mesh), character_openings(model, keys)
    has_library = model.library is not None
    ref = model.reconstruct(model.nearest_library(values)) if has_library else keys
    edge, flips, flip_frames = validity(model, mesh, ref)
    return {"video": video.name, "frames": int(len(frames)), "human": h, "mesh": c, "keys": ck,
            "projection_median": float(np.median(proj)), "edge_median": edge, "flipped": flips,
            "flipped_frames": flip_frames, "unfolded": unfolded,
            "reference": "the nearest pose-library mesh" if has_library else
            "the shape-key projection (the model keeps no pose library)",
            "values": values, "tracks": tracks, "track": track, "frames_index": np.asarray(frames),
            "tracking_ms_per_frame": track_ms,
            "path": str(video)}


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
    values: dict = {}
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
            values.setdefault(method, {})[clip["video"]] = dict(zip(rows.tolist(), v))
        print(f"{method}: built and solved in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    out["_fer"] = fer_agreement(model, clips[0], values)
    if model.library is not None:     # the other methods' meshes checked as cyclegan's: folds the rig itself makes
        out["_flips"] = {}
        for method in ("arkit", "exprgen"):
            v = np.array(list(values[method][clips[0]["video"]].values()), np.float64)
            mesh = model.reconstruct(v)
            ref = model.reconstruct(model.nearest_library(v))
            out["_flips"][method] = (*validity(model, mesh, ref)[1:], len(v))
    return out


FER_FRAMES = 24


def fer_agreement(model: CycleganModel, clip: dict, values: dict) -> dict:
    """FER's class on the human frames vs on front renders of the character at each method's values on the
    same frames (``FER_FRAMES`` evenly spaced), and whether FER reads the character at all: its classes
    over the renders of all methods (one class on >= 90 % of them: it does not)."""
    import bpy
    from mimic.addon import runtime
    from mimic.addon.tracking.expression import ExpressionClassifier
    from mimic.operators.character_analysis import auto_landmarks
    from mimic.operators.scene_data import describe
    from training import bench_exprgen as BE
    obj = bpy.data.objects[model.character]
    controls = describe(obj).find_all(model.keys, lambda key: f"'{obj.name}' has no control {key} of the model")
    fer = ExpressionClassifier(runtime.model_path("fer_emotion"))
    cyc = dict(zip(clip["frames_index"].tolist(), clip["values"]))
    common = sorted(set(cyc) & set(values["arkit"][clip["video"]]) & set(values["exprgen"][clip["video"]]))
    pick = [common[i] for i in np.unique(np.linspace(0, len(common) - 1, min(FER_FRAMES, len(common))).round().astype(int))]
    human = BE.fer_human(Path(clip["path"]), clip["tracks"], np.array(pick), fer, track=clip["track"])
    box = BE.render_face_box(auto_landmarks(obj, size=BE.LANDMARK_SIZE))
    per = {"cyclegan": cyc, **{m: values[m][clip["video"]] for m in ("arkit", "exprgen")}}
    out = {"frames": len(pick), "human": np.bincount(human, minlength=7).tolist(), "methods": {}}
    seen = []
    for method, rows in per.items():
        v = np.array([rows[f] for f in pick], np.float32)
        cls = BE.fer_character(obj, controls, v, box, fer)
        seen.append(cls)
        out["methods"][method] = {"agree": float(np.mean(cls == human)), "classes": np.bincount(cls, minlength=7).tolist()}
    allc = np.bincount(np.concatenate(seen), minlength=7)
    out["character_classes"] = allc.tolist()
    out["reads_character"] = bool(allc.max() < 0.9 * allc.sum())
    return out


def report(model: CycleganModel, mouth: dict, eyes: dict | None, ms: dict, others: dict | None = None,
           tag: str = "cyclegan") -> str:
    r_mesh = pearson(mouth["mesh"]["mouth"], mouth["human"]["mouth"])
    r_keys = pearson(mouth["keys"]["mouth"], mouth["human"]["mouth"])
    t = model.meta.get("training", {})
    title = "## CycleGAN method (issue 10)" if tag == "cyclegan" else \
        f"## CycleGAN method on `{model.character}` (issue 10)"
    lines = [f"<!-- {tag} -->", title, "",
             f"`python cli.py bench-cyclegan --model DIR` on the model of `{model.character}` in "
             f"`{Path(model.folder).name}` ({model.size} px maps; trained {t.get('steps')} steps, "
             f"{t.get('minutes')} min on {t.get('threads')} thread(s), on {', '.join(Path(v).name for v in model.meta.get('videos', []))}). "
             "Signals on the output mesh (every vertex decoded from the map) and on its shape-key projection.",
             "", "| measure | value | gate |", "|---|---|---|",
             f"| mouth opening vs the human's inner-lip gap, {mouth['video']} ({mouth['frames']} frames), mesh | "
             f"r = {r_mesh:.2f} | ≥ 0.7 {'met' if r_mesh >= 0.7 else 'not met'} |",
             f"| the same, shape-key output | r = {r_keys:.2f} | |"]
    for clip in [c for c in (eyes, mouth) if c is not None]:
        both = pearson(clip["human"]["eye_left"], clip["human"]["eye_right"])
        blinks = [side for side in ("left", "right") if has_blinks(clip["human"][f"eye_{side}"])]
        lines.append(f"| the human's own left vs right eyelid opening, {clip['video']} | r = {both:.2f}; blinks "
                     f"(an eye below half its median opening): {' and '.join(blinks) or 'none'} | (near 1: the eyes "
                     "move together and 'same side higher' cannot tell the sides apart) |")
        for side, other in (("left", "right"), ("right", "left")):
            same = pearson(clip["mesh"][f"eye_{side}"], clip["human"][f"eye_{side}"])
            cross = pearson(clip["mesh"][f"eye_{side}"], clip["human"][f"eye_{other}"])
            gate = (f"follows (r ≥ {EYE_R}): {'met' if same >= EYE_R else 'not met'}; same side higher: "
                    f"{'yes' if same > cross else 'no'}") if clip is eyes else "(the clip with blinks; not a gate)"
            lines.append(f"| {side} eyelid opening vs the human's {side} / {other}, {clip['video']} | "
                         f"r = {same:.2f} / {cross:.2f} | {gate} |")
    for clip in [mouth] + ([eyes] if eyes is not None else []):
        lines.append(f"| shape-key output vs mesh output, {clip['video']} (median per frame, of the displacement) | "
                     f"{100 * clip['projection_median']:.1f} % | ≤ 10 % "
                     f"{'met' if clip['projection_median'] <= 0.10 else 'not met'} |")
        lines.append(f"| edge-length change vs the nearest pose-library mesh, {clip['video']} (median) | "
                     f"{100 * clip['edge_median']:.1f} %; frames the fold guard moved towards the nearest library "
                     f"pose: {clip['unfolded']}; flipped after it: {clip['flipped']} triangle-frames in "
                     f"{clip.get('flipped_frames', '?')} of {clip['frames']} frames | ≤ 5 %, none "
                     f"{'met' if clip['edge_median'] <= 0.05 and clip['flipped'] == 0 else 'not met'} |")
    track_ms = mouth["tracking_ms_per_frame"]
    for size, v in ms.items():
        lines.append(f"| generator, one onnxruntime thread, {size} px maps ({model.crop_size} px crops) | {v:.2f} ms / frame "
                     f"({v / track_ms:.3f} × tracking {mouth['video']} in this run, {track_ms:.1f} ms / frame) | "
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
        for method, per in ((m, p) for m, p in others.items() if not m.startswith("_")):
            lines.append(row(method, per[mouth["video"]], per.get(eyes["video"]) if eyes else None))
        signals = [("mouth", mouth, "mouth")] + ([("left eyelid", eyes, "eye_left"), ("right eyelid", eyes, "eye_right")]
                                                  if eyes is not None else [])
        wins, losses = [], []
        for label, clip, key in signals:
            mine = pearson(clip["mesh"][key], clip["human"][key])
            for method, per in ((m, p) for m, p in others.items() if not m.startswith("_")):
                theirs = pearson(per[clip["video"]][key], clip["human"][key])
                (wins if mine > theirs else losses).append(f"{label} vs {method} ({mine:.2f} against {theirs:.2f})")
        lines += ["", "Where cyclegan wins: " + ("; ".join(wins) or "nowhere") + ". Where it loses: " +
                  ("; ".join(losses) or "nowhere") + "."]
    flips = (others or {}).get("_flips")
    if flips:
        lines += ["", f"Flipped triangles on {mouth['video']} against the nearest pose-library mesh, the other methods' "
                  "meshes (their values through the rig's basis, no fold guard) counted the same way: cyclegan "
                  f"{mouth['flipped']} triangle-frames in {mouth['flipped_frames']} of {mouth['frames']} frames; " +
                  "; ".join(f"{m} {a} in {b} of {n}" for m, (a, b, n) in flips.items()) +
                  ". The rig itself folds: its own library poses turn triangles over against the neutral mesh "
                  "(the eyelids closing with the brows down), so a flip here is a fold of a combination the "
                  "library has no near pose of, made by the rig at those values."]
    fer = (others or {}).get("_fer")
    if fer:
        from mimic.addon.tracking.expression import EMOTIONS
        hist = lambda c: ", ".join(f"{EMOTIONS[i]} {k}" for i, k in enumerate(c) if k)   # noqa: E731
        lines += ["", f"FER's class (7 classes) on {fer['frames']} frames of {mouth['video']}: the actor's frames "
                  f"({hist(fer['human'])}) against front renders of `{model.character}` at each method's values on "
                  "the same frames:", "", "| method | agreement | FER's classes on the renders |", "|---|---|---|"]
        for method, r in fer["methods"].items():
            lines.append(f"| {method} | {r['agree']:.2f} | {hist(r['classes'])} |")
        lines += ["", ("FER reads this character: its classes vary over the renders." if fer["reads_character"] else
                       f"FER does not read `{model.character}`: one class takes {max(fer['character_classes'])} of "
                       f"{sum(fer['character_classes'])} renders whatever the pose ({hist(fer['character_classes'])}), "
                       "so the agreement above says nothing about the expression; the issue asks for it where FER "
                       "reads the character.")]
    lines += ["", f"The edge-length and flip reference is {mouth['reference']} (of the poses domain B was made of, "
              "nearest over every vertex) per frame: a triangle flipped is one whose normal points against that "
              "mesh's. The mesh output is decoded with the codec's own round-trip error "
              "removed at that nearest rig mesh (`CycleganModel.vertices`): with the basis generator, whose maps "
              "are blends of the controls' own maps, mesh and shape keys are then the same mesh; the mesh cache "
              "differs where a generator leaves the rig's span (the ResNet generator).", f"<!-- /{tag} -->", ""]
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
        from mimic.addon.progress import stdout_to_stderr
        try:
            with stdout_to_stderr():      # Blender's own lines (file reads, the renders) to stderr
                others = compare(model, [c for c in (mouth, eyes) if c is not None],
                                 Path(getattr(args, "cache", None) or ROOT / ".cache" / "cyclegan"))
        except (ImportError, FileNotFoundError) as exc:
            print(f"note: no side-by-side with arkit / exprgen ({exc})", file=sys.stderr)
    tag = getattr(args, "section", None) or "cyclegan"
    section = report(model, mouth, eyes, ms, others, tag=tag)
    print(section)
    card = Path(model.folder) / "model_card.md"
    if card.is_file():             # the model card carries its own benchmark figures
        text = card.read_text().split("\n## Benchmark (bench-cyclegan)")[0].rstrip("\n")
        body = [ln for ln in section.splitlines() if not ln.startswith("<!--") and not ln.startswith("## ")]
        card.write_text(text + "\n\n## Benchmark (bench-cyclegan)\n" + "\n".join(body).strip("\n") + "\n")
    if args.write:
        write_section(Path(args.write), section, tag=tag)
        print(f"wrote {args.write}", file=sys.stderr)
    return 0
