import re

import numpy as np
import pytest

from era_controller.policies import POLICY_REGISTRY, load_policy, register_policy
from era_sim.layout import observation_layout
from era_sim.model import ERAModel, reference_step
from era_sim.params import load_params


def _obs_batch(p, rng, count, wide=False):
    n = p.n
    if wide:
        theta = rng.uniform(p.angle_min, p.angle_max, count)
        omega = rng.uniform(-3, 3, count)
        x = rng.uniform(p.x_min, p.x_max, (count, n))
    else:
        theta = rng.uniform(0.4 * p.angle_min, 0.4 * p.angle_max, count)
        omega = rng.uniform(-0.5, 0.5, count)
        x = -p.r[None, :] * theta[:, None] + rng.normal(0, 0.005, (count, n))
    goal = rng.uniform(0.8 * p.angle_min, 0.8 * p.angle_max, count)
    clutches = rng.integers(0, 2, (count, n))
    return observation_layout(n).build(clutches, x, theta, omega, goal)


def xtog(o, n):
    """(spring_displacement, angle, velocity, goal) of one observation."""
    f = observation_layout(n).split(np.asarray(o)[None])
    return f.spring_displacement[0], float(f.angle[0]), float(f.velocity[0]), float(f.goal[0])


def brute_greedy(p, o):
    n = p.n
    best, best_a = -np.inf, None
    for a in range(1 << n):
        r = reference_step(p, *xtog(o, n), a)["reward"]
        if r > best:
            best, best_a = r, a
    return best_a


def brute_pd(p, o, kp=2.5, kd=0.9):
    n = p.n
    x, theta, omega, goal = xtog(o, n)
    target = kp * (goal - theta) - kd * omega
    best_err, best_a = np.inf, None
    for a in range(1 << n):
        ref = reference_step(p, x, theta, omega, goal, a)
        if ref["reward"] > -200 and abs(ref["torque"] - target) < best_err:
            best_err, best_a = abs(ref["torque"] - target), a
    return brute_greedy(p, o) if best_a is None else best_a


@pytest.mark.parametrize("n,count", [(1, 20), (3, 25), (5, 15), (8, 3)])
def test_greedy_is_bruteforce_argmax(n, count):
    p = load_params(n)
    pol = load_policy("greedy", n=n)
    assert pol.name == "greedy" and pol.n == n
    obs = np.vstack([_obs_batch(p, np.random.default_rng(n), count),
                     _obs_batch(p, np.random.default_rng(n + 50), count, wide=True)])
    acts = pol.act_batch(obs)
    assert acts.dtype == np.int64 and acts.shape == (len(obs),)
    expected = [brute_greedy(p, o) for o in obs]
    np.testing.assert_array_equal(acts, expected)
    assert pol.act(obs[0]) == expected[0]


def test_greedy_ties_lowest_index():
    p = load_params(3)
    # arm about to leave the angle range whatever the springs do: all -200 -> action 0
    o = np.concatenate([np.zeros(3), -p.r * p.angle_min, [p.angle_min + 1e-4, -5.0, 0.0]])
    m = ERAModel(p)
    assert np.all(m.step_all_actions(o[3:6], o[6], o[7], o[8]).reward == -200)
    assert load_policy("greedy", n=3).act(o) == 0
    assert load_policy("pd", n=3).act(o) == 0


@pytest.mark.parametrize("n,count", [(1, 20), (3, 25), (5, 15), (8, 3)])
def test_pd_rule_bruteforce(n, count):
    p = load_params(n)
    pol = load_policy("pd", n=n)
    obs = np.vstack([_obs_batch(p, np.random.default_rng(10 + n), count),
                     _obs_batch(p, np.random.default_rng(90 + n), count, wide=True)])
    np.testing.assert_array_equal(pol.act_batch(obs), [brute_pd(p, o) for o in obs])


