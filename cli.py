"""Mimic's command line: ``python cli.py COMMAND ...`` or ``blender -b --python cli.py -- COMMAND ...``.

Commands:
  track   VIDEO_OR_IMAGE_DIR --out TRACKS.json [--csv OUT.csv] [--face ID] [--estimator NAME] [--fps N]
  bench   per-stage timings and end-to-end frames/s on the shared clips (writes docs/benchmarks.md)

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


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="cli.py", description="Mimic: facial performance capture for Blender.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    t = sub.add_parser("track", help="track faces in a video, an image-sequence folder or an image",
                       description="Track every face; write TRACKS.json (and optionally a Live Link Face CSV).")
    t.add_argument("input", help="video file, folder of images (sorted by name) or a single image")
    t.add_argument("--out", required=True, help="TRACKS.json to write (landmarks go to a .landmarks.npz beside it)")
    t.add_argument("--csv", help="also write the main track (or --face ID) as a Live Link Face CSV")
    t.add_argument("--face", type=int, help="track id for --csv (default: the longest track)")
    t.add_argument("--estimator", default=None, help="coefficient estimator (default: mediapipe)")
    t.add_argument("--fps", type=float, default=None,
                   help="frame rate of an image sequence (default 30) or override a video's")
    t.add_argument("--quiet", action="store_true", help="no progress lines")

    b = sub.add_parser("bench", help="speed benchmark: per-stage ms/frame and end-to-end frames/s",
                       description="Measure pipeline speed on the shared clips and write docs/benchmarks.md.")
    b.add_argument("--media", default=str(HERE.parent / "shared" / "data" / "media"),
                   help="folder with obama.mp4 (default ../shared/data/media)")
    b.add_argument("--frames", type=int, default=600, help="length of the looped benchmark clip (default 600)")
    b.add_argument("--write", default=str(HERE / "docs" / "benchmarks.md"), help="markdown file to update")
    return p


def _check_writable(target: Path) -> None:
    """Fail early (before minutes of tracking) when an output file cannot be created."""
    import os
    from mimic.addon.errors import OutputError

    if target.is_dir():
        raise OutputError(f"cannot write {target}: it is a folder; give a file name")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot write {target}: {exc.strerror or exc}") from None
    if not os.access(target.parent, os.W_OK) or (target.exists() and not os.access(target, os.W_OK)):
        raise OutputError(f"cannot write {target}: permission denied")


def cmd_track(mimic, args) -> int:
    from mimic.addon import livelink, tracks as tracks_mod
    from mimic.addon.pipeline import NoFaceWarning, track_video
    from mimic.addon.progress import StderrProgress

    out = Path(args.out)
    for target in filter(None, [out, Path(args.csv) if args.csv else None]):
        _check_writable(target)
    progress = None if args.quiet else StderrProgress()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", NoFaceWarning)
        result = track_video(args.input, fps=args.fps, estimator=args.estimator, progress=progress)
    for w in caught:
        if issubclass(w.category, NoFaceWarning):
            print(f"warning: {w.message}", file=sys.stderr)
    track = None
    if args.face is not None:
        track = result.track(args.face)
    elif result.tracks:
        track = result.main_track()
    tracks_mod.save(result, out)
    print(f"wrote {out} ({len(result.tracks)} track(s), {result.frame_count} frames)", file=sys.stderr)
    if args.csv:
        dense = result.dense(track)
        livelink.write_track_csv(args.csv, result.fps, dense)
        label = f"track {track.id}" if track is not None else "no face"
        print(f"wrote {args.csv} ({label})", file=sys.stderr)
    return 0


def cmd_bench(mimic, args) -> int:
    from mimic.addon import benchmark
    return benchmark.main(args)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(_argv(argv))
    mimic = _package()
    from mimic.addon.errors import MimicError

    try:
        return {"track": cmd_track, "bench": cmd_bench}[args.command](mimic, args)
    except MimicError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 2


if __name__ == "__main__":
    code = main()
    if "bpy" in sys.modules and getattr(sys.modules["bpy"].app, "background", False) and code:
        sys.exit(code)
    sys.exit(code)
