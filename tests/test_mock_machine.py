"""The simulated arm (ur3dq.mock.machine.Machine), mostly with a fake clock.

Durations are checked against the trapezoid formulas of the protocol
reference §13.2 written out here; Cartesian paths against geometry computed
in the tests with ur3dq.kinematics (helper A's forward kinematics).
"""

import math
import threading
import time

import numpy as np
import pytest
import urx.urrobot
from hypothesis import given, settings
from hypothesis import strategies as st

from ur3dq.kinematics import forward_kinematics
from ur3dq.mock.machine import KNOWN_FUNCTIONS, Machine

HOME = (0.0, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0)
BENT = (0.3, -1.2, 1.3, -1.5, -1.4, 0.2)       # away from every singularity


class Clock:
    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


@pytest.fixture
def rig():
    """A machine on a fake clock, with the messages it sent."""
    made = []

    def factory(joints=HOME, **kwargs):
        clock = Clock()
        messages = []
        m = Machine("UR3", joints, clock=clock, on_message=lambda k, t: messages.append((k, t)), **kwargs)
        made.append(m)
        return m, clock, messages

    yield factory
    for m in made:
        m.close()


def trapezoid_T(D, a, v):
    return D / v + v / a if D >= v * v / a else 2 * math.sqrt(D / a)


def errors(messages):
    return [t for k, t in messages if k == "runtime_exception"]


def tcp_position(q, tcp=None):
    return np.asarray(forward_kinematics(q, "UR3", tcp=tcp).translation)


# ---------------------------------------------------------------------------
# movej
def test_movej_duration_exact_landing_and_program_running(rig):
    m, clock, messages = rig()
    target = [0.5, -1.2, 0.3, -1.5, 0.2, 0.1]
    t0 = clock.t
    m.submit("movej([0.5,-1.2,0.3,-1.5,0.2,0.1], a=1.2, v=0.6, r=0)")
    D = max(abs(a - b) for a, b in zip(target, HOME))
    T = trapezoid_T(D, 1.2, 0.6)
    assert m.sample().program_running
    clock.t = t0 + T - 1e-6
    s = m.sample()
    assert s.program_running and s.moving and s.q_actual != tuple(target)
    clock.t = t0 + T
    s = m.sample()
    assert s.q_actual == tuple(target)           # bit-exact
    assert s.q_target == s.q_actual and s.qd_actual == (0.0,) * 6
    assert not s.program_running and not s.moving
    assert errors(messages) == []


def test_movej_joints_are_synchronised_on_a_straight_line(rig):
    m, clock, _ = rig()
    target = np.array([1.0, -1.0, 0.5, -2.0, 0.4, -0.3])
    start = np.array(HOME)
    t0 = clock.t
    m.submit("movej([1.0,-1.0,0.5,-2.0,0.4,-0.3], a=2, v=1)")
    delta = target - start
    D = np.max(np.abs(delta))
    T = trapezoid_T(D, 2, 1)
    for frac in (0.1, 0.3, 0.5, 0.8, 0.95):
        clock.t = t0 + frac * T
        s = m.sample()
        covered = (np.array(s.q_actual) - start) / delta
        assert np.allclose(covered, covered[0], atol=1e-12)           # same fraction on every joint
        speed_dir = np.array(s.qd_actual) / delta
        assert np.allclose(speed_dir, speed_dir[0], atol=1e-12)
    clock.t = t0 + T / 2                                               # cruise: leading joint at v
    assert max(abs(v) for v in m.sample().qd_actual) == pytest.approx(1.0)


def test_movej_with_t_stretches_to_t(rig):
    m, clock, _ = rig()
    t0 = clock.t
    m.submit("movej([0.2,-1.5707963267948966,0,-1.5707963267948966,0,0], a=1.4, v=1.05, t=4)")
    clock.t = t0 + 4 - 1e-9
    assert m.sample().program_running
    clock.t = t0 + 4
    s = m.sample()
    assert not s.program_running and s.q_actual[0] == 0.2


def test_speed_fraction_scales_time(rig):
    m, clock, _ = rig()
    m.set_speed_fraction(0.5)
    t0 = clock.t
    m.submit("movej([0.5,-1.5707963267948966,0,-1.5707963267948966,0,0], a=1, v=0.5)")
    T = trapezoid_T(0.5, 1, 0.5) / 0.5
    clock.t = t0 + T - 1e-6
    assert m.sample().program_running
    clock.t = t0 + T
    s = m.sample()
    assert not s.program_running and s.q_actual[0] == 0.5 and s.speed_scaling == 0.5


