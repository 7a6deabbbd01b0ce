"""ur3dq.robots: the model table (kinematics.md §2) and the lookup."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ur3dq.errors import UsageError
from ur3dq.robots import ROBOTS, Robot, get_robot

# kinematics.md §2, typed in again here: d1 a2 a3 d4 d5 d6
TABLE = {
    "UR3": (0.1519, -0.24365, -0.21325, 0.11235, 0.08535, 0.0819),
    "UR5": (0.089159, -0.425, -0.39225, 0.10915, 0.09465, 0.0823),
    "UR10": (0.1273, -0.612, -0.5723, 0.163941, 0.1157, 0.0922),
    "UR3e": (0.15185, -0.24355, -0.2132, 0.13105, 0.08535, 0.0921),
    "UR5e": (0.1625, -0.425, -0.3922, 0.1333, 0.0997, 0.0996),
    "UR10e": (0.1807, -0.6127, -0.57155, 0.17415, 0.11985, 0.11655),
    "UR16e": (0.1807, -0.4784, -0.36, 0.17415, 0.11985, 0.11655),
}


def test_the_seven_models_in_order():
    assert list(ROBOTS) == ["UR3", "UR5", "UR10", "UR3e", "UR5e", "UR10e", "UR16e"]


@pytest.mark.parametrize("name", TABLE)
def test_dh_parameters(name):
    r = ROBOTS[name]
    d1, a2, a3, d4, d5, d6 = TABLE[name]
    assert r.d == (d1, 0.0, 0.0, d4, d5, d6)
    assert r.a == (0.0, a2, a3, 0.0, 0.0, 0.0)
    assert r.alpha == (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
    assert r.joint_limits.shape == (6, 2)
    assert np.all(r.joint_limits[:, 0] == -2 * math.pi) and np.all(r.joint_limits[:, 1] == 2 * math.pi)
    assert np.all(r.max_joint_acc == 40.0)
    assert r.reach == pytest.approx(math.hypot(abs(a2) + abs(a3) + d5, d4) + d6)


def test_speed_limits():
    assert np.allclose(ROBOTS["UR3"].max_joint_speed, [math.pi] * 3 + [2 * math.pi] * 3)
    assert np.allclose(ROBOTS["UR3e"].max_joint_speed, [math.pi] * 3 + [2 * math.pi] * 3)
    for name in ("UR5", "UR5e"):
        assert np.allclose(ROBOTS[name].max_joint_speed, [math.pi] * 6)
    for name in ("UR10", "UR10e", "UR16e"):
        assert np.allclose(ROBOTS[name].max_joint_speed, [2 * math.pi / 3] * 2 + [math.pi] * 4)


def test_robot_is_immutable():
    r = ROBOTS["UR3"]
    with pytest.raises(Exception):
        r.name = "x"
    with pytest.raises(ValueError):
        r.joint_limits[0, 0] = 0.0


@pytest.mark.parametrize("spelling", ["UR3", "ur3", " Ur3 ", "uR3"])
def test_lookup_is_case_insensitive(spelling):
    assert get_robot(spelling) is ROBOTS["UR3"]


def test_lookup_passes_robots_through_and_defaults_to_ur3():
    assert get_robot(ROBOTS["UR10e"]) is ROBOTS["UR10e"]
    assert get_robot() is ROBOTS["UR3"]
    assert get_robot(None) is ROBOTS["UR3"]


def test_unknown_name_lists_the_known_ones():
    with pytest.raises(UsageError) as info:
        get_robot("UR20")
    msg = str(info.value)
    assert "'UR20'" in msg
    for name in ROBOTS:
        assert name in msg
    assert isinstance(info.value, ValueError)


def test_equality_by_value():
    a = ROBOTS["UR5"]
    b = Robot(name="UR5", d=a.d, a=a.a, max_joint_speed=a.max_joint_speed)
    assert a == b and hash(a) == hash(b)
    assert a != ROBOTS["UR5e"]
