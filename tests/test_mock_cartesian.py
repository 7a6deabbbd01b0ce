"""The mock moves as a real controller does on Cartesian moves (issue 12, item 4).

- movel: the TCP measured while it moves stays on the straight line;
- a line the joints cannot follow at the commanded speed (near the wrist
  singularity) runs up to the point where a joint would exceed its speed
  limit and ends there in a protective stop with a C153 message, while the
  same line run slowly passes;
- movep chains keep the tool speed v through the blends and follow the
  polyline outside the blend zones;
- movej <-> movel/movep blends with r > 0 never stop at the corner, r = 0
  stops exactly there;
- the speed slider, stopj and bad arguments keep their meaning.

Live tests talk to a ``MockController`` with the unmodified urx client or raw
programs on 30002; the fine-grained ones use ``Machine`` on a fake clock
(as tests/test_mock_machine.py does), so that every millisecond can be
sampled.  Units: m, rad, s.
"""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ur3dq.dualquat import dq_translation
from ur3dq.kinematics import fk_batch, forward_kinematics
from ur3dq.link.primary import parse_robot_message
from ur3dq.mock.machine import _CartesianPath
from ur3dq.robots import get_robot

BENT = (0.3, -1.2, 1.3, -1.5, -1.4, 0.2)            # away from every singularity
NEAR_WRIST = (0.3, -1.2, 1.3, -1.5, 0.04, 0.2)      # wrist 2 at 0.04 rad: 0.04 rad from the wrist singularity
UR3 = get_robot("UR3")


# the machine on a fake clock, with the messages it sent: test_mock_machine's rig (call rig(joints))
from test_mock_machine import rig  # noqa: E402,F401


def tcp(q):
    """TCP position (3,) of joints q, by the batch forward kinematics (the scalar one is ~50x slower)."""
    return dq_translation(fk_batch(np.asarray(q, dtype=float), UR3))


def tcps_of(samples):
    """TCP positions (N, 3) of samples, by batch forward kinematics."""
    c = fk_batch(np.array([s.q_actual for s in samples], dtype=float), UR3)
    return dq_translation(c)


def tcp_speed(q, qd):
    """TCP linear speed (m/s) at joints q moving at qd (central difference along qd)."""
    h = 1e-5
    q, qd = np.asarray(q), np.asarray(qd)
    return float(np.linalg.norm(tcp(q + h * qd) - tcp(q - h * qd)) / (2 * h))


def pose_text(pose):
    return "p[%s]" % ",".join(repr(float(x)) for x in pose)


def shifted(q, d):
    pose = np.array(forward_kinematics(q, "UR3").to_pose_vector(), dtype=float)
    pose[:3] += d
    return pose


def distance_to_segment(p, a, b):
    ab = b - a
    u = np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + u * ab)))


def run_to_end(m, clock, dt=0.001, limit=60.0):
    """Step the fake clock until the program ends; return the samples."""
    samples = []
    end = clock.t + limit
    while clock.t < end:
        s = m.sample()
        samples.append(s)
        if not s.program_running:
            return samples
        clock.t += dt
    raise AssertionError("the program did not end")


def send_script(mock, text, port=30002):
    n = len(mock.received_programs)
    with socket.create_connection((mock.host, port), timeout=2) as s:
        s.sendall(text.encode() + b"\n")
        assert mock.wait_for(lambda: len(mock.received_programs) > n, timeout=3)


def sample_while_running(mock, timeout=10.0):
    """Poll mock.sample() until its program has started and ended; return the samples."""
    samples = []
    deadline = time.monotonic() + timeout
    started = False
    while time.monotonic() < deadline:
        s = mock.sample()
        samples.append(s)
        started = started or s.program_running
        if started and not s.program_running:
            return samples
        time.sleep(0.002)
    raise AssertionError("the program did not end")


