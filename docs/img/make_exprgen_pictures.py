"""Render docs/img/exprgen_actor_vs_characters.png and docs/img/exprgen_pose_library.png.

    .venv/bin/python docs/img/make_exprgen_pictures.py [--keep DIR]

Needs only ../shared/data/characters (no photo or video: the "actor" is the ICT FaceKit head,
MIT licence, rendered here):

1. A synthetic performance: ict_head.blend's shape keys set directly through six key poses
   (neutral, jaw open, smile, left-eye blink, brows up, frown; each reached in 3 frames and held 3,
   36 frames), rendered with Cycles CPU (256 px, front orthographic camera, three sun lights, all
   removed afterwards; the eyelash material made transparent in memory, see ``render_actor``) to an
   image sequence in a temporary folder.
2. That folder tracked with Mimic's own tracker (``api.track``), then retargeted with the
   ``exprgen`` method onto two **name-blind** characters: koala.blend and
   valid_asian_f1_head.blend with every shape key renamed ``k00``, ``k01``, ... in shuffled order
   (``api.build_method(..., "exprgen", cache_dir=<temp>)``: landmarks, pose library and training
   from scratch; then ``core.solve_track``, the shared filter included).
3. For five frames (one per expression) the actor's frame beside each character at that frame's
   values (``character_analysis.render_poses``), as a grid; and a contact sheet of the koala's pose
   library (neutral + each name-blind control alone at full), each labelled with what the trained
   model says the control does (``build_report["exprgen"]["controls"]``) and, in grey, the key's
   hidden original name (the ground truth the model never saw).

``--keep DIR`` keeps the actor frames and the caches in DIR (default: a temporary folder, removed
at the end); a second run with the same DIR reuses the frames and the trained models.

ExprGen runs with *Keep Held Expression* off (``OPTIONS`` below says why).
"""
import argparse
import contextlib
import math
import shutil
import sys
import tempfile
import time
from pathlib import Path

import bpy
import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
import _package  # noqa: E402

_package.ensure()
from mimic.addon.methods.exprgen import library as lib  # noqa: E402
from mimic.addon.retarget import core  # noqa: E402
from mimic.operators import api  # noqa: E402
from mimic.operators.character_analysis import render_poses  # noqa: E402
from mimic.operators.scene_data import describe  # noqa: E402

CHARACTERS = ROOT.parent / "shared" / "data" / "characters"
OUT_GRID = ROOT / "docs" / "img" / "exprgen_actor_vs_characters.png"
OUT_LIBRARY = ROOT / "docs" / "img" / "exprgen_pose_library.png"
FPS = 24
SIZE = 256            # actor frames (what the tracker sees)
TILE = 192            # tiles in the grid
THUMB = 160           # pose-library thumbnails
BG = (38, 38, 38)     # caption bands (BGR)
FONT = cv2.FONT_HERSHEY_SIMPLEX

# ICT FaceKit key names; _L / _R are the character's own left / right
KEY_POSES = (
    ("neutral", {}),
    ("jaw open", {"jawOpen": 0.75}),
    ("smile", {"mouthSmile_L": 0.9, "mouthSmile_R": 0.9, "cheekSquint_L": 0.4, "cheekSquint_R": 0.4,
               "eyeSquint_L": 0.25, "eyeSquint_R": 0.25}),
    ("left-eye blink", {"eyeBlink_L": 1.0}),
    ("brows up", {"browInnerUp_L": 0.9, "browInnerUp_R": 0.9, "browOuterUp_L": 0.9, "browOuterUp_R": 0.9,
                  "eyeWide_L": 0.4, "eyeWide_R": 0.4}),
    ("frown", {"browDown_L": 0.85, "browDown_R": 0.85, "mouthFrown_L": 0.8, "mouthFrown_R": 0.8,
               "mouthPress_L": 0.3, "mouthPress_R": 0.3}),
)
RAMP, HOLD = 3, 3                                    # frames to reach a pose, frames it is held
SHOWN = [k * (RAMP + HOLD) + RAMP for k in range(1, len(KEY_POSES))]   # a held frame of each expression
OPTIONS: dict = {}          # the method's defaults
TARGETS = (("koala", "koala.blend", "koala"), ("VALID head", "valid_asian_f1_head.blend", "valid_asian_f1_head"))


