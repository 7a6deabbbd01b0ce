"""``ur3dq run FILE --blend R`` end to end against the mock, and ``Link.run_program``.

Each test's mock binds its own loopback address.  The "never stops" check
is a proof, not a guess: the leading joint's speed changes at most at 2·a
(two overlapping moves of leading acceleration a), so between two samples
of speeds s₁ and s₂ taken Δt apart the arm can only have stood still if
``s₁ + s₂ ≤ 2a·Δt``.  Every pair of consecutive samples from the start to
the end of the path must exclude a stop; a run whose sampling was too sparse
to decide (a loaded machine) is repeated, a run with a sample at rest fails.
"""

from __future__ import annotations

import json
import re
import time

import numpy as np
import pytest
from e2e_helpers import (CONFIGS, FAST, cli, interrupt_when, motion_programs, spawn, stopj_count, unwrap, when,
                         write_taught_file)
from loopback import next_address
from test_cli_reference import documented_fields

from ur3dq.errors import ConnectionFailure, RobotNotReady
from ur3dq.link import Link
from ur3dq.mock import MockController

#: Where the simulated arm starts: away from the first pose, so every via pose has a move on both sides.
START = (0.0, -1.5, 1.0, -1.3, -1.4, 0.0)
MOVEJ = re.compile(r"^  movej\(\[([^\]]*)\], a=([-\d.]+), v=([-\d.]+), r=([-\d.]+)\)$")


@pytest.fixture
def mock():
    with MockController(host=next_address(), joints=START) as m:
        yield m


@pytest.fixture
def taught(tmp_path):
    return write_taught_file(tmp_path / "path.ur3dq", CONFIGS)


def parse_program(text):
    lines = text.strip("\n").splitlines()
    assert lines[0] == "def ur3dq_path():" and lines[-1] == "end", text
    moves = []
    for line in lines[1:-1]:
        m = MOVEJ.match(line)
        assert m, line
        moves.append((tuple(float(x) for x in m.group(1).split(",")), float(m.group(2)), float(m.group(3)),
                      m.group(4)))
    return moves


def stopj_seen(mock):
    """A stopj arrives (the mock records programs asynchronously)."""
    return bool(mock.wait_for(lambda: stopj_count(mock) >= 1, timeout=2.0))


def program_index(mock, prefix):
    return next(i for i, t in enumerate(mock.programs_on()) if t.startswith(prefix))


# --------------------------------------------------------------------------
# the blended run


def _sampled_run(mock, args, timeout=30.0):
    """Run the CLI as a subprocess while sampling the mock's arm; (returncode, stdout, stderr, samples)."""
    proc = spawn(*args)
    samples = []
    deadline = time.monotonic() + timeout
    while proc.poll() is None and time.monotonic() < deadline:
        s = mock.sample()
        samples.append((s.time, max(abs(v) for v in s.qd_actual)))
        time.sleep(0.002)
    if proc.poll() is None:
        proc.kill()
    out, err = proc.communicate(timeout=10)
    return proc.returncode, out, err, np.array(samples)


def _never_at_rest(samples, speed, acc):
    """(stopped, decided) between the first and the last sample above 10 % of ``speed``.

    stopped: a sample (nearly) at rest, below 2 % of ``speed`` (a blend of
    these moves stays far above it).  decided: every gap between samples
    is too short for a stop (``s₁ + s₂ > 2a·Δt``).
    """
    t, s = samples[:, 0], samples[:, 1]
    moving = np.nonzero(s > 0.1 * speed)[0]
    i0, i1 = moving[0], moving[-1]
    t, s = t[i0:i1 + 1], s[i0:i1 + 1]
    stopped = bool(np.any(s < 0.02 * speed))
    decided = bool(np.all(np.diff(t) * 2 * acc < s[:-1] + s[1:]))
    return stopped, decided


