"""Wolpertinger agent benchmarks (CPU, one torch thread).

Prints decision latency p50/p99 of a single observation (the noise-free numpy
policy a checkpoint runs, and the torch agent's ``act``) at n=5 and n=10 for
k = 1, 10% and 100% of 2^n, beside a greedy decision on the same observations
(the same-run baseline), then training throughput: env steps/s and
gradient updates/s of a short :func:`era_controller.learning.train.train` run.

    python benchmarks/bench_agent.py [--quick]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import numpy as np
import torch
from benchlib import record

HERE = os.path.dirname(os.path.abspath(__file__))
for sub in ("era_sim", "era_controller"):
    p = os.path.join(HERE, "..", "src", sub)
    if p not in sys.path:
        sys.path.insert(0, p)

from era_controller.learning.agent import WolpertingerAgent, WolpertingerConfig  # noqa: E402
from era_controller.learning.train import train  # noqa: E402
from era_controller.policies import load_policy  # noqa: E402
from era_sim.model import report_test_starts  # noqa: E402


def _obs(agent, count=64):
    p = agent.params
    th, om, g = report_test_starts(count, 0, p)
    x = -np.asarray(p.r)[None, :] * th[:, None]
    return np.concatenate([np.zeros((count, p.n)), x, th[:, None], om[:, None], g[:, None]], axis=1)


def latency(n, k, reps):
    cfg = WolpertingerConfig(n=n, k=k)
    agent = WolpertingerAgent(cfg)
    pol = agent.greedy_policy()
    obs = _obs(agent)
    return {label: _p50_p99(fn, obs, reps) for label, fn in (("numpy policy", lambda o: pol.act(o)),
                                                             ("torch agent", lambda o: agent.act(o[None, :])[0][0]))}


def _p50_p99(fn, obs, reps):
    """p50 and p99 microseconds of ``fn`` on one observation, after 20 warm-up calls."""
    for i in range(20):
        fn(obs[i % len(obs)])
    ts = np.empty(reps)
    for i in range(reps):
        o = obs[i % len(obs)]
        t = time.perf_counter()
        fn(o)
        ts[i] = time.perf_counter() - t
    return np.percentile(ts, 50) * 1e6, np.percentile(ts, 99) * 1e6


def greedy_latency(n, reps):
    """The same-run baseline: one greedy decision (the model on all 2^n actions) on the same observations."""
    pol = load_policy("greedy", n=n)
    return _p50_p99(pol.act, _obs(pol), reps)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    reps = 300 if args.quick else 2000
    print("decision latency, one observation, default 256-256 actor and critic (microseconds)")
    print(f"{'n':>3} {'k':>5} {'policy':<13} {'p50_us':>9} {'p99_us':>9}")
    for n in (5, 10):
        A = 1 << n
        g = greedy_latency(n, reps)
        print(f"{n:>3} {A:>5} {'greedy':<13} {g[0]:>9.1f} {g[1]:>9.1f}  (same-run baseline: the model, all actions)")
        for k in sorted({1, max(1, round(0.1 * A)), A}):
            for label, (p50, p99) in latency(n, k, reps).items():
                print(f"{n:>3} {k:>5} {label:<13} {p50:>9.1f} {p99:>9.1f}")
                for q, fig, base in ((50, p50, g[0]), (99, p99, g[1])):
                    record(f"{label.split()[0]}_n{n}_k{k}_p{q}", f"learned policy decision ({label}), n = {n}, "
                           f"k = {k:,}, p{q}", fig, "us", baseline=base, baseline_what=f"greedy's p{q}, same states",
                           ratio=fig / base, ratio_what=f"greedy's p{q}",
                           readme=label == "numpy policy" and n == 10 and k == A and q == 99)
    print()
    episodes = 30 if args.quick else 120
    print(f"training throughput ({episodes} episodes, n=5, k=3, default config except as noted)")
    print(f"{'config':<34} {'env_steps/s':>12} {'updates/s':>10}")
    for label, kw in (("num_envs=1 updates/step=1 (report)", dict(num_envs=1, updates_per_step=1.0)),
                      ("default", dict())):
        cfg = WolpertingerConfig(n=5, k=3, episodes=episodes, warmup_steps=500, eval_every=0, **kw)
        with tempfile.TemporaryDirectory() as d:
            s = train(cfg, d, progress=False)
        print(f"{label:<34} {s['env_steps_per_s']:>12.0f} {s['updates_per_s']:>10.0f}")
        key = "report" if kw else "default"
        record(f"train_{key}_env_steps", f"training, {label}: env steps; no same-run baseline",
               s["env_steps_per_s"], "env steps/s")
        record(f"train_{key}_updates", f"training, {label}: gradient updates; no same-run baseline",
               s["updates_per_s"], "updates/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
