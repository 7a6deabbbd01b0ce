"""End to end through the CLI against the mock, for every firmware flavour.

Teach at several joint configurations with ``ur3dq record``, replay with
``ur3dq run`` and find the arm at exactly the recorded joints; a pose
edited by hand lands on the edited pose; ``--dry-run``, ``--start-at``,
``--loop``; ``--sim``.
"""

from __future__ import annotations

import os
import re

import numpy as np
import pytest
from e2e_helpers import (CONFIGS, FAST, cli, motion_programs, movej_targets, spawn, stopj_count, when,
                         write_taught_file)
from loopback import next_address

from ur3dq import posefile
from ur3dq.dualquat import DualQuaternion
from ur3dq.kinematics import forward_kinematics, pose_error
from ur3dq.mock import MockController

FIRMWARES = ["3.4", "3.15", "5.x"]


@pytest.fixture(params=FIRMWARES)
def mock(request):
    with MockController(host=next_address(), firmware=request.param) as m:
        yield m


@pytest.fixture
def mock34():
    with MockController(host=next_address(), firmware="3.4") as m:
        yield m


def test_record_then_run_returns_exactly_to_the_recorded_joints(mock, tmp_path):
    path = tmp_path / "taught.ur3dq"
    for k, q in enumerate(CONFIGS):
        mock.set_joints(q)
        r = cli("--host", mock.host, "record", path, "--count", "1", "--json")
        assert r.code == 0, r.err
        written = r.json()["poses"]
        assert [p["name"] for p in written] == [f"p{k + 1}"]
        assert written[0]["joints_rad"] == list(q)
    pf = posefile.read(path)
    assert pf.names() == ["p1", "p2", "p3", "p4"]
    assert all(np.array_equal(p.joints, q) for p, q in zip(pf.poses, CONFIGS))
    assert motion_programs(mock) == []                       # recording never moves the arm

    mock.set_joints(CONFIGS[0])
    r = cli("--host", mock.host, "run", path, "--yes", "--json", *FAST)
    assert r.code == 0, r.err
    results = r.json()["results"]
    assert [x["name"] for x in results] == ["p1", "p2", "p3", "p4"]
    for res, q in zip(results, CONFIGS):
        assert res["reached"] is True
        assert res["actual_rad"] == list(q)                  # bit for bit: the taught IK branch
    assert movej_targets(mock) == [tuple(q) for q in CONFIGS]
    assert mock.joints == tuple(CONFIGS[-1])
    assert stopj_count(mock) == 0


def test_record_count_follows_the_arm_from_rest_to_rest(mock34, tmp_path):
    path = tmp_path / "count.ur3dq"
    mock34.set_joints(CONFIGS[0])
    # the "operator" moves the arm as soon as each pose is on disk
    def lines():
        try:
            return len(posefile.read(path).poses)
        except Exception:
            return 0
    t1, _ = when(lambda: lines() == 1, lambda: mock34.set_joints(CONFIGS[1]))
    t2, _ = when(lambda: lines() == 2, lambda: mock34.set_joints(CONFIGS[2]))
    r = cli("--host", mock34.host, "record", path, "--count", "3", "--name", "via", "--wait", "20", "--json")
    assert r.code == 0, r.err
    assert [p["name"] for p in r.json()["poses"]] == ["via1", "via2", "via3"]
    pf = posefile.read(path)
    assert [tuple(p.joints) for p in pf.poses] == [tuple(q) for q in CONFIGS[:3]]


