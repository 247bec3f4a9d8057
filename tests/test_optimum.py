"""The exact optimum (branch and bound) against brute force, and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from era_sim.model import ERAModel, Outcome, report_test_starts
from era_sim.params import load_params
from era_controller.evaluate import run_episodes
from era_controller.optimum import optimal_return, optimal_returns
from era_controller.policies import load_policy


def _brute_force(model, theta0, omega0, goal, steps):
    """Every action sequence of up to ``steps`` steps, no pruning at all."""
    p = model.params
    X = -np.asarray(p.r)[None, :] * theta0
    TH, OM, CUM = np.array([theta0]), np.array([omega0]), np.array([0.0])
    best = -np.inf
    for _ in range(steps):
        e = model.expand_all(X, TH, OM, np.full(TH.shape, goal))
        cum = CUM[:, None] + e["reward"]
        ended = e["outcome"] != Outcome.RUNNING
        if ended.any():
            best = max(best, float(cum[ended].max()))
        run = ~ended
        X, TH, OM, CUM = e["x"][run], e["theta"][run], e["omega"][run], cum[run]
        if TH.size == 0:
            return best
    return max(best, float(CUM.max())) if CUM.size else best


@pytest.mark.parametrize("n,steps", [(2, 7), (3, 5)])
def test_branch_and_bound_equals_brute_force(n, steps):
    p = load_params(n=n)
    model = ERAModel(p)
    theta, omega, goal = report_test_starts(6, 3, p)
    for i in range(6):
        want = _brute_force(model, theta[i], omega[i], goal[i], steps)
        got, proven, expanded = optimal_return(model, theta[i], omega[i], goal[i], max_steps=steps)
        assert proven
        assert got == pytest.approx(want, abs=1e-12), i
        # an incumbent only prunes, never changes the answer
        got2, _, expanded2 = optimal_return(model, theta[i], omega[i], goal[i], incumbent=want - 1e-6,
                                            max_steps=steps)
        assert got2 == pytest.approx(want, abs=1e-12) and expanded2 <= expanded


def test_no_policy_beats_the_optimum_and_the_frontier_limit_is_reported():
    r = optimal_returns(3, episodes=12, seed=0, policies=["greedy", "pd", "planner"])
    assert r.proven == 12 and len(r.optimum) == 12
    for spec in ("greedy", "pd", "planner"):
        s = r.policies[spec]
        assert s["mean_gap"] >= 0 and s["mean_return"] <= r.optimum_mean + 1e-9
    assert r.policies["planner"]["mean_gap"] < r.policies["greedy"]["mean_gap"]
    # the same starts by hand: the optimum is at least what greedy gets on each
    p = load_params(n=3)
    th, om, g = report_test_starts(12, 0, p)
    ret, _, _ = run_episodes(load_policy("greedy", n=3), th, om, g, p)
    assert np.all(np.asarray(r.optimum) >= ret - 1e-9)
    best, proven, _ = optimal_return(ERAModel(p), th[0], om[0], g[0], frontier_limit=0)
    assert not proven and best == -np.inf  # gave up at once: not a figure


def test_cli_json(capsys):
    from era_controller.cli import main

    assert main(["optimum", "--n", "3", "--episodes", "4", "--policy", "greedy", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out[0]["n"] == 3 and out[0]["proven"] == 4
    assert out[0]["policies"]["greedy"]["mean_gap"] >= 0
    assert main(["optimum", "--n", "3", "--episodes", "2", "--policy", "bogus"]) == 2
    assert main(["optimum", "--n", "3", "--episodes", "0"]) == 2
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:     # refused by the CLI's own range check
        main(["optimum", "--n", "3", "--episodes", "2", "--frontier-limit", "0"])
    assert exc.value.code == 2 and "argument --frontier-limit: must be a whole number within [1," in \
        capsys.readouterr().err
