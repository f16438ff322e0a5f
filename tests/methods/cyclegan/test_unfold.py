"""The cyclegan method's fold guard (``CycleganModel.unfold``), bpy-free on a one-triangle rig: a control
that drags a vertex across the opposite edge turns the triangle over past half its range; values that fold
it against the nearest library pose are moved towards that pose just far enough, others are left alone."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from mimic.addon.methods.cyclegan.model import CycleganModel


def one_triangle_model(library):
    m = object.__new__(CycleganModel)
    neutral = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    basis = np.zeros((1, 3, 3))
    basis[0, 2, 1] = -2.0                       # vertex 2 from y = 1 down to y = -1: flat at value 0.5
    m.codec = SimpleNamespace(neutral=neutral, mesh=SimpleNamespace(triangle_vertices=np.array([[0, 1, 2]])))
    m.basis = basis.astype(np.float32)
    m.keys, m.ranges = ["k"], np.array([[0.0, 1.0]])
    a = basis.reshape(1, -1)
    m._a, m._gram = a, a @ a.T
    m.library = None if library is None else np.asarray(library, np.float64)
    return m


def test_folded_frames_move_towards_the_nearest_library_pose_until_unfolded():
    m = one_triangle_model([[0.0], [0.3]])
    values = np.array([[0.2], [0.9], [0.45]])
    out, folded = m.unfold(values)
    assert folded == 1                                       # only 0.9 folds (against 0.3, the nearest pose)
    assert out[0, 0] == 0.2 and out[2, 0] == 0.45
    assert out[1, 0] < 0.5 and out[1, 0] > 0.3              # moved the least way that unfolds it
    assert (m.folds(out, m.nearest_library(out)) == 0).all()


def test_nothing_changes_without_a_library_or_when_the_control_is_not_kept():
    m = one_triangle_model(None)
    out, folded = m.unfold(np.array([[0.9]]))
    assert folded == 0 and out[0, 0] == 0.9
    m = one_triangle_model([[0.0], [0.3]])
    out, folded = m.unfold(np.array([[0.9]]), keep=np.array([False]))
    assert out[0, 0] == 0.9                                  # the only control is not free to move
