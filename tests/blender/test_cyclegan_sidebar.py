"""The Character panel's CycleGAN training (``mimic.cyclegan_train``) in real bpy on the koala and the
obama track, the modal stepped by timer events as Blender would: Esc before the trainer writes
nothing; Esc during it stops the trainer, which still exports its best checkpoint, and the target's
Model option points at it; without tracks it refuses and says why; the panel draws the button."""
from __future__ import annotations

import time

import pytest

bpy = pytest.importorskip("bpy", reason="bpy (Blender as a Python module) is not installed in this Python")

import mimic  # noqa: E402
from test_blender_ui import ESC, TIMER, FakeOperator, draw_all, koala_target  # noqa: E402


@pytest.fixture
def koala(obama_tracks):
    with koala_target("cyclegan") as obj:
        yield obj


def _operator(tmp_path, **kw):
    from mimic.operators import cyclegan_ops
    from mimic.operators.progress_ui import ProgressDisplay
    job = cyclegan_ops.TrainJob(bpy.context.scene, folder=str(tmp_path / "model"), minutes=2, size=64, samples=30,
                                **kw)
    cyclegan_ops._RUNNING.append(job)
    return FakeOperator(cyclegan_ops.MIMIC_OT_cyclegan_train, job=job,
                        display=ProgressDisplay(bpy.context, "CycleGAN of koala"), _running=cyclegan_ops._RUNNING)


def test_refused_without_tracks(koala):
    with pytest.raises(RuntimeError, match="nothing tracked yet"):
        bpy.ops.mimic.cyclegan_train()


def test_train_from_the_sidebar_esc_stops_early_and_keeps_the_best(koala, obama_tracks, tmp_path):
    from mimic.operators import cyclegan_ops, state
    state.remember(bpy.context.scene, obama_tracks)
    calls = draw_all(bpy.context)
    assert ("operator", "mimic.cyclegan_train") in calls and ("label", "No model yet: train one") in calls, calls
    cls = cyclegan_ops.MIMIC_OT_cyclegan_train
    # Esc before the trainer starts: nothing written
    op = _operator(tmp_path)
    assert cls.modal(op, bpy.context, TIMER) == {"RUNNING_MODAL"}           # domain B done
    assert cls.modal(op, bpy.context, ESC) == {"CANCELLED"}
    assert "before the trainer started" in op.reports[-1][1]
    assert not (tmp_path / "model" / "data.npz").exists() and not cyclegan_ops._RUNNING
    # to the trainer, then Esc: it stops and exports the best so far
    op = _operator(tmp_path, steps=100000)                                   # only Esc ends it
    results = [cls.modal(op, bpy.context, TIMER) for _ in range(3)]
    assert results == [{"RUNNING_MODAL"}] * 3 and op.job.proc is not None
    assert "trainer" in bpy.context.scene.mimic.status
    t0 = time.perf_counter()
    while not any("step" in line for line in op.job.lines) and time.perf_counter() - t0 < 240:
        assert cls.modal(op, bpy.context, TIMER) == {"RUNNING_MODAL"}
        time.sleep(0.5)
    assert any("step" in line for line in op.job.lines), list(op.job.lines)
    assert cls.modal(op, bpy.context, ESC) == {"RUNNING_MODAL"}
    assert "exports the best" in op.reports[-1][1]
    result = {"RUNNING_MODAL"}
    t0 = time.perf_counter()
    while result == {"RUNNING_MODAL"} and time.perf_counter() - t0 < 240:
        result = cls.modal(op, bpy.context, TIMER)
        time.sleep(0.2)
    assert result == {"FINISHED"}, op.reports
    out = tmp_path / "model"
    assert (out / "generator.onnx").is_file() and (out / "model_card.md").is_file()
    assert "stopped early" in bpy.context.scene.mimic.status
    assert bpy.context.scene.mimic.targets[0].options.cyclegan.model == str(out)
    assert not cyclegan_ops._RUNNING and op.display.timer is None
