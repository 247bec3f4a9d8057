"""Batched evaluation of ERA policies on the report's test protocol.

Protocol: ``report_test_starts(episodes, seed)`` gives fixed ``(theta, omega,
goal)`` starts (training distribution), clutches all zero, ``x = -r theta``.
All episodes step together through :class:`era_sim.model.ERAModel`; finished
ones are masked out.  An episode ends on GOAL_REACHED / ANGLE_OUT_OF_RANGE /
SPRING_OUT_OF_RANGE or after ``max_episode_steps`` (TIMEOUT).  The return is
the undiscounted sum of rewards.  Same seed -> same starts -> same numbers.

=============  ======================================================
field          meaning
=============  ======================================================
mean_return    mean undiscounted episode return
stderr         standard error of the mean (sample std / sqrt(N))
success_rate   fraction of episodes ending GOAL_REACHED
mean_steps     mean control steps per episode
outcomes       count per Outcome name
=============  ======================================================

CLI: ``era eval --policy greedy pd --n 3 5 --episodes 100 --seed 0 [--json]
[--params-file F] [--max-episode-steps N] [--ray ADDRESS [--workers W]]``
(with ``--ray``, one task a (policy, n) pair: :mod:`era_controller.distributed`).
"""
from __future__ import annotations

import argparse
import functools
import json
import sys
from dataclasses import asdict, dataclass, field
from typing import Dict, List, Optional, Sequence

import numpy as np

from era_sim.model import Outcome, report_test_starts
from era_sim.params import ActuatorParams, is_whole, load_params
from era_sim.rollout import BatchedArms, rest_starts

from .argtypes import BOUNDS, checked_int
from .policies import Policy, load_policy

__all__ = ["EvalResult", "run_episodes", "evaluate_policy", "evaluate_pair", "evaluate", "observations_met",
           "add_parser", "main"]


@dataclass
class EvalResult:
    policy: str
    n: int
    episodes: int
    seed: int
    mean_return: float
    stderr: float
    success_rate: float
    mean_steps: float
    outcomes: Dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return asdict(self)


def run_episodes(policy: Policy, theta0, omega0, goal, params: Optional[ActuatorParams] = None,
                 max_episode_steps: Optional[int] = None, clutches0=None):
    """Run one episode per start, batched. Returns ``(returns, steps, outcomes)`` arrays."""
    p = params if params is not None else policy.params
    arms = BatchedArms(p, starts=rest_starts(p, theta0, omega0, goal, clutches0), max_episode_steps=max_episode_steps)
    policy.reset()
    while True:
        idx = arms.active_arms()
        if idx.size == 0:
            break
        arms.step(policy.act_batch(arms.observation(idx)), idx)
    return arms.returns, arms.steps, arms.outcome


def evaluate_policy(policy: Policy, episodes: int = 100, seed: int = 0,
                    params: Optional[ActuatorParams] = None,
                    max_episode_steps: Optional[int] = None) -> EvalResult:
    """Evaluate ``policy`` on the test protocol (``episodes`` starts from ``seed``, at least 1)."""
    most = int(BOUNDS["eval_episodes"][1])
    if not is_whole(episodes, 1, most):
        raise ValueError(f"episodes must be a whole number within [1, {most}], got {episodes!r:.40}")
    p = params if params is not None else policy.params
    theta, omega, goal = report_test_starts(episodes, seed, p)
    ret, steps, out = run_episodes(policy, theta, omega, goal, p, max_episode_steps)
    E = len(ret)
    se = float(np.std(ret, ddof=1) / np.sqrt(E)) if E > 1 else 0.0
    return EvalResult(
        policy=policy.name, n=p.n, episodes=E, seed=int(seed),
        mean_return=float(np.mean(ret)), stderr=se,
        success_rate=float(np.mean(out == Outcome.GOAL_REACHED)),
        mean_steps=float(np.mean(steps)),
        outcomes={o.name: int(np.sum(out == o)) for o in Outcome if np.any(out == o)},
    )


