"""Mimic's command line: ``python cli.py COMMAND ...`` or ``blender -b --python cli.py -- COMMAND ...``.

Commands:
  track     VIDEO_OR_IMAGE_DIR --out TRACKS.json [--csv OUT.csv] [--face ID] [--people-sheet OUT.png] [--estimator NAME] [--fps N]
  people    TRACKS.json [--merge P1 P3 | --split P2 --tracks 4,7 | --compute] [--sheet OUT.png]  list / edit the people
  retarget  --blend IN.blend (--video V | --tracks T) --target OBJ ... --out OUT.blend [--report R.json]
  character prepare|train|landmarks --blend B --target OBJ ...  per-character set-up of --method exprgen
  character posmap --blend B --target OBJ [--size 128] --out MAP.npz  the UV position map (issue 10) and its round trip
  character train-cyclegan --blend B --target OBJ --video V [--video V2] --out MODEL_DIR [--minutes N]  --method cyclegan's model
  bench   per-stage timings and end-to-end frames/s on the shared clips (writes docs/benchmarks.md)
  bench-accuracy  estimator accuracy (mimic vs mediapipe) on the val renders and real clips (docs/benchmarks.md)
  bench-batch  [--minutes 30] [--shots 50]  long / 4K clips and a batch: memory, fps, 1 vs 2 jobs (docs/benchmarks.md)
  bench-visibility  [--tracks T.json]  hidden eye / mouth side on the hamilton clip: before / after (docs/benchmarks.md)
  bench-posmap  [--size 128]  position-map round trip on every shared character (issue 10; docs/benchmarks.md)
  bench-cyclegan  --model DIR  a cyclegan model vs issue 10's gates: mouth r on obama, eyes, projection, ms/frame (docs/benchmarks.md)
  bench-faces  [--no-cost]  many faces on the hamilton clip: tracks, people, audience shot, cost per extra face (docs/benchmarks.md)
  build   [--out dist/] [--no-split]  the installable extension zips, one per platform (after setup.sh)
  fuzz    [--out DIR] [--jobs N] [--report F.json]  the bad-input corpus: every case must exit 0 or 2 (addon/dev/fuzz.py)
  batch   SHOTLIST [--jobs N] [--resume] [--report R.json] [--dry-run]  every row of a shot list (docs/batch.md)
  farm    openjd|flamenco SHOTLIST --out JOB  the shot list as a render-farm job (docs/farm.md)

Exit codes: 0 success (a clip with no face is a success with a warning), 2 bad input or
unwritable output (the last stderr line names the problem), 1 a bug. Progress goes to stderr.
"""
from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _package():
    """The Mimic package, however this file was started (script, Blender --python, or package import)."""
    if __package__:
        import importlib
        return importlib.import_module(__package__)
    sys.path.insert(0, str(HERE))
    import _package
    return _package.ensure()


def _argv(argv: list[str] | None) -> list[str]:
    if argv is not None:
        return argv
    args = sys.argv[1:]
    if "--" in sys.argv:  # under Blender: blender -b --python cli.py -- track ...
        args = sys.argv[sys.argv.index("--") + 1:]
    return args


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # usage errors: exit 2 with the problem as the last line
        self.print_usage(sys.stderr)
        print(f"error: {message}", file=sys.stderr)
        raise SystemExit(2)


def add_method_options(parser: argparse.ArgumentParser, core) -> None:
    """One flag per option the retargeting methods declare (``Method.options``), in a group per method."""
    seen: dict[str, object] = {}
    for name in core.methods():
        cls = core.method_class(name)
        group = None
        for opt in cls.options:
            if opt.name in seen:
                continue
            seen[opt.name] = opt
            group = group or parser.add_argument_group(f"options of --method {name}")
            kw = {"choices": [c[0] for c in opt.choices]} if opt.kind == "enum" else {}
            metavar = None if opt.kind in ("enum", "bool") else opt.kind.upper()
            default = f" (default: {opt.default})" if opt.default not in ("", None) else ""
            group.add_argument(opt.flag, dest=f"method_{opt.name}", default=None, metavar=metavar,
                               help=f"{opt.help}{default}", **kw)


def method_options(args, core) -> dict:
    """The chosen method's options given on the command line; a flag of another method is refused."""
    cls = core.method_class(args.method)
    own = {o.name for o in cls.options}
    given = {k[len("method_"):]: v for k, v in vars(args).items() if k.startswith("method_") and v is not None}
    foreign = sorted(set(given) - own)
    if foreign:
        owners = {o.name: m for m, o in core.all_options()}
        raise core.InputError(", ".join(f"--{f.replace('_', '-')} is an option of --method {owners.get(f, '?')}"
                                        for f in foreign) + f", not of --method {args.method}")
    return cls.settings(given)


MEDIA_DIR = HERE.parent / "shared" / "data" / "media"
CHARACTERS_DIR = HERE.parent / "shared" / "data" / "characters"
BENCHMARKS_MD = HERE / "docs" / "benchmarks.md"


def _bench(sub, name: str, help: str, description: str, *, media: str = "", characters: str = ""):
    """A benchmark command's parser with ``--write`` (docs/benchmarks.md) and, when their help is given,
    ``--media`` / ``--characters`` defaulting to the shared data's folders."""
    p = sub.add_parser(name, help=help, description=description)
    if media:
        p.add_argument("--media", default=str(MEDIA_DIR), help=media)
    if characters:
        p.add_argument("--characters", default=str(CHARACTERS_DIR), help=characters)
    p.add_argument("--write", default=str(BENCHMARKS_MD), help="markdown file to update")
    return p


BONE_RANGE_HELP = ('a pose-bone channel the learned method may drive, with its range (a rig may have no limits set): '
                   'ARMATURE:pose.bones["BONE"].CHANNEL[i]=MIN:MAX, e.g. Rig:pose.bones["jaw"].rotation_euler[0]=-0.4:0.1 '
                   "(radians; locations in the bone's own axes). Repeatable; each applies to the target meshes its "
                   'armature deforms and replaces the ranges stored on them (docs/exprgen.md, "Bone rigs")')


