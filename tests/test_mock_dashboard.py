"""Dashboard server conversations (port 29999) over a plain socket."""

from __future__ import annotations

import socket
import time

import pytest

from conftest import recv_until


class Dash:
    """A minimal dashboard client: one line out, one line back."""

    def __init__(self, host):
        self.sock = socket.create_connection((host, 29999), timeout=3)
        self.buf = b""
        self.greeting = self._line()

    def _line(self, timeout=3.0):
        self.buf = recv_until(self.sock, lambda b: b"\n" in b, timeout=timeout) if b"\n" not in self.buf else self.buf
        line, _, self.buf = self.buf.partition(b"\n")
        return line.decode()

    def ask(self, command):
        self.sock.sendall(command.encode() + b"\n")
        return self._line()

    def close(self):
        self.sock.close()


@pytest.fixture
def dash_mock(make_mock):
    opened = []

    def factory(**kwargs):
        mock = make_mock(**kwargs)
        d = Dash(mock.host)
        opened.append(d)
        return mock, d

    yield factory
    for d in opened:
        d.close()


def test_greeting_and_quit(dash_mock):
    mock, d = dash_mock()
    assert d.greeting == "Connected: Universal Robots Dashboard Server"
    assert d.ask("quit") == "Disconnected"
    assert recv_until(d.sock, lambda b: False, timeout=1.0) == b""   # the server closed it
    assert mock.received_dashboard == ["quit"]


def test_each_reply_is_one_write_ending_in_one_newline(dash_mock):
    mock, d = dash_mock()
    d.sock.sendall(b"robotmode\n")
    data = recv_until(d.sock, lambda b: b.endswith(b"\n"), timeout=2)
    assert data == b"Robotmode: RUNNING\n"


def test_status_commands_case_insensitive(dash_mock):
    mock, d = dash_mock()
    assert d.ask("robotmode") == "Robotmode: RUNNING"
    assert d.ask("RobotMode") == "Robotmode: RUNNING"
    assert d.ask("  SAFETYMODE \r") == "Safetymode: NORMAL"
    assert d.ask("running") == "Program running: false"
    assert d.ask("programState") == "STOPPED <unnamed>"
    assert d.ask("get loaded program") == "No program loaded"
    assert d.ask("PolyscopeVersion") == "URSoftware 3.4.5.100000 (Dec 12 2018)"
    assert d.ask("get robot model") == "UR3"
    assert d.ask("get serial number").startswith("20")
    assert d.ask("isProgramSaved") == "false <unnamed>"
    assert d.ask("close safety popup") == "closing safety popup"
    assert d.ask("close popup") == "closing popup"
    assert d.ask("popup Hello there") == "showing popup"
    assert d.ask("addToLog Some Text") == "Added log message"
    assert mock.dashboard_log == ["Some Text"]
    assert d.ask("frobnicate") == "could not understand: 'frobnicate'"


def test_cb3_does_not_know_eseries_commands(dash_mock):
    mock, d = dash_mock(firmware="3.4")
    assert d.ask("version") == "could not understand: 'version'"
    assert d.ask("is in remote control") == "could not understand: 'is in remote control'"
    assert d.ask("safetystatus") == "could not understand: 'safetystatus'"


def test_eseries_commands(dash_mock):
    mock, d = dash_mock(firmware="5.x", robot="UR5e")
    assert d.ask("version") == "5.11.1.100000"
    assert d.ask("is in remote control") == "true"
    assert d.ask("safetystatus") == "Safetystatus: NORMAL"
    assert d.ask("get robot model") == "UR5"
    assert d.ask("PolyscopeVersion").startswith("URSoftware 5.11.1.100000 (")


def test_power_and_brake_sequence(dash_mock):
    mock, d = dash_mock(power="off")
    assert d.ask("robotmode") == "Robotmode: POWER_OFF"
    seen = set()
    assert d.ask("power on") == "Powering on"
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline:
        reply = d.ask("robotmode")
        seen.add(reply)
        if reply == "Robotmode: IDLE":
            break
        time.sleep(0.02)
    assert reply == "Robotmode: IDLE"
    assert "Robotmode: BOOTING" in seen or "Robotmode: POWER_ON" in seen
    assert d.ask("brake release") == "Brake releasing"
    assert mock.wait_for(lambda: mock.robot_mode == 7, timeout=3)
    assert d.ask("robotmode") == "Robotmode: RUNNING"
    assert d.ask("power off") == "Powering off"
    assert d.ask("robotmode") == "Robotmode: POWER_OFF"


def test_brake_release_from_power_off_goes_all_the_way(dash_mock):
    mock, d = dash_mock(power="off")
    assert d.ask("brake release") == "Brake releasing"
    assert mock.wait_for(lambda: mock.robot_mode == 7, timeout=3)


def test_idle_start(dash_mock):
    mock, d = dash_mock(power="idle")
    assert d.ask("robotmode") == "Robotmode: IDLE"
    assert d.ask("brake release") == "Brake releasing"
    assert mock.wait_for(lambda: d.ask("robotmode") == "Robotmode: RUNNING", timeout=3)