def test_interactive_record_enter_name_and_q(mock34, tmp_path):
    import subprocess

    path = tmp_path / "interactive.ur3dq"
    mock34.set_joints(CONFIGS[0])
    proc = spawn("--host", mock34.host, "record", path, stdin=subprocess.PIPE)
    try:
        proc.stdin.write("\nhome\n")                       # Enter, then a name
        proc.stdin.flush()
        assert mock34.wait_for(lambda: path.exists() and "home " in path.read_text(), timeout=20)
        mock34.set_joints(CONFIGS[1])
        proc.stdin.write("\n\n")                           # Enter, default name
        proc.stdin.flush()
        assert mock34.wait_for(lambda: "p1 " in path.read_text(), timeout=20)
        proc.stdin.write("q\n")
        proc.stdin.flush()
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    assert proc.returncode == 0, err
    assert "Name [home]" not in err and "Name [p1]" in err
    assert "Wrote 2 pose(s)" in err
    pf = posefile.read(path)
    assert pf.names() == ["home", "p1"]
    assert [tuple(p.joints) for p in pf.poses] == [CONFIGS[0], CONFIGS[1]]


def test_record_with_tcp_stores_tcp_poses(mock34, tmp_path):
    path = tmp_path / "tcp.ur3dq"
    mock34.set_joints(CONFIGS[0])
    r = cli("--host", mock34.host, "record", path, "--count", "1", "--tcp", "0 0 0.1 0 0 0", "--name", "tool")
    assert r.code == 0, r.err
    assert "Recorded tool" in r.err and "Wrote 1 pose(s)" in r.err
    pf = posefile.read(path)
    assert pf.tcp.tolist() == [0, 0, 0.1, 0, 0, 0]
    expected = forward_kinematics(CONFIGS[0], tcp=[0, 0, 0.1, 0, 0, 0])
    assert np.array_equal(posefile.canonical_sign(pf.poses[0].coefficients), posefile.canonical_sign(expected.coefficients))
    flange = forward_kinematics(CONFIGS[0])
    assert pose_error(pf.poses[0].pose, flange)[0] == pytest.approx(0.1, abs=1e-12)
    # appending with another TCP is refused before connecting
    r = cli("--host", mock34.host, "record", path, "--count", "1", "--tcp", "0 0 0.2 0 0 0")
    assert r.code == 2 and "tcp" in r.err


def test_record_refuses_while_the_arm_moves(mock34, tmp_path):
    path = tmp_path / "moving.ur3dq"
    mock34.set_joints(CONFIGS[0])
    from ur3dq.link import Link

    with Link.connect(mock34.host) as link:
        link.send_program("movej([%s], a=0.5, v=0.2)" % ",".join(repr(x) for x in CONFIGS[1]))
        assert mock34.wait_for(lambda: mock34.program_running, timeout=5)
        r = cli("--host", mock34.host, "record", path, "--count", "1", "--wait", "0.5")
        link.stopj()
    assert r.code == 4
    assert "did not come to rest within 0.5 s; nothing was recorded" in r.err
    assert not path.exists()


def test_hand_edited_pose_lands_on_the_edited_pose(mock, tmp_path):
    path = write_taught_file(tmp_path / "edit.ur3dq", CONFIGS[:2])
    text = path.read_text().splitlines()
    # translate p2 by 5 cm along base z, keeping its recorded joints as the IK reference
    line_index = next(i for i, line in enumerate(text) if line.startswith("p2 "))
    fields = text[line_index].split()
    old = DualQuaternion.from_coefficients([float(x) for x in fields[1:9]])
    shifted = DualQuaternion.from_pose_vector([0, 0, 0.05, 0, 0, 0]) * old
    text[line_index] = " ".join(["p2", *map(repr, map(float, shifted.coefficients)), *fields[9:]])
    path.write_text("\n".join(text) + "\n")

    mock.set_joints(CONFIGS[0])
    r = cli("--host", mock.host, "run", path, "--yes", "--json", *FAST)
    assert r.code == 0, r.err
    final = np.array(mock.joints)
    dp, dr = pose_error(forward_kinematics(final), shifted)
    assert dp < 1e-9 and dr < 1e-9
    assert np.max(np.abs(final - CONFIGS[1])) < 0.3           # same branch, near the taught joints
    assert np.linalg.norm(forward_kinematics(final).translation - forward_kinematics(CONFIGS[1]).translation) == \
        pytest.approx(0.05, abs=1e-9)
    assert r.json()["results"][1]["position_error_mm"] < 1e-6