def test_movej_to_the_current_joints_ends_at_once(rig):
    m, clock, messages = rig()
    m.submit("movej([0,-1.5707963267948966,0,-1.5707963267948966,0,0])")
    assert not m.sample().program_running and errors(messages) == []


@pytest.mark.parametrize("program, fragment", [
    ("movej([7,0,0,0,0,0], a=1, v=1)", "joint 0 target 7 rad is outside its limits"),
    ("movej([0,-1.57,0,-1.57,0,-6.3], a=1, v=1)", "joint 5 target"),
    ("movej([1,-1.5707963267948966,0,-1.5707963267948966,0,0], a=1, v=3.2)", "joint 0 would move at 3.2 rad/s"),
    ("movej([1,-1.5707963267948966,0,-1.5707963267948966,0,0], a=41, v=1)", "joint 0 would accelerate at 41"),
    ("movej([1,-1.5707963267948966,0,-1.5707963267948966,0,0], a=0, v=1)", "need a > 0"),
    ("movej([1,0,0,0,0], a=1, v=1)", "list of 6 numbers"),
    ("movej([1,-1.5707963267948966,0,-1.5707963267948966,0,0], b=1)", "no argument 'b'"),
])
def test_limits_and_bad_arguments_refuse_without_motion(rig, program, fragment):
    m, clock, messages = rig()
    m.submit(program)
    clock.t += 5
    s = m.sample()
    assert s.q_actual == HOME and not s.program_running
    errs = errors(messages)
    assert len(errs) == 1 and errs[0].startswith("1: ") and fragment in errs[0]
    assert s.last_error == errs[0]


def test_wrist_speed_limit_is_twice_the_base_limit(rig):
    m, clock, messages = rig()
    # 4 rad/s on wrist 3 (limit 2π) is allowed; on the base (limit π) it is not
    m.submit("movej([0,-1.5707963267948966,0,-1.5707963267948966,0,2], a=10, v=4)")
    assert errors(messages) == [] and m.sample().program_running


# ---------------------------------------------------------------------------
# aborts and stops
def test_new_program_aborts_with_the_running_moves_acceleration(rig):
    m, clock, messages = rig()
    t0 = clock.t
    m.submit("movej([2,-1.5707963267948966,0,-1.5707963267948966,0,0], a=0.5, v=0.5)")   # ramps of 1 s
    clock.t = t0 + 2.0                                             # cruising at 0.5 rad/s
    s = m.sample()
    assert s.qd_actual[0] == pytest.approx(0.5)
    q_abort = s.q_actual[0]
    m.submit("movej([0,-1.5707963267948966,0,-1.5707963267948966,0,0], a=0.5, v=0.5)")
    # ramp: 0.5 rad/s down at 0.5 rad/s² → 1 s, 0.25 rad further
    clock.t = t0 + 2.5
    s = m.sample()
    assert s.qd_actual[0] == pytest.approx(0.25) and s.program_running
    clock.t = t0 + 3.0
    s = m.sample()
    assert s.q_actual[0] == pytest.approx(q_abort + 0.25) and s.qd_actual[0] == pytest.approx(0.0, abs=1e-12)
    # then the new move, back to 0 from there
    D = q_abort + 0.25
    T = trapezoid_T(D, 0.5, 0.5)
    clock.t = t0 + 3.0 + T / 2
    assert m.sample().qd_actual[0] < 0
    clock.t = t0 + 3.0 + T
    s = m.sample()
    assert s.q_actual == HOME and not s.program_running
    assert errors(messages) == []


def test_urx_stopj_program_stops_at_its_own_deceleration(rig):
    m, clock, _ = rig()
    t0 = clock.t
    m.submit("movej([2,-1.5707963267948966,0,-1.5707963267948966,0,0], a=0.5, v=0.5)")
    clock.t = t0 + 2.0
    q_abort = m.sample().q_actual[0]
    m.submit("stopj(1.5)")
    T_stop = 0.5 / 1.5
    clock.t = t0 + 2.0 + T_stop / 2
    s = m.sample()
    assert s.program_running and s.qd_actual[0] == pytest.approx(0.25)
    clock.t = t0 + 2.0 + T_stop - 1e-6
    assert m.sample().program_running
    clock.t = t0 + 2.0 + T_stop
    s = m.sample()
    assert not s.program_running and not s.moving
    assert s.q_actual[0] == pytest.approx(q_abort + 0.5 * 0.5 * T_stop)


