"""Tests for addon/io/livelink.py: Live Link Face CSV writing, reading, timecodes and errors."""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from mimic.addon import channels as arkit, errors
from mimic.addon.io import livelink

InputError = errors.InputError
OutputError = errors.OutputError

EXPECTED_HEADER = ["Timecode", "BlendShapeCount", *arkit.LIVE_LINK_52, *arkit.LIVE_LINK_POSE]


def rows_of(path: Path) -> list[list[str]]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.reader(fh))


def random_take(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    coeffs = rng.random((n, 52)).astype(np.float32)
    coeffs[rng.random((n, 52)) < 0.1] = np.nan
    coeffs[:, arkit.INDEX["tongueOut"]] = np.nan  # a channel the model never produces
    coeffs[0, 0] = np.float32(0.1)
    coeffs[0, 1] = np.float32(1e-8)
    coeffs[0, 2] = np.nextafter(np.float32(1), np.float32(0))
    head = (rng.standard_normal((n, 3)) * 0.3).astype(np.float32)
    left = (rng.standard_normal((n, 3)) * 0.2).astype(np.float32)
    right = (rng.standard_normal((n, 3)) * 0.2).astype(np.float32)
    right[3] = [np.nan, 0.5, np.nan]
    present = np.ones(n, dtype=bool)
    present[[2, 7, n - 1]] = False
    return coeffs, head, left, right, present


def test_header_exact_order(tmp_path):
    path = tmp_path / "take.csv"
    livelink.write_csv(path, 30, np.zeros((2, 52), np.float32))
    rows = rows_of(path)
    assert rows[0] == EXPECTED_HEADER == list(livelink.HEADER)
    assert len(rows[0]) == 63
    assert rows[0][2] == "EyeBlinkLeft" and rows[0][53] == "TongueOut"
    assert rows[0][54:] == ["HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch",
                            "LeftEyeRoll", "RightEyeYaw", "RightEyePitch", "RightEyeRoll"]
    assert rows[1][1] == "61" and rows[1][2] == "0"
    assert rows[1][54:] == [""] * 9  # no pose given


@pytest.mark.parametrize("index, fps, expected", [
    (0, 25, "00:00:00:00.000"),
    (24, 25, "00:00:00:24.000"),
    (25, 25, "00:00:01:00.000"),
    (30, 25, "00:00:01:05.000"),
    (29, 30, "00:00:00:29.000"),
    (30, 30, "00:00:01:00.000"),
    (1801, 30, "00:01:00:01.000"),
    (108000, 30, "01:00:00:00.000"),
    (61, 60, "00:00:01:01.000"),
    (1, 29.97, "00:00:00:01.001"),
    (29, 29.97, "00:00:00:29.029"),
    (2, 59.94, "00:00:00:02.002"),
    (1, 23.976, "00:00:00:01.001"),
    (30, 29.97, "00:00:01:00.030"),
    (30, 30000 / 1001, "00:00:01:00.030"),
    (1, 12.5, "00:00:00:01.000"),
    (13, 12.5, "00:00:01:00.500"),
])
def test_timecode_examples(index, fps, expected):
    assert livelink.format_timecode(index, fps) == expected


def test_timecodes_written_per_row(tmp_path):
    path = tmp_path / "take25.csv"
    livelink.write_csv(path, 25, np.zeros((31, 52)))
    tcs = [r[0] for r in rows_of(path)[1:]]
    assert len(tcs) == 31
    assert tcs[0] == "00:00:00:00.000" and tcs[24] == "00:00:00:24.000"
    assert tcs[25] == "00:00:01:00.000" and tcs[30] == "00:00:01:05.000"


@pytest.mark.parametrize("fps, n", [(25, 60), (30, 75), (29.97, 100), (59.94, 130), (60, 130)])
def test_round_trip(tmp_path, fps, n):
    coeffs, head, left, right, present = random_take(n)
    path = tmp_path / "take.csv"
    livelink.write_csv(path, fps, coeffs, head=head, left_eye=left, right_eye=right,
                       present=present)
    take = livelink.read_csv(path)
    assert take.fps == pytest.approx(fps, rel=1e-6)
    assert take.frame_count == n
    assert take.coefficients.dtype == np.float32 and take.coefficients.shape == (n, 52)
    np.testing.assert_array_equal(take.present, present)
    expect = coeffs.copy()
    expect[~present] = np.nan
    np.testing.assert_array_equal(take.coefficients, expect)  # NaN positions equal too
    for got, want in ((take.head, head), (take.left_eye, left), (take.right_eye, right)):
        want = want.copy()
        want[~present] = np.nan
        assert got.dtype == np.float32 and got.shape == (n, 3)
        np.testing.assert_array_equal(got, want)
    assert take.timecodes == [livelink.format_timecode(i, fps) for i in range(n)]
    np.testing.assert_allclose(take.times, np.arange(n) / take.fps)

    rows = rows_of(path)
    for i in np.flatnonzero(~present):
        assert rows[i + 1][0] == take.timecodes[i]
        assert rows[i + 1][1:] == [""] * 62  # absent: only the timecode
    assert rows[1][1] == "61"
    assert rows[1][53] == ""  # tongueOut not produced -> empty cell


def test_present_row_without_values_stays_present(tmp_path):
    path = tmp_path / "take.csv"
    coeffs = np.full((3, 52), np.nan)
    livelink.write_csv(path, 30, coeffs, present=[True, False, True])
    take = livelink.read_csv(path)
    np.testing.assert_array_equal(take.present, [True, False, True])
    assert np.isnan(take.coefficients).all() and np.isnan(take.head).all()


def test_explicit_fps_overrides(tmp_path):
    path = tmp_path / "take.csv"
    livelink.write_csv(path, 25, np.zeros((40, 52)))
    assert livelink.read_csv(path).fps == 25.0
    assert livelink.read_csv(path, fps=50).fps == 50.0


def test_reads_shuffled_missing_and_extra_columns(tmp_path):
    path = tmp_path / "phone.csv"
    header = ["jawopen", "Timecode", "DeviceName", "headyaw", "EYEBLINKLEFT", "TongueOut"]
    lines = [",".join(header)]
    for i in range(45):  # 45 rows at 30 fps starting mid-second, as a phone clock would
        f = 20 + i
        tc = f"14:03:{12 + f // 30:02d}:{f % 30:02d}.000"
        lines.append(f"{i / 100:.2f},{tc},iPhone,{-i / 1000:.3f},{1 - i / 100:.2f},")
    lines.append(",14:03:14:05.000,iPhone,,,")  # nothing tracked in this row
    path.write_bytes(("\ufeff" + "\r\n".join(lines) + "\r\n\r\n").encode("utf-8"))

    take = livelink.read_csv(path)
    assert take.frame_count == 46
    assert take.fps == 30.0
    jaw, blink, tongue = (arkit.INDEX[n] for n in ("jawOpen", "eyeBlinkLeft", "tongueOut"))
    np.testing.assert_allclose(take.coefficients[:45, jaw], np.arange(45) / 100, rtol=1e-6)
    np.testing.assert_allclose(take.coefficients[:45, blink], 1 - np.arange(45) / 100,
                               rtol=1e-6)
    assert np.isnan(take.coefficients[:, tongue]).all()
    others = np.ones(52, bool)
    others[[jaw, blink]] = False
    assert np.isnan(take.coefficients[:, others]).all()
    np.testing.assert_allclose(take.head[:45, 0], -np.arange(45) / 1000, rtol=1e-6)
    assert np.isnan(take.head[:, 1:]).all() and np.isnan(take.left_eye).all()
    assert take.present[:45].all() and not take.present[45]
    assert take.timecodes[0] == "14:03:12:20.000"


def test_infers_row_rate_above_timecode_rate():
    # 60 rows per second stamped with a 30 fps timecode (half-frame fractions).
    tcs = [f"00:00:{i // 60:02d}:{(i % 60) // 2:02d}.{500 if i % 2 else 0:03d}"
           for i in range(150)]
    assert livelink.infer_fps(tcs) == 60.0
    assert livelink.infer_fps(["garbage"]) is None


def test_infer_fps_survives_clock_glitches():
    tcs = [livelink.format_timecode(i, 30) for i in range(90)]
    assert livelink.infer_fps(tcs + ["00:00:00:10.000"]) == 30.0  # a stray earlier stamp
    assert livelink.infer_fps(tcs[:40] + tcs[60:]) == 30.0  # 20 rows missing
    assert livelink.infer_fps([livelink.format_timecode(i, 29.97) for i in range(60)]) == 29.97


@pytest.mark.parametrize("content, match", [
    ("JawOpen,EyeBlinkLeft\n0.1,0.2\n", "no Timecode column"),
    ("Timecode,Foo,Bar\n00:00:00:00.000,1,2\n", "no blendshape columns"),
    ("", "empty"),
    ("Timecode,JawOpen\n", "no frames"),
    ("Timecode,JawOpen\n00:00:00:00.000,0.1\n00:00:00:01.000,oops\n", "line 3.*JawOpen.*oops"),
    ("Timecode,JawOpen\nsoon,0.1\nlater,0.2\n", "frame rate"),
])
def test_read_errors(tmp_path, content, match):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    with pytest.raises(InputError, match=match) as info:
        livelink.read_csv(path)
    assert "bad.csv" in str(info.value) and "\n" not in str(info.value)


def test_read_missing_and_binary(tmp_path):
    with pytest.raises(InputError, match="not found"):
        livelink.read_csv(tmp_path / "nope.csv")
    binary = tmp_path / "photo.csv"
    binary.write_bytes(bytes(range(128, 256)) * 10)
    with pytest.raises(InputError, match="not a Live Link Face CSV"):
        livelink.read_csv(binary)


def test_write_errors(tmp_path):
    with pytest.raises(OutputError, match="nofolder"):
        livelink.write_csv(tmp_path / "nofolder" / "take.csv", 30, np.zeros((2, 52)))
    with pytest.raises(OutputError):
        livelink.write_csv(tmp_path, 30, np.zeros((2, 52)))  # a folder, not a file
    with pytest.raises(ValueError):
        livelink.write_csv(tmp_path / "a.csv", 30, np.zeros((2, 51)))
    with pytest.raises(ValueError):
        livelink.write_csv(tmp_path / "b.csv", 30, np.zeros((2, 52)), head=np.zeros((3, 3)))
    with pytest.raises(ValueError):
        livelink.write_csv(tmp_path / "c.csv", 0, np.zeros((2, 52)))


# ---- timing from the timecodes (issue 12) --------------------------------------------------------

def _take_lines(timecodes, jaw=None):
    lines = ["Timecode,BlendShapeCount,JawOpen"]
    for i, tc in enumerate(timecodes):
        lines.append(f"{tc},61,{(jaw[i] if jaw is not None else i / 100):.2f}")
    return "\n".join(lines) + "\n"


def test_rows_go_where_their_timecodes_say(tmp_path):
    tcs = [livelink.format_timecode(i, 30) for i in range(60)]
    path = tmp_path / "gap.csv"
    kept = tcs[:20] + tcs[25:40] + [tcs[39]] + tcs[40:]         # 5 rows lost, one row twice
    path.write_text(_take_lines(kept, [int(t[9:11]) / 100 + int(t[6:8]) * 0.3 for t in kept]))
    with pytest.warns(livelink.LiveLinkWarning, match="1 row.*same|repeat"):
        take = livelink.read_csv(path)
    assert take.fps == 30.0 and take.frame_count == 60 and take.dropped_rows == 1
    assert take.present[:20].all() and not take.present[20:25].any() and take.present[25:].all()
    jaw = take.coefficients[:, arkit.INDEX["jawOpen"]]
    expected = np.array([(i % 30) / 100 + (i // 30) * 0.3 for i in range(60)])
    np.testing.assert_allclose(jaw[take.present], expected[take.present], atol=1e-6)
    assert take.start_timecode == "00:00:00:00.000" and take.start_seconds == 0.0
    tracks = livelink.take_to_tracks(take, "gap.csv")
    assert tracks.frame_count == 60 and len(tracks.tracks[0].frames) == 55


def test_drop_frame_timecodes_are_2997(tmp_path):
    # 00:00:59;28, 00:00:59;29, then 00:01:00;02 (labels ;00 and ;01 skipped at the minute)
    tcs = ["00:00:59;27", "00:00:59;28", "00:00:59;29", "00:01:00;02", "00:01:00;03", "00:01:00;04"]
    path = tmp_path / "df.csv"
    path.write_text(_take_lines(tcs))
    take = livelink.read_csv(path)
    assert take.drop_frame and take.fps == 29.97
    assert take.frame_count == 6 and take.present.all()           # no gap at the minute
    assert livelink.timecode_seconds("00:01:00;02") == pytest.approx(1800 * 1001 / 30000)
    assert livelink.timecode_seconds("00:10:00;00") == pytest.approx(17982 * 1001 / 30000)
    assert take.start_seconds == pytest.approx(livelink.timecode_seconds("00:00:59;27"))


def test_start_timecode_kept_on_tracks(tmp_path):
    tcs = [f"14:03:12:{f:02d}.000" for f in range(20, 30)]
    path = tmp_path / "phone.csv"
    path.write_text(_take_lines(tcs))
    tracks = livelink.read_tracks(path, fps=30)
    assert tracks.start_timecode == "14:03:12:20.000"
    assert tracks.start_time == pytest.approx(14 * 3600 + 3 * 60 + 12 + 20 / 30)
    with pytest.raises(InputError, match="not a timecode"):
        livelink.timecode_seconds("noon")


def test_semicolon_decimal_comma_file_is_read(tmp_path):
    path = tmp_path / "excel.csv"
    lines = ["Timecode;BlendShapeCount;JawOpen;EyeBlinkLeft"]
    for i in range(30):
        lines.append(f"{livelink.format_timecode(i, 30)};61;0,{i:02d};0,5")
    path.write_text("\n".join(lines) + "\n")
    take = livelink.read_csv(path)
    assert take.frame_count == 30 and take.fps == 30.0
    np.testing.assert_allclose(take.coefficients[:, arkit.INDEX["jawOpen"]], np.arange(30) / 100, rtol=1e-6)
    np.testing.assert_allclose(take.coefficients[:, arkit.INDEX["eyeBlinkLeft"]], 0.5)


def test_tab_separated_file_refused_with_the_reason(tmp_path):
    path = tmp_path / "tabs.csv"
    path.write_text("Timecode\tJawOpen\n00:00:00:00.000\t0.1\n")
    with pytest.raises(InputError, match="separated by tabs"):
        livelink.read_csv(path)
