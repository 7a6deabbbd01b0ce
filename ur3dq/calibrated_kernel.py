"""The compiled kernel of the calibrated inverse kinematics (issue 14): its Python side.

:mod:`ur3dq.calibrated` solves a pose on a calibrated model by seeding each
of the 8 branches with the nominal closed form and refining it on the
calibrated chain.  In numpy that costs milliseconds per pose (per-call
overhead) and ~6 µs per branch in large batches.  The top-level C extension
``_ur3dq_calik`` (``src/_ur3dq_calik.c``, built by ``setup.py``; optional:
without a compiler the numpy path is used) does, per pose and branch:

1. the nominal closed-form seed (the regular case of
   :func:`ur3dq.kinematics._ik_core`); a pose within
   ``REGULAR_MARGIN · reach`` of a nominal domain limit (shoulder cylinder,
   stretched or folded elbow) is **handed off**: the numpy path solves the
   whole pose;
2. the **early unreachable verdicts** (below: the calibrated chain's exact
   elbow geometry, and a first-order bound of its deviation from the nominal
   one) for a branch the nominal model cannot reach; where neither decides, the fallback seeds of
   :data:`ur3dq.calibrated._FALLBACKS` in their order (``"scale"``,
   ``"push"``, ``"snap"``: the first that the nominal model can reach is the
   seed, as in numpy).  At or near a singular nominal wrist (a snapped pose
   is singular by construction) the seed is the one the nominal solver
   picks (:func:`ur3dq.kinematics._branch_general`: the member of the
   singular family with θ6 nearest the reference's, else 0, θ234 on the
   feasible arcs; near it, the half-angle solution or, verified by its
   nominal FK, the nearest family member);
3. Newton steps (the analytic spatial Jacobian, LU of the 6×6, at most
   :data:`KERNEL_STEPS`, stopping at :data:`~ur3dq.calibrated.STOP`), on
   :data:`LANES` seeds at once (AVX2 vectors of four doubles: the product
   of exponentials, the Jacobian, the pose error, the half-angle steps and
   the pivoted 6×6 solves of the four advance together; the same
   operations in the same order as one seed alone, so the same bits);
4. where they fail, the **robust damped path** from the same seed (the
   port of :func:`ur3dq.calibrated._refine`: Levenberg–Marquardt with its
   constants and its stall rule; :data:`LANES` starts at once, in lockstep,
   the same bits as one at a time); a branch still failing near the wrist
   singularity (within ``BRANCH_BAND`` of its snapped pose) restarts from
   the best of ``_FAMILY_SAMPLES`` members of the nominal singular family,
   and one whose wrist-flipped partner is solved from the partner flipped
   (``θ4 + π, −θ5, θ6 + π``), as the numpy path does;
5. the polish of a failed branch close to a solution (or of every branch of
   a pose without one): non-monotone Gauss–Newton steps
   (:func:`ur3dq.calibrated._polish`); an exact result on the other elbow
   placed in that elbow's column (:func:`ur3dq.calibrated._place_elbow`);
   a failed branch whose elbow partner is solved, from the partner's
   solution mirrored through the arm's line
   (:func:`ur3dq.calibrated._refine_mirrored`); for a pose still without any
   solution, the last-resort seeds (:data:`ur3dq.calibrated._LAST_RESORT`,
   refined and polished), then valley tracing of the stalled branches
   (:func:`ur3dq.calibrated._traced`: the weak joint held and stepped, the
   other five solved by Levenberg–Marquardt, the signed residual along the
   left null vector of their Jacobian bracketed by Illinois regula falsi)
   and the last-resort seeds again with their failures traced, and the
   placing of an exact result on its own configuration (``_place_exact``),
   as the numpy path does;
6. the acceptance of :func:`ur3dq.calibrated.ik_batch_calibrated`: the
   wrapped joints reproduce the pose to :data:`~ur3dq.calibrated.ACCURACY`
   (FK evaluated again on them, as its final check) and keep the seed's
   configuration (``_branch_kept``, ``_layout_ok``; a robust result off the
   layout counts as found until that final check drops it, as in numpy).

A pose is handed off where the numpy path would decide otherwise
(:data:`HANDOFF_REASONS`): a seed that numpy verifies by its FK, a polish
that meets a singular Jacobian (numpy's pseudo-inverse step differs there).
It is then solved by the numpy path unchanged, so every result keeps that
path's guarantees; a pose the kernel finishes has every branch accepted,
declared unreachable by the verdict, or given up where the numpy path
gives it up.  Near singularities the two paths can end on different exact
solutions of a branch, or one on none: their undamped polish steps follow
different rounding there (measured on the same trace starts: 88 of 90
traces give the same candidates).  A pose without a solution and without a
branch to trace is decided without tracing: the numpy path's tracing and
its second pass of the last-resort seeds find nothing on it either.

The early verdict (the bound)
-----------------------------
Let ``Y = FK_nom(q)`` and ``X = FK_cal(q)`` for any joints ``q``.  Both
chains are products of exponentials of the same form (the nominal table
re-anchored exactly as the calibrated one, :class:`ur3dq.calibrated._Chain`):
``t(q) = Σ_i R_{1..i}(q) o_i`` and ``r(q) = q_1 ⊗ … ⊗ q_6 ⊗ M`` with
``q_k = (cos ½q_k, sin ½q_k ω_k)``.  Since ``|q_k − q_k'| ≤ |ω_k − ω_k'|``
and products of unit quaternions add their distances, the rotation up to
joint ``i`` differs by at most ``e_i = Σ_{k ≤ i} |Δω_k|`` (quaternion
distance) and the flange rotation by ``δq = e_6 + |ΔM|``; a rotation at
quaternion distance ``ε`` moves a vector ``v`` by at most ``2ε|v|``.  Hence,
for **every** ``q``::

    |t_X − t_Y| ≤ δp = Σ_i (|Δo_i| + 2 e_i |o_i|),   |r_X ∓ r_Y| ≤ δq.

(:func:`deviation_bound`; UR3 ``perturbed_calibration(seed=1)``: δp = 4.9 mm,
δq = 2.8e-3, where 100,000 random joint vectors show at most 2.6 mm and
2.4 mrad.)  If ``X`` is reached by the calibrated model on a branch, ``Y``
is reached by the nominal one on it, so the nominal domain quantities of
``X`` are within these bounds of values inside the domain: the wrist point
``p5`` moves by ``δ5 = δp + 2 δq d6``; its distance ``ρ`` from the base
axis by ``δ5`` and ``s_w = √(ρ² − d4²)`` (its distance in the arm plane)
by ``δ5 ρ / s_w``; θ1 ``= atan2(p5y, p5x) + asin(d4 / ρ)`` by ``δθ1 = δ5
(s_w + d4) / (ρ s_w)``; the shoulder axis ``a`` by ``δθ1`` and the flange
axis ``z6`` by ``2 δq``, so ``a × z6`` (length ``|sin θ5|``) moves by at
most ``ε = δθ1 + 2 δq`` and the wrist-2 axis, its direction, turns by at
most ``asin(ε / |sin θ5|)``, and by ``δθ1`` more in the turning arm plane;
hence the elbow distance ``L`` (shoulder to wrist-1 point, ``|(s_w, z) + d5
· (the wrist-2 axis in the arm plane)|``) moves by::

    δL ≤ δ5 ρ / s_w + δ5 + d5 · (asin(ε / |sin θ5|) + δθ1).

A branch whose nominal ``L`` misses ``[|a2| − |a3|, |a2| + |a3|]`` by more
than :data:`VERDICT_FACTOR` × δL (or a pose whose wrist point is inside the
shoulder cylinder by more than δ5: ``ρ`` is 1-Lipschitz in ``p5``, and every
nominal pose has ``ρ ≥ d4``; no factor is needed) has no calibrated solution: it is
declared unreachable at once (residual ``inf``, the nominal model's reason),
without fallback seeds or damped iterations.  The bound is first order in
the deviation; it is used only where ``s_w > 4 δ5`` and ``|sin θ5| > 4 ε``
(elsewhere: no verdict, the fallback seeds), where the neglected higher
orders are at most about a third of it, and the factor 2 covers them.  Typical margins:
~30 mm on a UR3 (most unreachable branches miss the nominal domain by
centimetres to tenths of a metre).

The exact elbow verdict (the calibrated model's own geometry)
------------------------------------------------------------
The bound above compares two models at the same joints, so it carries every
difference between them (joint offsets, link lengths: 5 mm on a UR3).  The
calibrated chain alone gives sharper facts.  Joint ``k`` turns about the line
``A_k`` (``E_k``, a rotation about it), and a flange pose ``T`` is reached by
``q`` when ``E1 ⋯ E6 = G = T M̂⁻¹``.  Take ``P`` on ``A2`` nearest ``A1``
(``c1`` its foot on ``A1``, so ``P − c1`` is perpendicular to both axes),
``Q`` on ``A4`` nearest ``A5`` (``c45`` its foot on ``A5``, ``|Q − c45| =
r45``) and ``Z`` on ``A6`` nearest ``A5``.  A rotation fixes the points of its
axis and keeps distances, and a rotation about ``A2`` keeps the ``ω2``
component of any point relative to ``P``.  Hence, with ``n1 = R(ω1, θ1) ω2``:

* ``E6`` fixes ``Z``: ``(G(Z) − c1)·n1 = (E3 E4 E5 Z − P)·ω2``, which lies in
  ``[g5lo, g5hi]`` (``E5`` moves ``Z`` by ``r56`` at most; ``E4`` and ``E3`` turn
  ``ω2`` by twice the sine of their axes' tilt from it);
* ``E4`` fixes ``Q`` and ``E5`` fixes ``c45``: ``E1E2E3 Q = X(θ6) + u`` with
  ``|u| = r45`` and ``X(θ6) = G(E6(−θ6) c45)``, a circle of radius ≈ d5 about
  the flange axis;
* the elbow: ``|E1E2E3 Q − E1 P| = |E3 Q − P|``, whose range over θ3 is exact
  (a point on a circle about ``A3``), so ``|X(θ6) − c1| ∈ [hlo, hhi]``
  (widened by ``r12 + r45``);
* the arm plane: ``(X(θ6) − c1)·n1 = (E3 Q − P)·ω2 − u·n1 ∈ [glo, ghi]``
  (``u`` is perpendicular to axis 4's direction ``R1R2R3 ω4``, which is within
  ``|ω2 − ω4| + 2 sin(ω2, ω3)`` of ``n1``: ``|u·n1|`` is microns).

:func:`elbow_geometry` gives these constants; on a UR3 the elbow bound is
within 0.04 mm of the reach random joints show.  The kernel uses them for a
pose the nominal model misses on some branch: when no θ1 satisfies the first
(a sinusoid in θ1), the pose has no solution.  Else, for a θ1 root away from
the singularities (the conditions and, with the same factor, the windows of
the bound above: ``θ1`` within ``2 δθ1`` of the root's nominal value and
``θ6`` within ``2 (2 δq + asin(ε / |sin θ5|))`` of each wrist's, so that the
configuration labels of a solution are the root's and the wrist's), θ1 lies
in the window's part of the wrist slab, θ6 where the plane condition holds
for such θ1 (``n1`` turns by at most that interval's half-width), and when
the elbow condition fails on all of those θ6 the root's two branches of that
wrist are unreachable.  Where the shoulder label ``v_x`` may be near 0 (a
solution of one root may then be accepted on the other root's branches), a
wrist's branches are declared only when neither root has a solution of it.
Measured (``perturbed_calibration`` 0–2, 10,000 random poses each of UR3,
UR10, UR5e and UR16e): 32–44 % more branches declared unreachable at once, no
distinct solution lost; the columns it empties held duplicates of another
column's solution (the other shoulder, reached by a wrist flip).  On the
benchmark's 20,000 UR3 poses it decides 20,706 of the 20,720 branches
declared unreachable early (``stats["verdict_exact"]``).
"""

