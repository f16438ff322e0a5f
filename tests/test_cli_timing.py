"""Issue 12 on the command line: --fps refused on videos (unless --force-fps), declared vs decoded
frames in the summary, --filter-strength and --timecode-start checked before any tracking."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_cli import assert_input_error, run_cli

from support import MEDIA, SHARED, need


def obama() -> Path:
    return need(MEDIA / "obama.mp4", "the shared obama clip")


def koala() -> Path:
    return need(SHARED / "characters" / "koala.blend", "the shared koala character")


def test_fps_on_a_video_is_refused(tmp_path):
    proc = run_cli("track", str(obama()), "--out", str(tmp_path / "t.json"), "--fps", "50")
    assert_input_error(proc, "--fps 50", "retime", "--force-fps")
    assert not (tmp_path / "t.json").exists()
    proc = run_cli("retarget", "--blend", str(koala()), "--video", str(obama()), "--target", "koala",
                   "--fps", "50", "--out", str(tmp_path / "o.blend"))
    assert_input_error(proc, "--fps 50", "--force-fps")


def test_summary_shows_declared_and_decoded_frames_and_force_fps(tmp_path):
    out = tmp_path / "t.json"
    proc = run_cli("track", str(obama()), "--out", str(out), "--fps", "50", "--force-fps", "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert "55 frames decoded, 158 declared" in proc.stderr, proc.stderr
    from mimic.addon import load_tracks
    assert load_tracks(out).fps == 50.0


@pytest.mark.parametrize("flag, value, words", [
    ("--filter-strength", "lips=2", ("unknown filter region 'lips'",)),
    ("--filter-strength", "-1", ("non-negative",)),
    ("--timecode-start", "noon", ("not a timecode",)),
])
def test_bad_filter_strength_and_timecode_refused_before_tracking(tmp_path, flag, value, words):
    proc = run_cli("retarget", "--blend", str(koala()), "--video", str(obama()), "--target", "koala",
                   flag, value, "--out", str(tmp_path / "o.blend"))
    assert_input_error(proc, *words)
    assert "tracked" not in proc.stderr


def test_api_timecode_offset_and_filter_strength_reach_the_options():
    from types import SimpleNamespace

    from mimic.operators import api, convert
    tracks = SimpleNamespace(source="take.csv", start_time=3600.0 + 2.0, start_timecode="01:00:02:00.000")
    assert api.timecode_offset(tracks, "01:00:00:00", 30.0) == pytest.approx(60.0)
    assert api.timecode_offset(tracks, "01:00:02:15", 30.0) == pytest.approx(-15.0)
    with pytest.raises(api.InputError, match="no start timecode"):
        api.timecode_offset(SimpleNamespace(source="v.mp4", start_time=None), "01:00:00:00", 30.0)
    s = SimpleNamespace(filter="oneeuro", filter_strength=2.0, calibration_mode="NONE", frame_offset=0,
                        brows=1.0, eyes=1.0, mouth=1.0, jaw=1.0)
    assert convert.retarget_options(s, 1).filter_params == {"strength": 2.0}
    s.filter_strength = 1.0
    assert convert.retarget_options(s, 1).filter_params == {}
    assert np.isfinite(s.filter_strength)
