"""The bad-input corpus's ``operators`` entry point (issue 13, ``addon/dev/fuzz_ops.py``): the sidebar's
``mimic.*`` operators called with hostile files (the Live Link CSVs, tracks files, mapping presets and
landmark files of the CLI corpus, broken and lying videos, FIFOs), missing files, folders, read-only and
full-disk outputs, unicode and spaces in paths, nothing selected, the wrong object type, meshes without
shape keys, linked and overridden targets, Edit Mode, and settings at bad values -- in real bpy, the
modal ones (track, pose library, bake) also driven through ``invoke`` and timer events.

Every case must end FINISHED (a legitimate result, with the warning it asks for) or CANCELLED / a
refusing poll with a report naming the problem -- never a Python exception -- with its inputs
byte-identical and, after a refusal, the scene as it was. The checker itself is tested on
deliberately broken test-only operators.
"""
from __future__ import annotations

import pytest

from support import SHARED, need

from mimic.addon.dev import fuzz, fuzz_ops  # noqa: E402

FILE_OPERATORS = {"mimic.import_livelink_csv", "mimic.export_livelink_csv", "mimic.mapping_preset_save",
                  "mimic.mapping_preset_load", "mimic.landmarks_load", "mimic.landmarks_save", "mimic.track",
                  "mimic.bake", "mimic.library_build", "mimic.character_train", "mimic.calibrate",
                  "mimic.preview_frame", "mimic.target_add", "mimic.target_remove", "mimic.automap",
                  "mimic.landmark_set", "mimic.people_faces"}


@pytest.fixture(scope="module")
def corpus(tmp_path_factory, models_dir):
    pytest.importorskip("bpy", reason="the operators run in bpy (Blender as a Python module)")
    need(SHARED / "media" / "obama.jpg", "the corpus films a real face (../shared/data/media/obama.jpg)")
    root = tmp_path_factory.mktemp("fuzz-ops")
    with fuzz.Sandbox(root / "work") as sandbox:
        cases = fuzz.build(root / "work", sandbox=sandbox, slow=False, entries=("operators",))
        results = fuzz.run(cases, jobs=2)
        yield {"cases": cases, "results": {r.id: r for r in results}, "sandbox": sandbox}


def _failures(results) -> str:
    return "\n".join(f"  {r.id}: {r.last_line[:120]}: " + "; ".join(r.problems) for r in results if not r.ok)


def test_cases_cover_every_operator_that_takes_input(corpus):
    cases = corpus["cases"]
    assert len(cases) >= 60 and {c.entry for c in cases} == {"operators"}
    called = {c.op["call"] for c in cases}
    assert called >= FILE_OPERATORS, FILE_OPERATORS - called
    modal = {c.op["call"] for c in cases if c.op["mode"] == "modal"}
    assert modal >= {"mimic.track", "mimic.library_build", "mimic.bake"}
    ids = " ".join(c.id for c in cases)
    for family in ("csv-import", "tracks-file", "mapping ", "landmark file", "unicode", "read-only", "linked",
                   "without shape keys", "Edit Mode", "FIFO"):
        assert family in ids, family
    assert len({c.id for c in cases}) == len(cases)


def test_every_operator_case_reports_cleanly_and_changes_nothing(corpus):
    results = [corpus["results"][c.id] for c in corpus["cases"]]
    ran = [r for r in results if not r.skipped]
    assert all(r.ok for r in ran), f"{sum(not r.ok for r in ran)} of {len(ran)} operator cases failed:\n" \
                                   + _failures(ran)
    assert all(r.unchanged for r in ran)
    assert {r.code for r in ran} == {0, 2}
    assert any(r.last_line.startswith("POLL") for r in ran) and any(r.last_line.startswith("CANCELLED") for r in ran)


@pytest.mark.parametrize("what", ["full", "readonly"])
def test_full_disk_and_read_only_outputs(corpus, what):
    sandbox = corpus["sandbox"]
    words = "full disk" if what == "full" else "read-only"
    cases = [c for c in corpus["cases"] if words in c.id and c.expect == (2,)]
    ran = [c for c in cases if not c.skip]
    if not ran:                         # never a CI failure because of the sandbox: say why, skip
        pytest.skip(sandbox.full_reason if what == "full" else sandbox.ro_reason)
    assert len(ran) >= 3, [c.id for c in ran]
    results = [corpus["results"][c.id] for c in ran]
    assert all(r.ok and r.code == 2 and "cannot write" in r.last_line.lower() for r in results), \
        _failures(results) + "\n".join(f"  {r.id}: {r.last_line}" for r in results)