def test_blended_run_is_one_program_that_never_stops_and_ends_exactly_at_the_last_pose(mock, taught):
    speed, acc, radius = 2.0, 8.0, 0.05
    args = ("--host", mock.host, "run", taught, "--speed", speed, "--acc", acc, "--blend", radius)
    dry = cli(*args, "--dry-run", "--json")
    assert dry.code == 0, dry.err
    assert mock.programs_on() == []                              # the dry run sent nothing
    shown = dry.json()["blend"]["program"]

    for attempt in range(3):
        if attempt:
            mock.set_joints(START)
            mock.received_programs.clear()
        code, out, err, samples = _sampled_run(mock, (*args, "--yes", "--json"))
        assert code == 0, err
        stopped, decided = _never_at_rest(samples, speed, acc)
        assert not stopped, "the arm stood still between the start and the end of the blended path"
        if decided:
            break
    else:
        pytest.fail("a stop between the start and the end of the path could not be excluded in 3 runs: the arm "
                    "stopped between two samples, or the machine was too loaded to sample it densely enough")

    programs = motion_programs(mock)
    assert len(programs) == 1 and programs[0].strip() == shown.strip()   # exactly what the dry run showed
    moves = parse_program(programs[0])
    assert [m[0] for m in moves] == [tuple(q) for q in CONFIGS]  # lossless joint targets
    assert all(m[1] == acc and m[2] == speed for m in moves)
    assert [float(m[3]) for m in moves[:-1]] == [radius] * 3 and moves[-1][3] == "0.0"
    assert "p1" not in programs[0] and "path.ur3dq" not in programs[0]
    assert mock.joints == tuple(CONFIGS[-1])                     # bit for bit at the last pose
    assert stopj_count(mock) == 0

    data = json.loads(out)
    tables = documented_fields()
    assert set(data) == set(tables["run"]) | {"blend"}
    assert set(data["blend"]) == set(tables["run.blend"])
    assert data["blend"]["radii_m"] == [radius] * 3 + [0.0] and data["blend"]["clamped_at"] == []
    assert data["blend"]["program"] == shown
    assert [r["name"] for r in data["results"]] == ["p4"] and data["results"][0]["reached"]
    assert data["results"][0]["position_error_mm"] < 1e-6


def test_blend_zero_is_exactly_the_pose_by_pose_run(mock, tmp_path):
    taught = write_taught_file(tmp_path / "two.ur3dq", CONFIGS[:2])
    r = cli("--host", mock.host, "run", taught, "--yes", "--json", *FAST, "--blend", "0")
    assert r.code == 0, r.err
    with_zero = [unwrap(t) for t in mock.programs_on()]
    assert "blend" not in r.json() and len(r.json()["results"]) == 2
    mock.set_joints(START)
    mock.received_programs.clear()
    r = cli("--host", mock.host, "run", taught, "--yes", "--json", *FAST)
    assert r.code == 0, r.err
    assert with_zero == [unwrap(t) for t in mock.programs_on()]
    assert len(with_zero) == 2 and all(t.startswith("movej([") and "def" not in t for t in with_zero)


@pytest.mark.parametrize("bad", ["2.5", "-0.01", "nan", "inf"])
def test_radius_out_of_range_is_exit_2_before_any_connection(mock, taught, bad):
    r = cli("--host", mock.host, "run", taught, "--yes", "--blend", bad)
    assert r.code == 2, r.err
    assert "--blend" in r.err and "Traceback" not in r.err
    assert mock.programs_on() == []
    assert not any(e[1] == "connect" for e in list(mock.events))


def test_dry_run_prints_the_program_and_sends_nothing(mock, taught, tmp_path):
    r = cli("--host", mock.host, "run", taught, "--dry-run", "--blend", "0.05")
    assert r.code == 0, r.err
    assert "blended, R = 0.05 m" in r.err and "def ur3dq_path():" in r.err and "r=0.0)" in r.err
    assert "nothing was sent" in r.err
    assert mock.programs_on() == []
    # offline too (no robot): planned from the home position
    r = cli("run", taught, "--dry-run", "--blend", "0.05", "--json")
    assert r.code == 0, r.err
    assert len(parse_program(r.json()["blend"]["program"])) == 4


def test_loop_and_close_poses_in_the_dry_run(mock, tmp_path):
    near = list(CONFIGS[1])
    near[0] += 0.01                                   # a few millimetres from p2
    path = write_taught_file(tmp_path / "close.ur3dq", [CONFIGS[0], CONFIGS[1], tuple(near), CONFIGS[2]])
    r = cli("--host", mock.host, "run", path, "--dry-run", "--json", "--blend", "0.05", "--loop", "2")
    assert r.code == 0, r.err
    blend = r.json()["blend"]
    moves = parse_program(blend["program"])
    assert len(moves) == 8 and [float(m[3]) for m in moves] == blend["radii_m"]
    assert blend["clamped_at"][:2] == ["p2", "p3"] and 0 < blend["radii_m"][1] < 0.05
    assert mock.programs_on() == []


# --------------------------------------------------------------------------
# failures during the blended run


def _on_segment(q, a, b, lo, hi):
    q, a, b = (np.asarray(v, dtype=float) for v in (q, a, b))
    t = float((q - a) @ (b - a) / ((b - a) @ (b - a)))
    return lo <= t <= hi and float(np.linalg.norm(q - (a + t * (b - a)))) < 1e-6


