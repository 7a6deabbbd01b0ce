"""End to end: a pose file's actions (gripper outputs, waits, waiting for an input) on the mock, 3.4 / 3.15 / 5.x.

The real ``ur3dq`` CLI drives the mock controller through ``urx`` and the
state stream; the order of outputs and motions is read from the mock's
``events`` (controller time, the clock of the state messages):

* an output is set only after the arm came to rest at its pose (a
  ``motion_ended`` whose joints are the pose, no motion between), at most
  one state period (plus the time to send a program) after it;
* a wait lasts its time: the next motion starts no sooner than the wait
  after the output, and at most a state period (plus sending) later;
* a ``wait_di`` goes on once :meth:`MockController.set_digital_input` sets
  the input; one that times out exits 6 after ``stopj`` and moves nothing
  more.
"""

from __future__ import annotations

import re
import threading
from pathlib import Path

import numpy as np
import pytest

from e2e_helpers import cli
from ur3dq import posefile
from ur3dq.kinematics import forward_kinematics
from ur3dq.plan_model import pose_error

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "poses" / "pick_and_place.ur3dq"
FIRMWARES = ["3.4", "3.15", "5.x"]
#: The secondary interface's state period (10 Hz on every version) [s].
PERIOD = 0.1
#: Room for sending the next program and the test machine's load [s].
SENDING = 0.15
FAST = ("--speed", "3", "--acc", "20")
Q_A = (0.3, -1.2, 1.1, -1.4, -1.3, 0.4)
Q_B = (0.4, -1.25, 1.15, -1.4, -1.3, 0.4)


def events(mock, *kinds):
    return [(kind, info) for _, kind, info in list(mock.events) if kind in kinds]


def at_pose(joints, pose, tol=1e-6):
    dp, dr = pose_error(forward_kinematics(joints), pose)
    return dp <= tol and dr <= tol


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_the_example_sets_the_gripper_only_at_rest_at_its_pose_and_waits(make_mock, firmware):
    pf = posefile.read(EXAMPLE)
    mock = make_mock(firmware=firmware, joints=pf.poses[0].joints)
    result = cli("--host", mock.host, "run", EXAMPLE, "--yes", *FAST)
    assert result.code == 0, result.err
    timeline = events(mock, "digital_output", "motion_started", "motion_ended")
    outputs = [(k, info) for k, (kind, info) in enumerate(timeline) if kind == "digital_output"]
    expected = [(p, a) for p in pf.poses for a in p.actions if a.kind == "tool_do"]
    assert [(i["kind"], i["number"], i["value"]) for _, i in outputs] == [("tool", a.number, a.value)
                                                                         for _, a in expected]
    for (k, out), (pose, _action) in zip(outputs, expected):
        kind, ended = timeline[k - 1]            # the event just before the output: the arm came to rest ...
        assert kind == "motion_ended" and at_pose(ended["joints"], pose.pose), pose.name     # ... at its pose
        assert 0.0 <= out["time"] - ended["time"] <= PERIOD + SENDING
        kind, started = timeline[k + 1]          # the next motion starts after the wait of 0.5 s
        wait = [a.seconds for a in pose.actions if a.kind == "wait"][0]
        assert kind == "motion_started"
        assert wait <= started["time"] - out["time"] <= wait + PERIOD + SENDING
    assert mock.digital_outputs["tool"] == [False, False]
    assert "set tool output 0 to 1; wait 0.5 s" in result.err          # the result table (on stderr)
    assert re.search(r"Digital outputs after the run: standard 0-7: 0 0 0 0 0 0 0 0, tool 0-1: 0 0\.",
                     result.err)


def cell_file(tmp_path, actions_after_a):
    text = posefile.header_lines("UR3", version=2)
    text += posefile.format_pose_line("a", forward_kinematics(Q_A), joints=Q_A)
    text += "".join(f"{a}\n" for a in actions_after_a)
    text += posefile.format_pose_line("b", forward_kinematics(Q_B), joints=Q_B)
    path = tmp_path / "cell.ur3dq"
    path.write_text(text)
    return path


def run_in_thread(*args):
    out = {}
    thread = threading.Thread(target=lambda: out.setdefault("result", cli(*args)), daemon=True)
    thread.start()
    return thread, out


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_wait_di_goes_on_when_the_input_comes(make_mock, tmp_path, firmware):
    path = cell_file(tmp_path, ["! wait_di 3 1 timeout 20", "! do 5 1"])
    mock = make_mock(firmware=firmware, joints=[0.2, -1.2, 1.1, -1.4, -1.3, 0.4])
    thread, out = run_in_thread("--host", mock.host, "run", path, "--yes", *FAST)
    pose_a = forward_kinematics(Q_A)
    assert mock.wait_for(lambda: any(kind == "motion_ended" and at_pose(i["joints"], pose_a)
                                     for kind, i in events(mock, "motion_ended")), timeout=20)
    assert events(mock, "digital_output") == [] and mock.digital_outputs["standard"][5] is False
    mock.set_digital_input(3, True)
    thread.join(timeout=30)
    assert not thread.is_alive()
    result = out["result"]
    assert result.code == 0, result.err
    timeline = events(mock, "digital_input", "digital_output", "motion_started")
    assert [kind for kind, _ in timeline][-3:] == ["digital_input", "digital_output", "motion_started"]
    (_, came), (_, output), _ = timeline[-3:]
    assert (output["kind"], output["number"], output["value"]) == ("standard", 5, True)
    assert 0.0 <= output["time"] - came["time"] <= PERIOD + SENDING      # seen within a state period, then set
    assert mock.digital_outputs["standard"][5] is True


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_a_timed_out_wait_di_stops_with_exit_6_and_moves_no_further(make_mock, tmp_path, firmware):
    path = cell_file(tmp_path, ["! tool_do 1 1", "! wait_di 2 1 timeout 0.3"])
    mock = make_mock(firmware=firmware, joints=[0.2, -1.2, 1.1, -1.4, -1.3, 0.4])
    result = cli("--host", mock.host, "run", path, "--yes", *FAST)
    assert result.code == 6, result.err
    line = [x for x in result.err.splitlines() if x.startswith("Error:")]
    assert line == ["Error: Input 2 did not become 1 within 0.3 s (the action '! wait_di 2 1 timeout 0.3' "
                    "(line 9) after pose 'a'); the run stopped there with the arm at 'a', the outputs left as they "
                    "are; stopj was sent."]
    # written before the command returned; the mock's I/O thread may read it a moment later on a loaded machine
    assert mock.wait_for(lambda: any(re.match(r"^stopj\(", text) for text in mock.programs_on()), 2.0)
    kinds = [kind for kind, _ in events(mock, "motion_started", "motion_ended")]
    assert kinds == ["motion_started", "motion_ended"]           # the move to a, none to b
    assert mock.digital_outputs["tool"] == [False, True]         # the gripper keeps its part