class PrimaryReader:
    """Robot messages from port 30001, decoded with ur3dq's own primary-port parser."""

    def __init__(self, host):
        self.sock = socket.create_connection((host, 30001), timeout=0.2)
        self.buf = b""

    def messages(self, until, timeout=3.0):
        found = []
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                chunk = self.sock.recv(65536)
            except (TimeoutError, OSError):
                chunk = b""
            self.buf += chunk
            while len(self.buf) >= 5:
                size = int.from_bytes(self.buf[:4], "big")
                if len(self.buf) < size:
                    break
                frame, self.buf = self.buf[:size], self.buf[size:]
                decoded = parse_robot_message(frame)
                if decoded is not None:
                    found.append(decoded)
            if any(until(d) for d in found):
                return found
        return found

    def close(self):
        self.sock.close()


# ---------------------------------------------------------------------------
# movel: the measured path is the straight line
def test_movel_measured_tcp_path_stays_on_the_straight_line(make_mock, make_urx):
    mock = make_mock(joints=BENT)
    robot = make_urx(mock)
    a = tcp(BENT)
    goal = shifted(BENT, [0.06, -0.04, 0.05])
    robot.movel(list(goal), acc=0.5, vel=0.1, wait=False)
    samples = sample_while_running(mock)
    moving = [s for s in samples if s.moving]
    assert len(moving) > 100                                 # ~1 s of motion, polled every few ms
    b = tcp(mock.joints)
    assert np.linalg.norm(b - goal[:3]) < 1e-6                # landed on the (urx-rounded) pose
    deviation = max(distance_to_segment(tcp(s.q_actual), a, b) for s in moving)
    along = [float(np.dot(tcp(s.q_actual) - a, b - a) / np.dot(b - a, b - a)) for s in moving]
    print(f"largest distance from the line: {deviation * 1e6:.3f} µm over {len(moving)} samples")
    assert deviation < 1e-4
    assert min(along) < 0.1 and max(along) > 0.9              # the samples cover the whole line


# ---------------------------------------------------------------------------
# a line the joints cannot follow at speed: protective stop partway
def singular_line():
    """A 80 mm line in +y at constant orientation passing the wrist singularity at 0.04 rad.

    Wrist 1 turns by ~2 rad on it, up to ~89 rad per metre of TCP travel:
    ~22 rad/s at v = 0.25 m/s (limit 2π), ~4.4 rad/s at v = 0.05 m/s.
    """
    return tcp(NEAR_WRIST), shifted(NEAR_WRIST, [0.0, 0.08, 0.0])


def test_fast_line_past_the_wrist_singularity_ends_in_a_protective_stop_partway(make_mock, make_urx):
    from urx.urrobot import RobotException

    mock = make_mock(joints=NEAR_WRIST)
    robot = make_urx(mock)
    primary = PrimaryReader(mock.host)
    try:
        start, goal = singular_line()
        with pytest.raises(RobotException, match="Robot stopped"):
            robot.movel(list(goal), acc=1.2, vel=0.25, wait=True)
        assert mock.is_protective_stopped and mock.safety_mode == 3 and mock.robot_mode == 7
        assert mock.wait_for(lambda: not mock.program_running, timeout=2)
        assert mock.wait_for(lambda: robot.is_program_running() is False, timeout=2)   # urx sees it stopped
        assert robot.is_running() is False
        end = tcp(mock.joints)
        moved, left = np.linalg.norm(end - start), np.linalg.norm(end - goal[:3])
        print(f"moved {moved * 1e3:.1f} mm of 80 mm, stopped {left * 1e3:.1f} mm before the goal")
        assert moved > 0.002 and left > 0.01                   # the arm moved, then stopped partway
        # the stop ramp (every joint at its maximum deceleration, in joint space) leaves the line a little
        assert distance_to_segment(end, start, goal[:3]) < 0.01
        # the primary port carries the safety-mode change and the C153 error code with its reason
        kinds = primary.messages(lambda d: d[0] == "error_code")
        codes = [f for kind, f in kinds if kind == "error_code"]
        assert codes and codes[0]["code"] == 153 and codes[0]["level"] == 3
        assert "Protective stop" in codes[0]["text"] and "joint speed limit" in codes[0]["text"]
        assert ("safety_mode", "PROTECTIVE_STOP") in mock.sent_messages
        # nothing moves until the operator clears the stop
        before = mock.joints
        send_script(mock, "movel(%s, a=1.2, v=0.05)" % pose_text(shifted(before, [0, 0, 0.01])))
        assert mock.wait_for(lambda: any(k == "runtime_exception" for k, _ in mock.sent_messages), timeout=2)
        assert mock.joints == before
        mock.clear_protective_stop()
        assert mock.safety_mode == 1
        robot.movel(list(shifted(before, [0, 0, 0.01])), acc=1.2, vel=0.05, wait=True)
        assert np.linalg.norm(tcp(mock.joints) - (tcp(before) + [0, 0, 0.01])) < 1e-6
    finally:
        primary.close()