def add_character_parser(sub, core) -> None:
    """``character prepare | train | landmarks | posmap``: a learned method's per-character set-up, headless."""
    c = sub.add_parser("character", help="prepare a character for --method exprgen: landmarks, pose library, model",
                       description="Per-character set-up of the learned retargeting methods (exprgen, cmlp): find "
                                   "its landmark vertices, build its pose library, train its ExprGen model. Results "
                                   "are cached (--cache), so 'retarget' and the sidebar reuse them.")
    csub = c.add_subparsers(dest="character_command", required=True, parser_class=_Parser, metavar="STEP")

    def common(p, cache=True, bones=True):
        p.add_argument("--blend", required=True, help="input .blend file holding the character")
        p.add_argument("--target", required=True, metavar="OBJECT", help="the character's mesh (with shape keys)")
        if cache:
            p.add_argument("--landmarks", action="append", default=[], metavar="OBJECT=FILE.json",
                           help="landmark vertices for OBJECT (docs/character-landmarks.md; default: those stored "
                                "on the object by the sidebar, else found on a neutral front render)")
            p.add_argument("--cache", default=None, metavar="DIR",
                           help="folder for pose libraries and trained models (default: Blender's user cache folder)")
            if bones:
                p.add_argument("--bone-range", action="append", default=[], metavar="SPEC", help=BONE_RANGE_HELP)
            p.add_argument("--samples", type=int, default=None, metavar="N",
                           help="random control mixtures in the pose library, besides each control alone "
                                "(default: the exprgen option's, " + str(core.method_class("exprgen").settings({})
                                                                         ["samples"]) + ")")
            p.add_argument("--renders", type=int, default=0, metavar="N",
                           help="thumbnails to render into the library: the neutral pose, then each control at "
                                "full (default 0; the sidebar's preview grid shows them)")
        p.add_argument("--quiet", action="store_true", help="no progress lines")

    p = csub.add_parser("prepare", help="build (or load from the cache) the character's pose library",
                        description="Build the pose library of --target (what each shape key / property does to the "
                                    "face), or load it from the cache; print the landmark confidences, the library "
                                    "path and the time taken. Progress goes to stderr.")
    common(p)
    t = csub.add_parser("train", help="prepare, then train (or load) the character's ExprGen model",
                        description="Build or load the pose library, then train the ExprGen model of --target (or "
                                    "load it from the cache; --retrain trains again) and print its training metrics "
                                    "and what each control was learned to follow.")
    common(t)
    for opt in core.method_class("exprgen").options:
        if opt.name == "samples":
            continue
        if opt.kind == "bool":
            flag = opt.flag if not opt.default else "--no-" + opt.flag[2:]
            t.add_argument(flag, dest=f"exprgen_{opt.name}", action="store_const", const=not opt.default,
                           default=None, help=("turn off (on by default): " if opt.default else "") + opt.help)
        else:
            t.add_argument(opt.flag, dest=f"exprgen_{opt.name}", default=None, metavar=opt.kind.upper(),
                           help=f"{opt.help} (default: {opt.default})")
    lm = csub.add_parser("landmarks", help="find the landmark vertices on a front render and write a landmark file",
                         description="Render --target's neutral face from the front, find the 20 named landmarks on "
                                     "it and write them as a landmark file to edit (docs/character-landmarks.md); "
                                     "pass it back with --landmarks OBJECT=FILE.json.")
    common(lm, cache=False)
    lm.add_argument("--out", required=True, metavar="FILE.json", help="landmark file to write")
    pm = csub.add_parser("posmap", help="write the character's UV position map (--method cyclegan) and its round-trip error",
                         description="Lay out --target's mesh as a UV position map (RGB = the surface's xyz relative to "
                                     "the neutral, in a frame scaled by the bounding-box diagonal; docs/position-maps.md), "
                                     "write the map of the mesh as it stands to --out (.npz, with what decodes it) and "
                                     "print the round-trip error (mesh -> map -> mesh) over that shape and each shape "
                                     "key at full strength as the last line.")
    common(pm, cache=False)
    pm.add_argument("--size", type=int, default=128, metavar="PX", help="map size in pixels, 64-256 (default 128)")
    pm.add_argument("--values", choices=["displacement", "position"], default="displacement",
                    help="what a texel holds: the displacement from the neutral (default) or the position")
    pm.add_argument("--out", required=True, metavar="MAP.npz", help="position-map file to write")
    tc = csub.add_parser("train-cyclegan", help="train a --method cyclegan model (face crop -> position map)",
                         description="Sample --target's poses as position maps (domain B), cut aligned face crops of "
                                     "the actor from each --video (domain A) and train the CycleGAN (torch CPU, a "
                                     "subprocess) for --minutes of wall clock; export the best generator to ONNX with "
                                     "a model card into --out (resumable: checkpoint.pt there). Progress on stderr.")
    common(tc, bones=False)         # its output is a mesh cache or shape keys
    tc.add_argument("--video", action="append", required=True, metavar="V", help="a clip of the actor (repeatable)")
    tc.add_argument("--out", required=True, metavar="MODEL_DIR", help="model folder (give it to retarget --model)")
    tc.add_argument("--minutes", type=float, default=30.0, help="wall-clock training budget (default 30)")
    tc.add_argument("--size", type=int, default=128, metavar="PX", help="map and crop size, 64-128 (default 128)")
    tc.add_argument("--restart", action="store_true", help="start afresh instead of resuming checkpoint.pt")
    tc.add_argument("--steps", type=int, default=0, help=argparse.SUPPRESS)     # tests: stop after N steps


