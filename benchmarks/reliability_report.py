"""Reliability figures of issue 6 at full trial counts, printed as a table.

    .venv/bin/python benchmarks/reliability_report.py            # full counts (~25 min on 2 cores)
    .venv/bin/python benchmarks/reliability_report.py --quick    # the CI counts (~3 min)

Runs the scenarios of ``tests/reliability_scenarios.py`` (the same code the
tests ``tests/test_reliability_*.py`` run with reduced counts): every fault
scenario on every firmware flavour, SIGINT trials in every phase, SIGKILL
trials of ``record --count``, fuzz cases (hypothesis, through
``posefile.parse`` and the in-process CLI), the consecutive-run soak and
rounds of 8 simultaneous clients.  Prints one row per figure and exits 1 if
any promise was broken.  ``--seed`` makes the random moments repeatable.
Times in seconds, memory in MiB.
"""

from __future__ import annotations

import argparse
import os
import random
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))

import reliability_scenarios as R  # noqa: E402


def faults(workdir, log):
    rows, broken = [], []
    for sc in R.SCENARIOS:
        for fw in R.FIRMWARES:
            o = R.run_fault(sc, fw, workdir)
            rows.append(o)
            if not o.ok:
                broken.append(f"{sc.name}/{fw}: {'; '.join(o.problems)}")
            log(f"  fault {sc.name:24s} {fw:5s} exit {o.code} "
                f"{'' if o.latency is None or sc.code == 0 else f'{o.latency:.2f} s '}"
                f"{'ok' if o.ok else 'BROKEN ' + '; '.join(o.problems)}")
    return rows, broken


def sigints(workdir, per_phase, rng, log):
    rows, broken = [], []
    for phase in R.SIGINT_PHASES:
        n = per_phase * (2 if phase == "random" else 1)
        for _ in range(n):
            o = R.sigint_trial(phase, workdir, rng, firmware=rng.choice(R.FIRMWARES))
            rows.append(o)
            if not o.ok:
                broken.append(f"SIGINT {phase} ({o.observed}): {'; '.join(o.problems)}")
        log(f"  SIGINT {phase:14s} {n} trials, "
            f"{sum(1 for o in rows if o.phase == phase and not o.ok)} broken")
    return rows, broken


def sigkills(workdir, n, rng, log):
    rows, broken = [], []
    for k in range(n):
        o = R.sigkill_record_trial(workdir, rng, count=rng.choice((2, 3, 4, 5)), firmware=rng.choice(R.FIRMWARES))
        rows.append(o)
        if not o.ok:
            broken.append(f"SIGKILL at {o.kill_after:.2f} s: {'; '.join(o.problems)}")
    log(f"  SIGKILL {n} trials, {sum(1 for o in rows if not o.ok)} broken")
    return rows, broken