def test_the_same_line_run_slowly_passes(make_mock, make_urx):
    mock = make_mock(joints=NEAR_WRIST)
    robot = make_urx(mock)
    start, goal = singular_line()
    robot.movel(list(goal), acc=1.2, vel=0.05, wait=False)
    samples = sample_while_running(mock)
    assert not mock.is_protective_stopped and mock.safety_mode == 1
    assert np.linalg.norm(tcp(mock.joints) - goal[:3]) < 1e-6
    wrist = max(abs(s.qd_actual[3]) for s in samples)
    print(f"wrist 1 peaks at {wrist:.2f} rad/s (limit {UR3.max_joint_speed[3]:.2f})")
    assert 2.0 < wrist <= UR3.max_joint_speed[3]                # close to the singularity, within the limit
    assert not any(k in ("error_code", "runtime_exception") for k, _ in mock.sent_messages)


def test_protective_stop_point_is_where_the_limit_is_reached(rig):
    """On a fake clock: up to the stop the joints stay within their limits; the message names the joint."""
    start, goal = singular_line()
    m, clock, messages = rig(NEAR_WRIST)
    m.submit("movel(%s, a=1.2, v=0.25)" % pose_text(goal))
    samples = run_to_end(m, clock)
    stops = [t for k, t in messages if k == "protective_stop"]
    assert len(stops) == 1 and "wrist 1 (joint 3)" in stops[0] and "limit of 6.28 rad/s" in stops[0]
    assert not [t for k, t in messages if k == "runtime_exception"]
    vmax = np.asarray(UR3.max_joint_speed)
    assert all(np.all(np.abs(s.qd_actual) <= vmax * (1 + 1e-6)) for s in samples)
    wrist = [abs(s.qd_actual[3]) for s in samples]
    assert max(wrist) > 0.9 * vmax[3]                         # it went right up to the limit ...
    stop = int(np.argmax(wrist))                              # ... on the line, then ramped down
    assert max(distance_to_segment(tcp(s.q_actual), start, goal[:3]) for s in samples[:stop + 1]) < 1e-4
    assert all(w2 <= w1 + 1e-9 for w1, w2 in zip(wrist[stop:], wrist[stop + 1:]))
    end = tcp(samples[-1].q_actual)
    assert 0.002 < np.linalg.norm(end - start) < 0.07


def test_the_speed_slider_keeps_the_stop_on_commanded_speeds(rig):
    """[decision] limits are checked on the commanded (unscaled) speeds, as for movej: still a stop at 50 %."""
    start, goal = singular_line()
    m, clock, messages = rig(NEAR_WRIST)
    m.set_speed_fraction(0.5)
    m.submit("movel(%s, a=1.2, v=0.25)" % pose_text(goal))
    samples = run_to_end(m, clock)
    assert [k for k, _ in messages] == ["protective_stop"]
    peak = max(abs(s.qd_actual[3]) for s in samples)
    assert peak <= 0.5 * UR3.max_joint_speed[3] * (1 + 1e-6)   # the slider halves the real speeds


