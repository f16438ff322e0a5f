"""``cli.py retarget`` messages (issue 12): one object given twice, a calibration frame outside the
clip, a preset row with an unknown source channel; and docs/api.md's example showing the real defaults."""
from __future__ import annotations

import ast
import inspect
import json
import re
import subprocess
import sys

import pytest

bpy = pytest.importorskip("bpy")

from support import ROOT  # noqa: E402


def run_cli(*args):
    return subprocess.run([sys.executable, str(ROOT / "cli.py"), "retarget", *args], capture_output=True, text=True,
                          timeout=300)


def last_line(proc):
    return [line for line in proc.stderr.strip().splitlines() if line.strip()][-1]


@pytest.fixture
def koala_tracks(tmp_path, obama_tracks, shared_data):
    from mimic.addon import save_tracks
    return shared_data / "characters" / "koala.blend", save_tracks(obama_tracks, tmp_path / "obama.json")


@pytest.mark.parametrize("given", [["--face", "0=koala", "--face", "1=koala"], ["--target", "koala", "--face", "0=koala"]])
def test_one_object_given_twice_is_refused(tmp_path, koala_tracks, given):
    blend, tracks = koala_tracks
    out = tmp_path / "o.blend"
    proc = run_cli("--blend", str(blend), "--tracks", str(tracks), *given, "--out", str(out))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert last_line(proc).startswith("error: ") and "'koala' is driven twice" in last_line(proc), last_line(proc)
    assert not out.exists()


def test_api_retarget_many_refuses_an_object_twice(obama_tracks, shared_data):
    import mimic
    from mimic.addon.errors import InputError
    bpy.ops.wm.open_mainfile(filepath=str(shared_data / "characters" / "koala.blend"))
    with pytest.raises(InputError, match="koala given twice"):
        mimic.api.retarget_many(obama_tracks, [(0, "koala"), (None, bpy.data.objects["koala"])])


def test_calibrate_frame_outside_the_clip(tmp_path, koala_tracks):
    blend, tracks = koala_tracks
    proc = run_cli("--blend", str(blend), "--tracks", str(tracks), "--target", "koala", "--calibrate", "999",
                   "--out", str(tmp_path / "o.blend"))
    assert proc.returncode == 2, proc.stderr
    assert "frame 999 is outside the clip (55 frames" in last_line(proc), last_line(proc)


def test_unknown_mapping_source_warns_and_is_reported(tmp_path, koala_tracks):
    blend, tracks = koala_tracks
    preset = tmp_path / "map.json"
    preset.write_text(json.dumps({"schema": "mimic.mapping", "version": 1, "rows": [
        {"source": "jawOpen", "target": {"kind": "shape_key", "name": "mouthOpen"}},
        {"source": "jawOpne", "target": {"kind": "shape_key", "name": "mouthOpen"}}]}))
    rep = tmp_path / "r.json"
    proc = run_cli("--blend", str(blend), "--tracks", str(tracks), "--target", "koala", "--mapping", str(preset),
                   "--out", str(tmp_path / "o.blend"), "--report", str(rep))
    assert proc.returncode == 0, proc.stderr
    assert any(line.startswith("warning: ") and "jawOpne" in line for line in proc.stderr.splitlines()), proc.stderr
    assert json.loads(rep.read_text())["targets"][0]["unknown_sources"] == ["jawOpne"]


def test_api_doc_example_shows_the_defaults():
    """The commented keyword list in docs/api.md is the real signature's defaults."""
    import mimic
    text = (ROOT / "docs" / "api.md").read_text()
    lines = text[text.index('report = mimic.api.retarget(tracks, "ict_head",'):].splitlines()
    code = ""
    for line in lines:                 # the call, without its comments, up to its closing parenthesis
        code += re.sub(r"#.*", "", line).replace("report = ", "", 1) + "\n"
        if code.count("(") == code.count(")"):
            break
    keywords = {k.arg: ast.literal_eval(k.value) for k in ast.parse(code.strip()).body[0].value.keywords}
    defaults = {n: p.default for n, p in inspect.signature(mimic.api.retarget).parameters.items()}
    assert {"calibrate", "reduce", "filter"} <= set(keywords)
    for name, value in keywords.items():
        assert defaults[name] == value, f"docs/api.md shows {name}={value!r}, the default is {defaults[name]!r}"
