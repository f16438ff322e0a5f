"""The command line shared by the training-side measurement scripts that write a docs/benchmarks.md section."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parents[1]
TRAIN_RENDERS = ROOT / ".cache" / "ict_renders" / "train.npz"


def section_main(argv, description: str, tag: str, build: Callable[[], str]) -> int:
    """Parse ``--write FILE``; without the train renders say how to make them (exit 2); else print
    the section ``build()`` returns and write it between ``<!-- tag -->`` markers of FILE."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--write", default=str(ROOT / "docs" / "benchmarks.md"))
    a = ap.parse_args(argv)
    if not TRAIN_RENDERS.exists():
        print("no train renders: python training/render_ict.py --split train --count 1000; --collect "
              "(docs/dataset-ict.md)", file=sys.stderr)
        return 2
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    import _package
    _package.ensure()
    from mimic.addon.dev.benchmark import write_section
    section = build()
    print(section)
    write_section(Path(a.write), section, tag=tag)
    return 0