def test_a_target_outside_the_joint_limits_is_still_refused_before_motion(rig):
    m, clock, messages = rig(BENT)
    m.submit("movel([0.3, -1.2, 1.3, -1.5, -1.4, 7.0], a=1.2, v=0.25)")
    samples = run_to_end(m, clock)
    assert [k for k, _ in messages] == ["runtime_exception"]
    assert "outside its limits" in messages[0][1]
    assert all(s.q_actual == BENT for s in samples)


# ---------------------------------------------------------------------------
# movep: constant tool speed through blends, on the polyline
def helix_points(start, n=30, spacing=0.01):
    """Points of a helix (radius 40 mm, 30 mm rise per turn) every ``spacing`` metres of arc."""
    radius, rise = 0.04, 0.03
    per_angle = math.hypot(radius, rise / (2 * math.pi))
    centre = start - np.array([radius, 0.0, 0.0])
    out = []
    for k in range(1, n + 1):
        ang = k * spacing / per_angle
        out.append(centre + [radius * math.cos(ang), radius * math.sin(ang), rise * ang / (2 * math.pi)])
    return [start] + out


def test_movep_chain_is_constant_speed_and_on_the_polyline(rig):
    m, clock, messages = rig(BENT)
    pose0 = np.array(forward_kinematics(BENT, "UR3").to_pose_vector())
    points = helix_points(pose0[:3].copy())
    spacing, v, a = 0.01, 0.1, 1.2
    r = 0.4 * spacing
    body = "".join("movep(%s, a=%s, v=%s, r=%s)\n" % (pose_text(list(p) + list(pose0[3:])), a, v, r if k < len(points) - 1 else 0)
                   for k, p in enumerate(points[1:], start=1))
    m.submit("def helix():\n" + body + "end")
    samples = run_to_end(m, clock)
    assert not [t for k, t in messages]
    assert np.linalg.norm(tcp(samples[-1].q_actual) - points[-1]) < 1e-9
    t0 = samples[0].time
    ramp = v / a
    duration = samples[-1].time - t0
    on_line = []
    speeds = []
    tcps = tcps_of(samples)
    for s, p in zip(samples, tcps):
        corner_gap = float(np.min(np.linalg.norm(np.asarray(points[1:-1]) - p, axis=1)))
        if corner_gap > r * 1.01:          # outside every blend zone
            on_line.append(min(distance_to_segment(p, points[k], points[k + 1]) for k in range(len(points) - 1)))
        if ramp + 0.005 < s.time - t0 < duration - ramp - 0.025:
            speeds.append(tcp_speed(s.q_actual, s.qd_actual))
    window = [float(np.linalg.norm(tcps[i + 20] - tcps[i]) / (samples[i + 20].time - samples[i].time))
              for i, s in enumerate(samples[:-20]) if ramp + 0.005 < s.time - t0 < duration - ramp - 0.025]
    print(f"{len(points) - 1} movep pieces: off the polyline at most {max(on_line) * 1e6:.2f} µm; "
          f"speed {min(speeds):.5f}..{max(speeds):.5f} m/s (20 ms means {min(window):.5f}..{max(window):.5f}) "
          f"for v = {v}")
    assert len(on_line) > 100 and max(on_line) < 1e-4
    assert len(speeds) > 1000
    # joints are tabulated every 1 mm and interpolated linearly: the instantaneous speed wobbles by < 1 %
    assert min(speeds) == pytest.approx(v, rel=0.01) and max(speeds) == pytest.approx(v, rel=0.01)
    assert min(window) == pytest.approx(v, rel=2e-3) and max(window) == pytest.approx(v, rel=2e-3)
    # one trapezoid over the blended path: shorter than the polyline by the cut corners, no stops
    polyline = sum(np.linalg.norm(points[k + 1] - points[k]) for k in range(len(points) - 1))
    assert polyline / v + v / a - 0.02 < duration < polyline / v + v / a + 0.002


