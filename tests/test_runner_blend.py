"""Blended paths without a robot: radii, the program text, path tracking, execute_blended's failure paths.

The radii are checked against their defining properties (never above R,
neighbouring blend spheres disjoint for every TCP considered, not reduced
needlessly, last move 0) computed here from ``forward_kinematics`` point by
point, independently of the vectorised code under test.  ``execute_blended``
is driven through a scripted fake link to pin down the stopj and last-pose
rules of every failure path.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ur3dq import blend, runner
from ur3dq.errors import ConnectionFailure, Interrupted, RobotNotReady, UsageError
from ur3dq.kinematics import forward_kinematics
from ur3dq.robots import get_robot

UR3 = get_robot("UR3")
LIMITS = np.asarray(UR3.joint_limits, dtype=float)

finite_joint = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)
joints6 = st.lists(finite_joint, min_size=6, max_size=6).map(lambda v: np.array(v, dtype=float))
tcp6 = st.tuples(*[st.floats(-0.2, 0.2)] * 3, *[st.floats(-1.0, 1.0)] * 3).map(np.array)


def make_plan(points, tcp=None, names=None, speed=1.0, acc=2.0):
    """A Plan straight from joint points (points[0] is the start), no IK involved."""
    points = [np.asarray(p, dtype=float) for p in points]
    tcp = np.zeros(6) if tcp is None else np.asarray(tcp, dtype=float)
    steps = []
    for k in range(1, len(points)):
        delta = np.abs(points[k] - points[k - 1])
        steps.append(runner.PlanStep(
            index=k - 1, name=(names[k - 1] if names else f"p{k}"), line=2 + k,
            pose=forward_kinematics(points[k], robot=UR3, tcp=tcp), start=points[k - 1].copy(),
            target=points[k].copy(), largest_move=float(delta.max()), leading_joint=int(delta.argmax()),
            duration=runner.move_duration(float(delta.max()), speed, acc), singular=False, configuration={},
            reference="recorded"))
    return runner.Plan(path="demo.ur3dq", robot=UR3, tcp=tcp, speed=speed, acc=acc, max_joint_move=math.inf,
                       start_joints=points[0], steps=steps)


def tcp_point(q, tcp):
    return np.asarray(forward_kinematics(q, robot=UR3, tcp=None if not np.any(tcp) else tcp).translation)


# --------------------------------------------------------------------------
# the radius value


@given(st.floats(0.0, 2.0))
def test_check_blend_accepts_0_to_2_m_unchanged(r):
    assert blend.check_blend(r) == r


@pytest.mark.parametrize("bad", [-1e-9, -0.1, 2.0000001, 5.0, math.inf, -math.inf, math.nan, "abc", None])
def test_check_blend_refuses_everything_else_with_a_usage_error(bad):
    with pytest.raises(UsageError, match="--blend"):
        blend.check_blend(bad)


def test_blend_max_is_ur_rtde_limit():
    assert blend.UR_BLEND_MAX == 2.0


# --------------------------------------------------------------------------
# radii


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(joints6, min_size=3, max_size=6), st.floats(0.0, 2.0), tcp6, tcp6)
def test_radii_never_overlap_and_are_not_reduced_needlessly(points, radius, plan_tcp, controller_tcp):
    plan = make_plan(points, tcp=plan_tcp)
    radii = blend.blend_radii(plan, radius, tcps=[controller_tcp])
    n = len(plan.steps)
    assert radii.shape == (n,)
    assert radii[-1] == 0.0
    assert np.all(radii >= 0.0) and np.all(radii <= radius)
    # chords of every move, for each TCP that matters, point by point
    chords = []
    for k in range(n):
        chords.append(min(float(np.linalg.norm(tcp_point(points[k + 1], t) - tcp_point(points[k], t)))
                          for t in (plan_tcp, np.zeros(6), controller_tcp)))
    for k in range(n - 1):
        # sphere k (around pose k, the end of move k) and sphere k+1 share move k+1: disjoint
        assert radii[k] + radii[k + 1] <= chords[k + 1] + 1e-12
        # no sphere holds a neighbouring pose
        assert radii[k] <= chords[k] / 2 + 1e-12 and radii[k] <= chords[k + 1] / 2 + 1e-12
        # reduced only when a neighbouring chord demands it
        assert (radii[k] == radius or math.isclose(radii[k], chords[k] / 2, rel_tol=1e-9, abs_tol=1e-12)
                or math.isclose(radii[k], chords[k + 1] / 2, rel_tol=1e-9, abs_tol=1e-12))


def test_a_pose_the_arm_does_not_move_to_gets_no_blend():
    q = [0.3, -1.2, 1.1, -1.4, -1.3, 0.4]
    far = [0.9, -1.0, 0.8, -1.5, -1.3, 1.0]
    plan = make_plan([q, q, far, q])                 # already at p1: no move into it
    radii = blend.blend_radii(plan, 0.05)
    assert radii[0] == 0.0 and radii[1] == 0.05 and radii[2] == 0.0


def test_a_pure_wrist_3_turn_does_not_move_the_flange_so_no_blend():
    q = np.array([0.3, -1.2, 1.1, -1.4, -1.3, 0.4])
    turned = q + np.array([0, 0, 0, 0, 0, 1.0])
    far = q + np.array([0.5, 0, 0, 0, 0, 0])
    plan = make_plan([far, q, turned, far])
    assert blend.blend_radii(plan, 0.05)[1] < 1e-12     # the flange stays put on a wrist-3 turn
    # with a TCP off the wrist-3 axis the tool point does move, but the flange still rules
    plan = make_plan([far, q, turned, far], tcp=[0.0, 0.1, 0.05, 0, 0, 0])
    assert blend.blend_radii(plan, 0.05)[1] < 1e-12


# --------------------------------------------------------------------------
# the program text

NUMBER = r"-?\d+\.\d+"
MOVEJ = re.compile(rf"^  movej\(\[({NUMBER}(?:,{NUMBER}){{5}})\], a=({NUMBER}), v=({NUMBER}), r=({NUMBER})\)$")


@settings(max_examples=40, deadline=None)
@given(st.lists(joints6, min_size=2, max_size=6), st.floats(0.0, 2.0),
       st.floats(0.01, 3.0), st.floats(0.01, 40.0))
def test_program_is_one_def_with_lossless_numbers_and_r_zero_at_the_end(points, radius, speed, acc):
    plan = make_plan(points, names=[f"secret_name_{k}" for k in range(len(points) - 1)], speed=speed, acc=acc)
    path = blend.prepare(plan, radius)
    lines = path.program.splitlines()
    assert path.program.endswith("end\n")
    assert lines[0] == "def ur3dq_path():" and lines[-1] == "end"
    body = lines[1:-1]
    assert len(body) == len(plan.steps)
    for line, step, r in zip(body, plan.steps, path.radii):
        m = MOVEJ.match(line)
        assert m, line
        assert tuple(float(x) for x in m.group(1).split(",")) == tuple(step.target)   # exact round trip
        assert float(m.group(2)) == acc and float(m.group(3)) == speed
        assert float(m.group(4)) == r
    assert MOVEJ.match(body[-1]).group(4) == "0.0"
    assert "secret_name" not in path.program and "demo" not in path.program
    assert path.program.isascii()
    assert path.duration == pytest.approx(sum(s.duration for s in plan.steps), rel=1e-12)
    assert blend.blended_program(plan, radius) == path.program


def test_clamped_poses_are_named():
    q = np.array([0.3, -1.2, 1.1, -1.4, -1.3, 0.4])
    near = q + np.array([0.01, 0, 0, 0, 0, 0])            # a few mm of TCP travel
    far = q + np.array([0.6, 0, 0, 0, 0, 0])
    plan = make_plan([far, q, near, far], names=["a", "b", "c"])
    path = blend.prepare(plan, 0.05)
    assert path.clamped == ("a", "b")
    assert path.radii[0] < 0.05 and path.radii[1] < 0.05
    d = path.to_dict()
    assert d["clamped_at"] == ["a", "b"] and d["radius_m"] == 0.05 and d["radii_m"][-1] == 0.0


def test_empty_plan_cannot_be_blended():
    plan = make_plan([[0.0] * 6])
    with pytest.raises(UsageError):
        blend.prepare(plan, 0.01)


# --------------------------------------------------------------------------
# tracking the path


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(3, 7), st.integers(3, 9))
def test_tracker_follows_samples_along_the_path(seed, n_points, per_segment):
    # generic points (Gaussian): no segment passes near another one
    pts = np.random.default_rng(seed).normal(0.0, 1.0, size=(n_points, 6))
    tracker = blend.PathTracker(pts)
    last_fraction = 0.0
    for k in range(len(pts) - 1):
        for t in np.linspace(0.15, 0.85, per_segment):
            q = pts[k] + t * (pts[k + 1] - pts[k])
            # the tracker may only be on the true segment, where a generic path has one fit
            assert tracker.update(q) == k
            assert tracker.fraction >= last_fraction - 1e-12
            last_fraction = tracker.fraction
    assert last_fraction <= 1.0


def test_tracker_follows_a_path_back_along_the_same_line():
    a = np.array([0.3, -1.2, 1.1, -1.4, -1.3, 0.4])
    b = a + 0.5
    tracker = blend.PathTracker([a, b, a, b])
    seen = []
    for k, (p, q) in enumerate(((a, b), (b, a), (a, b))):
        for t in np.linspace(0.1, 1.0, 10):        # the arm passes the via point (t = 1) on its way
            segment = tracker.update(p + t * (q - p))
            if t < 1.0:                             # at a via point either neighbour is right
                seen.append((k, segment))
    assert [s for _, s in seen] == [k for k, _ in seen]


def test_tracker_skips_a_zero_length_first_move():
    a = np.array([0.3, -1.2, 1.1, -1.4, -1.3, 0.4])
    b = a + 0.5
    tracker = blend.PathTracker([a, a, b])
    assert tracker.update(a + 0.25) == 1


# --------------------------------------------------------------------------
# execute_blended through a scripted link


class Status:
    def __init__(self, joints, tcp_offset=None):
        self.joints = np.asarray(joints, dtype=float)
        self.tcp_offset = tcp_offset


class FakeLink:
    """Replays joints along the path to ``run_program``'s on_progress, then does ``ending``."""

    def __init__(self, points, stop_on_segment=None, ending=None, final=None):
        self.points = np.asarray(points, dtype=float)
        self.stop_on_segment = stop_on_segment
        self.ending = ending
        self.final = self.points[-1] if final is None else np.asarray(final, dtype=float)
        self.calls = []

    def check_ready(self, allow_program=False):
        self.calls.append("check_ready")
        return Status(self.points[0])

    def run_program(self, text, expected_duration, on_progress=None, timeout=None, target=None):
        self.calls.append(("run_program", text, expected_duration, None if target is None else tuple(target)))
        last = len(self.points) - 1 if self.stop_on_segment is None else self.stop_on_segment + 1
        for k in range(min(last, len(self.points) - 1)):
            for t in (0.2, 0.5, 0.8):
                if self.stop_on_segment is not None and k == self.stop_on_segment and t > 0.5:
                    raise self.ending
                on_progress(0.0, self.points[k] + t * (self.points[k + 1] - self.points[k]))
        if self.ending is not None and self.stop_on_segment is None:
            raise self.ending
        return Status(self.final)

    def wait_still(self, timeout=5.0):
        self.calls.append("wait_still")
        return self.final

    def stopj(self, acc=2.0):
        self.calls.append("stopj")
        return True

    def movej(self, *a, **k):                                   # blend 0 must not come here via run_program
        raise AssertionError("execute_blended must not call movej for R > 0")


