"""Cost of large pose files against their size: parse, check, plan, the whole commands, record's append.

Usage::

    python benchmarks/bench_files.py [--sizes 1000,10000,100000] [--runs 3] [--baseline 2000]

Each file is a random walk of reachable UR3 joints with the joints recorded
(every joint steps by at most 0.3 rad, reflected into [−π, π], so a replay
never turns a joint by more than π), written to a temporary folder.  Rows,
each the median of ``--runs`` runs, every run in a fresh process:

* ``parse``: ``posefile.read``; ``parse, line rules``: the same file through
  the reader's line-by-line rules alone (``_parse_bytes(fast=False)``, the
  reader before the fast path), on at most 20,000 lines, extrapolated;
* ``check (library)``: ``check.check_poses`` on the read file;
  ``plan (library)``: ``runner.plan`` offline; both timed after the read;
* ``ur3dq check``, ``ur3dq check --json``, ``ur3dq run --dry-run --sim``
  (which starts a mock controller): whole commands, wall time from start to
  exit, output to /dev/null;
* ``record, per pose``: ``PoseFileAppender.append`` (what ``record`` does for
  each pose: one append, flushed and fsynced) onto a copy of the file, median
  of 30 appends; ``append, first call``: the plain ``posefile.append`` that
  reads and validates the file once; ``record, per pose before``: what each
  pose cost when ``append`` and ``record`` read the whole file (twice the
  line-rules parse; an estimate, not a measurement);
* ``baseline``: the pose-by-pose planner (``runner._solve_one`` in file
  order, the path ``plan`` and ``check`` took before) over the first
  ``--baseline`` poses of the largest file, extrapolated per pose.  The
  ``× baseline`` column is poses/s divided by the baseline's.  Before the
  batch path ``check`` solved every pose twice (alone, then in the plan)
  and ``run --dry-run`` planned twice, so those commands ran at about half
  the baseline's rate (the issue measured ~250 poses/s); their true speed-up
  is about twice the column's.

Peak RSS is each process's own (``os.wait4``); ``per pose`` is its growth
over the same step on a 10-pose file, divided by the number of poses.
Speed is also shown as poses per second.  Not run by pytest.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: The issue's target for check / run --dry-run on a 100,000-pose file.
TARGET_POSES_PER_S = 20_000


def write_walk(path, n, seed=1):
    """A pose file of ``n`` poses with recorded joints: a reflected random walk of UR3 joints."""
    import numpy as np

    from ur3dq import posefile
    from ur3dq.kinematics import fk_batch
    from ur3dq.robots import get_robot

    rng = np.random.default_rng(seed)
    robot = get_robot("UR3")
    x = np.cumsum(rng.uniform(-0.3, 0.3, (n, 6)), axis=0) + [0.0, -1.57, 1.0, -1.57, 0.5, 0.0]
    q = np.pi - np.abs(np.mod(x + np.pi, 4 * np.pi) - 2 * np.pi)     # triangle wave into [-π, π]
    c = fk_batch(q, robot)
    with open(path, "w") as f:
        f.write(posefile.header_lines(robot))
        for k in range(n):
            f.write(posefile.format_pose_line(f"p{k + 1}", c[k], q[k]))
    return path


def ur3dq_command():
    script = Path(sys.executable).with_name("ur3dq")
    return [str(script)] if script.exists() else [sys.executable, "-m", "ur3dq"]


def run_process(cmd, capture=False):
    """Run ``cmd`` (stdout to /dev/null unless ``capture``): (wall s, peak RSS bytes, exit code, stdout, stderr).

    The peak RSS is that process's own, from ``os.wait4`` (``getrusage`` of
    the children would give the largest of all of them).
    """
    import threading

    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE if capture else subprocess.DEVNULL, stderr=subprocess.PIPE,
                            cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    err = []
    drain = threading.Thread(target=lambda: err.append(proc.stderr.read()), daemon=True)
    drain.start()
    out = proc.stdout.read() if capture else b""
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    drain.join()
    proc.returncode = os.waitstatus_to_exitcode(status)
    for stream in (proc.stdout, proc.stderr):
        if stream is not None:
            stream.close()
    return wall, usage.ru_maxrss * 1024, proc.returncode, out.decode(errors="replace"), err[0].decode(errors="replace")


def child(kind, path, extra):
    """Inside a fresh process: do one step, print {"seconds": ..., "poses": ...} (time after the imports)."""
    import numpy as np

    from ur3dq import check, posefile, runner

    if kind == "none":
        seconds, n = 0.0, 0
    elif kind == "parse":
        t0 = time.perf_counter()
        pf = posefile.read(path)
        seconds, n = time.perf_counter() - t0, len(pf.poses)
    elif kind == "parse-rules":
        data = Path(path).read_bytes()
        lines = data.split(b"\n")
        limit = int(extra)
        head = b"\n".join(lines[:limit]) + b"\n"
        t0 = time.perf_counter()
        pf = posefile._parse_bytes(head, path, fast=False)
        seconds = time.perf_counter() - t0
        total = len(posefile.read(path).poses)
        seconds, n = seconds * total / len(pf.poses), total
    elif kind in ("check", "plan"):
        pf = posefile.read(path)
        t0 = time.perf_counter()
        if kind == "check":
            result = check.check_poses(pf)
            assert result.exit_code == 0, result.exit_code
        else:
            result = runner.plan(pf)
        seconds, n = time.perf_counter() - t0, len(pf.poses)
    elif kind == "baseline":
        pf = posefile.read(path)
        poses = pf.poses[: int(extra)]
        robot, tcp = pf.robot, np.zeros(6)
        t0 = time.perf_counter()
        previous = None
        for pose in poses:
            ref = np.asarray(pose.joints, dtype=float) if pose.joints is not None else previous
            previous, _, _ = runner._solve_one(pose, pf.path, robot, tcp, ref, recorded=pose.joints)
        seconds, n = time.perf_counter() - t0, len(poses)
    elif kind in ("append", "append-first"):
        from ur3dq import recorder
        from ur3dq.kinematics import forward_kinematics

        copy = Path(extra)
        shutil.copyfile(path, copy)
        q = [0.1, -1.2, 1.0, -1.3, -1.5, 0.2]
        pose = forward_kinematics(q)
        if kind == "append-first":
            t0 = time.perf_counter()
            posefile.append(copy, pose, joints=q)
            seconds = time.perf_counter() - t0
        else:
            target = recorder.prepare(copy)
            times = []
            for _ in range(30):
                t0 = time.perf_counter()
                target.appender.append(pose, joints=q)
                times.append(time.perf_counter() - t0)
            seconds = statistics.median(times)
        n = 1
    else:
        raise SystemExit(f"unknown step {kind}")
    print(json.dumps({"seconds": seconds, "poses": n}))


def measure_child(kind, path, extra="", runs=3):
    """Median seconds (as the child timed them, after its imports) and median peak RSS of fresh processes."""
    seconds, rss = [], []
    for _ in range(runs):
        wall, peak, code, out, err = run_process([sys.executable, __file__, "--child", kind, str(path), str(extra)],
                                                 capture=True)
        if code != 0:
            raise RuntimeError(f"{kind} {path}: exit {code}: {err[-2000:]}")
        seconds.append(json.loads(out.strip().splitlines()[-1])["seconds"])
        rss.append(peak)
    return statistics.median(seconds), statistics.median(rss)


def measure_command(args, runs=3):
    """Median wall seconds and peak RSS of ``ur3dq ARGS`` (stdout to /dev/null), checking it exits 0."""
    walls, rss = [], []
    for _ in range(runs):
        wall, peak, code, _, err = run_process(ur3dq_command() + [str(a) for a in args])
        if code != 0:
            raise RuntimeError(f"ur3dq {' '.join(map(str, args))}: exit {code}: {err[-2000:]}")
        walls.append(wall)
        rss.append(peak)
    return statistics.median(walls), statistics.median(rss)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="1000,10000,100000", help="comma-separated pose counts")
    parser.add_argument("--runs", type=int, default=3, help="runs per measurement (median)")
    parser.add_argument("--baseline", type=int, default=2000, help="poses of the pose-by-pose baseline")
    parser.add_argument("--child", nargs=3, metavar=("STEP", "FILE", "EXTRA"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        child(*args.child)
        return 0
    sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    folder = Path(tempfile.mkdtemp(prefix="ur3dq-bench-"))
    started = time.perf_counter()
    try:
        return _bench(folder, sizes, args.runs, args.baseline, started)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _bench(folder, sizes, runs, baseline_poses, started):
    def measure(kind, path, extra=""):
        return measure_child(kind, path, extra, runs)

    tiny = write_walk(folder / "tiny.ur3dq", 10)
    files = {n: write_walk(folder / f"walk{n}.ur3dq", n) for n in sizes}
    largest = files[max(sizes)]
    base_seconds, _ = measure("baseline", largest, min(baseline_poses, max(sizes)))
    base_rate = min(baseline_poses, max(sizes)) / base_seconds

    steps = [
        ("parse", lambda p, n: measure("parse", p)),
        ("parse, line rules (old reader)", lambda p, n: measure("parse-rules", p, 20_000 + 6)),
        ("check (library)", lambda p, n: measure("check", p)),
        ("plan (library)", lambda p, n: measure("plan", p)),
        ("ur3dq check FILE", lambda p, n: measure_command(["check", p], runs)),
        ("ur3dq check FILE --json", lambda p, n: measure_command(["check", p, "--json"], runs)),
        ("ur3dq run FILE --dry-run --sim", lambda p, n: measure_command(["run", p, "--dry-run", "--sim"], runs)),
    ]
    tiny_rss = {}
    for label, fn in steps:
        tiny_rss[label] = fn(tiny, 10)[1]
    rows = []
    for n in sizes:
        path = files[n]
        mb = path.stat().st_size / 1e6
        for label, fn in steps:
            seconds, rss = fn(path, n)
            rows.append((label, n, mb, seconds, n / seconds, rss, (rss - tiny_rss[label]) / n, n / seconds / base_rate))
        first, _ = measure("append-first", path, folder / "copy.ur3dq")
        rows.append(("append, first call (reads the file)", n, mb, first, None, None, None, None))
        per, _ = measure("append", path, folder / "copy.ur3dq")
        rows.append(("record, per pose (append + fsync)", n, mb, per, None, None, None, None))
        old = 2 * next(r[3] for r in rows if r[0].startswith("parse, line rules") and r[1] == n)
        rows.append(("record, per pose before (2 reads by the line rules, estimated)", n, mb, old,
                     None, None, None, None))
        sys.stderr.write(f"  {n} poses done ({time.perf_counter() - started:.0f} s)\n")

    print(f"Large pose files: median of {runs} runs, each in a fresh process "
          f"({sys.version.split()[0]}, {os.cpu_count()} cores)\n")
    print("| step | poses | file [MB] | time [s] | poses/s | peak RSS [MB] | RSS/pose [KB] | × baseline |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    print(f"| baseline: pose by pose (`_solve_one`, first {min(baseline_poses, max(sizes))} poses, extrapolated) | "
          f"{max(sizes)} | | {max(sizes) / base_rate:.1f} | {base_rate:,.0f} | | | 1 |")
    for label, n, mb, seconds, rate, rss, per_pose, ratio in rows:
        cells = [label, f"{n}", f"{mb:.1f}", f"{seconds:.4f}" if seconds < 0.1 else f"{seconds:.2f}",
                 "" if rate is None else f"{rate:,.0f}", "" if rss is None else f"{rss / 1e6:.0f}",
                 "" if per_pose is None else f"{per_pose / 1e3:.2f}", "" if ratio is None else f"{ratio:,.0f}"]
        print("| " + " | ".join(cells) + " |")
    big = max(sizes)
    slow = [label for label, n, _, seconds, rate, *_ in rows
            if n == big and label.startswith("ur3dq") and rate < TARGET_POSES_PER_S]
    if big >= 100_000:
        print(f"\nTarget: {TARGET_POSES_PER_S:,} poses/s for the whole commands on {big:,} poses: "
              + ("met." if not slow else "missed by " + ", ".join(slow) + "."))
    print(f"\n(total {time.perf_counter() - started:.0f} s)")
    return 1 if slow and big >= 100_000 else 0


if __name__ == "__main__":
    sys.exit(main())
