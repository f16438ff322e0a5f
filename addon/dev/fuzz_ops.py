"""The ``operators`` entry point of the bad-input corpus: the sidebar's ``mimic.*`` operators in real bpy.

``add_cases(b, ...)`` declares the cases (``Case.entry == "operators"``, ``Case.op`` says how: the
operator, its properties, the .blend to open, a few lines of set-up Python, how it is called);
``run_chunk(cases)`` runs a list of them in one Blender (bpy module) child process, ``worker``
being that process: the add-on registered once, the file reset between cases (an empty home file
or the case's small .blend), the scene snapshot and the inputs hashed before and after each call.

A case is called the way a script or the bpy module calls it (``bpy.ops.mimic.X('EXEC_DEFAULT',
...)``: the bpy module has no event loop, an INVOKE call runs ``execute``), or, for ``mode ==
"modal"``, the way tests/blender drives a modal operator: ``invoke`` then TIMER events to ``modal``
on a stand-in operator instance (``FakeOperator``) until it ends. Its outcome is FINISHED,
CANCELLED, POLL (the poll refused: the button is greyed out, its tooltip says why) or CRASH (a
Python exception escaped: Blender printed a traceback and ``bpy.ops`` raised it as RuntimeError).

``judge_op`` (bpy-free) says what is wrong: a traceback anywhere in the output, an outcome the case
does not allow, a refusal that reports nothing or does not name the problem (``Case.message``), a
FINISHED with an error report, a changed input file, an output left behind by a failure
(``Case.absent``), a scene changed by a refusal (objects, actions, keys, shape-key values, custom
properties, the Mimic settings and tracks, ... : ``snapshot``). Results map onto the corpus's exit
codes: FINISHED 0, CANCELLED / POLL 2, CRASH 1.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback
import types
from pathlib import Path

OP_TIMEOUT = 60                  # seconds per operator case
OUTCOME_CODE = {"FINISHED": 0, "CANCELLED": 2, "POLL": 2, "CRASH": 1}
TRACEBACK = "Traceback (most recent call last)"
REPORT_PREFIXES = (("Error: ", "ERROR"), ("Warning: ", "WARNING"), ("Info: ", "INFO"))


# --------------------------------------------------------------------------- judging (bpy-free)

def diff_snapshots(a: dict, b: dict) -> list[str]:
    """The parts of two ``snapshot`` dicts that differ, named (``objects['Face'].keys`` ...)."""
    out = []
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key), b.get(key)
        if va == vb:
            continue
        if isinstance(va, dict) and isinstance(vb, dict):
            sub = [f"{key}.{k}" if not isinstance(va.get(k), dict) else f"{key}[{k!r}]"
                   for k in sorted(set(va) | set(vb)) if va.get(k) != vb.get(k)]
            out += sub[:4]
        else:
            out.append(key)
    return out


def judge_op(case, outcome: str, reports: list, output: str, before: dict, after: dict,
             snap_before: dict | None, snap_after: dict | None, extra: list | None = None) -> list[str]:
    """What is wrong with one operator call (empty: it passed). ``reports``: (kind, text) pairs."""
    spec = case.op
    problems = []
    if TRACEBACK in output or outcome == "CRASH":
        problems.append("traceback: a Python exception escaped the operator")
    allowed = set()
    for code in case.expect:
        if code == 0:
            allowed.add("FINISHED")
        elif code == 2:
            allowed.add("POLL" if spec.get("poll") else "CANCELLED")
    if outcome not in allowed and outcome != "CRASH":
        problems.append(f"returned {outcome}, expected {' or '.join(sorted(allowed))}"
                        + (f" ({_first(reports)[:120]})" if outcome == "POLL" else ""))
    texts = [t for _, t in reports if t.strip()]
    if outcome in ("CANCELLED", "POLL"):
        if not texts:
            problems.append("refused without reporting why")
        elif case.message and not any(case.message.lower() in t.lower() for t in texts):
            problems.append(f"report lacks {case.message!r}: {_first(reports)[:160]!r}")
    if outcome == "FINISHED":
        errors = [t for k, t in reports if k == "ERROR"]
        if errors:
            problems.append(f"FINISHED with an error report: {errors[0][:160]!r}")
        warn = spec.get("warn", "")
        if warn and not any(k == "WARNING" and warn.lower() in t.lower() for k, t in reports):
            problems.append(f"no warning naming {warn!r}: {reports[-4:]!r}"[:240])
        if case.message and not any(case.message.lower() in t.lower() for t in texts):
            problems.append(f"report lacks {case.message!r}: {_first(reports)[:160]!r}")
    changed = [p for p in before if before[p] != after.get(p)]
    problems += [f"input changed: {p}" for p in changed]
    if outcome != "FINISHED":
        problems += [f"{p} was written although the operator failed" for p in case.absent if os.path.lexists(p)]
    if snap_before is not None and snap_after is not None:
        if outcome != "FINISHED":
            diff = diff_snapshots(snap_before, snap_after)
            if diff:
                problems.append("the scene changed although the operator refused: " + ", ".join(diff[:8]))
        else:
            same = spec.get("same") or []
            diff = [d for d in diff_snapshots({k: snap_before.get(k) for k in same},
                                              {k: snap_after.get(k) for k in same})]
            if diff:
                problems.append("the scene changed where it must not: " + ", ".join(diff[:8]))
    return problems + list(extra or [])


def _first(reports) -> str:
    for kind in ("ERROR", "WARNING", "INFO", "POLL"):
        for k, t in reports:
            if k == kind and t.strip():
                return t
    return ""


# --------------------------------------------------------------------------- running chunks (parent side)

def run_chunk(cases: list, log=None) -> list:
    """Run operator cases in Blender child processes (one per chunk; a crash of Blender itself fails
    the case it was running and a fresh process takes the rest). Returns ``fuzz.Result``s in order."""
    from . import fuzz
    results: dict[str, object] = {}
    todo = [c for c in cases if not c.skip]
    for c in cases:
        if c.skip:
            results[c.id] = fuzz.Result(c.id, c.entry, None, True, True, "", [], 0.0, skipped=c.skip)
    restarts = 0
    with tempfile.TemporaryDirectory(prefix="mimic-fuzz-ops-") as tmp:
        while todo:
            src, dst = Path(tmp) / f"in{restarts}.json", Path(tmp) / f"out{restarts}.jsonl"
            src.write_text(json.dumps([_case_dict(c) for c in todo]))
            code = ("import sys; sys.path.insert(0, sys.argv[1]); import _package; _package.ensure(); "
                    "from mimic.addon.dev import fuzz_ops; fuzz_ops.worker(sys.argv[2], sys.argv[3], sys.argv[4])")
            env = dict(os.environ, PYTHONIOENCODING="utf-8")
            scratch = Path(tmp) / f"scratch{restarts}"     # removed with tmp, even when Blender crashes
            scratch.mkdir()
            proc = subprocess.Popen([sys.executable, "-c", code, str(fuzz.ROOT), str(src), str(dst), str(scratch)],
                                    cwd=fuzz.ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
            try:
                _, err = proc.communicate(timeout=120 + OP_TIMEOUT * len(todo))
            except subprocess.TimeoutExpired:
                proc.kill()
                _, err = proc.communicate()
            done = {}
            if dst.exists():
                for line in dst.read_text().splitlines():
                    with contextlib.suppress(ValueError):
                        r = json.loads(line)
                        done[r["id"]] = fuzz.Result(**r)
            for c in todo:
                if c.id in done:
                    results[c.id] = done[c.id]
                    if log:
                        r = done[c.id]
                        log(f"{'ok  ' if r.ok else 'FAIL'} {c.id} ({r.code}, {r.seconds:.2f} s)"
                            + ("" if r.ok else ": " + "; ".join(r.problems)))
            rest = [c for c in todo if c.id not in done]
            if rest:                     # the process died during rest[0]
                tail = (err or b"").decode("utf-8", "replace").strip().splitlines()[-3:]
                results[rest[0].id] = fuzz.Result(rest[0].id, rest[0].entry, None, False, False, "",
                                                  [f"the Blender process died (exit {proc.returncode}) during "
                                                   f"this case: {' | '.join(tail)[-300:]}"], 0.0)
                rest = rest[1:]
                restarts += 1
                if restarts > 5:
                    for c in rest:
                        results[c.id] = fuzz.Result(c.id, c.entry, None, False, False, "",
                                                    ["not run: the Blender process died too often"], 0.0)
                    rest = []
            todo = rest
    return [results[c.id] for c in cases]


def _case_dict(c) -> dict:
    from dataclasses import asdict
    return asdict(c)


# --------------------------------------------------------------------------- the worker (bpy)

_RETURNS: list = []


def worker(src: str, dst: str, scratch: str) -> None:
    """Run the cases of ``src`` in this (bpy) process, one JSON result per line into ``dst`` (``scratch``:
    a folder for the tracks cache)."""
    from . import fuzz
    cases = [fuzz.Case(**{**c, "expect": tuple(c["expect"]), "needs": tuple(c["needs"])})
             for c in json.loads(Path(src).read_text())]
    import bpy
    from ... import register     # the package's own register (relative: inside Blender it is bl_ext.<repo>.mimic)
    register()
    _wrap_executes()
    with open(dst, "a", encoding="utf-8") as out:
        for case in cases:
            r = _run_one(case, Path(scratch))
            out.write(json.dumps(r.__dict__) + "\n")
            out.flush()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)                   # bpy's own exit (leak report, handlers) is no part of the run


def _wrap_executes() -> None:
    """Record what each mimic operator's ``execute`` returned (``bpy.ops`` raises on an error report,
    losing the return value)."""
    import bpy
    for name in dir(bpy.types):
        if name.startswith("MIMIC_OT_"):
            _wrap(getattr(bpy.types, name))


def _wrap(cls) -> None:
    fn = cls.__dict__.get("execute") or getattr(cls, "execute", None)
    if fn is None or getattr(fn, "_fuzz_wrapped", False):
        return

    def execute(self, context):           # exactly (self, context): Blender reads the argument count
        ret = fn(self, context)
        _RETURNS.append(set(ret) if ret is not None else None)
        return ret
    execute._fuzz_wrapped = True
    cls.execute = execute


class _Alarm(Exception):
    pass


def _alarm(signum, frame):
    raise _Alarm(f"operator case ran over {OP_TIMEOUT} s")


def _run_one(case, scratch: Path):
    from . import fuzz
    t0 = time.perf_counter()
    spec = case.op
    try:
        ns = _reset(spec, scratch)
        if spec.get("py"):
            exec(spec["py"], ns)
    except Exception as exc:                # noqa: BLE001 - the corpus's own set-up failed
        return fuzz.Result(case.id, case.entry, None, False, True, "",
                           [f"set-up failed: {exc!r}"[:300]], round(time.perf_counter() - t0, 3))
    before = fuzz.digest(case.inputs)
    snap0 = snapshot()
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(OP_TIMEOUT)
    try:
        with _capture() as cap:
            try:
                outcome, reports, raised = _call(spec)
            except _Alarm as exc:
                outcome, reports, raised = "TIMEOUT", [], str(exc)
            except Exception:               # noqa: BLE001 - a modal drive raising: the operator's bug
                outcome, reports, raised = "CRASH", [], traceback.format_exc()
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    output = cap.text + "\n" + raised
    reports = reports + _reports_in(cap.stdout)
    after = fuzz.digest(case.inputs)
    snap1 = snapshot()
    extra = [f"ran over {OP_TIMEOUT} s"] if outcome == "TIMEOUT" else []
    if outcome == "FINISHED":
        extra += _after_finished(spec)
    problems = judge_op(case, outcome, reports, output, before, after, snap0, snap1, extra)
    if problems and TRACEBACK in output:
        lines = [ln for ln in output.strip().splitlines() if ln.strip()]
        problems.append("output tail: " + " | ".join(lines[-4:])[-600:])
    last = _first(reports)
    return fuzz.Result(case.id, case.entry, OUTCOME_CODE.get(outcome), not problems, before == after,
                       f"{outcome}: {last}"[:300], problems, round(time.perf_counter() - t0, 3))


def _reset(spec: dict, scratch: Path) -> dict:
    """A fresh Blender file (the case's .blend, or an empty one) and a clean Mimic session; the
    namespace the case's set-up Python runs in."""
    import bpy
    from ...operators import character_ops, state, track_ops
    if bpy.context.object is not None and bpy.context.object.mode != "OBJECT":
        with contextlib.suppress(RuntimeError):
            bpy.ops.object.mode_set(mode="OBJECT")
    with _capture():
        if spec.get("blend"):
            bpy.ops.wm.open_mainfile(filepath=spec["blend"], load_ui=False)
        else:
            bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    state.forget_all()
    character_ops._SESSION.clear()
    track_ops._RUNNING.clear()
    character_ops._RUNNING.clear()
    scene = bpy.context.scene
    cache = scratch / "tracks cache"
    if cache.exists():
        shutil.rmtree(cache, ignore_errors=True)
    scene.mimic.tracks_cache_dir = str(cache)
    return dict(_helpers(scratch), bpy=bpy, scene=scene, state=state, D=bpy.data, scratch=scratch)


def _helpers(scratch: Path) -> dict:
    import bpy
    from ...operators import api, state

    def select(*names, active=None):
        for o in bpy.context.view_layer.objects:
            o.select_set(False)
        for n in names:
            bpy.data.objects[n].select_set(True)
        bpy.context.view_layer.objects.active = bpy.data.objects[active or names[0]] if (active or names) else None

    def target(*names):
        select(*names)
        ret = bpy.ops.mimic.target_add()
        if ret != {"FINISHED"}:
            raise RuntimeError(f"target_add {names}: {ret}")
        return bpy.context.scene.mimic.targets[-1]

    def tracks(path, saved=None, forget=False):
        t = api.load_tracks(path)
        state.remember(bpy.context.scene, t, saved_path=saved if saved is not None else path,
                       key=state.key_for(t.source))
        if forget:
            state.forget_all()
        return t

    def edit(name, verts=()):
        select(name)
        obj = bpy.data.objects[name]
        for seq in (obj.data.polygons, obj.data.edges):
            seq.foreach_set("select", [False] * len(seq))
        for v in obj.data.vertices:
            v.select = v.index in verts
        bpy.ops.object.mode_set(mode="EDIT")
        return obj

    def mesh(name="Face", keys=("jawOpen", "eyeBlinkLeft", "eyeBlinkRight")):
        m = bpy.data.meshes.new(name)
        verts = [(x * 0.1, 0.0, z * 0.1) for z in range(-3, 4) for x in range(-3, 4)]
        faces = [(r * 7 + c, r * 7 + c + 1, (r + 1) * 7 + c + 1, (r + 1) * 7 + c) for r in range(6) for c in range(6)]
        m.from_pydata(verts, [], faces)
        obj = bpy.data.objects.new(name, m)
        bpy.context.scene.collection.objects.link(obj)
        if keys:
            obj.shape_key_add(name="Basis")
            for i, k in enumerate(keys):
                kb = obj.shape_key_add(name=k, from_mix=False)
                for v in kb.data:
                    v.co.z += 0.01 * (i + 1)
        return obj

    def register(cls):
        """Register a class for this case (the checker's own tests); unregistered at the next reset."""
        bpy.utils.register_class(cls)
        _TEMP_CLASSES.append(cls)
        _wrap(cls)
        return cls

    while _TEMP_CLASSES:
        with contextlib.suppress(RuntimeError):
            bpy.utils.unregister_class(_TEMP_CLASSES.pop())
    return {"select": select, "target": target, "tracks": tracks, "edit": edit, "mesh": mesh,
            "register": register}


_TEMP_CLASSES: list = []


@contextlib.contextmanager
def _capture():
    """Everything written to fd 1 and fd 2 (Python and Blender's C code) while inside."""
    import ctypes
    libc = ctypes.CDLL(None)
    cap = types.SimpleNamespace(stdout="", stderr="", text="")
    files = [tempfile.TemporaryFile(), tempfile.TemporaryFile()]
    sys.stdout.flush()
    sys.stderr.flush()
    libc.fflush(None)
    saved = [os.dup(1), os.dup(2)]
    os.dup2(files[0].fileno(), 1)
    os.dup2(files[1].fileno(), 2)
    try:
        yield cap
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        libc.fflush(None)
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved:
            os.close(fd)
        texts = []
        for f in files:
            f.seek(0)
            texts.append(f.read().decode("utf-8", "replace"))
            f.close()
        cap.stdout, cap.stderr = texts
        cap.text = texts[0] + "\n" + texts[1]


def _reports_in(stdout: str) -> list:
    """The reports Blender printed (background mode prints every report as ``Kind: text``)."""
    out = []
    for line in stdout.splitlines():
        for prefix, kind in REPORT_PREFIXES:
            if line.startswith(prefix):
                out.append((kind, line[len(prefix):].strip()))
    return out


def _call(spec: dict):
    """(outcome, reports, raised text) of one operator call."""
    import bpy
    if spec.get("mode") == "modal":
        return _drive_modal(spec)
    module, name = spec["call"].split(".", 1)
    op = getattr(getattr(bpy.ops, module), name)
    _RETURNS.clear()
    try:
        ret = op("EXEC_DEFAULT", **spec.get("props", {}))
    except RuntimeError as exc:
        text = str(exc)
        first = text.strip().splitlines()[0] if text.strip() else ""
        if first.startswith("Operator bpy.ops.") and ".poll()" in first:
            return "POLL", [("POLL", first.split(".poll()", 1)[1].strip())], text
        if TRACEBACK in text:
            return "CRASH", [], text
        ret = _RETURNS[-1] if _RETURNS else {"CANCELLED"}
        return _outcome(ret), [], text
    except (TypeError, ValueError, KeyError, AttributeError) as exc:
        return "REJECTED", [("ERROR", f"bpy refused the call: {exc}")], ""
    return _outcome(ret), [], ""


def _outcome(ret) -> str:
    ret = set(ret or ())
    for name in ("FINISHED", "CANCELLED", "RUNNING_MODAL", "PASS_THROUGH"):
        if name in ret:
            return name
    return repr(sorted(ret))


class FakeOperator:
    """Stands in for the operator instance Blender would make (as tests/blender do): the class's
    methods bound to it, its properties' defaults overridden by ``props``, reports recorded."""

    def __init__(self, cls, props: dict, rna=None):
        self.__dict__["_cls"] = cls
        self.__dict__["reports"] = []
        for p in (rna or cls.bl_rna).properties:
            if p.identifier == "rna_type":
                continue
            with contextlib.suppress(AttributeError, TypeError):
                self.__dict__[p.identifier] = (tuple(p.default_array) if getattr(p, "is_array", False)
                                               else p.default)
        self.__dict__.update(props)

    def report(self, kind, text):
        self.reports.append((next(iter(kind)), str(text)))

    def __getattr__(self, name):
        value = getattr(self._cls, name)
        if isinstance(value, types.FunctionType):
            return types.MethodType(value, self)
        return value


class _WindowManager:
    def __init__(self, wm):
        self.__dict__["_wm"] = wm

    def modal_handler_add(self, op):
        return True

    def __getattr__(self, name):
        return getattr(self._wm, name)


class _Context:
    """``bpy.context`` whose window manager accepts a stand-in operator's modal handler."""

    def __init__(self, ctx):
        self.__dict__["_ctx"] = ctx
        self.__dict__["window_manager"] = _WindowManager(ctx.window_manager)

    def __getattr__(self, name):
        return getattr(self._ctx, name)


def _drive_modal(spec: dict):
    import bpy
    idname = spec["call"]
    module, name = idname.split(".", 1)
    cls = getattr(bpy.types, f"{module.upper()}_OT_{name}")
    op = FakeOperator(cls, spec.get("props", {}), getattr(getattr(bpy.ops, module), name).get_rna_type())
    ctx = _Context(bpy.context)
    if hasattr(cls, "poll") and not cls.poll(ctx):
        return _call({**spec, "mode": "exec"})      # the same poll refuses bpy.ops: its message
    timer = types.SimpleNamespace(type="TIMER", value="NOTHING")
    click = types.SimpleNamespace(type="LEFTMOUSE", value="PRESS")
    ret = cls.invoke(op, ctx, click)
    deadline = time.perf_counter() + OP_TIMEOUT - 5
    while ret & {"RUNNING_MODAL", "PASS_THROUGH"}:
        if time.perf_counter() > deadline:
            if hasattr(cls, "cancel"):
                cls.cancel(op, ctx)
            return "TIMEOUT", op.reports, "the modal operator did not end"
        time.sleep(0.01)
        ret = cls.modal(op, ctx, timer)
    return _outcome(ret), op.reports, ""


def _after_finished(spec: dict) -> list[str]:
    """Checks of what a FINISHED operator made: the file it wrote reads back, the keys are finite."""
    import bpy
    problems = []
    path = spec.get("props", {}).get("filepath", "")
    kind = spec.get("read_back", "")
    try:
        if kind == "mapping":
            from ...addon.methods.arkit.mapping import Mapping
            from ...operators import convert
            from ...operators.properties import active_target
            Mapping.load_preset(path, convert.describe_target(active_target(bpy.context.scene)))
        elif kind == "landmarks":
            from ...addon.methods.exprgen import library as lib
            from ...operators.properties import active_target
            lib.load_landmarks(path, len(active_target(bpy.context.scene).object.data.vertices))
        elif kind == "csv":
            from ...addon.io import livelink
            livelink.read_tracks(path)
        elif kind == "tracks":
            from ...addon.io import tracks as tracks_mod
            saved = bpy.context.scene.mimic.tracked.path
            if saved:
                tracks_mod.load(saved)
    except Exception as exc:                # noqa: BLE001 - any failure to read back is the finding
        problems.append(f"the {kind} file it wrote does not read back: {exc}"[:300])
    for action in bpy.data.actions:
        for fc in _fcurves(action):
            bad = [k.co[1] for k in fc.keyframe_points if not math.isfinite(k.co[1]) or not math.isfinite(k.co[0])]
            if bad:
                problems.append(f"action {action.name!r}: {len(bad)} non-finite keys on {fc.data_path}")
                break
    return problems


def _fcurves(action):
    if getattr(action, "is_action_layered", False) or hasattr(action, "layers"):
        out = [fc for layer in action.layers for strip in layer.strips for bag in strip.channelbags
               for fc in bag.fcurves]
        if out:
            return out
    return list(getattr(action, "fcurves", []) or [])


def snapshot() -> dict:
    """What a refused operator must leave as it was: datablock counts, objects (type, mode, transform,
    custom properties, shape keys and their values, animation), the scene's frames and strips, the
    Mimic settings (targets and their rows, tracked summary, status) and its in-memory session."""
    import bpy
    from ...operators import character_ops, state
    D = bpy.data
    out = {"counts": {k: len(getattr(D, k)) for k in (
        "objects", "meshes", "actions", "images", "collections", "shape_keys", "sounds", "materials", "cameras",
        "armatures", "libraries", "texts", "node_groups", "worlds", "scenes", "curves")}}
    objects = {}
    for o in D.objects:
        d = {"type": o.type, "mode": o.mode, "lib": bool(o.library),
             "loc": [_n(v) for v in (*o.location, *o.rotation_euler, *o.scale)],
             "props": {k: _prop(o[k]) for k in o.keys()}, "anim": _anim(o)}
        data = o.data
        key = getattr(data, "shape_keys", None) if data is not None else None
        if key is not None:
            d["keys"] = [(kb.name, _n(kb.value), kb.mute, _n(kb.slider_min), _n(kb.slider_max))
                         for kb in key.key_blocks]
            d["key_anim"] = _anim(key)
        if o.type == "MESH":
            d["verts"] = len(data.vertices)
            d["sel"] = sum(v.select for v in data.vertices)
        objects[o.name] = d
    out["objects"] = objects
    out["actions"] = {a.name: sum(len(fc.keyframe_points) for fc in _fcurves(a)) for a in D.actions}
    scene = bpy.context.scene
    seq = scene.sequence_editor
    strips = getattr(seq, "strips_all", None) if seq is not None else None
    if strips is None and seq is not None:
        strips = getattr(seq, "sequences_all", ())
    out["scene"] = {"frame": scene.frame_current, "range": [scene.frame_start, scene.frame_end],
                    "fps": [scene.render.fps, round(scene.render.fps_base, 6)],
                    "strips": len(strips) if strips is not None else 0,
                    "active": getattr(bpy.context.view_layer.objects.active, "name", None)}
    s = getattr(scene, "mimic", None)
    if s is not None:
        t = s.tracked
        out["mimic"] = {
            "tracked": [t.source, t.kind, t.frames, t.faces, _n(t.fps), t.estimator, t.path],
            "targets": [[i.name, getattr(i.object, "name", None), i.enabled, i.track_id, i.method,
                         [[r.source, r.target, _n(r.gain), _n(r.offset), r.use_clamp_min, _n(r.clamp_min),
                           r.use_clamp_max, _n(r.clamp_max), r.invert, r.enabled] for r in i.rows]]
                        for i in s.targets],
            "active_target": s.active_target, "calibration_frame": s.calibration_frame,
            "range": [s.use_range, s.range_start, s.range_end], "source": s.source_path, "status": s.status}
    out["session"] = {"tracks": sorted(map(repr, state._CACHE)), "characters": sorted(character_ops._SESSION)}
    return out


def _n(v):
    """A float for comparing snapshots: rounded, NaN and infinities as text (NaN != NaN)."""
    return round(v, 6) if math.isfinite(v) else repr(v)


def _prop(value):
    if hasattr(value, "to_dict"):
        return value.to_dict()
    if hasattr(value, "to_list"):
        return value.to_list()
    return value if isinstance(value, (int, float, str, bool)) else repr(value)


def _anim(idb):
    ad = idb.animation_data
    if ad is None:
        return None
    return [getattr(ad.action, "name", None), [(t.name, len(t.strips)) for t in ad.nla_tracks],
            len(ad.drivers)]


# --------------------------------------------------------------------------- the cases

def add_cases(b, root: Path, good: Path, good_csv: Path, blends: Path) -> None:
    """Declare the operator cases on the builder ``b`` (``fuzz._Builder``), reusing the files the other
    entry points made (Live Link CSVs, tracks files, mapping presets, landmark files) and the .blend
    files of ``make_blends``."""
    from . import fuzz
    folder = root / "operators"
    folder.mkdir(parents=True, exist_ok=True)
    face = blends / "face.blend"
    ro, full = (b.sandbox.readonly, b.sandbox.full) if b.sandbox else (None, None)
    why_ro = "" if ro else (b.sandbox.ro_reason if b.sandbox else "no sandbox")
    mounted_full = full is not None and b.sandbox is not None and not b.sandbox.fsize
    why_full = "" if mounted_full else (
        "a full disk here is RLIMIT_FSIZE on a subprocess, which would fail the whole Blender process"
        if full is not None else (b.sandbox.full_reason if b.sandbox else "no sandbox"))
    side = good.with_name(json.loads(good.read_text())["landmarks_file"])
    good_in = [good, side]

    def op(id, call, props=None, blend=None, py="", inputs=(), expect=(2,), message="", mode="exec", poll=False,
           warn="", absent=(), read_back="", same=(), **kw):
        spec = {"call": call, "props": {k: (str(v) if isinstance(v, Path) else v) for k, v in (props or {}).items()},
                "blend": str(blend) if blend else "", "py": py, "mode": mode, "poll": poll, "warn": warn,
                "read_back": read_back, "same": list(same)}
        ins = [str(p) for p in inputs] + ([str(blend)] if blend else [])
        if mode == "modal" and not id.endswith(" (modal)"):
            id += " (modal)"
        return b.add(f"operators/{call.split('.', 1)[1]}: {id}", "operators", [call], ins, expect=expect,
                     message=message, absent=[str(a) for a in absent], op=spec, **kw)

    def T(path, saved=None, forget=False):       # set-up line: these tracks are the scene's
        return f"tracks({str(path)!r}, saved={None if saved is None else str(saved)!r}, forget={forget})\n"

    # ---- Live Link CSV / tracks file import: the CSV and tracks-file cases of the CLI, through the operator
    for c in list(b.cases):
        if c.entry not in ("csv-import", "tracks-file") or "--tracks" not in c.argv or c.slow:
            continue
        src = c.argv[c.argv.index("--tracks") + 1]
        tail = c.argv[c.argv.index("--report") + 2:] if "--report" in c.argv else []
        props = {"filepath": src}
        if tail:
            if len(tail) == 2 and tail[0] == "--fps" and _finite(tail[1]) and 1e-3 <= float(tail[1]) <= 1000:
                props["fps"] = float(tail[1])
            else:
                continue
        name = c.id.split("/", 1)[1]
        expect, message, warn = IMPORT_OVERRIDES.get(c.id, (c.expect, c.message, ""))
        ins = [i for i in c.inputs if not str(i).endswith(".blend")]
        op(f"{c.entry} {name}", "mimic.import_livelink_csv", props, inputs=ins, expect=expect, message=message,
           warn=warn)
    tiny_csv = _own_copy(good_csv, folder / "prise de vue é 日本 ✓" / "take 1.csv")
    op("unicode and spaces in the path", "mimic.import_livelink_csv", {"filepath": tiny_csv}, inputs=[tiny_csv],
       expect=(0,))
    op("a missing file", "mimic.import_livelink_csv", {"filepath": folder / "gone.csv"}, message="not found")
    op("a folder", "mimic.import_livelink_csv", {"filepath": folder}, inputs=[folder], message="folder")
    op("no file chosen", "mimic.import_livelink_csv", {"filepath": ""}, message="no file chosen")
    fifo = folder / "pipe.csv"
    with contextlib.suppress(OSError, AttributeError):
        os.mkfifo(fifo)
    op("a FIFO named .csv", "mimic.import_livelink_csv", {"filepath": fifo}, message="pipe.csv",
       skip="" if fifo.exists() else "no FIFOs here")
    op("fps 1000 on a take with timecodes", "mimic.import_livelink_csv", {"filepath": good_csv, "fps": 1000.0},
       inputs=[good_csv], expect=(0,))
    op("a linked .blend open, tracks replaced", "mimic.import_livelink_csv", {"filepath": good_csv},
       blend=blends / "linked.blend", py=T(good), inputs=[good_csv, *good_in], expect=(0,))

    # ---- Live Link CSV export
    export = "mimic.export_livelink_csv"
    op("to a folder", export, {"filepath": folder}, py=T(good), inputs=good_in, message="folder")
    op("into a read-only folder", export, {"filepath": (ro or Path("/nonexistent")) / "t.csv"}, py=T(good),
       inputs=good_in, message="cannot write", skip=why_ro)
    op("onto a full disk", export, {"filepath": (full or Path("/nonexistent")) / "t.csv"}, py=T(good),
       inputs=good_in, message="cannot write", skip=why_full, absent=[(full or Path("/nonexistent")) / "t.csv"])
    long_out = b.outs / ("x" * 300 + ".csv")
    op("a name too long", export, {"filepath": long_out}, py=T(good), inputs=good_in, message="cannot write")
    op("under a file", export, {"filepath": good_csv / "t.csv"}, py=T(good), inputs=[*good_in, good_csv],
       message="cannot write")
    own_csv = _own_copy(good_csv, folder / "own export" / "take.csv")
    op("onto the take it exports", export, {"filepath": own_csv}, py=T(own_csv), inputs=[own_csv],
       message="take.csv")
    own = _own_copy(good, folder / "own tracks" / "good.json", side)
    op("onto the tracks file", export, {"filepath": own}, py=T(own), inputs=[own, own.with_name(side.name)],
       message="good.json")
    op("track 99", export, {"filepath": b.out(".csv"), "track": 99}, py=T(good), inputs=good_in, message="99")
    op("nothing tracked", export, {"filepath": b.out(".csv")}, poll=True, message="track")
    op("the tracks file deleted", export, {"filepath": b.out(".csv")},
       py=T(good, saved=folder / "deleted.tracks.json", forget=True), inputs=good_in, poll=True)
    broken = _broken_tracks(folder, good, side)
    op("the tracks file broken on disk", export, {"filepath": b.out(".csv")},
       py=T(good, saved=broken, forget=True), inputs=[broken.parent], message=broken.name)
    out = b.outs / "export é 日本" / "take ✓ 1.csv"
    out.parent.mkdir(parents=True, exist_ok=True)        # the file browser picks an existing folder
    op("unicode and spaces in the path", export, {"filepath": out}, py=T(good), inputs=good_in, expect=(0,),
       read_back="csv", same=("objects", "actions", "mimic"))
    op("a Live Link take", export, {"filepath": b.out(".csv")}, py=T(good_csv), inputs=[good_csv], expect=(0,),
       read_back="csv")

    # ---- mapping presets: save
    save = "mimic.mapping_preset_save"
    rows = "target('Face'); bpy.ops.mimic.automap()\n"
    for label, path, msg, why in (("to a folder", folder, "folder", ""),
                                  ("into a read-only folder", (ro or Path("/nonexistent")) / "m.json", "cannot write",
                                   why_ro),
                                  ("onto a full disk", (full or Path("/nonexistent")) / "m.json", "cannot write",
                                   why_full),
                                  ("a name too long", b.outs / ("m" * 300 + ".json"), "cannot write", ""),
                                  ("under a file", good_csv / "m.json", "cannot write", "")):
        op(label, save, {"filepath": path}, blend=face, py=rows, inputs=[good_csv], message=msg, skip=why,
           absent=[path] if label == "onto a full disk" else [])
    op("unicode and spaces in the path", save, {"filepath": b.outs / "préréglage 日本" / "map ✓ 1.json"},
       blend=face, py=rows, expect=(0,), read_back="mapping", same=("objects", "actions"))
    op("no rows", save, {"filepath": b.out(".json")}, blend=face, py="target('Face')\n", poll=True, message="rows")
    op("the target object deleted", save, {"filepath": b.out(".json")}, blend=face,
       py=rows + "D.objects.remove(D.objects['Face'])\n", poll=True, message="target")
    op("a row with gain NaN", save, {"filepath": b.out(".json")}, blend=face,
       py=rows + "scene.mimic.targets[0].rows[0].gain = float('nan')\n", message="gain")
    op("a row with an empty source and target", save, {"filepath": b.out(".json")}, blend=face,
       py=rows + "r = scene.mimic.targets[0].rows.add(); r.source = ''; r.target = ''\n", expect=(0, 2),
       read_back="mapping")
    op("a row naming a control the object lacks", save, {"filepath": b.out(".json")}, blend=face,
       py=rows + "scene.mimic.targets[0].rows[0].target = 'Face:key_blocks[\"nope\"].value'\n", expect=(0, 2),
       read_back="mapping")

    # ---- mapping presets: load (the CLI's mapping presets, through the operator)
    load = "mimic.mapping_preset_load"
    for c in list(b.cases):
        if c.entry != "mapping" or "--mapping" not in c.argv or c.slow:
            continue
        p = c.argv[c.argv.index("--mapping") + 1]
        blend = c.argv[c.argv.index("--blend") + 1]
        tgt = c.argv[c.argv.index("--target") + 1]
        expect, message, warn = MAPPING_OVERRIDES.get(c.id, (c.expect, c.message, ""))
        op(f"mapping {c.id.split('/', 1)[1]}", load, {"filepath": p}, blend=Path(blend), py=f"target({tgt!r})\n",
           inputs=[p], expect=expect, message=message, warn=warn)
    op("no target", load, {"filepath": b.out(".json")}, poll=True, message="target")
    op("an armature target", load, {"filepath": _preset(folder)}, blend=face, py="target('Rig')\n",
       inputs=[_preset(folder)], expect=(0,), warn="jawOpen")
    op("a target with no shape keys", load, {"filepath": _preset(folder)}, blend=blends / "no shape keys.blend",
       py="target('Face')\n", inputs=[_preset(folder)], expect=(0, 2), warn="")

    # ---- landmark files: load (the CLI's landmark files) and save
    lload, lsave = "mimic.landmarks_load", "mimic.landmarks_save"
    for c in list(b.cases):
        if c.entry != "character" or not c.id.startswith("character/landmarks ") or "--landmarks" not in c.argv \
                or c.slow:
            continue
        arg = c.argv[c.argv.index("--landmarks") + 1]
        if "=" not in arg or c.argv[1] != "prepare":
            continue
        p = arg.split("=", 1)[1]
        op(f"landmark file {c.id.split('/', 1)[1][len('landmarks '):]}", lload, {"filepath": p}, blend=face,
           py="target('Face')\n", inputs=[p], expect=c.expect, message=c.message)
    good_lm = root / "character" / "prepare.json"
    op("a missing file", lload, {"filepath": folder / "gone.json"}, blend=face, py="target('Face')\n",
       message="not found")
    op("a folder", lload, {"filepath": folder}, blend=face, py="target('Face')\n", inputs=[folder], message="folder")
    op("an armature target", lload, {"filepath": good_lm}, blend=face, py="target('Rig')\n", inputs=[good_lm],
       poll=True, message="mesh")
    op("object_name not a target", lload, {"filepath": good_lm, "object_name": "Camera"}, blend=face,
       py="target('Face')\n", inputs=[good_lm], message="Camera")
    op("object_name an armature target", lload, {"filepath": good_lm, "object_name": "Rig"}, blend=face,
       py="target('Face'); target('Rig'); scene.mimic.active_target = 0\n", inputs=[good_lm], message="armature")
    op("a library-override mesh", lload, {"filepath": good_lm}, blend=blends / "override.blend",
       py="target(next(o.name for o in D.objects if o.type == 'MESH'))\n", inputs=[good_lm], expect=(0, 2))
    op("unicode path", lload, {"filepath": _own_copy(good_lm, folder / "repères é 日本" / "visage ✓.json")},
       blend=face, py="target('Face')\n", inputs=[folder / "repères é 日本" / "visage ✓.json"], expect=(0,))
    set_lm = "target('Face'); bpy.ops.mimic.landmarks_load(filepath=%r)\n" % str(good_lm)
    op("no landmarks yet", lsave, {"filepath": b.out(".json")}, blend=face, py="target('Face')\n",
       message="no landmarks", absent=[b.outs / f"o{b.n}.json"])
    op("into a read-only folder", lsave, {"filepath": (ro or Path("/nonexistent")) / "l.json"}, blend=face,
       py=set_lm, inputs=[good_lm], message="cannot write", skip=why_ro)
    op("onto a full disk", lsave, {"filepath": (full or Path("/nonexistent")) / "l.json"}, blend=face,
       py=set_lm, inputs=[good_lm], message="cannot write", skip=why_full,
       absent=[(full or Path("/nonexistent")) / "l.json"])
    op("to a folder", lsave, {"filepath": folder}, blend=face, py=set_lm, inputs=[good_lm], message="folder")
    op("back onto the file it was loaded from", lsave,           # load, edit, save: the user's own file
       {"filepath": _own_copy(good_lm, folder / "own lm" / "lm.json")}, blend=face,
       py="target('Face'); bpy.ops.mimic.landmarks_load(filepath=%r)\n" % str(folder / "own lm" / "lm.json"),
       expect=(0,), read_back="landmarks")
    op("a name too long", lsave, {"filepath": b.outs / ("l" * 300 + ".json")}, blend=face, py=set_lm,
       inputs=[good_lm], message="cannot write")
    op("unicode and spaces in the path", lsave, {"filepath": b.outs / "repères é" / "visage ✓.json"}, blend=face,
       py=set_lm, inputs=[good_lm], expect=(0,), read_back="landmarks", same=("objects", "actions"))
    garbage = "target('Face'); D.objects['Face']['mimic_landmarks'] = %r\n"
    for label, value in (("not JSON", "{not json"), ("a number", 5), ("a JSON list", "[1, 2]"),
                         ("an index out of range", json.dumps({"vertices": {"nose_tip": 10 ** 6}}))):
        op(f"the stored landmarks {label}", lsave, {"filepath": b.out(".json")}, blend=face,
           py=garbage % (value,), message="Face")
    op("stored landmarks not JSON", "mimic.landmarks_show", {}, blend=face, py=garbage % ("{not json",),
       message="mimic_landmarks")
    op("no landmarks yet", "mimic.landmarks_show", {}, blend=face, py="target('Face')\n", message="no landmarks")
    op("nothing stored", "mimic.landmarks_clear", {}, blend=face, py="target('Face')\n", message="no stored")
    op("no armature deforms the target", "mimic.bone_range_add", {"channel": "location[1]"}, blend=face,
       py="target('Face')\n", message="no armature deforms")
    op("nothing tracked", "mimic.cyclegan_train", {"minutes": 0.1}, blend=face, py="target('Face')\n",
       message="nothing tracked")
    op("stored bone ranges not JSON", "mimic.bone_range_add", {"channel": "location[1]"}, blend=face,
       py="target('Face'); D.objects['Face']['mimic_bone_ranges'] = '{not json'\n", message="mimic_bone_ranges")
    op("not in Edit Mode", "mimic.landmark_set", {"landmark": "chin"}, blend=face, py="target('Face')\n",
       poll=True, message="Edit Mode")
    op("no vertex selected", "mimic.landmark_set", {"landmark": "chin"}, blend=face,
       py="target('Face'); edit('Face', ())\n", message="0 selected")
    op("two vertices selected", "mimic.landmark_set", {"landmark": "chin"}, blend=face,
       py="target('Face'); edit('Face', (3, 4))\n", message="2 selected")
    op("stored landmarks not JSON", "mimic.landmark_set", {"landmark": "chin"}, blend=face,
       py=garbage % ("{not json",) + "edit('Face', (3,))\n", message="mimic_landmarks")
    op("a mesh without faces", "mimic.landmarks_find", {}, blend=blends / "odd objects.blend",
       py="target('Empty mesh')\n", expect=(0, 2), message="")

    # ---- tracking (a 3-frame clip; execute runs the job at once, "modal" drives invoke + timer events)
    media = folder / "media"
    media.mkdir(exist_ok=True)
    from ..io.video import write_video
    tiny = media / "tiny clip.avi"
    write_video(tiny, fuzz.frames(3, 96), fps=25, fourcc="MJPG")
    data = tiny.read_bytes()
    vids = {}
    import random
    for name, blob in (("zero length.avi", b""), ("truncated 5%.avi", data[:len(data) // 20]),
                       ("header only.avi", data[:512]), ("random bytes.mp4", random.Random(3).randbytes(8000)),
                       ("notes.mov", b"not a video\n" * 40), ("bit-flipped.avi", fuzz._flip(data, 11, 40))):
        (media / name).write_bytes(blob)
        vids[name] = media / name
    img_folder = media / "frames with a text file named png"
    img_folder.mkdir(exist_ok=True)
    import cv2
    png = cv2.imencode(".png", fuzz.face_image(96))[1].tobytes()
    for i, blob in enumerate((png, b"not an image", png)):
        (img_folder / f"f{i}.png").write_bytes(blob)
    empty_folder = media / "empty folder"
    empty_folder.mkdir(exist_ok=True)
    huge_png = media / "claims 100000x100000.png"
    huge_png.write_bytes(fuzz._patch_png_size(png, 100000, 100000))
    blank = media / "blank.avi"
    write_video(blank, [fuzz.np.full((72, 96, 3), 40 * i, fuzz.np.uint8) for i in range(3)], fps=25, fourcc="MJPG")
    uni = _own_copy(tiny, media / "prise é 日本 (1)" / "plan ✓ 1.avi")

    def track(label, source, expect=(2,), message="", mode="exec", py="", inputs=None, **kw):
        code = f"scene.mimic.source_path = {str(source)!r}\n" + py
        op(label, "mimic.track", {}, py=code,
           inputs=inputs if inputs is not None else ([source] if source and Path(source).exists() else []),
           expect=expect, message=message, mode=mode, **kw)

    for name, p in vids.items():
        track(name, p, (2,) if name != "bit-flipped.avi" else (0, 2), message=name if name != "bit-flipped.avi" else "")
    track("a missing file", media / "gone.mp4", message="not found")
    track("no source chosen", "", poll=True, message="Choose a video")
    track("an empty folder", empty_folder, message="empty folder")
    track("a folder with a text file named png", img_folder, message="f1.png")
    track("an image claiming 100000x100000", huge_png, message=huge_png.name)
    track("a clip with no face", blank, message="No face found")
    track("a FIFO", fifo, message="pipe.csv", inputs=[], skip="" if fifo.exists() else "no FIFOs here")
    track("a relative // path in an unsaved file", "//tiny clip.avi", message="not found")
    track("unicode and spaces in the path", uni, (0,), read_back="tracks")
    track("the tracks cache read-only", tiny, (0,), warn="cannot write", skip=why_ro,
          py=f"scene.mimic.tracks_cache_dir = {str(ro or '/nonexistent')!r}\n")
    track("the tracks cache a file", tiny, (0,), warn="cannot write", inputs=[tiny, good_csv],
          py=f"scene.mimic.tracks_cache_dir = {str(good_csv)!r}\n")
    track("a zero-length clip", vids["zero length.avi"], message="zero length.avi", mode="modal")
    track("a missing file", media / "gone.mp4", message="not found", mode="modal")
    track("a clip with no face", blank, message="No face found", mode="modal")
    track("a 3-frame clip", tiny, (0,), mode="modal", read_back="tracks")

    # ---- baking
    bake = "mimic.bake"
    ready = T(good) + "target('Face')\n"
    op("nothing tracked", bake, {}, blend=face, py="target('Face')\n", poll=True, message="track")
    op("no target", bake, {}, blend=face, py=T(good), inputs=good_in, poll=True, message="target")
    op("the target object deleted", bake, {}, blend=face, py=ready + "D.objects.remove(D.objects['Face'])\n",
       inputs=good_in, poll=True, message="target")
    op("a mesh without shape keys", bake, {}, blend=blends / "no shape keys.blend", py=ready, inputs=good_in,
       message="Face")
    op("drivers on every key", bake, {}, blend=blends / "drivers.blend", py=ready, inputs=good_in, message="driver")
    op("a linked object", bake, {}, blend=blends / "linked.blend",
       py=T(good) + "i = scene.mimic.targets.add(); i.object = D.objects['Face']; i.name = 'Face'\n",
       inputs=good_in, message="linked")
    op("a library override", bake, {}, blend=blends / "override.blend",
       py=T(good) + "target(next(o.name for o in D.objects if o.type == 'MESH' and o.override_library))\n",
       inputs=good_in, message="linked")
    op("a curve with shape keys", bake, {}, blend=blends / "odd objects.blend",
       py=T(good) + "i = scene.mimic.targets.add(); i.object = D.objects['Curve']; i.name = 'Curve'\n",
       inputs=good_in, expect=(2,), message="Curve")
    op("a mesh without vertices", bake, {}, blend=blends / "odd objects.blend",
       py=T(good) + "target('Empty mesh')\n", inputs=good_in, expect=(0, 2))
    op("target index 5", bake, {"target": 5}, blend=face, py=ready, inputs=good_in, message="target 5")
    op("track 99", bake, {}, blend=face, py=ready + "scene.mimic.targets[0].track_id = 99\n", inputs=good_in,
       message="99")
    op("range start past its end", bake, {}, blend=face,
       py=ready + "s = scene.mimic; s.use_range = True; s.range_start = 4; s.range_end = 1\n", inputs=good_in,
       expect=(0, 2), message="")
    op("range past the clip", bake, {}, blend=face,
       py=ready + "s = scene.mimic; s.use_range = True; s.range_start = 100; s.range_end = 200\n", inputs=good_in,
       message="range")
    op("frame offset 2**31 - 1", bake, {}, blend=face, py=ready + "scene.mimic.frame_offset = 2**31 - 1\n",
       inputs=good_in, message="frame")
    op("frame offset -2**31", bake, {}, blend=face, py=ready + "scene.mimic.frame_offset = -2**31\n",
       inputs=good_in, message="frame")
    op("neutral frame outside the clip", bake, {}, blend=face,
       py=ready + "s = scene.mimic; s.calibration_mode = 'FRAME'; s.calibration_frame = 10**6\n", inputs=good_in,
       message="outside the clip")
    op("filter strength 1e30", bake, {}, blend=face, py=ready + "scene.mimic.filter_strength = 1e30\n",
       inputs=good_in, expect=(0, 2))
    op("key reduction tolerance 1e30", bake, {}, blend=face,
       py=ready + "s = scene.mimic; s.use_reduce = True; s.reduce_tolerance = 1e30\n", inputs=good_in, expect=(0,))
    op("a 2000-character take name with quotes", bake, {}, blend=face,
       py=ready + "scene.mimic.take_name = 'é \"x\" [1] \\\\ ' * 200\n", inputs=good_in, expect=(0,))
    op("a row with gain NaN", bake, {}, blend=face,
       py=ready + "bpy.ops.mimic.automap(); scene.mimic.targets[0].rows[0].gain = float('nan')\n",
       inputs=good_in, message="gain")
    op("a row with gain 3e38, unclamped", bake, {}, blend=face,
       py=ready + "bpy.ops.mimic.automap(); r = scene.mimic.targets[0].rows[0]; r.gain = 3e38; "
                  "r.use_clamp_min = r.use_clamp_max = False; r.offset = 3e38\n", inputs=good_in, message="F-Curve")
    op("rows naming unknown channels and controls", bake, {}, blend=face,
       py=ready + "bpy.ops.mimic.automap(); r = scene.mimic.targets[0].rows[0]; r.source = 'jawOpne'; "
                  "r.target = 'Face:key_blocks[\"nope\"].value'\n", inputs=good_in, expect=(0, 2))
    op("an armature head bone that does not exist", bake, {}, blend=face,
       py=T(good) + "target('Rig'); scene.mimic.targets[0].head_bone = 'Nope'\n", inputs=good_in, message="Nope")
    op("C-MLP without a primary", bake, {}, blend=face, py=ready + "scene.mimic.targets[0].method = 'cmlp'\n",
       inputs=good_in, message="primary")
    op("C-MLP following an ARKit target", bake, {}, blend=face,
       py=ready + "mesh('Second'); target('Second'); s = scene.mimic; s.targets[1].method = 'cmlp'; "
                  "s.targets[1].primary = D.objects['Face']; s.targets[0].enabled = False\n", inputs=good_in,
       message="primary")
    op("timecode alignment with a garbage timecode", bake, {}, blend=face,
       py=T(good_csv) + "target('Face'); s = scene.mimic; s.use_timecode_start = True; s.timecode_start = 'noon'\n",
       inputs=[good_csv], message="timecode")
    op("the tracks file broken on disk", bake, {}, blend=face, py=T(good, saved=broken, forget=True) +
       "target('Face')\n", inputs=[broken.parent], message=broken.name)
    op("the tracks file deleted", bake, {}, blend=face,
       py=T(good, saved=folder / "deleted.tracks.json", forget=True) + "target('Face')\n", inputs=good_in,
       poll=True, message="track")
    gone_src = _tracks_with_source(folder, good, side, str(folder / "gone" / "clip.avi"))
    op("the clip deleted (no audio to add)", bake, {}, blend=face, py=T(gone_src) + "target('Face')\n",
       inputs=[gone_src.parent], expect=(0,))
    op("one good and one unusable target", bake, {}, blend=face, py=ready + "mesh('Bare', keys=()); target('Bare')\n",
       inputs=good_in, expect=(0,), warn="Bare")
    op("a mesh without shape keys", bake, {}, blend=blends / "no shape keys.blend", py=ready, inputs=good_in,
       message="Face", mode="modal")
    op("the tracks file broken on disk", bake, {}, blend=face, py=T(good, saved=broken, forget=True) +
       "target('Face')\n", inputs=[broken.parent], message=broken.name, mode="modal")
    op("a 6-frame take", bake, {}, blend=face, py=ready, inputs=good_in, expect=(0,), mode="modal")

    # ---- calibration and preview
    cal = "mimic.calibrate"
    op("a neutral frame outside the clip", cal, {}, blend=face,
       py=ready + "s = scene.mimic; s.calibration_mode = 'FRAME'; s.calibration_frame = 10**6\n", inputs=good_in,
       message="outside the clip")
    op("calibration off", cal, {}, blend=face, py=ready, inputs=good_in, poll=True, message="Calibration is off")
    op("track 99", cal, {}, blend=face,
       py=ready + "s = scene.mimic; s.calibration_mode = 'AUTO'; s.targets[0].track_id = 99\n", inputs=good_in,
       message="99")
    op("the tracks file broken on disk", cal, {}, blend=face,
       py=T(good, saved=broken, forget=True) + "target('Face'); scene.mimic.calibration_mode = 'AUTO'\n",
       inputs=[broken.parent], message=broken.name)
    op("a Live Link take, auto", cal, {}, blend=face,
       py=T(good_csv) + "target('Face'); scene.mimic.calibration_mode = 'AUTO'\n", inputs=[good_csv], expect=(0,))
    prev = "mimic.preview_frame"
    op("a Live Link take", prev, {}, py=T(good_csv), inputs=[good_csv], message="Live Link")
    op("a scene frame outside the clip", prev, {}, py=T(good) + "scene.frame_set(5000)\n", inputs=good_in,
       message="outside the clip")
    op("the clip deleted", prev, {}, py=T(gone_src), inputs=[gone_src.parent], message="clip.avi")
    bad_src = _tracks_with_source(folder, good, side, str(vids["truncated 5%.avi"]), name="truncated source")
    op("the clip truncated", prev, {}, py=T(bad_src), inputs=[bad_src.parent, vids["truncated 5%.avi"]],
       message="truncated 5%.avi")
    txt_src = _tracks_with_source(folder, good, side, str(vids["notes.mov"]), name="text source")
    op("the clip a text file", prev, {}, py=T(txt_src), inputs=[txt_src.parent, vids["notes.mov"]],
       message="notes.mov")
    op("nothing tracked", prev, {}, poll=True, message="Track")
    faces = "mimic.people_faces"
    op("a Live Link take (no people)", faces, {}, py=T(good_csv), inputs=[good_csv], message="no people")
    op("the clip deleted", faces, {}, py=T(gone_src), inputs=[gone_src.parent], message="clip.avi")
    op("the clip a text file", faces, {}, py=T(txt_src), inputs=[txt_src.parent, vids["notes.mov"]],
       message="notes.mov")
    op("the tracks file broken on disk", faces, {}, py=T(good, saved=broken, forget=True),
       inputs=[broken.parent], message=broken.name)
    op("nothing tracked", faces, {}, poll=True, message="Track")

    # ---- targets and auto-match
    op("nothing selected", "mimic.target_add", {}, blend=face, py="select()\n", poll=True, message="Select")
    op("a camera selected", "mimic.target_add", {}, blend=face, py="select('Camera')\n", poll=True, message="Select")
    op("already a target", "mimic.target_add", {}, blend=face, py="target('Face'); select('Face')\n",
       message="already")
    op("a mesh without shape keys", "mimic.target_add", {}, blend=blends / "no shape keys.blend",
       py="select('Face')\n", expect=(0,), warn="no shape keys")
    op("no targets", "mimic.target_remove", {}, blend=face, poll=True, message="no target")
    op("active target index 99", "mimic.target_remove", {}, blend=face,
       py="target('Face'); scene.mimic.active_target = 99\n", poll=True, message="no target")
    op("a mesh without shape keys", "mimic.automap", {}, blend=blends / "no shape keys.blend",
       py="target('Face')\n", message="no shape keys")
    op("an armature without a head bone", "mimic.automap", {}, blend=face,
       py="target('Rig'); D.armatures['Rig'].bones[0].name = 'Spine'\n", expect=(0, 2))
    op("a linked object", "mimic.automap", {}, blend=blends / "linked.blend",
       py="i = scene.mimic.targets.add(); i.object = D.objects['Face']; i.name = 'Face'\n", expect=(0, 2))
    op("quotes and backslashes in names", "mimic.automap", {}, blend=blends / "odd names.blend",
       py="target('Fa\"ce [1] \\\\ é')\n", expect=(0,))
    op("active target -5", "mimic.automap", {}, blend=face, py="target('Face'); scene.mimic.active_target = -5\n",
       poll=True)

    # ---- pose library and training (every case fails before anything is built)
    cache = folder / "character cache"
    for call, mode in (("mimic.library_build", "exec"), ("mimic.character_train", "exec"),
                       ("mimic.library_build", "modal")):
        learned = "scene.mimic.targets[-1].method = 'exprgen'\n"
        base = {"cache_dir": cache}
        if call.endswith("build"):
            base["renders"] = 0
        sfx = ""
        op("a mesh without shape keys" + sfx, call, base, blend=blends / "no shape keys.blend",
           py="target('Face')\n" + learned, message="Face", mode=mode)
        op("an armature target" + sfx, call, base, blend=face, py="target('Rig')\n", poll=True, message="mesh",
           mode=mode)
        op("object_name not a target" + sfx, call, {**base, "object_name": "Nope"}, blend=face,
           py="target('Face')\n" + learned, message="Nope", mode=mode)
        op("in Edit Mode" + sfx, call, base, blend=face, py="target('Face')\n" + learned + "edit('Face', (1,))\n",
           expect=(2,), message="Edit Mode", mode=mode)
        op("stored landmarks not JSON" + sfx, call, base, blend=face,
           py=garbage % ("{not json",) + learned, message="mimic_landmarks", mode=mode)
        op("the cache folder a file" + sfx, call, {**base, "cache_dir": good_csv}, blend=face,
           py="target('Face')\n" + learned, inputs=[good_csv], message="", mode=mode)
        op("the cache folder read-only" + sfx, call, {**base, "cache_dir": ro or "/nonexistent"}, blend=face,
           py="target('Face')\n" + learned, message="cannot write", mode=mode, skip=why_ro)
        op("a linked mesh" + sfx, call, base, blend=blends / "linked.blend",
           py="i = scene.mimic.targets.add(); i.object = D.objects['Face']; i.name = 'Face'\n" + learned,
           message="linked", mode=mode)
    op("an ARKit target", "mimic.character_train", {"cache_dir": cache}, blend=face, py="target('Face')\n",
       poll=True, message="ExprGen")
    op("object_name an ARKit target", "mimic.character_train", {"cache_dir": cache, "object_name": "Face"},
       blend=face, py="target('Face'); m = mesh('Other'); target('Other'); scene.mimic.targets[1].method = "
                      "'exprgen'\n", message="arkit")
    op("C-MLP without a primary", "mimic.character_train", {"cache_dir": cache}, blend=face,
       py="target('Face'); scene.mimic.targets[0].method = 'cmlp'\n", message="primary")
    op("C-MLP whose primary is not ExprGen", "mimic.character_train", {"cache_dir": cache}, blend=face,
       py="target('Face'); m = mesh('Second'); target('Second'); s = scene.mimic; s.targets[1].method = 'cmlp'; "
          "s.targets[1].primary = D.objects['Face']\n", message="ExprGen")
    op("C-MLP whose primary is not a target", "mimic.character_train", {"cache_dir": cache}, blend=face,
       py="m = mesh('Second'); target('Second'); s = scene.mimic; s.targets[0].method = 'cmlp'; "
          "s.targets[0].primary = D.objects['Face']\n", message="Face")


# CLI case id -> (expected codes, message, warning) where the operator rightly differs from ``cli.py retarget``:
# the CLI fails at retarget time (nothing to key, no mappable row), the operator only loads the file
IMPORT_OVERRIDES: dict = {
    "tracks-file/coefficients all null": ((0,), "", ""),
    "tracks-file/tracks empty": ((2,), "take.json", ""),
    "csv-import/all rows without a face": ((2,), "no frame with face values", ""),
}
MAPPING_OVERRIDES: dict = {
    "mapping/rows empty": ((0,), "", "0 rows"),
    "mapping/source unknown": ((0,), "", "jawOpne"),
    "mapping/one source unknown": ((0,), "", "jawOpne"),
    "mapping/bone target on a mesh": ((0,), "", "not on this object"),
    "mapping/target the character lacks": ((0,), "", "noSuchKey"),
    "mapping/gain 1e308": ((2,), "gain", ""),            # a sidebar row is float32: 1e308 would become inf
    "mapping/gain 1e308 unclamped": ((2,), "gain", ""),
}


def _finite(text: str) -> bool:
    try:
        return math.isfinite(float(text))
    except ValueError:
        return False


def _own_copy(path: Path, dest: Path, *more: Path) -> Path:
    dest.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(path, dest)
    for p in more:
        shutil.copy(p, dest.parent / p.name)
    return dest


def _preset(folder: Path) -> Path:
    p = folder / "jaw preset.json"
    if not p.exists():
        p.write_text(json.dumps({"schema": "mimic.mapping", "version": 1, "rows": [
            {"source": "jawOpen", "target": {"kind": "shape_key", "name": "jawOpen"}, "gain": 1.0}]}))
    return p


def _broken_tracks(folder: Path, good: Path, side: Path) -> Path:
    d = folder / "broken tracks"
    d.mkdir(parents=True, exist_ok=True)
    p = d / "take.tracks.json"
    doc = json.loads(good.read_text())
    doc.pop("source")
    doc["landmarks_file"] = side.name
    p.write_text(json.dumps(doc))
    shutil.copy(side, d / side.name)
    return p


def _tracks_with_source(folder: Path, good: Path, side: Path, source: str, name: str = "gone source") -> Path:
    d = folder / name
    d.mkdir(parents=True, exist_ok=True)
    p = d / "take.json"
    doc = json.loads(good.read_text())
    doc["source"]["path"] = source
    doc["landmarks_file"] = side.name
    p.write_text(json.dumps(doc))
    shutil.copy(side, d / side.name)
    return p
