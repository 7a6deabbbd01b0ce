"""Speed and accuracy of ur3dq's kinematics beside two baselines, measured in the same run.

    .venv/bin/python benchmarks/bench_kinematics.py            # N = 100000
    .venv/bin/python benchmarks/bench_kinematics.py --n 20000 --robot UR5e

Rows:

* ``ur3dq``: ``inverse_kinematics`` on one DualQuaternion (all solutions),
  ``ik_batch`` / ``fk_batch`` on (N, 8) / (N, 6) arrays.
* ``pyquaternion per pose``: a straightforward implementation of the same
  closed form with pyquaternion objects, one pose at a time (the thesis's
  way), written below; its "batch" is a Python loop.
* ``ur-analytic-ik`` (PyPI, C++; only if importable; not a dependency of
  ur3dq): ``inverse_kinematics(4x4)``; its "batch" is a Python loop.
* ``ur3dq calibrated``: the same on a realistic calibrated model
  (``perturbed_calibration(robot, seed)``, d2…d4 of metres):
  ``inverse_kinematics_calibrated`` (all branches, nominal seeds refined to
  1e-12), ``ik_batch_calibrated`` on ``--n-cal`` poses made by the
  calibrated FK, ``fk_batch_calibrated``; its error column is measured
  with the calibrated FK.  Targets (issue 14): single-pose ≤ 40 µs,
  ``ik_batch_calibrated`` ≥ 200,000 poses/s.
  With the compiled kernel (``_ur3dq_calik``, ``ur3dq.calibrated_kernel``)
  importable, these calls use it and hand the poses it does not decide to
  the numpy path; the lines below the table give the per-pose median and
  the slowest of the single-pose IK, the time of the slowest kind of pose
  (2 mm beyond reach: no solution, its valleys traced; beside the numpy
  path's), the raw kernel's throughput and why poses were handed off.
* ``ur3dq calibrated, numpy path``: the same with the kernel off
  (``calibrated_kernel.ENABLED = False``, the numpy fast and robust paths,
  the reference); ``--no-numpy-row`` skips it.
* ``ur3dq calibrated, robust path only``: the same row with the fast path off
  (``FAST_STEPS = 0``: every seeded branch refined by the damped path, the
  code before the fast path; the kernel is off too); ``--no-robust-row`` skips it.

Columns: median time of one single-pose IK (µs), IK and FK throughput
(poses/s, median of repeats), the worst FK(IK) error over the random poses
(max of position error in m and rotation-matrix element error), and how
many poses made by FK at the shoulder singularity and at the wrist
singularity (θ5 = 0) each solver declares unreachable.

Timings are medians of several repeats; the machine may be shared, so
compare the rows of one run, not runs with each other.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from pyquaternion import Quaternion

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ur3dq import calibrated  # noqa: E402
from ur3dq import calibrated_kernel  # noqa: E402
from ur3dq.calibrated import (  # noqa: E402
    fk_batch_calibrated,
    ik_batch_calibrated,
    inverse_kinematics_calibrated,
    perturbed_calibration,
)
from ur3dq.dualquat import DualQuaternion, dq_to_matrix  # noqa: E402
from ur3dq.kinematics import fk_batch, ik_batch, inverse_kinematics  # noqa: E402
from ur3dq.robots import get_robot  # noqa: E402

PI = math.pi


# ---------------------------------------------------------------------------
# baseline: the closed form with pyquaternion objects, one pose at a time
# ---------------------------------------------------------------------------

class PyquaternionUR:
    """The thesis's method, written plainly with pyquaternion (no care for speed or singularities)."""

    def __init__(self, robot):
        r = get_robot(robot)
        self.r = r
        self.omega = [np.array(v, float) for v in ([0, 0, 1], [0, -1, 0], [0, -1, 0], [0, -1, 0], [0, 0, -1], [0, -1, 0])]
        self.link = [np.array(v, float) for v in ([0, 0, r.d1], [r.a2, 0, 0], [r.a3, -r.d4, 0], [0, 0, -r.d5],
                                                  [0, -r.d6, 0], [0, 0, 0])]
        self.M = Quaternion(axis=[1, 0, 0], angle=PI / 2)

    def fk(self, q):
        rot = Quaternion()
        pos = np.zeros(3)
        for th, w, o in zip(q, self.omega, self.link):
            qi = Quaternion(axis=w, angle=th)
            pos = pos + rot.rotate(qi.rotate(o))
            rot = rot * qi
        return rot * self.M, pos

    def ik(self, rot, pos):
        r = self.r
        q = rot * self.M.inverse
        p5 = pos + r.d6 * np.array(q.rotate([0.0, 1.0, 0.0]))
        rho = math.hypot(p5[0], p5[1])
        if rho < r.d4:
            return []
        phi = math.atan2(p5[1], p5[0])
        out = []
        for t1 in (phi + math.asin(r.d4 / rho), phi + PI - math.asin(r.d4 / rho)):
            u = Quaternion(axis=[0, 0, 1], angle=t1).inverse * q
            w_, x_, y_, z_ = u.elements
            B = math.atan2(math.hypot(x_, z_), math.hypot(w_, y_))
            for sgn in (1.0, -1.0):
                sB = sgn * math.sin(B)
                if abs(sB) < 1e-12:
                    continue
                apc = math.atan2(-y_, w_)
                amc = math.atan2(x_ / sB, -z_ / sB)
                t234, t6, t5 = apc + amc, apc - amc, 2 * sgn * B
                v = Quaternion(axis=[0, 0, 1], angle=-t1).rotate(p5 - np.array([0, 0, r.d1]))
                x4 = v[0] - r.d5 * math.sin(t234)
                z4 = v[2] + r.d5 * math.cos(t234)
                c3 = (x4 * x4 + z4 * z4 - r.a2 ** 2 - r.a3 ** 2) / (2 * r.a2 * r.a3)
                if abs(c3) > 1:
                    continue
                for t3 in (math.acos(c3), -math.acos(c3)):
                    t2 = math.atan2(z4, x4) - math.atan2(r.a3 * math.sin(t3), r.a2 + r.a3 * math.cos(t3))
                    out.append([t1, t2, t3, t234 - t2 - t3, t5, t6])
        return out


# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------

def median_time(fn, repeat=5):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def per_call_us(fn, items, repeat=5):
    """Median over repeats of (time of calling fn on every item) / len(items), in µs."""
    return median_time(lambda: [fn(x) for x in items], repeat) / len(items) * 1e6


def loop_us(run, n, repeat=5):
    """Median over repeats of the time of ``run()`` / n, in µs (``run`` calls the solver n times directly)."""
    return median_time(run, repeat) / n * 1e6


def fk_error(robot, sols, mats):
    """Worst position (m) / rotation-matrix element error of joint vectors (k, 6) against 4x4 targets (k, 4, 4)."""
    if len(sols) == 0:
        return 0.0
    got = dq_to_matrix(fk_batch(np.asarray(sols), robot))
    return float(max(np.abs(got[:, :3, 3] - mats[:, :3, 3]).max(), np.abs(got[:, :3, :3] - mats[:, :3, :3]).max()))


def singular_sets(robot, n, rng):
    """Joint vectors at the shoulder singularity (v_x = 0) and at the wrist singularity (θ5 = 0)."""
    r = get_robot(robot)
    q = rng.uniform(-PI, PI, size=(4 * n, 6))
    a = r.a2 * np.cos(q[:, 1]) + r.a3 * np.cos(q[:, 1] + q[:, 2])
    ok = np.abs(a) < r.d5
    sh = q[ok][:n].copy()
    sh[:, 3] = np.arcsin(-a[ok][:n] / r.d5) - sh[:, 1] - sh[:, 2]
    wr = rng.uniform(-PI, PI, size=(n, 6))
    wr[:, 4] = 0.0
    return sh, wr


