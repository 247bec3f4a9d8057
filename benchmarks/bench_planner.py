"""Decision time of the beam-search planner (the reference controller).

    source env.sh && python benchmarks/bench_planner.py --n 3 5 8 10 --reps 20
    python benchmarks/bench_planner.py --n 10 12 --candidates 64 --score-episodes 100

Median and max seconds of one ``act()`` on report-start observations (the
same observations as ``era peers table``'s latency column, fewer of them:
at n = 10 one decision takes about half a second), beside a greedy decision
on the same observations in the same run. Figures, not assertions.
``--candidates M``: the planner expanding M torque-spread actions per state;
``--score-episodes E``: also its test average on the first E report starts
(seed 0) and the wall time of that evaluation.
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from benchlib import record


def decision_times(pol, obs, reps: int) -> list:
    """Seconds of each of ``reps`` ``pol.act`` calls over ``obs`` in turn, after one warm-up call."""
    pol.act(obs[0])
    ts = []
    for i in range(reps):
        t = time.perf_counter()
        pol.act(obs[i % len(obs)])
        ts.append(time.perf_counter() - t)
    return ts


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, nargs="+", default=[3, 5, 8, 10])
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--candidates", type=int, default=0, help="actions expanded per state (0: all 2^n)")
    ap.add_argument("--score-episodes", type=int, default=0, help="also evaluate on this many test starts")
    args = ap.parse_args()

    from era_controller.policies import load_policy
    from era_sim.model import ERAModel, report_test_starts

    for n in args.n:
        pol = load_policy("planner", n=n, candidates=args.candidates)
        p = pol.params
        th, om, g = report_test_starts(100, 0, p)
        obs = ERAModel(p).observation(np.zeros((100, n)), -np.asarray(p.r)[None, :] * th[:, None], th, om, g)
        ts = decision_times(pol, obs, args.reps)
        print(f"planner n={n:2d}: decision p50 {1e3 * np.median(ts):8.1f} ms, max {1e3 * max(ts):8.1f} ms "
              f"({args.reps} decisions, width {pol.width}, horizon {pol.horizon}, "
              f"candidates {pol.candidates or 'all'})", flush=True)
        tg = decision_times(load_policy("greedy", n=n), obs, args.reps)
        print(f"  same states, greedy (the same-run baseline): p50 {1e3 * np.median(tg):.3f} ms; "
              f"the planner x{np.median(ts) / np.median(tg):,.0f} of it", flush=True)
        record(f"planner_n{n}_p50", f"planner decision, n = {n} (width {pol.width}, horizon {pol.horizon}, "
               f"candidates {pol.candidates or 'all'}), p50", 1e3 * np.median(ts), "ms",
               baseline=1e3 * np.median(tg), baseline_what="greedy's p50, same states",
               ratio=np.median(ts) / np.median(tg), ratio_what="greedy's p50")
        record(f"planner_n{n}_max", f"planner decision, n = {n}, max; no same-run baseline", 1e3 * max(ts), "ms")
        if args.score_episodes:
            from era_controller.evaluate import evaluate_policy

            t = time.perf_counter()
            r = evaluate_policy(pol, episodes=args.score_episodes, seed=0)
            print(f"planner n={n:2d}: test average {r.mean_return:.3f} +- {r.stderr:.3f}, success "
                  f"{100 * r.success_rate:.0f}% on {r.episodes} starts ({time.perf_counter() - t:.0f} s)",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
