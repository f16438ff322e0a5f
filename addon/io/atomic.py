"""Atomic output files: a killed run leaves either the old file or the complete new one, never half.

Every output is written to a temporary file in the target's own folder (same filesystem, so the
final ``os.replace`` is one atomic rename; same folder, so a .blend's relative paths stay right),
flushed and fsync'ed, verified, then renamed over the target, and the folder is fsync'ed.

Temporary names are ``.NAME.mimic-tmp-HOST-PID-XXXXXX.EXT`` (hidden, the target's extension kept so
Blender and numpy accept them). A failure, ``SIGINT`` or ``SIGTERM`` (``install_signal_cleanup``
turns it into ``KeyboardInterrupt`` so ``finally`` blocks run) removes them; after ``SIGKILL``
they stay, and ``remove_stale(target)`` (called before each write) deletes those of processes
of this host that are gone, and any older than a day. Several files that belong together (a
TRACKS.json and its landmarks .npz) are replaced together by ``atomic_paths`` with SIGINT/SIGTERM
blocked between the renames (only SIGKILL in that microsecond window can split them).

``save_blend`` writes the open Blender file this way (``bpy.ops.wm.save_as_mainfile(copy=True)``
into the temporary name, no ``.blend1`` backup, verified with ``check_blend``: the file magic and
the end of the data, and optionally read back by Blender) -- the only function here needing bpy.
"""
from __future__ import annotations

import atexit
import contextlib
import os
import re
import secrets
import signal
import socket
import struct
import threading
import time
from pathlib import Path
from typing import Callable, Iterator

from ..errors import OutputError

MARK = ".mimic-tmp-"
STALE_AFTER = 24 * 3600.0            # a temporary file of another host is stale after a day
_TMP_RE = re.compile(r"\.mimic-tmp-(?P<host>[A-Za-z0-9_.]*)-(?P<pid>\d+)-[0-9a-f]{6}")
_LIVE: set[Path] = set()             # temporary files this process is writing now
_LOCK = threading.Lock()
_HOST = re.sub(r"[^A-Za-z0-9_.]", "_", socket.gethostname() or "host")[:40]

BLEND_MAGIC = b"BLENDER"
ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
_ZSTD_SKIPPABLE_SEEK = 0x184D2A5E    # the seek table frame of a seekable zstd file (Blender's .blend)
_ZSTD_SEEK_FOOTER = 0x8F92EAB1


def _stem_for_temp(name: str) -> str:
    """``name``, or for a long one a shortened form with its digest (temporary names stay < 255 bytes)."""
    if len(os.fsencode(name)) <= 150:
        return name
    import hashlib
    return name[:60] + "~" + hashlib.sha1(os.fsencode(name)).hexdigest()[:12]


def temp_path(target: str | os.PathLike) -> Path:
    """A fresh temporary name for ``target`` in its folder (``.NAME.mimic-tmp-HOST-PID-XXXXXX.EXT``)."""
    target = Path(target)
    return target.with_name(f".{_stem_for_temp(target.name)}{MARK}{_HOST}-{os.getpid()}-"
                            f"{secrets.token_hex(3)}{target.suffix}")


def _pid_alive(pid: int) -> bool:
    if os.name != "posix":           # os.kill(pid, 0) would terminate it on Windows: assume alive
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:          # someone else's live process
        return True
    except OSError:
        return False
    return True


def stale_temporaries(target: str | os.PathLike) -> list[Path]:
    """Temporary files of earlier writes of ``target`` that nobody is writing any more."""
    target = Path(target)
    folder = target.parent
    prefix = f".{_stem_for_temp(target.name)}{MARK}"
    try:
        names = [n for n in os.listdir(folder) if n.startswith(prefix)]
    except OSError:
        return []
    out = []
    now = time.time()
    for name in names:
        p = folder / name
        m = _TMP_RE.search(name)
        with _LOCK:
            if any(p == live or name.startswith(live.name) for live in _LIVE):
                continue
        try:
            age = now - p.lstat().st_mtime
        except OSError:
            continue
        if m is None or age > STALE_AFTER:
            out.append(p)
        elif m["host"] == _HOST and (not _pid_alive(int(m["pid"])) or int(m["pid"]) == os.getpid()):
            out.append(p)
    return out


