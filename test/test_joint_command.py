"""JointCommandCheck: Baxter joint-command validation without ROS (the node test sends the same
cases over DDS in test_fake_baxter.py)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from dmp_impedance import topics
from dmp_impedance.robot.joint_command import JointCommandCheck, Rejection
from dmp_impedance.robot.physics import POSITION_MODE, TORQUE_MODE, VELOCITY_MODE

NAMES = topics.LEFT_JOINT_NAMES


def test_accepted_commands_give_mode_indices_mask_and_values() -> None:
    check = JointCommandCheck(NAMES)
    mode, (idx, mask), values = check.check([NAMES[3], NAMES[0]], None, [], [], [1.5, -2.0])
    assert mode == TORQUE_MODE
    assert idx.tolist() == [3, 0]
    assert mask.tolist() == [True, False, False, True, False, False, False]
    assert values.tolist() == [1.5, -2.0]
    assert check.check(list(NAMES), None, [0.1] * 7, [], [])[0] == POSITION_MODE
    assert check.check(list(NAMES), None, [], [0.2] * 7, [])[0] == VELOCITY_MODE


@pytest.mark.parametrize(("names", "pos", "vel", "eff", "key"), [
    ([], [], [], [1.0], "no_names"),
    ([NAMES[0]], [1.0], [], [1.0], "mode"),
    ([NAMES[0]], [], [], [], "mode"),
    ([NAMES[0], NAMES[1]], [], [], [1.0], "length"),
    (["left_elbow"], [], [], [1.0], "unknown_joint"),
    ([NAMES[2], NAMES[2]], [], [], [1.0, 1.0], "duplicate_joint"),
    ([NAMES[0]], [], [], [math.nan], "non_finite"),
    ([NAMES[0], NAMES[1]], [], [], [1e308, 1e308], "length_ok_sum_overflows"),
])
def test_refused_commands_say_why(names: list[str], pos: list[float], vel: list[float],
                                  eff: list[float], key: str) -> None:
    got = JointCommandCheck(NAMES).check(names, None, pos, vel, eff)
    if key == "length_ok_sum_overflows":   # finite values whose sum overflows are accepted
        assert not isinstance(got, Rejection) and np.isfinite(got[2]).all()
        return
    assert isinstance(got, Rejection) and got.key == key and got.reason


def test_name_lists_are_remembered_up_to_the_cache_size() -> None:
    check = JointCommandCheck(NAMES, cache_size=2)
    first = check.resolve([NAMES[0]])
    assert check.resolve([NAMES[0]]) is first                  # cached: the same arrays
    check.resolve([NAMES[1]])
    check.resolve([NAMES[2]])                                   # beyond the bound: not kept
    assert check.resolve([NAMES[2]]) is not check.resolve([NAMES[2]])
    check.remember_cdr(b"section", [NAMES[0]])
    assert check.by_cdr[b"section"] is first
    mode, resolved, _ = check.check((), check.by_cdr[b"section"], [], [], [3.0])
    assert mode == TORQUE_MODE and resolved is first
