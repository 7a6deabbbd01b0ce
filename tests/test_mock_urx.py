"""The protocol document's §17 checklist, with the unmodified urx 0.11.0 ``urx.URRobot``.

(Items 1-3, the byte-level ones, are also covered with raw sockets in
test_mock_server.py and test_mock_protocol.py.)
"""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import pytest

import wire_decoder as W
from conftest import recv_until

J0 = (0.1, -1.2, 1.0, -1.4, 1.2, 0.3)     # a non-singular start, 6 decimals (urx rounds to 6)


class StateRecorder(threading.Thread):
    """Decodes every RobotState on a raw 30002 connection: (arrival, timestamp_s, running, q, qd)."""

    def __init__(self, host):
        super().__init__(daemon=True)
        self.sock = socket.create_connection((host, 30002), timeout=2)
        self.rows = []
        self._quit = threading.Event()
        self.start()

    def run(self):
        buf = b""
        self.sock.settimeout(0.2)
        while not self._quit.is_set():
            try:
                data = self.sock.recv(65536)
            except (TimeoutError, OSError):
                continue
            if not data:
                return
            buf += data
            msgs, buf = W.split_messages(buf)
            for t, m in msgs:
                if t == 16:
                    d = W.decode_robot_state(m)
                    self.rows.append((time.monotonic(), d["robot_mode"]["timestamp"] / 1e6,
                                      d["robot_mode"]["isProgramRunning"],
                                      tuple(j["q_actual"] for j in d["joints"]),
                                      tuple(j["qd_actual"] for j in d["joints"])))

    def close(self):
        self._quit.set()
        self.join(2)
        self.sock.close()


@pytest.fixture
def recorder():
    made = []

    def factory(host):
        r = StateRecorder(host)
        made.append(r)
        return r

    yield factory
    for r in made:
        r.close()


def trapezoid_time(D, a, v):
    return D / v + v / a if D >= v * v / a else 2 * math.sqrt(D / a)


# 4 -------------------------------------------------------------------------
def test_construct_is_running_getj_getl(make_mock, make_urx):
    from ur3dq.dualquat import DualQuaternion
    from ur3dq.kinematics import forward_kinematics

    mock = make_mock(joints=J0)
    t = time.monotonic()
    robot = make_urx(mock)
    assert time.monotonic() - t < 0.6
    assert robot.is_running() is True
    assert robot.getj() == list(J0)                          # exact
    pose = robot.getl()
    expected = forward_kinematics(J0, "UR3")
    assert pose[:3] == pytest.approx(list(expected.translation), abs=1e-12)
    assert DualQuaternion.from_pose_vector(pose).isclose(expected, atol=1e-12)
    assert robot.is_program_running() is False


# 5 -------------------------------------------------------------------------
def test_movej_lands_exactly_with_trapezoid_duration(make_mock, make_urx, recorder):
    mock = make_mock(joints=J0)
    robot = make_urx(mock)
    rec = recorder(mock.host)
    target = [0.6, -1.2, 1.0, -1.4, 1.2, 0.3]               # D = 0.5 on the base
    a, v = 1.0, 0.5
    t = time.monotonic()
    result = robot.movej(target, acc=a, vel=v, wait=True)
    elapsed = time.monotonic() - t
    assert result == target and robot.getj() == target      # exactly, not approximately
    assert mock.joints == tuple(target)
    assert mock.received_programs[-1].text == "movej([0.6,-1.2,1.0,-1.4,1.2,0.3], a=1.0, v=0.5, r=0)"
    T = trapezoid_time(0.5, a, v)                            # 1.5 s
    assert T - 0.1 <= elapsed <= T + 0.4
    mock.wait_for(lambda: len(rec.rows) > 0 and rec.rows[-1][0] > time.monotonic() - 0.05, timeout=1)
    rows = rec.rows
    flags = [r[2] for r in rows]
    assert any(flags), "isProgramRunning never seen"
    first = flags.index(True)
    last = len(flags) - 1 - flags[::-1].index(True)
    assert all(flags[first:last + 1]), "isProgramRunning dropped in the middle of the move"
    assert 0 < first and last < len(rows) - 1, "the recorder must see the arm still before and after"
    # The true running interval lies between the samples around it (controller
    # timestamps): [last still before, first running] .. [last running, first still after].
    inner = rows[last][1] - rows[first][1]
    outer = rows[last + 1][1] - rows[first - 1][1]
    assert inner - 0.005 <= T <= outer + 0.005
    assert outer - inner <= 2 * 0.1 + 0.05                  # each end known within one 100 ms period
    # moving implies running; not running implies still
    for prev, cur in zip(rows, rows[1:]):
        if cur[3] != prev[3]:
            assert cur[2] or prev[2]
        if not cur[2]:
            assert all(x == 0.0 for x in cur[4])
    assert rows[-1][3] == tuple(target) and rows[-1][2] is False
    # all joints but the base stayed put (a straight line in joint space)
    assert {r[3][1:] for r in rows} == {tuple(target[1:])}