def performance() -> tuple[list[str], np.ndarray]:
    """(ICT key names, (frames, keys) values): each pose eased in over RAMP frames, held HOLD."""
    names = sorted({n for _, pose in KEY_POSES for n in pose})
    poses = np.array([[pose.get(n, 0.0) for n in names] for _, pose in KEY_POSES], np.float32)
    rows = []
    for k in range(len(poses)):
        prev = poses[max(k - 1, 0)]
        for f in range(RAMP + HOLD):
            t = min((f + 1) / RAMP, 1.0)
            s = t * t * (3 - 2 * t)                  # smoothstep
            rows.append(prev + s * (poses[k] - prev))
    return names, np.array(rows, np.float32)


def render_actor(folder: Path, perf: tuple[list[str], np.ndarray] | None = None, size: int = SIZE,
                 samples: int = 16) -> list[np.ndarray]:
    """Render the ICT head through the performance (default ``performance()``) to folder/frame_0000.png
    ...; the frames (BGR)."""
    bpy.ops.wm.open_mainfile(filepath=str(CHARACTERS / "ict_head.blend"))
    scene = bpy.context.scene
    head = bpy.data.objects["ict_head"]
    blocks = head.data.shape_keys.key_blocks
    names, values = perf if perf is not None else performance()
    # ICT's eyelash sheets render as thick dark bands that the estimator reads as half-shut eyes
    # (eyeBlink about 0.2 on the open eyes); made transparent here (in memory, not saved)
    lashes = bpy.data.materials.get("M_EyeLashes")
    for node in (lashes.node_tree.nodes if lashes is not None and lashes.use_nodes else ()):
        if node.type == "BSDF_PRINCIPLED":
            node.inputs["Alpha"].default_value = 0.0
    cam = bpy.data.objects.new("ActorCamera", bpy.data.cameras.new("ActorCamera"))
    cam.data.type, cam.data.ortho_scale = "ORTHO", 0.34
    cam.location, cam.rotation_euler = (0.0, -1.0, 0.02), (math.pi / 2, 0.0, 0.0)
    scene.collection.objects.link(cam)
    scene.camera = cam
    lights = []
    for name, rot, energy in (("Key", (50, 0, -35), 3.5), ("Fill", (70, 0, 50), 1.5), ("Rim", (-60, 0, 180), 2.0)):
        sun = bpy.data.objects.new(name, bpy.data.lights.new(name, "SUN"))
        sun.data.energy = energy
        sun.rotation_euler = tuple(math.radians(a) for a in rot)
        scene.collection.objects.link(sun)
        lights.append(sun)
    r = scene.render
    r.engine, r.resolution_x, r.resolution_y, r.resolution_percentage = "CYCLES", size, size, 100
    r.film_transparent = False
    r.image_settings.file_format, r.image_settings.color_mode = "PNG", "RGB"
    scene.cycles.samples, scene.cycles.device = samples, "CPU"
    try:
        scene.cycles.use_denoising = True
    except AttributeError:
        pass
    frames = []
    try:
        for i, row in enumerate(values):
            for n, v in zip(names, row):
                blocks[n].value = float(v)
            r.filepath = str(folder / f"frame_{i:04d}.png")
            bpy.ops.render.render(write_still=True)
            frames.append(cv2.imread(r.filepath))
    finally:
        for o in [cam, *lights]:
            data = o.data
            bpy.data.objects.remove(o, do_unlink=True)
            (bpy.data.cameras if isinstance(data, bpy.types.Camera) else bpy.data.lights).remove(data)
    return frames


def actor_frames(frames_dir: Path, reuse: bool, log) -> list[np.ndarray]:
    """The actor's frames (BGR): those of an earlier run in ``frames_dir`` when ``reuse`` (``--keep``)
    and complete, else rendered there."""
    n = len(performance()[1])
    done = [frames_dir / f"frame_{i:04d}.png" for i in range(n)]
    if reuse and all(p.exists() for p in done):
        log(f"actor: {n} frames reused from {frames_dir}")
        return [cv2.imread(str(p)) for p in done]
    actor = render_actor(frames_dir)
    log(f"actor: {len(actor)} frames rendered to {frames_dir}")
    return actor