from __future__ import annotations

import math
import os

import numpy as np

try:  # the optional C extension (setup.py builds it where a compiler exists)
    import _ur3dq_calik as _calik
except ImportError:  # pragma: no cover - exercised only on installs without the build
    _calik = None

__all__ = ["ENABLED", "KERNEL_STEPS", "LANES", "THREADS", "VERDICT_FACTOR", "available", "deviation_bound", "enabled"]

#: Newton steps per branch at most (the kernel stops at STOP; from the nominal seeds 3–4 usually suffice).
KERNEL_STEPS = 8

#: Seeds whose Newton steps, and starts whose robust path, run together (4: in vectors of four doubles,
#: where the kernel was built for x86-64 and the CPU has AVX2, ``_ur3dq_calik.LANES_AVAILABLE``;
#: elsewhere, and with 1, one at a time).  The results are the same bits either way (tests compare them);
#: on a UR3 the batch takes ~0.53 of the time of one at a time.
LANES = 4

#: The Jacobian is refreshed every this many steps (1: Newton; more: a chord method).  Measured on UR3,
#: perturbed_calibration(seed=1), 3000 random FK-made poses, 8 steps: Newton 22.5 µs per pose and 650 poses
#: handed off; Jacobian every 2 / 3 steps 21.2 / 26.7 µs, 683 / 713; once per branch (10 steps) 23.0 µs, 1093
#: (the chord's linear convergence needs more steps than the limit on the rows near singularities).
JACOBIAN_EVERY = 1