def test_greedy_n16_chunked():
    p = load_params(16)
    obs = _obs_batch(p, np.random.default_rng(0), 3)
    pol = load_policy("greedy", n=16, chunk_elems=1 << 15)
    m = ERAModel(p)
    want = [int(np.argmax(m.step_all_actions(o[16:32], o[32], o[33], o[34]).reward)) for o in obs]
    np.testing.assert_array_equal(pol.act_batch(obs), want)
    # spot check with the reference loop
    for o, a in zip(obs, want):
        r = reference_step(p, o[16:32], o[32], o[33], o[34], a)["reward"]
        for b in np.random.default_rng(1).integers(0, 1 << 16, 50):
            assert reference_step(p, o[16:32], o[32], o[33], o[34], int(b))["reward"] <= r


def test_random_policy_seeded():
    a = load_policy("random", n=4, seed=3).act_batch(np.zeros((50, 11)))
    b = load_policy("random", n=4, seed=3).act_batch(np.zeros((50, 11)))
    np.testing.assert_array_equal(a, b)
    assert a.min() >= 0 and a.max() < 16 and len(set(a.tolist())) > 5
    # act (one observation, the control loop's call) draws the same numbers, at n = 4 and 16
    for n in (4, 16):
        one, rows = load_policy("random", n=n, seed=3), load_policy("random", n=n, seed=3)
        obs = np.zeros(rows.obs_dim)
        assert [one.act(obs) for _ in range(50)] == [int(rows.act_batch(obs[None])[0]) for _ in range(50)]
    with pytest.raises(ValueError, match="shape"):
        load_policy("random", n=4).act(np.zeros((1, 11)))


def test_random_policy_one_stream_across_blocks():
    # act and act_batch take from one stream (act's numbers drawn BLOCK ahead):
    # any mix of calls, across block edges, gives the numbers of one act_batch
    # of all rows, and of one draw a call from the same seed (numpy's generator
    # gives the same numbers in blocks as one at a time)
    n = 10
    whole = load_policy("random", n=n, seed=7)
    block = whole.BLOCK
    sizes = [1, block - 2, 3, 1, 0, 2 * block + 5, 1, 1, block]    # edges inside the kept block and past it
    ref = whole.act_batch(np.zeros((sum(sizes), whole.obs_dim))).tolist()
    rng = np.random.default_rng(7)
    assert ref == [int(rng.integers(0, 1 << n, dtype=np.int64)) for _ in ref]
    mixed, got, ones = load_policy("random", n=n, seed=7), [], []
    for j, size in enumerate(sizes):
        if size == 1:
            a = mixed.act(np.zeros(mixed.obs_dim) if j % 2 else [0.0] * mixed.obs_dim)   # fast path, _check_one's
            got.append(a)
            ones.append(a)
        else:
            b = mixed.act_batch(np.zeros((size, mixed.obs_dim)))
            assert b.shape == (size,) and b.dtype == np.int64
            got.extend(b.tolist())
    assert got == ref
    assert len(ones) == 4 and all(type(a) is int for a in ones)
    assert 0 <= min(ref) and max(ref) < 1 << n and len(set(ref)) > 900     # uniform over 1,024 actions
    # seed() starts the stream again, dropping what was drawn ahead
    mixed.act(np.zeros(mixed.obs_dim))                  # a block drawn ahead
    mixed.seed(7)
    assert [mixed.act(np.zeros(mixed.obs_dim)) for _ in range(5)] == ref[:5]
    # the shape is checked on every path: a float64 array, another dtype, a list
    pol = load_policy("random", n=4)
    for bad in (np.zeros(10), np.zeros(12, dtype=np.int64), [0.0] * 12, np.zeros((1, 11), dtype=np.float32)):
        with pytest.raises(ValueError, match="shape"):
            pol.act(bad)
    with pytest.raises(ValueError):
        pol.act(np.array(["a"] * 11))
    assert 0 <= pol.act(np.zeros(11, dtype=np.int64)) < 16 and 0 <= pol.act([0.0] * 11) < 16


def test_bad_specs_and_shapes():
    with pytest.raises(ValueError, match="greedy.*pd.*random|known specs"):
        load_policy("dqn", n=3)
    with pytest.raises(ValueError, match="greedy"):
        load_policy("nope", n=3)
    pol = load_policy("greedy", n=3)
    with pytest.raises(ValueError, match=r"\(B, 9\)"):
        pol.act_batch(np.zeros((2, 10)))
    with pytest.raises(ValueError):
        pol.act(np.zeros(8))