# 6 -------------------------------------------------------------------------
def test_stopj_decelerates_at_the_requested_rate(make_mock, make_urx, recorder):
    mock = make_mock(joints=J0)
    robot = make_urx(mock)
    rec = recorder(mock.host)
    robot.movej([2.1, -1.2, 1.0, -1.4, 1.2, 0.3], acc=3.0, vel=0.6, wait=False)
    assert mock.wait_for(lambda: mock.sample().qd_actual[0] == pytest.approx(0.6, abs=1e-9), timeout=2)
    robot.stopj(acc=1.5)                                     # urx sends "stopj(1.5)"
    assert mock.wait_for(lambda: not mock.program_running, timeout=3)
    assert mock.received_programs[-1].text == "stopj(1.5)"
    mock.wait_for(lambda: rec.rows and not rec.rows[-1][2], timeout=1)
    t_stop = mock.received_programs[-1].time                 # controller time of the stopj
    ramp = [(r[1], r[4][0]) for r in rec.rows if r[1] >= t_stop and 0.05 < r[4][0] < 0.55]
    assert len(ramp) >= 2
    slopes = [(b[1] - a[1]) / (b[0] - a[0]) for a, b in zip(ramp, ramp[1:])]
    assert slopes == pytest.approx([-1.5] * len(slopes), abs=0.05)
    final = mock.joints[0]
    assert J0[0] < final < 2.1                               # stopped short of the target
    assert rec.rows[-1][4] == (0.0,) * 6


# 7 -------------------------------------------------------------------------
@pytest.mark.timeout(30)
def test_syntax_error_no_motion_runtime_exception_and_goal_not_reached(make_mock, make_urx):
    from urx.urrobot import RobotException

    mock = make_mock(joints=J0)
    robot = make_urx(mock)
    prim = socket.create_connection((mock.host, 30001), timeout=2)
    try:
        recv_until(prim, lambda b: len(b) >= 55)
        robot.send_program("movej([0.6,-1.2,1.0,-1.4,1.2,0.3], a=1, v=1")   # missing ")"
        buf = recv_until(prim, lambda b: any(
            t == 20 and W.decode_robot_message(m)["robotMessageType"] == 10
            for t, m in W.split_messages(b)[0]), timeout=3)
        exc = [W.decode_robot_message(m) for t, m in W.split_messages(buf)[0]
               if t == 20 and W.decode_robot_message(m)["robotMessageType"] == 10]
        assert exc and exc[0]["text"]
        # urx's own wait loop (what movej(wait=True) runs): ≈5 s, then "Goal not reached"
        t = time.monotonic()
        with pytest.raises(RobotException, match="Goal not reached"):
            robot._wait_for_move([0.6, -1.2, 1.0, -1.4, 1.2, 0.3], joints=True)
        assert 4.5 <= time.monotonic() - t <= 7.0
        assert robot.getj() == list(J0)                      # nothing moved
    finally:
        prim.close()


# 8 -------------------------------------------------------------------------
def test_protective_stop_makes_urx_raise_robot_stopped(make_mock, make_urx):
    from urx.urrobot import RobotException

    mock = make_mock(joints=J0)
    robot = make_urx(mock)
    mock.protective_stop(after_motion_start=0.3)
    with pytest.raises(RobotException, match="Robot stopped"):
        robot.movej([1.6, -1.2, 1.0, -1.4, 1.2, 0.3], acc=1.0, vel=1.0, wait=True)
    assert mock.is_protective_stopped and mock.safety_mode == 3 and mock.robot_mode == 7
    assert mock.wait_for(lambda: not mock.program_running, timeout=2)
    assert J0[0] < mock.joints[0] < 1.6
    assert robot.is_running() is False
    # a new move is refused while stopped: no motion
    before = mock.joints
    robot.send_program("movej([0.2,-1.2,1.0,-1.4,1.2,0.3], a=1, v=1)")
    assert mock.wait_for(lambda: any(k == "runtime_exception" for k, _ in mock.sent_messages), timeout=2)
    assert mock.joints == before
    mock.clear_protective_stop()
    assert mock.wait_for(robot.is_running, timeout=1)


def test_emergency_stop_makes_urx_raise_robot_stopped(make_mock, make_urx):
    from urx.urrobot import RobotException

    mock = make_mock(joints=J0)
    robot = make_urx(mock)
    mock.emergency_stop(after_motion_start=0.2)
    with pytest.raises(RobotException, match="Robot stopped"):
        robot.movej([1.6, -1.2, 1.0, -1.4, 1.2, 0.3], acc=1.0, vel=1.0, wait=True)
    assert mock.is_emergency_stopped and mock.robot_mode == 3 and mock.safety_mode == 7


# 9 -------------------------------------------------------------------------
@pytest.mark.parametrize("fw", ["3.15", "5.x"])
def test_47_byte_flavours_fail_urx_as_real_robots_do(make_mock, make_urx, fw):
    from urx.urrobot import RobotException

    mock = make_mock(joints=J0, firmware=fw)
    robot = make_urx(mock)                                  # constructs: packets do parse
    assert robot.is_running() is False                      # version stays (0, 0): wants robotMode 0
    assert robot.getj() == list(J0)
    t = time.monotonic()
    with pytest.raises(RobotException, match="Robot stopped"):
        robot.movej([0.6, -1.2, 1.0, -1.4, 1.2, 0.3], acc=1.0, vel=1.0, wait=True)
    assert time.monotonic() - t < 1.0                       # at once...
    assert mock.wait_for(lambda: mock.program_running, timeout=1)   # ...although the robot moves
    assert mock.wait_for(lambda: mock.joints == (0.6, -1.2, 1.0, -1.4, 1.2, 0.3), timeout=4)


