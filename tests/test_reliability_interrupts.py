"""Ctrl-C (issue 6, item 2): SIGINT at random moments of ``ur3dq run`` (a subprocess).

Phases: planning (a 300-pose file being solved and tabled after the
connection), the confirmation prompt (stdin a pseudo-terminal, no --yes),
mid-move, standing between two moves, 2 to 5 SIGINTs a few ms apart
mid-move (people press Ctrl-C repeatedly), and uniformly random moments
after the connection.  Every trial: exit 130, "Interrupted" and no traceback on
stderr, exit within 2 s of the signal, and, whenever motion had started, a
stopj after the last motion program the controller received.  Trial
counts scale with ``UR3DQ_TRIALS``; the seed is printed on failure
(``UR3DQ_SEED`` replays it).
"""

from __future__ import annotations

import os
import random

import pytest
from reliability_scenarios import SIGINT_PHASES, sigint_trial, trials

SEED = int(os.environ.get("UR3DQ_SEED", random.SystemRandom().randrange(10**6)))


@pytest.mark.parametrize("phase", [p for p in SIGINT_PHASES if p != "random"])
def test_sigint_in_phase(tmp_path, phase):
    rng = random.Random(f"{SEED}-{phase}")
    outcomes = [sigint_trial(phase, tmp_path, rng) for _ in range(trials(2))]
    bad = [o for o in outcomes if not o.ok]
    assert not bad, f"seed {SEED}: " + " | ".join(f"{o.observed}: {'; '.join(o.problems)}" for o in bad)
    judged = [o for o in outcomes if o.counted]
    assert judged, "no trial reached its phase"
    assert all(o.code == 130 for o in judged)
    if phase in ("mid-move", "between moves", "repeated"):
        assert all(o.motion >= 1 and o.stopj for o in judged)
    if phase in ("planning", "confirmation"):
        # the signal came before any motion: nothing may have been sent
        assert all(o.motion == 0 for o in judged if o.observed == "no motion yet")
    if phase == "confirmation":
        assert all(o.observed == "no motion yet" and o.motion == 0 for o in judged)


def test_sigint_at_random_moments(tmp_path):
    rng = random.Random(f"{SEED}-random")
    outcomes = [sigint_trial("random", tmp_path, rng) for _ in range(trials(4))]
    bad = [o for o in outcomes if not o.ok]
    assert not bad, f"seed {SEED}: " + " | ".join(f"{o.observed}: {'; '.join(o.problems)}" for o in bad)
    judged = [o for o in outcomes if o.counted]
    assert all(o.code == 130 for o in judged)
    assert all(o.stopj for o in judged if o.motion)


#: A ``python -m`` module that spends about half its time in code exec'd from a string (as dataclasses
#: and namedtuple build their methods) and turns Ctrl-C into exit 130, with ur3dq's SIGINT handler
#: installed or (``plain``) Python's own.
EXEC_TEXT_CHILD = '''
import sys
if sys.argv[1] == "ur3dq":
    from ur3dq.cli import _install_interrupt_once
    _install_interrupt_once()
print("ready", flush=True)
try:
    while True:
        exec("for i in range(3000): pass")
        for i in range(3000):
            pass
except KeyboardInterrupt:
    sys.exit(130)
'''


def _exec_text_trials(tmp_path, mode, count):
    import signal
    import subprocess
    import sys
    import time

    from reliability_scenarios import _default_sigint, cli_env

    (tmp_path / "exec_text_child.py").write_text(EXEC_TEXT_CHILD)
    rng = random.Random(f"{SEED}-exec-text-{mode}")
    codes = []
    for _ in range(count):
        proc = subprocess.Popen([sys.executable, "-m", "exec_text_child", mode], cwd=tmp_path, env=cli_env(),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, preexec_fn=_default_sigint)
        try:
            assert proc.stdout.readline() == b"ready\n"
            time.sleep(rng.uniform(0.0, 0.02))
            proc.send_signal(signal.SIGINT)
            codes.append(proc.wait(10))
        finally:
            proc.kill()
            proc.communicate(timeout=10)
    return codes


def test_ctrl_c_inside_exec_text_exits_130(tmp_path):
    # CPython 3.11 takes a KeyboardInterrupt that leaves exec'd text for an unhandled one even when the
    # program catches it later: `python -m` then ends by SIGINT (exit -2).  A Ctrl-C during a lazy import
    # of rich's tables did that to `ur3dq run` (1 in ~40 planning-phase trials); ur3dq's handler delivers
    # such an interrupt a moment later, outside the exec'd text.
    plain = _exec_text_trials(tmp_path, "plain", 12)
    assert set(plain) <= {130, -2}, plain                   # Python's own handler: 130 or the exit by SIGINT
    codes = _exec_text_trials(tmp_path, "ur3dq", 12)
    assert codes == [130] * 12, f"seed {SEED}: {codes} (with Python's own handler: {plain})"