def test_registry_extension_point():
    calls = {}

    def factory(n=5, params_file=None, **kw):
        calls["kw"] = kw
        return load_policy("greedy", n=n)

    register_policy("my-test-policy", factory)
    try:
        pol = load_policy("my-test-policy", n=2, foo=1)
        assert pol.n == 2 and calls["kw"] == {"foo": 1}
        with pytest.raises(ValueError):
            register_policy("my-test-policy", factory)
    finally:
        POLICY_REGISTRY.pop("my-test-policy")


@pytest.mark.parametrize("n", [3, 5, 10])
def test_single_state_fast_path_equals_the_batched_rewards_and_decisions(n):
    from era_sim.env import ERAEnv

    rng = np.random.default_rng(n)
    env = ERAEnv(n=n)
    greedy, pd = load_policy("greedy", n=n), load_policy("pd", n=n)
    for t in range(100):
        obs, _ = env.reset(seed=t)
        obs[env.model.layout.index["velocity"]] = rng.uniform(-2, 2)
        x, th, om, g = xtog(obs, n)
        r1, t1 = greedy.model.one_state_rewards(x, th, om, g)
        r2, t2 = greedy.model.all_action_rewards(x[None], th, om, g)
        assert np.array_equal(r1, r2[0]) and np.array_equal(t1, t2[0])
        assert greedy.act(obs) == greedy.act_batch(obs[None])[0]
        assert pd.act(obs) == pd.act_batch(obs[None])[0]


@pytest.mark.parametrize("n", [1, 3, 5, 8, 10, 12])
def test_greedy_action_equals_the_full_argmax_including_spring_limits(n):
    """ERAModel.greedy_action checks springs lazily, best action first; it
    must pick exactly argmax(one_state_rewards) (lowest index on ties), also
    where springs sit at their limits (many actions invalid) or all are."""
    p = load_params(n)
    m = ERAModel(n=n)
    rng = np.random.default_rng(100 + n)
    obs = np.vstack([_obs_batch(p, rng, 60), _obs_batch(p, rng, 60, wide=True)])
    # springs pushed to the range edges: most actions leave it
    edge = _obs_batch(p, rng, 60, wide=True)
    edge[:, m.layout.slices["spring_displacement"]] = (rng.choice([p.x_min, p.x_max], (60, n))
                                                       + rng.normal(0, 1e-4, (60, n)))
    obs = np.vstack([obs, edge])
    for o in obs:
        x, th, om, g = xtog(o, n)
        full = int(np.argmax(m.one_state_rewards(x, th, om, g)[0]))
        assert m.greedy_action(x, th, om, g) == full
        assert m.greedy_action(x, th, om, g, max_probes=1) == full
    assert load_policy("greedy", n=n).act(obs[0]) == int(np.argmax(m.one_state_rewards(*xtog(obs[0], n))[0]))


@pytest.mark.parametrize("spec", ["/no/such/checkpoint", "runs/missing/best", "./gone", "~/nothing/here"])
def test_a_missing_artifact_path_is_reported_as_missing_not_as_an_unknown_spec(spec):
    with pytest.raises(ValueError, match="no artifact at .* does not exist"):
        load_policy(spec, n=3)
    with pytest.raises(ValueError, match="unknown policy spec 'notaspec'"):
        load_policy("notaspec", n=3)


def test_the_readme_lists_the_policy_specs_the_registry_accepts():
    """One list of policy specs: the README's policy_node table names exactly
    known_specs() (the parameter's constraints and the rejection message use it)."""
    import os
    import re

    from era_controller.policies import known_specs

    readme = open(os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "README.md")).read()
    row = next(line for line in readme.splitlines() if line.startswith("| `policy` |"))
    listed = set(re.findall(r"`([^`]+)`", row.split("any policy spec:", 1)[1]))
    if "an artifact path" in row:
        listed.add("<artifact path>")
    assert listed == set(known_specs())


