"""The one batched rollout (era_sim.rollout.BatchedArms)."""

import numpy as np
import pytest

from era_sim.model import ERAModel, Outcome
from era_sim.params import load_params
from era_sim.rollout import BatchedArms, report_starts


@pytest.mark.parametrize("restart", [False, True])
def test_a_step_never_writes_into_the_callers_actions_or_results(restart):
    """The peers' old arms wrote each restarted arm's clutch mask into the
    action array the caller had passed (DQN/BDQ then stored those as the
    actions taken): the rollout must leave its arguments and results alone."""
    p = load_params(3)
    arms = BatchedArms(p, 8, seed=0, restart=restart, max_episode_steps=5)
    rng = np.random.default_rng(1)
    for _ in range(40):
        a = rng.integers(0, 8, 8)
        kept = a.copy()
        st = arms.step(a, next_observation=True)
        x_after = st.result.x.copy()
        if not restart:
            arms.restart_arms(np.flatnonzero(st.terminated | st.truncated))
        assert np.array_equal(a, kept)
        assert np.array_equal(st.result.x, x_after)


def test_fixed_episodes_match_a_per_arm_loop():
    """restart=False on the report's starts: each arm's return, steps and
    outcome are those of stepping it alone."""
    p = load_params(3)
    starts = report_starts(p, 6, seed=0)
    arms = BatchedArms(p, starts=starts)
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 8, (p.max_episode_steps, 6))
    t = 0
    while arms.active_arms().size:
        idx = arms.active_arms()
        arms.step(actions[t, idx], idx)
        t += 1
    m = ERAModel(p)
    for i in range(6):
        x, th, om, g = starts.spring_displacement[i:i + 1], starts.angle[i:i + 1], starts.velocity[i:i + 1], \
            starts.goal[i:i + 1]
        ret, steps, out = 0.0, 0, int(Outcome.TIMEOUT)
        for s in range(p.max_episode_steps):
            r = m.step(x, th, om, g, actions[s, i:i + 1])
            x, th, om = r.x, r.theta, r.omega
            ret += float(r.reward[0])
            steps += 1
            if r.outcome[0] != Outcome.RUNNING:
                out = int(r.outcome[0])
                break
        assert (arms.returns[i], arms.steps[i], arms.outcome[i]) == (ret, steps, out)
