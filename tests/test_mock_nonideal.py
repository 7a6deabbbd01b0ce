"""The mock stops being ideal: noise, start latency, simulation mode, reduced mode,
a speed slider acting mid-move, a real operator program, urx #30, stall, byte counts.

Everything a client would see is read off the wire with the independent decoder
(``tests/wire_decoder.py``) or through the unmodified urx client; the Python API
of the mock is used to trigger things and, where stated, for exact timing
(machine samples carry the exact clock time they describe).
"""

from __future__ import annotations

import math
import socket
import struct
import threading
import time

import numpy as np
import pytest

from conftest import recv_until
from ur3dq.dualquat import DualQuaternion
from ur3dq.kinematics import forward_kinematics, pose_error
from ur3dq.mock import DEFAULT_JOINTS
from ur3dq.mock.machine import Machine
from ur3dq.robots import ROBOTS
from wire_decoder import decode_robot_state, decode_rt, split_messages

HOME = DEFAULT_JOINTS
HALF_PI = math.pi / 2


# ---------------------------------------------------------------------------
# helpers
class RTRecorder:
    """Records every real-time packet (port 30003) with its local receive time."""

    def __init__(self, host):
        self.sock = socket.create_connection((host, 30003), timeout=2)
        self.packets: list[tuple[float, dict]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        buf = b""
        self.sock.settimeout(0.2)
        while not self._stop.is_set():
            try:
                chunk = self.sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            if not chunk:
                return
            buf += chunk
            while len(buf) >= 4:
                size = struct.unpack_from(">i", buf)[0]
                if len(buf) < size:
                    break
                pkt, buf = buf[:size], buf[size:]
                self.packets.append((time.monotonic(), decode_rt(pkt)))

    def since(self, index=0):
        return [p for _, p in self.packets[index:]]

    def wait(self, predicate, timeout=5.0, start=0):
        """Wait until some packet recorded from ``start`` on satisfies ``predicate``; return its index."""
        deadline = time.monotonic() + timeout
        checked = start
        while time.monotonic() < deadline:
            n = len(self.packets)
            for i in range(checked, n):
                if predicate(self.packets[i][1]):
                    return i
            checked = n
            time.sleep(0.005)
        raise AssertionError("no real-time packet satisfied the condition in time")

    def wait_count(self, n, start=0, timeout=5.0):
        deadline = time.monotonic() + timeout
        while len(self.packets) - start < n and time.monotonic() < deadline:
            time.sleep(0.005)
        assert len(self.packets) - start >= n, f"only {len(self.packets) - start} RT packets"
        return self.since(start)[:n]

    def close(self):
        self._stop.set()
        self._thread.join(2)
        self.sock.close()


@pytest.fixture
def rt():
    made = []

    def factory(mock):
        r = RTRecorder(mock.host)
        made.append(r)
        return r

    yield factory
    for r in made:
        r.close()


def state_messages(host, n, port=30002, timeout=5.0):
    """``n`` decoded RobotState messages from a fresh connection (10 Hz)."""
    with socket.create_connection((host, port), timeout=2) as s:
        def enough(buf):
            try:
                msgs, _ = split_messages(buf)
            except ValueError:
                return False
            return sum(1 for t, _ in msgs if t == 16) >= n
        buf = recv_until(s, enough, timeout=timeout)
    msgs, _ = split_messages(buf)
    states = [decode_robot_state(m) for t, m in msgs if t == 16]
    assert len(states) >= n, f"only {len(states)} state messages"
    return states[:n]


class Dash:
    def __init__(self, host):
        self.sock = socket.create_connection((host, 29999), timeout=2)
        recv_until(self.sock, lambda b: b.endswith(b"\n"))

    def ask(self, line):
        self.sock.sendall(line.encode() + b"\n")
        return recv_until(self.sock, lambda b: b.endswith(b"\n")).decode().strip()

    def close(self):
        self.sock.close()


@pytest.fixture
def dash():
    made = []

    def factory(mock):
        d = Dash(mock.host)
        made.append(d)
        return d

    yield factory
    for d in made:
        d.close()


def send_script(mock, text, port=30002):
    """Send one program; keep the connection until the mock has framed it.

    (Closing at once with the greeting unread would reset the connection, and
    the kernel may drop what the mock has not read yet.)
    """
    n = len(mock.received_programs)
    with socket.create_connection((mock.host, port), timeout=2) as s:
        s.sendall(text.encode() + b"\n")
        assert mock.wait_for(lambda: len(mock.received_programs) > n, timeout=3)


def movej_text(q, a=1.4, v=1.05):
    return f"movej([{', '.join(repr(float(x)) for x in q)}], a={a}, v={v})"


def tcp_matches(pose_vector, q, robot="UR3", tcp=None):
    dp, da = pose_error(DualQuaternion.from_pose_vector(pose_vector), forward_kinematics(q, robot, tcp=tcp))
    return dp, da


# ---------------------------------------------------------------------------
# 1. joint noise
def test_joint_noise_statistics_on_the_rt_stream(make_mock, rt):
    sigma = 1e-5
    mock = make_mock(joint_noise=sigma, noise_seed=7)
    rec = rt(mock)
    packets = rec.wait_count(260)[10:]
    q = np.array([p["q_actual"] for p in packets])
    qd = np.array([p["qd_actual"] for p in packets])
    true = np.array(mock.joints)
    assert tuple(true) == HOME                       # the arm itself is exact
    assert len(q) >= 250
    res = q - true
    std = res.std(axis=0, ddof=1)
    assert np.all(np.abs(std / sigma - 1) < 0.2), std
    assert np.all(np.abs(res.mean(axis=0)) < 5 * sigma / math.sqrt(len(q)))
    sigma_qd = sigma / 0.008 * 0.1
    assert sigma_qd == pytest.approx(1.25e-4)
    std_qd = qd.std(axis=0, ddof=1)
    assert np.all(np.abs(std_qd / sigma_qd - 1) < 0.2), std_qd
    assert np.all(np.abs(qd.mean(axis=0)) < 5 * sigma_qd / math.sqrt(len(q)))
    # fresh per message and per joint: no correlation between packets or joints
    lag = np.array([np.corrcoef(res[:-1, j], res[1:, j])[0, 1] for j in range(6)])
    assert np.all(np.abs(lag) < 0.25), lag
    across = np.corrcoef(res.T)[np.triu_indices(6, 1)]
    assert np.all(np.abs(across) < 0.25), across
    # targets stay exact; the actual TCP pose is the FK of the noisy joints
    assert all(p["q_target"] == HOME for p in packets)
    for p in packets[:40]:
        dp, da = tcp_matches(p["tool_vector_actual"], p["q_actual"])
        assert dp < 1e-9 and da < 1e-9
        dp_true, _ = tcp_matches(p["tool_vector_actual"], HOME)
        assert dp_true > 1e-8                        # and not the FK of the true joints
        dpt, dat = tcp_matches(p["tool_vector_target"], HOME)
        assert dpt < 1e-9 and dat < 1e-9


def test_joint_noise_on_the_secondary_stream_and_setter(make_mock):
    sigma = 1e-4
    mock = make_mock(joint_noise=sigma, noise_seed=3)
    states = state_messages(mock.host, 6)
    seen = set()
    for st in states:
        q = tuple(j["q_actual"] for j in st["joints"])
        assert all(j["q_target"] == h for j, h in zip(st["joints"], HOME))
        assert max(abs(a - b) for a, b in zip(q, HOME)) < 6 * sigma
        assert q != HOME
        seen.add(q)
        dp, da = tcp_matches(st["cartesian"]["pose"], q)
        assert dp < 1e-9 and da < 1e-9
    assert len(seen) == len(states)                  # a fresh draw in every message
    assert mock.joints == HOME
    mock.set_joint_noise(0)
    st = state_messages(mock.host, 1)[0]
    assert tuple(j["q_actual"] for j in st["joints"]) == HOME
    with pytest.raises(ValueError):
        mock.set_joint_noise(-1)


# ---------------------------------------------------------------------------
# 2. program start latency
def test_program_starts_after_the_latency(make_mock, rt):
    latency = 0.6
    mock = make_mock(program_start_latency=latency)
    rec = rt(mock)
    rec.wait_count(3)
    target = (0.2,) + HOME[1:]
    start = len(rec.packets)
    t_sent = time.monotonic()
    send_script(mock, movej_text(target))
    i = rec.wait(lambda p: p["program_state"] == 2.0, timeout=3, start=start)
    t_running = rec.packets[i][0]
    assert latency - 0.05 <= t_running - t_sent <= latency + 0.25
    before = [p for t, p in rec.packets[start:i] if t - t_sent < latency - 0.05]
    assert len(before) > 20
    assert all(p["program_state"] == 1.0 and p["q_actual"] == HOME for p in before)
    mock.wait_for(lambda: not mock.program_running and mock.joints == target, timeout=5)
    assert mock.joints == target
    assert mock.received_programs[-1].text == movej_text(target)


def test_program_replaced_or_stopped_during_latency_never_runs(make_mock, rt):
    mock = make_mock(program_start_latency=0.5)
    rec = rt(mock)
    rec.wait_count(3)
    start = len(rec.packets)
    first = (0.4,) + HOME[1:]
    second = (HOME[0], HOME[1] + 0.2) + HOME[2:]
    send_script(mock, movej_text(first))
    send_script(mock, movej_text(second), port=30001)
    assert mock.wait_for(lambda: mock.joints == second and not mock.program_running, timeout=5)
    assert all(p["q_actual"][0] == HOME[0] for p in rec.since(start))    # the first never moved
    assert any(kind == "program_replaced" for _, kind, _ in mock.events)
    # stopj during the latency cancels the pending program
    third = (0.3,) + second[1:]
    send_script(mock, movej_text(third))
    assert mock.pending_programs == [movej_text(third)]
    send_script(mock, "stopj(1.5)")
    assert mock.wait_for(lambda: mock.pending_programs == [], timeout=3)
    mark = len(rec.packets)
    rec.wait_count(40, start=mark)                    # 0.3 s more: nothing starts
    assert all(p["q_actual"] == second and p["program_state"] == 1.0 for p in rec.since(mark))
    assert mock.joints == second


# ---------------------------------------------------------------------------
# 3. simulation mode
def test_simulation_mode_flag_on_the_wire(make_mock, make_urx):
    mock = make_mock(real_robot=False)
    st = state_messages(mock.host, 1)[0]
    assert st["robot_mode"]["isRealRobotEnabled"] is False
    assert st["robot_mode"]["isRealRobotConnected"] is True
    target = (0.1,) + HOME[1:]
    send_script(mock, movej_text(target))
    assert mock.wait_for(lambda: mock.joints == target and not mock.program_running, timeout=5)
    st = state_messages(mock.host, 1)[0]
    assert tuple(j["q_actual"] for j in st["joints"]) == target      # the simulated arm moved
    robot = make_urx(mock)
    assert robot.getj() == list(target)
    assert not robot.is_running()              # urx: not running without isRealRobotEnabled
    mock.set_real_robot(True)
    assert mock.wait_for(robot.is_running, timeout=3)
    assert state_messages(mock.host, 1)[0]["robot_mode"]["isRealRobotEnabled"] is True


# ---------------------------------------------------------------------------
# 4. reduced mode
def test_reduced_mode_limits_the_joint_speed_and_lands_exactly(make_mock, rt, dash):
    mock = make_mock()
    d = dash(mock)
    mock.set_reduced(True)
    limit = mock.reduced_joint_speed[0]
    assert limit == pytest.approx(HALF_PI)            # half of the UR3's π rad/s
    assert d.ask("safetymode") == "Safetymode: REDUCED"
    mb = state_messages(mock.host, 1)[0]["masterboard"]
    assert mb["safetyMode"] == 2 and mb["inReducedMode"] == 1
    rec = rt(mock)
    rec.wait_count(2)
    start = len(rec.packets)
    target = (1.5,) + HOME[1:]
    send_script(mock, movej_text(target, a=6.0, v=3.0))         # 3 rad/s commanded
    t0 = time.monotonic()
    assert mock.wait_for(lambda: mock.joints == target and not mock.program_running, timeout=6)
    elapsed = time.monotonic() - t0
    rec.wait(lambda p: p["program_state"] == 1.0 and p["q_actual"] == target, start=start)
    moving = [p for p in rec.since(start) if p["program_state"] == 2.0]
    peak = max(abs(p["qd_actual"][0]) for p in moving)
    assert peak <= limit * (1 + 1e-12)
    assert peak >= 0.99 * limit                       # it does run at the reduced limit
    factor = limit / 3.0
    assert any(p["speed_scaling"] == pytest.approx(factor) for p in moving)
    assert all(p["safety_mode"] == 2.0 for p in rec.since(start))
    T = 1.5 / 3.0 + 3.0 / 6.0                         # 1 s at full speed, ~1.9 s reduced
    assert elapsed == pytest.approx(T / factor, abs=0.25)
    assert rec.since(start)[-1]["q_actual"] == target  # bit-exact landing
    mock.set_reduced(False)
    assert d.ask("safetymode") == "Safetymode: NORMAL"
    mb = state_messages(mock.host, 1)[0]["masterboard"]
    assert mb["safetyMode"] == 1 and mb["inReducedMode"] == 0


def test_reduced_mode_toggled_mid_move_acts_at_once(make_mock, rt):
    mock = make_mock()
    rec = rt(mock)
    rec.wait_count(2)
    start = len(rec.packets)
    target = (3.0,) + HOME[1:]
    send_script(mock, movej_text(target, a=4.0, v=2.0))         # cruise 0.5 .. 1.5 s
    rec.wait(lambda p: abs(p["qd_actual"][0]) == pytest.approx(2.0), start=start)
    mark = len(rec.packets)
    mock.set_reduced(True)
    i = rec.wait(lambda p: p["safety_mode"] == 2.0, start=mark)
    j = rec.wait(lambda p: abs(p["qd_actual"][0]) <= HALF_PI * (1 + 1e-12), start=mark)
    assert j - i <= 3                                  # slowed within a few 8 ms packets
    reduced_packets = rec.wait_count(10, start=j)
    assert all(abs(p["qd_actual"][0]) == pytest.approx(HALF_PI) for p in reduced_packets)
    assert all(p["program_state"] == 2.0 and p["safety_mode"] == 2.0 for p in reduced_packets)  # still running
    mark = len(rec.packets)
    mock.set_reduced(False)
    k = rec.wait(lambda p: abs(p["qd_actual"][0]) == pytest.approx(2.0), start=mark)
    assert k - mark <= 3 and rec.packets[k][1]["safety_mode"] == 1.0     # full speed again at once
    assert mock.wait_for(lambda: mock.joints == target and not mock.program_running, timeout=6)


# ---------------------------------------------------------------------------
# 5. speed slider mid-move
def test_speed_slider_mid_move_stretches_the_move_and_lands_exactly(make_mock, rt):
    mock = make_mock()
    rec = rt(mock)
    rec.wait_count(2)
    D, a, v = 1.0, 3.0, 1.05                       # cruise from 0.18 rad to 0.82 rad
    T = D / v + v / a
    target = (D,) + HOME[1:]
    samples = []

    def poll(until, timeout=6.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            s = mock.sample()
            samples.append(s)
            if until(s):
                return s
            time.sleep(0.002)
        raise AssertionError("condition not reached")

    start = len(rec.packets)
    send_script(mock, movej_text(target, a=a, v=v))
    poll(lambda s: s.q_actual[0] > 0.3)
    mock.set_speed_slider(0.3)
    poll(lambda s: s.speed_scaling == 0.3)
    poll(lambda s: s.q_actual[0] > 0.5)
    mock.set_speed_slider(1.0)
    poll(lambda s: s.speed_scaling == 1.0)
    end = poll(lambda s: not s.program_running)
    assert end.q_actual == target                       # exact landing
    t_start = next(s.time for s in samples if s.q_actual[0] != 0.0)
    slow = [s.time for s in samples if s.speed_scaling == 0.3]
    t_slow = slow[-1] - slow[0]
    t_end = next(s.time for s in samples if s.q_actual == target)
    assert 0.4 < t_slow
    # 0.3 of the slow stretch counted as motion time: T + 0.7·t_slow in all
    assert t_end - t_start == pytest.approx(T + 0.7 * t_slow, abs=0.04)
    cruise_slow = [abs(s.qd_actual[0]) for s in samples if s.speed_scaling == 0.3 and 0.32 < s.q_actual[0] < 0.48]
    assert cruise_slow and all(x == pytest.approx(0.3 * v) for x in cruise_slow)
    packets = rec.since(start)
    # the slider is not the controller's own limiting: speed scaling stays 1 on the wire
    assert packets and all(p["speed_scaling"] == 1.0 for p in packets)
    st = state_messages(mock.host, 1)[0]["robot_mode"]
    assert st["targetSpeedFraction"] == 1.0 and st["speedScaling"] == 1.0


def test_slider_and_reduced_combine_in_robot_mode_data(make_mock):
    mock = make_mock()
    mock.set_speed_slider(0.4)
    target = (2.0,) + HOME[1:]
    send_script(mock, movej_text(target, a=8.0, v=3.0))          # 3·0.4 = 1.2 < π/2: not reduced
    assert mock.wait_for(lambda: mock.program_running, timeout=3)
    mock.set_reduced(True)
    rm = state_messages(mock.host, 1)[0]["robot_mode"]
    assert rm["targetSpeedFraction"] == 0.4 and rm["speedScaling"] == pytest.approx(1.0)   # not binding
    mock.set_speed_slider(1.0)                        # now the reduced limit binds: π/2 / 3
    assert mock.wait_for(lambda: mock.sample().speed_scaling == pytest.approx(HALF_PI / 3), timeout=2)
    rm = state_messages(mock.host, 1)[0]["robot_mode"]
    if rm["isProgramRunning"]:
        assert rm["targetSpeedFraction"] == 1.0 and rm["speedScaling"] == pytest.approx(HALF_PI / 3)
    assert mock.wait_for(lambda: mock.joints == target and not mock.program_running, timeout=6)
    rm = state_messages(mock.host, 1)[0]["robot_mode"]
    assert rm["speedScaling"] == 1.0                   # standing: nothing to limit


# ---------------------------------------------------------------------------
# 6. operator program
def test_operator_program_moves_pauses_resumes_and_stops(make_mock, rt, dash):
    mock = make_mock()
    d = dash(mock)
    rec = rt(mock)
    rec.wait_count(2)
    far = tuple(a + b for a, b in zip(HOME, (0.3, 0, 0, 0, 0, 0.3)))
    assert d.ask("load default.urp") == "Loading program: default.urp"
    assert d.ask("play") == "Starting program"
    # the stream may still carry packets made before "play" (a loaded machine): from the first playing one on
    playing = rec.wait(lambda p: p["program_state"] == 2.0, start=len(rec.packets))
    there = rec.wait(lambda p: p["q_actual"][0] > 0.299 and p["q_actual"][5] > 0.299, start=playing)
    back = rec.wait(lambda p: p["q_actual"][0] < 0.001, start=there)         # and back: a loop
    states = [p["program_state"] for p in rec.since(playing)[:back - playing + 1]]
    assert set(states) == {2.0}, states
    rm = state_messages(mock.host, 1)[0]["robot_mode"]
    assert rm["isProgramRunning"] is True and rm["isProgramPaused"] is False
    assert d.ask("programState") == "PLAYING default.urp"
    # pause early in a move (before half way): decelerates and holds short of the point
    assert mock.wait_for(lambda: 0.02 < mock.joints[0] < 0.08 and mock.sample().qd_actual[0] > 0,
                         timeout=5, interval=0.002)
    j = len(rec.packets)
    assert d.ask("pause") == "Pausing program"
    k = rec.wait(lambda p: p["program_state"] == 4.0, start=j)
    pausing = [p for p in rec.since(j)[:k - j] if p["program_state"] == 3.0]
    assert pausing and all(p["qd_actual"][0] > 0 for p in pausing)            # RT: 3 = pausing
    assert all(b["qd_actual"][0] <= a["qd_actual"][0] for a, b in zip(pausing, pausing[1:]))
    held = rec.wait_count(25, start=k)
    assert all(p["q_actual"] == held[0]["q_actual"] and p["qd_actual"] == (0.0,) * 6 for p in held)
    assert 0.02 < held[0]["q_actual"][0] < 0.29
    rm = state_messages(mock.host, 1)[0]["robot_mode"]
    assert rm["isProgramPaused"] is True and rm["isProgramRunning"] is False
    assert d.ask("programState") == "PAUSED default.urp"
    # play resumes towards the point it was heading for
    assert d.ask("play") == "Starting program"
    m = rec.wait(lambda p: p["program_state"] == 2.0 and p["q_actual"][0] > held[0]["q_actual"][0], start=k)
    rec.wait(lambda p: p["q_actual"][:1] == far[:1] or p["q_actual"][0] > 0.2999, start=m)
    assert d.ask("stop") == "Stopped"
    assert mock.wait_for(lambda: d.ask("programState") == "STOPPED default.urp", timeout=3)   # once still
    assert not mock.program_running
    n = rec.wait(lambda p: p["program_state"] == 1.0, start=m)
    still = rec.wait_count(10, start=n + 1)
    assert all(p["q_actual"] == still[0]["q_actual"] for p in still)
    assert mock.operator_program_aborted == 0


def test_operator_program_aborted_by_a_script_from_urx(make_mock, make_urx, dash):
    mock = make_mock()
    d = dash(mock)
    robot = make_urx(mock)
    assert mock.play_operator_program()
    assert mock.wait_for(lambda: mock.joints[0] > 0.05, timeout=3)
    target = (0.0, -1.5, 0.0, -1.5, 0.0, 0.0)          # urx prints 6 decimals: exact numbers
    robot.movej(list(target), acc=1.4, vel=1.05, wait=False)          # unmodified urx
    assert mock.wait_for(lambda: mock.operator_program_aborted == 1, timeout=3)
    assert mock.operator_program_state == "STOPPED"
    assert mock.wait_for(lambda: not mock.program_running, timeout=5)
    assert mock.joints == target                      # the script replaced the .urp program
    assert d.ask("programState") == "STOPPED default.urp"
    events = [info for _, kind, info in mock.events if kind == "operator_program_aborted"]
    assert len(events) == 1 and events[0]["was"] == "PLAYING" and events[0]["by"].startswith("movej(")
    # a paused one is aborted too (counted again), a secondary program does not abort
    assert d.ask("play") == "Starting program"
    assert mock.wait_for(lambda: mock.joints[0] > 0.05, timeout=3)
    assert d.ask("pause") == "Pausing program"
    send_script(mock, 'sec s():\n  textmsg("hi")\nend', port=30001)
    assert mock.wait_for(lambda: ("text", "hi") in mock.sent_messages, timeout=3)
    assert mock.operator_program_aborted == 1 and mock.operator_program_state == "PAUSED"
    robot.send_program('textmsg("taking over")')
    assert mock.wait_for(lambda: mock.operator_program_aborted == 2, timeout=3)
    assert mock.operator_program_state == "STOPPED"
    assert mock.wait_for(lambda: d.ask("programState") == "STOPPED default.urp", timeout=3)
    assert ("text", "taking over") in mock.sent_messages


# ---------------------------------------------------------------------------
# 7. python-urx #30
def test_paused_while_idle_on_the_wire_but_not_on_the_dashboard(make_mock, make_urx, dash):
    mock = make_mock(paused_while_idle=True)
    d = dash(mock)
    rm = state_messages(mock.host, 1)[0]["robot_mode"]
    assert rm["isProgramPaused"] is True and rm["isProgramRunning"] is False
    assert d.ask("programState") == "STOPPED <unnamed>"
    robot = make_urx(mock)
    assert not robot.is_program_running()
    send_script(mock, movej_text((1.0,) + HOME[1:], a=1.0, v=0.5))
    assert mock.wait_for(lambda: mock.program_running, timeout=3)
    rm = state_messages(mock.host, 1)[0]["robot_mode"]
    assert rm["isProgramRunning"] is True and rm["isProgramPaused"] is False
    mock.set_paused_while_idle(False)
    send_script(mock, "stopj(4)")
    assert mock.wait_for(lambda: not mock.program_running, timeout=3)
    rm = state_messages(mock.host, 1)[0]["robot_mode"]
    assert rm["isProgramPaused"] is False


# ---------------------------------------------------------------------------
# 8. stall
def test_stall_freezes_the_arm_while_the_stream_flows(make_mock, make_urx, rt):
    mock = make_mock()
    robot = make_urx(mock)
    rec = rt(mock)
    rec.wait_count(2)
    target = (1.5, -1.5, 0.0, -1.5, 0.0, 0.0)          # urx prints 6 decimals: exact numbers
    robot.movej(list(target), acc=1.4, vel=1.05, wait=False)
    assert mock.wait_for(lambda: mock.joints[0] > 0.2, timeout=3)
    mock.stall()
    i = rec.wait(lambda p: p["qd_actual"] == (0.0,) * 6 and p["program_state"] == 2.0)
    frozen = rec.wait_count(40, start=i)
    assert all(p["q_actual"] == frozen[0]["q_actual"] for p in frozen)
    assert all(p["program_state"] == 2.0 for p in frozen)
    times = [p["time"] for p in frozen]
    assert all(b > a for a, b in zip(times, times[1:]))
    assert 0.2 < frozen[0]["q_actual"][0] < 1.5
    states = state_messages(mock.host, 3)
    stamps = [st["robot_mode"]["timestamp"] for st in states]
    assert stamps[0] < stamps[1] < stamps[2]
    assert all(st["robot_mode"]["isProgramRunning"] for st in states)
    assert all(tuple(j["q_actual"] for j in st["joints"]) == frozen[0]["q_actual"] for st in states)
    assert robot.is_program_running()
    robot.stopj()                                       # urx's stopj still ends the program
    assert mock.wait_for(lambda: not mock.program_running, timeout=3)
    assert not robot.is_program_running() or mock.wait_for(lambda: not robot.is_program_running(), timeout=2)
    assert mock.joints == frozen[0]["q_actual"]
    mock.unstall()
    robot.movej(list(target), acc=1.4, vel=1.05, wait=False)
    assert mock.wait_for(lambda: mock.joints == target and not mock.program_running, timeout=5)


def test_stall_after_motion_start(make_mock):
    mock = make_mock()
    mock.stall(after_motion_start=0.2)
    send_script(mock, movej_text((1.5,) + HOME[1:]))
    assert mock.wait_for(lambda: mock.is_stalled, timeout=3)
    q = mock.joints
    assert 0.0 < q[0] < 1.5 and mock.program_running
    s = mock.sample()
    assert s.qd_actual == (0.0,) * 6 and s.moving


# ---------------------------------------------------------------------------
# 9. bytes received
def test_bytes_received_per_port(make_mock):
    mock = make_mock()
    sent = {30001: b'textmsg("a")\n', 30002: b"sec s():\n  textmsg(\"b\")\nend\n", 30003: b"sync()\n",
            29999: b"robotmode\nrunning\n"}
    socks = [socket.create_connection((mock.host, port), timeout=2) for port in sent]
    try:
        for s, data in zip(socks, sent.values()):
            for k in range(0, len(data), 5):             # in pieces: counted before framing
                s.sendall(data[k:k + 5])
        expected = {port: len(data) for port, data in sent.items()}
        assert mock.wait_for(lambda: mock.bytes_received == expected, timeout=3), mock.bytes_received
    finally:
        for s in socks:
            s.close()
    assert mock.programs_on(30002) == ['sec s():\n  textmsg("b")\nend'] and mock.programs_on(30003) == ["sync()"]


# ---------------------------------------------------------------------------
# 10. model identity
@pytest.mark.parametrize("name, rtype, answer", [
    ("UR3", 3, "UR3"), ("UR5", 1, "UR5"), ("UR10", 2, "UR10"), ("UR3e", 3, "UR3"),
    ("UR5e", 1, "UR5"), ("UR10e", 2, "UR10"), ("UR16e", 4, "UR16")])
def test_model_identity(make_mock, dash, name, rtype, answer):
    eseries = name.endswith("e")
    mock = make_mock(robot=name, firmware="5.x" if eseries else "3.4")
    assert dash(mock).ask("get robot model") == answer
    st = state_messages(mock.host, 1)[0]
    conf = st["configuration"]
    assert conf["robotType"] == rtype
    assert conf["robotSubType"] == (3 if eseries else 0)
    robot = ROBOTS[name]
    assert st["kinematics"]["a"] == tuple(robot.a) and st["kinematics"]["d"] == tuple(robot.d)
    # the controller's limits: specified speed + 0.2 rad/s (UR5e capture: 3.341592653589793 for 180°/s)
    assert conf["max_speed"] == CONTROLLER_SPEEDS[name]
    assert conf["limits"] == [(-6.3355451848, 6.3355451848)] * 6


_SPEED_180, _SPEED_360, _SPEED_120 = 3.341592653589793, 6.483185307179586, 2.294395102393195
CONTROLLER_SPEEDS = {
    "UR3": (_SPEED_180,) * 3 + (_SPEED_360,) * 3, "UR3e": (_SPEED_180,) * 3 + (_SPEED_360,) * 3,
    "UR5": (_SPEED_180,) * 6, "UR5e": (_SPEED_180,) * 6,
    "UR10": (_SPEED_120,) * 2 + (_SPEED_180,) * 4, "UR10e": (_SPEED_120,) * 2 + (_SPEED_180,) * 4,
    "UR16e": (_SPEED_120,) * 2 + (_SPEED_180,) * 4,
}


# ---------------------------------------------------------------------------
# the machine on a fake clock: exact motion time
class Clock:
    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


def test_machine_slider_mid_move_is_exact():
    clock = Clock()
    with Machine("UR3", [0.0] * 6, clock=clock) as m:
        m.submit("movej([1.0, 0, 0, 0, 0, 0], a=1, v=0.5)")     # T = 2.5 s
        clock.t = 101.0
        m.set_speed_fraction(0.3)
        clock.t = 102.0
        s = m.sample()
        assert s.qd_actual[0] == pytest.approx(0.15) and s.speed_scaling == 0.3
        m.set_speed_fraction(1.0)
        clock.t = 103.2 - 1e-9                                   # 2.5 + 0.7 s
        assert m.sample().program_running
        clock.t = 103.2
        s = m.sample()
        assert not s.program_running and s.q_actual == (1.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def test_machine_reduced_factor_only_for_fast_motion_and_stall():
    clock = Clock()
    with Machine("UR3", [0.0] * 6, clock=clock) as m:
        m.set_reduced([0.25] * 6)
        m.submit("movej([0.1, 0, 0, 0, 0, 0], a=1, v=0.2)")     # never above 0.25: not slowed
        assert m.sample().speed_scaling == 1.0
        clock.t += 0.2 / 0.2 + 0.2 / 1
        assert not m.sample().program_running
        m.submit("movej([1.1, 0, 0, 0, 0, 0], a=1, v=0.5)")     # peak 0.5: factor 0.5
        assert m.sample().speed_scaling == 0.5
        clock.t += 1.25
        s = m.sample()
        assert s.qd_actual[0] == 0.25
        clock.t += 3.75 - 1e-9
        assert m.sample().program_running
        clock.t += 1e-9
        s = m.sample()
        assert not s.program_running and s.q_actual[0] == 1.1 and s.speed_scaling == 1.0
        m.submit("sleep(1)")                                    # standing: full rate again
        clock.t += 1.0
        assert not m.sample().program_running
        m.set_reduced(None)
        m.submit("movej([0, 0, 0, 0, 0, 0], a=1, v=0.5)")
        clock.t += 1.0
        m.stall()
        q = m.sample().q_actual
        clock.t += 10
        s = m.sample()
        assert s.q_actual == q and s.qd_actual == (0.0,) * 6 and s.program_running and s.moving
        m.stopj(1.0)
        s = m.sample()
        assert not s.program_running and s.q_actual == q
        m.stall(False)
        m.submit("movej([0, 0, 0, 0, 0, 0], a=1, v=0.5)")
        clock.t += 10
        assert m.sample().q_actual == (0.0,) * 6


def test_cli_parses_stall_and_the_new_options():
    from click.testing import CliRunner

    from ur3dq.cli import cli
    from ur3dq.cli.sim import parse_fault

    assert parse_fault("stall") == ("stall", None) and parse_fault("stall@0.5") == ("stall", 0.5)
    out = CliRunner().invoke(cli, ["sim", "--help"]).output
    for option in ("--joint-noise", "--start-latency", "--simulation-mode", "--reduced", "--paused-while-idle",
                   "--operator-program", "stall"):
        assert option in out


def test_sim_command_with_the_real_cell_options():
    import subprocess
    import sys

    from loopback import next_address

    host = next_address()
    proc = subprocess.Popen([sys.executable, "-m", "ur3dq", "sim", "--listen", host, "--duration", "8",
                             "--joint-noise", "1e-4", "--simulation-mode", "--reduced", "--operator-program",
                             "--start-latency", "0.3", "--fault", "stall@0.3"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 10
        while True:
            try:
                socket.create_connection((host, 29999), timeout=1).close()
                break
            except OSError:
                assert time.monotonic() < deadline, "ur3dq sim did not listen"
                time.sleep(0.05)
        states = state_messages(host, 12)
        last = states[-1]
        assert all(st["robot_mode"]["isRealRobotEnabled"] is False for st in states)
        assert all(st["masterboard"]["safetyMode"] == 2 and st["masterboard"]["inReducedMode"] == 1 for st in states)
        assert last["robot_mode"]["isProgramRunning"] is True                  # the operator program
        qs = [tuple(j["q_actual"] for j in st["joints"]) for st in states]
        assert len(set(qs)) == len(qs)                                         # noisy
        targets = [tuple(j["q_target"] for j in st["joints"]) for st in states[-3:]]
        assert targets[0] == targets[1] == targets[2] != HOME                  # stalled on the way
        assert all(st["joints"][0]["qd_actual"] != 0.0 for st in states[-3:])  # speed noise only
        assert all(abs(st["joints"][0]["qd_actual"]) < 1e-2 for st in states[-3:])
        proc.send_signal(__import__("signal").SIGINT)
        out, err = proc.communicate(timeout=5)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "Not ideal:" in out and "simulation mode" in out and "operator program PLAYING" in out
    assert "fault      stall" in out and "Traceback" not in err


def test_speed_scaling_on_the_wire_splits_the_slider_off_with_the_samples_own_slider(make_mock):
    # The slider may move between the machine's sample and the frame built from it (CI saw a realtime
    # packet with speedScaling 0.3 just after the slider went back to 100 %): the split into slider and
    # reduced factor uses the slider the sample was computed with.
    import dataclasses

    mock = make_mock()
    mock.set_speed_slider(0.3)
    assert mock.wait_for(lambda: mock.sample().speed_scaling == 0.3, timeout=5)
    stale = mock.sample()
    assert stale.speed_fraction == 0.3
    mock.set_speed_slider(1.0)                      # the controller's slider has moved on
    mock._fresh_sample = lambda *a, **k: stale
    frame = mock._frame(rt=True)
    assert frame.speed_scaling == 1.0               # no reduced-mode limiting: 0.3 / 0.3
    # and a sample limited by reduced mode keeps that factor alone
    reduced = dataclasses.replace(stale, speed_scaling=0.15)
    mock._fresh_sample = lambda *a, **k: reduced
    assert mock._frame(rt=True).speed_scaling == pytest.approx(0.5)
