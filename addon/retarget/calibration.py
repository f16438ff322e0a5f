"""Neutral calibration and per-region expressiveness for ARKit-52 coefficient arrays.

Actors rarely read 0 on every channel at rest (a resting smile, slightly open jaw). Calibration
picks a neutral frame (``auto_neutral_frame``) or takes one chosen by the user, and removes it
(``subtract_neutral``): ``clip((c - n) / (1 - n), 0, 1)`` per channel, so the neutral pose maps to
0 while full activation still reaches 1. ``apply_expressiveness`` then scales whole face regions
(``REGIONS``) with user sliders. All arrays are ``(N, 52)`` in ``ARKIT_52`` order; NaN (no face)
stays NaN.
"""
from __future__ import annotations

import numpy as np

from ..channels import ARKIT_52
from ..errors import InputError

MAX_NEUTRAL = 0.95
CALM_WINDOW = 5       # frames averaged when looking for a calm neutral stretch


def _region(name: str) -> str:
    if name.startswith("brow"):
        return "brows"
    if name.startswith("eye"):
        return "eyes"
    if name.startswith("jaw"):
        return "jaw"
    return "mouth"     # mouth*, cheek*, nose*, tongueOut


REGIONS: dict[str, str] = {n: _region(n) for n in ARKIT_52}
REGION_NAMES: tuple[str, ...] = ("brows", "eyes", "mouth", "jaw")
# channels that say where the eyes look, not how expressive the face is
GAZE = np.array([n.startswith("eyeLook") for n in ARKIT_52])


def _coefficients(coefficients) -> np.ndarray:
    c = np.asarray(coefficients, np.float64)
    if c.ndim != 2 or c.shape[1] != len(ARKIT_52):
        raise InputError(f"expected coefficients of shape (N, {len(ARKIT_52)}), got {c.shape}")
    return c


def auto_neutral_frame(coefficients, present) -> int:
    """Index of the most neutral frame.

    Score = mean activation of the expressive channels (eyeLook* gaze and never-produced NaN
    channels excluded); the frame minimising the score averaged over a ``CALM_WINDOW``-frame
    window of usable neighbours wins (ties: the lower own score, then the earliest frame), so a
    frame inside a calm stretch beats an isolated dip.
    """
    c = _coefficients(coefficients)
    present = np.asarray(present, bool)
    if present.shape != (len(c),):
        raise InputError(f"present must have shape ({len(c)},), got {present.shape}")
    if not present.any():
        raise InputError("no frame with a face: cannot choose a neutral frame")
    channels = ~GAZE & np.isfinite(c[present]).any(axis=0)
    if not channels.any():
        raise InputError("no expressive coefficients on any frame with a face: cannot choose a neutral frame")
    x = c[:, channels]
    finite = np.isfinite(x)
    count = finite.sum(axis=1)
    usable = present & (count > 0)
    if not usable.any():
        raise InputError("no frame with coefficients: cannot choose a neutral frame")
    score = np.where(usable, np.where(finite, x, 0.0).sum(axis=1) / np.maximum(count, 1), 0.0)
    kernel = np.ones(CALM_WINDOW)
    total = np.convolve(score * usable, kernel, mode="same")
    n = np.convolve(usable.astype(np.float64), kernel, mode="same")
    calm = np.where(usable, total / np.maximum(n, 1), np.inf)
    own = np.where(usable, score, np.inf)
    order = np.lexsort((np.arange(len(c)), own, calm))
    return int(order[0])


def subtract_neutral(coefficients, neutral) -> np.ndarray:
    """``clip((c - n) / (1 - n), 0, 1)`` per channel, with ``n`` limited to ``MAX_NEUTRAL``.

    NaN coefficients stay NaN; channels whose neutral is NaN are returned unchanged.
    """
    c = _coefficients(coefficients)
    n = np.asarray(neutral, np.float64)
    if n.shape != (c.shape[1],):
        raise InputError(f"neutral must have shape ({c.shape[1]},), got {n.shape}")
    known = np.isfinite(n)
    nn = np.minimum(np.where(known, n, 0.0), MAX_NEUTRAL)
    out = np.clip((c - nn) / (1.0 - nn), 0.0, 1.0)     # np.clip keeps NaN
    return np.where(known, out, c)


def apply_expressiveness(coefficients, sliders: dict[str, float]) -> np.ndarray:
    """Scale each region's channels by its slider (missing regions: 1), clipped to [0, 1]."""
    c = _coefficients(coefficients)
    unknown = sorted(set(sliders) - set(REGION_NAMES))
    if unknown:
        raise InputError(f"unknown expressiveness region(s) {unknown}; regions are {list(REGION_NAMES)}")
    scale = np.ones(len(ARKIT_52))
    for region, value in sliders.items():
        value = float(value)
        if not np.isfinite(value) or value < 0:
            raise InputError(f"expressiveness for {region!r} must be a finite number >= 0, got {value}")
        scale[[REGIONS[n] == region for n in ARKIT_52]] = value
    return np.clip(c * scale, 0.0, 1.0)