def build_parser() -> argparse.ArgumentParser:
    _package()
    from mimic.addon.retarget import core
    p = _Parser(prog="cli.py", description="Mimic: facial performance capture for Blender.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    t = sub.add_parser("track", help="track faces in a video, an image-sequence folder or an image",
                       description="Track every face; write TRACKS.json (and optionally a Live Link Face CSV).")
    t.add_argument("input", help="video file, folder of images (sorted by name) or a single image")
    t.add_argument("--out", required=True, help="TRACKS.json to write (landmarks go to a .landmarks.npz beside it)")
    t.add_argument("--csv", help="also write the main person (or --face ID) as a Live Link Face CSV")
    t.add_argument("--face", help="person id (P1, ...) or track id for --csv (default: the main person, the one "
                                  "with the most frames)")
    t.add_argument("--people-sheet", metavar="OUT.png",
                   help="also write a contact sheet: one thumbnail per person with its id, frames and shots")
    t.add_argument("--no-people", action="store_true",
                   help="do not group the tracks into people (no identity embeddings; no people table)")
    t.add_argument("--estimator", default=None, help="coefficient estimator (default: mediapipe)")
    t.add_argument("--fps", type=float, default=None,
                   help="frame rate of an image sequence (default 30); a video keeps its own unless --force-fps")
    t.add_argument("--force-fps", action="store_true",
                   help="let --fps retime a video (its frames are then stamped at --fps, not at its own rate)")
    t.add_argument("--quiet", action="store_true", help="no progress lines")

    pp = sub.add_parser("people", help="list, merge or split the people of a tracks file; write their contact sheet",
                        description="List the people (tracks grouped by identity) of TRACKS.json, or edit them: "
                                    "--merge makes several people one, --split takes tracks out of a person into a new "
                                    "one, --compute groups the tracks again from the video (a version-1 file gets its "
                                    "people table). Edits are written back to TRACKS.json (or --out).")
    pp.add_argument("tracks", help="TRACKS.json from 'track'")
    edit = pp.add_mutually_exclusive_group()
    edit.add_argument("--merge", nargs="+", metavar="PERSON", help="make these people one (the first id stays)")
    edit.add_argument("--split", metavar="PERSON", help="take --tracks out of this person into a new person")
    edit.add_argument("--compute", action="store_true",
                      help="group the tracks into people again from the video (replaces the table and its edits)")
    pp.add_argument("--tracks", dest="split_tracks", metavar="ID,ID", help="with --split: the track ids to split off")
    pp.add_argument("--video", help="with --compute or --sheet: the clip, when it is no longer at the tracks file's "
                                    "source path")
    pp.add_argument("--sheet", metavar="OUT.png", help="write the people's contact sheet")
    pp.add_argument("--out", help="write the edited tracks file here (default: TRACKS.json itself)")

    r = sub.add_parser("retarget", help="bake tracked faces onto characters in a .blend file",
                       description="Track a video (or read tracks / a Live Link Face CSV) and bake the face "
                                   "onto target objects' shape keys, rig controls and head bone; write OUT.blend.")
    r.add_argument("--blend", required=True, help="input .blend file holding the target objects")
    src = r.add_mutually_exclusive_group(required=True)
    src.add_argument("--video", help="video file, image-sequence folder or image to track")
    src.add_argument("--tracks", help="TRACKS.json from 'track', or a Live Link Face CSV")
    r.add_argument("--target", action="append", default=[], metavar="OBJECT",
                   help="object to animate (repeatable); without --face each is driven by the main person (the one "
                        "with the most frames: all their tracks over the clip)")
    r.add_argument("--face", action="append", default=[], metavar="FACE=OBJECT",
                   help="drive OBJECT from person FACE (P1, P2, ...: all that person's tracks) or from one track "
                        "(a track id); repeatable: several faces to several characters")
    r.add_argument("--estimator", default=None, help="coefficient estimator for --video (default: mediapipe)")
    r.add_argument("--method", default="arkit", help="retargeting method (default: arkit; available: "
                   + ", ".join(core.methods()) + ")")
    r.add_argument("--mapping", help="mapping preset JSON (default: auto-match channel names)")
    r.add_argument("--secondary", action="append", default=[], metavar="OBJECT",
                   help="secondary character driven through C-MLP from the primary --target (needs --method exprgen)")
    r.add_argument("--landmarks", action="append", default=[], metavar="OBJECT=FILE.json",
                   help="character landmark vertices for OBJECT (docs/character-landmarks.md; default: found "
                        "automatically on a neutral render)")
    r.add_argument("--cache", default=None, metavar="DIR",
                   help="folder for pose libraries and trained models (default: Blender's user cache folder)")
    r.add_argument("--bone-range", action="append", default=[], metavar="SPEC", help=BONE_RANGE_HELP)
    add_method_options(r, core)
    r.add_argument("--filter", default="oneeuro", choices=["oneeuro", "kalman", "none"], help="temporal filter (default: oneeuro)")
    r.add_argument("--filter-strength", default=None, metavar="S|REGION=S,...",
                   help="filter strength: a number (default 1.0; > 1 smooths more, 0 not at all) or per region, "
                        "e.g. mouth=0.5,brows=2 (regions: mouth, brows, eyes, blink, head)")
    r.add_argument("--visibility", action=argparse.BooleanOptionalAction, default=True,
                   help="an eye / mouth side the camera cannot see (head turned away) takes the visible side's "
                        "values instead of the estimator's guess (default: on; report 'visibility')")
    r.add_argument("--timecode-start", default=None, metavar="HH:MM:SS:FF",
                   help="timecode of the scene's start frame: a Live Link CSV's keys go where their timecodes "
                        "say relative to it (default: the clip starts at the scene start)")
    r.add_argument("--head-bone", default=None, help="armature bone head rotation drives (default: auto-find 'Head')")
    r.add_argument("--head-object", default=None,
                   help="object whose rotation head pose drives, e.g. the head mesh itself (default: none)")
    r.add_argument("--frame-offset", type=float, default=0.0, help="scene frames added to every key (default: 0)")
    r.add_argument("--frame-start", type=int, default=None, metavar="N",
                   help="first clip frame to bake (0-based; it lands on the scene start + --frame-offset; default 0)")
    r.add_argument("--frame-end", type=int, default=None, metavar="N",
                   help="last clip frame to bake (0-based, included; default: the clip's last)")
    r.add_argument("--audio", action=argparse.BooleanOptionalAction, default=None,
                   help="put the video's sound into the scene as a sound strip starting with the keys (default: "
                        "on when the source is a video file with an audio stream)")
    r.add_argument("--reduce", type=float, default=None, metavar="TOLERANCE",
                   help="keep only the keys needed to stay within TOLERANCE (default: one key per frame)")
    r.add_argument("--fps", type=float, default=None, help="frame rate of an image sequence or CSV (default 30 / inferred); "
                                                          "a video keeps its own unless --force-fps")
    r.add_argument("--force-fps", action="store_true", help="let --fps retime a --video")
    r.add_argument("--take", default=None, metavar="NAME",
                   help="name of the take this bake makes: an NLA track per animated datablock, the newest solo "
                        "and active (default: the clip and the date and time)")
    r.add_argument("--replace-take", action="store_true",
                   help="overwrite the take of that name (without --take: the current take) instead of adding one")
    r.add_argument("--out", required=True, help="output .blend (written only on success)")
    r.add_argument("--report", help="REPORT.json: per target the channels and frames keyed, unmatched channels, "
                                    "frames with no face")

    b = _bench(sub, "bench", "speed benchmark: per-stage ms/frame and end-to-end frames/s",
               "Measure pipeline speed on the shared clips and write docs/benchmarks.md.",
               media="folder with obama.mp4 (default ../shared/data/media)")
    b.add_argument("--frames", type=int, default=600, help="length of the looped benchmark clip (default 600)")

    a = _bench(sub, "bench-accuracy", "coefficient accuracy: mimic vs mediapipe (val renders, real clips)",
               "Score the estimators on the held-out ICT val renders and the shared clips; write docs/benchmarks.md "
               "(training/bench_accuracy.py).", media="folder with the clips")
    a.add_argument("--val", default=str(HERE / ".cache" / "ict_renders" / "val.npz"), help="collected val renders")

    e = _bench(sub, "bench-exprgen", "ExprGen / C-MLP on name-blind characters vs arkit (docs/benchmarks.md)",
               "Drive name-blind copies of the shared characters from the shared clips with exprgen and compare with "
               "arkit on the original names (training/bench_exprgen.py).", media="folder with the clips",
               characters="folder with the character .blend files")
    e.add_argument("--cache", default=str(HERE / ".cache" / "bench" / "exprgen_cache"),
                   help="fresh cache folder for the pose libraries and models (emptied per character)")
    e.add_argument("--samples", type=int, default=None, help="library mixtures (default: the method's)")

    bb = _bench(sub, "bench-batch", "long (30 min 1080p) and 4K clips, and a 50-shot batch: memory and throughput, "
                                    "1 vs 2 jobs (docs/benchmarks.md)",
                "Track a looped N-minute 1080p clip, a 1-minute one and a 4K one, and run a shot list with --jobs 1 "
                "and 2, sampling memory from /proc; write the long and batch sections of docs/benchmarks.md "
                "(addon/dev/bench_batch.py). Takes long at full size.", media="folder with obama.mp4",
                characters="folder with the character .blend files")
    bb.add_argument("--minutes", type=float, default=30, help="length of the long 1080p clip (default 30)")
    bb.add_argument("--shots", type=int, default=50, help="rows of the batch's shot list (default 50)")
    bb.add_argument("--shot-seconds", type=float, default=10, help="length of each batch clip (default 10 s)")
    bb.add_argument("--uhd-seconds", type=float, default=20, help="length of the 4K clip (default 20 s)")
    bb.add_argument("--parts", nargs="+", choices=("long", "4k", "batch"), default=["long", "4k", "batch"],
                    help="what to measure (default all; long and 4k also track the 1-minute clip)")
    bb.add_argument("--work", default=str(HERE / ".cache" / "bench" / "long"), help="where the clips and runs go")
    bb.add_argument("--keep", action="store_true", help="keep the long clip and its tracks afterwards")
    bb.add_argument("--interval", type=float, default=0.25, help="memory sampling period in seconds (default 0.25)")
    bb.add_argument("--json", default=None, help="raw figures (default WORK/bench_batch.json)")
    bb.add_argument("--from-json", default=None, metavar="RAW.json",
                    help="measure nothing: rewrite the sections from an earlier run's raw figures")

    v = _bench(sub, "bench-visibility", "hidden eye / mouth side on the hamilton clip: blink asymmetry before / "
                                        "after, frames inferred (docs/benchmarks.md)",
               "Track short_hamilton_clip.mp4 (or read --tracks) and measure, per shot and track, the visibility rule "
               "(addon/tracking/visibility.py); write docs/benchmarks.md.", media="folder with the clip")
    v.add_argument("--tracks", default=None, help="TRACKS.json of the clip from 'track' (skips tracking)")

    fb = _bench(sub, "bench-faces", "many faces on the hamilton clip: tracks, people, the audience shot, cost per "
                                    "extra face vs one face and vs MediaPipe (docs/benchmarks.md)",
                "Track short_hamilton_clip.mp4 and measure issue 11's gates: fragments, the performer as one person, "
                "people on the audience shot, the hidden eye, identity, and the cost of each extra face beside a "
                "one-face run and MediaPipe's Face Landmarker (addon/dev/bench_faces.py); write docs/benchmarks.md.",
                media="folder with the clips and stills")
    fb.add_argument("--no-cost", action="store_true", help="skip the cost runs (tracks and people only)")

    cgb = _bench(sub, "bench-cyclegan", "a trained cyclegan model against issue 10's gates (docs/benchmarks.md)",
                 "Mouth opening on the output mesh vs the human's inner-lip gap, each eyelid vs the human's, shape-key "
                 "projection vs mesh output, mesh validity and inference ms per frame on one core "
                 "(training/cyclegan/bench.py); writes docs/benchmarks.md.")
    cgb.add_argument("--model", required=True, metavar="DIR", help="model folder (cli.py character train-cyclegan)")
    cgb.add_argument("--video", default=str(MEDIA_DIR / "obama.mp4"),
                     help="clip for the mouth (default the shared obama.mp4)")
    cgb.add_argument("--eyes-video", default=str(MEDIA_DIR / "short_hamilton_clip.mp4"),
                     help="clip for the eyes (default the shared hamilton clip; '' for none)")
    cgb.add_argument("--no-compare", action="store_true", help="skip the side-by-side with arkit and exprgen (bpy)")
    cgb.add_argument("--cache", default=None, metavar="DIR", help="cache folder for exprgen's pose library and model "
                     "in the side-by-side (default .cache/cyclegan)")
    cgb.add_argument("--section", default="cyclegan", metavar="NAME", help="the section of --write to (re)write "
                     "(default cyclegan; e.g. cyclegan-valid for a second character's model)")
    pmb = _bench(sub, "bench-posmap", "position-map round trip on every shared character (issue 10; "
                                      "docs/benchmarks.md)",
                 "Every shared character's mesh -> UV position map -> mesh: the round-trip error over the neutral and "
                 "each shape key at full strength, layout and timings (addon/dev/bench_posmap.py); writes "
                 "docs/benchmarks.md.", characters="folder with the character .blend files and characters.json")
    pmb.add_argument("--size", type=int, default=128, help="map size in pixels (default 128, the gate's)")
    pmb.add_argument("--picture", default="koala", metavar="CHARACTER",
                     help="render this character's maps to --picture-out (default koala; '' for none)")
    pmb.add_argument("--picture-out", default=str(HERE / "docs" / "img" / "posmap_koala.png"), metavar="PNG")

    add_character_parser(sub, core)

    fz = sub.add_parser("fuzz", help="run the bad-input corpus (every entry point; exit 0 or 2, inputs unchanged)",
                        description="Build the bad-input corpus (broken videos, image folders, tracks files, CSVs, "
                                    "presets, .blend files, shot lists) and run every case; exit 1 when any case "
                                    "ends with a traceback, exit 1, an unnamed problem or a changed input (addon/dev/fuzz.py).")
    fz.add_argument("--out", default=None, metavar="DIR", help="keep the corpus in DIR (default: a temporary folder)")
    fz.add_argument("--jobs", type=int, default=1, metavar="N", help="worker processes (default 1)")
    fz.add_argument("--report", default=None, metavar="F.json",
                    help="write the figures and per-case results; also updates the fuzz section of --write")
    fz.add_argument("--write", default=str(HERE / "docs" / "benchmarks.md"), help="markdown file for the figures "
                    "(with --report, on a full run)")
    fz.add_argument("--only", nargs="+", default=None, metavar="TEXT", help="run only cases whose id contains TEXT")
    fz.add_argument("--subprocess", action="store_true", help="run every case as a real 'python cli.py' process")
    fz.add_argument("--quiet", action="store_true", help="no per-case lines")

    bt = sub.add_parser("batch", help="retarget every row of a shot list (CSV / JSON) in parallel workers",
                        description="Track each distinct clip of SHOTLIST once, then run one retarget worker per "
                                    "row, --jobs at a time; resumable, locked, reported (docs/batch.md). Exit 0 when "
                                    "every row succeeded, 2 when any failed (the summary is the last stderr line).")
    bt.add_argument("shotlist", help="shots.csv or shots.json (schema: docs/batch.md)")
    bt.add_argument("--jobs", type=int, default=None, metavar="N", help="worker processes at a time (default: the cores)")
    bt.add_argument("--resume", action="store_true",
                    help="skip rows whose output is complete and was made from the same row and inputs")
    bt.add_argument("--report", default=None, metavar="BATCH.json", help="write the batch report")
    bt.add_argument("--dry-run", action="store_true", help="print the commands it would run (JSON lines), run nothing")
    bt.add_argument("--only", nargs="+", default=None, metavar="ROW", help="run only these rows (0-based; ranges 3-7)")
    bt.add_argument("--cache", default=None, metavar="DIR",
                    help="tracks cache folder (default: Blender's user cache folder, tracks/batch)")
    bt.add_argument("--launcher", default="python", choices=["python", "blender"],
                    help="how workers start Mimic: this Python with the bpy module (default), or blender -b")
    bt.add_argument("--blender", default="blender", metavar="PATH", help="the Blender binary for --launcher blender")
    bt.add_argument("--timeout", type=float, default=None, metavar="SECONDS",
                    help="stop a worker that runs longer than this (its row fails)")
    bt.add_argument("--logs", default=None, metavar="DIR", help="keep each worker's log in DIR (default: not kept)")

    from mimic.addon.batch import farm
    farm.add_parser(sub, _Parser)

    x = sub.add_parser("build", help="build the installable extension zips (dist/mimic-<version>-<platform>.zip)",
                       description="Validate blender_manifest.toml and build one extension zip per platform with "
                                   "Blender's own extension tool (needs the models and wheels setup.sh fetches).")
    x.add_argument("--out", default=str(HERE / "dist"), help="output folder (default dist/)")
    x.add_argument("--source-dir", default=str(HERE), help="extension source folder (default: this repository)")
    x.add_argument("--no-split", action="store_true",
                   help="one mimic-<version>.zip with every platform's wheels instead of one zip per platform")
    return p


