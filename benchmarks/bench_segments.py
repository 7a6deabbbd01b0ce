"""Throughput of checking Cartesian segments (ur3dq.segments.check_segment) beside bare ik_batch, in one run.

    .venv/bin/python benchmarks/bench_segments.py             # 31 repeats
    .venv/bin/python benchmarks/bench_segments.py --repeat 101

Rows (each a segment at 1 mm / 0.5° spacing, v = 0.25 m/s, a = 1.2 m/s²):

* ``UR10 line 1 m``: a 1 m straight line (1001 samples), the issue's example.
* ``UR10 screw``: 0.6 m with a 60° turn (ScLERP helix).
* ``UR3 line 0.3 m``: a UR3-sized line (301 samples).
* ``UR3 line 0.5 mm``: two samples: the fixed cost of a segment (checks,
  sampling set-up, some 250 numpy calls), which short segments cannot
  spread over many samples.

Columns: samples, the median time of the whole ``check_segment`` (sampling,
``ik_batch``, branch following, jump and limit checks, speed check and
``max_speed``), its samples per second, the median time of the baseline
``ik_batch`` alone on the same sample poses (measured interleaved with the
check, so both see the same machine load), and check ÷ baseline.  The
target is ≥ 500,000 samples/s end to end; the ratio shows how much of
that is the IK itself.  Below the table: the fixed cost per segment (the
two-sample row) and the marginal rate beyond it (from the 1 m line).
Medians, because these machines are noisy.  Not run by pytest.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ur3dq import paths, segments  # noqa: E402
from ur3dq.dualquat import dq_from_rotation_translation, dq_translation, quat_multiply  # noqa: E402
from ur3dq.kinematics import fk_batch, ik_batch  # noqa: E402

TARGET = 500_000


def cases():
    """(name, robot, start pose, end pose, start joints, kind)."""
    out = []
    q = np.array([0.0, -1.3, 1.6, -1.9, -1.57, 0.0])
    p = fk_batch(q, "UR10")
    out.append(("UR10 line 1 m", "UR10", p, dq_from_rotation_translation(p[:4], dq_translation(p) + [0, 1.0, 0]), q, "l"))
    turn = np.array([math.cos(math.pi / 6), 0.0, 0.0, math.sin(math.pi / 6)])      # 60° about the base z
    end = dq_from_rotation_translation(quat_multiply(turn, p[:4]), dq_translation(p) + [0.1, 0.6, -0.1])
    out.append(("UR10 screw 0.6 m + 60°", "UR10", p, end, q, "s"))
    q3 = np.array([0.5, -1.2, 1.1, -1.5, -1.6, 0.3])
    p3 = fk_batch(q3, "UR3")
    out.append(("UR3 line 0.3 m", "UR3", p3, dq_from_rotation_translation(p3[:4], dq_translation(p3) + [0, 0.3, 0]), q3, "l"))
    out.append(("UR3 line 0.5 mm", "UR3", p3, dq_from_rotation_translation(p3[:4], dq_translation(p3) + [0, 5e-4, 0]), q3,
                "l"))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=31, help="timed repeats per row (default 31)")
    args = ap.parse_args(argv)

    rows = []
    for name, robot, start, end, q0, kind in cases():
        check = segments.check_segment(start, end, q0, kind, 0.25, 1.2, robot=robot)
        if not check.ok:
            raise SystemExit(f"benchmark case {name!r} is refused: {check.problem}")
        samples = paths.poses(start, end, paths.sample_parameters(start, end, kind), kind)
        ik_batch(samples, robot, reference=q0)   # warm up
        t_check, t_ik = [], []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            segments.check_segment(start, end, q0, kind, 0.25, 1.2, robot=robot)
            t1 = time.perf_counter()
            ik_batch(samples, robot, reference=q0)
            t2 = time.perf_counter()
            t_check.append(t1 - t0)
            t_ik.append(t2 - t1)
        tc, ti = statistics.median(t_check), statistics.median(t_ik)
        rows.append((name, check.s.size, tc, ti))

    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"check_segment throughput, medians of {args.repeat} interleaved runs")
    for h in ("segment", "samples", "check_segment [ms]", "samples/s", "ik_batch alone [ms]", "ik_batch samples/s",
              "check ÷ ik_batch", "× target"):
        table.add_column(h, justify="left" if h == "segment" else "right")
    for name, n, tc, ti in rows:
        table.add_row(name, str(n), f"{tc * 1e3:.3f}", f"{n / tc:,.0f}", f"{ti * 1e3:.3f}", f"{n / ti:,.0f}",
                      f"{tc / ti:.2f}", f"{n / tc / TARGET:.2f}")
    Console(width=160).print(table)
    print()
    (_, n_long, t_long, _), (_, n_short, t_short, _) = rows[0], rows[-1]
    marginal = (n_long - n_short) / (t_long - t_short) if t_long > t_short else math.inf
    print(f"fixed cost per segment: {t_short * 1e3:.3f} ms; beyond it {marginal:,.0f} samples/s "
          f"({rows[0][0]} vs {rows[-1][0]})")
    print(f"target: >= {TARGET:,} path samples/s end to end (a 1 m line at 1 mm in <= 2 ms)")


if __name__ == "__main__":
    main()
