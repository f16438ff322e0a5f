"""Rigify face roles (bpy-free): axis, sign and side of each row come from the measured motions and
the bones' positions, not from the bone's local axes or its name."""
from __future__ import annotations

import numpy as np
import pytest

from mimic.addon.retarget.character import BONE, Character, Control
from mimic.addon.methods.arkit import rigify
from mimic.addon.methods.arkit.naming import auto_match

R = 0.05


def _character(motions: dict, sides: dict, scale=0.2) -> Character:
    controls = [Control(BONE, "rig", b, f"location[{i}]", minimum=-R, maximum=R) for b in motions for i in range(3)]
    measured = {c.key: sides[c.name] for c in controls}
    return Character("rig", controls=controls, bones=tuple(motions), measured_sides=measured,
                     bone_motions=motions, face_scale=scale)


def _rows(mapping, source, bone):
    return {int(r.target[-2]): r.gain for r in mapping.rows if r.source == source and f'"{bone}"' in r.target}


# local axes of a control bone as in Rigify: local X = +X, local Y = up (+Z), local Z = forward (-Y)
RIGIFY_AXES = ((1, 0, 0), (0, 0, 1), (0, -1, 0))


def test_roles_by_measured_axis_and_sign():
    # the lid's local Y points down here (a rig built the other way up): blink must use +location[1]
    motions = {"lid.T.L.002": ((1, 0, 0), (0, 0, -0.5), (0, -1, 0)), "lips.L": RIGIFY_AXES,
               "lips.R": RIGIFY_AXES, "jaw_master": ((0, 0, 1), (1, 0, 0), (0, -1, 0))}
    sides = {"lid.T.L.002": "L", "lips.L": "L", "lips.R": "R", "jaw_master": ""}
    m = auto_match(_character(motions, sides))
    assert _rows(m, "eyeBlinkLeft", "lid.T.L.002") == {1: pytest.approx(0.075 * 0.2 / 0.5)}
    assert _rows(m, "jawOpen", "jaw_master") == {0: pytest.approx(-0.18 * 0.2)}      # local X moves it up
    assert set(_rows(m, "jawLeft", "jaw_master")) == {1}
    # a smile moves each corner up and out: +X on the left corner, -X on the right
    left, right = _rows(m, "mouthSmileLeft", "lips.L"), _rows(m, "mouthSmileRight", "lips.R")
    assert left[0] > 0 and left[1] > 0 and right[0] < 0 and right[1] > 0
    assert _rows(m, "mouthSmileLeft", "lips.R") == {}                                # sides never swapped
    assert _rows(m, "mouthLeft", "lips.R")[0] > 0 and _rows(m, "mouthLeft", "lips.L")[0] > 0
    assert all(r.clamp_min == -R and r.clamp_max == R for r in m.rows if "location" in r.target)
    assert "eyeBlinkLeft" not in m.unmatched_sources and "eyeBlinkRight" in m.unmatched_sources


def test_side_follows_bone_position_and_unmovable_directions_are_skipped():
    motions = {"lips.L": RIGIFY_AXES, "brow.T.R.002": ((1, 0, 0), (0, -1, 0), (0, 1, 0))}   # the brow cannot go up
    m = auto_match(_character(motions, {"lips.L": "R", "brow.T.R.002": "R"}))
    assert _rows(m, "mouthSmileRight", "lips.L") and not _rows(m, "mouthSmileLeft", "lips.L")
    assert _rows(m, "mouthSmileRight", "lips.L")[0] < 0                            # out = -X on the right
    assert m.mirrored == ['rig:pose.bones["lips.L"]: named Left, moves the right side: mirrored']
    assert not _rows(m, "browOuterUpRight", "brow.T.R.002") and not _rows(m, "browDownRight", "brow.T.R.002")


def test_no_scale_or_no_motion_gives_no_rows():
    motions = {"lips.L": RIGIFY_AXES}
    assert not rigify.face_rows(_character(motions, {"lips.L": "L"}, scale=0.0))[0]
    assert not rigify.face_rows(_character({"lips.L": ((0, 0, 0),) * 3}, {"lips.L": "L"}))[0]
    assert rigify.role_of("lid.T.L.002")[0].name == "lid_top" and rigify.role_of("lid.T.L.001") is None
    assert rigify.solve_location(np.eye(3), np.array([0, 0, -1.0]), 0.01) == pytest.approx([0, 0, -0.01])