def _check_writable(target: Path) -> None:
    """Fail early (before minutes of tracking) when an output file cannot be created."""
    import os
    from mimic.addon.errors import OutputError

    try:
        if target.is_dir():
            raise OutputError(f"cannot write {target}: it is a folder; give a file name")
        target.parent.mkdir(parents=True, exist_ok=True)
        if not os.access(target.parent, os.W_OK) or (target.exists() and not os.access(target, os.W_OK)):
            raise OutputError(f"cannot write {target}: permission denied")
        # os.access says yes to root everywhere (/proc, read-only mounts): create the file for real
        if target.exists():
            open(target, "ab").close()              # appending nothing: the file is left as it was
        else:                                       # never the target itself: a kill would leave it empty
            from mimic.addon.io import atomic
            atomic.probe(target)
    except OSError as exc:
        raise OutputError(f"cannot write {target}: {exc.strerror or exc}") from None
    except ValueError as exc:                       # e.g. a NUL byte in the name
        raise OutputError(f"cannot write {target}: invalid file name ({exc})") from None


def _not_an_input(outputs: dict, inputs: dict) -> None:
    """Refuse an output path that is one of the inputs (it would be overwritten) or another output.
    ``outputs``: flag -> path or None; ``inputs``: what -> path or None."""
    import os
    from mimic.addon.errors import InputError

    def same(a, b) -> bool:
        try:
            if Path(a).exists() and Path(b).exists():
                return os.path.samefile(a, b)
            return Path(a).resolve() == Path(b).resolve()
        except (OSError, ValueError):
            return False

    seen: dict[str, str] = {}
    for flag, out in outputs.items():
        if not out:
            continue
        for what, given in inputs.items():
            if given and same(out, given):
                raise InputError(f"{flag} {out} is the input {what}: it would be overwritten; write to another file")
        for other, path in seen.items():
            if same(out, path):
                raise InputError(f"{flag} and {other} are the same file {out}: give each its own")
        seen[flag] = out


