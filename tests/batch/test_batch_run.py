"""Real batches (addon/batch/run.py through ``cli.py batch``) on the shared media and characters:
the clip is tracked once, rows run as worker processes, a bad row fails with its reason while the
others succeed, --resume skips complete rows and reruns changed ones, a second concurrent batch is
refused, and a SIGKILL of the batch leaves no truncated output and the inputs untouched."""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from support import ROOT, open_blend

pytest.importorskip("bpy")

from mimic.addon.batch import run as batch_run          # noqa: E402
from mimic.addon.batch.shotlist import load_shotlist    # noqa: E402
from mimic.addon.io import atomic                       # noqa: E402

HEADER = "video,blend,target,out,frame_start,frame_end,take\n"


def sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def batch(*args, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "cli.py"), "batch", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def last_line(text: str) -> str:
    return [ln for ln in text.strip().splitlines() if ln.strip()][-1]


def keys_in(path: Path) -> int:
    import bpy
    open_blend(path)
    return sum(len(fc.keyframe_points) for a in bpy.data.actions for fc in a.fcurves)


def no_litter(folder: Path) -> list[str]:
    return [n for n in os.listdir(folder) if atomic.MARK in n or n.endswith(".blend1") or n.endswith("@")]


@pytest.fixture(scope="module")
def season(tmp_path_factory, media, characters, models_dir):
    """One batch of five rows: three good ones, one naming a missing object and one whose output is
    locked by another process (this test), run with --jobs 2 and a fresh tracks cache."""
    root = tmp_path_factory.mktemp("season")
    inputs = root / "inputs"
    inputs.mkdir()
    koala = inputs / "koala.blend"                      # a copy: the resume test changes it
    shutil.copy(characters / "koala.blend", koala)
    video = media / "obama.mp4"
    shots = root / "shots.csv"
    shots.write_text(HEADER +
                     f"{video},{koala},koala,out/koala.blend,,,k1\n"
                     f"{video},{characters / 'lapin.blend'},lapin,out/lapin.blend,5,30,l1\n"
                     f"{video},{characters / 'tiger.blend'},tiger,out/tiger.blend,,,t1\n"
                     f"{video},{characters / 'lapin.blend'},nosuchobject,out/bad.blend,,,\n"
                     f"{video},{characters / 'tiger.blend'},tiger,out/locked.blend,,,\n")
    (root / "out").mkdir()
    hashes = {p: sha(p) for p in (koala, characters / "lapin.blend", characters / "tiger.blend", video)}
    cache = root / "cache"
    held = batch_run.Lock(root / "out" / ".locked.blend.mimic-lock")
    assert held.acquire()
    try:
        t0 = time.perf_counter()
        proc = batch(shots, "--jobs", 2, "--report", root / "batch.json", "--cache", cache)
        seconds = time.perf_counter() - t0
    finally:
        held.release()
    return {"root": root, "shots": shots, "proc": proc, "cache": cache, "koala": koala, "hashes": hashes,
            "report": json.loads((root / "batch.json").read_text()), "seconds": seconds, "video": video,
            "characters": characters}


