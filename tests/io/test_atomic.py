"""Tests for addon/io/atomic.py: temporary file + fsync + rename, verification of .blend files, stale
temporaries, and real kills (SIGKILL / SIGTERM) of processes while they write."""
from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from mimic.addon.errors import OutputError
from mimic.addon.io import atomic
from support import ROOT, SHARED


def sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def temporaries(folder: Path) -> list[str]:
    return sorted(n for n in os.listdir(folder) if atomic.MARK in n)


def test_write_text_replaces_whole_and_leaves_nothing(tmp_path):
    out = tmp_path / "sub" / "r.json"
    atomic.write_text(out, "old")
    atomic.write_text(out, "new text")
    assert out.read_text() == "new text" and temporaries(out.parent) == []


def test_failure_inside_keeps_the_old_file(tmp_path):
    out = tmp_path / "r.json"
    out.write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic.atomic_path(out) as tmp:
            tmp.write_text("half")
            raise KeyboardInterrupt
    assert out.read_text() == "old" and temporaries(tmp_path) == []


def test_verify_refuses_and_group_replaces_together(tmp_path):
    a, b = tmp_path / "t.json", tmp_path / "t.landmarks.npz"
    a.write_text("A0")
    b.write_text("B0")

    def refuse(tmp, target):
        raise OutputError(f"cannot write {target}: refused")
    with pytest.raises(OutputError, match="refused"):
        with atomic.atomic_paths(b, a, verify=refuse) as (tb, ta):
            tb.write_text("B1")
            ta.write_text("A1")
    assert (a.read_text(), b.read_text()) == ("A0", "B0") and temporaries(tmp_path) == []
    with atomic.atomic_paths(b, a) as (tb, ta):
        tb.write_text("B1")
        ta.write_text("A1")
    assert (a.read_text(), b.read_text()) == ("A1", "B1")


def test_unwritable_folder_is_an_output_error(tmp_path):
    with pytest.raises(OutputError, match="cannot write /proc/mimic_x.json"):
        atomic.write_text("/proc/mimic_x.json", "x")


def test_stale_temporaries_of_dead_processes_are_removed(tmp_path):
    out = tmp_path / "o.blend"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = out.with_name(f".{out.name}{atomic.MARK}{atomic._HOST}-{dead.pid}-abcdef.blend")
    stale_at = stale.with_name(stale.name + "@")                  # Blender's own partial file
    mine = atomic.temp_path(out)                                   # this process, but not being written
    old_foreign = out.with_name(f".{out.name}{atomic.MARK}otherhost-1-abcdef.blend")
    fresh_foreign = out.with_name(f".{out.name}{atomic.MARK}otherhost-2-abcdef.blend")
    for p in (stale, stale_at, mine, old_foreign, fresh_foreign):
        p.write_bytes(b"x")
    os.utime(old_foreign, (time.time() - 2 * atomic.STALE_AFTER,) * 2)
    atomic.remove_stale(out)
    assert temporaries(tmp_path) == [fresh_foreign.name]          # another host's recent write is left alone
    atomic.write_text(tmp_path / "other.json", "{}")              # other targets' names do not match
    assert fresh_foreign.exists()


