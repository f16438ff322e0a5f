"""Declared bone ranges (``character.parse_bone_range``): the text form, round trip, refusals, and
the rest pose the pose library starts from (bpy-free)."""
from __future__ import annotations

import numpy as np
import pytest

from mimic.addon.errors import InputError
from mimic.addon.methods.exprgen.library import neutral_values, sample_poses
from mimic.addon.retarget.character import (BONE, SHAPE_KEY, Control, format_bone_range, parse_bone_range,
                                            rest_value)


def test_parse_and_round_trip():
    c = parse_bone_range('Rig:pose.bones["jaw"].rotation_euler[0]=-0.4:0.1')
    assert c == Control(BONE, "Rig", "jaw", channel="rotation_euler[0]", minimum=-0.4, maximum=0.1)
    assert c.key == 'Rig:pose.bones["jaw"].rotation_euler[0]'
    odd = parse_bone_range(' my:rig : pose.bones["mixamorig:Jaw \\"x\\""].scale[2] = 0.5 : 1.5 ')
    assert (odd.object, odd.name, odd.channel) == ("my:rig", 'mixamorig:Jaw "x"', "scale[2]")
    for c in (c, odd):
        assert parse_bone_range(format_bone_range(c)) == c


@pytest.mark.parametrize("text, match", [
    ("Rig:jaw=0:1", "is not of the form"),
    ('Rig:pose.bones["j"].rotation_quaternion[0]=-1:1', "is not one of"),
    ('Rig:pose.bones["j"].location[3]=-1:1', "is not one of"),
    ('Rig:pose.bones["j"].location[0]=1:0', "MIN must be below MAX"),
    ('Rig:pose.bones["j"].location[0]=0.1:1', "rest value 0 must lie within"),
    ('Rig:pose.bones["j"].scale[0]=-1:0.5', "rest value 1 must lie within"),
    ('Rig:pose.bones["j"].location[0]=a:1', "is not of the form"),
    ('Rig:pose.bones["j"].location[0]=1e999:2e999', "MIN must be below MAX"),
])
def test_refusals_say_what_is_wrong(text, match):
    with pytest.raises(InputError, match=match):
        parse_bone_range(text)


def test_library_starts_from_the_rest_pose():
    controls = [Control(SHAPE_KEY, "Face", "smile"), parse_bone_range('Rig:pose.bones["j"].scale[1]=0.5:2'),
                parse_bone_range('Rig:pose.bones["j"].location[2]=-0.02:0.01')]
    assert [rest_value(c) for c in controls] == [0.0, 1.0, 0.0]
    np.testing.assert_array_equal(neutral_values(controls), [0.0, 1.0, 0.0])
    poses = sample_poses(controls, n_random=30, seed=1)
    np.testing.assert_array_equal(poses[0], [0.0, 1.0, 0.0])
    assert poses[:, 1].min() == pytest.approx(0.5) and poses[:, 1].max() == pytest.approx(2.0)
    assert poses[:, 2].min() == pytest.approx(-0.02) and poses[:, 2].max() == pytest.approx(0.01)