def name_blind(obj, seed: int) -> dict:
    """Rename the shape keys (Basis excepted) k00, k01, ... in shuffled order; {new: old}."""
    keys = obj.data.shape_keys
    blocks = [kb for kb in keys.key_blocks if kb != keys.reference_key]
    order = np.random.default_rng(seed).permutation(len(blocks))
    width = len(str(len(blocks) - 1)) if len(blocks) > 100 else 2
    for kb in blocks:
        kb.name = "__tmp__" + kb.name                # no clash while renaming
    mapping = {}
    for kb, k in zip(blocks, order):
        old = kb.name[len("__tmp__"):]
        kb.name = f"k{k:0{width}d}"
        mapping[kb.name] = old
    return mapping


def retarget(tracks, blend: str, obj_name: str, cache: Path, seed: int, log, sheet: bool) -> dict:
    """Open ``blend``, make ``obj_name`` name-blind, build exprgen for it and solve the track;
    renders of the SHOWN frames (and, for the first target, the pose-library thumbnails)."""
    bpy.ops.wm.open_mainfile(filepath=str(CHARACTERS / blend))
    obj = bpy.data.objects[obj_name]
    mapping = name_blind(obj, seed)
    t0 = time.perf_counter()
    method = api.build_method(obj, describe(obj), "exprgen", OPTIONS, cache_dir=cache)
    built_s = time.perf_counter() - t0
    sol = core.solve_track(method, tracks, tracks.main_track(), core.RetargetOptions(method="exprgen", method_options=OPTIONS))
    keep = [j for j, c in enumerate(sol.controls) if c.kind == "shape_key"]
    controls = [sol.controls[j] for j in keep]
    values = np.asarray(sol.values[:, keep], np.float32)
    neutral = lib.neutral_values(controls)
    values = np.where(np.isfinite(values), values, neutral[None])
    report = method.build_report
    log(f"{obj_name}: landmarks + pose library + training {built_s:.1f} s; "
        f"train metrics {{{', '.join(f'{k}: {v}' for k, v in report['exprgen'].items() if k not in ('controls', 'model'))}}}; "
        f"unreliable landmarks {report.get('landmarks_unreliable')}")
    for j, c in enumerate(controls):
        col = values[SHOWN, j]
        if np.abs(col).max() > 0.05:
            log(f"  {c.name} ({mapping[c.name]}): {' '.join(f'{v:.2f}' for v in col)}")
    t0 = time.perf_counter()
    shown = render_poses(obj, controls, values, SHOWN, size=TILE, samples=12)
    out = {"controls": controls, "values": values, "shown": shown, "mapping": mapping, "report": report,
           "build_s": built_s}
    if not sheet:
        log(f"  rendered in {time.perf_counter() - t0:.1f} s")
        return out
    library = method.library
    singles = lib.single_control_rows(library.values)
    lib_neutral = library.values[0]
    picks, labels = [0], [("neutral", "", "")]
    summary = report["exprgen"]["controls"]
    lib_controls = [method.character.find(k) for k in library.keys]
    for i in sorted(singles, key=lambda i: lib_controls[i].name):
        rows = singles[i]
        best = max(rows, key=lambda p: abs(library.values[p, i] - lib_neutral[i]))
        picks.append(best)
        c = lib_controls[i]
        labels.append((f"{c.name} = {library.values[best, i]:.2f}", summary.get(c.key, ""), mapping.get(c.name, "")))
    out["library"] = (render_poses(obj, lib_controls, library.values, picks[:12], size=THUMB, samples=12),
                      labels[:12])
    log(f"  rendered in {time.perf_counter() - t0:.1f} s")
    return out


def caption(width: int, lines, height: int | None = None, scale: float = 0.42) -> np.ndarray:
    """A dark band with ``lines`` of (text, BGR colour) written on it."""
    h = height or 8 + 16 * len(lines)
    band = np.empty((h, width, 3), np.uint8)
    band[:] = BG
    for k, (text, colour) in enumerate(lines):
        cv2.putText(band, text, (6, 15 + 16 * k), FONT, scale, colour, 1, cv2.LINE_AA)
    return band


def wrap(text: str, width_px: int, scale: float) -> list[str]:
    out, line = [], ""
    for part in text.replace(", ", ",\n").split("\n"):
        cand = (line + " " + part).strip()
        if line and cv2.getTextSize(cand, FONT, scale, 1)[0][0] > width_px - 10:
            out.append(line)
            line = part
        else:
            line = cand
    return out + ([line] if line else [])