#: Safety factor of the early unreachable verdict over the first-order bound δL (see the module docstring).
VERDICT_FACTOR = 2.0

#: Set to False to solve with the numpy path alone (the reference; tests compare the two).
ENABLED = True

def _threads_from_environment():
    value = os.environ.get("UR3DQ_THREADS", "").strip()
    try:
        return max(0, int(value)) if value else 0
    except ValueError:
        return 0


#: Threads of a batch (0: one per online CPU, at most 8, and one per 64 poses; the environment variable
#: ``UR3DQ_THREADS`` sets it at import, e.g. 1 beside timing-sensitive work).  The poses are independent,
#: so the results do not depend on it; a single pose always runs on the caller's thread.
THREADS = _threads_from_environment()

_ABI = 10

#: Why the kernel hands a pose to the numpy path (the counts of ``stats["handoff_reasons"]``):
#: ``"special"``, within ``REGULAR_MARGIN · reach`` of a nominal domain limit, or a seed inside it only by
#: the domain tolerance (numpy verifies such seeds by their FK); ``"singular"``, a polish met a singular
#: Jacobian (numpy's pseudo-inverse step differs there from a solve).
HANDOFF_REASONS = ("special", "singular")


_AVAILABLE = _calik is not None and getattr(_calik, "ABI", None) == _ABI