def test_wolpertinger_q_values_equal_the_critic_written_out_for_any_candidates_and_batch():
    """q_values (in-place buffer, every-action fast path) against the critic as
    written: relu(relu(s W0' + b0) W1' + b1 + A[c]) w' + b (to the last bits
    a BLAS product's order may change, and the same best candidate), for
    k = 2^n in nearest-first order, for k < 2^n, and batch sizes up and down."""
    from era_controller.artifacts import pretrained_path
    from era_controller.learning.checkpoint import load_checkpoint_policy
    pol = load_checkpoint_policy(pretrained_path(5), n=5)
    (W0, b0), (W1, b1), (W, b) = pol.critic_layers[0], pol.critic_layers[1], pol.critic_layers[-1]
    rng = np.random.default_rng(4)
    for B, k in ((3, 32), (1, 32), (7, 5), (2, 32), (4, 1)):
        s = rng.normal(size=(B, W0.shape[1]))
        cand = np.stack([rng.permutation(32)[:k] for _ in range(B)])
        h = (np.maximum(s @ W0.T + b0, 0.0) @ W1.T + b1)[:, None, :] + pol.action_table[cand]
        literal = (np.maximum(h, 0.0) @ W.T + b)[..., 0]
        q = pol.q_values(s, cand)
        np.testing.assert_allclose(q, literal, rtol=1e-13, atol=1e-12)
        assert np.array_equal(np.argmax(q, axis=1), np.argmax(literal, axis=1))


def _wolpertinger(n):
    from era_controller.artifacts import pretrained_path
    from era_controller.learning.checkpoint import load_checkpoint_policy
    return load_checkpoint_policy(pretrained_path(n), n=n)


def _met_states(pol, count, rng):
    """Observations the network meets on report starts, and the same a little perturbed."""
    from era_controller.evaluate import observations_met
    out = observations_met(pol, count)
    return np.concatenate([out, out + rng.normal(0, 0.01, out.shape)])


@pytest.mark.parametrize("n", [5, 10, 12])
def test_wolpertinger_with_every_action_as_candidates_decides_as_the_candidates_path(n):
    """k = 2^n: the decision without the actor (n <= 10) and with the group
    bounds (n = 12) is the actor's nearest-first candidates scored by the
    critic, for single observations and for batches."""
    pol = _wolpertinger(n)
    assert pol.k == 2 ** n and (pol._bound_rows is not None) == (n == 12)
    rng = np.random.default_rng(n)
    obs = _met_states(pol, 60 if n == 12 else 120, rng)
    s = (obs - pol.obs_offset) / pol.obs_scale
    expect = pol._act_candidates(s)
    assert np.array_equal(pol.act_batch(obs), expect)
    assert [pol.act(o) for o in obs[:20]] == [int(pol._act_candidates(x[None])[0]) for x in s[:20]]


def test_the_group_bounds_are_above_every_score_in_their_group():
    pol = _wolpertinger(12)
    rng = np.random.default_rng(3)
    h1 = pol._first_layers(rng.normal(0, 2, (6, pol.critic_layers[0][0].shape[1])))
    q = pol._q(h1, None, len(pol.action_table)).reshape(6, -1, pol.GROUP)
    ub = pol._q(h1, None, len(pol._bound_rows), table=pol._bound_rows)
    assert np.all(q.max(axis=2) <= ub)
    assert np.mean(q.max(axis=2) >= ub - 1.0) > 0.05          # and near them, or nothing is ruled out


def test_the_bounded_decision_scores_few_actions_on_the_states_it_meets():
    """At n = 12 the bounds leave a few groups of 16 to score, not 4,096 actions."""
    pol = _wolpertinger(12)
    scored = [0]
    inner = pol._q

    def counting(h1, flat, k, table=None):
        if table is None:
            scored[0] += h1.shape[0] * k
        return inner(h1, flat, k, table)
    pol._q = counting
    per_decision = []
    for o in _met_states(pol, 40, np.random.default_rng(0))[:40]:
        scored[0] = 0
        pol.act(o)
        per_decision.append(scored[0])
    assert np.median(per_decision) <= 64 and max(per_decision) < 4096 / 4


