"""lock:<spec>: the goal lock whenever one step can reach it, never worse."""

from __future__ import annotations

import numpy as np
import pytest

from era_sim.model import ERAModel, Outcome, report_test_starts
from era_sim.params import load_params
from era_controller.evaluate import run_episodes
from era_controller.policies import GoalLockPolicy, load_policy


@pytest.mark.parametrize("spec", ["pd", "greedy", "pretrained"])
def test_never_worse_on_any_start_and_better_where_it_locks_sooner(spec):
    p = load_params(n=3)
    th, om, g = report_test_starts(60, 0, p)
    base, _, out0 = run_episodes(load_policy(spec, n=3), th, om, g, p)
    wrapped = load_policy("lock:" + spec, n=3)
    assert isinstance(wrapped, GoalLockPolicy) and wrapped.name == "lock:" + spec
    ret, _, out = run_episodes(wrapped, th, om, g, p)
    # identical until the first lock it adds, which pays the most any continuation can
    assert np.all(ret >= base - 1e-9)
    assert np.sum(out == Outcome.GOAL_REACHED) >= np.sum(out0 == Outcome.GOAL_REACHED)
    if spec == "pd":
        assert wrapped.locks_taken > 0 and ret.mean() > base.mean() + 1.0
    if spec == "greedy":  # greedy takes every lock itself: nothing to add
        assert wrapped.locks_taken == 0 and np.array_equal(ret, base)


def test_takes_a_lock_exactly_when_one_step_reaches_the_goal():
    p = load_params(n=3)
    model = ERAModel(p)
    inner = load_policy("pd", n=3)
    pol = GoalLockPolicy(load_policy("pd", n=3))
    rng = np.random.default_rng(0)
    seen_lock = seen_other = 0
    for _ in range(300):
        th = rng.uniform(-0.3, 0.3)
        goal = th + rng.choice([0.0, rng.uniform(-0.02, 0.02), rng.uniform(-0.5, 0.5)])
        om = rng.uniform(-0.05, 0.05)
        x = -np.asarray(p.r) * th + rng.uniform(-0.002, 0.002, 3)
        obs = model.observation(np.zeros(3), x[None, :], np.array([th]), np.array([om]), np.array([goal]))[0]
        reward, _ = model.one_state_rewards(x, th, om, goal)
        a = pol.act(obs)
        assert a == int(pol.act_batch(obs[None, :])[0])
        if reward.max() >= p.reward_goal:
            seen_lock += 1
            res = model.step(x[None, :], np.array([th]), np.array([om]), np.array([goal]), np.array([a]))
            assert res.outcome[0] == Outcome.GOAL_REACHED
        else:
            seen_other += 1
            assert a == inner.act(obs)  # no lock to take: the inner policy's own action
    assert seen_lock > 10 and seen_other > 10


@pytest.mark.parametrize("spec", ["lock:", "lock:lock:greedy", "lock:bogus"])
def test_bad_lock_specs_are_refused(spec):
    with pytest.raises(ValueError, match="lock:|unknown policy spec"):
        load_policy(spec, n=3)