def test_dry_run_sends_nothing(mock, tmp_path):
    path = write_taught_file(tmp_path / "dry.ur3dq")
    mock.set_joints(CONFIGS[0])
    r = cli("--host", mock.host, "run", path, "--dry-run", "--json")
    assert r.code == 0, r.err
    plan = r.json()["plan"]
    assert [s["name"] for s in plan["steps"]] == ["p1", "p2", "p3", "p4"]
    assert plan["start_joints_rad"] == list(CONFIGS[0])
    assert mock.programs_on() == []
    assert mock.joints == tuple(CONFIGS[0])


def test_dry_run_without_a_robot_plans_offline(tmp_path):
    path = write_taught_file(tmp_path / "offline.ur3dq")
    r = cli("run", path, "--dry-run")
    assert r.code == 0, r.err
    assert "p4" in r.err and "offline" in r.err


def test_start_at_and_loop(mock34, tmp_path):
    path = write_taught_file(tmp_path / "loop.ur3dq", CONFIGS[:3], names=["home", "pick", "place"])
    mock34.set_joints(CONFIGS[1])
    r = cli("--host", mock34.host, "run", path, "--yes", "--start-at", "pick", "--loop", "2", "--json", *FAST)
    assert r.code == 0, r.err
    assert [x["name"] for x in r.json()["results"]] == ["pick", "place", "pick", "place"]
    assert movej_targets(mock34) == [CONFIGS[1], CONFIGS[2], CONFIGS[1], CONFIGS[2]]
    assert mock34.joints == CONFIGS[2]


def test_run_human_output_has_plan_and_result_tables(mock34, tmp_path):
    path = write_taught_file(tmp_path / "human.ur3dq", CONFIGS[:2])
    mock34.set_joints(CONFIGS[0])
    r = cli("--host", mock34.host, "run", path, "--yes", *FAST)
    assert r.code == 0, r.err
    assert r.out == ""                                        # people's output goes to stderr
    assert "Plan" in r.err and "Result" in r.err and "Reached all 2 poses" in r.err
    assert re.search(r"p2.*yes", r.err)


def test_sim_runs_the_example_and_starts_at_the_first_pose(tmp_path):
    path = write_taught_file(tmp_path / "sim.ur3dq", CONFIGS[1:3])
    r = cli("--sim", "run", path, "--yes", "--json", *FAST)
    assert r.code == 0, r.err
    data = r.json()
    assert data["plan"]["start_joints_rad"] == list(CONFIGS[1])     # the mock started at p1's joints
    assert data["results"][0]["actual_rad"] == list(CONFIGS[1])
    assert data["results"][1]["actual_rad"] == list(CONFIGS[2])


@pytest.mark.parametrize("example", ["pick_and_place.ur3dq", "wrist_singular.ur3dq"])
def test_bundled_examples_run_with_sim(example):
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    path = os.path.join(here, "poses", example)
    pf = posefile.read(path)
    r = cli("--sim", "run", path, "--yes", "--json", *FAST)
    assert r.code == 0, r.err
    results = r.json()["results"]
    assert [x["name"] for x in results] == pf.names()
    for res, pose in zip(results, pf.poses):
        assert res["actual_rad"] == pose.joints.tolist()
    if example == "wrist_singular.ur3dq":
        assert any(s["singular"] for s in r.json()["plan"]["steps"])


def test_speed_above_the_model_limit_is_a_usage_error(mock34, tmp_path):
    path = write_taught_file(tmp_path / "fast.ur3dq", CONFIGS[:1])
    r = cli("--host", mock34.host, "run", path, "--yes", "--speed", "3.5")
    assert r.code == 2 and "3.5 rad/s is above the UR3's limit" in r.err
    assert mock34.programs_on() == []


def test_run_needs_yes_without_a_terminal(mock34, tmp_path):
    path = write_taught_file(tmp_path / "tty.ur3dq", CONFIGS[:1])
    r = cli("--host", mock34.host, "run", path)
    assert r.code == 2 and "--yes" in r.err
    assert mock34.programs_on() == []