def _check_writable_dir(folder: Path) -> None:
    """Fail early when an output folder cannot be created or written into."""
    import tempfile
    from mimic.addon.errors import OutputError

    try:
        if folder.exists() and not folder.is_dir():
            raise OutputError(f"cannot write into {folder}: it is a file, not a folder")
        folder.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=folder).close()
    except OSError as exc:
        raise OutputError(f"cannot write into {folder}: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise OutputError(f"cannot write into {folder}: invalid folder name ({exc})") from None


class _writing:
    """``with _writing(path): ...``: an OSError while writing ``path`` (disk full, a folder made
    read-only mid-run) becomes an OutputError naming the file, so the CLI exits 2 with one line."""

    def __init__(self, target: Path):
        self.target = target

    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        if kind is not None and issubclass(kind, OSError):
            from mimic.addon.errors import OutputError
            raise OutputError(f"cannot write {self.target}: {exc.strerror or exc}") from None
        return False


def _check_video_fps(path, fps, force: bool) -> None:
    """``--fps`` names an image sequence's rate; on a video it would silently retime the take."""
    from mimic.addon.errors import InputError
    from mimic.addon.io.video import IMAGE_EXTENSIONS

    p = Path(path)
    if fps is None or force or p.is_dir() or p.suffix.lower() in IMAGE_EXTENSIONS or not p.is_file():
        return
    raise InputError(f"--fps {fps:g} would retime the video {p.name} (it has its own frame rate, and every key "
                     f"would move); leave --fps out, or add --force-fps to retime it on purpose")


def _frames_line(tracks) -> str:
    """Decoded frames, with the container's claim when it differs (obama.mp4: 55 decoded, 158 declared)."""
    declared = getattr(tracks, "declared_frame_count", None)
    if declared and declared != tracks.frame_count:
        return f"{tracks.frame_count} frames decoded, {declared} declared by the container"
    return f"{tracks.frame_count} frames"


def _print_people(tracks, stream=None) -> None:
    """The people list (main first), one line each."""
    from mimic.addon.tracking import casting
    stream = stream or sys.stderr
    if tracks.people is None:
        print("people: not computed", file=stream)
        return
    main = tracks.main_person()
    print(f"people: {len(tracks.people)}" + (f" (main: {main.id})" if main is not None else ""), file=stream)
    for line in casting.describe(tracks):
        print("  " + line, file=stream)


def _face_label(track) -> str:
    if track is None:
        return "no face"
    if track.person:
        return f"person {track.person}: track{'s' if len(track.members) > 1 else ''} " + \
            ", ".join(map(str, track.members))
    return f"track {track.id}"


def cmd_track(mimic, args) -> int:
    from mimic.addon.io import livelink, tracks as tracks_mod
    from mimic.addon.tracking.pipeline import NoFaceWarning, PeopleWarning, track_video
    from mimic.addon.progress import StderrProgress

    _check_video_fps(args.input, args.fps, args.force_fps)
    out = Path(args.out)
    face = tracks_mod.face_key(args.face) if args.face is not None else None
    if args.people_sheet and args.no_people:
        from mimic.addon.errors import InputError
        raise InputError("--people-sheet needs the people: leave out --no-people")
    if isinstance(face, str) and args.no_people:
        from mimic.addon.errors import InputError
        raise InputError(f"--face {face} names a person, but --no-people finds none: give a track id")
    _not_an_input({"--out": args.out, "--csv": args.csv, "--people-sheet": args.people_sheet}, {"video": args.input})
    for target in filter(None, [out, Path(args.csv) if args.csv else None,
                                Path(args.people_sheet) if args.people_sheet else None]):
        _check_writable(target)
    progress = None if args.quiet else StderrProgress()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", NoFaceWarning)
        warnings.simplefilter("always", PeopleWarning)
        from mimic.addon.tracking.pipeline import RunStats, TrackerOptions
        run = RunStats()
        result = track_video(args.input, fps=args.fps, estimator=args.estimator, progress=progress,
                             people=not args.no_people, stats=run)
    for w in caught:
        if issubclass(w.category, (NoFaceWarning, PeopleWarning)):
            print(f"warning: {w.message}", file=sys.stderr)
    track = None
    if face is not None or result.tracks:
        track = result.face_track(face)
    with _writing(out):
        tracks_mod.save(result, out)
    print(f"wrote {out} ({len(result.tracks)} track(s), {_frames_line(result)})", file=sys.stderr)
    if run.dropped:
        print(f"left out {len(run.dropped)} fragment(s) shorter than {TrackerOptions().min_track_frames} frames: "
              + ", ".join(f"track {tid} ({n} frame{'s' * (n != 1)})" for tid, n in run.dropped), file=sys.stderr)
    if result.people is not None and result.tracks:
        _print_people(result)
    if args.people_sheet:
        from mimic.addon.tracking import casting
        with _writing(Path(args.people_sheet)):
            casting.write_contact_sheet(result, args.people_sheet)
        print(f"wrote {args.people_sheet} ({len(result.people or [])} people)", file=sys.stderr)
    if args.csv:
        dense = result.dense(track)
        with _writing(Path(args.csv)):
            livelink.write_track_csv(args.csv, result.fps, dense)
        print(f"wrote {args.csv} ({_face_label(track)})", file=sys.stderr)
    return 0


def _split_ids(text: str | None) -> list[int]:
    from mimic.addon.errors import InputError
    items = [t.strip() for t in (text or "").split(",") if t.strip()]
    if not items or not all(t.isdigit() for t in items):
        raise InputError(f"--split needs --tracks ID,ID (track ids, comma-separated), got '{text or ''}'")
    return [int(t) for t in items]


def cmd_people(mimic, args) -> int:
    from mimic.addon.errors import InputError
    from mimic.addon.io import tracks as tracks_mod
    from mimic.addon.tracking import casting

    src = Path(args.tracks)
    if src.suffix.lower() == ".csv":
        raise InputError(f"{src.name} is a Live Link CSV: one face, no people (people come with a TRACKS.json "
                         f"from 'track')")
    out = Path(args.out) if args.out else src
    editing = bool(args.merge or args.split or args.compute)
    if args.split_tracks and not args.split:
        raise InputError("--tracks goes with --split PERSON")
    if args.video and not (args.compute or args.sheet):
        raise InputError("--video goes with --compute or --sheet")
    outputs = {"--sheet": args.sheet}
    if editing and args.out and out.resolve() != src.resolve():     # --out TRACKS.json itself: in place
        outputs["--out"] = args.out
    _not_an_input(outputs, {"TRACKS.json": args.tracks, "--video": args.video,
                            "landmarks": str(src.with_name(src.stem + ".landmarks.npz"))})
    for target in filter(None, [Path(args.sheet) if args.sheet else None, out if editing else None]):
        _check_writable(target)
    tracks = tracks_mod.load(src)
    if args.video:
        tracks.source = str(Path(args.video))
    if args.compute:
        from mimic.addon.io.video import open_source
        source = open_source(tracks.source)
        if tracks.people is not None:
            print(f"note: the people table of {src.name} is replaced (its merges and splits are lost)", file=sys.stderr)
        casting.find_people(tracks, source)
        print(f"grouped {len(tracks.tracks)} track(s) into {len(tracks.people)} people", file=sys.stderr)
    elif args.merge:
        person = casting.merge(tracks, args.merge)
        print(f"merged {', '.join(p.upper() for p in args.merge)} into {person.id}", file=sys.stderr)
    elif args.split:
        person = casting.split(tracks, str(args.split).upper(), _split_ids(args.split_tracks))
        print(f"split tracks {', '.join(map(str, person.tracks))} off {args.split.upper()} into {person.id}",
              file=sys.stderr)
    if editing:
        with _writing(out):                       # the JSON only when rewritten in place: the landmarks stay
            tracks_mod.save(tracks, out, landmarks=out.resolve() != src.resolve())
        print(f"wrote {out}", file=sys.stderr)
    tracks.require_people()                       # listing a file without people: say how to get them
    _print_people(tracks, sys.stdout)
    if args.sheet:
        with _writing(Path(args.sheet)):
            casting.write_contact_sheet(tracks, args.sheet)
        print(f"wrote {args.sheet} ({len(tracks.people)} people)", file=sys.stderr)
    return 0


def _pairs(args) -> list[tuple[int | str | None, str]]:
    from mimic.addon.errors import InputError
    from mimic.addon.io.tracks import face_key

    pairs: list[tuple[int | str | None, str]] = [(None, t) for t in args.target]
    for item in args.face:
        face, sep, obj = item.partition("=")
        try:
            key = face_key(face) if sep and obj else None
        except InputError:
            key = None
        if key is None:
            raise InputError(f"--face expects PERSON=OBJECT (P1=koala) or TRACK_ID=OBJECT (0=koala), got '{item}'")
        pairs.append((key, obj))
    seen: dict[str, str] = {}
    for face, obj in pairs:          # a second bake of one object would silently replace the first
        given = "--target" if face is None else f"--face {face}={obj}"
        if obj in seen:
            raise InputError(f"'{obj}' is driven twice ({seen[obj]} and {given}): one track per object; "
                             f"give each object once")
        seen[obj] = given
    if not pairs:
        raise InputError("give at least one --target OBJECT or --face PERSON=OBJECT")
    return pairs


def _declare_bone_ranges(mimic_api, items: list[str], names) -> None:
    """``--bone-range``: each declaration onto the given meshes its armature deforms (stored on them)."""
    import bpy

    from mimic.addon.errors import InputError
    from mimic.addon.retarget.character import parse_bone_range
    from mimic.operators.scene_data import deforming_armatures

    if not items:
        return
    per = {n: [] for n in names}
    for item in items:
        arm = parse_bone_range(item).object
        hit = [n for n in names if (o := bpy.data.objects.get(n)) is not None and arm in deforming_armatures(o)]
        if not hit:
            raise InputError(f"--bone-range {item}: armature '{arm}' deforms none of the targets "
                             f"({', '.join(names)})")
        for n in hit:
            per[n].append(item)
    for n, texts in per.items():
        if texts:
            mimic_api.set_bone_ranges(n, texts)


def _landmark_files(items: list[str]) -> dict[str, str]:
    from mimic.addon.errors import InputError

    out = {}
    for item in items:
        obj, sep, path = item.partition("=")
        if not sep or not obj or not path:
            raise InputError(f"--landmarks expects OBJECT=FILE.json, got '{item}'")
        if not Path(path).is_file():
            raise InputError(f"landmark file not found: {path}")
        out[obj] = path
    return out


def _summary(name: str, rep: dict) -> None:
    unmatched = rep.get("unmatched_channels")
    tail = f"; unmatched: {len(unmatched)} channels" if unmatched is not None else ""
    if rep.get("unknown_sources"):
        tail += f"; unknown source channels (drive nothing): {', '.join(rep['unknown_sources'])}"
    hidden = [f"{side.replace('_', ' ')} {', '.join(f'{a}-{b}' for a, b in runs)}"
              for side, runs in ((rep.get("visibility") or {}).get("inferred") or {}).items() if runs]
    if hidden:                                    # frames whose values came from the side the camera saw
        tail += f"; hidden side inferred: {'; '.join(hidden)}"
    if rep.get("mesh_cache"):
        tail += f"; mesh cache {Path(rep['mesh_cache']['file']).name} ({rep['mesh_cache']['frames']} frames)"
    print(f"  {name}: {len(rep['channels_keyed'])} channels, {rep['frames_keyed']} frames, {rep['keys']} keys{tail}",
          file=sys.stderr)


def _skip(skipped: list, name: str, exc: Exception) -> None:
    """A target that cannot be baked: a warning now, an entry in the report's ``skipped``."""
    print(f"warning: skipped {name}: {exc}", file=sys.stderr)
    skipped.append({"target": name, "reason": str(exc)})


def _nothing_left(pairs: list, skipped: list) -> None:
    """Exit 2 only when every target was skipped."""
    from mimic.addon.errors import InputError
    if len(skipped) >= len(pairs):
        raise InputError("nothing could be baked: " + "; ".join(f"{s['target']}: {s['reason']}" for s in skipped))


def _frame_range(args, tracks=None):
    """``(start, end)`` from --frame-start / --frame-end (None: the whole clip); with ``tracks``
    checked against the clip (InputError naming the flag)."""
    if args.frame_start is None and args.frame_end is None:
        return None
    start, end = args.frame_start or 0, args.frame_end
    from mimic.addon.errors import InputError
    if start < 0 or (end is not None and end < 0):
        raise InputError(f"--frame-start / --frame-end are 0-based clip frames (0 or more), got {start}, {end}")
    if end is not None and end < start:
        raise InputError(f"--frame-end {end} is before --frame-start {start}")
    if tracks is not None:
        from mimic.addon.retarget import cliprange
        try:
            start, end = cliprange.resolve(tracks.frame_count, start, end)
        except InputError as exc:
            raise InputError(f"--frame-start/--frame-end: {exc}") from None
    return start, end


def _add_audio(api, args, tracks, scene) -> dict | None:
    """The video's sound as a strip where the keys start (--audio / --no-audio; default on for a video
    with an audio stream). A missing stream is a warning, never a failure."""
    from mimic.addon.errors import InputError
    from mimic.operators.audio import wants_audio
    if args.audio is False or (args.audio is None and not wants_audio(tracks)):
        return None
    try:
        offset = args.frame_offset
        if _frame_range(args) is not None and args.timecode_start is None:   # clip frame 0 before the range
            fps = scene.render.fps / scene.render.fps_base
            offset -= float(tracks.times[_frame_range(args, tracks)[0]]) * fps
        added = api.add_audio(tracks.source, scene, frame_start=scene.frame_start + offset)
    except InputError as exc:
        if args.audio:
            print(f"warning: --audio: {exc}", file=sys.stderr)
        else:
            print(f"no audio added: {exc}", file=sys.stderr)
        return {"error": str(exc)}
    print(f"audio: sound strip '{added['strip']}' from frame {added['frame_start']:g}", file=sys.stderr)
    return added


def cmd_retarget(mimic, args) -> int:
    import json
    import math

    from mimic.addon.errors import InputError, NoFaceError
    from mimic.addon.progress import StderrProgress

    try:
        import bpy
    except ImportError:
        raise InputError("retarget needs Blender: install the bpy module (setup.sh does) or run "
                         "blender -b --python cli.py -- retarget ...") from None
    api = mimic.api
    blend = Path(args.blend)
    if not blend.is_file():
        raise InputError(f"blend file not found: {blend}")
    out = Path(args.out)
    if out.suffix.lower() != ".blend":
        raise InputError(f"--out must be a .blend file, got {out}")
    _not_an_input({"--out": args.out, "--report": args.report},
                  {"--blend": args.blend, "--video": args.video, "--tracks": args.tracks, "--mapping": args.mapping,
                   **{f"--landmarks {i}": item.partition("=")[2] for i, item in enumerate(args.landmarks)}})
    _check_writable(out)
    if args.report:
        _check_writable(Path(args.report))
    from mimic.addon.retarget import core
    if args.method not in api.methods():
        raise InputError(f"unknown method '{args.method}' (available: {', '.join(api.methods())})")
    settings = method_options(args, core)
    if args.video:
        _check_video_fps(args.video, args.fps, args.force_fps)
    if not math.isfinite(args.frame_offset):
        raise InputError(f"--frame-offset must be a finite number of frames, got {args.frame_offset}")
    if args.reduce is not None and not (math.isfinite(args.reduce) and args.reduce >= 0):
        raise InputError(f"--reduce must be a tolerance of 0 or more, got {args.reduce}")
    if args.filter_strength is not None:                      # a bad value fails before tracking
        from mimic.addon.retarget.filters import parse_strength
        parse_strength(args.filter_strength)
    if args.timecode_start is not None:
        from mimic.addon.io.livelink import timecode_seconds
        timecode_seconds(args.timecode_start)
    pairs = _pairs(args)
    _frame_range(args)                                        # a reversed range fails before tracking
    if Path(bpy.data.filepath or "").resolve() != blend.resolve():
        print(f"opening {blend}", file=sys.stderr)
        try:
            bpy.ops.wm.open_mainfile(filepath=str(blend))
        except RuntimeError as exc:
            raise InputError(f"cannot open {blend}: {str(exc).strip().splitlines()[-1]}") from None
    if args.method == "cmlp":
        raise InputError("--method cmlp drives secondary characters from a primary one: give the primary as "
                         "--target OBJ --method exprgen and each secondary as --secondary OBJ")
    if args.secondary and args.method != "exprgen":
        raise InputError("--secondary needs --method exprgen (secondaries are driven through C-MLP from the "
                         "primary character's ExprGen values)")
    state = {"cache_dir": args.cache, "landmarks": _landmark_files(args.landmarks), "progress": StderrProgress()}
    _declare_bone_ranges(api, args.bone_range, [name for _, name in pairs])
    built, skipped = {}, []
    for _, name in pairs:                         # fail before minutes of tracking
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", UserWarning)
            try:
                built[name] = api.prepare(name, args.mapping, args.head_bone, args.head_object, method=args.method,
                                          method_options=settings, **state)[2]
            except InputError as exc:             # one unusable target does not block the others
                if len(pairs) == 1:
                    raise
                _skip(skipped, name, exc)
        for w in caught:                          # e.g. a preset row with an unknown source channel
            print(f"warning: {w.message}", file=sys.stderr)
    _nothing_left(pairs, skipped)
    pairs = [(face, name) for face, name in pairs if name in built]
    secondaries = []
    for name in args.secondary:
        if len(built) != 1:
            raise InputError("--secondary needs exactly one primary --target")
        primary = next(iter(built.values()))
        secondaries.append((name, api.prepare(name, None, None, None, method="cmlp", primary=primary, **state)[2]))
    if args.video:
        tracks = api.track(args.video, estimator=args.estimator, fps=args.fps, progress=StderrProgress())
        if not tracks.tracks:
            raise NoFaceError(f"no face found in the whole clip {args.video}")
        print(f"tracked {args.video}: {len(tracks.tracks)} track(s), {_frames_line(tracks)}", file=sys.stderr)
    else:
        tracks = api.load_tracks(args.tracks, fps=args.fps)
        if not tracks.tracks:
            raise NoFaceError(f"no face in {args.tracks}")
    frame_range = _frame_range(args, tracks)
    if any(face is None for face, _ in pairs) and len(tracks.tracks) > 1:
        main = tracks.main_person()
        if main is None:
            print(f"note: {Path(args.tracks or args.video).name} has no people table: the main face is the longest "
                  f"track (python cli.py people TRACKS.json --compute groups its tracks into people)", file=sys.stderr)
        else:
            print(f"main person {main.id}: {main.frames} of {tracks.frame_count} frames, tracks "
                  f"{', '.join(map(str, main.tracks))}", file=sys.stderr)
    from mimic.operators.takes import default_name
    take = args.take or (None if args.replace_take else default_name(Path(tracks.source).stem or "mimic"))
    reports = []                                  # every target of this run is one take
    for face, name in pairs:
        label = f"track {face}" if isinstance(face, int) else f"person {face}" if face is not None else \
            "the main person" if tracks.main_person() is not None else "the main face"
        print(f"retargeting {label} -> {name}", file=sys.stderr)
        try:
            rep = api.retarget(tracks, name, method=args.method, face=face, built=built[name],
                               method_options=settings, filter=args.filter, frame_offset=args.frame_offset,
                               reduce=args.reduce, filter_strength=args.filter_strength,
                               timecode_start=args.timecode_start, take=take, replace=args.replace_take,
                               frame_range=frame_range, visibility=args.visibility, blend_path=out.absolute())
        except InputError as exc:                 # e.g. a --face track id the clip lacks: bake the rest
            if len(pairs) + len(skipped) == 1:
                raise
            _skip(skipped, name, exc)
            continue
        _summary(name, rep)
        reports.append(rep)
    if not reports:
        _nothing_left([], skipped)
    for name, method in secondaries:
        print(f"retargeting {pairs[0][1]} -> {name} (C-MLP)", file=sys.stderr)
        rep = api.retarget(tracks, name, method="cmlp", face=pairs[0][0], built=method, filter=args.filter,
                           frame_offset=args.frame_offset, reduce=args.reduce, filter_strength=args.filter_strength,
                           timecode_start=args.timecode_start, take=take, replace=args.replace_take,
                           frame_range=frame_range, visibility=args.visibility)
        _summary(name, rep)
        reports.append(rep)
    audio = _add_audio(api, args, tracks, bpy.context.scene)
    import contextlib
    from mimic.addon.io import atomic
    with contextlib.ExitStack() as report_file:   # the report's temporary file first: a report that cannot
        if args.report:                           # be written leaves no .blend behind (and the reverse)
            doc = {"schema": "mimic.retarget-report", "version": 1, "source": tracks.source, "source_fps": tracks.fps,
                   "scene_fps": bpy.context.scene.render.fps / bpy.context.scene.render.fps_base,
                   "frame_count": tracks.frame_count, "targets": reports, "skipped": skipped, "audio": audio}
            with _writing(Path(args.report)):
                report_file.enter_context(atomic.atomic_path(args.report)).write_text(json.dumps(doc, indent=1))
        with _writing(out):                    # a temporary file, checked, renamed over OUT (io/atomic.py)
            atomic.save_blend(out.resolve(), reopen=True)
    print(f"wrote {out}", file=sys.stderr)
    if args.report:
        print(f"wrote {args.report}", file=sys.stderr)
    return 0


class _BlenderLogToStderr:
    """Route what Blender itself prints on stdout (file reads, Cycles render lines) to stderr while
    a ``character`` step runs, so stdout holds only the results; Python warnings are collected
    (printed once as ``warning:`` lines by the caller)."""

    def __enter__(self):
        from mimic.addon.progress import stdout_to_stderr
        self._redirect = stdout_to_stderr()
        self._redirect.__enter__()
        self._warnings = warnings.catch_warnings(record=True)
        self.caught = self._warnings.__enter__()
        warnings.simplefilter("always", UserWarning)
        return self

    def __exit__(self, *exc):
        self._warnings.__exit__(*exc)
        self._redirect.__exit__(*exc)
        return False


def _open_character(args):
    """Open ``--blend`` and return (bpy, the ``--target`` mesh)."""
    from mimic.addon.errors import InputError

    try:
        import bpy
    except ImportError:
        raise InputError("character needs Blender: install the bpy module (setup.sh does) or run "
                         "blender -b --python cli.py -- character ...") from None
    blend = Path(args.blend)
    if not blend.is_file():
        raise InputError(f"blend file not found: {blend}")
    if Path(bpy.data.filepath or "").resolve() != blend.resolve():
        try:
            bpy.ops.wm.open_mainfile(filepath=str(blend))
        except RuntimeError as exc:
            raise InputError(f"cannot open {blend}: {str(exc).strip().splitlines()[-1]}") from None
    from mimic.operators.scene_data import get_object
    obj = get_object(args.target)
    if obj.type != "MESH":
        raise InputError(f"'{obj.name}' is a {obj.type.lower()}, not a mesh: give the character's face mesh")
    return bpy, obj


def _print_landmarks(library) -> None:
    from mimic.addon.methods.exprgen.library import LANDMARK_NAMES
    from mimic.addon.methods.exprgen.method import landmark_report

    rep = landmark_report(library)
    low = set(rep["landmarks_unreliable"])
    print("landmarks (vertex, confidence):")
    for name, vertex in zip(LANDMARK_NAMES, library.landmark_ids):
        if vertex < 0:
            print(f"  {name:20s}      -  missing")
            continue
        c = rep["landmark_confidence"][name]
        print(f"  {name:20s} {int(vertex):6d}  {c:.2f}{'  unreliable' if name in low else ''}")


def _character_library(mimic, args, obj):
    """(PoseLibrary, path, seconds, cached) for ``character prepare`` / ``train``."""
    import time

    from mimic.addon.errors import InputError
    from mimic.addon.progress import StderrProgress

    files = _landmark_files(args.landmarks)
    unknown = sorted(set(files) - {obj.name})
    if unknown:
        raise InputError(f"--landmarks names {', '.join(unknown)}, not the --target {obj.name}")
    if args.samples is not None and args.samples < 0:
        raise InputError(f"--samples must be 0 or more, got {args.samples}")
    if args.renders < 0:
        raise InputError(f"--renders must be 0 or more, got {args.renders}")
    _declare_bone_ranges(mimic.api, args.bone_range, [obj.name])
    t0 = time.perf_counter()
    steps, path = mimic.api.pose_library(obj, cache_dir=args.cache, landmarks=files.get(obj.name),
                                         samples=args.samples, renders=args.renders, steps=True,
                                         progress=None if args.quiet else StderrProgress())
    cached = path.exists()
    from mimic.operators.character_analysis import drain
    library = drain(steps)
    seconds = time.perf_counter() - t0
    if (library.landmark_ids < 0).all():
        notes = [n for n in library.metadata.get("notes", []) if "no face" in n]
        raise InputError((notes[0] if notes else f"no landmarks for '{obj.name}'") +
                         f" (make a landmark file: cli.py character landmarks --blend {args.blend} "
                         f"--target {obj.name} --out FILE.json, or give --landmarks {obj.name}=FILE.json)")
    return library, path, seconds, cached


def _character_posmap(args) -> int:
    """``character posmap``: the map of --target as it stands, and the round trip over its shapes."""
    import time

    import numpy as np

    from mimic.addon.errors import InputError
    from mimic.addon.io import atomic
    from mimic.addon.methods.cyclegan import posmap
    out = Path(args.out)
    if out.suffix.lower() != ".npz":
        raise InputError(f"--out must be a .npz position-map file, got {out}")
    size = posmap.check_size(args.size)
    _check_writable(out)
    t0 = time.perf_counter()
    with _BlenderLogToStderr():
        bpy, obj = _open_character(args)
        from mimic.operators import posmap_io
        mesh = posmap_io.neutral_arrays(obj)
        current = posmap_io.positions(obj)
        names, poses = posmap_io.shape_key_poses(obj)
    if len(current) != len(mesh.positions):
        raise InputError(f"'{obj.name}': the evaluated mesh changes its vertex count with its shape keys")
    # a displacement map's layout is fitted to the shape keys (texels where the mesh moves); a
    # position map's gives every part of the surface the same density
    fit = poses if len(poses) and args.values == "displacement" else None
    codec = posmap.PositionMap(mesh, size, values=args.values, poses=fit)
    pmap = codec.encode(current)
    with _writing(out), atomic.atomic_path(out) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **codec.arrays(pmap), pose_names=np.array(names, dtype=str))
    shapes = [current, *poses]
    errors = np.stack([codec.vertex_errors(p) for p in shapes])
    rep = codec.report()
    if not args.quiet:
        print(f"layout: {rep['layout']}, {rep['islands']} UV islands, {rep['charts']} charts, "
              f"{rep['coverage'] * 100:.0f}% of the texels inside the mesh")
        for note in rep["notes"]:
            print(f"  {note}")
        worst = int(errors.max(axis=1).argmax())
        label = "the mesh as it stands" if worst == 0 else f"shape key '{names[worst - 1]}'"
        print(f"wrote {out} ({size}x{size}, {args.values}; {time.perf_counter() - t0:.1f} s)")
        print(f"round trip over the mesh as it stands and {len(names)} shape keys at full strength; worst: {label}")
    print(f"max {errors.max() * 100:.3f}% mean {errors.mean() * 100:.4f}% of the bounding-box diagonal")
    return 0