def available():
    """True when the compiled kernel ``_ur3dq_calik`` is importable (and of this version)."""
    return _AVAILABLE


def enabled():
    """True when :mod:`ur3dq.calibrated` uses the kernel: :func:`available` and :data:`ENABLED`."""
    return ENABLED and available()


def deviation_bound(chain, nominal):
    """Bounds ``(δp m, δq)`` of a calibrated chain's deviation from the nominal one over all joints.

    ``chain`` and ``nominal`` are the re-anchored chains (:class:`ur3dq.calibrated._Chain`) of the
    calibrated and the nominal table.  ``|t_cal(q) − t_nom(q)| ≤ δp`` and the flange rotations are
    within quaternion distance ``δq`` (angle ``≤ 4 asin(δq / 2)``) for every ``q``; see the module
    docstring.

    >>> import math
    >>> from ur3dq import calibrated as cm
    >>> from ur3dq.kinematics import fk_batch, pose_error
    >>> cal = cm.perturbed_calibration("UR3", seed=1)
    >>> dp, dq = deviation_bound(cal._chain, cm._nominal_chain(cal.robot))
    >>> q = np.random.default_rng(0).uniform(-np.pi, np.pi, (2000, 6))
    >>> ep, ea = pose_error(cm.fk_batch_calibrated(q, cal), fk_batch(q, "UR3"))
    >>> bool(ep.max() <= dp), bool(ea.max() <= 4 * math.asin(dq / 2)), bool(dp < 0.02)
    (True, True, True)
    """
    dom = np.linalg.norm(chain.omega - nominal.omega, axis=1)
    e = np.cumsum(dom)
    dp = float(np.sum(np.linalg.norm(chain.link - nominal.link, axis=1)
                      + 2.0 * e * np.linalg.norm(nominal.link, axis=1)))
    m_cal, m_nom = np.asarray(chain.m_rot), np.asarray(nominal.m_rot)
    dm = min(np.linalg.norm(m_cal - m_nom), np.linalg.norm(m_cal + m_nom))
    return dp, float(e[-1] + dm)


def _closest_points(o1, w1, o2, w2):
    """The points of two lines (point o, unit direction w) nearest each other: (on line 1, on line 2); NaN
    when the lines are parallel (the kernel then makes no exact elbow verdict)."""
    r = o1 - o2
    b, d, e = float(w1 @ w2), float(w1 @ r), float(w2 @ r)
    den = 1.0 - b * b
    if not den > 1e-12:
        return np.full(3, np.nan), np.full(3, np.nan)
    return o1 + (b * e - d) / den * w1, o2 + (e - b * d) / den * w2


