"""Memory stays flat in clip length: tracking 1,500 frames peaks at most 1.25x tracking 150."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2

from mimic.addon.io.video import open_source, write_video

ROOT = Path(__file__).resolve().parents[2]

CHILD = r"""
import resource, sys
sys.path.insert(0, {root!r})
import _package; _package.ensure()
from mimic.addon import track_video
t = track_video(sys.argv[1])
assert t.frame_count == int(sys.argv[2]) and len(t.main_track()) > 0.9 * t.frame_count, t.frame_count
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def _peak_kib(clip: Path, frames: int) -> int:
    proc = subprocess.run([sys.executable, "-c", CHILD.format(root=str(ROOT)), str(clip), str(frames)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return int(proc.stdout.strip().splitlines()[-1])


def test_peak_memory_flat_in_length(tmp_path, media, models_dir):
    face = [cv2.resize(f.image, (640, 360), interpolation=cv2.INTER_AREA)
            for f in open_source(media / "obama.mp4")]

    period = 2 * len(face) - 2

    def clip(n: int) -> Path:
        """obama's frames played forwards then backwards, repeated: no jump, no cut."""
        path = tmp_path / f"loop{n}.mp4"
        write_video(path, (face[min(i % period, period - i % period)] for i in range(n)), fps=25)
        return path

    short, long_ = _peak_kib(clip(150), 150), _peak_kib(clip(1500), 1500)
    # frames are 0.7 MB each: keeping them (or anything per frame that large) would blow this bound
    assert long_ <= 1.25 * short, (short, long_)
