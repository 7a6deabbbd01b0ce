"""Start-up time of the ``ur3dq`` command next to a bare ``python -c pass``.

Usage::

    python benchmarks/bench_startup.py [--runs 20]

Runs each command ``--runs`` times (after one warm-up run), as separate
processes, and prints the median wall-clock time, the ratio to
``python -c pass`` and which heavy modules the command loaded.  Target
(issue 5): ``ur3dq --help`` under 0.25 s on the development machine.
Exit status 1 when the target is missed (so CI or a person notices), 0
otherwise.  Times include the interpreter's own start-up; the ``ur3dq``
rows run the installed console script next to this interpreter when there
is one, else ``python -m ur3dq``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TARGET_HELP_S = 0.25
HEAVY = ("numpy", "urx", "matplotlib", "math3d", "rich")


def ur3dq_command():
    script = Path(sys.executable).with_name("ur3dq")
    if script.exists():
        return [str(script)]
    found = shutil.which("ur3dq")
    return [found] if found else [sys.executable, "-m", "ur3dq"]


def median_time(cmd, runs):
    times = []
    subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=60, cwd=ROOT)  # warm-up
    for _ in range(runs):
        t0 = time.perf_counter()
        subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=60, cwd=ROOT)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times), max(times)


def heavy_modules(args):
    """Heavy top-level modules loaded by ``ur3dq ARGS`` (in a fresh interpreter)."""
    code = ("import sys\nfrom ur3dq.cli import main\n"
            "try:\n    main(sys.argv[1:])\nexcept SystemExit:\n    pass\n"
            f"print(','.join(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r}))) or '-', file=sys.stderr)\n")
    proc = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=60, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    return proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "?"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20)
    args = parser.parse_args(argv)
    ur3dq = ur3dq_command()
    example = str(ROOT / "poses" / "pick_and_place.ur3dq")
    rows = [
        ("python -c pass", [sys.executable, "-c", "pass"], None),
        ("ur3dq --help", ur3dq + ["--help"], ["--help"]),
        ("ur3dq check --help", ur3dq + ["check", "--help"], ["check", "--help"]),
        ("ur3dq check poses/pick_and_place.ur3dq --json", ur3dq + ["check", example, "--json"],
         ["check", example, "--json"]),
    ]
    results = []
    for label, cmd, ur3dq_args in rows:
        med, lo, hi = median_time(cmd, args.runs)
        results.append((label, med, lo, hi, "" if ur3dq_args is None else heavy_modules(ur3dq_args)))
    base = results[0][1]
    print(f"start-up, median of {args.runs} runs ({sys.version.split()[0]}, {os.cpu_count()} cores)\n")
    print("| command | median [s] | min [s] | max [s] | × python -c pass | heavy modules loaded |")
    print("|---|---:|---:|---:|---:|---|")
    for label, med, lo, hi, heavy in results:
        print(f"| `{label}` | {med:.3f} | {lo:.3f} | {hi:.3f} | {med / base:.2f} | {heavy or '-'} |")
    help_median = results[1][1]
    ok = help_median < TARGET_HELP_S
    print(f"\nur3dq --help: {help_median:.3f} s, target < {TARGET_HELP_S} s: {'met' if ok else 'MISSED'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