def test_check_blend_plain_and_compressed(tmp_path):
    bpy = pytest.importorskip("bpy")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_cube_add()
    for compress in (False, True):
        p = tmp_path / f"c{int(compress)}.blend"
        bpy.ops.wm.save_as_mainfile(filepath=str(p), copy=True, compress=compress)
        atomic.check_blend(p)
        data = p.read_bytes()
        assert data.startswith(b"BLENDER" if not compress else atomic.ZSTD_MAGIC)
        for cut in (len(data) - 1, len(data) - 30, len(data) // 2, 40):
            bad = tmp_path / "cut.blend"
            bad.write_bytes(data[:cut])
            assert not atomic.blend_ok(bad), (compress, cut)
    (tmp_path / "e.blend").write_bytes(b"")
    with pytest.raises(OutputError, match="0 bytes"):
        atomic.check_blend(tmp_path / "e.blend")
    (tmp_path / "j.blend").write_text("{" * 100)
    with pytest.raises(OutputError, match="not a .blend"):
        atomic.check_blend(tmp_path / "j.blend")


def test_save_blend_no_backup_no_temporaries(tmp_path):
    bpy = pytest.importorskip("bpy")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_cube_add()
    before = bpy.context.preferences.filepaths.save_version
    out = tmp_path / "o.blend"
    atomic.save_blend(out, reopen=True)
    bpy.ops.mesh.primitive_cube_add()
    atomic.save_blend(out, reopen=True)                              # over an existing file
    assert sorted(os.listdir(tmp_path)) == ["o.blend"]               # no o.blend1, no temporaries
    assert bpy.context.preferences.filepaths.save_version == before
    with bpy.data.libraries.load(str(out)) as (src, _):
        assert len(src.objects) == 2
    with pytest.raises(OutputError, match="cannot write /proc/x.blend"):
        atomic.save_blend("/proc/x.blend")


SAVER = textwrap.dedent("""
    import sys, time
    sys.path.insert(0, sys.argv[1]); import _package; _package.ensure()
    import bpy
    from mimic.addon.io import atomic
    atomic.install_signal_cleanup()
    bpy.ops.wm.open_mainfile(filepath=sys.argv[2])
    print("ready", flush=True)
    try:
        while True:
            atomic.save_blend(sys.argv[3])
            print("saved", flush=True)
    except KeyboardInterrupt:
        sys.exit(3)
""")


def _saver(tmp_path: Path, blend: Path, out: Path) -> subprocess.Popen:
    script = tmp_path / "saver.py"
    script.write_text(SAVER)
    proc = subprocess.Popen([sys.executable, str(script), str(ROOT), str(blend), str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    _wait_for(proc, "ready")
    return proc


def _wait_for(proc: subprocess.Popen, word: str) -> None:
    """Read the saver's stdout (Blender prints its own lines there too) up to a line ``word``."""
    for line in proc.stdout:
        if line.strip() == word:
            return
    raise AssertionError(f"the saver ended (code {proc.wait()}) before printing {word!r}")


def _input_blend() -> Path:
    p = SHARED / "characters" / "koala.blend"
    if not p.is_file():
        from support import need
        need(p, "a character .blend to save repeatedly")
    return p


def test_sigkill_while_saving_never_leaves_a_truncated_blend(tmp_path):
    pytest.importorskip("bpy")
    blend = _input_blend()
    before = sha(blend)
    out = tmp_path / "o.blend"
    mid_write = 0
    for delay in (0.0, 0.013, 0.029, 0.047, 0.071):     # killed at different points of a save loop
        proc = _saver(tmp_path, blend, out)
        time.sleep(delay)
        proc.kill()
        proc.wait()
        assert not out.exists() or atomic.blend_ok(out), delay
        mid_write += bool(temporaries(tmp_path))         # SIGKILL cannot clean up: a save was under way
        atomic.remove_stale(out)                         # ... and the next write's clean-up removes it
        assert temporaries(tmp_path) == []
    assert mid_write >= 1                                # the kills did land while a file was being written
    assert out.exists() and atomic.blend_ok(out)
    assert sha(blend) == before                          # the input was never touched


def test_sigterm_and_sigint_while_saving_remove_the_temporaries(tmp_path):
    pytest.importorskip("bpy")
    blend = _input_blend()
    out = tmp_path / "o.blend"
    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGTERM):
        proc = _saver(tmp_path, blend, out)
        _wait_for(proc, "saved")
        proc.send_signal(sig)
        proc.communicate(timeout=60)       # reads the rest of its stdout: a full pipe must not stall its exit
        assert proc.returncode == 3                           # KeyboardInterrupt reached the script
        assert temporaries(tmp_path) == [], sig
        assert atomic.blend_ok(out)


def test_a_swallowed_sigterm_still_commits_nothing(tmp_path):
    """Code outside Mimic may swallow the KeyboardInterrupt a SIGTERM raises (Blender's start-up scripts catch
    everything while ``import bpy`` runs them): the process goes on, but no output is committed afterwards
    (batch: a row stopped at its --timeout leaves no .blend behind)."""
    code = textwrap.dedent("""
        import os, signal, sys
        sys.path.insert(0, sys.argv[1])
        import _package; _package.ensure()
        from mimic.addon.io import atomic
        atomic.install_signal_cleanup()
        atomic.write_text(sys.argv[2] + ".before", "ok")
        try:
            os.kill(os.getpid(), signal.SIGTERM)
        except BaseException:
            pass                                     # swallowed, as a bare except elsewhere would
        try:
            atomic.write_text(sys.argv[2], "late")
        except KeyboardInterrupt:
            sys.exit(3)
        sys.exit(0)
    """)
    out = tmp_path / "out.txt"
    proc = subprocess.run([sys.executable, "-c", code, str(ROOT), str(out)], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 3, proc.stderr
    assert (tmp_path / "out.txt.before").read_text() == "ok" and not out.exists()
    assert temporaries(tmp_path) == []
