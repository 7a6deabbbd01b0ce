"""Motion profiles and trajectories of the mock arm (ur3dq.mock.motion).

Expected values come from the formulas of the protocol reference §13.2
(trapezoid T = D/v + v/a, triangle T = 2√(D/a)), written out here
independently of the code under test.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ur3dq.mock.motion import JointChain, JointRamp, Still, TableTrajectory, Trapezoid, ramp_duration

distances = st.floats(min_value=1e-4, max_value=12.0)
accs = st.floats(min_value=0.01, max_value=40.0)
vels = st.floats(min_value=0.01, max_value=6.3)


def expected_duration(D, a, v):
    if D >= v * v / a:
        return D / v + v / a
    return 2.0 * math.sqrt(D / a)


@settings(max_examples=300, deadline=None)
@given(distances, accs, vels)
def test_trapezoid_duration_matches_the_formula(D, a, v):
    p = Trapezoid.plan(D, a, v)
    assert p.duration == pytest.approx(expected_duration(D, a, v), rel=1e-12)
    assert p.peak <= v * (1 + 1e-12)
    assert p.position(p.duration) == D            # exact landing
    assert p.position(p.duration + 1.0) == D
    assert p.position(0.0) == 0.0 and p.position(-1.0) == 0.0


@settings(max_examples=200, deadline=None)
@given(distances, accs, vels, st.floats(min_value=0.0, max_value=1.0))
def test_trapezoid_speed_is_the_derivative_of_position_and_bounded(D, a, v, frac):
    p = Trapezoid.plan(D, a, v)
    t = frac * p.duration
    h = 1e-6 * p.duration
    if h == 0 or t - h < 0 or t + h > p.duration:
        return
    numeric = (p.position(t + h) - p.position(t - h)) / (2 * h)
    assert numeric == pytest.approx(p.speed(t), rel=1e-4, abs=1e-6 * max(1.0, p.peak))
    assert 0 <= p.speed(t) <= p.peak * (1 + 1e-12)
    # the acceleration never exceeds a: speed changes at most a·Δt
    assert abs(p.speed(t + h) - p.speed(t - h)) <= a * 2 * h * (1 + 1e-6) + 1e-12


@settings(max_examples=200, deadline=None)
@given(distances, accs, vels, st.lists(st.floats(0, 1), min_size=2, max_size=2))
def test_trapezoid_position_is_monotone(D, a, v, fracs):
    p = Trapezoid.plan(D, a, v)
    t1, t2 = sorted(f * p.duration for f in fracs)
    assert p.position(t1) <= p.position(t2) <= D


def test_trapezoid_cases_by_hand():
    # 0.5 rad at a = 1, v = 0.5: trapezoid, 1.5 s; cruise reached at 0.5 s
    p = Trapezoid.plan(0.5, 1.0, 0.5)
    assert (p.duration, p.peak, p.ramp_time) == (1.5, 0.5, 0.5)
    assert p.position(0.5) == pytest.approx(0.125)
    assert p.position(1.0) == pytest.approx(0.375)
    # same distance at v = 1: triangle, peak √(aD)
    q = Trapezoid.plan(0.5, 1.0, 1.0)
    assert q.duration == pytest.approx(2 * math.sqrt(0.5))
    assert q.peak == pytest.approx(math.sqrt(0.5))
    assert Trapezoid.plan(0.0, 1.0, 1.0).duration == 0.0
    with pytest.raises(ValueError):
        Trapezoid.plan(1.0, 0.0, 1.0)


@settings(max_examples=200, deadline=None)
@given(distances, accs, vels, st.floats(min_value=0.05, max_value=50.0), st.floats(0, 1))
def test_stretched_profile_keeps_its_shape_and_lasts_t(D, a, v, t, frac):
    p = Trapezoid.plan(D, a, v)
    s = p.stretched(t)
    k = t / p.duration
    assert s.duration == t
    assert s.position(t) == D
    assert s.position(frac * t) == pytest.approx(p.position(frac * p.duration), rel=1e-9, abs=1e-12)
    assert s.peak == pytest.approx(p.peak / k, rel=1e-12)
    assert s.acc == pytest.approx(p.acc / k ** 2, rel=1e-12)


@settings(max_examples=200, deadline=None)
@given(distances, accs, vels, st.floats(0, 1))
def test_time_before_end_inverts_position(D, a, v, frac):
    p = Trapezoid.plan(D, a, v)
    r = frac * D
    tb = p.time_before_end(r)
    assert 0 <= tb <= p.duration
    assert D - p.position(p.duration - tb) == pytest.approx(r, abs=1e-9 * max(1.0, D))


def test_ramp_duration_uses_the_leading_joint():
    assert ramp_duration([0.3, -1.2, 0.5, 0, 0, 0], 1.5) == pytest.approx(0.8)
    assert ramp_duration([0.0] * 6, 1.5) == 0.0


joint_vectors = st.lists(st.floats(min_value=-6.0, max_value=6.0), min_size=6, max_size=6)


@settings(max_examples=150, deadline=None)
@given(joint_vectors, joint_vectors, accs, vels, st.floats(0.0, 1.0))
def test_single_move_is_synchronised_and_straight(q0, q1, a, v, frac):
    q0, q1 = np.array(q0), np.array(q1)
    delta = q1 - q0
    D = float(np.max(np.abs(delta)))
    if D < 1e-6:
        return
    prof = Trapezoid.plan(D, a, v)
    chain = JointChain(q0, 5.0, [(tuple(q1), prof, 0.0)])
    assert chain.t1 == pytest.approx(5.0 + expected_duration(D, a, v), rel=1e-12)
    t = 5.0 + frac * (chain.t1 - 5.0)
    q, qd = chain.state(t)
    s = prof.position(t - 5.0) / D
    # every joint has covered the same fraction of its own travel: a straight line in joint space
    assert np.allclose(np.array(q), q0 + s * delta, rtol=0, atol=1e-12 * (1 + np.abs(q0).max() + D))
    assert np.allclose(np.array(qd), delta / D * prof.speed(t - 5.0), atol=1e-9)
    # all joints finish together, exactly on the target tuple
    end_q, end_qd = chain.state(chain.t1)
    assert end_q is chain.q_end and end_q == tuple(float(x) for x in q1)
    assert end_qd == (0.0,) * 6


def test_blended_chain_cuts_the_corner_without_stopping():
    A = np.zeros(6)
    B = np.array([1.0, 0, 0, 0, 0, 0])
    C = np.array([1.0, 1.0, 0, 0, 0, 0])
    p1 = Trapezoid.plan(1.0, 2.0, 1.0)   # ramps of 0.5 s
    p2 = Trapezoid.plan(1.0, 2.0, 1.0)
    overlap = 0.4
    chain = JointChain(A, 0.0, [(tuple(B), p1, 0.0), (tuple(C), p2, overlap)])
    assert chain.starts == [0.0, p1.duration - overlap]
    assert chain.t1 == pytest.approx(p1.duration + p2.duration - overlap)
    times = np.linspace(0.05, chain.t1 - 0.05, 400)
    middle = np.linspace(p1.ramp_time, chain.t1 - p2.ramp_time, 400)
    speeds = [np.linalg.norm(chain.state(t)[1]) for t in middle]
    assert min(speeds) > 0.5                       # never stops at the via point
    # it does not pass through B: the closest approach is off the corner
    closest = min(np.linalg.norm(np.array(chain.state(t)[0]) - B) for t in times)
    assert closest > 0.01
    # velocity is continuous at the start of the second move
    t2 = chain.starts[1]
    before = np.array(chain.state(t2 - 1e-7)[1])
    after = np.array(chain.state(t2 + 1e-7)[1])
    assert np.allclose(before, after, atol=1e-5)
    # convex hull: joint 0 stays in [0, 1], joint 1 in [0, 1]
    qs = np.array([chain.state(t)[0] for t in times])
    assert qs[:, 0].min() >= 0 and qs[:, 0].max() <= 1 + 1e-12
    assert qs[:, 1].min() >= 0 and qs[:, 1].max() <= 1 + 1e-12
    assert chain.state(chain.t1)[0] == (1.0, 1.0, 0.0, 0.0, 0.0, 0.0)


@settings(max_examples=100, deadline=None)
# speeds without subnormals: a ramp from 1e-313 rad/s lasts a subnormal time, whose rounding breaks a 1e-12
# ratio (found by hypothesis under load in one run; physically both are standing still)
@given(joint_vectors, st.lists(st.floats(-3, 3, allow_subnormal=False), min_size=6, max_size=6), st.floats(0.1, 40.0),
       st.floats(0, 1))
def test_ramp_decelerates_the_leading_joint_at_a(q0, qd0, a, frac):
    qd0 = np.array(qd0)
    T = ramp_duration(qd0, a)
    if T == 0:
        return
    ramp = JointRamp(q0, qd0, 2.0, T)
    u = frac * T
    q, qd = ramp.state(2.0 + u)
    assert np.allclose(qd, qd0 * (1 - u / T), atol=1e-12)
    assert np.allclose(q, np.array(q0) + qd0 * u - 0.5 * qd0 / T * u * u, atol=1e-12)
    lead = np.max(np.abs(qd0))
    assert lead / T == pytest.approx(a, rel=1e-12)         # the leading joint decelerates at a
    assert ramp.state(2.0 + T)[0] is ramp.q_end
    assert np.allclose(ramp.q_end, np.array(q0) + 0.5 * qd0 * T, atol=1e-12)


def test_still_and_table():
    s = Still((1, 2, 3, 4, 5, 6))
    assert s.state(123.0) == ((1.0, 2.0, 3.0, 4.0, 5.0, 6.0), (0.0,) * 6)
    tab = TableTrajectory([1.0, 2.0, 4.0], [[0] * 6, [1] * 6, [3] * 6], q_end=(3.0,) * 6)
    q, qd = tab.state(3.0)
    assert q == (2.0,) * 6 and qd == (1.0,) * 6
    assert tab.state(0.0)[0] == (0.0,) * 6
    assert tab.state(4.0)[0] is tab.q_end
    with pytest.raises(ValueError):
        TableTrajectory([0.0], [[0] * 6])
