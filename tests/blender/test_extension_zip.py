"""The installable extension, as an animator gets it: build the zips, install linux-x64 into a bare Blender.

* ``cli.py build`` (Blender's own ``blender_ext.py build --split-platforms`` + ``validate``) writes one zip
  per platform holding the package, the built models and their cards, that platform's onnxruntime and
  opencv wheels (never numpy) and nothing dev-only;
* the linux-x64 zip installs with ``bpy.ops.extensions.package_install_files`` into a temporary user
  extensions repo of a Python that holds only bpy 4.5.15 and its numpy (``.venv-bpy-only/``, made by
  setup.sh), so cv2 and onnxruntime can only come from the zip's wheels; the extension is enabled,
  imports as ``bl_ext.user_default.mimic``, tracks the one face in scikit-image's astronaut, its
  operators (if any) run, and disabling it leaves no classes, operators, handlers or properties behind;
* missing models or wheels make ``cli.py build`` exit 2 with "run setup.sh first";
* the shipped modules use relative imports only (inside Blender the package is ``bl_ext.<repo>.mimic``).

Missing built models / wheels / .venv-bpy-only skip locally and fail under CI=true.
"""
from __future__ import annotations

import ast
import json
import os
import platform
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

from mimic.addon.dev import packaging

ROOT = Path(__file__).resolve().parents[2]
BPY_ONLY = ROOT / ".venv-bpy-only" / "bin" / "python"
ASTRONAUT = ROOT / ".venv" / "lib" / "python3.11" / "site-packages" / "skimage" / "data" / "astronaut.png"
PKG = "bl_ext.user_default.mimic"
SHIPPED = ["__init__.py", "addon", "operators", "panels"]  # package code loaded inside Blender


def _require(ok: bool, message: str) -> None:
    if ok:
        return
    if os.environ.get("CI") == "true":
        pytest.fail(message + " (required when CI=true)")
    pytest.skip(message)


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> dict[str, Path]:
    """All platform zips, built fresh into a temporary folder (about 12 s on 2 cores)."""
    try:
        packaging.check_inputs(ROOT)
    except packaging.BuildError as exc:
        _require(False, f"cannot build the extension: {exc}")
    out = tmp_path_factory.mktemp("dist")
    t0 = time.perf_counter()
    zips = packaging.build(out, log=print)
    print(f"[timing] build of {len(zips)} zips: {time.perf_counter() - t0:.1f} s")
    return {z.platform: z.path for z in zips}


def test_zips_hold_package_models_and_their_wheels(built):
    manifest = packaging.read_manifest(ROOT)
    assert sorted(built) == sorted(manifest["platforms"])
    models = json.loads((ROOT / "models" / "manifest.json").read_text())
    cards = sorted(p.name for p in (ROOT / "models").glob("*.md"))
    for plat, path in built.items():
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            shipped_manifest = zf.read("blender_manifest.toml").decode()
        assert path.name == f"mimic-{manifest['version']}-{plat.replace('-', '_')}.zip"
        for info in models.values():
            assert f"models/{info['file']}" in names, (plat, info["file"])
        for card in cards:
            assert f"models/{card}" in names, (plat, card)
        assert {"__init__.py", "addon/runtime.py", "operators/__init__.py", "panels/__init__.py"} <= names
        wheels = sorted(n for n in names if n.endswith(".whl"))
        expected = sorted(w.removeprefix("./") for w in manifest["wheels"] if _wheel_platform(w) == plat)
        assert wheels == expected, (plat, wheels)
        assert not [n for n in names if n.split("/")[0] in ("training", "tests", "docs", ".ci", ".venv", ".cache")]
        assert not [n for n in names if n.startswith("addon/dev/")], "dev-only tools shipped"
        assert not [n for n in names if n.endswith((".pyc", ".sh")) or "__pycache__" in n]
        assert f'platforms = ["{plat}"]' in shipped_manifest  # blender_ext.py's [build.generated] section
        print(f"[size] {path.name}: {path.stat().st_size / 1e6:.1f} MB, {len(names)} files")


def _wheel_platform(wheel: str) -> str:
    tag = wheel.rsplit("-", 1)[1].removesuffix(".whl")
    if "manylinux" in tag:
        return "linux-x64"
    if tag.startswith("win_amd64"):
        return "windows-x64"
    return "macos-arm64" if tag.endswith("arm64") else "macos-x64"