def test_run_json_lists_actions_and_the_final_outputs(make_mock, tmp_path):
    path = cell_file(tmp_path, ["! do 0 1", "! tool_do 1 1", "! wait 0.1"])
    mock = make_mock(joints=list(Q_A))
    result = cli("--host", mock.host, "run", path, "--yes", "--json", *FAST)
    assert result.code == 0, result.err
    data = result.json()
    assert [a["text"] for a in data["plan"]["steps"][0]["actions"]] == ["do 0 1", "tool_do 1 1", "wait 0.1"]
    assert data["digital_outputs"] == {"standard": [True] + [False] * 7, "tool": [False, True]}
    assert data["digital_outputs"] == mock.digital_outputs
    assert np.allclose(data["results"][-1]["actual_rad"], Q_B, atol=1e-9)


def test_a_blended_run_stops_for_the_actions_and_blends_the_rest(make_mock, tmp_path):
    qs = [(0.2, -1.2, 1.1, -1.4, -1.3, 0.4), (0.5, -1.2, 1.1, -1.4, -1.3, 0.4), (0.8, -1.2, 1.1, -1.4, -1.3, 0.4),
          (1.1, -1.2, 1.1, -1.4, -1.3, 0.4), (1.4, -1.2, 1.1, -1.4, -1.3, 0.4)]
    text = posefile.header_lines("UR3", version=2)
    for k, q in enumerate(qs):
        text += posefile.format_pose_line(f"p{k}", forward_kinematics(q), joints=q)
        if k == 2:
            text += "! tool_do 0 1\n"
    path = tmp_path / "blended.ur3dq"
    path.write_text(text)
    mock = make_mock(joints=list(qs[0]))
    result = cli("--host", mock.host, "run", path, "--yes", "--blend", "0.02", *FAST)
    assert result.code == 0, result.err
    timeline = events(mock, "digital_output", "motion_started", "motion_ended")
    assert [kind for kind, _ in timeline] == ["motion_started", "motion_ended", "digital_output",
                                              "motion_started", "motion_ended"]   # p1 and p3 passed, not stopped at
    assert at_pose(timeline[1][1]["joints"], forward_kinematics(qs[2]))
    assert at_pose(timeline[4][1]["joints"], forward_kinematics(qs[4]))
    programs = [t.replace(" ", "") for t in mock.programs_on() if "movej" in t]
    assert [p.count("movej") for p in programs] == [3, 2]          # p0 p1 p2 | p3 p4: one program per part
    assert [p.count("r=0.02") for p in programs] == [1, 1]         # blended at p1 and p3; p2 and p4 stop (r=0)
    assert "Reached the 2 stop points of 5 poses (the others blended)" in result.err



@pytest.mark.parametrize("action", ["! wait 20", "! wait_di 4 1 timeout 20"])
def test_ctrl_c_at_a_stop_point_stops_and_leaves_the_gripper_closed(make_mock, tmp_path, action):
    from e2e_helpers import interrupt_when, spawn

    path = cell_file(tmp_path, ["! tool_do 0 1", action])
    mock = make_mock(joints=[0.2, -1.2, 1.1, -1.4, -1.3, 0.4])
    proc = spawn("--host", mock.host, "run", path, "--yes", *FAST)
    # the gripper closed and the program that closed it has ended: the arm stands at 'a', in its actions
    out, err = interrupt_when(proc, lambda: mock.digital_outputs["tool"][0] and not mock.program_running, 30)
    assert proc.returncode == 130, err
    # the signal lands at the stop point: while the output is confirmed on the state stream, or in the wait
    landed = re.search(r"Interrupted during the action '! (.*?)' \(line (\d)\) after pose 'a'; the arm stands at "
                       r"'a', the outputs are left as they are; stopj was sent\.", err)
    assert landed and (landed.group(1), landed.group(2)) in {("tool_do 0 1", "8"), (action[2:], "9")}, err
    assert "Traceback" not in err
    assert mock.wait_for(lambda: re.match(r"^stopj\(", mock.programs_on()[-1]), 2.0), mock.programs_on()[-1:]
    assert mock.digital_outputs["tool"] == [True, False]                 # the gripper keeps its part
    assert [kind for kind, _ in events(mock, "motion_started")] == ["motion_started"]   # never left for b
