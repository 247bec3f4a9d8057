"""Hypothesis profiles: the same examples on every run of ``make test``, wide
random searches only when asked (``make fuzz``).

``ci`` (the default): derandomised (each test's examples follow from its own
name, so every run tries the same inputs), no example database (nothing from
an earlier run changes what is tried), no deadline (the machine's speed moves
5x from day to day). ``fuzz`` (``HYPOTHESIS_PROFILE=fuzz``, what ``make fuzz``
sets): a fresh random seed per run and ``ERA_FUZZ_FACTOR`` times the examples
(default 20), statistics printed. A failure that ``fuzz`` finds is added to the
test as an explicit ``@example`` so ``ci`` tries it forever after.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

PROFILE = os.environ.get("HYPOTHESIS_PROFILE", "ci")

# too_slow is the one time-based health check: off, so a slow day cannot fail a run
settings.register_profile("ci", derandomize=True, database=None, deadline=None, print_blob=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("fuzz", derandomize=False, database=None, deadline=None, print_blob=True,
                          suppress_health_check=[HealthCheck.too_slow])
if PROFILE not in ("ci", "fuzz"):
    raise RuntimeError(f"HYPOTHESIS_PROFILE={PROFILE!r}: known profiles are 'ci' and 'fuzz'")
settings.load_profile(PROFILE)

FACTOR = max(1, int(os.environ.get("ERA_FUZZ_FACTOR", "20"))) if PROFILE == "fuzz" else 1


def examples(n: int) -> int:
    """How many examples a test that runs ``n`` under ``ci`` runs now."""
    return n * FACTOR