CHILD = r'''
import json, os, sys, time, traceback

def _die(*exc_info):  # the bpy module can deadlock in its exit handlers after an error: leave at once
    traceback.print_exception(*exc_info)
    sys.stderr.flush()
    os._exit(1)

sys.excepthook = _die
zip_path, image, result_path = sys.argv[1:4]
PKG = "bl_ext.user_default.mimic"
t = {}
t0 = time.perf_counter()
import bpy, addon_utils
t["import_bpy"] = time.perf_counter() - t0
ext_root = bpy.utils.user_resource("EXTENSIONS")
assert ext_root.startswith(os.environ["BLENDER_USER_RESOURCES"]), ext_root
for name in ("cv2", "onnxruntime"):          # only the extension's wheels may provide these
    try:
        __import__(name)
    except ImportError:
        pass
    else:
        raise AssertionError(f"{name} importable before installing: {sys.modules[name].__file__}")

def snapshot():
    handlers = {n: [getattr(f, "__module__", "") + "." + getattr(f, "__qualname__", repr(f))
                    for f in getattr(bpy.app.handlers, n)]
                for n in dir(bpy.app.handlers) if isinstance(getattr(bpy.app.handlers, n), list)}
    props = {T.__name__: sorted(p.identifier for p in T.bl_rna.properties)
             for T in (bpy.types.Scene, bpy.types.WindowManager, bpy.types.Object)}
    return {"types": sorted(n for n in dir(bpy.types) if n.lower().startswith("mimic")),
            "ops": sorted(dir(bpy.ops.mimic)), "handlers": handlers, "props": props}

before = snapshot()
t0 = time.perf_counter()
res = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
t["install"] = time.perf_counter() - t0
assert res == {"FINISHED"}, res
assert addon_utils.check(PKG) == (True, True), addon_utils.check(PKG)
assert PKG in bpy.context.preferences.addons
import importlib
mimic = importlib.import_module(PKG)
ext_dir = os.path.join(ext_root, "user_default", "mimic")
assert os.path.dirname(mimic.__file__) == ext_dir, mimic.__file__
site = os.path.join(ext_root, ".local", "lib", "python%d.%d" % sys.version_info[:2], "site-packages")
import cv2, numpy, onnxruntime
for mod in (cv2, onnxruntime):
    assert mod.__file__.startswith(site + os.sep), (mod.__name__, mod.__file__)
assert not numpy.__file__.startswith(ext_root), numpy.__file__        # Blender's own numpy
core = importlib.import_module(PKG + ".addon")
runtime = importlib.import_module(PKG + ".addon.runtime")
assert runtime.MODELS_DIR.resolve() == (__import__("pathlib").Path(ext_dir) / "models").resolve(), runtime.MODELS_DIR
classes = [*importlib.import_module(PKG + ".operators").CLASSES, *importlib.import_module(PKG + ".panels").CLASSES]
assert all(c.is_registered for c in classes), [c for c in classes if not c.is_registered]   # register() ran

t0 = time.perf_counter()
tracks = core.track_video(image)
t["track_image"] = time.perf_counter() - t0
assert len(tracks.tracks) == 1, len(tracks.tracks)
main = tracks.main_track()
coeffs = main.coefficients
assert coeffs.shape[1] == 52 and numpy.isfinite(coeffs[0]).sum() >= 50, coeffs.shape

ops_run = {}
for name in sorted(dir(bpy.ops.mimic)):      # every Mimic operator: runs with defaults or refuses cleanly
    op = getattr(bpy.ops.mimic, name)
    if not op.poll():
        ops_run[name] = "poll=False"
        continue
    try:
        ops_run[name] = sorted(op("EXEC_DEFAULT"))
    except RuntimeError as exc:               # an operator's error report; a Python traceback is a bug
        assert "Traceback" not in str(exc), (name, str(exc))
        ops_run[name] = "refused: " + str(exc).strip().splitlines()[-1]
api = getattr(mimic, "api", None)            # the Python API module, if the package offers one

t0 = time.perf_counter()
for cycle in range(2):                       # disable, re-enable, disable: users toggle add-ons
    bpy.ops.preferences.addon_disable(module=PKG)
    assert addon_utils.check(PKG)[1] is False
    if cycle == 0:
        bpy.ops.preferences.addon_enable(module=PKG)
        assert addon_utils.check(PKG)[1] is True
t["disable"] = time.perf_counter() - t0
after = snapshot()
leftovers = {k: after[k] for k in ("types", "ops") if after[k] != before[k]}
for n, fns in after["handlers"].items():
    new = [f for f in fns if f not in before["handlers"].get(n, []) and ("mimic" in f.lower())]
    if new:
        leftovers["handler " + n] = new
for T, ids in after["props"].items():
    new = sorted(set(ids) - set(before["props"][T]))
    if new:
        leftovers["props " + T] = new
assert not leftovers, leftovers
assert not [c for c in classes if c.is_registered]
json.dump({"timings": t, "faces": len(tracks.tracks), "operators": ops_run, "api": api is not None,
           "cv2": cv2.__version__, "onnxruntime": onnxruntime.__version__, "numpy": numpy.__version__,
           "cv2_file": cv2.__file__, "ort_file": onnxruntime.__file__, "bpy": bpy.app.version_string},
          open(result_path, "w"))
sys.stdout.flush()
sys.stderr.flush()
os._exit(0)
'''