# ---- the checker itself fails broken operators ----------------------------------------------------------

BROKEN = '''
from mimic.operators.common import report_error

class MIMIC_OT_fuzz_raises(bpy.types.Operator):
    bl_idname = "mimic.fuzz_raises"
    bl_label = "Raises"
    def execute(self, context):
        raise KeyError("source")

class MIMIC_OT_fuzz_unexpected(bpy.types.Operator):
    bl_idname = "mimic.fuzz_unexpected"
    bl_label = "Reports a bug as an error"
    def execute(self, context):
        try:
            {}["source"]
        except KeyError as exc:
            return report_error(self, exc, "Thing failed")

class MIMIC_OT_fuzz_silent(bpy.types.Operator):
    bl_idname = "mimic.fuzz_silent"
    bl_label = "Refuses without a word"
    def execute(self, context):
        return {"CANCELLED"}

class MIMIC_OT_fuzz_litter(bpy.types.Operator):
    bl_idname = "mimic.fuzz_litter"
    bl_label = "Refuses but adds an object and writes a file"
    def execute(self, context):
        context.scene.collection.objects.link(bpy.data.objects.new("Litter", None))
        open(OUT, "w").write("half")
        self.report({"ERROR"}, "cannot read take.csv")
        return {"CANCELLED"}

class MIMIC_OT_fuzz_scribble(bpy.types.Operator):
    bl_idname = "mimic.fuzz_scribble"
    bl_label = "Refuses but changes its input"
    def execute(self, context):
        open(INPUT, "a").write("x")
        self.report({"ERROR"}, "cannot read take.csv")
        return {"CANCELLED"}

class MIMIC_OT_fuzz_vague(bpy.types.Operator):
    bl_idname = "mimic.fuzz_vague"
    bl_label = "Refuses, naming nothing"
    def execute(self, context):
        self.report({"ERROR"}, "something went wrong")
        return {"CANCELLED"}

class MIMIC_OT_fuzz_good(bpy.types.Operator):
    bl_idname = "mimic.fuzz_good"
    bl_label = "Refuses as it should"
    def execute(self, context):
        self.report({"ERROR"}, "cannot read take.csv: it is empty")
        return {"CANCELLED"}

class MIMIC_OT_fuzz_greyed(bpy.types.Operator):
    bl_idname = "mimic.fuzz_greyed"
    bl_label = "Always greyed out"
    @classmethod
    def poll(cls, context):
        cls.poll_message_set("never available")
        return False
    def execute(self, context):
        return {"FINISHED"}

class MIMIC_OT_fuzz_modal(bpy.types.Operator):
    bl_idname = "mimic.fuzz_modal"
    bl_label = "Modal whose invoke raises"
    def execute(self, context):
        return {"FINISHED"}
    def invoke(self, context, event):
        raise ValueError("no job")

class MIMIC_OT_fuzz_segfault(bpy.types.Operator):
    bl_idname = "mimic.fuzz_segfault"
    bl_label = "Crashes Blender"
    def execute(self, context):
        import ctypes
        ctypes.string_at(0)
        return {"FINISHED"}

for cls in (MIMIC_OT_fuzz_raises, MIMIC_OT_fuzz_unexpected, MIMIC_OT_fuzz_silent, MIMIC_OT_fuzz_litter,
            MIMIC_OT_fuzz_scribble, MIMIC_OT_fuzz_vague, MIMIC_OT_fuzz_good, MIMIC_OT_fuzz_greyed,
            MIMIC_OT_fuzz_modal, MIMIC_OT_fuzz_segfault):
    register(cls)
'''


def _broken_case(tmp_path, key, name, expect=(2,), mode="exec"):
    take, out = tmp_path / "take.csv", tmp_path / f"out {key}.csv"
    py = f"INPUT = {str(take)!r}\nOUT = {str(out)!r}\n" + BROKEN
    spec = {"call": f"mimic.fuzz_{name}", "props": {}, "blend": "", "py": py, "mode": mode, "poll": False,
            "warn": "", "read_back": "", "same": []}
    return fuzz.Case(f"operators/checker: {key}", "operators", [spec["call"]], [str(take)], message="take.csv",
                     expect=expect, needs=("bpy",), absent=[str(out)], op=spec)