def remove_stale(target: str | os.PathLike) -> list[Path]:
    """Delete ``stale_temporaries(target)``; returns what was removed."""
    removed = []
    for p in stale_temporaries(target):
        with contextlib.suppress(OSError):
            p.unlink()
            removed.append(p)
    return removed


def _register(p: Path) -> None:
    with _LOCK:
        _LIVE.add(p)


def _discard(p: Path) -> None:
    """Remove a temporary file (and Blender's own ``NAME@`` beside it)."""
    for q in (p, p.with_name(p.name + "@")):
        with contextlib.suppress(OSError):
            q.unlink()
    with _LOCK:
        _LIVE.discard(p)


def cleanup() -> None:
    """Remove every temporary file this process is still writing (atexit, signal handlers)."""
    with _LOCK:
        live = list(_LIVE)
    for p in live:
        _discard(p)


atexit.register(cleanup)


def _fsync_file(p: Path) -> None:
    fd = os.open(p, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(folder: Path) -> None:
    if os.name != "posix":
        return
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def _signals_blocked():
    """SIGINT / SIGTERM held back (main thread, POSIX) while several renames run."""
    blockable = hasattr(signal, "pthread_sigmask") and threading.current_thread() is threading.main_thread()
    if not blockable:
        yield
        return
    sigs = {signal.SIGINT, signal.SIGTERM}
    old = signal.pthread_sigmask(signal.SIG_BLOCK, sigs)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _error(target: Path, exc: BaseException) -> OutputError:
    """``OutputError("cannot write TARGET: REASON")`` with ``.reason`` for callers that reword it."""
    reason = getattr(exc, "reason", None) or getattr(exc, "strerror", None) or str(exc)
    err = OutputError(f"cannot write {target}: {reason}")
    err.reason = reason
    return err


@contextlib.contextmanager
def atomic_paths(*targets: str | os.PathLike, verify: Callable[[Path, Path], None] | None = None,
                 mkdir: bool = True) -> Iterator[list[Path]]:
    """``with atomic_paths(a, b) as (ta, tb): write ta, tb`` -- then each is fsync'ed, checked by
    ``verify(tmp, target)`` (raise to refuse) and renamed over its target, in the order given, with
    SIGINT/SIGTERM held back between the renames. On any exception (``KeyboardInterrupt`` included)
    the temporary files are removed and the targets are left as they were. ``OSError`` becomes
    ``OutputError("cannot write TARGET: reason")``. ``mkdir``: create missing parent folders."""
    paths = [Path(t) for t in targets]
    temps: list[Path] = []
    current = paths[0] if paths else Path()
    try:
        for t in paths:
            current = t
            if mkdir:
                t.parent.mkdir(parents=True, exist_ok=True)
            remove_stale(t)
            tmp = temp_path(t)
            _register(tmp)
            temps.append(tmp)
        yield list(temps)
        for t, tmp in zip(paths, temps):
            current = t
            if not tmp.exists():
                raise OutputError(f"cannot write {t}: nothing was written")
            _fsync_file(tmp)
            if verify is not None:
                verify(tmp, t)
        if _TERMINATED:                    # asked to stop earlier, even if that interrupt was swallowed
            raise KeyboardInterrupt("terminated before the output was committed")
        with _signals_blocked():
            for t, tmp in zip(paths, temps):
                current = t
                os.replace(tmp, t)
                with _LOCK:
                    _LIVE.discard(tmp)
        for folder in dict.fromkeys(t.parent for t in paths):
            _fsync_dir(folder)
    except OSError as exc:
        raise _error(current, exc) from None
    finally:
        for tmp in temps:
            if tmp in _LIVE:
                _discard(tmp)


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike, verify: Callable[[Path, Path], None] | None = None,
                mkdir: bool = True) -> Iterator[Path]:
    """``with atomic_path(out) as tmp: write tmp`` -- one file, as ``atomic_paths``."""
    with atomic_paths(target, verify=verify, mkdir=mkdir) as (tmp,):
        yield tmp