def observations_met(policy: Policy, count: int) -> np.ndarray:
    """(count, obs_dim) the observations ``policy`` meets, one episode after
    another on the report's starts (env seeds 0, 1, ...), one decision at a
    time: the states a decision-time benchmark or test times it on."""
    from era_sim.env import ERAEnv
    env = ERAEnv(params=policy.params, starts="report")
    out, ep = [], 0
    obs, _ = env.reset(seed=0)
    while len(out) < count:
        out.append(obs)
        obs, _, term, trunc, _ = env.step(policy.act(obs))
        if term or trunc:
            ep += 1
            obs, _ = env.reset(seed=ep)
    return np.asarray(out)


def evaluate_pair(pair, episodes: int = 100, seed: int = 0, params_file=None,
                  max_episode_steps: Optional[int] = None, policy_kwargs: Optional[dict] = None) -> EvalResult:
    """One task of :func:`evaluate`: the ``(policy spec, n)`` pair, loaded and evaluated."""
    spec, n = pair
    p = load_params(n, params_file)
    pol = load_policy(spec, n=n, params_file=params_file, **(policy_kwargs or {}))
    return evaluate_policy(pol, episodes, seed, p, max_episode_steps)


def evaluate(policies: Sequence[str], ns: Sequence[int], episodes: int = 100, seed: int = 0,
             params_file=None, max_episode_steps: Optional[int] = None,
             policy_kwargs: Optional[dict] = None, pool=None) -> List[EvalResult]:
    """Evaluate every (policy spec, n) pair; returns results in that order.
    ``pool`` (:class:`era_controller.distributed.Pool`): one task a pair,
    each loading its policy where it runs."""
    pairs = [(spec, n) for spec in policies for n in ns]
    task = functools.partial(evaluate_pair, episodes=episodes, seed=seed, params_file=params_file,
                             max_episode_steps=max_episode_steps, policy_kwargs=policy_kwargs)
    if pool is None:
        return [task(pair) for pair in pairs]
    with pool.progress(0, "eval", "policy") as bar:
        return pool.map(task, pairs, bar=bar)


def format_table(results: Sequence[EvalResult]) -> str:
    w = max([10] + [len(r.policy) for r in results])
    lines = [f"{'policy':<{w}} {'n':>3} {'episodes':>8} {'mean_return':>12} {'stderr':>8} "
             f"{'success':>8} {'mean_steps':>10}  outcomes"]
    for r in results:
        oc = " ".join(f"{k}={v}" for k, v in r.outcomes.items())
        lines.append(f"{r.policy:<{w}} {r.n:>3} {r.episodes:>8} {r.mean_return:>12.3f} "
                     f"{r.stderr:>8.3f} {r.success_rate:>8.3f} {r.mean_steps:>10.2f}  {oc}")
    return "\n".join(lines)


def _run(args: argparse.Namespace) -> int:
    from .distributed import pool_of        # the CLI's; the nodes use this module without it
    with pool_of(args) as pool:
        results = evaluate(args.policy, args.n, args.episodes, args.seed, args.params_file,
                           args.max_episode_steps, pool=pool)
    if args.json:
        print(json.dumps([r.as_dict() for r in results], indent=2))
    else:
        print(format_table(results))
    return 0


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``eval`` subcommand on an argparse subparsers object."""
    from .distributed import add_arguments
    ap = subparsers.add_parser("eval", help="evaluate policies on the report's test protocol",
                               description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", nargs="+", default=["greedy"], help="policy specs (greedy, pd, random, ...)")
    ap.add_argument("--n", nargs="+", type=int, default=[5], help="spring counts (presets)")
    most = int(BOUNDS["eval_episodes"][1])
    ap.add_argument("--episodes", type=checked_int(1, most), default=100,
                    help=f"test starts per (policy, n) pair, within [1, {most:,}]")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-episode-steps", type=int, default=None)
    ap.add_argument("--params-file", default=None, help="YAML of the packaged file's shape")
    ap.add_argument("--json", action="store_true", help="print a JSON list instead of a table")
    add_arguments(ap, unit="(policy, n) pair")
    ap.set_defaults(func=_run)
    return ap


def main(argv=None) -> int:
    from .cli import main as cli_main
    return cli_main(["eval"] + list(sys.argv[1:] if argv is None else argv))
