"""Hand descriptions that used to pass or print too much: inverted joint limits, urdfdom's
lines on stderr, the unknown-frame message; ``q_by_joint`` in the hand block."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import THREE_FINGER, THREE_FINGER_URDF, run_cli

from dexqp.errors import InputError
from dexqp.hand.model import load_hand


def _hand_copy(tmp_path, urdf_edit=None, toml_edit=None):
    """The three-finger test hand copied into tmp_path, its URDF / description edited."""
    urdf = THREE_FINGER_URDF.read_text()
    desc = THREE_FINGER.read_text()
    (tmp_path / THREE_FINGER_URDF.name).write_text(urdf_edit(urdf) if urdf_edit else urdf)
    (tmp_path / THREE_FINGER.name).write_text(toml_edit(desc) if toml_edit else desc)
    return tmp_path / THREE_FINGER.name


def _task(tmp_path, description) -> object:
    path = tmp_path / "task.toml"
    path.write_text(
        '[object]\ntype = "sphere"\nradius = 0.03\n'
        f'[hand]\ndescription = "{description.name}"\npalm_position = [0.0, 0.0, -0.1]\n'
        "[hand.preshape]\n"
        + "".join(f"{f}_flex_{p} = 0.5\n" for f in "abc" for p in ("inner", "outer"))
        + "[planner]\nmax_start_distance = 1.0\n"
    )
    return path


def test_inverted_joint_limits_are_rejected_in_one_line(tmp_path):
    inverted = '<limit lower="1.6" upper="-0.5"'
    desc = _hand_copy(
        tmp_path, urdf_edit=lambda u: u.replace('<limit lower="-0.5" upper="1.6"', inverted, 1)
    )
    with pytest.raises(InputError) as err:
        load_hand(desc)
    text = str(err.value)
    assert err.value.key == "urdf" and "a_flex_inner" in text
    assert "lower <= upper" in text and "1.6" in text and "-0.5" in text
    status, out, stderr = run_cli("check", _task(tmp_path, desc))
    assert status == 2 and stderr.count("\n") == 1 and "a_flex_inner" in stderr


def test_urdf_parse_errors_print_one_line_on_stderr(tmp_path):
    desc = _hand_copy(
        tmp_path,
        urdf_edit=lambda u: u.replace(
            '<joint name="a_flex_outer" type="revolute">',
            '<joint name="a_flex_outer" type="revolutex">',
            1,
        ),
    )
    status, out, stderr = run_cli("check", _task(tmp_path, desc))
    assert status == 2
    assert stderr.count("\n") == 1, stderr  # urdfdom's own lines are not shown
    assert stderr.startswith("dexqp: error:") and "urdf" in stderr
    assert "revolutex" in stderr  # the parser's reason, in the one line


def test_a_valid_urdf_prints_nothing_on_stderr(tmp_path):
    desc = _hand_copy(tmp_path)
    status, out, stderr = run_cli("check", _task(tmp_path, desc))
    assert status == 0, stderr
    assert stderr == ""


def test_unknown_frame_lists_the_closest_names_and_the_tip_frames(tmp_path):
    desc = _hand_copy(tmp_path, toml_edit=lambda t: t.replace('"a_pad"', '"a_padd"', 1))
    with pytest.raises(InputError) as err:
        load_hand(desc)
    text = str(err.value)
    assert err.value.key == "fingers.a.tip_frame"
    closest = text.split("closest:")[1].split(";")[0]
    assert closest.strip().startswith("a_pad")  # the nearest name first
    tips = text.split("tip frames:")[1]
    for tip in ("a_pad", "b_pad", "c_pad"):  # the leaves of the tree
        assert tip in tips
    assert "a_twist" not in tips


def test_tip_frames_are_the_leaves_of_the_tree(hand):
    from dexqp.hand.model import tip_frames

    assert set(tip_frames(hand.model)) >= {"index_tip", "middle_tip", "ring_tip", "thumb_tip"}
    parents = {f.parentFrame for f in hand.model.frames}
    for name in tip_frames(hand.model):
        assert hand.model.getFrameId(name) not in parents


def test_q_by_joint_maps_each_joint_to_its_angle(three):
    q = three.neutral()
    q[7:] = np.linspace(-0.3, 0.4, three.m).clip(three.lower, three.upper)
    block = three.state_dict(q)
    assert block["q"] == [float(x) for x in q[7:]]
    assert list(block["q_by_joint"]) == list(three.joint_names)
    for name, angle in zip(three.joint_names, q[7:]):
        assert block["q_by_joint"][name] == float(angle)
    # the joint named by the mapping is the one Pinocchio moves with that coordinate
    for name, value in block["q_by_joint"].items():
        jid = three.model.getJointId(name)
        assert q[three.model.idx_qs[jid]] == value
    json.dumps(block, allow_nan=False)
