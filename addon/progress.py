"""Progress events for long work, shared by the CLI progress line, the modal operator and the API.

Long-running core functions take ``progress: Callable[[Progress], bool | None]``; returning
``False`` from the callback cancels the work (the function then raises ``Cancelled``).
"""
from __future__ import annotations

import contextlib
import os
import sys
import time
from dataclasses import dataclass

from .errors import MimicError


class Cancelled(MimicError):
    """The user cancelled the work; nothing was written."""


@dataclass
class Progress:
    stage: str
    done: int
    total: int | None     # may be an estimate (a container's declared frame count)
    elapsed: float        # seconds

    @property
    def rate(self) -> float:
        return self.done / self.elapsed if self.elapsed > 0 else 0.0

    @property
    def eta(self) -> float | None:
        if not self.total or not self.rate or self.done >= self.total:
            return None
        return (self.total - self.done) / self.rate

    def line(self) -> str:
        total = f"/{self.total}" if self.total else ""
        eta = f", ETA {self.eta:.0f} s" if self.eta is not None else ""
        return f"{self.stage}: frame {self.done}{total} ({self.rate:.0f} frames/s{eta})"


class StderrProgress:
    """A progress callback printing a line to stderr at most every ``interval`` seconds."""

    def __init__(self, interval: float = 1.0, stream=None):
        self.interval = interval
        self.stream = stream or sys.stderr
        self._last = 0.0

    def __call__(self, p: Progress) -> None:
        now = time.monotonic()
        final = p.total is not None and p.done >= p.total
        if now - self._last >= self.interval or final:
            self._last = now
            print(p.line(), file=self.stream, flush=True)


@contextlib.contextmanager
def stdout_to_stderr():
    """Meanwhile, what is written to file descriptor 1 (Blender's own lines: file reads, Cycles render
    lines) goes to stderr, so stdout holds only a command's results."""
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
