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


def _near_goal_states(p, rng, count):
    """States one step or so from the goal, springs near their limits in a third."""
    n = p.n
    out = []
    for j in range(count):
        th = rng.uniform(0.5 * p.angle_min, 0.5 * p.angle_max)
        g = th + rng.choice([0.0, rng.uniform(-0.05, 0.05), rng.uniform(-0.2, 0.2), rng.uniform(-1, 1)])
        om = rng.choice([rng.uniform(-0.1, 0.1), rng.uniform(-3, 3)])
        x = -np.asarray(p.r) * th + rng.normal(0, 0.004, n)
        if j % 3 == 2:
            x = rng.choice([p.x_min, p.x_max], n) + rng.normal(0, 1e-4, n)
        out.append((x, float(th), float(om), float(g)))
    return out


@pytest.mark.parametrize("n", [3, 5, 8, 12, 16])
def test_lock_action_is_the_lowest_action_whose_step_locks(n):
    """ERAModel.lock_action against stepping every action. Its bounds are
    sound and they bite: lock_reachable never rules out a state that has a
    lock, and does rule out far ones; the per-action bound keeps every
    action that locks and drops most of the others where a search runs."""
    p = load_params(n=n)
    model = ERAModel(p)
    rng = np.random.default_rng(7 + n)
    locks = ruled_out = 0
    kept = []
    A = model.num_actions
    for x, th, om, g in _near_goal_states(p, rng, {16: 40, 12: 40}.get(n, 150)):
        res = model.step(np.repeat(x[None, :], A, axis=0), np.full(A, th), np.full(A, om), np.full(A, g),
                         np.arange(A))
        every_lock = np.flatnonzero(res.outcome == Outcome.GOAL_REACHED)
        truth = int(every_lock[0]) if every_lock.size else -1
        assert model.lock_action(x, th, om, g) == truth
        if not model.lock_reachable(x, th, om, g):
            ruled_out += 1
            assert truth == -1
        else:
            cand = model.lock_candidates(x, th, om, g)
            assert set(every_lock.tolist()) <= set(cand.tolist())
            kept.append(cand.size / A)
        locks += truth >= 0
    assert locks >= 3 and ruled_out >= 3
    assert kept and np.median(kept) < 0.5


@pytest.mark.parametrize("n", [3, 8])
def test_end_state_bounds_hold_for_every_action(n):
    """The lock's per-action bound (ERAModel.end_state_bounds): omega and theta
    after the step, from every action, lie within the stated error of the
    centre; the errors are not vacuous (most under the windows)."""
    p = load_params(n=n)
    model = ERAModel(p)
    rng = np.random.default_rng(20 + n)
    A = model.num_actions
    for x, th, om, g in _near_goal_states(p, rng, 60):
        res = model.step(np.repeat(x[None, :], A, axis=0), np.full(A, th), np.full(A, om), np.full(A, g),
                         np.arange(A))
        om_c, om_e, th_c, th_e = model.end_state_bounds(x, th, om)
        assert np.all(np.abs(res.omega - om_c) <= om_e * (1 + 1e-9) + 1e-12)
        assert np.all(np.abs(res.theta - th_c) <= th_e * (1 + 1e-9) + 1e-12)
        assert np.median(om_e) < p.lock_velocity and np.median(th_e) < p.goal_window


def test_one_state_integration_is_the_same_in_any_chunk_size():
    """_one_state_integrate works INTEGRATE_CHUNK actions at a time; the bits
    must not depend on the chunk (a chunk of 7 splits every doubling block)."""
    p = load_params(n=10)
    a, b = ERAModel(p), ERAModel(p)
    b.INTEGRATE_CHUNK = 7
    rng = np.random.default_rng(3)
    for x, th, om, _ in _near_goal_states(p, rng, 20):
        for u, v in zip(a._one_state_integrate(x, th, om), b._one_state_integrate(x, th, om)):
            assert np.array_equal(u, v)
        r = a.all_actions_core(x[None, :], np.array([th]), np.array([om]), np.array([0.0]))
        th_b, om_b, S_b = b._one_state_integrate(x, th, om)[1:]
        assert np.array_equal(th_b, r["theta"][0]) and np.array_equal(om_b, r["omega"][0])
        assert np.array_equal(S_b, r["S"][0])


@pytest.mark.parametrize("x", [np.zeros(4), np.zeros(6), np.zeros((2, 5)), [], ["a"] * 5])
def test_lock_methods_refuse_displacements_of_another_length(x):
    """A short x would drop springs from the bound and make it unsound: refused, one error."""
    model = ERAModel(load_params(n=5))
    for f in (model.lock_reachable, model.lock_action, model.lock_candidates):
        with pytest.raises(ValueError):
            f(x, 0.0, 0.0, 0.1)
    with pytest.raises(ValueError):
        model.end_state_bounds(x, 0.0, 0.0)