def test_stopj_method_and_stopl_program(rig):
    m, clock, _ = rig(joints=BENT)
    t0 = clock.t
    m.submit("movej([1.3,-1.2,1.3,-1.5,-1.4,0.2], a=1, v=0.5)")
    clock.t = t0 + 1.0
    m.stopj(2.0)
    clock.t = t0 + 1.0 + 0.25 - 1e-6
    assert m.sample().moving
    clock.t = t0 + 1.25
    s = m.sample()
    assert not s.moving and not s.program_running
    # stopl decelerates the TCP speed: duration = tcp speed / a
    t1 = clock.t
    m.submit("movel(p[%s], a=0.5, v=0.1)" % ",".join(repr(float(x)) for x in _shifted_pose(s.q_actual, dx=0.15)))
    clock.t = t1 + 0.8                                             # cruising at 0.1 m/s
    m.submit("stopl(0.4)")
    clock.t = t1 + 0.8 + 0.25 - 1e-3
    assert m.sample().moving
    clock.t = t1 + 0.8 + 0.25 + 1e-3
    assert not m.sample().moving


def test_halt_stops_within_the_maximum_acceleration(rig):
    m, clock, _ = rig()
    t0 = clock.t
    m.submit("movej([3,-1.5707963267948966,0,-1.5707963267948966,0,0], a=3, v=3)")
    clock.t = t0 + 1.0                                            # at 3 rad/s
    m.halt()
    clock.t = t0 + 1.0 + 3 / 40 + 1e-9
    s = m.sample()
    assert not s.moving and not s.program_running
    assert s.q_actual[0] < 3


def test_can_move_false_refuses_motion(rig):
    allowed = {"value": False}
    m, clock, messages = rig(can_move=lambda: allowed["value"])
    m.submit("movej([1,-1.5707963267948966,0,-1.5707963267948966,0,0])")
    assert m.sample().q_actual == HOME
    assert "cannot move" in errors(messages)[0]
    allowed["value"] = True
    m.submit("movej([1,-1.5707963267948966,0,-1.5707963267948966,0,0])")
    assert m.sample().program_running and len(errors(messages)) == 1


def test_can_move_turning_false_during_motion_halts_by_itself():
    allowed = {"value": True}
    m = Machine("UR3", HOME, can_move=lambda: allowed["value"])
    try:
        m.submit("movej([3,-1.5707963267948966,0,-1.5707963267948966,0,0], a=1, v=0.5)")   # ~7 s
        allowed["value"] = False
        deadline = time.monotonic() + 3.0
        while m.sample().moving and time.monotonic() < deadline:
            time.sleep(0.01)
        s = m.sample()
        assert not s.moving and not s.program_running
        assert s.q_actual[0] < 1.0
    finally:
        m.close()


# ---------------------------------------------------------------------------
# programs
def test_syntax_error_moves_nothing_and_reports_the_line(rig):
    m, clock, messages = rig()
    m.submit("def p():\nmovej([1,-1.5707963267948966,0,-1.5707963267948966,0,0])\nfoo(1)\nend")
    clock.t += 10
    s = m.sample()
    assert s.q_actual == HOME and not s.program_running
    assert errors(messages) == ["3: unknown function 'foo' (not supported by the mock controller)"]


def test_runtime_error_stops_the_program_where_it_happens(rig):
    m, clock, messages = rig()
    t0 = clock.t
    m.submit("def p():\nmovej([0.5,-1.5707963267948966,0,-1.5707963267948966,0,0], a=1, v=1)\n"
             "movej([9,0,0,0,0,0])\ntextmsg(\"never\")\nend")
    clock.t = t0 + 10
    s = m.sample()
    assert s.q_actual[0] == 0.5 and not s.program_running
    errs = errors(messages)
    assert len(errs) == 1 and errs[0].startswith("3: movej(): joint 0 target 9")
    assert ("text", "never") not in messages


