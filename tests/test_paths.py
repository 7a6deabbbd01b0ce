"""ur3dq.paths: line (movel) and screw (ScLERP) interpolation, lengths, sampling, chord deviation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings, strategies as st

from ur3dq import paths
from ur3dq.dualquat import (
    dq_conjugate,
    dq_from_pose_vector,
    dq_from_rotation_translation,
    dq_multiply,
    dq_translation,
    quat_conjugate,
    quat_multiply,
)
from ur3dq.errors import UsageError

pytestmark = pytest.mark.timeout(120)

finite = st.floats(-1.0, 1.0, allow_nan=False)
quat = st.tuples(finite, finite, finite, finite).filter(lambda q: np.linalg.norm(q) > 0.1)
vec = st.tuples(finite, finite, finite)


def pose_of(q, t):
    q = np.asarray(q, dtype=float)
    return dq_from_rotation_translation(q / np.linalg.norm(q), np.asarray(t, dtype=float))


poses_st = st.builds(pose_of, quat, vec)
kinds = st.sampled_from(paths.KINDS)


def rotation_angle(r0, r1):
    rel = quat_multiply(quat_conjugate(r0), r1)
    return 2.0 * np.arctan2(np.linalg.norm(rel[..., 1:], axis=-1), np.abs(rel[..., 0]))


def unit_errors(c):
    r, d = c[:, :4], c[:, 4:]
    return np.abs(np.linalg.norm(r, axis=1) - 1.0).max(), np.abs(np.sum(r * d, axis=1)).max()


# --- ends, units, signs ------------------------------------------------------

@settings(max_examples=200, deadline=None)
@given(poses_st, poses_st, kinds)
def test_ends_are_the_inputs_bit_for_bit(a, b, kind):
    out = paths.poses(a, b, [0.0, 0.3, 1.0], kind)
    expected_end = -b if np.dot(a[:4], b[:4]) < 0 else b
    assert np.array_equal(out[0], a)
    assert np.array_equal(out[-1], expected_end)


@settings(max_examples=200, deadline=None)
@given(poses_st, poses_st, kinds)
def test_samples_are_unit_and_sign_continuous(a, b, kind):
    out = paths.poses(a, b, np.linspace(0.0, 1.0, 257), kind)
    norm_err, dot_err = unit_errors(out)
    assert norm_err <= 1e-12 and dot_err <= 1e-12
    # consecutive samples on the same side: r_i · r_(i+1) > 0 (the rotation per step is below 1°)
    assert np.all(np.sum(out[1:, :4] * out[:-1, :4], axis=1) > 0.99)


@settings(max_examples=200, deadline=None)
@given(quat, vec, vec)
@example((1.0, 1.0, 1.0, 5e-324), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0))    # a subnormal rotation: its axis was not unit
def test_pure_translation_screw_is_the_straight_line(q, t0, t1):
    a, b = pose_of(q, t0), pose_of(q, t1)
    s = np.linspace(0.0, 1.0, 33)
    screw = paths.screw_poses(a, b, s)
    line = paths.line_poses(a, b, s)
    assert np.abs(screw - line).max() <= 1e-12
    expected = np.asarray(t0) + s[:, None] * (np.asarray(t1) - np.asarray(t0))
    assert np.abs(dq_translation(screw) - expected).max() <= 1e-12


@settings(max_examples=100, deadline=None)
@given(poses_st, vec, st.floats(1e-12, 1e-6))
def test_tiny_rotation_screw_is_stable_and_close_to_the_line(a, t, angle):
    rel = dq_from_rotation_translation([math.cos(angle / 2), 0, 0, math.sin(angle / 2)], t)
    b = dq_multiply(a, rel)
    s = np.linspace(0.0, 1.0, 17)
    screw = paths.screw_poses(a, b, s)
    line = paths.line_poses(a, b, s)
    assert unit_errors(screw)[0] <= 1e-12 and unit_errors(screw)[1] <= 1e-12
    # a helix with angle θ departs from its chord by at most L/2·tan(θ/4) < L·θ
    assert np.abs(dq_translation(screw) - dq_translation(line)).max() <= 2.0 * angle + 1e-12


@settings(max_examples=200, deadline=None)
@given(poses_st, poses_st, st.floats(0.0, 0.5), st.floats(0.0, 0.5))
def test_screw_is_one_parameter_group(a, b, u, w):
    """(σ0* ⊗ σ(u)) ⊗ (σ0* ⊗ σ(w)) = σ0* ⊗ σ(u + w): a constant screw, independently of the formula."""
    out = paths.screw_poses(a, b, [u, w, u + w])
    rel = dq_multiply(dq_conjugate(a)[None, :], out)
    composed = dq_multiply(rel[0], rel[1])
    sign = 1.0 if np.dot(composed[:4], rel[2][:4]) >= 0 else -1.0
    assert np.abs(composed - sign * rel[2]).max() <= 1e-11


@settings(max_examples=200, deadline=None)
@given(poses_st, poses_st)
def test_line_positions_are_collinear_and_uniform(a, b):
    s = np.linspace(0.0, 1.0, 21)
    p = dq_translation(paths.line_poses(a, b, s))
    p0, p1 = dq_translation(a), dq_translation(b)
    assert np.abs(p - (p0 + s[:, None] * (p1 - p0))).max() <= 1e-12
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert np.abs(steps - np.linalg.norm(p1 - p0) / 20).max() <= 1e-12
    # the orientation turns uniformly too (slerp), along the shorter arc
    ang = rotation_angle(a[:4], paths.line_poses(a, b, s)[:, :4])
    total = rotation_angle(a[:4], b[:4])
    assert np.abs(ang - s * total).max() <= 1e-9


# --- lengths and sampling ------------------------------------------------------

@settings(max_examples=100, deadline=None)
@given(poses_st, poses_st, kinds)
def test_path_length_is_the_sampled_arc_length(a, b, kind):
    length, angle = paths.path_lengths(a, b, kind)
    s = np.linspace(0.0, 1.0, 4001)
    out = paths.poses(a, b, s, kind)
    steps = np.linalg.norm(np.diff(dq_translation(out), axis=0), axis=1)
    assert abs(steps.sum() - length) <= 1e-6 * max(1.0, length)
    # constant speed: every step the same length, the angle proportional to s
    assert np.abs(steps - length / 4000).max() <= 1e-9
    assert abs(angle - rotation_angle(a[:4], b[:4])) <= 1e-9


@settings(max_examples=150, deadline=None)
@given(poses_st, poses_st, kinds, st.floats(1e-3, 0.05), st.floats(math.radians(0.2), math.radians(5)))
def test_sample_spacing_bounds(a, b, kind, max_step, max_angle):
    s = paths.sample_parameters(a, b, kind, max_step=max_step, max_angle=max_angle)
    assert s[0] == 0.0 and s[-1] == 1.0 and s.size >= 2 and np.all(np.diff(s) > 0)
    assert np.allclose(np.diff(s), 1.0 / (s.size - 1), rtol=0, atol=1e-15)
    out = paths.poses(a, b, s, kind)
    step = np.linalg.norm(np.diff(dq_translation(out), axis=0), axis=1)
    turn = rotation_angle(out[:-1, :4], out[1:, :4])
    assert step.max() <= max_step * (1 + 1e-9)
    assert turn.max() <= max_angle * (1 + 1e-9)
    # and not needlessly dense: one interval fewer would break a bound
    length, angle = paths.path_lengths(a, b, kind)
    n = s.size - 1
    assert n == 1 or length / (n - 1) > max_step or angle / (n - 1) > max_angle


def test_one_metre_at_one_millimetre_is_a_thousand_intervals():
    a = pose_of([1, 0, 0, 0], [0, 0, 0])
    b = pose_of([1, 0, 0, 0], [1.0, 0, 0])
    assert paths.sample_parameters(a, b, "l").size == 1001


# --- chord deviation -------------------------------------------------------------

@pytest.mark.parametrize("length, degrees", [(0.3, 90.0), (0.3, 30.0), (0.1, 170.0)])
def test_chord_deviation_of_a_turn_perpendicular_to_the_motion(length, degrees):
    a = dq_from_pose_vector([0.2, -0.1, 0.3, 0.4, 0.0, 0.0])
    # relative move: `length` along the start frame's x, turn about its z (perpendicular)
    rel = dq_from_pose_vector([length, 0, 0, 0, 0, math.radians(degrees)])
    b = dq_multiply(a, rel)
    expected = length / 2 * math.tan(math.radians(degrees) / 4)
    assert paths.chord_deviation(a, b, "s") == pytest.approx(expected, abs=1e-9)
    # independently: the densest sampled helix's distance from the chord
    pts = dq_translation(paths.screw_poses(a, b, np.linspace(0, 1, 20001)))
    sampled = paths.distance_to_path(pts, dq_translation(np.stack([a, b]))).max()
    assert sampled == pytest.approx(expected, abs=1e-8)
    assert paths.chord_deviation(a, b, "l") == 0.0


def test_docs_number_62_mm():
    a = dq_from_pose_vector([0, 0, 0, 0, 0, 0])
    b = dq_from_pose_vector([0.3, 0, 0, 0, 0, math.pi / 2])
    assert round(paths.chord_deviation(a, b, "s") * 1000) == 62


@settings(max_examples=50, deadline=None)
@given(poses_st, poses_st)
def test_chord_deviation_matches_dense_samples(a, b):
    pts = dq_translation(paths.screw_poses(a, b, np.linspace(0, 1, 4001)))
    sampled = paths.distance_to_path(pts, dq_translation(np.stack([a, b]))).max()
    found = paths.chord_deviation(a, b, "s")
    assert sampled <= found + 1e-12
    assert found - sampled <= 1e-5


# --- distance to a polyline ------------------------------------------------------

@settings(max_examples=100, deadline=None)
@given(st.lists(vec, min_size=1, max_size=6), st.lists(vec, min_size=1, max_size=5))
def test_distance_to_path_against_brute_force(path_pts, pts):
    path = np.asarray(path_pts, dtype=float)
    points = np.asarray(pts, dtype=float)
    got = paths.distance_to_path(points, path)
    # brute force: each segment sampled 2001 times (upper bound) and the exact vertex distances (lower bound)
    dense = [path[0:1]]
    for p, q in zip(path[:-1], path[1:]):
        dense.append(p + np.linspace(0, 1, 2001)[:, None] * (q - p))
    dense = np.concatenate(dense)
    upper = np.linalg.norm(points[:, None, :] - dense[None, :, :], axis=2).min(axis=1)
    seg = max((np.linalg.norm(q - p) for p, q in zip(path[:-1], path[1:])), default=0.0)
    assert np.all(got <= upper + 1e-12)
    assert np.all(upper - got <= seg / 2000 + 1e-12)


def test_distance_to_path_numbers():
    got = paths.distance_to_path([[0.5, 0.2, 0.0], [2.0, 0.0, 0.0], [1.0, 1.0, 0.0]],
                                 [[0, 0, 0], [1, 0, 0], [1, 2, 0]])
    assert got.tolist() == pytest.approx([0.2, 1.0, 0.0])


def test_bad_arguments_are_usage_errors():
    a = pose_of([1, 0, 0, 0], [0, 0, 0])
    with pytest.raises(UsageError, match="unknown kind"):
        paths.poses(a, a, [0.5], "c")
    with pytest.raises(UsageError, match=r"\[0, 1\]"):
        paths.line_poses(a, a, [1.5])
    with pytest.raises(UsageError, match="8 finite coefficients"):
        paths.screw_poses(a[:6], a, [0.5])


@settings(max_examples=200, deadline=None)
@given(poses_st, poses_st, kinds)
def test_sampled_is_the_parameters_their_poses_and_the_lengths(a, b, kind):
    # the checker's one-pass sampler gives exactly what the three public steps give
    s, samples, length, angle = paths.sampled(a, b, kind)
    assert np.array_equal(s, paths.sample_parameters(a, b, kind))
    assert np.array_equal(samples, paths.poses(a, b, s, kind))
    assert (length, angle) == paths.path_lengths(a, b, kind)
