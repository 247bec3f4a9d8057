"""Gradient updates per second of :class:`WolpertingerAgent` (CPU, one torch thread).

    python -m era_controller.learning.bench_updates [--n 5 8 10] [--seconds 5]

For each (n, k, model_target_actions m, model_target_k kt) the replay is
filled with random-action transitions from training starts, then ``update()``
is timed for about ``--seconds`` (after two warm-up updates).  ``m = 0`` is
the exact all-action backup (every one of 2^n actions).
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from era_sim.model import ERAModel, training_start

from .agent import WolpertingerAgent, WolpertingerConfig


def fill_replay(agent: WolpertingerAgent, steps: int = 2000, arms: int = 8, seed: int = 0) -> None:
    p = agent.params
    model = ERAModel(p)
    rng = np.random.default_rng(seed)
    s = training_start(rng, p, size=arms)
    x, th, om, g = s.spring_displacement.copy(), s.angle.copy(), s.velocity.copy(), s.goal.copy()
    clutch = np.zeros(arms, np.int64)
    for _ in range(max(1, steps // arms)):
        obs = model.observation(model.action_bits[clutch], x, th, om, g)
        a = rng.integers(0, agent.num_actions, size=arms)
        r = model.step(x, th, om, g, a)
        nobs = model.observation(model.action_bits[a], r.x, r.theta, r.omega, g)
        term = r.outcome != 0
        agent.replay.add(agent.scale_obs(obs), a, r.reward, agent.scale_obs(nobs),
                         term.astype(np.float32), raw=obs)
        x, th, om, clutch = r.x, r.theta, r.omega, a
        if term.any():
            ns = training_start(rng, p, size=int(term.sum()))
            x, th, om = x.copy(), th.copy(), om.copy()
            x[term], th[term], om[term] = ns.spring_displacement, ns.angle, ns.velocity
            clutch = np.where(term, 0, clutch)


def updates_per_s(n: int, k: int, m: int = 0, kt: int = 0, seconds: float = 5.0, **kw) -> float:
    agent = WolpertingerAgent(WolpertingerConfig(n=n, k=k, model_target_actions=m, model_target_k=kt, **kw))
    fill_replay(agent)
    for _ in range(2):
        agent.update()
    t0 = time.perf_counter()
    count = 0
    while True:
        agent.update()
        count += 1
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return count / dt


GRID = [  # (n, k, m, kt)
    (5, 8, 0, 0), (5, 32, 0, 0), (5, 32, 16, 0), (5, 32, 16, 8),
    (8, 25, 0, 0), (8, 256, 0, 0), (8, 25, 32, 0), (8, 256, 32, 0), (8, 256, 32, 32), (8, 25, 32, 16), (8, 256, 32, 16),
    (10, 102, 0, 0), (10, 1024, 0, 0), (10, 102, 32, 0), (10, 1024, 32, 0), (10, 1024, 32, 32),
    (10, 102, 32, 16), (10, 1024, 32, 16),
]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench_updates")
    ap.add_argument("--n", type=int, nargs="+", default=None)
    ap.add_argument("--only-kt", type=int, default=None, help="only rows with this target k cap")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--max-temp-gb", type=float, default=4.0,
                    help="skip a row whose target scoring tensor (B*m*kt*hidden floats) is larger")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    print(f"{'n':>3} {'k':>5} {'m':>5} {'kt':>5} {'updates/s':>10}")
    for n, k, m, kt in GRID:
        if args.n and n not in args.n:
            continue
        if args.only_kt is not None and kt != args.only_kt:
            continue
        B, H = WolpertingerConfig().batch_size, WolpertingerConfig().critic_hidden[1]
        gb = B * (m or 2 ** n) * (kt or k) * H * 4 / 1e9
        if gb > args.max_temp_gb:
            print(f"{n:>3} {k:>5} {m or 2**n:>5} {kt or k:>5} {'skipped':>10} "
                  f"(target scoring tensor {gb:.1f} GB > --max-temp-gb)", flush=True)
            continue
        ups = updates_per_s(n, k, m, kt, seconds=args.seconds)
        print(f"{n:>3} {k:>5} {m or 2**n:>5} {kt or k:>5} {ups:>10.2f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