def test_load_play_pause_stop(dash_mock):
    mock, d = dash_mock(programs=("/programs/demo.urp",))
    assert d.ask("load /programs/nothere.urp") == "File not found: /programs/nothere.urp"
    assert d.ask("play") == "Failed to execute: play"
    assert d.ask("pause") == "Failed to execute: pause"
    assert d.ask("stop") == "Failed to execute: stop"
    assert d.ask("load demo.urp") == "Loading program: demo.urp"
    assert d.ask("get loaded program") == "Loaded program: /programs/demo.urp"
    assert d.ask("isProgramSaved") == "true demo.urp"
    assert d.ask("play") == "Starting program"
    assert d.ask("programState") == "PLAYING demo.urp"
    assert d.ask("running") == "Program running: true"
    assert d.ask("pause") == "Pausing program"
    assert d.ask("programState") == "PAUSED demo.urp"
    # the operator program really moves: the arm decelerates before it holds
    assert mock.wait_for(lambda: d.ask("running") == "Program running: false", timeout=3)
    assert d.ask("programState") == "PAUSED demo.urp"
    assert d.ask("stop") == "Stopped"
    assert d.ask("programState") == "STOPPED demo.urp"


def test_protective_stop_unlock_obeys_five_seconds(dash_mock):
    mock, d = dash_mock()
    mock.protective_stop()
    assert d.ask("safetymode") == "Safetymode: PROTECTIVE_STOP"
    assert d.ask("robotmode") == "Robotmode: RUNNING"
    assert d.ask("unlock protective stop") == (
        "Cannot unlock protective stop until 5s after occurrence. "
        "Always inspect cause of protective stop before unlocking")
    assert mock.is_protective_stopped
    stopped_at = mock._pstop_time
    # wait (with a deadline) until 5 s have passed, then unlock
    mock.wait_for(lambda: time.monotonic() - stopped_at >= 5.0, timeout=6.0, interval=0.05)
    assert d.ask("unlock protective stop") == "Protective stop releasing"
    assert d.ask("safetymode") == "Safetymode: NORMAL"
    assert not mock.is_protective_stopped


def test_play_refused_during_protective_stop(dash_mock):
    mock, d = dash_mock()
    assert d.ask("load default.urp") == "Loading program: default.urp"
    mock.protective_stop()
    assert d.ask("play") == "Failed to execute: play"


def test_restart_safety_clears_protective_stop_and_powers_off(dash_mock):
    mock, d = dash_mock()
    mock.protective_stop()
    assert d.ask("restart safety") == "Restarting safety"
    assert d.ask("safetymode") == "Safetymode: NORMAL"
    assert d.ask("robotmode") == "Robotmode: POWER_OFF"


def test_emergency_stop_state_on_dashboard(dash_mock):
    mock, d = dash_mock()
    mock.emergency_stop()
    assert d.ask("safetymode") == "Safetymode: ROBOT_EMERGENCY_STOP"
    assert d.ask("robotmode") == "Robotmode: POWER_OFF"
    assert d.ask("power on") == "Powering on"          # refused silently while pressed
    assert d.ask("robotmode") == "Robotmode: POWER_OFF"
    mock.release_emergency_stop()
    assert d.ask("safetymode") == "Safetymode: NORMAL"
    assert d.ask("brake release") == "Brake releasing"
    assert mock.wait_for(lambda: mock.robot_mode == 7, timeout=3)


def test_shutdown_closes_the_connection(dash_mock):
    mock, d = dash_mock()
    assert d.ask("shutdown") == "Shutting down"
    assert recv_until(d.sock, lambda b: False, timeout=1.0) == b""
    assert mock.robot_mode == 3


def test_several_commands_in_one_write_and_split_commands(dash_mock):
    mock, d = dash_mock()
    d.sock.sendall(b"robotmode\nsafetymode\nrun")
    data = recv_until(d.sock, lambda b: b.count(b"\n") >= 2, timeout=2)
    assert data == b"Robotmode: RUNNING\nSafetymode: NORMAL\n"
    d.sock.sendall(b"ning\n")
    assert recv_until(d.sock, lambda b: b"\n" in b, timeout=2) == b"Program running: false\n"
    assert mock.received_dashboard == ["robotmode", "safetymode", "running"]


def test_garbage_and_overlong_lines(dash_mock):
    mock, d = dash_mock()
    reply = d.ask("\xff\xfe".encode("latin-1").decode("latin-1"))
    assert reply.startswith("could not understand: '")
    d.sock.sendall(b"\xff\xfe\x00garbage\n")
    assert recv_until(d.sock, lambda b: b"\n" in b, timeout=2).startswith(b"could not understand: '")
    d.sock.sendall(b"x" * 70000)
    got = recv_until(d.sock, lambda b: b"\n" in b, timeout=3)
    assert got.startswith(b"could not understand: 'xxx")
    assert d.ask("robotmode") == "Robotmode: RUNNING"    # still serving


def test_dashboard_stop_halts_a_running_script(make_mock):
    import math

    mock = make_mock()
    with socket.create_connection((mock.host, 30002), timeout=2) as s:
        s.sendall(b"movej([1.5,-1.5707963267948966,0,-1.5707963267948966,0,0], a=1.0, v=0.5)\n")
        assert mock.wait_for(lambda: mock.program_running, timeout=2)
        d = Dash(mock.host)
        try:
            assert d.ask("running") == "Program running: true"
            assert d.ask("stop") == "Stopped"
        finally:
            d.close()
        assert mock.wait_for(lambda: not mock.program_running, timeout=3)
        stopped = mock.joints[0]
        assert 0 < stopped < 1.5 and not math.isclose(stopped, 1.5)