def test_checker_fails_broken_operators_and_passes_a_good_one(tmp_path):
    pytest.importorskip("bpy", reason="the operators run in bpy (Blender as a Python module)")
    (tmp_path / "take.csv").write_text("Timecode,BlendShapeCount\n")
    cases = {k: _broken_case(tmp_path, k, k) for k in ("raises", "unexpected", "silent", "litter", "scribble",
                                                        "vague", "good", "greyed", "segfault")}
    cases["modal"] = _broken_case(tmp_path, "modal", "modal", mode="modal")    # after the segfault: a new Blender
    cases["good, FINISHED expected"] = _broken_case(tmp_path, "good, FINISHED expected", "good", expect=(0,))
    results = {r.id: r for r in fuzz_ops.run_chunk(list(cases.values()))}
    r = {k: results[c.id] for k, c in cases.items()}

    def problems(key):
        return " | ".join(r[key].problems)

    assert r["raises"].code == 1 and "traceback" in problems("raises")
    assert "traceback" in problems("unexpected")                       # report_error's bug path prints one
    assert "without reporting why" in problems("silent")
    assert "scene changed" in problems("litter") and "was written" in problems("litter")
    assert "input changed" in problems("scribble") and not r["scribble"].unchanged
    assert "report lacks 'take.csv'" in problems("vague")
    assert r["good"].ok and r["good"].code == 2, problems("good")
    assert "returned POLL" in problems("greyed") and "never available" in problems("greyed")
    assert "died" in problems("segfault")                    # Blender itself crashed: that case fails ...
    assert r["modal"].code == 1 and "traceback" in problems("modal")      # ... and the next ones still run
    assert "returned CANCELLED, expected FINISHED" in problems("good, FINISHED expected")
    assert [k for k, x in r.items() if x.ok] == ["good"]


def test_judge_op_flags_each_kind_of_problem():
    case = fuzz.Case("operators/x", "operators", ["mimic.x"], [], message="take.csv", expect=(2,),
                     op={"call": "mimic.x", "poll": False})
    snap = {"counts": {"objects": 1}, "mimic": {"status": ""}}
    assert fuzz_ops.judge_op(case, "CANCELLED", [("ERROR", "cannot read take.csv")], "", {}, {}, snap, snap) == []
    assert any("traceback" in p for p in fuzz_ops.judge_op(
        case, "CANCELLED", [("ERROR", "cannot read take.csv")], "Traceback (most recent call last):\n", {}, {},
        snap, snap))
    assert any("returned FINISHED" in p for p in fuzz_ops.judge_op(case, "FINISHED", [], "", {}, {}, snap, snap))
    assert any("returned POLL" in p for p in fuzz_ops.judge_op(case, "POLL", [("POLL", "take.csv")], "", {}, {},
                                                                snap, snap))
    changed = {"counts": {"objects": 2}, "mimic": {"status": ""}}
    assert any("counts.objects" in p for p in fuzz_ops.judge_op(
        case, "CANCELLED", [("ERROR", "take.csv")], "", {}, {}, snap, changed))
    assert fuzz_ops.judge_op(case, "CANCELLED", [("ERROR", "x")], "", {"a": "1"}, {"a": "2"}, snap, snap) == [
        "report lacks 'take.csv': 'x'", "input changed: a"]
    finished = fuzz.Case("operators/y", "operators", ["mimic.y"], [], expect=(0,),
                         op={"call": "mimic.y", "warn": "cannot write", "same": ["counts"]})
    assert any("no warning" in p for p in fuzz_ops.judge_op(finished, "FINISHED", [("INFO", "done")], "", {}, {},
                                                             snap, snap))
    assert any("error report" in p for p in fuzz_ops.judge_op(
        finished, "FINISHED", [("WARNING", "cannot write x"), ("ERROR", "bad")], "", {}, {}, snap, snap))
    assert any("must not" in p for p in fuzz_ops.judge_op(
        finished, "FINISHED", [("WARNING", "cannot write x")], "", {}, {}, snap, changed))
    assert fuzz_ops.diff_snapshots({"mimic": {"gain": float("nan")}}, {"mimic": {"gain": float("nan")}}) == \
        ["mimic.gain"]                                  # NaN != NaN: why the snapshot writes it as text
    assert fuzz_ops.diff_snapshots({"m": {"gain": fuzz_ops._n(float("nan"))}}, {"m": {"gain": fuzz_ops._n(
        float("nan"))}}) == []