POINTS = [[0.3, -1.2, 1.1, -1.4, -1.3, 0.4], [-0.6, -1.9, -1.2, -1.7, 1.4, -0.3],
          [0.9, -1.0, 0.8, -1.5, 0.0, 1.0], [2.2, -2.1, 1.6, -0.9, -1.5, 2.5], [0.3, -1.2, 1.1, -1.4, -1.3, 0.4]]


def test_execute_blended_sends_one_program_and_verifies_only_the_end():
    plan = make_plan(POINTS)
    link = FakeLink(POINTS)
    events = []
    results = blend.execute_blended(plan, link, 0.05, on_progress=events.append)
    runs = [c for c in link.calls if isinstance(c, tuple)]
    assert len(runs) == 1 and "stopj" not in link.calls
    _, text, expected, target = runs[0]
    assert text == blend.blended_program(plan, 0.05, start=POINTS[0])
    assert target == tuple(POINTS[-1])
    assert expected == pytest.approx(sum(s.duration for s in plan.steps))
    assert len(results) == 1 and results[0].reached and results[0].step is plan.steps[-1]
    kinds = [e.kind for e in events]
    assert kinds[0] == "start" and kinds[-1] == "arrived"
    assert [e.step.name for e in events if e.kind == "passed"] == ["p1", "p2", "p3"]
    fractions = [e.fraction for e in events if e.kind == "moving"]
    assert fractions == sorted(fractions) and 0 < fractions[-1] <= 1


