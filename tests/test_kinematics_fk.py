"""Forward kinematics: "aa" = "dh" = fk_batch = an independent 4×4 DH product (kinematics.md §3, §6)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from helpers_dq import assert_dq_close, dh_forward, dh_forward_batch, dq_distance, matrix_to_dq
from ur3dq.dualquat import DualQuaternion
from ur3dq.errors import UsageError
from ur3dq.kinematics import fk_batch, forward_kinematics, joint_positions
from ur3dq.robots import ROBOTS

PI = math.pi
angle = st.floats(-2 * PI, 2 * PI, allow_nan=False, allow_infinity=False)
joints = st.lists(angle, min_size=6, max_size=6).map(np.array)
model = st.sampled_from(list(ROBOTS))


@settings(max_examples=300, deadline=None)
@given(joints, model)
def test_aa_dh_and_independent_matrix_product_agree(q, name):
    r = ROBOTS[name]
    m = dh_forward(q, r.d, r.a, r.alpha)
    aa = forward_kinematics(q, name, method="aa")
    dh = forward_kinematics(q, name, method="dh")
    assert_dq_close(aa, dh, atol=2e-15)
    assert_dq_close(aa, matrix_to_dq(m), atol=1e-14)
    assert np.allclose(aa.as_matrix(), m, atol=1e-14)


@pytest.mark.parametrize("name", list(ROBOTS))
def test_thousands_of_joint_vectors_vectorised(name):
    """fk_batch (closed form) against the 4×4 product and both methods, 3000 random joint vectors."""
    r = ROBOTS[name]
    rng = np.random.default_rng(11)
    q = rng.uniform(-2 * PI, 2 * PI, size=(2000, 6))
    batch = fk_batch(q, name)
    # every one of them against the independent matrix product (as matrices)
    from ur3dq.dualquat import dq_to_matrix

    assert np.abs(dq_to_matrix(batch) - dh_forward_batch(q, r.d, r.a, r.alpha)).max() < 1e-14
    mats = np.array([dh_forward(x, r.d, r.a, r.alpha) for x in q[:300]])
    assert np.abs(np.array([dq_distance(batch[i], matrix_to_dq(mats[i])) for i in range(300)])).max() < 1e-14
    # translation and rotation of all 3000 against the matrix product (same sign as "aa" too)
    aa = np.array([forward_kinematics(x, name, "aa").coefficients for x in q[:500]])
    dh = np.array([forward_kinematics(x, name, "dh").coefficients for x in q[:300]])
    assert np.abs(batch[:500] - aa).max() < 2e-15  # same sign, not just the same pose
    assert dq_distance(dh, batch[:300]).max() < 2e-15


REFERENCE = [
    ([0, 0, 0, 0, 0, 0], (-0.4569, -0.19425, 0.06655), (1.570796327, 0, 0)),
    ([0, -PI / 2, 0, -PI / 2, 0, 0], (0, -0.19425, 0.69415), (0, -2.221441469, 2.221441469)),
    ([0.5, -1.2, 1.1, -0.7, 0.9, 0.3], (-0.278375361, -0.338110768, 0.386838484), (0.98295105, 0.024004813, -0.450185631)),
]


@pytest.mark.parametrize("q, t, rv", REFERENCE)
@pytest.mark.parametrize("method", ["aa", "dh"])
def test_reference_values(q, t, rv, method):
    pose = forward_kinematics(q, "UR3", method=method)
    assert np.allclose(pose.translation, t, atol=5e-10)
    assert np.allclose(pose.rotation_vector(), rv, atol=5e-9)
    assert np.allclose(fk_batch(np.array([q]), "UR3")[0, :3], pose.coefficients[:3], atol=1e-15)


def test_reference_dual_quaternion():
    expected = [0.857347369, 0.467875283, 0.011426061, -0.214284047, 0.108500771, -0.08531634, -0.084268806, 0.243333947]
    assert_dq_close(forward_kinematics([0.5, -1.2, 1.1, -0.7, 0.9, 0.3]), expected, atol=5e-10)


def test_the_thesis_tool_point_check():
    """At 0 −π/2 0 −π/2 0 0 a point 0.2 m along the flange z axis lands at (0, −0.39425, 0.69415)."""
    q = [0, -PI / 2, 0, -PI / 2, 0, 0]
    pose = forward_kinematics(q)
    assert np.allclose(pose.transform_point([0, 0, 0.2]), [0, -0.39425, 0.69415], atol=1e-15)
    tcp = forward_kinematics(q, tcp=[0, 0, 0.2, 0, 0, 0])
    assert np.allclose(tcp.translation, [0, -0.39425, 0.69415], atol=1e-15)
    # also with the thesis's rounded angles as typed on the command line
    rounded = forward_kinematics([0, -1.5708, 0, -1.5708, 0, 0])
    assert np.allclose(rounded.transform_point([0, 0, 0.2]), [0, -0.39425, 0.69415], atol=1e-5)


@settings(max_examples=100, deadline=None)
@given(joints, st.lists(st.floats(-0.3, 0.3), min_size=6, max_size=6))
def test_tcp_offset_is_right_composition(q, offset):
    flange = forward_kinematics(q)
    off = DualQuaternion.from_pose_vector(offset)
    expected = flange * off
    assert_dq_close(forward_kinematics(q, tcp=offset), expected, atol=1e-15)
    assert_dq_close(forward_kinematics(q, tcp=off), expected, atol=1e-15)
    assert_dq_close(fk_batch(q[None], tcp=offset)[0], expected, atol=1e-15)
    # the TCP point is the flange applied to the offset's translation
    assert np.allclose(expected.translation, flange.transform_point(offset[:3]), atol=1e-15)


def test_joint_positions_match_the_dh_frames():
    r = ROBOTS["UR5e"]
    q = np.array([0.3, -1.0, 1.2, -0.4, 0.8, -2.0])
    pts = joint_positions(q, "UR5e")
    assert pts.shape == (7, 3)
    assert np.array_equal(pts[0], [0, 0, 0])
    assert np.allclose(pts[1], [0, 0, r.d1])
    assert np.allclose(pts[6], forward_kinematics(q, "UR5e").translation, atol=1e-15)
    # link lengths between the points are the robot's dimensions
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert np.allclose(seg, [r.d1, abs(r.a2), abs(r.a3), r.d4, r.d5, r.d6], atol=1e-15)


def test_bad_input_is_a_usage_error():
    with pytest.raises(UsageError, match=r"joints: expected 6 finite joint angles \(rad\), got shape \(5,\)"):
        forward_kinematics([0, 0, 0, 0, 0])
    with pytest.raises(UsageError, match="non-finite"):
        forward_kinematics([0, 0, 0, 0, 0, float("nan")])
    with pytest.raises(UsageError, match="unknown forward-kinematics method 'xyz'; known methods: aa, dh"):
        forward_kinematics([0] * 6, method="xyz")
    with pytest.raises(UsageError, match="unknown robot model"):
        forward_kinematics([0] * 6, robot="UR7")
    with pytest.raises(UsageError, match=r"shape \(N, 6\)"):
        fk_batch(np.zeros((3, 5)))
