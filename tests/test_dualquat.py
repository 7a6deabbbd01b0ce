"""ur3dq.dualquat: the DualQuaternion type, array kernels and validators."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pyquaternion import Quaternion

from helpers_dq import assert_dq_close, dq_distance
from ur3dq import dualquat as dqm
from ur3dq.dualquat import DualQuaternion
from ur3dq.errors import UsageError

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)


@st.composite
def unit_quaternions(draw):
    v = np.array([draw(finite) for _ in range(4)])
    n = np.linalg.norm(v)
    if n < 1e-3:
        v, n = np.array([1.0, 0, 0, 0]), 1.0
    return v / n


@st.composite
def poses(draw):
    r = draw(unit_quaternions())
    t = np.array([draw(finite) for _ in range(3)])
    return DualQuaternion.from_rotation_translation(r, t), r, t


def pyq(v):
    return Quaternion(*v)


def test_quat_multiply_is_hamilton():
    i, j, k = [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]
    assert np.array_equal(dqm.quat_multiply(i, j), [0, 0, 0, 1])
    assert np.array_equal(dqm.quat_multiply(j, k), [0, 1, 0, 0])
    assert np.array_equal(dqm.quat_multiply(k, i), [0, 0, 1, 0])
    assert np.array_equal(dqm.quat_multiply(i, i), [-1, 0, 0, 0])


@settings(max_examples=200, deadline=None)
@given(unit_quaternions(), unit_quaternions())
def test_quat_multiply_matches_pyquaternion(a, b):
    expected = (pyq(a) * pyq(b)).elements
    assert np.allclose(dqm.quat_multiply(a, b), expected, atol=1e-15)


@settings(max_examples=200, deadline=None)
@given(poses(), poses())
def test_composition_is_the_matrix_product(pa, pb):
    a, _, _ = pa
    b, _, _ = pb
    assert np.allclose((a * b).as_matrix(), a.as_matrix() @ b.as_matrix(), atol=1e-14)


@settings(max_examples=200, deadline=None)
@given(poses(), poses())
def test_thesis_pair_composition(pa, pb):
    """(q1, p1)(q2, p2) = (q1 q2, q1 p2 q1* + p1) is the dual-quaternion product."""
    a, q1, p1 = pa
    b, q2, p2 = pb
    q = pyq(q1) * pyq(q2)
    p = pyq(q1).rotate(p2) + p1
    assert_dq_close(a * b, DualQuaternion.from_pair(q, p), atol=1e-14)
    rq, rp = (a * b).to_pair()
    assert isinstance(rq, Quaternion)
    assert np.allclose(rp, p, atol=1e-14)


@settings(max_examples=200, deadline=None)
@given(poses(), st.tuples(finite, finite, finite))
def test_transform_point_and_inverse(pa, point):
    a, r, t = pa
    p = np.array(point)
    expected = pyq(r).rotate(p) + t
    assert np.allclose(a.transform_point(p), expected, atol=1e-14)
    assert np.allclose(a.inverse().transform_point(expected), p, atol=1e-13)
    assert_dq_close(a * a.inverse(), DualQuaternion.identity(), atol=1e-14)
    assert_dq_close(a.inverse(), a.conjugate(), atol=1e-15)


def test_inverse_of_a_non_unit_value():
    a = DualQuaternion([2, 0, 0, 0], [0, 1, 0, 0])
    prod = (a * a.inverse()).coefficients
    assert np.allclose(prod, [1, 0, 0, 0, 0, 0, 0, 0], atol=1e-15)


def test_parts_are_pyquaternions():
    a = DualQuaternion.from_rotation_translation(Quaternion(axis=[0, 0, 1], angle=0.3), [0.1, 0.2, 0.3])
    assert isinstance(a.real, Quaternion) and isinstance(a.dual, Quaternion) and isinstance(a.rotation, Quaternion)
    assert np.allclose(a.real.elements, a.coefficients[:4])
    assert np.allclose(a.dual.elements, a.coefficients[4:])
    # d = ½ t ⊗ r
    expected_dual = 0.5 * Quaternion(0, 0.1, 0.2, 0.3) * a.real
    assert np.allclose(a.dual.elements, expected_dual.elements, atol=1e-16)
    assert np.allclose(a.translation, [0.1, 0.2, 0.3], atol=1e-16)


@pytest.mark.parametrize("axis", [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [0, 1, 1]])
@pytest.mark.parametrize("angle", [0.0, 1e-9, 0.5, 2.0, math.pi - 1e-9, math.pi])
def test_matrix_round_trip_every_shepperd_branch(axis, angle):
    q = Quaternion(axis=axis, angle=angle)
    a = DualQuaternion.from_rotation_translation(q, [0.3, -0.2, 0.1])
    m = a.as_matrix()
    assert np.allclose(m[:3, :3], q.rotation_matrix, atol=1e-15)
    back = DualQuaternion.from_matrix(m)
    assert back.real.w >= 0
    assert_dq_close(back, a, atol=1e-15)


def test_from_matrix_rejects_bad_shape():
    with pytest.raises(UsageError, match="4x4"):
        DualQuaternion.from_matrix(np.eye(3))


@settings(max_examples=300, deadline=None)
@given(unit_quaternions(), st.tuples(finite, finite, finite))
def test_pose_vector_round_trip(r, t):
    a = DualQuaternion.from_rotation_translation(r, t)
    p = a.to_pose_vector()
    assert np.linalg.norm(p[3:]) <= math.pi + 2e-12
    assert_dq_close(DualQuaternion.from_pose_vector(p), a, atol=1e-14)


@pytest.mark.parametrize("k", range(1, 16))
def test_rotation_vector_accurate_near_zero(k):
    angle = 10.0 ** -k
    axis = np.array([0.6, 0.0, 0.8])
    q = np.array([math.cos(angle / 2), *(math.sin(angle / 2) * axis)])
    rv = dqm.rotation_vector_from_quat(q)
    assert np.allclose(rv, angle * axis, rtol=1e-14, atol=0)
    back = dqm.quat_from_rotation_vector(angle * axis)
    assert np.allclose(back, q, rtol=0, atol=1e-17)


@pytest.mark.parametrize("k", range(1, 12))
def test_rotation_vector_accurate_near_pi(k):
    angle = math.pi - 10.0 ** -k
    axis = np.array([0.0, -0.6, 0.8])
    q = np.array([math.cos(angle / 2), *(math.sin(angle / 2) * axis)])
    rv = dqm.rotation_vector_from_quat(q)
    assert np.allclose(rv, angle * axis, rtol=1e-15, atol=1e-15)


def test_rotation_vector_convention_at_pi():
    # 180° about an axis: the vector with z > 0, else y > 0, else x > 0
    assert np.allclose(dqm.rotation_vector_from_quat([0, 0, 0.6, -0.8]), [0, -0.6 * math.pi, 0.8 * math.pi])
    assert np.allclose(dqm.rotation_vector_from_quat([0, 0, -1, 0]), [0, math.pi, 0])
    assert np.allclose(dqm.rotation_vector_from_quat([0, -1, 0, 0]), [math.pi, 0, 0])
    # either sign of the quaternion, and w of rounding size, give the same vector
    for q in ([1e-17, 0, 0.6, -0.8], [-1e-17, 0, 0.6, -0.8], [1e-17, 0, -0.6, 0.8]):
        rv = dqm.rotation_vector_from_quat(q)
        assert rv[2] > 0
        assert np.allclose(rv, [0, -0.6 * math.pi, 0.8 * math.pi], atol=1e-15)
        # and it still describes the same rotation exactly (q up to sign)
        back = dqm.quat_from_rotation_vector(rv)
        qn = np.array(q) / np.linalg.norm(q)
        assert min(np.abs(back - qn).max(), np.abs(back + qn).max()) < 1e-15


def test_rotation_vector_is_sign_insensitive():
    q = np.array([0.3, 0.1, -0.5, 0.2])
    q /= np.linalg.norm(q)
    assert np.allclose(dqm.rotation_vector_from_quat(q), dqm.rotation_vector_from_quat(-q), atol=1e-15)


def test_isclose_treats_minus_sigma_as_equal():
    a = DualQuaternion.from_pose_vector([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    assert a.isclose(-a)
    assert not a.isclose(DualQuaternion.from_pose_vector([0.1, 0.2, 0.3 + 1e-6, 0.4, 0.5, 0.6]), atol=1e-9)
    assert a.isclose(DualQuaternion.from_pose_vector([0.1, 0.2, 0.3 + 1e-12, 0.4, 0.5, 0.6]), atol=1e-9)


def test_repr_is_the_thesis_notation():
    a = DualQuaternion.from_rotation_translation(Quaternion(axis=[0, 0, 1], angle=math.pi / 2), [0.1, -0.2, 0.3])
    text = repr(a)
    assert re.fullmatch(r"\(\[\S+ [+-] \S+i [+-] \S+j [+-] \S+k\], <\S+, \S+, \S+>\)", text), text
    assert text == "([0.707106781 + 0i + 0j + 0.707106781k], <0.1, -0.2, 0.3>)"


def test_immutable_and_coefficients_are_copies():
    a = DualQuaternion.identity()
    with pytest.raises(AttributeError):
        a.foo = 1
    c = a.coefficients
    c[0] = 5.0
    assert a.coefficients[0] == 1.0


def test_from_coefficients_validates():
    with pytest.raises(UsageError, match=r"expected 8 finite numbers .* got shape \(7,\)"):
        DualQuaternion.from_coefficients([1, 0, 0, 0, 0, 0, 0])
    ok = DualQuaternion.from_coefficients([1, 0, 0, 0, 0, 0.05, 0, 0])
    assert np.allclose(ok.translation, [0.1, 0, 0])


def test_dq_normalize_projects_onto_unit_dual_quaternions():
    raw = np.array([2.0, 0.2, -0.4, 0.6, 0.3, 1.0, 0.1, -0.2])
    n = dqm.dq_normalize(raw)
    assert np.isclose(np.linalg.norm(n[:4]), 1.0, atol=1e-15)
    assert abs(n[:4] @ n[4:]) < 1e-15
    assert dq_distance(dqm.dq_normalize(n), n) < 1e-15


def test_kernels_broadcast_over_batches():
    rng = np.random.default_rng(3)
    r = rng.normal(size=(50, 4))
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    t = rng.normal(size=(50, 3))
    dq = dqm.dq_from_rotation_translation(r, t)
    assert dq.shape == (50, 8)
    assert np.allclose(dqm.dq_translation(dq), t, atol=1e-14)
    m = dqm.dq_to_matrix(dq)
    back = dqm.dq_from_matrix(m)
    assert np.all(back[:, 0] >= 0)
    assert np.allclose(back, dqm.dq_canonical(dq), atol=1e-14)
    prod = dqm.dq_multiply(dq, dqm.dq_conjugate(dq))
    assert np.allclose(prod, np.tile([1, 0, 0, 0, 0, 0, 0, 0], (50, 1)), atol=1e-14)
    pv = dqm.dq_to_pose_vector(dq)
    assert dq_distance(dqm.dq_from_pose_vector(pv), dq).max() < 1e-14


# --- validators --------------------------------------------------------------

@pytest.mark.parametrize(
    "value, pattern",
    [
        ([1, 0, 0, 0, 0, 0, 0], r"pose: expected 8 finite numbers \(rw rx ry rz dw dx dy dz\), got shape \(7,\)"),
        ("abc", r"pose: expected 8 finite numbers"),
        ([1, 0, 0, 0, 0, 0, 0, float("nan")], r"got a non-finite value at index 7: nan"),
        ([1, 0, 0, float("inf"), 0, 0, 0, 0], r"got a non-finite value at index 3: inf"),
        ([1.01, 0, 0, 0, 0, 0, 0, 0], r"expected a unit real part \(\|r\| = 1 within 1e-06\), got \|r\| = 1.01"),
        ([1, 0, 0, 0, 0.001, 0, 0, 0], r"expected the dual part orthogonal to the real part \(r·d = 0 within 1e-06\), got r·d = 0.001"),
    ],
)
def test_check_dual_quaternion_messages(value, pattern):
    with pytest.raises(ValueError, match=pattern) as info:
        dqm.check_dual_quaternion(value)
    assert isinstance(info.value, UsageError)


def test_check_dual_quaternion_tolerances_and_rows():
    dqm.check_dual_quaternion([1 + 9e-7, 0, 0, 0, 9e-7, 0, 0, 0])
    batch = np.tile([1.0, 0, 0, 0, 0, 0, 0, 0], (4, 1))
    batch[2, 0] = 1.5
    with pytest.raises(UsageError, match="at row 2, got \\|r\\| = 1.5"):
        dqm.check_dual_quaternion(batch, name="poses")


def test_check_quaternion_and_pose_vector_messages():
    with pytest.raises(UsageError, match=r"rotation: expected a unit quaternion \(\|q\| = 1 within 1e-06\), got \|q\| = 2"):
        dqm.check_quaternion([0, 2, 0, 0], name="rotation")
    with pytest.raises(UsageError, match=r"pose vector: expected 6 finite numbers \(x y z rx ry rz\), got shape \(5,\)"):
        DualQuaternion.from_pose_vector([0, 0, 0, 0, 0])
    with pytest.raises(UsageError, match=r"translation: expected 3 finite numbers, got shape \(4,\)"):
        DualQuaternion.from_rotation_translation([1, 0, 0, 0], [0, 0, 0, 0])


def test_repr_writes_negative_parts_with_a_minus_sign():
    a = DualQuaternion.from_rotation_translation(Quaternion(0.5, -0.5, 0.5, -0.5), [0.0, -0.19425, 0.69415])
    assert repr(a) == "([0.5 - 0.5i + 0.5j - 0.5k], <0, -0.19425, 0.69415>)"
