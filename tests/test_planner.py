"""The beam-search planner (a reference) and the model expansion it runs on."""

import numpy as np
import pytest

from era_controller.evaluate import run_episodes
from era_controller.policies import load_policy
from era_sim.model import ERAModel, Outcome, report_test_starts, subset_sums
from era_sim.params import load_params


def test_expand_all_equals_stepping_each_state_action_pair():
    m = ERAModel(load_params(3))
    rng = np.random.default_rng(0)
    x = rng.uniform(-0.02, 0.05, (4, 3))
    th, om, g = rng.uniform(-0.5, 0.5, 4), rng.uniform(-1, 1, 4), rng.uniform(-0.5, 0.5, 4)
    e = m.expand_all(x, th, om, g)
    for b in range(4):
        for a in range(8):
            s = m.step(x[b:b + 1], th[b:b + 1], om[b:b + 1], g[b:b + 1], np.array([a]))
            assert e["theta"][b, a] == s.theta[0] and e["omega"][b, a] == s.omega[0]
            assert e["reward"][b, a] == s.reward[0] and e["outcome"][b, a] == s.outcome[0]
            np.testing.assert_allclose(e["x"][b, a], s.x[0], rtol=0, atol=1e-15)


def test_planner_beats_greedy_on_report_starts():
    th, om, g = report_test_starts(12, seed=0)
    planner, greedy = load_policy("planner", n=3, horizon=10, width=8), load_policy("greedy", n=3)
    r_plan, _, out_plan = run_episodes(planner, th, om, g)
    r_greedy, _, _ = run_episodes(greedy, th, om, g)
    assert r_plan.mean() > r_greedy.mean() + 20
    assert np.mean(r_plan > 90) >= 0.9


@pytest.mark.parametrize("kw", [{"horizon": 0}, {"width": 0}])
def test_planner_refuses_a_degenerate_search(kw):
    with pytest.raises(ValueError, match="horizon and width"):
        load_policy("planner", n=3, **kw)


def _expand_three_states(pl):
    """Three random beam states of an n = 5 planner, expanded: (x, th, om,
    expansion, every action's start torque (3, 2^n))."""
    rng = np.random.default_rng(1)
    x = rng.uniform(-0.02, 0.05, (3, 5))
    th, om = rng.uniform(-0.5, 0.5, 3), rng.uniform(-1, 1, 3)
    m = pl.model
    return x, th, om, pl.expand_states(x, th, om, 0.1), subset_sums(m.spring_forces_torque(x))


def test_candidate_planner_expands_the_actions_nearest_to_spread_torques():
    from era_controller.policies.planner import BeamPlanner

    full = BeamPlanner(n=5, horizon=6, width=8)
    assert BeamPlanner(n=5, horizon=6, width=8, candidates=32).candidates == 0  # all of them: the full search
    pl = BeamPlanner(n=5, horizon=6, width=8, candidates=6)
    m = pl.model
    x, th, om, e, torque = _expand_three_states(pl)
    assert e["action"].shape == (3, 6) and e["reward"].shape == (3, 6)
    for w in range(3):
        t = torque[w, e["action"][w]]
        assert t[0] == torque[w].min() and t[-1] == torque[w].max()  # the two ends of the range
        assert np.all(np.diff(t) >= 0)
        s = m.step(x[w:w + 1].repeat(6, 0), th[w].repeat(6), om[w].repeat(6), np.full(6, 0.1), e["action"][w])
        assert np.array_equal(s.reward, e["reward"][w]) and np.array_equal(s.theta, e["theta"][w])
    # on a few starts it still reaches the goal, at least as well as greedy
    th0, om0, g0 = report_test_starts(6, seed=0)
    r_c, _, out = run_episodes(pl, th0, om0, g0)
    r_g, _, _ = run_episodes(load_policy("greedy", n=5), th0, om0, g0)
    assert np.all(out == Outcome.GOAL_REACHED) and r_c.mean() > r_g.mean()
    assert run_episodes(full, th0, om0, g0)[0].mean() >= r_c.mean() - 5


@pytest.mark.parametrize("m", [-1, 1])
def test_planner_refuses_bad_candidate_counts(m):
    with pytest.raises(ValueError, match="candidates"):
        load_policy("planner", n=3, candidates=m)


@pytest.mark.parametrize("n", [1, 2, 5, 9, 12])
def test_meet_in_the_middle_finds_the_nearest_subset_sum(n):
    from era_controller.policies.planner import nearest_subset_sums
    from era_sim.model import subset_sums

    rng = np.random.default_rng(n)
    f = rng.normal(size=(4, n))
    f[0, 0] = 0.0                                      # a spring with no force: ties between actions
    targets = np.concatenate([rng.normal(size=(4, 7)) * 2, f.clip(max=0).sum(1, keepdims=True),
                              f.clip(min=0).sum(1, keepdims=True)], axis=1)
    a = nearest_subset_sums(f, targets)
    assert a.shape == targets.shape and a.dtype == np.int64 and a.min() >= 0 and a.max() < 1 << n
    sums = subset_sums(f)
    got = np.abs(np.take_along_axis(sums, a, axis=1) - targets)
    best = np.abs(sums[:, None, :] - targets[:, :, None]).min(axis=2)
    np.testing.assert_allclose(got, best, rtol=0, atol=1e-12)


def test_candidate_planner_at_large_n_expands_the_nearest_actions_without_sorting_them_all(monkeypatch):
    import era_controller.policies.planner as planner

    monkeypatch.setattr(planner, "MITM_MIN_N", 5)      # the n >= 13 path, checked at n = 5
    pl = planner.BeamPlanner(n=5, horizon=6, width=8, candidates=6)
    x, th, om, e, torque = _expand_three_states(pl)
    for w in range(3):
        t = torque[w, e["action"][w]]
        np.testing.assert_allclose([t[0], t[-1]], [torque[w].min(), torque[w].max()], atol=1e-12)
        targets = torque[w].min() + (torque[w].max() - torque[w].min()) * np.linspace(0, 1, 6)
        best = np.abs(torque[w][None, :] - targets[:, None]).min(axis=1)
        np.testing.assert_allclose(np.abs(t - targets), best, atol=1e-12)
    # the sorting path (n <= 12) picks actions exactly as near
    monkeypatch.setattr(planner, "MITM_MIN_N", 13)
    a_sort = pl.expand_states(x, th, om, 0.1)["action"]
    np.testing.assert_allclose(np.take_along_axis(torque, a_sort, 1), np.take_along_axis(torque, e["action"], 1),
                               atol=1e-12)
