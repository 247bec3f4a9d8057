"""The observation/action contract (era_sim.layout) against its definition,
written out here by hand once: every other file asks the module."""

import numpy as np
import pytest

from era_sim.layout import (action_bits, action_of_bools, action_to_bits, bit_list, bits_to_action,
                            num_actions, observation_layout, observation_width)
from era_sim.params import load_params


@pytest.mark.parametrize("n", [1, 3, 5, 16])
def test_layout_is_clutches_springs_angle_velocity_goal(n):
    lay = observation_layout(n)
    assert lay.width == observation_width(n) == n + n + 3
    assert lay.slices["clutches"] == slice(0, n) and lay.slices["spring_displacement"] == slice(n, 2 * n)
    assert (lay.index["angle"], lay.index["velocity"], lay.index["goal"]) == (2 * n, 2 * n + 1, 2 * n + 2)
    assert lay.column_names[0] == "clutches[0]" and lay.column_names[-3:] == ("angle", "velocity", "goal")
    assert len(lay.column_names) == lay.width and load_params(n).obs_dim == lay.width
    rng = np.random.default_rng(n)
    c, x, th, om, g = rng.integers(0, 2, (4, n)), rng.normal(size=(4, n)), *rng.normal(size=(3, 4))
    obs = lay.build(c, x, th, om, g)
    assert obs.shape == (4, lay.width)
    f = lay.split(obs)
    assert np.array_equal(f.clutches, c) and np.array_equal(f.spring_displacement, x)
    assert np.array_equal(f.angle, th) and np.array_equal(f.velocity, om) and np.array_equal(f.goal, g)
    assert np.array_equal(lay.row(c[1], x[1], th[1], om[1], g[1]), obs[1])
    # the per-step tuple of floats is the same row, column for column
    values = lay.values(c[1].tolist(), x[1].tolist(), float(th[1]), float(om[1]), float(g[1]))
    assert type(values) is tuple and np.array_equal(np.array(values), obs[1])
    with pytest.raises(ValueError, match=f"shape \\(B, {lay.width}\\)"):
        lay.split(obs[:, :-1])


def test_bounds_follow_the_fields():
    p = load_params(3)
    low, high = observation_layout(3).bounds(p)
    assert low.tolist()[:3] == [0.0] * 3 and high.tolist()[:3] == [1.0] * 3
    assert (low[-1], high[-1]) == (p.angle_min, p.angle_max) and np.all(np.isinf(low[3:-1]))


@pytest.mark.parametrize("n", [1, 4, 10])
def test_bit_i_of_the_action_engages_spring_i(n):
    table = action_bits(n)
    assert table.shape == (num_actions(n), n) and not table.flags.writeable
    for a in range(num_actions(n)):
        by_hand = [(a >> i) & 1 for i in range(n)]  # the definition
        assert table[a].tolist() == by_hand == action_to_bits(a, n).tolist()
        assert bit_list(a, n) == [bool(b) for b in by_hand]
        assert bits_to_action(by_hand) == a == action_of_bools(bit_list(a, n))
    assert bits_to_action(action_to_bits(np.arange(num_actions(n)), n)).tolist() == list(range(num_actions(n)))
