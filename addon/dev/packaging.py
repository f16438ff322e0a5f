"""Build the installable extension zips with Blender's own extension tool (``python cli.py build``).

``blender_ext.py`` ships inside the bpy wheel (``bpy/<ver>/scripts/addons_core/bl_pkg/cli/``) and in
every Blender >= 4.2 (``blender --command extension build`` is the same code). It is run in a
subprocess with this Python; nothing here imports bpy. Before building, the inputs the zip needs
are checked: the built models (``models/manifest.json`` and every file it lists, with its sha256)
and the wheels ``blender_manifest.toml`` names; a missing one is a ``BuildError`` telling the
user to run the set-up command. After building, each zip is validated with ``blender_ext.py
validate`` and its contents are checked (models in, dev-only folders out).
"""
from __future__ import annotations

import glob
import hashlib
import importlib.util
import json
import os
import subprocess
import sys
import time
import tomllib
import zipfile
from dataclasses import dataclass
from pathlib import Path

from ..errors import MimicError

ROOT = Path(__file__).resolve().parents[2]
MANIFEST = "blender_manifest.toml"
SETUP_HINT = "run setup.sh first"
# Never inside a zip (dev-only); checked after every build.
FORBIDDEN_PREFIXES = ("training/", "addon/dev/", "tests/", "docs/", ".venv", ".cache/", ".ci/", "dist/", "out/", "shared/",
                      "setup.sh", "requirements.txt", "pytest.ini", ".git")
# What may sit at the top of a zip; anything else (a stray .blend, a scratch folder) stops the build: add it
# here if it is meant to ship, or to [build] paths_exclude_pattern in blender_manifest.toml if not.
SHIPPED_TOP = {"blender_manifest.toml", "__init__.py", "_package.py", "cli.py", "addon", "operators", "panels",
               "models", "presets", "wheels", "LICENSE", "LICENSE.txt", "COPYING"}
# Each platform's zip bundles exactly one of each (numpy is Blender's own and never bundled).
BUNDLED = ("onnxruntime", "opencv_contrib_python_headless")


class BuildError(MimicError):
    """The extension cannot be built: missing inputs, or Blender's tool reported an error."""


@dataclass
class BuiltZip:
    path: Path
    platform: str
    bytes: int
    files: int


def read_manifest(source: Path = ROOT) -> dict:
    path = source / MANIFEST
    if not path.exists():
        raise BuildError(f"{path} not found")
    with open(path, "rb") as fh:
        return tomllib.load(fh)


def find_blender_ext() -> Path:
    """``blender_ext.py``: $MIMIC_BLENDER_EXT, else the copy inside the installed bpy module (not imported)."""
    env = os.environ.get("MIMIC_BLENDER_EXT")
    if env:
        if not Path(env).is_file():
            raise BuildError(f"MIMIC_BLENDER_EXT={env} is not a file")
        return Path(env)
    bpy = sys.modules.get("bpy")  # running inside Blender (blender -b --python cli.py -- build): its own copy
    if bpy is not None and hasattr(bpy, "utils"):
        path = Path(bpy.utils.system_resource("SCRIPTS")) / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"
        if path.is_file():
            return path
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise BuildError("Blender's extension tool not found: install the bpy module (" + SETUP_HINT
                         + ") or set MIMIC_BLENDER_EXT to blender_ext.py")
    hits = []
    for loc in spec.submodule_search_locations:
        hits += glob.glob(os.path.join(loc, "*", "scripts", "addons_core", "bl_pkg", "cli", "blender_ext.py"))
    if not hits:
        raise BuildError("blender_ext.py not found inside the bpy module; set MIMIC_BLENDER_EXT to its path")
    return Path(sorted(hits)[-1])


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def check_inputs(source: Path = ROOT) -> dict:
    """Raise ``BuildError`` unless the built models and every wheel the manifest names are in place."""
    manifest = read_manifest(source)
    models = source / "models"
    model_manifest = models / "manifest.json"
    if not model_manifest.exists():
        raise BuildError(f"the models are not built ({model_manifest} missing): {SETUP_HINT}")
    entries = json.loads(model_manifest.read_text())
    for name, info in entries.items():
        path = models / info["file"]
        if not path.exists():
            raise BuildError(f"model {name} is missing ({path}): {SETUP_HINT}")
        if info.get("sha256") and _sha256(path) != info["sha256"]:
            raise BuildError(f"model {name} does not match models/manifest.json ({path}): {SETUP_HINT}")
    missing = [w for w in manifest.get("wheels", []) if not (source / w).is_file()]
    if missing:
        raise BuildError(f"{len(missing)} bundled wheel(s) missing, e.g. {missing[0]} "
                         f"(training/fetch_wheels.py fetches them): {SETUP_HINT}")
    return manifest