def near_reach_times(model, with_numpy):
    """Single-pose IK time (ms, median of 3) of a pose 2 mm beyond the reach of a stretched elbow on ``model``
    (no solution; its stalled branches are traced along their valleys: the slowest kind of pose), with the
    kernel and, if ``with_numpy``, with the numpy path alone."""
    q = np.array([[0.3, -0.5, 0.0, -1.0, 1.2, 0.4]])
    pose = DualQuaternion.from_coefficients(fk_batch_calibrated(q, model)[0], check=False)
    centre = np.array([0.0, 0.0, model.robot.d1])
    t = np.asarray(pose.translation)
    pushed = DualQuaternion.from_rotation_translation(pose.rotation, t + 0.002 * (t - centre) / np.linalg.norm(t - centre))

    def timed():
        runs = []
        for _ in range(3):
            t0 = time.perf_counter()
            inverse_kinematics_calibrated(pushed, model)
            runs.append((time.perf_counter() - t0) * 1e3)
        return statistics.median(runs)

    kernel_ms = timed()
    numpy_ms = None
    if with_numpy and calibrated_kernel.enabled():
        calibrated_kernel.ENABLED = False
        try:
            numpy_ms = timed()
        finally:
            calibrated_kernel.ENABLED = True
    return kernel_ms, numpy_ms


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=100_000, help="poses for the batch rows (default 100000)")
    ap.add_argument("--single", type=int, default=2000, help="poses for the single-pose timing (default 2000)")
    ap.add_argument("--robot", default="UR3")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--n-cal", type=int, default=20_000, help="poses for the calibrated batch rows (default 20000)")
    ap.add_argument("--single-cal", type=int, default=300, help="poses for the calibrated single-pose timing (default 300)")
    ap.add_argument("--no-baselines", action="store_true", help="only the ur3dq rows (nominal and calibrated)")
    ap.add_argument("--no-robust-row", action="store_true",
                    help="skip the calibrated row without the fast path (FAST_STEPS = 0, the robust damped path only)")
    ap.add_argument("--no-numpy-row", action="store_true",
                    help="skip the calibrated row without the compiled kernel (the numpy path alone)")
    args = ap.parse_args(argv)
    robot = get_robot(args.robot)
    rng = np.random.default_rng(args.seed)

    q = rng.uniform(-PI, PI, size=(args.n, 6))
    poses = fk_batch(q, robot)
    mats = dq_to_matrix(poses)
    singles = [DualQuaternion.from_coefficients(p, check=False) for p in poses[: args.single]]
    shoulder_q, wrist_q = singular_sets(robot, 2000, rng)
    sing_poses = {"shoulder": fk_batch(shoulder_q, robot), "wrist": fk_batch(wrist_q, robot)}
    rows = []

    # --- ur3dq ------------------------------------------------------------
    # the solver is called directly in the loop (no wrapper per call), as ur-analytic-ik's below
    single_us = loop_us(lambda: [inverse_kinematics(p, robot) for p in singles], len(singles))
    ik_batch(poses[:1000], robot)  # warm up
    t_ik = median_time(lambda: ik_batch(poses, robot))
    t_fk = median_time(lambda: fk_batch(q, robot))
    sols, valid = ik_batch(poses, robot)
    idx = np.nonzero(valid)
    err = fk_error(robot, sols[idx], mats[idx[0]])
    err_single = 0.0
    for i, p in enumerate(singles[:500]):
        s = inverse_kinematics(p, robot)
        err_single = max(err_single, fk_error(robot, s, np.repeat(mats[i:i + 1], len(s), axis=0)))
    unreach = {k: int((~ik_batch(v, robot)[1].any(axis=1)).sum()) for k, v in sing_poses.items()}
    rows.append(("ur3dq", single_us, args.n / t_ik, args.n / t_fk, max(err, err_single), unreach))

    # --- ur3dq on a calibrated model ----------------------------------------
    cal = perturbed_calibration(robot, seed=args.seed)
    qc = q[: args.n_cal]
    cal_poses = fk_batch_calibrated(qc, cal)
    cal_mats = dq_to_matrix(cal_poses)
    cal_singles = [DualQuaternion.from_coefficients(p, check=False) for p in cal_poses[: args.single_cal]]
    cal_single_us = loop_us(lambda: [inverse_kinematics_calibrated(p, cal) for p in cal_singles], len(cal_singles), repeat=3)
    t_cal_ik = median_time(lambda: ik_batch_calibrated(cal_poses, cal), repeat=3)
    t_cal_fk = median_time(lambda: fk_batch_calibrated(q, cal))
    csols, cvalid = ik_batch_calibrated(cal_poses, cal)
    cidx = np.nonzero(cvalid)
    got = dq_to_matrix(fk_batch_calibrated(csols[cidx], cal))
    want = cal_mats[cidx[0]]
    cal_err = float(max(np.abs(got[:, :3, 3] - want[:, :3, 3]).max(), np.abs(got[:, :3, :3] - want[:, :3, :3]).max()))
    cal_unreach = {k: int((~ik_batch_calibrated(fk_batch_calibrated(v, cal), cal)[1].any(axis=1)).sum())
                   for k, v in (("shoulder", shoulder_q), ("wrist", wrist_q))}
    rows.append(("ur3dq calibrated", cal_single_us, len(qc) / t_cal_ik, args.n / t_cal_fk, cal_err, cal_unreach))
    cal_rows = (cal_single_us, len(qc) / t_cal_ik)
    cal_stats = {}
    ik_batch_calibrated(cal_poses, cal, stats=cal_stats)
    # per-pose times of the single-pose IK (their median, beside the mean of the table), the raw kernel
    per_pose = []
    for p in cal_singles:
        t0 = time.perf_counter()
        inverse_kinematics_calibrated(p, cal)
        per_pose.append((time.perf_counter() - t0) * 1e6)
    kernel_info = None
    if calibrated_kernel.enabled():
        import _ur3dq_calik

        kp = calibrated._kernel_params(cal)
        n_c = len(cal_poses)
        ks, kst, kr = np.empty((n_c, 8, 6)), np.empty((n_c, 8), dtype=np.int8), np.empty((n_c, 8))
        t_k = median_time(lambda: _ur3dq_calik.solve(kp, cal_poses, ks, kst, kr), repeat=3)
        decided = [calibrated_kernel.solve_one(p.coefficients, kp) is not None for p in cal_singles]
        kernel_info = (n_c / t_k, int((kst[:, 0] == 2).sum()), n_c,
                       statistics.median([t for t, d in zip(per_pose, decided) if d] or [math.nan]), sum(decided))
    cal_rows = cal_rows + (statistics.median(per_pose), kernel_info)
    if calibrated_kernel.enabled() and not args.no_numpy_row:
        # the numpy path alone (the reference, and the path of the poses the kernel hands off)
        calibrated_kernel.ENABLED = False
        try:
            np_single_us = loop_us(lambda: [inverse_kinematics_calibrated(p, cal) for p in cal_singles], len(cal_singles), repeat=3)
            t_np_ik = median_time(lambda: ik_batch_calibrated(cal_poses, cal), repeat=3)
            nsols, nvalid = ik_batch_calibrated(cal_poses, cal)
            nidx = np.nonzero(nvalid)
            ngot = dq_to_matrix(fk_batch_calibrated(nsols[nidx], cal))
            nwant = cal_mats[nidx[0]]
            np_err = float(max(np.abs(ngot[:, :3, 3] - nwant[:, :3, 3]).max(), np.abs(ngot[:, :3, :3] - nwant[:, :3, :3]).max()))
            np_unreach = {k: int((~ik_batch_calibrated(fk_batch_calibrated(v, cal), cal)[1].any(axis=1)).sum())
                          for k, v in (("shoulder", shoulder_q), ("wrist", wrist_q))}
        finally:
            calibrated_kernel.ENABLED = True
        rows.append(("ur3dq calibrated, numpy path", np_single_us, len(qc) / t_np_ik, args.n / t_cal_fk, np_err, np_unreach))
    if not args.no_robust_row:
        # the same without the fast path (every seeded branch through the robust damped path): "before"
        saved = calibrated.FAST_STEPS
        calibrated.FAST_STEPS = 0
        try:
            rb_single_us = loop_us(lambda: [inverse_kinematics_calibrated(p, cal) for p in cal_singles], len(cal_singles), repeat=3)
            t_rb_ik = median_time(lambda: ik_batch_calibrated(cal_poses, cal), repeat=3)
            rsols, rvalid = ik_batch_calibrated(cal_poses, cal)
            ridx = np.nonzero(rvalid)
            rgot = dq_to_matrix(fk_batch_calibrated(rsols[ridx], cal))
            rwant = cal_mats[ridx[0]]
            rb_err = float(max(np.abs(rgot[:, :3, 3] - rwant[:, :3, 3]).max(), np.abs(rgot[:, :3, :3] - rwant[:, :3, :3]).max()))
            rb_unreach = {k: int((~ik_batch_calibrated(fk_batch_calibrated(v, cal), cal)[1].any(axis=1)).sum())
                          for k, v in (("shoulder", shoulder_q), ("wrist", wrist_q))}
        finally:
            calibrated.FAST_STEPS = saved
        rows.append(("ur3dq calibrated, robust path only", rb_single_us, len(qc) / t_rb_ik, args.n / t_cal_fk, rb_err, rb_unreach))
    cal_rows = cal_rows + (cal_stats, max(per_pose), near_reach_times(cal, not args.no_numpy_row))
    if args.no_baselines:
        _print(args, robot, rows, shoulder_q, wrist_q, None, None, None, t_ik, t_fk, cal_rows, cal)
        return

    # --- pyquaternion per pose ------------------------------------------
    base = PyquaternionUR(robot)
    pairs = [(Quaternion(*p[:4]), DualQuaternion.from_coefficients(p, check=False).translation) for p in poses[: args.single]]
    pq_single = per_call_us(lambda rp: base.ik(*rp), pairs[:500], repeat=3)
    m = min(args.n, 5000)
    sub = [(Quaternion(*p[:4]), DualQuaternion.from_coefficients(p, check=False).translation) for p in poses[:m]]
    t_pq_ik = median_time(lambda: [base.ik(*rp) for rp in sub], repeat=1)
    t_pq_fk = median_time(lambda: [base.fk(x) for x in q[:m]], repeat=1)
    worst = 0.0
    for i, rp in enumerate(sub[:2000]):
        s = base.ik(*rp)
        worst = max(worst, fk_error(robot, s, np.repeat(mats[i:i + 1], len(s), axis=0)))
    pq_unreach = {}
    for k, v in sing_poses.items():
        pq_unreach[k] = sum(1 for p in v if not base.ik(Quaternion(*p[:4]), DualQuaternion.from_coefficients(p, check=False).translation))
    rows.append(("pyquaternion per pose", pq_single, m / t_pq_ik, m / t_pq_fk, worst, pq_unreach))

    # --- ur-analytic-ik ---------------------------------------------------
    try:
        import ur_analytic_ik as uaik
    except ImportError:
        uaik = None
    if uaik is not None and hasattr(uaik, robot.name.lower()):
        mod = getattr(uaik, robot.name.lower())
        cm = [np.ascontiguousarray(x) for x in mats[: args.single]]
        # Same poses, each solver's own input kind made beforehand (a DualQuaternion, a 4x4 array), its
        # own output kind (an (k, 6) array, a list of 6-arrays), all solutions; each called directly in
        # a list comprehension (no per-call wrapper for either).  Interleaved so that both see the
        # same machine load.
        ua_ik = mod.inverse_kinematics
        ours, theirs = [], []
        for _ in range(7):
            ours.append(loop_us(lambda: [inverse_kinematics(p, robot) for p in singles], len(singles), repeat=1))
            theirs.append(loop_us(lambda: [ua_ik(x) for x in cm], len(cm), repeat=1))
        single_us = statistics.median(ours)
        rows[0] = (rows[0][0], single_us) + rows[0][2:]
        ua_single = statistics.median(theirs)
        mm = [np.ascontiguousarray(x) for x in mats[: min(args.n, 20000)]]
        t_ua_ik = median_time(lambda: [mod.inverse_kinematics(x) for x in mm], repeat=3)
        qq = q[: len(mm)].tolist()
        t_ua_fk = median_time(lambda: [mod.forward_kinematics(*x) for x in qq], repeat=3)
        worst = 0.0
        for i, x in enumerate(mm[:5000]):
            s = mod.inverse_kinematics(x)
            worst = max(worst, fk_error(robot, np.array(s).reshape(-1, 6), np.repeat(mats[i:i + 1], len(s), axis=0)))
        ua_unreach = {}
        for k, v in sing_poses.items():
            ms = dq_to_matrix(v)
            ua_unreach[k] = sum(1 for x in ms if len(mod.inverse_kinematics(np.ascontiguousarray(x))) == 0)
        rows.append(("ur-analytic-ik", ua_single, len(mm) / t_ua_ik, len(mm) / t_ua_fk, worst, ua_unreach))
    else:
        ua_single = None
    _print(args, robot, rows, shoulder_q, wrist_q, m, ua_single, single_us, t_ik, t_fk, cal_rows, cal)