def test_sleep_and_textmsg_in_virtual_time(rig):
    m, clock, messages = rig()
    t0 = clock.t
    m.submit("def p():\ntextmsg(\"a\")\nsleep(2.5)\ntextmsg(\"b\", 7)\nend")
    assert messages == [("text", "a")]
    assert m.sample().program_running
    clock.t = t0 + 2.4999
    assert m.sample().program_running and messages == [("text", "a")]
    clock.t = t0 + 2.5
    assert not m.sample().program_running
    assert messages == [("text", "a"), ("text", "b7")]


def test_instant_programs_are_not_running_after_submit(rig):
    m, _, messages = rig()
    m.submit("textmsg(\"x\")")
    assert not m.sample().program_running and messages == [("text", "x")]


def test_settings_tcp_payload_digital_outputs(rig):
    m, _, messages = rig()
    for prog in ["set_tcp(p[0.0, 0.0, 0.1, 0.0, 0.0, 0.0])", "set_payload(1.5, (0,0,0.05))",
                 "digital_out[3]=True", "digital_out[8]=True", "set_standard_digital_out(0, True)",
                 "set_configurable_digital_out(1, True)", "set_digital_out(3, False)",
                 "set_tool_digital_out(1, True)"]:
        m.submit(prog)
    s = m.sample()
    assert errors(messages) == []
    assert s.tcp == (0.0, 0.0, 0.1, 0.0, 0.0, 0.0)
    assert (s.payload_mass, s.payload_cog) == (1.5, (0.0, 0.0, 0.05))
    assert s.digital_out == (1 << 0) | (1 << 9) | (1 << 16) | (1 << 17)
    m.submit("set_payload(2.0)")
    m.submit("set_payload_cog([0.1, 0, 0])")
    s = m.sample()
    assert (s.payload_mass, s.payload_cog) == (2.0, (0.1, 0.0, 0.0))
    m.submit("def p():\nif get_standard_digital_out(0):\ntextmsg(\"on\")\nend\nend")
    assert messages[-1] == ("text", "on")


def test_secondary_program_runs_alongside_and_may_not_wait(rig):
    m, clock, messages = rig()
    t0 = clock.t
    m.submit("movej([1,-1.5707963267948966,0,-1.5707963267948966,0,0], a=1, v=1)")
    clock.t = t0 + 0.5
    m.submit("sec s():\nset_standard_digital_out(2, True)\nend")
    m.submit("sec s():\nsleep(1)\nend")
    m.submit("sec s():\nmovej([0,-1.5707963267948966,0,-1.5707963267948966,0,0])\nend")
    assert len(errors(messages)) == 2
    assert all("not allowed in a secondary program" in e for e in errors(messages))
    s = m.sample()
    assert s.digital_out == 4 and s.moving                    # the main program goes on
    clock.t = t0 + 2.0
    assert m.sample().q_actual[0] == 1.0


def test_blended_movej_does_not_stop_at_the_via_point(rig):
    m, clock, messages = rig(joints=BENT)
    t0 = clock.t
    via = [0.8, -1.2, 1.3, -1.5, -1.4, 0.2]
    end = [0.8, -0.8, 1.3, -1.5, -1.4, 0.2]
    m.submit("def p():\nmovej([0.8,-1.2,1.3,-1.5,-1.4,0.2], a=1, v=0.5, r=0.05)\n"
             "movej([0.8,-0.8,1.3,-1.5,-1.4,0.2], a=1, v=0.5, r=0)\nend")
    assert errors(messages) == []
    T1 = trapezoid_T(0.5, 1, 0.5)
    T2 = trapezoid_T(0.4, 1, 0.5)
    times = np.linspace(t0 + 0.6, t0 + T1 + T2 - 0.6, 200)
    speeds = []
    for t in times:
        clock.t = float(t)
        speeds.append(max(abs(v) for v in m.sample().qd_actual))
    assert min(speeds) > 0.05                                  # never stands still in between
    clock.t = t0 + T1 + T2                                     # blending saves time
    s = m.sample()
    assert s.q_actual == tuple(end) and not s.program_running
    # without blending it takes the sum of both
    m2, clock2, _ = rig(joints=BENT)
    t2 = clock2.t
    m2.submit("def p():\nmovej([0.8,-1.2,1.3,-1.5,-1.4,0.2], a=1, v=0.5)\nmovej([0.8,-0.8,1.3,-1.5,-1.4,0.2], a=1, v=0.5)\nend")
    clock2.t = t2 + T1
    assert m2.sample().q_actual == tuple(via) and m2.sample().program_running
    clock2.t = t2 + T1 + T2 - 1e-6
    assert m2.sample().program_running