def test_movep_chain_on_the_live_mock_keeps_moving(make_mock):
    mock = make_mock(joints=BENT)
    pose0 = np.array(forward_kinematics(BENT, "UR3").to_pose_vector())
    points = helix_points(pose0[:3].copy(), n=20)
    body = "".join("  movep(%s, a=1.2, v=0.1, r=%s)\n" % (pose_text(list(p) + list(pose0[3:])), 0.004 if k < 20 else 0)
                   for k, p in enumerate(points[1:], start=1))
    send_script(mock, "def helix():\n" + body + "end")
    samples = sample_while_running(mock)
    moving = [s for s in samples if s.moving]
    assert np.linalg.norm(tcp(mock.joints) - points[-1]) < 1e-6
    t0, t1 = moving[0].time, moving[-1].time
    cruise = [tcp_speed(s.q_actual, s.qd_actual) for s in moving if t0 + 0.12 < s.time < t1 - 0.12]
    assert len(cruise) > 50
    assert min(cruise) == pytest.approx(0.1, rel=0.01) and max(cruise) == pytest.approx(0.1, rel=0.01)


def test_movel_after_a_short_movep_blend_keeps_speed_where_separate_moves_would_stop(rig):
    """Blended short pieces cruise at v; the same pieces with r = 0 stop at every point (slower)."""
    pose0 = np.array(forward_kinematics(BENT, "UR3").to_pose_vector())
    points = helix_points(pose0[:3].copy(), n=10)
    times = {}
    for r in (0.004, 0.0):
        m, clock, messages = rig(BENT)
        body = "".join("%s(%s, a=1.2, v=0.1, r=%s)\n" % ("movel" if k == 1 else "movep",
                                                         pose_text(list(p) + list(pose0[3:])), r if k < 10 else 0)
                       for k, p in enumerate(points[1:], start=1))
        m.submit("def p():\n" + body + "end")
        samples = run_to_end(m, clock)
        assert not messages
        times[r] = samples[-1].time - samples[0].time
        t0, t1 = samples[0].time + 0.1 / 1.2 + 0.005, samples[-1].time - 0.1 / 1.2 - 0.005    # after the ramp
        inner = [tcp_speed(s.q_actual, s.qd_actual) for s in samples if t0 < s.time < t1]
        positions = tcps_of(samples)
        passes = [float(np.min(np.linalg.norm(positions - p, axis=1))) for p in points[1:-1]]
        if r > 0:
            assert min(inner) > 0.09                      # v = 0.1 m/s throughout, no dip
            assert min(passes) > 1e-4                     # every corner is cut
        else:
            assert min(inner) < 1e-3                      # at rest at the corners (to a 1 ms sample)
            assert max(passes) < 1e-6                     # through every point (to a 1 ms sample)
    assert times[0.004] < 0.6 * times[0.0]


# ---------------------------------------------------------------------------
# blends between different kinds of move
def corner_programs(r):
    """movej to a point, then movel on; and movel to a point, then movej on (both with radius r)."""
    via = (0.4, -1.3, 1.4, -1.6, -1.4, 0.2)
    via_pose = np.array(forward_kinematics(via, "UR3").to_pose_vector())
    line_end = via_pose.copy()
    line_end[:3] += [0.0, 0.0, 0.06]
    j_then_l = "def jl():\n  movej(%s, a=1.4, v=0.5, r=%s)\n  movel(%s, a=1.2, v=0.1)\nend" % (
        "[%s]" % ",".join(map(repr, via)), r, pose_text(line_end))
    end_q = (0.6, -1.2, 1.2, -1.5, -1.4, 0.3)
    l_then_j = "def lj():\n  movel(%s, a=1.2, v=0.1, r=%s)\n  movej(%s, a=1.4, v=0.5)\nend" % (
        pose_text(via_pose), r, "[%s]" % ",".join(map(repr, end_q)))
    return via, j_then_l, l_then_j, line_end, end_q