def probe(target: str | os.PathLike) -> None:
    """Check that ``target`` could be written, without creating it: its name must fit the folder's
    limit, and a temporary file (as the real write makes) is created beside it and removed (also when
    interrupted; a SIGKILL leaves only a hidden temporary file, which ``remove_stale`` clears).
    Raises ``OSError`` / ``ValueError`` as ``open`` would."""
    import errno
    target = Path(target)
    try:
        limit = os.pathconf(target.parent, "PC_NAME_MAX") if hasattr(os, "pathconf") else 255
    except (OSError, ValueError):
        limit = 255
    if len(os.fsencode(target.name)) > limit:
        raise OSError(errno.ENAMETOOLONG, os.strerror(errno.ENAMETOOLONG), str(target))
    tmp = temp_path(target)
    _register(tmp)
    try:
        open(tmp, "xb").close()
    finally:
        _discard(tmp)


def write_bytes(target: str | os.PathLike, data: bytes, mkdir: bool = True) -> Path:
    """Write ``data`` to ``target`` atomically."""
    target = Path(target)
    with atomic_path(target, mkdir=mkdir) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
    return target


def write_text(target: str | os.PathLike, text: str, encoding: str = "utf-8", newline: str | None = None,
               mkdir: bool = True) -> Path:
    """Write ``text`` to ``target`` atomically (``newline``: as ``open``; "" writes ``\\n`` as is)."""
    target = Path(target)
    with atomic_path(target, mkdir=mkdir) as tmp:
        with open(tmp, "w", encoding=encoding, newline=newline) as fh:
            fh.write(text)
    return target


# --- .blend files ----------------------------------------------------------------------------

def check_blend(path: str | os.PathLike, expected: Path | None = None) -> None:
    """Raise ``OutputError`` unless ``path`` is a complete .blend: plain (``BLENDER`` magic, ending
    with the ``ENDB`` block) or zstd-compressed as Blender writes it (seekable zstd: the seek table
    at the end accounts for every byte of the file). ``expected``: the name used in the message."""
    path = Path(path)
    name = expected or path
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(12)
            fh.seek(max(0, size - 64))
            tail = fh.read()
    except OSError as exc:
        raise _error(Path(name), exc) from None
    if size < 32:
        raise OutputError(f"cannot write {name}: the saved file is {size} bytes, not a .blend")
    if head.startswith(BLEND_MAGIC):
        # the last block is ENDB with no data: its header is 16 bytes + a pointer (BLENDER-v405: 8,
        # BLENDER_v405: 4); the large-header format of Blender 5 (BLENDER17-01v0500) has 32-byte ones
        size_of_end = 32 if head[7:9] == b"17" else 24 if head[7:8] == b"-" else 20
        if tail[-size_of_end:][:4] != b"ENDB":
            raise OutputError(f"cannot write {name}: the saved .blend is truncated (it does not end with "
                              f"the ENDB block)")
        return
    if head.startswith(ZSTD_MAGIC):
        problem = _zstd_seekable_problem(path, size)
        if problem:
            raise OutputError(f"cannot write {name}: the saved .blend is damaged ({problem})")
        return
    raise OutputError(f"cannot write {name}: the saved file is not a .blend (magic {head[:7]!r})")


