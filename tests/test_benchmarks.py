"""The kinematics benchmark runs (tiny sizes): a broken benchmark measures nothing.

``benchmarks/bench_kinematics.py`` once stopped at its calibrated rows with a TypeError (the kernel's
parameters had gained arguments) and no test noticed.  The speed targets themselves are read from the
full run, never asserted here.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.timeout(180)
def test_bench_kinematics_runs_and_reports_its_calibrated_rows():
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_kinematics.py"), "--no-baselines",
                        "--no-robust-row", "--no-numpy-row", "--n", "300", "--n-cal", "100", "--single", "20",
                        "--single-cal", "10"], cwd=str(ROOT), capture_output=True, text=True, timeout=170)
    assert r.returncode == 0, r.stderr[-2000:]
    out = r.stdout
    assert re.search(r"calibrated ik_batch: [\d,]+ poses/s", out), out[-2000:]
    assert re.search(r"slowest of them \d+ us", out) and re.search(r"a pose 2 mm beyond reach .*: [\d.]+ ms", out), out[-2000:]
    kernel = re.search(r"raw batch kernel [\d,]+ poses/s, ([\d,]+) of 100 poses", out)
    assert kernel and int(kernel.group(1).replace(",", "")) < 100, out[-2000:]
    early = re.search(r"([\d,]+) declared unreachable early \(([\d,]+) by the exact elbow geometry\)", out)
    assert early and int(early.group(2).replace(",", "")) <= int(early.group(1).replace(",", "")), out[-2000:]
    # the worst FK(IK) error of the calibrated row is within the 1e-12
    row = next(ln for ln in out.splitlines() if ln.startswith("│ ur3dq calibrated "))
    worst = float(re.findall(r"\d\.\de-\d\d", row)[0])
    assert worst <= 1e-12, row