def _foot(p, o, w):
    """The point of the line (o, w) nearest p."""
    return o + ((p - o) @ w) * w


def elbow_geometry(chain):
    """The constants of the exact elbow verdict of a re-anchored chain (see the module docstring), a dict.

    Joint ``k`` (1…6) turns about the line ``A_k`` through ``s_k = link_1 + … + link_(k-1)`` along
    ``omega_k`` (the zero pose, base frame); the flange is at ``s_7`` with rotation ``M``.  With ``P`` the
    point of ``A2`` nearest ``A1`` (``c1`` its foot on ``A1``), ``Q`` the point of ``A4`` nearest ``A5``
    (``c45`` on ``A5``) and ``Z`` the point of ``A6`` nearest ``A5``, every solution of a flange pose
    ``T`` satisfies, for ``G = T M̂⁻¹`` and ``n1 = R(ω1, θ1) ω2``:

    * ``(G(Z) − c1) · n1 ∈ [g5lo, g5hi]`` (θ1 alone),
    * ``(X(θ6) − c1) · n1 ∈ [glo, ghi]`` and ``|X(θ6) − c1| ∈ [hlo, hhi]``, where ``X(θ6) = G(E6(−θ6) c45)``
      runs on a circle about the flange axis: ``xc + rho6 (a cos θ6 − b sin θ6)`` in flange coordinates.

    >>> from ur3dq import calibrated as cm
    >>> g = elbow_geometry(cm.perturbed_calibration("UR3", seed=1)._chain)
    >>> round(g["hhi"] - g["hlo"], 3), round(g["rho6"], 4)      # the elbow's range (m), about d5
    (0.357, 0.0856)
    """
    from ur3dq.dualquat import quat_to_matrix

    om = np.asarray(chain.omega, dtype=float)
    s = np.vstack([np.zeros(3), np.cumsum(chain.link, axis=0)])
    axis = [(s[k], om[k]) for k in range(6)]
    c1, P = _closest_points(*axis[0], *axis[1])
    Q, c45 = _closest_points(*axis[3], *axis[4])
    Z, c56 = _closest_points(*axis[5], *axis[4])
    r12, r45, r56 = (float(np.linalg.norm(u - v)) for u, v in ((P, c1), (Q, c45), (Z, c56)))
    w1, w2, w3, w4, w6 = om[0], om[1], om[2], om[3], om[5]
    s23, s24 = float(np.linalg.norm(np.cross(w2, w3))), float(np.linalg.norm(np.cross(w2, w4)))
    # h(θ3) = |E3 Q − P|: Q on a circle about A3 (centre o3q, radius rho3), P at axial ap, radial rp
    o3q = _foot(Q, *axis[2])
    rho3 = float(np.linalg.norm(Q - o3q))
    v = P - o3q
    ap = float(v @ w3)
    rp = float(np.linalg.norm(v - ap * w3))
    hmin, hmax = math.hypot(rho3 - rp, ap), math.hypot(rho3 + rp, ap)
    # g(θ3) = (E3 Q − P)·ω2 exactly in g0 ± rho3 s23; the u term of X adds |u·n1| ≤ r45 |ω2 − R2R3 ω4|
    # (u = R1⋯R4 (Q − c45) is perpendicular to R1R2R3 ω4, and R2 fixes ω2)
    g0 = float((o3q - P) @ w2)
    u_n1 = r45 * (float(np.linalg.norm(w2 - w4)) + 2.0 * s23)
    # g5 = (E3 E4 E5 Z − P)·ω2: E5 moves Z by r56 about c56; E4, E3 tilt ω2 by 2 s24, 2 s23 at most
    o4 = _foot(c56, *axis[3])
    rho4 = float(np.linalg.norm(c56 - o4))
    o3 = _foot(o4, *axis[2])
    dg5 = r56 + 2.0 * s24 * (rho4 + r56) + 2.0 * s23 * (float(np.linalg.norm(o4 - o3)) + rho4 + r56)
    g50 = float((c56 - P) @ w2)
    m = np.asarray(chain.m_rot, dtype=float)
    Mt = quat_to_matrix(m / np.linalg.norm(m)).T        # flange frame <- base frame, at the zero pose
    o6 = _foot(c45, *axis[5])
    rho6 = float(np.linalg.norm(c45 - o6))
    a = (c45 - o6) / rho6 if rho6 > 0.0 else np.full(3, np.nan)
    return {"c1": c1, "w1": w1, "w2": w2, "w12": float(w1 @ w2), "w1x2": np.cross(w1, w2),
            "g5lo": g50 - dg5, "g5hi": g50 + dg5, "glo": g0 - rho3 * s23 - u_n1, "ghi": g0 + rho3 * s23 + u_n1,
            "hlo": max(0.0, hmin - r12 - r45), "hhi": hmax + r12 + r45,
            "z": Mt @ (Z - s[6]), "xc": Mt @ (o6 - s[6]), "a": Mt @ a, "b": Mt @ np.cross(w6, a), "rho6": rho6}