def test_protective_stop_mid_path_exit_4_with_stopj_and_the_last_pose_passed(mock, taught):
    thread, fired = when(lambda: _on_segment(mock.joints, CONFIGS[1], CONFIGS[2], 0.3, 0.7), mock.protective_stop)
    r = cli("--host", mock.host, "run", taught, "--yes", *FAST, "--blend", "0.05")
    thread.join(5)
    assert fired.is_set()
    assert r.code == 4, r.err
    assert "protective stop" in r.err and "the last pose passed was 'p2'" in r.err and "stopj was sent" in r.err
    assert "Traceback" not in r.err
    assert stopj_seen(mock) and program_index(mock, "stopj") > program_index(mock, "def ur3dq_path")
    assert mock.joints != tuple(CONFIGS[-1])


def test_ctrl_c_mid_path_sends_stopj_and_exits_130(mock, taught):
    proc = spawn("--host", mock.host, "run", taught, "--yes", "--speed", "1.0", "--acc", "4", "--blend", "0.05")
    out, err = interrupt_when(proc, lambda: any(t.startswith("def ur3dq_path") for t in mock.programs_on())
                              and _on_segment(mock.joints, CONFIGS[0], CONFIGS[1], 0.2, 0.8), timeout=20)
    assert proc.returncode == 130, err
    assert "Interrupted" in err and "stopj was sent" in err and "Traceback" not in err
    assert stopj_seen(mock) and program_index(mock, "stopj") > program_index(mock, "def ur3dq_path")
    assert mock.wait_for(lambda: not mock.program_running, timeout=3)
    assert mock.joints != tuple(CONFIGS[-1])


# --------------------------------------------------------------------------
# Link.run_program


@pytest.fixture
def link(mock):
    with Link.connect(mock.host) as ln:
        yield ln


def test_run_program_returns_after_the_program_ran_and_ended(mock, link):
    t0 = time.monotonic()
    st = link.run_program("def waiting():\n  sleep(0.4)\nend\n", expected_duration=0.4)
    assert time.monotonic() - t0 >= 0.35
    assert not st.program_running and not mock.program_running
    assert stopj_count(mock) == 0


def test_run_program_with_a_target_moves_there_and_reports_progress(mock, link):
    q = [0.1, -1.4, 1.0, -1.3, -1.4, 0.1]
    seen = []
    st = link.run_program(f"def go():\n  movej({q}, a=8.0, v=2.0)\nend\n", expected_duration=1.0,
                          on_progress=lambda f, j: seen.append(f), target=q)
    assert np.max(np.abs(st.joints - q)) <= link.tolerance
    assert seen and all(0.0 <= f <= 1.0 for f in seen) and seen == sorted(seen)


def test_run_program_ending_short_of_the_target_is_stopped_short(mock, link):
    q = [0.1, -1.4, 1.0, -1.3, -1.4, 0.1]
    with pytest.raises(RobotNotReady) as info:
        link.run_program(f"def go():\n  movej({q}, a=8.0, v=2.0)\nend\n", 1.0, target=[0.2] + q[1:])
    assert info.value.state == "STOPPED_SHORT" and stopj_seen(mock)


def test_run_program_rejected_is_a_connection_failure_within_2_s(mock, link):
    t0 = time.monotonic()
    # the controller's own runtime exception (primary port) names the line and the error
    with pytest.raises(ConnectionFailure, match=r"rejected the program: 2: syntax error.*line 2"):
        link.run_program("def broken():\n  movej([0,0,0,0,0,0]\nend\n", 1.0)
    assert time.monotonic() - t0 < 2.5 and stopj_seen(mock)


def test_run_program_timeout_stops_the_program(mock, link):
    with pytest.raises(ConnectionFailure, match="did not finish within 0.6 s"):
        link.run_program("def long():\n  sleep(5)\nend\n", expected_duration=5, timeout=0.6)
    assert stopj_seen(mock)
    assert mock.wait_for(lambda: not mock.program_running, timeout=2)


def test_run_program_protective_stop_is_robot_not_ready_with_stopj(mock, link):
    mock.protective_stop(after_motion_start=0.2)
    with pytest.raises(RobotNotReady) as info:
        link.run_program(f"def go():\n  movej({list(CONFIGS[1])}, a=4.0, v=1.0)\nend\n", 3.0)
    assert info.value.state == "PROTECTIVE_STOP" and stopj_seen(mock)


def test_run_program_ctrl_c_sends_stopj_and_re_raises(mock, link):
    def interrupt(fraction, joints):
        if fraction > 0.05:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        link.run_program(f"def go():\n  movej({list(CONFIGS[1])}, a=4.0, v=1.0)\nend\n", 3.0, on_progress=interrupt)
    assert stopj_seen(mock)
    assert mock.wait_for(lambda: not mock.program_running, timeout=2)


def test_run_program_refuses_when_not_ready_and_sends_nothing(mock, link):
    mock.protective_stop()
    assert mock.wait_for(lambda: link.status().protective_stopped, timeout=2)
    with pytest.raises(RobotNotReady):
        link.run_program("def waiting():\n  sleep(0.1)\nend\n", 0.1)
    assert mock.programs_on() == []