def test_movej_to_a_pose_lands_on_the_pose_near_the_current_joints(rig):
    m, clock, messages = rig(joints=BENT)
    goal = (0.5, -1.0, 1.1, -1.7, -1.3, 0.4)
    pose = forward_kinematics(goal, "UR3").to_pose_vector()
    m.submit("movej(p[%s], a=1, v=1)" % ",".join(repr(float(x)) for x in pose))
    clock.t += 10
    s = m.sample()
    assert errors(messages) == []
    assert np.allclose(s.q_actual, goal, atol=1e-9)
    assert s.pose_hint == tuple(float(x) for x in pose)


def _shifted_pose(q, dx=0.0, dy=0.0, dz=0.0, tcp=None):
    pose = np.array(forward_kinematics(q, "UR3", tcp=tcp).to_pose_vector(), dtype=float)
    pose[:3] += (dx, dy, dz)
    return pose


def _distance_to_segment(p, a, b):
    ab = b - a
    u = np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0, 1)
    return float(np.linalg.norm(p - (a + u * ab)))


def test_movel_is_a_straight_tool_line_and_lands_on_the_pose(rig):
    m, clock, messages = rig(joints=BENT)
    tcp = (0.0, 0.0, 0.1, 0.0, 0.0, 0.0)
    m.submit("set_tcp(p[0.0, 0.0, 0.1, 0.0, 0.0, 0.0])")
    a = tcp_position(BENT, tcp)
    goal = _shifted_pose(BENT, dx=0.08, dy=-0.05, dz=0.06, tcp=tcp)
    b = goal[:3]
    t0 = clock.t
    m.submit("movel(p[%s], a=0.5, v=0.1, r=0)" % ",".join(repr(float(x)) for x in goal))
    assert errors(messages) == []
    L = float(np.linalg.norm(b - a))
    T = trapezoid_T(L, 0.5, 0.1)
    for frac in np.linspace(0.05, 0.95, 19):
        clock.t = t0 + frac * T
        s = m.sample()
        assert s.program_running
        p = tcp_position(s.q_actual, tcp)
        assert _distance_to_segment(p, a, b) < 2e-6
    clock.t = t0 + T / 2
    s = m.sample()
    # the tool moves at v along the line at mid-path
    h = 1e-3
    p1 = tcp_position(np.array(s.q_actual) + h * np.array(s.qd_actual), tcp)
    assert np.linalg.norm(p1 - tcp_position(s.q_actual, tcp)) / h == pytest.approx(0.1, rel=1e-3)
    clock.t = t0 + T
    s = m.sample()
    assert not s.program_running
    assert np.allclose(tcp_position(s.q_actual, tcp), b, atol=1e-9)
    assert s.pose_hint == tuple(float(x) for x in goal)


def test_urx_movels_program_blends_and_ends_on_the_last_pose(rig):
    m, clock, messages = rig(joints=BENT)
    p0 = _shifted_pose(BENT)
    poses = [p0 + [dx, dy, 0, 0, 0, 0] for dx, dy in ((0.05, 0), (0.05, 0.05), (0.0, 0.05))]
    body = "".join("movel(p[%s], a=0.5, v=0.1, r=%s)\n" % (",".join(repr(float(x)) for x in p), r)
                   for p, r in zip(poses, (0.01, 0.01, 0)))
    t0 = clock.t
    m.submit("def myProg():\n" + body + "end")
    assert errors(messages) == []
    T_each = trapezoid_T(0.05, 0.5, 0.1)
    clock.t = t0 + 3 * T_each - 0.05          # the blends save at least 50 ms
    assert not m.sample().program_running
    assert np.allclose(tcp_position(m.sample().q_actual), poses[-1][:3], atol=1e-9)


