"""Coefficient estimators: face observation → 52 ARKit coefficients, selectable by name.

An estimator turns one tracked face in one frame (landmarks, ROI, image) into a (52,) float32
array in ``arkit.ARKIT_52`` order, NaN for channels it does not produce. ``refine_track`` lets
an estimator revisit a finished track (e.g. estimate the actor's identity once per track).
New estimators register with ``@register("name")``; the CLI flag, UI enum and API share the list.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ...errors import InputError
from ..roi import Roi


@dataclass
class FaceObservation:
    image: np.ndarray       # the full BGR frame
    landmarks: np.ndarray   # (478, 3) image space
    roi: Roi


class Estimator:
    name = "base"
    description = ""
    produces: np.ndarray     # (52,) bool

    def estimate(self, face: FaceObservation) -> np.ndarray:
        raise NotImplementedError

    def refine_track(self, coefficients: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
        """Called once per finished track; return the (possibly revised) (K, 52) coefficients."""
        return coefficients


_REGISTRY: dict[str, Callable[[], Estimator]] = {}
DEFAULT = "mediapipe"


def register(name: str):
    def deco(factory):
        _REGISTRY[name] = factory
        return factory
    return deco


def names() -> list[str]:
    _load_builtin()
    return sorted(_REGISTRY)


def create(name: str | None = None) -> Estimator:
    _load_builtin()
    name = name or DEFAULT
    if name not in _REGISTRY:
        raise InputError(f"unknown estimator '{name}' (available: {', '.join(sorted(_REGISTRY))})")
    return _REGISTRY[name]()


def _load_builtin() -> None:
    from . import mediapipe, mimic  # noqa: F401  (register themselves)
