"""Soak (issue 6, item 5): many runs against one mock, many clients at once.

* Consecutive ``ur3dq run`` of ``poses/pick_and_place.ur3dq`` (in this
  process, through the console script's ``main``) against one mock: every
  run succeeds, no client stays connected to the mock, and this process's
  threads, file descriptors and sockets return to the same count after
  every run; resident memory does not grow by more than a few MiB.
* 8 simultaneous clients (4 ``status --json``, 4 ``record --count 1``, two
  of them appending to one shared new file) against one mock, in rounds:
  every client succeeds, the shared file holds both poses, the mock ends
  each round with no client and its thread count unchanged.

Counts scale with ``UR3DQ_TRIALS`` (the report runs 200 runs).
"""

from __future__ import annotations

from reliability_scenarios import concurrent_clients, soak_runs, trials


def test_consecutive_runs_leak_nothing():
    out = soak_runs(trials(3) + 1)          # the first run warms up (imports, caches)
    assert not out.failures, out.failures
    assert out.runs == trials(3) + 1
    after_warmup = out.samples[1:]
    for key in ("threads", "tasks", "fds", "sockets"):
        # never above the count after the warm-up run (a leftover of an earlier test
        # in this process may still end meanwhile; a leak only ever adds)
        values = [s[key] for s in after_warmup]
        assert max(values) <= values[0] and values[-1] <= values[0], f"{key} grew: {[s[key] for s in out.samples]}"
    assert out.growth("rss_mib") < 8, [round(s["rss_mib"], 1) for s in out.samples]


def test_eight_simultaneous_clients(tmp_path):
    result = concurrent_clients(trials(2), tmp_path)
    assert not result["failures"], result["failures"]
    assert result["clients"] == 8 * trials(2)
    assert result["mock_clients_after"] == [0] * trials(2)
    assert max(result["mock_threads"]) <= result["baseline_threads"]
