"""The beam-search planner (a reference) and the model expansion it runs on."""

import numpy as np
import pytest

from era_controller.evaluate import run_episodes
from era_controller.policies import load_policy
from era_sim.model import ERAModel, report_test_starts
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