def test_batch_tracks_once_and_a_bad_row_fails_alone(season):
    proc, rep, out = season["proc"], season["report"], season["root"] / "out"
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 2, proc.stderr                       # rows failed: exit 2, summary last
    last = last_line(proc.stderr)
    assert last.startswith("error: 2 of 5 shots failed (3 ok, 0 skipped"), last
    assert "nosuchobject" in last                                  # the first failure's reason, named
    assert proc.stderr.count("tracked obama.mp4") == 1             # one clip, tracked once for five rows
    assert len(rep["tracking"]) == 1 and rep["tracking"][0]["rows"] == [0, 1, 2, 3, 4]
    assert rep["tracking"][0]["status"] == "done" and not rep["tracking"][0]["cached"]
    assert [s["status"] for s in rep["shots"]] == ["ok", "ok", "ok", "failed", "failed"]
    bad, locked = rep["shots"][3], rep["shots"][4]
    assert "'nosuchobject' not found" in bad["reason"] and bad["log_tail"]
    assert "FAILED  row 3 (shots.csv line 5)" in proc.stderr and "'nosuchobject' not found" in proc.stderr
    assert "being written by another batch" in locked["reason"]
    assert not (out / "bad.blend").exists() and not (out / "locked.blend").exists()
    # what was keyed, per shot; the frame range is applied; reproducibility
    ok = rep["shots"][:3]
    assert all(s["targets"][0]["keys"] > 0 and s["targets"][0]["channels_keyed"] for s in ok)
    assert ok[1]["targets"][0]["range"] == [5, 30]
    assert ok[1]["targets"][0]["frames_keyed"] < ok[0]["targets"][0]["frames_keyed"]
    assert ok[0]["targets"][0]["take"] == "k1"
    assert rep["tool"]["version"] == batch_run.tool_version()["version"] != "unknown"
    assert rep["models"].get("face_landmarks_detector") and rep["models"].get("trained/mimic_expression")
    assert rep["summary"] == {"ok": 3, "failed": 2, "skipped": 0, "total": 5}
    assert "batch: " in proc.stderr and "frames/s" in proc.stderr  # the overall progress line


def test_outputs_open_with_keys_and_inputs_untouched(season):
    out = season["root"] / "out"
    for name in ("koala", "lapin", "tiger"):
        p = out / f"{name}.blend"
        atomic.check_blend(p)
        assert keys_in(p) > 0, name
        side = json.loads((out / f"{name}.blend.mimic.json").read_text())
        assert side["output"]["sha256"] == sha(p) and side["inputs"]["blend"]
    for p, digest in season["hashes"].items():
        assert sha(p) == digest, p                               # inputs never touched
    assert no_litter(out) == [] and not list(out.glob(".*.mimic-lock"))


