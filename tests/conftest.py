"""Shared pytest fixtures: the ``mimic`` package import, ../shared data and the built models.

Tests that need ../shared skip with a clear reason when it is absent, but fail when CI=true
(CI always has it, so a skip there would hide a broken test).
"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

from support import ROOT, SHARED, need

sys.path.insert(0, str(ROOT))
import _package  # noqa: E402

_package.ensure()


@pytest.fixture(scope="session")
def shared_data() -> Path:
    return need(SHARED, "../shared/data is needed for real-media tests")


@pytest.fixture(scope="session")
def characters(shared_data) -> Path:
    return need(shared_data / "characters", "the shared test characters")


@pytest.fixture(scope="session")
def media(shared_data) -> Path:
    return need(shared_data / "media", "the shared test media")


@pytest.fixture(scope="session")
def models_dir() -> Path:
    d = ROOT / "models"
    if not (d / "face_landmarks_detector.onnx").exists():
        pytest.fail("models/ is not built: run the set-up command (training/build_models.py)")
    return d


@pytest.fixture(scope="session")
def obama_tracks(media, models_dir):
    from mimic.addon import track_video
    return track_video(media / "obama.mp4")


@pytest.fixture(scope="session")
def hamilton_tracks(media, models_dir):
    from mimic.addon import track_video
    return track_video(media / "short_hamilton_clip.mp4")