def _child_env(tmp: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("PYTHON", "BLENDER_", "MIMIC_", "VIRTUAL_ENV", "LD_LIBRARY_PATH"))}
    (tmp / "home").mkdir()
    env.update(HOME=str(tmp / "home"), BLENDER_USER_RESOURCES=str(tmp / "blender_user"),
               PYTHONNOUSERSITE="1", PYTHONDONTWRITEBYTECODE="1")
    return env


def test_install_enable_use_disable_in_bare_blender(built, tmp_path):
    _require(platform.system() == "Linux" and platform.machine() == "x86_64",
             "the install test installs the linux-x64 zip and needs a linux x86_64 machine")
    _require(BPY_ONLY.exists(), f"{BPY_ONLY} not found: setup.sh creates it (a Python with only bpy and numpy)")
    _require(ASTRONAUT.exists(), f"{ASTRONAUT} not found: scikit-image is in requirements.txt")
    image = tmp_path / "astronaut.png"
    shutil.copy(ASTRONAUT, image)
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    result = tmp_path / "result.json"
    t0 = time.perf_counter()
    proc = subprocess.run([str(BPY_ONLY), "-s", str(script), str(built["linux-x64"]), str(image), str(result)],
                          cwd=tmp_path, env=_child_env(tmp_path), capture_output=True, text=True, timeout=180)
    wall = time.perf_counter() - t0
    assert proc.returncode == 0, f"child failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-6000:]}"
    info = json.loads(result.read_text())
    print(f"[timing] child {wall:.1f} s: " + ", ".join(f"{k} {v:.2f} s" for k, v in info["timings"].items()))
    print(f"[child] bpy {info['bpy']}, cv2 {info['cv2']} ({info['cv2_file']}), onnxruntime {info['onnxruntime']}, "
          f"numpy {info['numpy']}; operators: {info['operators'] or 'none registered'}")
    assert info["faces"] == 1
    assert info["cv2"].startswith("4.11.0") and info["onnxruntime"] == "1.23.2"
    installed = tmp_path / "blender_user" / "extensions" / "user_default" / "mimic"
    assert (installed / "models" / "face_landmarks_detector.onnx").exists()
    assert not (installed / "training").exists() and not (installed / "tests").exists()


def test_build_without_models_or_wheels_exits_2(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    for name in ("blender_manifest.toml", "__init__.py"):
        shutil.copy(ROOT / name, src / name)

    def run() -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, str(ROOT / "cli.py"), "build", "--source-dir", str(src),
                               "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=120)

    proc = run()
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert last.startswith("error: ") and "models" in last and last.endswith("run setup.sh first"), last
    shutil.copytree(ROOT / "models", src / "models")
    _require((src / "models" / "manifest.json").exists(), "models/ is not built: run setup.sh")
    proc = run()
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 2 and "wheel" in last and last.endswith("run setup.sh first"), proc.stderr
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


def _absolute_mimic_imports(path: Path) -> list[str]:
    bad = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) in
              ("import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant)):
            names = [str(node.args[0].value)]
        bad += [f"{path.relative_to(ROOT)}:{node.lineno}: {n}" for n in names if n == "mimic" or n.startswith("mimic.")]
    return bad


def test_shipped_code_uses_relative_imports():
    """Inside Blender the package is ``bl_ext.<repo>.mimic``: ``import mimic...`` would not find it."""
    files = []
    for entry in SHIPPED:
        p = ROOT / entry
        files += [p] if p.is_file() else sorted(p.rglob("*.py"))
    bad = [hit for f in files for hit in _absolute_mimic_imports(f)]
    assert not bad, "absolute mimic imports in shipped code (use relative imports):\n" + "\n".join(bad)