def _character_train_cyclegan(mimic, args) -> int:
    """``character train-cyclegan``: both domains' data, then the trainer in a subprocess."""
    import json

    from mimic.addon.errors import InputError
    from mimic.addon.progress import StderrProgress
    from mimic.operators import cyclegan_data as cd
    out = Path(args.out)
    cd.check_training(args.size, args.minutes)
    for v in args.video:
        if not Path(v).exists():
            raise InputError(f"--video not found: {v}")
    cd.trainer_module()
    _check_writable_dir(out)
    files = _landmark_files(args.landmarks)
    progress = None if args.quiet else StderrProgress()
    with _BlenderLogToStderr():
        bpy, obj = _open_character(args)
        from mimic.operators.scene_data import describe
        character = cd.character_set(obj, describe(obj), args.size, 1000 if args.samples is None else args.samples,
                                     cache_dir=args.cache, landmarks=files.get(obj.name), progress=progress)
    print(f"domain B: {len(character['maps'])} position maps of {obj.name} ({args.size} px)", file=sys.stderr)
    human = cd.human_set([mimic.api.track(v, progress=progress) for v in args.video], args.size)
    print(f"domain A: {len(human['crops'])} face crops from {len(args.video)} clip(s)", file=sys.stderr)
    data = out / "data.npz"
    with _writing(data):
        cd.write_training_data(data, character, human, str(Path(args.blend).resolve()))
    rc = cd.run_trainer(data, out, args.minutes, restart=args.restart, steps=args.steps)
    if rc != 0:
        print(f"error: the trainer failed (exit {rc}); see its lines above", file=sys.stderr)
        return 1
    meta = json.loads((out / "cyclegan.json").read_text())
    m, t = meta["metrics"], meta["training"]
    rs = ", ".join(f"{k} {v:.2f}" for k, v in (m.get("r_with_human_signals") or {}).items())
    print(f"trained {t['steps']} steps ({t['epochs']} epochs, {t['minutes']} min); best epoch {m['best_epoch']}: "
          f"landmark error {m['landmark_error']:.4f}; r with the human's signals: {rs}")
    print(f"wrote {out / 'generator.onnx'} and {out / 'model_card.md'}")
    return 0


