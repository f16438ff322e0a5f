"""Domain B of the ``cyclegan`` method: a character's poses as position maps (bpy layer, issue 10).

``character_set`` evaluates the character through the depsgraph at pose-library style samples (the
neutral, each control alone at 0.25 / 0.5 / 0.75 / 1 of its range and sparse random mixtures of 2-4
controls within their slider ranges: ``exprgen.library.sample_poses``), reads the evaluated meshes
in bulk and encodes them with the position-map codec (``addon/methods/cyclegan/posmap.py``, laid out
for the shape keys at full strength). It also returns what inference needs beside the network: the
codec's arrays, each control's displacement at full strength (the basis the predicted mesh is
projected onto) and the landmark vertices of the character's pose library (the landmark loss's and
the benchmark's points). Every control value is restored afterwards (``character_analysis``).
"""
from __future__ import annotations

import numpy as np

from ..addon.errors import InputError
from ..addon.methods.cyclegan.posmap import PositionMap
from ..addon.methods.exprgen import library as lib
from ..addon.retarget.character import BONE
from . import character_analysis as ca
from . import posmap_io


def character_set(obj, character, size: int = 64, samples: int = 1000, cache_dir=None, landmarks=None,
                  seed: int = 0, progress=None) -> dict:
    """Arrays of the character's domain B (``maps`` (P, S, S, 3) float32, ``pose_values`` (P, C)), its codec
    (``PositionMap.arrays``), ``basis`` (C, V, 3) displacement of each control from its neutral to
    its maximum (per unit of value), ``keys`` / ``ranges`` of the controls and ``landmark_ids`` (20,)."""
    from .api import pose_library
    controls = [c for c in ca.expression_controls(character) if c.kind != BONE]   # its basis: shape keys, properties
    if not controls:
        raise InputError(f"'{obj.name}' has no shape keys or custom properties: the cyclegan method "
                         f"projects its meshes onto them")
    library, _ = pose_library(obj, character, cache_dir=cache_dir, landmarks=landmarks, samples=0,
                              progress=progress)
    if (library.landmark_ids < 0).all():
        raise InputError(f"no landmarks for '{obj.name}' (give --landmarks {obj.name}=FILE.json; "
                         f"cli.py character landmarks writes one)")
    values = lib.sample_poses(controls, int(samples), seed)
    positions = ca.evaluate_poses(obj, controls, values, progress=progress)
    mesh = posmap_io.neutral_arrays(obj)
    if positions.shape[1] != len(mesh.positions):
        raise InputError(f"'{obj.name}': the evaluated mesh changes its vertex count with its controls")
    _, key_poses = posmap_io.shape_key_poses(obj)
    codec = PositionMap(mesh, size, poses=key_poses if len(key_poses) else None)
    maps = np.stack([codec.encode(p) for p in positions]).astype(np.float32)
    lo = np.array([min(c.minimum, c.maximum) for c in controls], np.float64)
    hi = np.array([max(c.minimum, c.maximum) for c in controls], np.float64)
    unit = np.where(np.abs(hi) > 1e-9, hi, lo)                  # each control at its far end
    ends = np.diag(unit).astype(np.float32)
    basis = ca.evaluate_poses(obj, controls, ends) - positions[0][None]
    basis = basis / unit[:, None, None]
    return {"maps": maps, "pose_values": values.astype(np.float32), "basis": basis.astype(np.float32),
            "keys": np.array([c.key for c in controls], dtype=str), "ranges": np.stack([lo, hi], 1),
            "landmark_ids": np.asarray(library.landmark_ids, np.int32),
            "character": np.str_(obj.name), **codec.arrays()}


def human_set(tracks_list, size: int = 64, face=None) -> dict:
    """Domain A from tracked clips (``Tracks``, one per video): the main person's (or ``face``'s)
    aligned crops, their ``signals`` and where each came from."""
    from ..addon.methods.cyclegan import crops as C
    crops, sigs, video, frames = [], [], [], []
    for i, tracks in enumerate(tracks_list):
        if not tracks.tracks:
            raise InputError(f"no face found in {tracks.source}")
        track = tracks.face_track(face)
        ok = np.isfinite(track.landmarks).all((1, 2))
        fr, cr = C.track_crops(tracks, track, size)
        crops.append(cr)
        sigs.append(C.signals(track.landmarks[ok]))
        video += [i] * len(fr)
        frames.append(fr)
    pos, neg = C.ict_spans()
    return {"crops": np.concatenate(crops), "signals": np.concatenate(sigs).astype(np.float32),
            "video": np.array(video, np.int32), "frames": np.concatenate(frames).astype(np.int32),
            "videos": np.array([str(t.source) for t in tracks_list], dtype=str),
            "human_spans": np.stack([pos, neg]).astype(np.float32)}


def trainer_python() -> str:
    """A Python with torch for the training subprocess: ``$MIMIC_TORCH_PYTHON``, else the checkout's
    ``.venv``, else this one (the bpy module in a development venv)."""
    import os
    import sys
    from pathlib import Path
    env = os.environ.get("MIMIC_TORCH_PYTHON")
    if env:
        return env
    venv = Path(__file__).resolve().parents[1] / ".venv" / "bin" / "python"
    return str(venv) if venv.exists() else sys.executable


def trainer_module():
    """The checkout root holding ``training/cyclegan/train.py``; InputError in an installed extension."""
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    if not (root / "training" / "cyclegan" / "train.py").is_file():
        raise InputError("training a cyclegan model needs the development checkout (training/cyclegan/ is not "
                         "part of the installed extension) and a Python with torch")
    return root


def write_training_data(path, character: dict, human: dict, blend: str = "") -> None:
    """Both domains in one .npz (atomically) for ``training/cyclegan/train.py``."""
    from ..addon.io import atomic
    with atomic.atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **character, **human, blend=np.str_(blend))


def check_training(size: int, minutes: float, size_name: str = "--size", minutes_name: str = "--minutes") -> None:
    """The settings a CPU training takes: maps of 64-128 px and a positive, finite budget (InputError
    naming the setting as the caller calls it)."""
    import math
    if not 64 <= size <= 128:
        raise InputError(f"{size_name} must lie in 64-128 px for training on a CPU, got {size}")
    if not (math.isfinite(minutes) and minutes > 0):
        raise InputError(f"{minutes_name} must be a positive number, got {minutes}")


def trainer_command(data, out, minutes: float, restart: bool = False, steps: int = 0, extra=()) -> tuple[list, str]:
    """(argv, working folder) of the trainer subprocess (SIGTERM stops it early; it still exports the best)."""
    root = trainer_module()
    cmd = [trainer_python(), "-m", "training.cyclegan.train", "--data", str(data), "--out", str(out),
           "--minutes", f"{float(minutes):g}", *(["--restart"] if restart else []),
           *(["--steps", str(int(steps))] if steps else []), *extra]
    return cmd, str(root)


def run_trainer(data, out, minutes: float, restart: bool = False, steps: int = 0, extra=()) -> int:
    """Run the trainer as a subprocess (its progress lines go to this process's stderr); its exit code."""
    import subprocess
    cmd, cwd = trainer_command(data, out, minutes, restart, steps, extra)
    return subprocess.run(cmd, cwd=cwd).returncode