def test_resume_skips_complete_rows_and_reruns_changed_ones(season):
    import bpy
    root, out = season["root"], season["root"] / "out"
    good = root / "good.csv"                                     # the three good rows, in another order
    lines = season["shots"].read_text().splitlines()
    good.write_text("\n".join([lines[0], lines[3], lines[1], lines[2]]) + "\n")
    tiger_sha = sha(out / "tiger.blend")
    (out / "lapin.blend").unlink()                               # deleted output: rerun
    open_blend(season["koala"])                                  # changed input (same scene, other bytes)
    bpy.ops.wm.save_as_mainfile(filepath=str(season["koala"]), compress=False)
    proc = batch(good, "--resume", "--jobs", 2, "--report", root / "resume.json", "--cache", season["cache"])
    assert proc.returncode == 0, proc.stderr
    rep = json.loads((root / "resume.json").read_text())
    status = {Path(s["out"]).stem: s for s in rep["shots"]}
    assert status["tiger"]["status"] == "skipped" and sha(out / "tiger.blend") == tiger_sha
    assert status["lapin"]["status"] == "ok" and status["koala"]["status"] == "ok"
    assert "tracked obama.mp4" not in proc.stderr and rep["tracking"][0]["cached"]   # the cache is reused
    assert last_line(proc.stderr).startswith("batch: all 3 shots ok (2 made, 1 already complete)")
    assert keys_in(out / "lapin.blend") > 0
    # a second --resume has nothing left to do; a damaged output is not "complete"
    proc = batch(good, "--resume", "--cache", season["cache"])
    assert proc.returncode == 0 and proc.stderr.count("complete (resume)") == 3, proc.stderr
    shots = load_shotlist(good)
    memo: dict = {}
    tiger = next(s for s in shots if s.out.stem == "tiger")
    hashes = batch_run.input_hashes(tiger, memo)
    assert batch_run.completed(tiger, hashes, memo) == ""
    data = (out / "tiger.blend").read_bytes()
    (out / "tiger.blend").write_bytes(data[: len(data) // 2])
    assert batch_run.completed(tiger, hashes, {}) == "the output is not a complete .blend"
    (out / "tiger.blend").write_bytes(data)
    (out / "tiger.blend.mimic.json").write_text("{}")
    assert "sidecar" in batch_run.completed(tiger, hashes, {})


def _wait(predicate, timeout: float, step: float = 0.02) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(step)
    return predicate()


def test_a_second_batch_of_the_same_list_is_refused(season, tmp_path):
    shots = tmp_path / "shots.csv"
    ch, video = season["characters"], season["video"]
    shots.write_text(HEADER + f"{video},{ch / 'koala.blend'},koala,a.blend,,,\n"
                              f"{video},{ch / 'lapin.blend'},lapin,b.blend,,,\n")
    # a fresh cache: the first batch tracks the clip first, which keeps it busy for seconds
    first = subprocess.Popen([sys.executable, str(ROOT / "cli.py"), "batch", str(shots), "--jobs", "1",
                              "--cache", str(tmp_path / "cache")], cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        assert _wait(lambda: (tmp_path / ".shots.csv.mimic-lock").exists(), 60)
        second = batch(shots, "--cache", tmp_path / "cache2")
        assert first.poll() is None                              # the first one was still running
        assert second.returncode == 2 and "Traceback" not in second.stderr
        assert "another batch is running" in last_line(second.stderr) and "pid" in last_line(second.stderr)
        assert first.wait(180) == 0
    finally:
        if first.poll() is None:
            first.kill()
    assert atomic.blend_ok(tmp_path / "a.blend") and atomic.blend_ok(tmp_path / "b.blend")


def test_sigkill_of_the_batch_leaves_no_truncated_output(season, tmp_path):
    shots = tmp_path / "shots.csv"
    ch, video = season["characters"], season["video"]
    shots.write_text(HEADER + f"{video},{ch / 'koala.blend'},koala,o/a.blend,,,\n"
                              f"{video},{ch / 'tiger.blend'},tiger,o/b.blend,,,\n")
    (tmp_path / "o").mkdir()
    inputs = {p: sha(p) for p in (ch / "koala.blend", ch / "tiger.blend", video)}
    proc = subprocess.Popen([sys.executable, str(ROOT / "cli.py"), "batch", str(shots), "--jobs", "2",
                             "--cache", str(season["cache"])], cwd=ROOT, stderr=subprocess.DEVNULL)
    o = tmp_path / "o"
    try:                                                         # kill it while a worker writes its output
        assert _wait(lambda: any(atomic.MARK in n for n in os.listdir(o)) or proc.poll() is not None, 120,
                     step=0.002)
        proc.kill()
    finally:
        proc.wait()
    assert proc.returncode == -signal.SIGKILL                    # killed mid-run, not finished
    # the workers die with the batch (SIGTERM: they remove their temporary files)
    assert _wait(lambda: not any(atomic.MARK in n for n in os.listdir(o)), 30), os.listdir(o)
    for name in ("a.blend", "b.blend"):
        assert not (o / name).exists() or atomic.blend_ok(o / name), name
    assert {p: sha(p) for p in inputs} == inputs
    resumed = batch(shots, "--resume", "--cache", season["cache"])
    assert resumed.returncode == 0, resumed.stderr
    assert atomic.blend_ok(o / "a.blend") and atomic.blend_ok(o / "b.blend")
    assert no_litter(o) == [] and not list(o.glob(".*.mimic-lock"))


def test_frame_range_lands_on_the_scene_start(season):
    """Row 1 baked clip frames 5..30: its first key is on the scene's start frame, its last where
    clip frame 30 falls, and the sound strip starts where clip frame 0 would be."""
    import bpy
    tracks_file = Path(season["report"]["tracking"][0]["tracks"])
    times = json.loads(tracks_file.read_text())["times"]
    open_blend(season["root"] / "out" / "lapin.blend")
    scene = bpy.context.scene
    fps = scene.render.fps / scene.render.fps_base
    frames = sorted({kp.co[0] for a in bpy.data.actions for fc in a.fcurves for kp in fc.keyframe_points})
    assert frames[0] == scene.frame_start
    assert frames[-1] == int((times[30] - times[5]) * fps + scene.frame_start + 1e-6)
    strips = scene.sequence_editor.strips_all if scene.sequence_editor else []
    sound = [s for s in strips if s.type == "SOUND"]
    assert sound and sound[0].frame_start == pytest.approx(scene.frame_start - times[5] * fps, abs=1)


@pytest.mark.parametrize("flags, words", [(["--frame-start", "10", "--frame-end", "5"], "is before --frame-start"),
                                          (["--frame-start", "9999"], "outside the clip"),
                                          (["--frame-start", "-2"], "0 or more")])
def test_bad_frame_range_is_refused(season, tmp_path, flags, words):
    tracks_file = season["report"]["tracking"][0]["tracks"]
    out = tmp_path / "o.blend"
    proc = subprocess.run([sys.executable, str(ROOT / "cli.py"), "retarget", "--blend",
                           str(season["characters"] / "koala.blend"), "--tracks", tracks_file, "--target", "koala",
                           *flags, "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert words in last_line(proc.stderr) and not out.exists()


def test_sigkill_of_a_worker_while_it_saves_fails_only_its_row(season, tmp_path):
    """The worker saving row 0 is SIGKILLed (its PID is in its temporary file's name): row 0 fails
    saying so, row 1 is made, no truncated output; --resume then makes row 0 and clears the litter."""
    shots = tmp_path / "shots.csv"
    ch, video = season["characters"], season["video"]
    shots.write_text(HEADER + f"{video},{ch / 'koala.blend'},koala,o/a.blend,,,\n"
                              f"{video},{ch / 'tiger.blend'},tiger,o/b.blend,,,\n")
    o = tmp_path / "o"
    o.mkdir()
    proc = subprocess.Popen([sys.executable, str(ROOT / "cli.py"), "batch", str(shots), "--jobs", "1",
                             "--report", str(tmp_path / "r.json"), "--cache", str(season["cache"])],
                            cwd=ROOT, stderr=subprocess.PIPE, text=True)
    killed = None
    try:
        def saving():
            return [n for n in os.listdir(o) if n.startswith(".a.blend" + atomic.MARK)]
        assert _wait(lambda: saving() or proc.poll() is not None, 120, step=0.0005)   # the save lasts ~10 ms
        name = saving()[0]
        killed = int(atomic._TMP_RE.search(name)["pid"])
        os.kill(killed, signal.SIGKILL)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 2, err
    rep = json.loads((tmp_path / "r.json").read_text())
    a, b = rep["shots"]
    assert a["status"] == "failed" and "killed by SIGKILL" in a["reason"], a
    assert b["status"] == "ok" and atomic.blend_ok(o / "b.blend")
    assert not (o / "a.blend").exists() or atomic.blend_ok(o / "a.blend")
    resumed = batch(shots, "--resume", "--cache", season["cache"])
    assert resumed.returncode == 0, resumed.stderr
    assert "skipped row 1" in resumed.stderr and atomic.blend_ok(o / "a.blend")
    assert no_litter(o) == []                            # the killed worker's temporary file is gone


def test_a_worker_past_timeout_is_stopped(season, tmp_path):
    shots = tmp_path / "shots.csv"
    shots.write_text(HEADER + f"{season['video']},{season['characters'] / 'koala.blend'},koala,o/a.blend,,,\n")
    proc = batch(shots, "--timeout", "0.3", "--cache", season["cache"])
    assert proc.returncode == 2 and "timed out after 0.3 s" in last_line(proc.stderr), proc.stderr
    assert not (tmp_path / "o" / "a.blend").exists(), proc.stderr
    assert no_litter(tmp_path / "o") == []
