"""Test helpers: sign-aware dual-quaternion equality and an independent DH product.

``σ`` and ``−σ`` are the same pose, so poses are compared after choosing,
per pose, the sign that brings the two closest (not by forcing ``rw ≥ 0``,
which is ill-defined when ``rw ≈ 0``).

``dh_forward`` is written from the textbook DH definition with plain 4×4
numpy matrices, independent of ``ur3dq.kinematics``; tests use it as the
oracle for forward kinematics.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["assert_dq_close", "dq_distance", "dh_forward", "matrix_to_dq", "wrapped_distance"]


def _coeffs(x):
    if hasattr(x, "coefficients"):
        return np.asarray(x.coefficients, dtype=float)
    return np.asarray(x, dtype=float)


def dq_distance(a, b):
    """Largest coefficient difference between poses ``(..., 8)``, minimised over the sign of ``b``."""
    a = _coeffs(a)
    b = _coeffs(b)
    plus = np.max(np.abs(a - b), axis=-1)
    minus = np.max(np.abs(a + b), axis=-1)
    return np.minimum(plus, minus)


def assert_dq_close(a, b, atol=1e-12, msg=""):
    """Assert poses ``a`` and ``b`` (DualQuaternion or arrays ``(..., 8)``) are equal up to sign within ``atol``."""
    d = dq_distance(a, b)
    worst = float(np.max(d)) if np.size(d) else 0.0
    if not worst <= atol:
        idx = int(np.argmax(d)) if np.ndim(d) else None
        where = "" if idx is None else f" (worst at index {idx})"
        raise AssertionError(f"dual quaternions differ by {worst:.3e} > {atol:.1e}{where} {msg}".rstrip())


def wrapped_distance(q1, q2):
    """Largest joint difference modulo 2π, ``(...,)``."""
    d = (np.asarray(q1, dtype=float) - np.asarray(q2, dtype=float) + math.pi) % (2 * math.pi) - math.pi
    return np.max(np.abs(d), axis=-1)


def _dh(theta, d, a, alpha):
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    rz = np.array([[ct, -st, 0, 0], [st, ct, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)
    tz = np.eye(4)
    tz[2, 3] = d
    tx = np.eye(4)
    tx[0, 3] = a
    rx = np.array([[1, 0, 0, 0], [0, ca, -sa, 0], [0, sa, ca, 0], [0, 0, 0, 1]], dtype=float)
    return rz @ tz @ tx @ rx


def dh_forward(q, d, a, alpha):
    """The flange's 4×4 matrix: ``Π Rz(θ_i)·Tz(d_i)·Tx(a_i)·Rx(α_i)``."""
    m = np.eye(4)
    for i in range(6):
        m = m @ _dh(float(q[i]), d[i], a[i], alpha[i])
    return m


def matrix_to_dq(m):
    """Unit dual quaternion of a 4×4 matrix via numpy's eigen-solver (Bar-Itzhack), independent of ur3dq.

    The rotation quaternion is the eigenvector of the largest eigenvalue of
    the symmetric 4×4 K matrix; ``d = ½ t ⊗ r``.
    """
    r = m[:3, :3]
    k = np.array([
        [r[0, 0] - r[1, 1] - r[2, 2], r[1, 0] + r[0, 1], r[2, 0] + r[0, 2], r[2, 1] - r[1, 2]],
        [r[1, 0] + r[0, 1], r[1, 1] - r[0, 0] - r[2, 2], r[2, 1] + r[1, 2], r[0, 2] - r[2, 0]],
        [r[2, 0] + r[0, 2], r[2, 1] + r[1, 2], r[2, 2] - r[0, 0] - r[1, 1], r[1, 0] - r[0, 1]],
        [r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1], r[0, 0] + r[1, 1] + r[2, 2]],
    ]) / 3.0
    vals, vecs = np.linalg.eigh(k)
    x, y, z, w = vecs[:, np.argmax(vals)]
    t = m[:3, 3]
    # d = ½ (0, t) ⊗ (w, x, y, z)
    dw = -0.5 * (t[0] * x + t[1] * y + t[2] * z)
    dx = 0.5 * (t[0] * w + t[1] * z - t[2] * y)
    dy = 0.5 * (-t[0] * z + t[1] * w + t[2] * x)
    dz = 0.5 * (t[0] * y - t[1] * x + t[2] * w)
    return np.array([w, x, y, z, dw, dx, dy, dz])


def dh_forward_batch(q, d, a, alpha):
    """``dh_forward`` for many joint vectors ``(N, 6)`` -> ``(N, 4, 4)`` (same formulas, numpy-vectorised)."""
    q = np.asarray(q, dtype=float)
    n = q.shape[0]
    out = np.tile(np.eye(4), (n, 1, 1))
    for i in range(6):
        ct, st = np.cos(q[:, i]), np.sin(q[:, i])
        ca, sa = math.cos(alpha[i]), math.sin(alpha[i])
        m = np.zeros((n, 4, 4))
        m[:, 0, 0], m[:, 0, 1], m[:, 0, 2], m[:, 0, 3] = ct, -st * ca, st * sa, a[i] * ct
        m[:, 1, 0], m[:, 1, 1], m[:, 1, 2], m[:, 1, 3] = st, ct * ca, -ct * sa, a[i] * st
        m[:, 2, 1], m[:, 2, 2], m[:, 2, 3] = sa, ca, d[i]
        m[:, 3, 3] = 1.0
        out = out @ m
    return out