@pytest.mark.parametrize("segment,passed", [(0, None), (1, "p1"), (2, "p2"), (3, "p3")])
def test_protective_stop_mid_path_stopj_and_names_the_last_pose_passed(segment, passed):
    plan = make_plan(POINTS)
    link = FakeLink(POINTS, stop_on_segment=segment,
                    ending=RobotNotReady("The robot stopped during the program: it is in a protective stop.",
                                         state="PROTECTIVE_STOP"))
    with pytest.raises(RobotNotReady) as info:
        blend.execute_blended(plan, link, 0.05)
    assert link.calls[-1] == "stopj"
    assert info.value.state == "PROTECTIVE_STOP" and info.value.last_pose == passed
    text = str(info.value)
    assert "protective stop" in text and "stopj was sent" in text and "'p4'" in text
    assert (f"the last pose passed was '{passed}'" if passed else "no pose was passed yet") in text


def test_connection_lost_mid_path_stopj_and_last_pose():
    plan = make_plan(POINTS)
    link = FakeLink(POINTS, stop_on_segment=2, ending=ConnectionFailure("Lost the connection to x (reset)."))
    with pytest.raises(ConnectionFailure) as info:
        blend.execute_blended(plan, link, 0.05)
    assert link.calls[-1] == "stopj" and info.value.last_pose == "p2"


