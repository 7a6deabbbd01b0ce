"""Planning a pose file in an arm's calibrated model (``runner.plan(..., calibration=)``) beside the nominal plan.

    .venv/bin/python benchmarks/bench_plan_calibrated.py             # 100 poses, 7 repeats
    .venv/bin/python benchmarks/bench_plan_calibrated.py --poses 1000 --repeat 5

The file is made as ``record`` makes it on arm A: each pose the calibrated FK of A at joints along a smooth
path, with the joints, and the header naming A's checksums.  Rows (each timed interleaved with the others, so
all see the same machine load):

* ``nominal arm`` (the baseline): the file planned with no calibration: every pose re-solved nominally.
* ``same calibration``: planned on A itself: the recorded joints replay bit for bit after a calibrated FK check.
* ``other calibration``: planned on arm B: every pose re-solved in B's model on its nominal branch.
* ``other, straight moves``: the same with ``move=l`` into every pose after the first, so each sampled path is
  re-solved sample by sample too.

Columns: the median time, per pose, and the ratio to the baseline.  Medians, because these machines are noisy.
Not run by pytest.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ur3dq import posefile, runner  # noqa: E402
from ur3dq.calibrated import fk_batch_calibrated, perturbed_calibration  # noqa: E402
from ur3dq.dualquat import DualQuaternion  # noqa: E402

A = perturbed_calibration("UR3", seed=4, position_error=1.5e-3, angle_error=1.5e-3, checksums=[1, 2, 3, 4, 5, 6])
B = perturbed_calibration("UR3", seed=7, position_error=1.5e-3, angle_error=1.5e-3, checksums=[7, 8, 9, 10, 11, 12])
START = np.array([0.3, -1.2, 1.1, -1.4, -1.3, 0.4])


def taught_file(n, move="j"):
    """A file of ``n`` poses recorded on A along a smooth joint path (about 1 mm to 1 cm apart)."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    qs = START + t * np.array([0.8, 0.3, -0.3, 0.2, 0.2, 0.8])
    coeffs = fk_batch_calibrated(qs, A)
    poses = [posefile.Pose(f"p{k}", DualQuaternion.from_coefficients(c), q, 4 + k, move=move if k else "j")
             for k, (c, q) in enumerate(zip(coeffs, qs))]
    return posefile.PoseFile("taught.ur3dq", A.robot, poses=poses, version=2, kinematics=A.checksums)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--poses", type=int, default=100)
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args(argv)
    joint_file, line_file = taught_file(args.poses), taught_file(args.poses, move="l")
    rows = [("nominal arm", joint_file, None), ("same calibration", joint_file, A),
            ("other calibration", joint_file, B), ("other, straight moves", line_file, B)]
    times = {name: [] for name, _, _ in rows}
    for _ in range(args.repeat):
        for name, pf, cal in rows:
            began = time.perf_counter()
            runner.plan(pf, reference=START, calibration=cal, max_joint_move=10.0)
            times[name].append(time.perf_counter() - began)
    base = statistics.median(times["nominal arm"])
    print(f"Planning {args.poses} poses (UR3), median of {args.repeat}")
    print(f"{'row':24s} {'median [ms]':>12s} {'per pose [ms]':>14s} {'÷ nominal':>10s}")
    for name, _, _ in rows:
        m = statistics.median(times[name])
        print(f"{name:24s} {m * 1e3:12.1f} {m * 1e3 / args.poses:14.3f} {m / base:10.1f}")


if __name__ == "__main__":
    main()