def cmd_character(mimic, args) -> int:
    import json
    import time

    if args.character_command == "posmap":
        return _character_posmap(args)
    if args.character_command == "train-cyclegan":
        return _character_train_cyclegan(mimic, args)
    if args.character_command == "landmarks":
        from mimic.addon.methods.exprgen import library as lib
        from mimic.operators import landmarks as lm
        out = Path(args.out)
        if out.suffix.lower() != ".json":
            from mimic.addon.errors import InputError
            raise InputError(f"--out must be a .json landmark file, got {out}")
        _check_writable(out)
        t0 = time.perf_counter()
        with _BlenderLogToStderr() as log:
            bpy, obj = _open_character(args)
            found = lm.find(obj, keep=False)
        for w in log.caught:
            if issubclass(w.category, UserWarning):
                print(f"warning: {w.message}", file=sys.stderr)
        with _writing(out):
            lib.save_landmarks(out, found.vertices, len(obj.data.vertices))
        print(f"face presence {found.presence:.2f} on the front render")
        for name in lib.LANDMARK_NAMES:
            v = found.vertices.get(name)
            c = found.confidence.get(name, 0.0)
            flag = "  unreliable" if c < lm.LOW_CONFIDENCE else ""
            print(f"  {name:20s} {v if v is not None else '-':>6}  {c:.2f}{flag}")
        print(f"wrote {out} ({len(found.vertices)} landmarks, {time.perf_counter() - t0:.1f} s)")
        return 0
    with _BlenderLogToStderr():
        bpy, obj = _open_character(args)
        library, path, seconds, cached = _character_library(mimic, args, obj)
    _print_landmarks(library)
    how = "loaded from the cache" if cached else "built"
    print(f"pose library {path}")
    print(f"  {library.pose_count} poses × {len(library.keys)} controls, {len(library.region_ids)} face vertices, "
          f"{0 if library.thumbnails is None else len(library.thumbnails)} thumbnails; {how} in {seconds:.1f} s")
    for note in library.metadata.get("notes", []):
        print(f"warning: {note}", file=sys.stderr)
    if args.character_command == "prepare":
        return 0
    from mimic.addon.progress import StderrProgress
    from mimic.addon.retarget import core
    from mimic.operators.scene_data import describe
    given = {k[len("exprgen_"):]: v for k, v in vars(args).items() if k.startswith("exprgen_") and v is not None}
    if args.samples is not None:
        given["samples"] = args.samples
    options = core.method_class("exprgen").settings(given)
    t0 = time.perf_counter()
    files = _landmark_files(args.landmarks)
    with _BlenderLogToStderr():
        method = mimic.api.build_method(obj, describe(obj), "exprgen", options, cache_dir=args.cache,
                                        landmarks=files or None, progress=None if args.quiet else StderrProgress())
    report = method.build_report["exprgen"]
    print(f"ExprGen model {report.get('model')}")
    print(f"  {'loaded from the cache' if report.get('cached') else 'trained'} in {time.perf_counter() - t0:.1f} s")
    for key, value in report.items():
        if key in ("model", "cached", "controls"):
            continue
        text = ", ".join(map(str, value)) if isinstance(value, list) else \
            (f"{value:.4g}" if isinstance(value, float) else json.dumps(value) if isinstance(value, dict) else value)
        print(f"  {key}: {text}")
    print("controls (the features each was learned to follow):")
    for key, text in report.get("controls", {}).items():
        print(f"  {key}: {text}")
    return 0


