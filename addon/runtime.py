"""Loading the bundled models: one onnxruntime session per model per process.

Models live in ``models/`` beside the add-on package; ``models/manifest.json`` (written by the
build) records each file's sha256, which is checked once when the model is first opened. Models
the project trains itself are committed under ``models/trained/`` (opened as ``load("trained/NAME")``)
with a ``NAME.json`` beside each whose ``sha256`` is checked the same way.
Thread count is configurable (``set_threads``) because the tracker overlaps decoding with
inference and usually wants one intra-op thread per session.
"""
from __future__ import annotations

import hashlib
import json
import os
import threading
from pathlib import Path

import numpy as np

from .errors import ModelError

MODELS_DIR = Path(os.environ.get("MIMIC_MODELS_DIR", Path(__file__).resolve().parent.parent / "models"))

_sessions: dict[tuple[str, int], "Model"] = {}
_lock = threading.Lock()
_threads = 1


def set_threads(n: int) -> None:
    """Intra-op threads for sessions opened from now on (1 is fastest when decoding runs in parallel)."""
    global _threads
    _threads = max(1, int(n))


def model_path(name: str) -> Path:
    return MODELS_DIR / f"{name}.onnx"


def expected_sha256(name: str) -> str | None:
    """The recorded sha256 of a model: its ``manifest.json`` entry, else the ``sha256`` of the JSON
    beside a committed model (``models/trained/NAME.json``)."""
    expected = _manifest().get(name, {}).get("sha256")
    if expected:
        return expected
    sidecar = model_path(name).with_suffix(".json")
    if sidecar.exists():
        return json.loads(sidecar.read_text()).get("sha256")
    return None


def _manifest() -> dict:
    path = MODELS_DIR / "manifest.json"
    if not path.exists():
        return {}
    return json.loads(path.read_text())


class Model:
    """A thin wrapper over an onnxruntime session with named inputs and ordered outputs."""

    def __init__(self, path: Path, threads: int = 1):
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        opts.log_severity_level = 3
        self.path = path
        self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        self.input_names = [i.name for i in self.session.get_inputs()]
        self.output_names = [o.name for o in self.session.get_outputs()]

    def __call__(self, *arrays: np.ndarray) -> list[np.ndarray]:
        feed = {n: np.ascontiguousarray(a, dtype=np.float32) for n, a in zip(self.input_names, arrays)}
        return self.session.run(None, feed)


def load(name: str, threads: int | None = None) -> Model:
    """Open (once per process) the bundled model ``models/<name>.onnx``, checking its recorded hash."""
    threads = _threads if threads is None else threads
    key = (name, threads)
    with _lock:
        model = _sessions.get(key)
        if model is None:
            path = model_path(name)
            if not path.exists():
                raise ModelError(f"model '{name}' is missing ({path}); run the set-up command to build the models")
            expected = expected_sha256(name)
            if expected:
                digest = hashlib.sha256(path.read_bytes()).hexdigest()
                if digest != expected:
                    raise ModelError(f"model '{name}' does not match its recorded sha256; rebuild the models")
            model = _sessions[key] = Model(path, threads)
        return model


def data_file(name: str) -> Path:
    """A committed data file ``models/<name>.npz`` (e.g. ``trained/exprgen_human_bank``), checked once
    per process against the ``sha256`` of the ``<name>.json`` written beside it by its build script."""
    path = MODELS_DIR / f"{name}.npz"
    with _lock:
        if name in _checked:
            return path
        if not path.exists():
            raise ModelError(f"data file '{name}' is missing ({path})")
        sidecar = path.with_suffix(".json")
        if sidecar.exists():
            expected = json.loads(sidecar.read_text()).get("sha256")
            if expected and hashlib.sha256(path.read_bytes()).hexdigest() != expected:
                raise ModelError(f"data file '{name}' does not match its recorded sha256 ({sidecar})")
        _checked.add(name)
    return path


_checked: set[str] = set()
