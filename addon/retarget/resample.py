"""Resampling per-video-frame values onto integer Blender scene frames before keying.

Scene frame ``f`` shows clip time ``(f - start_frame - frame_offset) / scene_fps`` seconds. One
key is produced per integer scene frame whose time lies within the clip's sample times, linearly
interpolated between the two neighbouring video samples. A scene frame that falls on a sample
(within 1e-4 of the sample spacing, which absorbs the microsecond rounding of tracks-file times)
takes that sample exactly, so at equal frame rates with ``times = index / fps`` the samples come
back unchanged at ``start_frame + frame_offset + index``.
A scene frame whose neighbouring samples include a NaN (face absent) is NaN: the caller keys
nothing there.
"""
from __future__ import annotations

import numpy as np

from ..errors import InputError

SNAP = 1e-4     # fraction of a sample interval (and of a scene frame) treated as "on the sample"


def to_scene_frames(times, values, scene_fps: float, frame_offset: float = 0,
                    start_frame: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """``(frames (M,) int64, values (M, C) float64)`` for the scene frames covering the clip."""
    t = np.asarray(times, np.float64)
    v = np.asarray(values, np.float64)
    squeeze = v.ndim == 1
    if squeeze:
        v = v[:, None]
    if t.ndim != 1 or v.ndim != 2 or len(v) != len(t):
        raise InputError(f"times (N,) and values (N, C) do not match: {t.shape} vs {np.shape(values)}")
    if not np.isfinite(scene_fps) or scene_fps <= 0:
        raise InputError(f"scene fps must be positive, got {scene_fps}")
    if not np.isfinite(t).all() or (np.diff(t) <= 0).any():
        raise InputError("sample times must be finite and strictly increasing")
    base = start_frame + frame_offset
    if len(t) == 0:
        return np.zeros(0, np.int64), np.zeros((0, v.shape[1]))
    # frame numbers of the first / last sample, with a little slack for rounding in the times
    f0 = t[0] * scene_fps + base
    f1 = t[-1] * scene_fps + base
    first, last = int(np.ceil(f0 - SNAP)), int(np.floor(f1 + SNAP))
    if len(t) == 1:
        first = last = int(np.round(f0))
    frames = np.arange(first, last + 1, dtype=np.int64)
    ts = (frames - base) / scene_fps
    if len(t) == 1:
        out = np.repeat(v, len(frames), axis=0)
        return frames, (out[:, 0] if squeeze else out)
    j = np.clip(np.searchsorted(t, ts, side="right") - 1, 0, len(t) - 2)
    w = (ts - t[j]) / (t[j + 1] - t[j])
    w = np.where(np.abs(w) < SNAP, 0.0, np.where(np.abs(w - 1) < SNAP, 1.0, np.clip(w, 0.0, 1.0)))
    a, b = v[j], v[j + 1]
    wc = w[:, None]
    mixed = a + wc * (b - a)
    out = np.where(wc == 0, a, np.where(wc == 1, b, mixed))
    # an interior point needs both neighbours; NaN in either already gives NaN in ``mixed``
    return frames, (out[:, 0] if squeeze else out)