@pytest.mark.parametrize("order", ["movej then movel", "movel then movej"])
def test_mixed_blend_never_stops_at_the_corner_and_r0_stops_there(rig, order):
    lowest = {}
    closest = {}
    for r in (0.01, 0.0):
        via, j_then_l, l_then_j, line_end, end_q = corner_programs(r)
        start = BENT if order == "movej then movel" else (0.35, -1.3, 1.35, -1.55, -1.4, 0.2)
        m, clock, messages = rig(start)
        m.submit(j_then_l if order == "movej then movel" else l_then_j)
        samples = run_to_end(m, clock)
        assert not messages
        final = samples[-1].q_actual
        if order == "movej then movel":
            assert np.linalg.norm(tcp(final) - line_end[:3]) < 1e-9
        else:
            assert final == end_q
        speed = [max(abs(v) for v in s.qd_actual) for s in samples[1:-1]]
        lowest[r] = min(speed[len(speed) // 10: -len(speed) // 10])
        closest[r] = float(np.min(np.linalg.norm(tcps_of(samples) - tcp(via), axis=1)))
    print(f"{order}: lowest joint speed near the corner {lowest[0.01]:.3f} rad/s with r = 10 mm, "
          f"{lowest[0.0]:.4f} with r = 0; closest to the corner {closest[0.01] * 1e3:.2f} mm vs {closest[0.0] * 1e3:.4f} mm")
    assert lowest[0.01] > 0.02                 # keeps moving through the blend
    assert lowest[0.0] < 2e-3                  # comes to rest (to one 1 ms sample of the ramps)
    assert closest[0.0] < 1e-6                 # r = 0 passes exactly through the corner
    assert 1e-4 < closest[0.01] < 0.01         # r > 0 cuts it, within r


def test_mixed_blend_on_the_live_mock_keeps_moving(make_mock):
    via, j_then_l, _, line_end, _ = corner_programs(0.01)
    mock = make_mock(joints=BENT)
    send_script(mock, j_then_l)
    samples = sample_while_running(mock)
    moving = [s for s in samples if s.moving]
    speeds = [max(abs(v) for v in s.qd_actual) for s in moving]
    inner = speeds[len(speeds) // 5: -len(speeds) // 5]
    assert len(inner) > 20 and min(inner) > 0.02
    assert np.linalg.norm(tcp(mock.joints) - line_end[:3]) < 1e-6


# ---------------------------------------------------------------------------
# speed slider and stops on Cartesian chains
def test_speed_slider_stretches_a_movep_chain_on_the_same_path(rig):
    pose0 = np.array(forward_kinematics(BENT, "UR3").to_pose_vector())
    points = helix_points(pose0[:3].copy(), n=8)
    body = "".join("movep(%s, a=1.2, v=0.1, r=%s)\n" % (pose_text(list(p) + list(pose0[3:])), 0.004 if k < 8 else 0)
                   for k, p in enumerate(points[1:], start=1))
    runs = {}
    for f in (1.0, 0.5):
        m, clock, messages = rig(BENT)
        m.set_speed_fraction(f)
        m.submit("def p():\n" + body + "end")
        runs[f] = run_to_end(m, clock)
        assert not messages
    d1 = runs[1.0][-1].time - runs[1.0][0].time
    d2 = runs[0.5][-1].time - runs[0.5][0].time
    assert d2 == pytest.approx(2 * d1, abs=0.003)
    # the same path: sample k of the slow run is where the fast run was at half the time
    for s in runs[0.5][::50]:
        twin = runs[1.0][min(len(runs[1.0]) - 1, round((s.time - runs[0.5][0].time) / 2 / 0.001))]
        assert np.linalg.norm(tcp(s.q_actual) - tcp(twin.q_actual)) < 2e-4


def test_stopj_ends_a_movep_chain_midway(rig):
    pose0 = np.array(forward_kinematics(BENT, "UR3").to_pose_vector())
    points = helix_points(pose0[:3].copy(), n=20)
    body = "".join("movep(%s, a=1.2, v=0.1, r=0.004)\n" % pose_text(list(p) + list(pose0[3:])) for p in points[1:])
    m, clock, messages = rig(BENT)
    m.submit("def p():\n" + body + "end")
    clock.t += 0.8
    assert m.sample().moving
    m.stopj(2.0)
    samples = run_to_end(m, clock)
    assert not messages
    assert all(s.qd_actual == (0.0,) * 6 for s in samples[-1:])
    assert np.linalg.norm(tcp(samples[-1].q_actual) - points[-1]) > 0.05


# ---------------------------------------------------------------------------
# the path model
@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(-0.1, 0.1), st.floats(-0.1, 0.1), st.floats(-0.1, 0.1)), min_size=2, max_size=6),
       st.floats(0.0, 0.03), st.floats(0.05, 0.5), st.floats(0.5, 3.0))