def test_ctrl_c_mid_path_is_interrupted_after_stopj():
    plan = make_plan(POINTS)
    link = FakeLink(POINTS, stop_on_segment=1, ending=KeyboardInterrupt())
    with pytest.raises(Interrupted) as info:
        blend.execute_blended(plan, link, 0.05)
    assert link.calls[-1] == "stopj" and info.value.last_pose == "p1"
    assert "Interrupted" in str(info.value) and "stopj was sent" in str(info.value)


def test_an_exception_of_the_progress_callback_aborts_with_stopj():
    plan = make_plan(POINTS)
    link = FakeLink(POINTS)

    def bad(event):
        if event.kind == "moving":
            raise RuntimeError("display broke")

    with pytest.raises(RuntimeError, match="display broke"):
        blend.execute_blended(plan, link, 0.05, on_progress=bad)
    assert link.calls[-1] == "stopj"


def test_final_pose_missed_is_not_arrived_with_stopj():
    plan = make_plan(POINTS)
    off = np.array(POINTS[-1]) + np.array([0, 0, 0, 0, 0, 0.01])
    link = FakeLink(POINTS, final=off)
    with pytest.raises(runner.NotArrived) as info:
        blend.execute_blended(plan, link, 0.05)
    assert link.calls[-1] == "stopj" and "'p4'" in str(info.value) and info.value.last_pose == "p3"


def test_first_move_too_large_from_the_actual_joints_moves_nothing():
    plan = make_plan(POINTS)
    plan.max_joint_move = 0.5
    link = FakeLink(POINTS)
    link.points = np.array(POINTS)
    link.points[0] = np.array(POINTS[1]) + 1.0          # the arm is far from where the plan assumed
    with pytest.raises(runner.MoveTooLarge):
        blend.execute_blended(plan, link, 0.05)
    assert not any(isinstance(c, tuple) for c in link.calls)


def test_blend_zero_is_pose_by_pose():
    plan = make_plan(POINTS)
    calls = []

    class MovejLink(FakeLink):
        def joints(self):
            return self.points[0]

        def movej(self, q, acc, vel, timeout=None, on_progress=None):
            calls.append(tuple(q))
            self.final = np.asarray(q, dtype=float)
            return self.final

        def run_program(self, *a, **k):
            raise AssertionError("R = 0 must not send a blended program")

    results = blend.execute_blended(plan, MovejLink(POINTS), 0.0)
    assert calls == [tuple(p) for p in POINTS[1:]]
    assert [r.step.name for r in results] == ["p1", "p2", "p3", "p4"]


def test_bad_radius_is_refused_before_anything_is_sent():
    plan = make_plan(POINTS)
    link = FakeLink(POINTS)
    with pytest.raises(UsageError):
        blend.execute_blended(plan, link, 2.5)
    assert link.calls == []