def _run_tool(tool: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(tool), *args], capture_output=True, text=True)


def _tool_error(proc: subprocess.CompletedProcess, what: str) -> BuildError:
    lines = [ln for ln in (proc.stdout + proc.stderr).splitlines() if ln.strip()]
    detail = "; ".join(lines[-3:]) if lines else f"exit code {proc.returncode}"
    return BuildError(f"{what} failed: {detail}")


def check_zip(path: Path, split: bool = True) -> int:
    """Raise ``BuildError`` unless the zip holds the package, the models, its wheels and no dev-only files."""
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
    for required in ("blender_manifest.toml", "__init__.py", "addon/__init__.py", "models/manifest.json",
                     "models/face_geometry.npz", "models/face_landmarks_detector.onnx"):
        if required not in names:
            raise BuildError(f"{path.name} lacks {required}")
    bad = [n for n in names if n.startswith(FORBIDDEN_PREFIXES) or "__pycache__/" in n or n.endswith(".pyc")]
    if bad:
        raise BuildError(f"{path.name} holds dev-only files, e.g. {bad[0]}")
    stray = sorted({n.split("/")[0] for n in names} - SHIPPED_TOP)
    if stray:
        raise BuildError(f"{path.name} holds unexpected top-level entries {stray}: exclude them in "
                         f"blender_manifest.toml [build] paths_exclude_pattern or list them in packaging.SHIPPED_TOP")
    wheels = [Path(n).name for n in names if n.endswith(".whl")]
    for dist in BUNDLED:
        count = sum(w.startswith(dist + "-") for w in wheels)
        if count < 1 or (split and count != 1):
            raise BuildError(f"{path.name} holds {count} {dist} wheel(s)")
    if any(w.startswith("numpy-") for w in wheels):
        raise BuildError(f"{path.name} bundles numpy; Blender's own must be used")
    return len(names)


def build(out_dir: Path, *, source: Path = ROOT, split: bool = True, log=None) -> list[BuiltZip]:
    """Validate the manifest, build one zip per platform (``mimic-<version>-<platform>.zip``), check each.

    ``split=False`` builds one ``mimic-<version>.zip`` holding every platform's wheels.
    """
    def say(msg: str) -> None:
        if log:
            log(msg)

    t0 = time.perf_counter()
    manifest = check_inputs(source)
    tool = find_blender_ext()
    proc = _run_tool(tool, "validate", str(source))
    if proc.returncode != 0:
        raise _tool_error(proc, "blender_ext.py validate")
    say(f"validated {source / MANIFEST} with {tool}")
    out_dir = Path(out_dir).resolve()
    try:
        out_dir.mkdir(parents=True, exist_ok=True)  # blender_ext.py does not create it
    except OSError as exc:
        raise BuildError(f"cannot create {out_dir}: {exc.strerror or exc}") from None
    args = ["build", "--source-dir", str(source), "--output-dir", str(out_dir)]
    if split:
        args.append("--split-platforms")
    proc = _run_tool(tool, *args)
    if proc.returncode != 0:
        raise _tool_error(proc, "blender_ext.py build")
    stem = f"{manifest['id']}-{manifest['version']}"
    built = []
    for platform in (manifest.get("platforms", []) if split else [""]):
        # blender_ext.py names split zips with the platform's "-" turned into "_" (linux-x64 -> linux_x64)
        path = out_dir / (f"{stem}-{platform.replace('-', '_')}.zip" if platform else f"{stem}.zip")
        if not path.exists():
            raise BuildError(f"blender_ext.py build did not write {path}")
        proc = _run_tool(tool, "validate", str(path))
        if proc.returncode != 0:
            raise _tool_error(proc, f"blender_ext.py validate {path.name}")
        files = check_zip(path, split)
        built.append(BuiltZip(path, platform or "all", path.stat().st_size, files))
        say(f"built {path} ({path.stat().st_size / 1e6:.1f} MB, {files} files, validated)")
    say(f"build done in {time.perf_counter() - t0:.1f} s")
    return built