#: The order of :func:`elbow_geometry`'s values in the kernel's parameters (P_GEO…).
_GEOMETRY_LAYOUT = ("c1", "w1", "w2", "w12", "w1x2", "g5lo", "g5hi", "glo", "ghi", "hlo", "hhi", "z", "xc", "a",
                    "b", "rho6")


def _geometry_values(chain):
    g = elbow_geometry(chain)
    return [float(x) for k in _GEOMETRY_LAYOUT for x in np.atleast_1d(g[k])]


_FALLBACK_KINDS = {"scale": 0.0, "push": 1.0, "snap": 2.0}


def _fallback_table(fallbacks):
    falls = []
    for kind, value in fallbacks:
        if kind not in _FALLBACK_KINDS:
            break  # the kernel stops at the first kind it does not have: the pose goes to numpy
        falls.append((_FALLBACK_KINDS[kind], float(value)))
    return falls


def _last_resort_table(last_resort):
    """The kernel's last-resort table: ``(kind a, value a, kind b, value b)`` per composition "a+b" it knows."""
    table = []
    for kind, values in last_resort:
        kinds = kind.split("+")
        if len(kinds) != 2 or not all(k in _FALLBACK_KINDS for k in kinds):
            break  # the kernel stops at the first composition it does not have (numpy then has more seeds)
        table.append((_FALLBACK_KINDS[kinds[0]], float(values[0]), _FALLBACK_KINDS[kinds[1]], float(values[1])))
    return table


def _build(model, nominal, key):
    from ur3dq import kinematics as nk

    rob = model.robot
    ch = model._chain
    g = nk._geometry(rob)
    d1, a2, a3, d4, d5, d6x2, S2, D2, e0, sk, A2, a3s = g.fast[:12]
    stop, accuracy, band, fallbacks, robust, last_resort = key
    falls = _fallback_table(fallbacks)
    lasts = _last_resort_table(last_resort)
    dp, dq = deviation_bound(ch, nominal)
    head = list(ch.omega.reshape(-1)) + list(ch.link.reshape(-1)) + list(ch.m_rot)
    head += [d1, a2, a3, d4, d5, rob.d6, g.S, g.D, S2, D2, e0, sk, A2, a3s,
             nk.REGULAR_MARGIN * rob.reach, rob.reach, dp, dq, VERDICT_FACTOR, stop, accuracy, band,
             float(KERNEL_STEPS), float(JACOBIAN_EVERY), float(LANES), (2.0 * nk.NEAR_SINGULAR) ** 2,
             *map(float, robust[:10]), float(min(robust[10], robust[0])), *map(float, robust[11:15]),
             float(robust[10]), g.tol, g.merge, g.a2a3_2, nk.WRIST_SINGULAR, nk.NEAR_SINGULAR,
             nk.FALLBACK_TOLERANCE, *_geometry_values(ch),
             *nominal.omega.reshape(-1), *nominal.link.reshape(-1), *nominal.m_rot,
             float(len(falls))]
    if len(head) != _calik.PARAMS_MIN:   # the layout of src/_ur3dq_calik.c's parameter enum: one slot off is silent
        raise RuntimeError(f"the kernel expects {_calik.PARAMS_MIN} parameters before its fallback table, "
                           f"ur3dq.calibrated_kernel built {len(head)}")
    for kind, value in falls:
        head += [kind, value]
    head.append(float(len(lasts)))
    for entry in lasts:
        head += list(entry)
    p = np.array(head, dtype=float)
    return p