def test_a_tie_for_the_best_score_is_broken_as_the_candidates_path_breaks_it():
    """Two actions with one score: the first of them in nearest-first order,
    whichever path decides (the copy of the best action's row makes the tie)."""
    from era_controller.learning.policy import mlp_forward
    for n in (10, 12):
        pol = _wolpertinger(n)
        obs = _met_states(pol, 8, np.random.default_rng(1))[:8]
        s = (obs - pol.obs_offset) / pol.obs_scale
        for i in range(len(obs)):
            best = int(pol.act(obs[i]))
            for other in (0, 2 ** n - 1, best ^ 1):
                if other == best:
                    continue
                tied = _wolpertinger(n)
                tied.action_table[other] = tied.action_table[best]
                tied._build_bounds()
                q = tied._q(tied._first_layers(s[i:i + 1]), None, 2 ** n)[0]
                assert q[other] == q[best] == q.max()
                z = mlp_forward(s[i:i + 1], tied.actor_layers, "tanh")[:, 0]
                order = list(tied.scheme(tied.scheme.denormalise(z))[0])
                assert tied.act(obs[i]) == min((best, other), key=order.index)
                # in a batch, beside states without a tie: as the candidates path decides the batch
                assert np.array_equal(tied.act_batch(obs), tied._act_candidates(s))


def test_wolpertinger_with_every_action_refuses_or_decides_on_non_finite_input_as_before():
    """NaN, inf and 1e308 in an observation take the whole path: its error, or its answer."""
    for n in (10, 12):
        pol = _wolpertinger(n)
        obs = _met_states(pol, 2, np.random.default_rng(2))[:1]
        for bad in (np.nan, np.inf, -np.inf, 1e308, 5e-324):
            o = obs.copy()
            o[0, -1] = bad
            with np.errstate(over="ignore", invalid="ignore"):       # numpy's warnings for these inputs
                s = (o - pol.obs_offset) / pol.obs_scale
                try:
                    want = pol._act_candidates(s)
                except ValueError as e:
                    with pytest.raises(ValueError, match=re.escape(str(e))):
                        pol.act_batch(o)
                else:
                    assert np.array_equal(pol.act_batch(o), want)


@pytest.mark.parametrize("n", [10, 12])
def test_an_actor_that_can_overflow_sends_every_state_the_whole_way_with_its_error(n):
    """Where the actor could overflow (inf - inf in its first layer) the
    candidates path decides, and refuses the NaN proto-action, even though the
    critic alone would have given an answer."""
    pol = _wolpertinger(n)
    obs = _met_states(pol, 4, np.random.default_rng(5))[:4]
    W, b = pol.actor_layers[0]
    W = W.copy()
    W[:, :2] = 0.0
    W[:, 0], W[:, 1] = 1e308, -1e308
    pol.actor_layers[0] = (W, b)
    pol.__init__(pol.params, pol.actor_layers, pol.critic_layers, pol.critic_action_w, pol.obs_offset,
                 pol.obs_scale, pol.scheme.name, pol.k, pol.encoding)
    o = obs.copy()
    o[:, :2] = pol.obs_offset[:2] + 4.0 * pol.obs_scale[:2]          # scaled inputs of 4: inf - inf
    assert np.isfinite(pol._first_layers((o - pol.obs_offset) / pol.obs_scale)).all()
    with np.errstate(over="ignore", invalid="ignore"), pytest.raises(ValueError, match="proto-actions must be finite"):
        pol.act_batch(o)


def test_with_the_shortcut_off_every_decision_goes_the_candidates_path():
    pol = _wolpertinger(10)
    obs = _met_states(pol, 5, np.random.default_rng(6))[:5]
    want = pol.act_batch(obs)

    def refuse(s):
        raise AssertionError("the shortcut ran with every_shortcut off")
    pol._act_every = refuse
    pol.every_shortcut = False
    assert np.array_equal(pol.act_batch(obs), want)