def fuzz(examples, log):
    """Run the fuzz properties of tests/test_reliability_fuzz.py with ``examples`` each; count cases."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    import test_reliability_fuzz as F

    counts = Counter()
    broken = []
    tmp = Path(tempfile.mkdtemp(prefix="ur3dq-fuzz-"))

    @settings(max_examples=examples, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(F.any_file)
    def parse_prop(data):
        counts["posefile.parse"] += 1
        F._check_parse(data)

    @settings(max_examples=max(1, examples // 5), deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(data=F.any_file, command=st.sampled_from(["check", "run"]))
    def cli_prop(data, command):
        counts[f"ur3dq {command}{' --dry-run' if command == 'run' else ''}"] += 1
        F._check_cli(tmp, data, command)

    from ur3dq.mock import MockController

    mock = MockController(host=R.next_address(), joints=R.CONFIGS[0])
    mock.start()

    @settings(max_examples=max(1, examples // 5), deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(port=st.sampled_from([30001, 30002, 30003, 29999]), data=F.port_payloads)
    def port_prop(port, data):
        counts["mock ports"] += 1
        F._blast(mock.host, port, data)
        assert mock.running

    for prop in (parse_prop, cli_prop, port_prop):
        try:
            prop()
        except Exception as exc:  # a falsified property: report it
            broken.append(f"fuzz {prop.__name__}: {type(exc).__name__}: {str(exc)[:300]}")
    try:
        F._still_serving(mock)
        counts["mock ports"] += 0
    except Exception as exc:
        broken.append(f"fuzzed mock no longer serves: {exc!r}")
    finally:
        mock.stop()
    nasty = 0
    for case, data in F.NASTY.items():
        path = tmp / f"{case}.ur3dq"
        path.write_bytes(data)
        for args in (("check", path), ("run", path, "--dry-run")):
            proc = R.CliProcess(*args)
            code = proc.wait(60)
            nasty += 1
            if code not in (0, 2, 3) or "Traceback" in proc.err or "Warning" in proc.err:
                broken.append(f"console script {case} {args[0]}: exit {code}: {proc.err[-200:]}")
    counts["console script (nasty files)"] = nasty
    log(f"  fuzz {dict(counts)}, {len(broken)} broken")
    return counts, broken


def soak(runs, rounds, workdir, log):
    broken = []
    t0 = time.monotonic()
    o = R.soak_runs(runs + 1)
    broken += [f"soak {f}" for f in o.failures]
    after = o.samples[1:]
    for key in ("threads", "tasks", "fds", "sockets"):
        if len({s[key] for s in after}) != 1:
            broken.append(f"soak: {key} changed: {sorted({s[key] for s in after})}")
    growth = o.growth("rss_mib")
    if growth > 16:
        broken.append(f"soak: resident memory grew {growth:.1f} MiB")
    log(f"  soak {o.runs} runs in {time.monotonic() - t0:.0f} s, {len(o.failures)} failed")
    c = R.concurrent_clients(rounds, workdir)
    broken += [f"clients {f}" for f in c["failures"]]
    if any(c["mock_clients_after"]):
        broken.append(f"clients left connected: {c['mock_clients_after']}")
    if set(c["mock_threads"]) != {c["baseline_threads"]}:
        broken.append(f"thread count changed: {c['mock_threads']} (baseline {c['baseline_threads']})")
    log(f"  clients {c['clients']} in {rounds} rounds, {len(c['failures'])} failed")
    return o, c, broken


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="CI counts instead of the full ones")
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--sigint", type=int, default=None, help="SIGINT trials per phase (full: 20; random: twice)")
    ap.add_argument("--sigkill", type=int, default=None, help="SIGKILL trials (full: 100)")
    ap.add_argument("--fuzz", type=int, default=None, help="hypothesis examples per pose-file property (full: 2000)")
    ap.add_argument("--soak", type=int, default=None, help="consecutive runs (full: 200)")
    ap.add_argument("--rounds", type=int, default=None, help="rounds of 8 simultaneous clients (full: 10)")
    ap.add_argument("--skip", action="append", default=[], choices=["faults", "sigint", "sigkill", "fuzz", "soak"])
    args = ap.parse_args(argv)
    full = not args.quick
    seed = args.seed if args.seed is not None else random.SystemRandom().randrange(10**6)
    rng = random.Random(seed)
    n_sigint = args.sigint or (20 if full else 2)
    n_kill = args.sigkill or (100 if full else 8)
    n_fuzz = args.fuzz or (2000 if full else 300)
    n_soak = args.soak or (200 if full else 3)
    n_rounds = args.rounds or (10 if full else 2)
    if full:
        os.environ["UR3DQ_TRIALS"] = "3"       # every fault on every firmware when the test module is imported

    def log(text):
        print(text, file=sys.stderr, flush=True)

    start = time.monotonic()
    work = Path(tempfile.mkdtemp(prefix="ur3dq-reliability-"))
    broken, table = [], []
    log(f"ur3dq reliability report (seed {seed}, {'full' if full else 'quick'} counts)")

    if "faults" not in args.skip:
        rows, b = faults(work, log)
        broken += b
        injected = len(rows)
        survived = sum(1 for o in rows if o.ok)
        lat = [o.latency for o in rows if o.latency is not None and R.BY_NAME[o.scenario].code != 0]
        stopj_needed = [o for o in rows if R.BY_NAME[o.scenario].stopj]
        table += [
            ("faults injected (scenarios × firmware)", f"{injected} ({len(R.SCENARIOS)} × {len(R.FIRMWARES)})"),
            ("faults survived (every promise held)", f"{survived}/{injected}"),
            ("exit after the fault, max / median [s]",
             f"{max(lat):.2f} / {sorted(lat)[len(lat) // 2]:.2f} (limit {R.FAULT_DEADLINE:g})" if lat else "-"),
            ("stopj received where the link allowed it", f"{sum(o.stopj for o in stopj_needed)}/{len(stopj_needed)}"),
            ("motion sent after a fault", str(sum(o.moved_after for o in rows
                                                  if R.BY_NAME[o.scenario].code != 0
                                                  and not R.BY_NAME[o.scenario].may_move))),
            ("run --start-at resumed after recovery",
             f"{sum(1 for o in rows if o.resumed)}/{sum(1 for o in rows if R.BY_NAME[o.scenario].resume)}"),
        ]
    if "sigint" not in args.skip:
        rows, b = sigints(work, n_sigint, rng, log)
        broken += b
        counted = [o for o in rows if o.counted]
        seen = Counter(o.observed for o in counted)
        lat = [o.latency for o in counted if o.latency is not None]
        table += [
            ("Ctrl-C trials (SIGINT)", f"{len(counted)} ({', '.join(f'{k}: {v}' for k, v in sorted(seen.items()))}; "
                                       f"{len(rows) - len(counted)} came after the run ended)"),
            ("Ctrl-C: exit 130, no traceback", f"{sum(1 for o in counted if o.code == 130 and o.ok)}/{len(counted)}"),
            ("Ctrl-C after motion: stopj received", f"{sum(1 for o in counted if o.motion and o.stopj)}/"
                                                    f"{sum(1 for o in counted if o.motion)}"),
            ("Ctrl-C: exit after the signal, max [s]", f"{max(lat):.2f}" if lat else "-"),
        ]
    if "sigkill" not in args.skip:
        rows, b = sigkills(work, n_kill, rng, log)
        broken += b
        table += [
            ("SIGKILL trials of record --count (killed mid-way)", f"{len(rows)} ({sum(o.killed for o in rows)})"),
            ("SIGKILL: poses lost (must be 0)", str(sum(o.lost for o in rows))),
            ("SIGKILL: files that no longer read back / earlier lines changed",
             str(sum(1 for o in rows if any("read back" in p or "changed" in p for p in o.problems)))),
            ("SIGKILL: poses reported written / found in the file",
             f"{sum(o.reported for o in rows)} / {sum(o.in_file for o in rows)}"),
        ]
    if "fuzz" not in args.skip:
        counts, b = fuzz(n_fuzz, log)
        broken += b
        table += [("fuzz cases", f"{sum(counts.values())} (" + ", ".join(f"{k}: {v}" for k, v in counts.items()) + ")"),
                  ("fuzz: tracebacks, hangs, unclean exits", str(len(b)))]
    if "soak" not in args.skip:
        o, c, b = soak(n_soak, n_rounds, work, log)
        broken += b
        first, last = o.samples[1] if len(o.samples) > 1 else o.samples[0], o.samples[-1]
        table += [
            ("soak: consecutive runs of pick_and_place (failed)", f"{o.runs} ({len(o.failures)})"),
            ("soak: threads / fds / sockets after warm-up → end",
             f"{first['threads']}/{first['fds']}/{first['sockets']} → {last['threads']}/{last['fds']}/{last['sockets']}"),
            ("soak: resident memory after warm-up → end [MiB]", f"{first['rss_mib']:.1f} → {last['rss_mib']:.1f}"),
            ("simultaneous clients: 8 × rounds (failed)", f"{c['clients']} in {c['rounds']} rounds "
                                                          f"({len(c['failures'])})"),
            ("simultaneous clients: left connected / mock threads",
             f"{max(c['mock_clients_after'], default=0)} / {sorted(set(c['mock_threads']))}"),
        ]

    width = max(len(k) for k, _ in table) if table else 10
    print(f"ur3dq reliability report: seed {seed}, {'full' if full else 'quick'} counts, "
          f"{time.monotonic() - start:.0f} s\n")
    print(f"| {'figure'.ljust(width)} | value |")
    print(f"|{'-' * (width + 2)}|-------|")
    for k, v in table:
        print(f"| {k.ljust(width)} | {v} |")
    print()
    if broken:
        print(f"BROKEN ({len(broken)}):")
        for b in broken:
            print(f"- {b}")
        return 1
    print("Every promise held.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