def test_blended_path_is_continuous_reaches_the_end_and_respects_v(points, r, v, a):
    q = np.array([1.0, 0.0, 0.0, 0.0])
    moves = [dict(p=np.array(p), rot=q, a=a, v=v, r=r) for p in points]
    path = _CartesianPath(np.zeros(3), q, moves)
    if not path.intervals:
        return
    times = np.linspace(0.0, path.duration, 4001)
    pos, _ = path.poses_at(times)
    step = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    dt = times[1] - times[0]
    assert np.all(step <= v * dt * (1 + 1e-6) + 1e-12)        # never faster than v, no jumps
    assert np.allclose(pos[0], 0.0, atol=1e-12)
    assert np.allclose(pos[-1], points[-1], atol=1e-9)
    length = sum(iv["L"] for iv in path.intervals)
    assert path.duration >= length / v - 1e-9


def test_an_unreachable_target_is_refused_before_motion_but_leaving_the_workspace_on_the_way_stops(rig):
    m, clock, messages = rig(BENT)
    m.submit("movel(p[10, 0, 0, 0, 0, 0], a=1.2, v=0.25)")
    samples = run_to_end(m, clock)
    assert [k for k, _ in messages] == ["runtime_exception"] and "no inverse-kinematics solution" in messages[0][1]
    assert all(s.q_actual == BENT for s in samples)
    # a reachable target whose straight line leaves the reach of the arm (through the base column)
    start = np.array(forward_kinematics(BENT, "UR3").to_pose_vector())
    goal = start.copy()
    goal[:2] = -start[:2]
    m, clock, messages = rig(BENT)
    m.submit("movel(%s, a=1.2, v=0.25)" % pose_text(goal))
    samples = run_to_end(m, clock)
    kinds = [k for k, _ in messages]
    assert kinds == ["protective_stop"], messages
    assert samples[-1].q_actual != BENT                        # it moved before it stopped


def test_a_fast_movec_past_the_wrist_singularity_also_ends_in_a_protective_stop(rig):
    start, goal = singular_line()
    via = goal.copy()
    via[:3] = (start + goal[:3]) / 2 + [0.0, 0.0, 0.005]
    for v, expected in ((0.25, ["protective_stop"]), (0.03, [])):
        m, clock, messages = rig(NEAR_WRIST)
        m.submit("movec(%s, %s, a=1.2, v=%s, r=0, mode=0)" % (pose_text(via), pose_text(goal), v))
        samples = run_to_end(m, clock)
        assert [k for k, _ in messages] == expected
        end = tcp(samples[-1].q_actual)
        if expected:
            assert "movec() path" in messages[0][1]
            assert np.linalg.norm(end - start) > 0.002 and np.linalg.norm(end - goal[:3]) > 0.01
        else:
            assert np.linalg.norm(end - goal[:3]) < 1e-9
