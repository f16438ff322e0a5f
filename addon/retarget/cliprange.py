"""Clip frame ranges: which part of a tracked clip is baked, and where its frames land in the scene.

Tracking always covers the whole clip; the UI's range (0-based clip frames, both ends included)
picks what is baked. The range's first frame lands on scene frame ``start_frame + frame_offset``
and the rest follow at the clip's own timing (``resample.to_scene_frames``). No bpy.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..errors import InputError
from .core import TargetCurves


def resolve(frame_count: int, start: int = 0, end: int | None = None) -> tuple[int, int]:
    """``(start, end)`` validated against the clip; ``end`` None or < 0 means the last frame."""
    if frame_count <= 0:
        raise InputError("the tracked clip has no frames")
    last = frame_count - 1
    end = last if end is None or end < 0 else min(int(end), last)
    start = int(start)
    if not 0 <= start <= last:
        raise InputError(f"range start {start} is outside the clip (frames 0 to {last})")
    if end < start:
        raise InputError(f"range end {end} is before range start {start}")
    return start, end


def retarget_offset(times, start: int, scene_fps: float, frame_offset: float) -> float:
    """The ``RetargetOptions.frame_offset`` that puts clip frame ``start`` on ``start_frame + frame_offset``."""
    return float(frame_offset) - float(times[start]) * float(scene_fps)


def scene_window(times, start: int, end: int, scene_fps: float, start_frame: int,
                 frame_offset: float) -> tuple[int, int]:
    """First and last integer scene frames showing clip frames ``start`` to ``end``."""
    f0 = start_frame + frame_offset
    f1 = f0 + (float(times[end]) - float(times[start])) * scene_fps
    return int(math.ceil(f0 - 1e-6)), int(math.floor(f1 + 1e-6))


def trim_curves(curves: TargetCurves, first: int, last: int, clip_frames: tuple[int, int] | None = None) -> TargetCurves:
    """Only the scene frames ``first``..``last`` of ``curves`` (the report is updated to match)."""
    keep = (curves.frames >= first) & (curves.frames <= last)
    values = curves.values[keep]
    report = dict(curves.report)
    report["frames_keyed"] = int(np.isfinite(values).any(axis=1).sum()) if values.shape[1] else 0
    report["channels_keyed"] = [c.key for j, c in enumerate(curves.controls) if np.isfinite(values[:, j]).any()]
    if clip_frames is not None:
        s, e = clip_frames
        report["range"] = [s, e]
        report["frames_without_face"] = [f for f in report.get("frames_without_face", []) if s <= f <= e]
    mesh = curves.mesh_cache
    if mesh is not None:
        mesh = (mesh[0][keep], mesh[1][keep])
    return replace(curves, frames=curves.frames[keep], values=values, report=report, mesh_cache=mesh)


def clip_frame(times, scene_frame: float, scene_fps: float, start_frame: int, frame_offset: float,
               range_start: int = 0) -> int | None:
    """The clip frame (0-based) shown at ``scene_frame``, or None when the clip does not cover it."""
    t = np.asarray(times, np.float64)
    if len(t) == 0:
        return None
    when = (scene_frame - start_frame - frame_offset) / scene_fps + t[range_start]
    i = int(np.clip(np.searchsorted(t, when), 0, len(t) - 1))
    if i > 0 and abs(t[i - 1] - when) <= abs(t[i] - when):
        i -= 1
    spacing = float(np.median(np.diff(t))) if len(t) > 1 else 1.0 / scene_fps
    if when < t[0] - spacing / 2 or when > t[-1] + spacing / 2:
        return None
    return i


__all__ = ["resolve", "retarget_offset", "scene_window", "trim_curves", "clip_frame"]