# 10 ------------------------------------------------------------------------
def test_client_closes_first_then_mock_stops_quickly(make_mock):
    import urx

    mock = make_mock(joints=J0)
    robot = urx.URRobot(mock.host, use_rt=True)
    try:
        deadline = time.monotonic() + 3
        while robot.rtmon.q_actual() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert robot.rtmon.q_actual() == pytest.approx(J0, abs=0)
        assert list(robot.rtmon.tcf_force()) == [0.0] * 6
    finally:
        t = time.monotonic()
        robot.close()
        robot.rtmon.join(1.0)          # urx only flags its RT thread; it ends after the next packet
        assert time.monotonic() - t < 1.5
        assert not robot.rtmon.is_alive()
    t = time.monotonic()
    mock.stop()
    assert time.monotonic() - t < 1.0
    assert not [th for th in threading.enumerate() if th.name.startswith("ur3dq-mock")]


# beyond the checklist: other urx calls -------------------------------------------------
def test_movel_lands_on_the_commanded_pose(make_mock, make_urx):
    mock = make_mock(joints=J0)
    robot = make_urx(mock)
    start = robot.getl()
    target = [round(x, 6) for x in start]
    target[2] = round(target[2] + 0.05, 6)
    got = robot.movel(target, acc=0.5, vel=0.1, wait=True)
    assert got == pytest.approx(target, abs=1e-6)
    assert robot.getl() == target           # exactly the commanded representation (pose hint)
    assert robot.is_program_running() is False
    np.testing.assert_allclose(mock._pose(mock.joints, (0,) * 6)[:3], target[:3], atol=1e-9)


def test_set_tcp_is_reflected_in_cartesian_info(make_mock, make_urx):
    from ur3dq.dualquat import DualQuaternion
    from ur3dq.kinematics import forward_kinematics

    mock = make_mock(joints=J0)
    robot = make_urx(mock)
    robot.set_tcp((0, 0, 0.1, 0, 0, 0))
    assert mock.wait_for(lambda: mock.sample().tcp == (0.0, 0.0, 0.1, 0.0, 0.0, 0.0), timeout=2)
    robot.secmon.wait()
    robot.secmon.wait()
    data = robot.secmon.get_cartesian_info()
    assert [data[f"tcpOffset{k}"] for k in ("X", "Y", "Z", "Rx", "Ry", "Rz")] == [0, 0, 0.1, 0, 0, 0]
    expected = forward_kinematics(J0, "UR3", tcp=(0, 0, 0.1, 0, 0, 0))
    assert DualQuaternion.from_pose_vector(robot.getl()).isclose(expected, atol=1e-12)


def test_digital_out_and_textmsg(make_mock, make_urx):
    mock = make_mock(joints=J0)
    robot = make_urx(mock)
    robot.set_digital_out(2, True)                          # legacy digital_out[2]=True
    assert mock.wait_for(lambda: robot.get_digital_out(2) == 1, timeout=2)
    assert robot.get_digital_out(1) == 0
    robot.send_message('"hello from urx"')
    assert mock.wait_for(lambda: ("text", "hello from urx") in mock.sent_messages, timeout=2)


def test_speed_slider_is_reported(make_mock, make_urx):
    mock = make_mock(joints=J0)
    robot = make_urx(mock)
    mock.set_speed_slider(0.5)
    assert mock.wait_for(lambda: robot.secmon.get_all_data()["RobotModeData"]["speedFraction"] == 0.5,
                         timeout=2)


def test_set_joints_teleports_the_standing_arm(make_mock, make_urx):
    mock = make_mock(joints=J0)
    robot = make_urx(mock)
    mock.set_joints((0.0, -1.0, 0.5, -1.0, 0.5, 0.0))
    assert mock.wait_for(lambda: robot.getj() == [0.0, -1.0, 0.5, -1.0, 0.5, 0.0], timeout=2)
    np.testing.assert_array_equal(mock.joints, (0.0, -1.0, 0.5, -1.0, 0.5, 0.0))


@pytest.mark.parametrize("power,mode", [("off", 3), ("idle", 5)])
def test_powered_off_or_idle_start_is_not_running_for_urx(make_mock, make_urx, power, mode):
    mock = make_mock(joints=J0, power=power)
    robot = make_urx(mock)
    assert robot.is_running() is False
    assert robot.secmon.get_all_data()["RobotModeData"]["robotMode"] == mode
    robot.send_program("movej([0.6,-1.2,1.0,-1.4,1.2,0.3], a=1, v=1)")
    assert mock.wait_for(lambda: any(k == "runtime_exception" for k, _ in mock.sent_messages), timeout=2)
    assert mock.joints == J0                                # refused: no motion
