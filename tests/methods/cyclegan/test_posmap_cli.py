"""``cli.py character posmap`` on a shared character (real bpy, cli.py as a subprocess): the map file,
the round-trip line within the issue-10 gate, and exit 2 with a clear last line on bad input."""
from __future__ import annotations

import re

import numpy as np
import pytest

pytest.importorskip("bpy", reason="bpy (Blender as a Python module) is not installed in this Python")

from support import SHARED, need  # noqa: E402
from test_cli import assert_input_error, last_line, run_cli  # noqa: E402

LINE = re.compile(r"^max (\d+\.\d+)% mean (\d+\.\d+)% of the bounding-box diagonal$")


@pytest.fixture(scope="module")
def koala():
    return need(SHARED / "characters" / "koala.blend", "the shared test characters")


def test_posmap_writes_the_map_and_prints_the_round_trip(koala, tmp_path):
    import _package
    _package.ensure()
    from mimic.addon.methods.cyclegan import posmap

    out = tmp_path / "koala.npz"
    proc = run_cli("character", "posmap", "--blend", str(koala), "--target", "koala", "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-2000:]
    m = LINE.match(last_line(proc.stdout))
    assert m, proc.stdout
    worst, mean = float(m.group(1)), float(m.group(2))
    assert worst <= 1.0 and mean <= 0.2                      # issue 10's gate, over 11 shape keys
    assert "Read blend" not in proc.stdout                    # Blender's own log goes to stderr
    assert "11 shape keys" in proc.stdout
    data = np.load(out)
    assert data["map"].shape == (128, 128, 3) and str(data["values"]) == "displacement"
    assert len(data["pose_names"]) == 11
    codec = posmap.PositionMap.from_arrays(data)
    back = codec.decode(data["map"])                          # the file decodes by itself: the neutral
    assert np.abs(back - codec.neutral).max() < 1e-6
    assert not list(tmp_path.glob(".*mimic-tmp*"))            # written atomically, no leftovers


def test_posmap_refuses_bad_input(koala, tmp_path):
    out = str(tmp_path / "m.npz")
    assert_input_error(run_cli("character", "posmap", "--blend", str(koala), "--target", "nope", "--out", out),
                       "object 'nope' not found")
    assert_input_error(run_cli("character", "posmap", "--blend", str(koala), "--target", "koala", "--size", "300",
                               "--out", out), "64-256")
    assert_input_error(run_cli("character", "posmap", "--blend", str(koala), "--target", "koala",
                               "--out", str(tmp_path / "m.png")), ".npz")
    assert_input_error(run_cli("character", "posmap", "--blend", str(tmp_path / "missing.blend"), "--target", "koala",
                               "--out", out), "blend file not found")