def _print(args, robot, rows, shoulder_q, wrist_q, m, ua_single, single_us, t_ik, t_fk, cal_rows, cal):
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{robot.name} kinematics, N = {args.n} random poses (batch rows), medians")
    for h in ("solver", "single-pose IK [µs]", "IK [poses/s]", "FK [poses/s]", "worst FK(IK) error",
              "unreachable: shoulder-singular", "unreachable: θ5 = 0"):
        table.add_column(h, justify="left" if h == "solver" else "right")
    for name, s_us, ik_ps, fk_ps, e, un in rows:
        table.add_row(name, f"{s_us:.2f}", f"{ik_ps:,.0f}", f"{fk_ps:,.0f}", f"{e:.1e}",
                      f"{un['shoulder']} / {len(shoulder_q)}", f"{un['wrist']} / {len(wrist_q)}")
    console = Console(width=160)
    console.print(table)
    if m is not None:
        console.print("pyquaternion / ur-analytic-ik 'batch' rows are Python loops over single poses "
                      f"({m} and {min(args.n, 20000)} poses).")
    console.print(f"calibrated rows: {cal!r}, d2..d4 = {', '.join(f'{v:.3f}' for v in cal.d[1:4])} m; "
                  f"IK batch on {min(args.n, args.n_cal)} poses, single-pose on {args.single_cal}.")
    print()
    print("targets: single-pose IK <= 0.5 x ur-analytic-ik; ik_batch >= 1e6 poses/s; fk_batch >= 2e6 poses/s")
    if ua_single is not None:
        print(f"  single-pose IK: {single_us:.2f} us = {single_us / ua_single:.2f} x ur-analytic-ik ({ua_single:.2f} us)")
    print(f"  ik_batch: {args.n / t_ik:,.0f} poses/s ({args.n / t_ik / 1e6:.2f} x target)")
    print(f"  fk_batch: {args.n / t_fk:,.0f} poses/s ({args.n / t_fk / 2e6:.2f} x target)")
    nominal_single = rows[0][1]
    print("calibrated targets: single-pose IK <= 40 us; ik_batch_calibrated >= 200,000 poses/s")
    print(f"  calibrated single-pose IK: {cal_rows[0]:.1f} us ({cal_rows[0] / 40:.2f} x target, "
          f"{cal_rows[0] / nominal_single:.1f} x nominal)")
    print(f"  calibrated ik_batch: {cal_rows[1]:,.0f} poses/s ({cal_rows[1] / 2e5:.2f} x target, "
          f"{cal_rows[1] / (args.n / t_ik):.3f} x nominal)")
    median_single, kernel_info, st, slowest, (near_k, near_np) = cal_rows[2:7]
    print(f"  calibrated single-pose IK, median over the {args.single_cal} poses: {median_single:.1f} us "
          f"({median_single / 40:.2f} x target); slowest of them {slowest:.0f} us")
    near = f"{near_k:.2f} ms" + ("" if near_np is None else f" (numpy path alone: {near_np:.1f} ms, {near_np / near_k:.0f} x)")
    print(f"  a pose 2 mm beyond reach (no solution, valleys traced): {near}")
    if kernel_info is not None:
        k_ps, k_handed, k_n, k_single, k_decided = kernel_info
        print(f"  compiled kernel: {k_decided} of {args.single_cal} single poses decided by it (median {k_single:.1f} us); "
              f"raw batch kernel {k_ps:,.0f} poses/s, {k_handed:,} of {k_n:,} poses ({k_handed / k_n:.1%}) handed to numpy")
        print(f"  kernel: {st['fast']:,} of {st['rows']:,} seeded branches accepted, {st['verdict']:,} declared unreachable "
              f"early ({st['verdict_exact']:,} by the exact elbow geometry), {st['fallback']:,} fallback seeds, "
              f"{st['lanes']:,} refined four at a time; "
              f"hand-offs by reason {st['handoff_reasons']}; "
              f"{st['slow']:,} branches through the numpy robust path")
    else:
        print(f"  calibrated fast path (FAST_STEPS = {calibrated.FAST_STEPS}): {st['fast']:,} of {st['rows']:,} seeded "
              f"branches finished, {st['slow']:,} ({st['slow'] / max(st['rows'], 1):.1%}) through the robust path "
              "(no compiled kernel)")


if __name__ == "__main__":
    main()