def test_movec_follows_the_circle(rig):
    m, clock, messages = rig(joints=BENT)
    p0 = _shifted_pose(BENT)
    centre = p0[:3] + [0.05, 0, 0]
    via = p0.copy()
    via[:3] = centre + [0, 0.05, 0]
    to = p0.copy()
    to[:3] = centre + [0.05, 0, 0]
    t0 = clock.t
    m.submit("movec(p[%s], p[%s], a=0.5, v=0.1, r=0, mode=0)" % (
        ",".join(repr(float(x)) for x in via), ",".join(repr(float(x)) for x in to)))
    assert errors(messages) == []
    T = trapezoid_T(math.pi * 0.05, 0.5, 0.1)
    for frac in (0.2, 0.5, 0.8):
        clock.t = t0 + frac * T
        p = tcp_position(m.sample().q_actual)
        assert np.linalg.norm(p - centre) == pytest.approx(0.05, abs=5e-6)   # chord sag of 1 mm steps
    clock.t = t0 + T
    assert np.allclose(tcp_position(m.sample().q_actual), to[:3], atol=1e-9)


def test_speedj_accelerates_holds_and_decelerates(rig):
    m, clock, messages = rig()
    t0 = clock.t
    m.submit("speedj([0.2,0,0,0,0,0], a=0.4, t_min=1.5)")      # 0.5 s up, 1 s hold, then 0.5 s down
    assert errors(messages) == []
    clock.t = t0 + 1.0
    assert m.sample().qd_actual[0] == pytest.approx(0.2)
    clock.t = t0 + 1.75
    s = m.sample()
    assert s.qd_actual[0] == pytest.approx(0.1) and s.program_running
    clock.t = t0 + 2.0
    s = m.sample()
    assert not s.program_running and s.q_actual[0] == pytest.approx(0.2 * 1.5)


def test_queries_inside_programs(rig):
    m, _, messages = rig(joints=BENT)
    m.submit("def p():\nq = get_actual_joint_positions()\ntextmsg(q[0])\nx = get_actual_tcp_pose()\n"
             "qi = get_inverse_kin(x, qnear=q)\ntextmsg(norm([qi[0] - q[0], qi[5] - q[5]]) < 1e-9)\n"
             "y = pose_trans(x, p[0, 0, 0.1, 0, 0, 0])\ntextmsg(y[2] - x[2] < 0.1001)\n"
             "textmsg(r2d(d2r(90)))\nend")
    assert errors(messages) == []
    assert [t for k, t in messages] == [repr(BENT[0]), "True", "True", "90.0"]


def test_messages_can_call_back_into_the_machine_without_deadlock():
    seen = []
    holder = {}

    def on_message(kind, text):
        seen.append((text, holder["m"].sample().program_running))

    m = Machine("UR3", HOME, on_message=on_message)
    holder["m"] = m
    try:
        done = threading.Event()

        def go():
            m.submit("textmsg(\"a\")")
            done.set()

        threading.Thread(target=go).start()
        assert done.wait(5.0)
        assert seen == [("a", False)]
    finally:
        m.close()


def test_every_urx_call_is_accepted():
    """The exact strings urx 0.11.0 URRobot generates, produced by urx's own code."""
    sent = []
    robot = urx.urrobot.URRobot.__new__(urx.urrobot.URRobot)
    robot.max_float_length = 6
    robot.send_program = sent.append
    import logging

    robot.logger = logging.getLogger("test")
    robot.movej([0.1, -1.5, 0.1, -1.5, 0.1, 1e-7], acc=0.5, vel=0.2, wait=False)
    q = BENT
    pose = [round(float(x), 6) for x in forward_kinematics(q, "UR3").to_pose_vector()]
    robot.movel([pose[0] + 0.01] + pose[1:], wait=False)
    robot.movels([[pose[0] + 0.01] + pose[1:], [pose[0] + 0.02] + pose[1:]], wait=False)
    robot.speedx("speedj", [0.01, 0, 0, 0, 0, 0], 0.5, 0.1)
    robot.speedx("speedl", [0.01, 0, 0, 0, 0, 0.01], 0.5, 0.1)
    robot.stopj()
    robot.stopl()
    robot.set_tcp([0, 0, 0.1, 0, 0, 0])
    robot.set_payload(1.2, (0, 0, 0.1))
    robot.set_payload(1.0)
    robot.set_digital_out(2, True)
    robot.send_message('"hello"')
    robot.set_gravity([0, 0, 9.82])
    robot.set_analog_out(0, 0.3)
    robot.set_tool_voltage(12)
    robot.set_freedrive(True, timeout=1)
    robot.set_simulation(True)
    assert len(sent) == 17
    for text in sent:
        clock = Clock()
        messages = []
        m = Machine("UR3", q, clock=clock, on_message=lambda k, t: messages.append((k, t)))
        try:
            m.submit(text)
            clock.t += 60
            m.sample()
            assert errors(messages) == [], text
        finally:
            m.close()


