"""The failure table of issue 4, end to end through the CLI against the mock.

Malformed files: exit 2, every problem listed, the controller receives no
motion.  Unreachable: exit 3.  Refused: exit 1 within seconds.  Not
RUNNING / protective stop / emergency stop before or during: exit 4 with
the state named, stopj during motion.  Connection lost mid-run: exit 1
naming the last pose.  No traceback unless -v.
"""

from __future__ import annotations

import time

import pytest
from e2e_helpers import CONFIGS, FAST, cli, motion_programs, movej_targets, spawn, stopj_count, when, write_taught_file
from loopback import next_address

from ur3dq.dualquat import DualQuaternion
from ur3dq.mock import MockController
from ur3dq import posefile

HEADER = "# ur3dq poses v1\n# robot: UR3\n"
GOOD = "good 0.0 0.0 0.7071067811865475 -0.7071067811865476 0.3140968322030644 -0.17674133995757757 0.0 0.0\n"

MALFORMED = {
    "wrong_count": (HEADER + "a 1 0 0 0 0 0 0\n" + "b 1 0 0 0 0 0 0 0 0\n", [3, 4]),
    "not_a_number": (HEADER + "a 1 0 0 zero 0 0 0 0\n" + "b 1 0 0 0 0 0 x 0\n", [3, 4]),
    "nan": (HEADER + "a 1 0 0 nan 0 0 0 0\n" + "b inf 0 0 0 0 0 0 0\n", [3, 4]),
    "not_unit": (HEADER + "a 1.1 0 0 0 0 0 0 0\n" + GOOD, [3]),
    "not_rigid": (HEADER + GOOD + "b 1 0 0 0 0.3 0 0 0\n", [4]),
    "missing_magic": ("# robot: UR3\n" + GOOD, [1]),
    "unknown_version": ("# ur3dq poses v7\n# robot: UR3\n" + GOOD, [1]),
    "unknown_robot": ("# ur3dq poses v1\n# robot: UR42\n" + GOOD, [2]),
    "duplicate_names": (HEADER + GOOD + GOOD, [4]),
    "joints_out_of_range": (HEADER + GOOD.rstrip("\n") + " 0 0 0 0 0 7.0\n", [3]),
    "truncated_last_line": (HEADER + GOOD + "cut 0.0 0.0 0.70710678", [4]),
    "binary_garbage": ("# ur3dq poses v1\n# robot: UR3\n\x00\xff\xfe garbage \x89PNG\n", [3]),
    "empty": ("", [1]),
}


@pytest.fixture
def mock():
    with MockController(host=next_address(), joints=CONFIGS[0]) as m:
        yield m


def no_traceback(result):
    assert "Traceback" not in result.err, result.err


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_file_exit_2_lists_every_problem_and_nothing_moves(mock, tmp_path, case):
    text, lines = MALFORMED[case]
    path = tmp_path / f"{case}.ur3dq"
    path.write_bytes(text.encode("latin-1") if case == "binary_garbage" else text.encode())
    r = cli("--host", mock.host, "run", path, "--yes")
    assert r.code == 2, r.err
    no_traceback(r)
    for line in lines:
        assert f"{path}:{line}:" in r.err, (case, r.err)
    assert mock.programs_on() == []


def test_missing_file_is_exit_2(mock, tmp_path):
    r = cli("--host", mock.host, "run", tmp_path / "nope.ur3dq", "--yes")
    assert r.code == 2 and "nope.ur3dq" in r.err
    no_traceback(r)


def test_unreachable_pose_exit_3_names_the_pose(mock, tmp_path):
    path = write_taught_file(tmp_path / "far.ur3dq", CONFIGS[:1])
    posefile.append(path, DualQuaternion.from_pose_vector([0.9, 0.1, 0.2, 0, 3.1, 0]), name="beyond")
    r = cli("--host", mock.host, "run", path, "--yes")
    assert r.code == 3, r.err
    assert "beyond" in r.err and "out of reach" in r.err and f"{path}:8" in r.err
    no_traceback(r)
    assert mock.programs_on() == []


def test_move_above_max_joint_move_is_refused_before_motion(mock, tmp_path):
    q2 = list(CONFIGS[0])
    q2[5] += 3.3
    path = write_taught_file(tmp_path / "spin.ur3dq", [CONFIGS[0], tuple(q2)])
    r = cli("--host", mock.host, "run", path, "--yes")
    assert r.code == 2 and "wrist 3" in r.err and "--max-joint-move" in r.err
    assert mock.programs_on() == []
    r = cli("--host", mock.host, "run", path, "--yes", "--max-joint-move", "3.4", *FAST)
    assert r.code == 0, r.err
    assert movej_targets(mock)[-1] == tuple(q2)


def test_refused_connection_exit_1_within_seconds(tmp_path):
    path = write_taught_file(tmp_path / "refused.ur3dq", CONFIGS[:1])
    host = next_address()                                     # nothing listens there
    start = time.monotonic()
    r = cli("--host", host, "run", path, "--yes")
    elapsed = time.monotonic() - start
    assert r.code == 1, r.err
    assert host in r.err and elapsed < 5.0
    no_traceback(r)


@pytest.mark.parametrize("power,state", [("idle", "IDLE"), ("off", "POWER_OFF")])
def test_not_running_before_the_run_exit_4(tmp_path, power, state):
    path = write_taught_file(tmp_path / "idle.ur3dq", CONFIGS[:2])
    with MockController(host=next_address(), joints=CONFIGS[0], power=power) as m:
        r = cli("--host", m.host, "run", path, "--yes")
        assert r.code == 4, r.err
        assert state in r.err
        assert motion_programs(m) == []
    no_traceback(r)


