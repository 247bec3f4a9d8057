import json

import numpy as np
import pytest

from era_controller import cli
from era_controller.evaluate import evaluate, evaluate_policy
from era_controller.policies import load_policy
from era_sim.env import ERAEnv
from era_sim.model import Outcome, report_test_starts
from era_sim.params import load_params


def test_eval_deterministic():
    a = evaluate(["greedy", "pd"], [3], episodes=30, seed=1)
    b = evaluate(["greedy", "pd"], [3], episodes=30, seed=1)
    assert [r.as_dict() for r in a] == [r.as_dict() for r in b]
    c = evaluate(["greedy"], [3], episodes=30, seed=2)
    assert c[0].mean_return != a[0].mean_return
    r = a[0]
    assert r.policy == "greedy" and r.n == 3 and r.episodes == 30
    assert sum(r.outcomes.values()) == 30
    assert r.success_rate == pytest.approx(r.outcomes.get("GOAL_REACHED", 0) / 30)


@pytest.mark.parametrize("spec", ["greedy", "pd"])
def test_batched_eval_equals_single_env_loop(spec):
    n, E = 3, 12
    p = load_params(n)
    pol = load_policy(spec, n=n)
    res = evaluate_policy(pol, episodes=E, seed=4)
    theta, omega, goal = report_test_starts(E, 4, p)
    env = ERAEnv(n=n)
    returns, steps, succ = [], [], 0
    for j in range(E):
        obs, _ = env.reset(options={"angle": theta[j], "velocity": omega[j], "goal": goal[j], "clutches": 0})
        total, t = 0.0, 0
        while True:
            obs, r, term, trunc, info = env.step(pol.act(obs))
            total += r
            t += 1
            if term or trunc:
                break
        returns.append(total)
        steps.append(t)
        succ += info["outcome"] == Outcome.GOAL_REACHED
    assert res.mean_return == pytest.approx(np.mean(returns), abs=1e-9)
    assert res.mean_steps == pytest.approx(np.mean(steps))
    assert res.success_rate == pytest.approx(succ / E)
    assert res.stderr == pytest.approx(np.std(returns, ddof=1) / np.sqrt(E), abs=1e-9)


def test_cli_json(capsys):
    rc = cli.main(["eval", "--policy", "greedy", "pd", "--n", "2", "3", "--episodes", "10",
                   "--seed", "0", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert [(d["policy"], d["n"]) for d in out] == [("greedy", 2), ("greedy", 3), ("pd", 2), ("pd", 3)]
    for d in out:
        assert set(d) >= {"mean_return", "stderr", "success_rate", "mean_steps", "outcomes", "episodes"}
        assert d["episodes"] == 10
    rc = cli.main(["eval", "--policy", "greedy", "--n", "2", "--episodes", "10", "--seed", "0", "--json"])
    again = json.loads(capsys.readouterr().out)
    assert again[0] == out[0]


def test_cli_table_and_errors(capsys):
    assert cli.main(["eval", "--policy", "greedy", "--n", "3", "--episodes", "5"]) == 0
    out = capsys.readouterr().out
    assert "mean_return" in out and "greedy" in out
    assert cli.main(["eval", "--policy", "bogus", "--n", "3", "--episodes", "5"]) == 2
    assert "known specs" in capsys.readouterr().err


def test_cli_fig3(tmp_path, capsys):
    out = tmp_path / "fig3_n3.png"
    assert cli.main(["fig3", "--n", "3", "--out", str(out)]) == 0
    assert out.exists() and out.stat().st_size > 1000


def test_observations_met_are_the_policy_s_own_episodes_on_the_report_starts():
    from era_controller.evaluate import observations_met
    pol = load_policy("greedy", n=3)
    obs = observations_met(pol, 40)
    assert obs.shape == (40, pol.obs_dim) and np.array_equal(obs, observations_met(pol, 40))
    env = ERAEnv(n=3, starts="report")
    o, _ = env.reset(seed=0)
    assert np.array_equal(obs[0], o)
    o, *_ = env.step(pol.act(o))
    assert np.array_equal(obs[1], o)
    assert len(set(obs[:, -1])) > 1                     # the goal: more than one episode


@pytest.mark.parametrize("episodes", [0, -1, True, 1.0, 10**7 + 1, 10**400], ids=lambda v: f"{v!r:.12}")
def test_no_episodes_is_refused_not_a_nan_row(episodes, capsys):
    # found by a new user: --episodes 0 printed a row of NaN after numpy's empty-mean warnings
    with pytest.raises(ValueError, match=r"episodes must be a whole number within \[1, 10000000\]"):
        evaluate_policy(load_policy("greedy", n=3), episodes=episodes)
    if isinstance(episodes, int) and not isinstance(episodes, bool):
        with pytest.raises(SystemExit) as exc:
            cli.main(["eval", "--policy", "greedy", "--n", "3", "--episodes", str(episodes)])
        assert exc.value.code == 2
        assert "--episodes: must be a whole number within [1, " in capsys.readouterr().err
    r = evaluate_policy(load_policy("greedy", n=3), episodes=1)
    assert r.episodes == 1 and np.isfinite(r.mean_return) and r.stderr == 0.0
