"""Which arm is it: identity from the controller's statements, the FK cross-check, tolerances that agree."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ur3dq import runner
from ur3dq.identity import ROBOT_TYPES, fk_gap, fk_gap_limit, identify, model_from_dh
from ur3dq.kinematics import forward_kinematics
from ur3dq.robots import ROBOTS, get_robot

FAMILY_TYPE = {v: k for k, v in ROBOT_TYPES.items()}


def _family(name):
    return name[:-1] if name.endswith("e") else name


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_every_model_is_identified_from_what_its_controller_says(name):
    robot = get_robot(name)
    fam = _family(name)
    said = identify(fam, FAMILY_TYPE[fam], robot.d, eseries=name.endswith("e"))
    assert said.model == name and said.conflict is None
    # the DH alone (no dashboard, no series) is enough where d1, d5, d6 are unique to a model
    alone = identify(None, None, robot.d, None)
    if name in ("UR10e", "UR16e"):       # the same d1, d5, d6: the robot type tells them apart
        assert alone.model is None or alone.model in ("UR10e", "UR16e")
    else:
        assert alone.model == name


def test_calibrated_dh_still_identifies_the_model():
    # calibration moves d1, d5, d6 by well under a millimetre and a2, a3, d4 by metres (calibration.md §2.3)
    d = np.asarray(get_robot("UR10").d, dtype=float) + [0.00066, 11.2, -92.5, 81.3, -0.00021, -0.00013]
    assert model_from_dh(d) == ["UR10"]
    assert identify("UR10", 2, d, eseries=False).model == "UR10"


def test_sources_that_disagree_are_a_conflict_not_a_guess():
    said = identify("UR10", 3, None, eseries=False)
    assert said.model is None and "dashboard get robot model says UR10" in said.conflict
    said = identify("UR5", 1, get_robot("UR3").d, eseries=False)
    assert said.model is None and "KinematicsInfo DH says UR3" in said.conflict


def test_no_source_means_no_model():
    said = identify(None, None, None, None)
    assert said.model is None and said.conflict is None and said.sources == {}
    assert identify("could not understand: 'get robot model'", None, None, None).model is None


def test_fk_gap_separates_calibration_from_a_wrong_model():
    for name in ("UR3", "UR10", "UR5e"):
        limit = fk_gap_limit(name)
        # the largest nominal-vs-calibrated gaps reported publicly: 5 mm (UR3), 15 mm (others)
        assert limit > (0.005 if name == "UR3" else 0.015)
    # the measured case of the issue: a UR3 file on a UR10 (hundreds of mm)
    j = [0.3, -1.2, 1.1, -1.4, -1.3, 0.4]
    reported = forward_kinematics(j, robot="UR10").to_pose_vector()
    assert fk_gap(j, reported, "UR3") > 20 * fk_gap_limit("UR3")
    assert fk_gap(j, forward_kinematics(j, robot="UR3").to_pose_vector(), "UR3") < 1e-12


@settings(max_examples=200, deadline=None)
@given(q=st.lists(st.floats(-3.1, 3.1), min_size=6, max_size=6), joint=st.integers(0, 5),
       sign=st.sampled_from([-1.0, 1.0]), name=st.sampled_from(sorted(ROBOTS)),
       tcp_z=st.floats(0.0, 0.3))
def test_the_joint_tolerance_agrees_with_the_position_tolerance(q, joint, sign, name, tcp_z):
    """A joint error of joint_tolerance moves the TCP by at most POSITION_TOLERANCE, for every model."""
    tcp = [0.0, 0.0, tcp_z, 0.0, 0.0, 0.0]
    tol = runner.joint_tolerance(name, tcp)
    moved = list(q)
    moved[joint] += sign * tol
    a = forward_kinematics(q, robot=name, tcp=tcp).translation
    b = forward_kinematics(moved, robot=name, tcp=tcp).translation
    assert np.linalg.norm(np.asarray(a) - np.asarray(b)) <= runner.POSITION_TOLERANCE * (1 + 1e-9)
    assert tol <= runner.JOINT_TOLERANCE