def _dev(module: str):
    """A development-only module (``addon/dev/``), which the installed extension does not ship."""
    import importlib
    from mimic.addon.errors import InputError
    try:
        return importlib.import_module(f"mimic.addon.dev.{module}")
    except ImportError:
        raise InputError(f"this command needs the development checkout (addon/dev/{module}.py is not "
                         f"part of the installed extension)") from None


def cmd_bench(mimic, args) -> int:
    benchmark = _dev("benchmark")
    try:
        from mimic.operators import bench as bake_bench
    except ImportError:        # no bpy: tracking figures only
        print("warning: bpy not importable; skipping the bake benchmark", file=sys.stderr)
        return benchmark.main(args)
    return benchmark.main(args, (bake_bench.bake_benchmark, bake_bench.report))


def cmd_bench_accuracy(mimic, args) -> int:
    from mimic.addon.errors import InputError
    try:
        from training import bench_accuracy
    except ImportError as exc:          # the installed extension ships no training/ folder
        raise InputError(f"bench-accuracy needs the development checkout ({exc})") from None
    return bench_accuracy.main(args)


def cmd_bench_exprgen(mimic, args) -> int:
    from mimic.addon.errors import InputError
    try:
        from training import bench_exprgen
    except ImportError as exc:          # the installed extension ships no training/ folder
        raise InputError(f"bench-exprgen needs the development checkout ({exc})") from None
    return bench_exprgen.main(args)


def cmd_bench_batch(mimic, args) -> int:
    return _dev("bench_batch").main(args)


def cmd_bench_visibility(mimic, args) -> int:
    return _dev("bench_visibility").main(args)


def cmd_bench_cyclegan(mimic, args) -> int:
    try:
        from training.cyclegan import bench
    except ImportError as exc:
        from mimic.addon.errors import InputError
        raise InputError(f"bench-cyclegan needs the development checkout ({exc})") from None
    return bench.main(args)


def cmd_bench_posmap(mimic, args) -> int:
    from mimic.addon.methods.cyclegan.posmap import check_size
    check_size(args.size)
    return _dev("bench_posmap").main(args)


def cmd_bench_faces(mimic, args) -> int:
    return _dev("bench_faces").main(args)


def cmd_farm(mimic, args) -> int:
    from mimic.addon.batch import farm
    _check_writable(Path(args.out))
    return farm.main(args, log=lambda m: print(m, file=sys.stderr))


def cmd_batch(mimic, args) -> int:
    from mimic.addon.batch.run import run_batch
    return run_batch(args.shotlist, jobs=args.jobs, resume=args.resume, report=args.report, dry_run=args.dry_run,
                     only=args.only, cache=args.cache, launcher=args.launcher, blender=args.blender,
                     timeout=args.timeout, logs=args.logs)


def cmd_fuzz(mimic, args) -> int:
    return _dev("fuzz").main(args, cli_main=main)


def cmd_build(mimic, args) -> int:
    packaging = _dev("packaging")
    packaging.build(Path(args.out), source=Path(args.source_dir).resolve(), split=not args.no_split,
                    log=lambda m: print(m, file=sys.stderr))
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(_argv(argv))
    mimic = _package()
    from mimic.addon.errors import MimicError
    from mimic.addon.io import atomic
    atomic.install_signal_cleanup()    # SIGTERM: temporary files removed, "error: interrupted", exit 2

    try:
        if args.command in ("bench", "bench-accuracy", "bench-exprgen", "bench-batch", "bench-visibility", "bench-faces", "bench-posmap", "bench-cyclegan"):    # before minutes of measuring
            _check_writable(Path(args.write))
        elif args.command == "build":
            _check_writable_dir(Path(args.out))
        return {"track": cmd_track, "people": cmd_people, "retarget": cmd_retarget, "bench": cmd_bench, "bench-accuracy": cmd_bench_accuracy,
                "bench-exprgen": cmd_bench_exprgen, "bench-batch": cmd_bench_batch, "bench-visibility": cmd_bench_visibility, "bench-posmap": cmd_bench_posmap, "bench-cyclegan": cmd_bench_cyclegan, "bench-faces": cmd_bench_faces, "character": cmd_character,
                "batch": cmd_batch,
                "farm": cmd_farm,
                "build": cmd_build, "fuzz": cmd_fuzz}[args.command](mimic, args)
    except MimicError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:             # a file the user named could not be read or written: not a bug
        if exc.filename is None:
            raise
        print(f"error: cannot access {exc.filename}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 2


if __name__ == "__main__":
    code = main()
    if "bpy" in sys.modules and getattr(sys.modules["bpy"].app, "background", False) and code:
        sys.exit(code)
    sys.exit(code)
