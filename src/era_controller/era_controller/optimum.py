"""The best return any policy can get on a start: exhaustive branch and bound.

    era optimum --n 3 5 --episodes 100 --seed 0 [--policy pretrained planner]

For each start the search expands every action sequence with the simulator's
own model (the same equations episodes are scored with), breadth first, and
prunes with a bound that cannot cut the optimum:

* every step that does not end the episode costs ``(goal - theta)^2 >= 0``
  and the goal lock pays ``reward_goal``, so a running sequence with return
  ``R`` so far ends with at most ``R + reward_goal``; it is dropped once that
  is no better than the best finished sequence (the incumbent, seeded with
  the beam planner's return on that start);
* a sequence that leaves the angle or spring range ends at -200 and is
  dropped; one still running at ``max_episode_steps`` ends without the bonus.

A start is *proven* when the frontier empties within ``max_episode_steps``
and never grew past ``frontier_limit`` states; the figure is then the exact
optimum of the model's discrete problem on that start, and a policy's gap to
it is how much any controller could still gain there. The undiscounted
episode return is what is optimised, as in every results table here.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from typing import List, Optional, Sequence

import numpy as np

from era_sim.model import ERAModel, Outcome, report_test_starts
from era_sim.params import ActuatorParams, load_params

__all__ = ["optimal_return", "optimal_returns", "OptimumResult"]


def optimal_return(model: ERAModel, theta0: float, omega0: float, goal: float,
                   incumbent: float = -np.inf, frontier_limit: int = 4_000_000,
                   chunk: int = 200_000, max_steps: Optional[int] = None):
    """``(best_return, proven, expanded)`` for one start (clutches all zero,
    springs at rest for ``theta0``). ``incumbent``: a return known to be
    achievable (a policy's), which only speeds up the search."""
    p = model.params
    T = int(max_steps or p.max_episode_steps)
    best = float(incumbent)
    X = -np.asarray(p.r, dtype=np.float64)[None, :] * float(theta0)
    TH = np.array([float(theta0)])
    OM = np.array([float(omega0)])
    CUM = np.array([0.0])
    # running steps pay -(goal - theta)^2 <= 0; an ending pays at most this
    bonus = max(float(p.reward_goal), float(p.reward_invalid), 0.0)
    expanded = 0
    for _ in range(T):
        if TH.size == 0:
            return best, True, expanded
        if TH.size > frontier_limit:
            return best, False, expanded
        parts = []
        for s in range(0, TH.size, chunk):
            sl = slice(s, s + chunk)
            e = model.expand_all(X[sl], TH[sl], OM[sl], np.full(TH[sl].shape, goal))
            expanded += e["reward"].size
            cum = CUM[sl, None] + e["reward"]
            ended = e["outcome"] != Outcome.RUNNING  # goal, or out of range
            if ended.any():
                best = max(best, float(cum[ended].max()))
            keep = (e["outcome"] == Outcome.RUNNING) & (cum + bonus > best)
            parts.append((e["x"][keep], e["theta"][keep], e["omega"][keep], cum[keep]))
        X = np.concatenate([q[0] for q in parts])
        TH = np.concatenate([q[1] for q in parts])
        OM = np.concatenate([q[2] for q in parts])
        CUM = np.concatenate([q[3] for q in parts])
        m = CUM + bonus > best  # the incumbent may have risen in a later chunk
        X, TH, OM, CUM = X[m], TH[m], OM[m], CUM[m]
    # still running at the step limit: those end without the bonus
    if TH.size:
        best = max(best, float(CUM.max()))
    return best, True, expanded


@dataclass
class OptimumResult:
    n: int
    episodes: int
    seed: int
    optimum_mean: float
    optimum_stderr: float
    proven: int
    wall_s: float
    optimum: List[float] = field(repr=False)
    policies: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return asdict(self)


def optimal_returns(n: int, episodes: int = 100, seed: int = 0, params: Optional[ActuatorParams] = None,
                    policies: Sequence[str] = (), frontier_limit: int = 4_000_000) -> OptimumResult:
    """The optimum on each of the test protocol's starts, and for each policy
    spec in ``policies`` its mean return, its mean gap to the optimum and on
    how many starts it is within 1e-4 of it."""
    from .evaluate import run_episodes
    from .policies import load_policy
    from .policies.planner import BeamPlanner

    if int(episodes) < 1 or int(frontier_limit) < 1:
        raise ValueError(f"optimum: episodes and frontier limit must be >= 1, got {episodes}, {frontier_limit}")
    p = params if params is not None else load_params(n=n)
    if params is not None and policies:
        raise ValueError("policies are compared on the packaged parameters only")
    model = ERAModel(p)
    theta, omega, goal = report_test_starts(episodes, seed, p)
    t0 = time.perf_counter()
    seed_ret, _, _ = run_episodes(BeamPlanner(n=n, params=p), theta, omega, goal, p)
    best = np.empty(episodes)
    proven = 0
    for i in range(episodes):
        best[i], ok, _ = optimal_return(model, theta[i], omega[i], goal[i], incumbent=seed_ret[i],
                                        frontier_limit=frontier_limit)
        proven += int(ok)
    wall = time.perf_counter() - t0
    out = {}
    for spec in policies:
        ret, _, _ = run_episodes(load_policy(spec, n=n), theta, omega, goal, p)
        gap = best - ret
        if np.any(gap < -1e-9):
            raise RuntimeError(f"{spec} beat the optimum on a start: the search is wrong")
        out[spec] = {"mean_return": float(ret.mean()), "mean_gap": float(gap.mean()),
                     "optimal_starts": int(np.sum(gap <= 1e-4))}
    return OptimumResult(n=n, episodes=episodes, seed=seed, optimum_mean=float(best.mean()),
                         optimum_stderr=float(best.std(ddof=1) / np.sqrt(episodes)) if episodes > 1 else 0.0,
                         proven=proven, wall_s=wall, optimum=best.tolist(), policies=out)


def _run(args: argparse.Namespace) -> int:
    results = []
    for n in args.n:
        r = optimal_returns(n, args.episodes, args.seed, policies=args.policy,
                            frontier_limit=args.frontier_limit)
        results.append(r)
        if not args.json:
            print(f"n={n}: optimum {r.optimum_mean:.4f} +- {r.optimum_stderr:.2f} on {r.episodes} starts "
                  f"(seed {r.seed}), proven on {r.proven}/{r.episodes}, {r.wall_s:.1f} s")
            for spec, s in r.policies.items():
                print(f"  {spec:>12}: {s['mean_return']:.4f}, gap to the optimum {s['mean_gap']:.4f}, "
                      f"within 1e-4 of it on {s['optimal_starts']}/{r.episodes} starts")
    if args.json:
        print(json.dumps([r.as_dict() for r in results], indent=2))
    return 0


def add_parser(subparsers) -> argparse.ArgumentParser:
    ap = subparsers.add_parser("optimum", help="the best return any policy can get on the test starts",
                               description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", nargs="+", type=int, default=[3])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--policy", nargs="*", default=[], help="policy specs to compare (pretrained, planner, ...)")
    ap.add_argument("--frontier-limit", type=int, default=4_000_000,
                    help="give up proving a start past this many frontier states")
    ap.add_argument("--json", action="store_true")
    ap.set_defaults(func=_run)
    return ap


def main(argv=None) -> int:
    from .cli import main as cli_main
    return cli_main(["optimum"] + list(sys.argv[1:] if argv is None else argv))