def params(model, nominal, constants):
    """The kernel's parameter vector of a calibrated model (float64, cached on the model).

    ``nominal``: the nominal table's re-anchored chain; ``constants``: ``(STOP, ACCURACY,
    BRANCH_BAND, _FALLBACKS, robust, _LAST_RESORT)`` of :mod:`ur3dq.calibrated`, with ``robust`` the
    constants of its damped path and the decisions after it: ``(MAX_ITERATIONS, _MU_FIRST, _MU_UP,
    _MU_DOWN, _STALL_EVERY, _STALL_RATIO, _POLISH_RESIDUAL, _TRACE_RESIDUAL, _SNAP_ITERATIONS,
    _FAMILY_SAMPLES, _POLISH_STEPS, _TRACE_STEPS, _TRACE_INNER, _TRACE_ROOT, _WRIST_NEAR)``.
    :mod:`ur3dq.calibrated` passes both (this module does not import it).
    """
    key = (tuple(constants), KERNEL_STEPS, JACOBIAN_EVERY, LANES, VERDICT_FACTOR)
    cached = model.__dict__.get("_calik_params")
    if cached is not None and cached[0] == key:
        return cached[1]
    p = _build(model, nominal, tuple(constants))
    object.__setattr__(model, "_calik_params", (key, p))
    return p


def ik_batch(c, p, residuals, stats, numpy_path, reference=None):
    """:func:`ur3dq.calibrated.ik_batch_calibrated` of flange poses ``c (N, 8)`` through the kernel.

    ``p``: the model's :func:`params`; ``reference``: None or the reference joints (N, 6) (θ6 of a
    singular wrist seed, as for the nominal solver).
    ``numpy_path(rows)`` solves the poses ``c[rows]`` handed off (returns
    solutions, valid, residual and fills its own stats dict when given one).
    """
    c = np.ascontiguousarray(c, dtype=float)
    N = c.shape[0]
    sols = np.empty((N, 8, 6))
    status = np.empty((N, 8), dtype=np.int8)
    res = np.empty((N, 8))
    ref = None if reference is None else np.ascontiguousarray(np.broadcast_to(reference, (N, 6)), dtype=float)
    handed, counts = _calik.solve(p, c, sols, status, res, ref, int(THREADS))
    rows, fast, verdict, fallback, robust = counts[:5]   # (counts[5]: robust results dropped off their layout)
    valid = status == 0
    slow = 0
    if handed:
        hp = np.nonzero(status[:, 0] == 2)[0]
        sub = {} if stats is not None else None
        s2, v2, r2 = numpy_path(hp, sub)
        sols[hp], valid[hp], res[hp] = s2, v2, r2
        if sub:
            rows += sub.get("rows", 0)
            fast += sub.get("fast", 0)
            slow = sub.get("slow", 0)
    if stats is not None:
        stats.update(rows=int(rows), fast=int(fast), slow=int(slow), kernel=True, verdict=int(verdict),
                     fallback=int(fallback), robust=int(robust), handoff=int(handed),
                     handoff_reasons=dict(zip(HANDOFF_REASONS, counts[6:8])), verdict_exact=int(counts[8]),
                     lanes=int(counts[9]))
    if residuals:
        return sols, valid, res
    return sols, valid


_ROW6 = np.dtype((np.float64, (6,)))  # numpy expands the sub-array: frombuffer gives shape (k, 6)
_frombuffer = np.frombuffer           # (positional arguments: half the call's cost)


def solve_one(c, p, reference=None):
    """One flange pose (array (8,)) on the model of the kernel parameters ``p`` (:func:`params`): ``None``
    (the numpy path decides) or ``(solutions, any_singular, residual)``: the distinct valid branches'
    joints (a writable ndarray (k, 6), branch order; k may be 0), whether any has ``|sin θ5| < 1e-6``, and
    the smallest residual (``inf`` when every branch was declared unreachable)."""
    if type(c) is not np.ndarray or c.dtype != np.float64 or not c.flags.c_contiguous:
        c = np.ascontiguousarray(c, dtype=float)
    if reference is not None:
        reference = np.ascontiguousarray(reference, dtype=float)
    out = _calik.solve_one(p, c, reference)
    if out is None:
        return None
    packed, any_singular, best = out
    return _frombuffer(packed, _ROW6), any_singular, best