def grid(actor: list[np.ndarray], results: list[dict]) -> np.ndarray:
    header = [caption(TILE, [(t, (235, 235, 235))], 24, 0.5) for t in ["actor (ICT head)", *[n for n, _, _ in TARGETS]]]
    rows = [np.concatenate(header, axis=1)]
    for k, f in enumerate(SHOWN):
        a = cv2.resize(actor[f], (TILE, TILE), interpolation=cv2.INTER_AREA)
        tiles = [a] + [r["shown"][k][:, :, ::-1] for r in results]
        row = np.concatenate(tiles, axis=1).copy()
        label = f"frame {f}: {KEY_POSES[k + 1][0]}"
        cv2.rectangle(row, (0, 0), (cv2.getTextSize(label, FONT, 0.42, 1)[0][0] + 10, 20), BG, -1)
        cv2.putText(row, label, (5, 14), FONT, 0.42, (235, 235, 235), 1, cv2.LINE_AA)
        rows.append(row)
    sep = np.full((2, rows[0].shape[1], 3), 20, np.uint8)
    out = []
    for r in rows:
        out += [r, sep]
    return np.concatenate(out[:-1], axis=0)


def contact_sheet(thumbs: np.ndarray, labels, cols: int = 4) -> np.ndarray:
    scale = 0.36
    tiles = []
    for img, (title, what, truth) in zip(thumbs, labels):
        lines = [(title, (235, 235, 235))]
        lines += [(t, (140, 220, 255)) for t in wrap(what, THUMB, scale)]
        if truth:
            lines.append((f"(was {truth})", (150, 150, 150)))
        tiles.append((img[:, :, ::-1], lines))
    band_h = 8 + 16 * max(len(lines) for _, lines in tiles)
    cells = [np.concatenate([img, caption(THUMB, lines, band_h, scale)], axis=0) for img, lines in tiles]
    while len(cells) % cols:
        cells.append(np.full_like(cells[0], 20))
    gap = np.full((cells[0].shape[0], 2, 3), 20, np.uint8)
    rows = []
    for i in range(0, len(cells), cols):
        row = []
        for c in cells[i:i + cols]:
            row += [c, gap]
        rows.append(np.concatenate(row[:-1], axis=1))
        rows.append(np.full((2, rows[-1].shape[1], 3), 20, np.uint8))
    return np.concatenate(rows[:-1], axis=0)


def write_png(path: Path, image: np.ndarray) -> None:
    """Maximum PNG compression on 6 bits per channel (render noise in the low bits costs the most)."""
    cv2.imwrite(str(path), (image // 4) * 4 + 2, [cv2.IMWRITE_PNG_COMPRESSION, 9])


@contextlib.contextmanager
def picture_run(keep: Path | None, prefix: str):
    """(work folder, its ``actor`` frames folder, a timed ``log``) for a picture script's run: ``keep``
    (``--keep``) or a temporary folder, removed at the end unless kept."""
    t_start = time.perf_counter()

    def log(msg):
        print(f"[{time.perf_counter() - t_start:6.1f} s] {msg}", flush=True)

    work = keep or Path(tempfile.mkdtemp(prefix=prefix))
    frames_dir = work / "actor"
    frames_dir.mkdir(parents=True, exist_ok=True)
    try:
        yield work, frames_dir, log
    finally:
        if keep is None:
            shutil.rmtree(work, ignore_errors=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--keep", type=Path, help="keep the frames, tracks and caches in this folder")
    args = ap.parse_args()
    with picture_run(args.keep, "mimic-exprgen-pictures-") as (work, frames_dir, log):
        actor = actor_frames(frames_dir, args.keep is not None, log)
        tracks = api.track(frames_dir, fps=FPS)
        track = tracks.main_track()
        log(f"tracked: {len(tracks.tracks)} track(s), main track {len(track.frames)}/{tracks.frame_count} frames")
        results = [retarget(tracks, blend, name, work / "cache", seed, log, sheet=seed == 0)
                   for seed, (_, blend, name) in enumerate(TARGETS)]
        OUT_GRID.parent.mkdir(parents=True, exist_ok=True)
        thumbs, labels = results[0]["library"]
        write_png(OUT_GRID, grid(actor, results))
        write_png(OUT_LIBRARY, contact_sheet(thumbs, labels))
        for p in (OUT_GRID, OUT_LIBRARY):
            log(f"wrote {p.relative_to(ROOT)} ({p.stat().st_size // 1024} KB)")


if __name__ == "__main__":
    main()