def test_known_functions_match_the_builtins(rig):
    m, _, _ = rig()
    assert KNOWN_FUNCTIONS == frozenset(m._functions)


@settings(max_examples=100, deadline=None)
@given(st.text(max_size=60))
def test_submit_never_raises(text):
    clock = Clock()
    m = Machine("UR3", HOME, clock=clock)
    try:
        m.submit(text)
        clock.t += 1
        s = m.sample()
        assert len(s.q_actual) == 6
    finally:
        m.close()


def test_close_leaves_no_thread():
    before = {t.ident for t in threading.enumerate()}
    machines = [Machine("UR3", HOME) for _ in range(3)]
    machines[0].submit("movej([1,-1.5707963267948966,0,-1.5707963267948966,0,0])")
    start = time.monotonic()
    for m in machines:
        m.close()
    assert time.monotonic() - start < 1.0
    left = [t for t in threading.enumerate() if t.ident not in before and t.name == "ur3dq-mock-machine"]
    assert left == []


def test_a_long_program_never_holds_the_machine_for_long():
    """A 1 MB program (60000 statements) runs in slices: sample() stays responsive."""
    messages = []
    m = Machine("UR3", HOME, on_message=lambda k, t: messages.append(t))
    try:
        body = "".join('textmsg("line %d")\n' % i for i in range(60000))
        m.submit("def big():\n" + body + "end")
        worst = 0.0
        deadline = time.monotonic() + 20
        while len(messages) < 60000 and time.monotonic() < deadline:
            t = time.perf_counter()
            m.sample()
            worst = max(worst, time.perf_counter() - t)
            time.sleep(0.005)
        assert len(messages) == 60000 and messages[-1] == "line 59999"
        assert worst < 0.2
        assert not m.sample().program_running
    finally:
        m.close()


def test_long_texts_are_shortened(rig):
    m, _, messages = rig()
    m.submit('textmsg("%s")' % ("a" * 5000))
    m.submit("x" * 100000)
    assert len(messages[0][1]) == 1024 and messages[0][1].endswith("…")
    assert len(messages[1][1]) < 200 and messages[1][0] == "runtime_exception"


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-6.0, 6.0), min_size=6, max_size=6), st.floats(0.05, 3.0), st.floats(0.05, 3.0))
def test_movej_property_duration_and_exact_landing(target, a, v):
    clock = Clock()
    messages = []
    m = Machine("UR3", HOME, clock=clock, on_message=lambda k, t: messages.append(t))
    try:
        t0 = clock.t
        m.submit("movej([%s], a=%r, v=%r)" % (",".join(repr(x) for x in target), a, v))
        D = max(abs(x - y) for x, y in zip(target, HOME))
        if D == 0:
            return
        T = trapezoid_T(D, a, v)
        assert messages == []
        clock.t = t0 + T * (1 - 1e-9)
        assert m.sample().program_running
        clock.t = t0 + T * (1 + 1e-12) + 1e-12
        s = m.sample()
        assert s.q_actual == tuple(target) and not s.program_running
    finally:
        m.close()


def test_speedl_moves_the_tool_at_the_commanded_velocity(rig):
    m, clock, messages = rig(joints=BENT)
    t0 = clock.t
    start = tcp_position(BENT)
    m.submit("speedl([0.02,0,-0.01,0,0,0], a=0.1, t_min=1.0)")
    assert errors(messages) == []
    lead = math.hypot(0.02, 0.01)
    ramp = lead / 0.1
    clock.t = t0 + ramp + 0.5                      # holding
    s = m.sample()
    h = 1e-3
    p = tcp_position(s.q_actual)
    vel = (tcp_position(np.array(s.q_actual) + h * np.array(s.qd_actual)) - p) / h
    assert np.allclose(vel, [0.02, 0, -0.01], atol=2e-4)
    clock.t = t0 + 2 * ramp + (1.0 - ramp)
    s = m.sample()
    assert not s.program_running
    travelled = tcp_position(s.q_actual) - start
    assert np.allclose(travelled, np.array([0.02, 0, -0.01]) * 1.0, atol=1e-5)
