"""The URScript lines of planned steps: movej, movel to joints, the movep chain of a screw, set_tcp."""

from __future__ import annotations

import math
import re
from types import SimpleNamespace

import numpy as np

from ur3dq.dualquat import dq_from_rotation_translation, dq_translation, quat_multiply
from ur3dq.kinematics import fk_batch
from ur3dq.motion_program import SCREW_CHORD_TOLERANCE, program, screw_pieces, step_lines
from ur3dq.paths import distance_to_path
from ur3dq.segments import check_segment

START = np.array([0.4, -1.6, 1.7, -1.7, -1.5708, 0.3])


def _screw_step():
    a = fk_batch(START)
    turn = np.array([math.cos(math.radians(15)), 0.0, 0.0, math.sin(math.radians(15))])     # 30° about base z
    b = dq_from_rotation_translation(quat_multiply(turn, a[:4]), dq_translation(a) + [0.06, 0.04, 0.0])
    seg = check_segment(a, b, START, "s", 0.1, 1.0)
    assert seg.ok, seg.problem
    return SimpleNamespace(move="s", target=seg.joints[-1], speed=0.1, acc=1.0, segment=seg)


def _targets(lines):
    return [np.array([float(x) for x in re.match(r"movep\(\[([^\]]*)\]", line).group(1).split(",")])
            for line in lines]


def test_screw_chain_goes_through_followed_joints_within_the_chord_tolerance():
    step = _screw_step()
    lines = step_lines(step, 0.0, 0.5, 1.0)
    assert all(line.startswith("movep([") for line in lines) and len(lines) >= 3
    q = _targets(lines)
    assert np.array_equal(q[-1], np.asarray(step.target))                   # ends at the checked joints
    points = dq_translation(fk_batch(np.array(q)))
    dense = dq_translation(np.asarray(step.segment.poses))
    chain = np.vstack([dense[:1], points])
    # every dense sample lies within the tolerance of the chain of chords
    assert float(distance_to_path(dense, chain).max()) <= SCREW_CHORD_TOLERANCE * (1 + 1e-9)
    assert lines[-1].endswith("r=0.0)")


def test_screw_chain_keeps_its_points_out_of_both_blend_spheres():
    step = _screw_step()
    r_in, r_out = 0.008, 0.01
    q = _targets(step_lines(step, r_out, 0.5, 1.0, radius_in=r_in))
    points = dq_translation(fk_batch(np.array(q[:-1])))            # the intermediate points
    dense = dq_translation(np.asarray(step.segment.poses))
    assert len(points) >= 1
    assert np.all(np.linalg.norm(points - dense[0], axis=1) >= 2 * r_in)
    assert np.all(np.linalg.norm(points - dense[-1], axis=1) >= 2 * r_out)
    assert len(q) < len(_targets(step_lines(step, 0.0, 0.5, 1.0)))      # points near the ends were dropped


def test_a_program_with_a_cartesian_move_sets_the_tcp_first_and_a_joint_only_one_does_not():
    j = SimpleNamespace(move="j", target=START, speed=None, acc=None, segment=None)
    l_ = SimpleNamespace(move="l", target=START + 0.01, speed=0.05, acc=0.5, segment=None)
    tcp = [0, 0, 0.1, 0, 0, 0]
    with_l = program("p", [j, l_], [0.0, 0.0], 0.5, 1.0, tcp).splitlines()
    assert with_l[1] == "  set_tcp(p[0.0,0.0,0.1,0.0,0.0,0.0])" and with_l[3].startswith("  movel([")
    only_j = program("p", [j], [0.0], 0.5, 1.0, tcp)
    assert "set_tcp" not in only_j


def test_screw_pieces_of_a_line_is_its_two_ends():
    line = np.linspace([0, 0, 0], [0.2, 0.1, 0], 201)
    assert screw_pieces(line) == [0, 200]
