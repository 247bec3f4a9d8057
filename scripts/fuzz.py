#!/usr/bin/env python3
"""Wide random searches with every hypothesis test (``make fuzz``).

``make test`` runs the derandomised ``ci`` profile: the same examples every
run, so it cannot go red on its own. This runs the same tests under the
``fuzz`` profile (tests/fuzzing.py): a new random seed each round and
``--factor`` times the examples, round after round until ``--minutes`` have
passed (at least one round), printing each round's seed and hypothesis's
statistics (what it tried). A failure stops it with the falsifying example
and the seed that reproduces it; add the example to its test as an explicit
``@example`` so that ``make test`` tries it from then on.

    make fuzz                         # one round, 20x the examples
    make fuzz FUZZ_MINUTES=60 FUZZ_FACTOR=50
    python scripts/fuzz.py --minutes 5 -- -k yaml   # pytest options after --
"""

from __future__ import annotations

import argparse
import os
import secrets
import subprocess
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=0.0, help="keep starting rounds until then (0: one round)")
    ap.add_argument("--factor", type=int, default=20, help="examples per test, times the ci profile's")
    ap.add_argument("pytest_args", nargs="*", help="more pytest arguments (after --)")
    a = ap.parse_args(argv)
    if not 0.0 <= a.minutes <= 7 * 24 * 60 or not 1 <= a.factor <= 100_000:
        ap.error("--minutes must be within [0, 10080] and --factor within [1, 100000]")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, HYPOTHESIS_PROFILE="fuzz", ERA_FUZZ_FACTOR=str(a.factor))
    deadline = time.monotonic() + 60.0 * a.minutes
    rounds = 0
    while True:
        rounds += 1
        seed = secrets.randbelow(2**63)
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "hypothesis",
               f"--hypothesis-seed={seed}", "--hypothesis-show-statistics", *a.pytest_args]
        print(f"fuzz: round {rounds}, seed {seed}, x{a.factor} examples: {' '.join(cmd[1:])}", flush=True)
        t0 = time.monotonic()
        rc = subprocess.call(cmd, cwd=root, env=env)
        print(f"fuzz: round {rounds} ended with exit code {rc} after {time.monotonic() - t0:.0f} s", flush=True)
        if rc != 0:
            print(f"fuzz: FAILED in round {rounds}; reproduce with HYPOTHESIS_PROFILE=fuzz "
                  f"ERA_FUZZ_FACTOR={a.factor} python -m pytest -m hypothesis --hypothesis-seed={seed}; "
                  "keep the falsifying example above as an @example of its test", flush=True)
            return rc
        if time.monotonic() >= deadline:
            print(f"fuzz: {rounds} round(s), no failure", flush=True)
            return 0


if __name__ == "__main__":
    sys.exit(main())
