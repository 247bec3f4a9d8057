"""Planner labels per second: in this process, and on Ray with 1 and 2 workers here.

    python benchmarks/bench_ray.py            # about a minute on 2 cores
    python benchmarks/bench_ray.py --quick    # fewer states (a smoke run)

A label is what ``era distill`` asks the beam-search planner for, one state
at a time (:meth:`BeamPlanner.act`), and what ``era distill --ray`` sends out
as tasks (one state a task, :mod:`era_controller.distributed`). The same
states are labelled three ways in one run: the plain path in this process
(the baseline), then a local Ray instance (``--ray local``: 127.0.0.1, 2
CPUs) with at most 1 task in flight, then 2; the labels must be identical.
Printed: labels/s (the best of 2 interleaved runs each), each Ray figure
against the same-run plain figure, and the 2-worker speed-up against the
1-worker one beside the ideal 2x.

Then the per-label cost of the shipped n = 16 distillation's planner (width
32, horizon 16, 64 candidates) and of n = 12 with the same planner, measured
here, and from them an estimate of that distillation's wall time on 64
cores (the model is printed with its inputs; see docs/performance.md).
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
from benchlib import record

from era_controller.distributed import Pool
from era_controller.learning.distill import labelled_rollout
from era_controller.policies.planner import BeamPlanner

#: the shipped n = 16 distillation (src/era_controller/era_controller/pretrained/n16.json)
N16_LABELS, N16_WALL_S, N16_EPISODES, N16_LABEL_STEPS = 3315, 2717.4, 30, 25
#: each figure is the best of this many interleaved runs
REPEATS = 2


def states(planner: BeamPlanner, count: int, seed: int) -> np.ndarray:
    """``count`` training-start states along rollouts (the actions don't matter here)."""
    rng = np.random.default_rng(seed)
    obs, _ = labelled_rollout(planner.model, lambda o: rng.integers(0, planner.model.num_actions, len(o)),
                              lambda o: 0, np.random.default_rng(seed), episodes=count, label_steps=4)
    return obs[:count]


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    q = 4 if args.quick else 1
    cases = [("n=5 planner (all 32 actions)", BeamPlanner(n=5), 64 // q),
             ("n=8 planner (all 256 actions)", BeamPlanner(n=8), 24 // q)]
    big = [("n=12, 64 candidates", BeamPlanner(n=12, candidates=64), max(2, 8 // q)),
           ("n=16, 64 candidates", BeamPlanner(n=16, candidates=64), max(2, 4 // q))]
    print(f"bench_ray: {os.cpu_count()} CPUs here, load average {os.getloadavg()[0]:.2f} before the run "
          f"(other processes take cores from the 2 workers); Ray local instance with 2 CPUs on 127.0.0.1")
    t_start, pool2 = timed(lambda: Pool("local", workers=2, quiet=True).__enter__())
    print(f"Ray start (ray.init, local): {t_start:.1f} s")
    record("ray_start", "Ray start (ray.init, local instance); no same-run baseline", t_start, "s")
    try:
        with Pool("local", workers=1, quiet=True) as pool1:      # the same instance, 1 task at a time
            print(f"{'labels':<32} {'states':>6} {'plain/s':>8} {'ray1/s':>8} {'ray2/s':>8} "
                  f"{'ray1/plain':>10} {'ray2/plain':>10} {'ray2/ray1':>9} (ideal 2.00)")
            for name, planner, count in cases + big:
                obs = states(planner, count, seed=7)
                pool2.map(planner.act, obs[:2])                 # worker processes up, modules imported
                planner.act(obs[0])
                best = [np.inf, np.inf, np.inf]
                for _ in range(REPEATS):            # interleaved, the best of each: the machine is shared
                    for j, run in enumerate((lambda: [planner.act(o) for o in obs],
                                             lambda: pool1.map(planner.act, obs),
                                             lambda: pool2.map(planner.act, obs))):
                        t, labels = timed(run)
                        best[j] = min(best[j], t)
                        if j == 0:
                            want = labels
                        elif labels != want:
                            print(f"{name}: Ray labels differ from the plain path's", file=sys.stderr)
                            return 1
                t0, t1, t2 = best
                r0, r1, r2 = len(obs) / t0, len(obs) / t1, len(obs) / t2
                print(f"{name:<32} {len(obs):>6} {r0:>8.2f} {r1:>8.2f} {r2:>8.2f} {r1 / r0:>10.2f} "
                      f"{r2 / r0:>10.2f} {r2 / r1:>9.2f}")
                key = name.split()[0].strip(",").replace("=", "")
                record(f"{key}_ray1", f"planner labels on Ray, 1 task in flight: {name}", r1, "labels/s",
                       baseline=r0, baseline_what="the plain path in this process", ratio=r1 / r0,
                       ratio_what="the plain path's rate")
                record(f"{key}_ray2", f"planner labels on Ray, 2 workers: {name}", r2, "labels/s",
                       baseline=r0, baseline_what="the plain path in this process", ratio=r2 / r0,
                       ratio_what="the plain path's rate")
                record(f"{key}_ray2_vs_ray1", f"planner labels, 2 Ray workers against 1: {name}", r2, "labels/s",
                       baseline=r1, baseline_what="1 task in flight", ratio=r2 / r1,
                       ratio_what="the 1-worker rate (ideal 2.00)")
                if name.startswith("n=16"):
                    c16, eff = t0 / len(obs), r2 / (2 * r0)
                elif name.startswith("n=12"):
                    c12 = t0 / len(obs)
    finally:
        pool2.close()
    print(f"load average after the run: {os.getloadavg()[0]:.2f}")
    print(f"\nper-label cost here, plain: n=12 {c12:.3f} s, n=16 {c16:.3f} s (x{c16 / c12:.1f} from n=12 to 16); "
          f"2-worker efficiency at n=16: {eff:.2f}")
    record("label_cost_n16", "per-label cost of the n = 16 distillation's planner (width 32, horizon 16, "
           "64 candidates), plain", c16, "s", baseline=c12, baseline_what="n = 12 with the same planner",
           ratio=c16 / c12, ratio_what="the n = 12 cost")
    labels_s = N16_LABELS * c16
    serial = max(0.0, N16_WALL_S - labels_s)
    first = N16_LABEL_STEPS * c16     # iteration 0 follows the planner: <= 30 states a step, one round a step
    rest = (N16_LABELS - N16_EPISODES * N16_LABEL_STEPS) * c16 / (64 * eff)
    print(f"n=16 distillation as shipped: {N16_LABELS} labels, {N16_WALL_S:.0f} s recorded on 2 cores "
          f"(one process);\n  labels at today's cost {labels_s:.0f} s, so training + evaluation (the driver's "
          f"part) ~{serial:.0f} s;\n  on 64 cores: iteration 0 <= {N16_LABEL_STEPS} rounds x {c16:.2f} s = "
          f"{first:.0f} s, the other labels {rest:.0f} s at efficiency {eff:.2f},\n"
          f"  plus the driver's ~{serial:.0f} s: about {serial + first + rest:.0f} s "
          f"(x{N16_WALL_S / (serial + first + rest):.1f}); the labels alone x{labels_s / (first + rest):.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