def _zstd_seekable_problem(path: Path, size: int) -> str:
    with open(path, "rb") as fh:
        fh.seek(size - 9)
        frames, descriptor, magic = struct.unpack("<IBI", fh.read(9))
        if magic != _ZSTD_SEEK_FOOTER:
            return "no zstd seek table at its end: truncated"
        entry = 12 if descriptor & 0x80 else 8
        table = frames * entry + 9
        start = size - table - 8
        if start < 0:
            return "seek table larger than the file"
        fh.seek(start)
        skip_magic, frame_size = struct.unpack("<II", fh.read(8))
        if skip_magic != _ZSTD_SKIPPABLE_SEEK or frame_size != table:
            return "bad zstd seek table"
        data = fh.read(frames * entry)
    compressed = sum(struct.unpack_from("<I", data, i * entry)[0] for i in range(frames))
    if compressed + table + 8 != size:
        return f"the seek table accounts for {compressed + table + 8} bytes, the file has {size}"
    return ""


def blend_ok(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a complete .blend (``check_blend`` without raising)."""
    try:
        check_blend(path)
    except OutputError:
        return False
    return Path(path).is_file()


def save_blend(target: str | os.PathLike, *, reopen: bool = False) -> Path:
    """Save the open Blender file as a copy at ``target``, atomically (the open file keeps its own
    path; no ``TARGET.blend1`` backup is made). The saved file is checked (``check_blend``) and, with
    ``reopen``, read back by Blender (its objects listed) before it replaces ``target``."""
    import bpy

    target = Path(target).absolute()
    prefs = bpy.context.preferences.filepaths
    versions = prefs.save_version

    def verify(tmp: Path, final: Path) -> None:
        check_blend(tmp, final)
        if reopen:
            try:
                with bpy.data.libraries.load(str(tmp)) as (src, _dst):
                    objects = list(src.objects)
            except (OSError, RuntimeError) as exc:
                raise OutputError(f"cannot write {final}: Blender cannot read the saved file back ({exc})") from None
            if not objects:
                raise OutputError(f"cannot write {final}: the saved file has no objects")

    prefs.save_version = 0
    try:
        with atomic_path(target, verify=verify) as tmp:
            try:
                bpy.ops.wm.save_as_mainfile(filepath=str(tmp), copy=True, check_existing=False)
            except RuntimeError as exc:       # "Error: Cannot open file ... for writing: ..."
                reason = str(exc).strip().splitlines()[-1].removeprefix("Error: ")
                raise OutputError(f"cannot write {target}: {reason}") from None
            for backup in (tmp.with_name(tmp.name + "1"), tmp.with_suffix(".blend1")):
                with contextlib.suppress(OSError):
                    backup.unlink()
    finally:
        prefs.save_version = versions
    return target


# --- signals --------------------------------------------------------------------------------

_TERMINATED = False     # a SIGTERM / SIGHUP came: no output is committed from then on


def _on_terminate(signum, frame):
    """Raise ``KeyboardInterrupt``, and remember it: code outside Mimic can swallow the interrupt, so
    ``atomic_paths`` refuses to commit any output of a process that was told to stop. Measured: a SIGTERM
    0.25-0.35 s into ``import bpy`` has Blender print the KeyboardInterrupt and go on; the import finishes
    and the script runs to its end."""
    global _TERMINATED
    _TERMINATED = True
    raise KeyboardInterrupt(f"signal {signum}")


def install_signal_cleanup() -> None:
    """Make SIGTERM (and SIGHUP) raise ``KeyboardInterrupt`` like SIGINT, so that ``finally`` blocks
    remove temporary files and callers exit cleanly (main thread only; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        return
    for name in ("SIGTERM", "SIGHUP"):
        sig = getattr(signal, name, None)
        if sig is None:
            continue
        with contextlib.suppress(ValueError, OSError):
            if signal.getsignal(sig) in (signal.SIG_DFL, None):
                signal.signal(sig, _on_terminate)


__all__ = ["atomic_path", "atomic_paths", "write_text", "write_bytes", "save_blend", "check_blend", "blend_ok",
           "temp_path", "stale_temporaries", "remove_stale", "cleanup", "install_signal_cleanup", "probe", "MARK"]
