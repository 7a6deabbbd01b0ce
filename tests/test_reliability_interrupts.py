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