@pytest.mark.parametrize("fault,words", [("protective_stop", "protective stop"),
                                         ("emergency_stop", "emergency-stopped")])
def test_safety_stop_before_the_run_exit_4(mock, tmp_path, fault, words):
    path = write_taught_file(tmp_path / "stopped.ur3dq", CONFIGS[:2])
    getattr(mock, fault)()
    r = cli("--host", mock.host, "run", path, "--yes")
    assert r.code == 4, r.err
    assert words in r.err
    assert motion_programs(mock) == []
    no_traceback(r)


def _during_second_move(mock):
    return lambda: len(movej_targets(mock)) >= 2 and mock.program_running


@pytest.mark.parametrize("fault,state", [
    (lambda m: m.protective_stop(), "protective stop"),
    (lambda m: m.emergency_stop(), "emergency-stopped"),
    (lambda m: m.set_power("idle"), "IDLE"),
])
def test_safety_stop_during_motion_exit_4_and_stopj(mock, tmp_path, fault, state):
    path = write_taught_file(tmp_path / "during.ur3dq", CONFIGS[:3])
    thread, fired = when(_during_second_move(mock), lambda: fault(mock))
    r = cli("--host", mock.host, "run", path, "--yes", "--speed", "1.5", "--acc", "10")
    thread.join(5)
    assert fired.is_set()
    assert r.code == 4, r.err
    assert state in r.err and "'p2'" in r.err and "last pose reached was 'p1'" in r.err
    assert mock.wait_for(lambda: stopj_count(mock) >= 1, timeout=3)
    texts = mock.programs_on()
    assert texts.index(next(t for t in texts if t.startswith("stopj"))) > 1   # after the second movej
    assert len(movej_targets(mock)) == 2                                     # nothing sent after the stop
    no_traceback(r)


def test_protective_stop_armed_by_the_mock_exit_4(mock, tmp_path):
    path = write_taught_file(tmp_path / "armed.ur3dq", CONFIGS[:2])
    mock.protective_stop(after_motion_start=0.2)
    r = cli("--host", mock.host, "run", path, "--yes", "--speed", "1.0", "--acc", "5")
    assert r.code == 4, r.err
    assert "protective stop" in r.err
    assert mock.wait_for(lambda: stopj_count(mock) >= 1, timeout=3)


def test_connection_lost_mid_run_exit_1_names_the_last_pose(mock, tmp_path):
    path = write_taught_file(tmp_path / "lost.ur3dq", CONFIGS[:3])
    thread, fired = when(_during_second_move(mock), lambda: mock.drop_connections())
    r = cli("--host", mock.host, "run", path, "--yes", "--speed", "1.5", "--acc", "10")
    thread.join(5)
    assert fired.is_set()
    assert r.code == 1, r.err
    assert "last pose reached was 'p1'" in r.err
    no_traceback(r)
    # stopj reached the controller on a fresh connection
    assert mock.wait_for(lambda: stopj_count(mock) >= 1, timeout=3)


def test_stale_data_mid_run_exit_1(mock, tmp_path):
    path = write_taught_file(tmp_path / "stale.ur3dq", CONFIGS[:3])
    thread, fired = when(_during_second_move(mock), lambda: mock.freeze_stream())
    r = cli("--host", mock.host, "run", path, "--yes", "--speed", "1.5", "--acc", "10")
    mock.unfreeze_stream()
    assert fired.is_set()
    assert r.code == 1, r.err
    assert "stale" in r.err and "last pose reached was 'p1'" in r.err
    assert mock.wait_for(lambda: stopj_count(mock) >= 1, timeout=3)


def test_verbose_shows_the_traceback(mock, tmp_path):
    path = write_taught_file(tmp_path / "v.ur3dq", CONFIGS[:1])
    posefile.append(path, DualQuaternion.from_pose_vector([0.9, 0.1, 0.2, 0, 3.1, 0]), name="beyond")
    r = cli("-v", "--host", mock.host, "run", path, "--yes")
    assert r.code == 3
    assert "Traceback" in r.err


def test_verbose_shows_the_debug_messages_and_takes_them_away_after(mock, tmp_path):
    """``-v`` promises debug messages: what was sent to the controller, timed, on stderr."""
    import logging

    path = write_taught_file(tmp_path / "v.ur3dq", CONFIGS[:1])
    r = cli("-v", "--host", mock.host, "run", path, "--yes")
    assert r.code == 0, r.err
    sent = [ln for ln in r.err.splitlines() if ln.startswith("debug ") and f"sent to {mock.host}: def " in ln]
    assert sent, r.err
    assert not logging.getLogger("ur3dq").handlers          # an in-process caller gets its logging back
    quiet = cli("--host", mock.host, "run", path, "--yes")
    assert quiet.code == 0 and "debug " not in quiet.err


def test_sigint_mid_motion_sends_stopj_and_exits_130(mock, tmp_path):
    import signal

    path = write_taught_file(tmp_path / "sigint.ur3dq", CONFIGS[:2])
    proc = spawn("--host", mock.host, "run", path, "--yes", "--speed", "0.3", "--acc", "1")
    try:
        assert mock.wait_for(lambda: len(movej_targets(mock)) >= 2 and mock.program_running, timeout=30), \
            proc.stderr.read() if proc.poll() is not None else "no second move"
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    assert proc.returncode == 130, err
    assert "Interrupted" in err and "stopj was sent" in err and "Traceback" not in err
    assert mock.wait_for(lambda: stopj_count(mock) >= 1, timeout=3)
    assert mock.wait_for(lambda: not mock.program_running, timeout=5)
    assert mock.joints != CONFIGS[1]                    # it stopped short of the target
