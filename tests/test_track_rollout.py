"""The learned tracking controller improved by rollouts (``rollout:learned``)."""
from __future__ import annotations

import argparse

import numpy as np
import pytest

from era_sim.layout import action_bits, bits_to_action
from era_sim.model import Outcome
from era_sim.track_env import ERATrackVectorEnv
from era_controller.energy import run_energy
from era_controller.learning.hybrid import TrackLearned
from era_controller.policy_node import PolicySpecError, build_policy
from era_controller.tracking import LoadObserver, TrackRollout, load_tracking_controller, spring_margin, tracking_spec


@pytest.fixture(scope="module")
def rollout():
    return load_tracking_controller("rollout:learned", n=5)


def _stair_states(ctl, steps=6, episodes=3, seed=11, reference="stair"):
    """States a few steps into stair (or ``reference``) episodes under ``ctl`` (its load estimate is running)."""
    env = ERATrackVectorEnv(episodes, params=ctl.params, reference=reference, load="task", autoreset_mode="Disabled")
    obs, _ = env.reset(seed=seed)
    ctl.reset()
    for _ in range(steps):
        obs, *_ = env.step(ctl.act_batch(obs))
    return obs


def _greedy_literal(ctl: TrackRollout, f, plant):
    """The one-step search over every clutch action, one at a time: motor off, no load."""
    p = ctl.params
    prev = np.array([int(np.dot(f.clutches[0] > 0.5, 1 << np.arange(ctl.n)))])
    costs, raw = [], []
    for a in range(1 << ctl.n):
        r = plant.step(f.spring_displacement, f.angle, f.velocity, prev, np.array([a]), np.zeros(1), np.zeros(1))
        c = (f.reference[0, 1] - r.theta[0]) ** 2 + p.plant.tracking.energy_weight * r.electrical[0]
        raw.append(c)
        costs.append(c if r.outcome[0] == 0 else np.inf)
    costs = np.array(costs)
    return int(np.argmin(costs if np.isfinite(costs).any() else np.array(raw)))


def _literal(ctl: TrackRollout, obs_row, load: float):
    """The decision for one state, one candidate at a time in plain loops: each
    candidate is stepped, the base's nearest action steers the rest, costs summed.
    Returns (candidates, their costs, their first steps' costs, their motor
    commands, the first steps' costs in or out of range)."""
    base, p, lay = ctl.base, ctl.params, ctl.layout
    plant = base.load_observer.plant
    f = lay.split(obs_row[None, :])
    one = np.array([load])
    _, motor, cand = base.propose(obs_row[None, :], one)
    cands, motors = list(cand[0]), [motor[0]] * cand.shape[1]
    if ctl.greedy_root:                 # the one-step greedy clutch action, motor off and the actor's
        g = _greedy_literal(ctl, f, plant)
        cands, motors = cands + [g, g], motors + [0.0, motor[0]]
    ref = f.reference[0]
    costs, first, raw = [], [], []
    for c, mc in zip(cands, motors):
        x, th, om = f.spring_displacement, f.angle, f.velocity
        prev = np.array([int(np.dot(f.clutches[0] > 0.5, 1 << np.arange(ctl.n)))])
        a, m = np.array([c]), np.array([mc])
        total, out = 0.0, False
        for d in range(ctl.depth):
            r = plant.step(x, th, om, prev, a, m, one)
            total += (ref[d + 1] - r.theta[0]) ** 2 + p.plant.tracking.energy_weight * r.electrical[0]
            if d == 0:
                first.append(total if r.outcome[0] == 0 else np.inf)
                raw.append(total)
            out |= bool(r.outcome[0] != 0)
            x, th, om, prev = r.x, r.theta, r.omega, a
            if d < ctl.depth - 1:
                window = [ref[min(d + 1 + j, lay.lookahead)] for j in range(lay.lookahead + 1)]
                o = lay.build(action_bits(ctl.n)[prev].astype(float), x, th, om, [window])
                _, m, near = base.propose(o, one, 1)
                a = near[:, 0]
        total += ctl.margin_weight * spring_margin(p, x)[0] + ctl.store_weight * r.energy["elastic"][0]
        costs.append(np.inf if out else total)
    return np.array(cands), np.array(costs), np.array(first), np.array(motors), np.array(raw)


def _check_against_literal(depth, seed, steps=6, n=5, greedy_root=False, reference="stair"):
    ctl = TrackRollout(load_tracking_controller("learned", n=n), depth=depth, store_weight=0.01,
                       greedy_root=greedy_root)
    obs = _stair_states(ctl, steps=steps, seed=seed, reference=reference)
    a, m = ctl.act_batch(obs)
    load = ctl.load_observer.estimate.copy()        # the estimate this decision ran under
    assert np.any(np.abs(load) > 0.1)
    nearest, extra = [], []
    for i in range(len(obs)):
        cand, costs, _, motors, _ = _literal(ctl, obs[i], load[i])
        assert np.isfinite(costs).any()
        j = int(np.argmin(costs))
        assert a[i] == cand[j] and m[i] == pytest.approx(motors[j], rel=1e-12, abs=1e-15)
        nearest.append(cand[0])
        extra.append(j >= ctl.base.k)       # a greedy root candidate, not one of the neighbours
    return a, np.array(nearest), np.array(extra)


@pytest.mark.parametrize("depth", [1, 2, 4, 5])
def test_the_decision_is_the_first_action_of_the_cheapest_rollout_checked_one_candidate_at_a_time(depth):
    a, nearest, _ = _check_against_literal(depth, seed=11)
    b, nearest_b, _ = _check_against_literal(depth, seed=12, steps=9)
    # not simply the actor's nearest action in every state
    assert np.any(np.concatenate([a, b]) != np.concatenate([nearest, nearest_b]))


def test_with_greedy_root_the_one_step_greedy_clutch_action_is_a_candidate_checked_one_at_a_time():
    """rollout+greedy at n = 8 (64 neighbours of 256 actions) on gait states: the
    decision is the cheapest of the neighbours and the two greedy root
    candidates, each rolled out in plain loops; some decisions take a root one."""
    picked = []
    for seed, steps in ((5, 3), (6, 15)):
        a, _, extra = _check_against_literal(4, seed=seed, steps=steps, n=8, greedy_root=True, reference="gait")
        picked.extend(extra)
    assert any(picked)


def test_the_greedy_root_search_is_the_cheapest_in_range_step_one_action_at_a_time():
    """The root candidates' one-step search against plain loops over all 256
    actions, on gait states and on states near the upper angle limit where the
    cheapest step leaves the range (so staying in range matters there)."""
    ctl = TrackRollout(load_tracking_controller("learned", n=8), greedy_root=True)
    p, lay = ctl.params, ctl.layout
    plant = ctl.base.load_observer.plant
    mid = np.full(8, 0.5 * (p.x_min + p.x_max))
    edge = lay.build(np.ones((3, 8)), np.repeat(mid[None], 3, axis=0), np.full(3, p.angle_max - 0.02),
                     [0.0, 0.5, 2.0], np.full((3, lay.lookahead + 1), p.angle_max + 0.3))
    obs = np.concatenate([_stair_states(ctl, steps=5, seed=3, reference="gait"), edge])
    f = lay.split(obs)
    got = ctl._greedy_clutch(f, plant, p.plant.tracking.energy_weight)
    for i in range(len(obs)):
        assert got[i] == _greedy_literal(ctl, lay.split(obs[i:i + 1]), plant)
    # at the limit, 0.5 rad/s: the cheapest step overall leaves the range, the search took one
    # that stays in; at 2 rad/s every step leaves it, and the cheapest is taken anyway
    for row, some_in in ((-2, True), (-1, False)):
        res = plant.step(np.repeat(f.spring_displacement[row:][:1], 256, axis=0), np.full(256, f.angle[row]),
                         np.full(256, f.velocity[row]), np.full(256, 255), np.arange(256), np.zeros(256),
                         np.zeros(256))
        cost = (f.reference[row, 1] - res.theta) ** 2 + p.plant.tracking.energy_weight * res.electrical
        assert res.outcome[np.argmin(cost)] != 0 and (res.outcome == 0).any() == some_in
        assert (got[row] != np.argmin(cost)) == some_in and (res.outcome[got[row]] == 0) == some_in


def test_the_greedy_root_search_of_many_states_is_each_state_searched_alone():
    """At n = 12 the search goes 16 states a call (2^16 rows): 40 states at once
    give each state's own answer, across those blocks."""
    ctl = TrackRollout(load_tracking_controller("learned", n=12), greedy_root=True)
    obs = _stair_states(ctl, steps=4, episodes=40, seed=8, reference="gait")
    plant, w = ctl.base.load_observer.plant, ctl.params.plant.tracking.energy_weight
    got = ctl._greedy_clutch(ctl.layout.split(obs), plant, w)
    alone = [ctl._greedy_clutch(ctl.layout.split(obs[i:i + 1]), plant, w)[0] for i in range(len(obs))]
    assert got.tolist() == alone and len(set(alone)) > 3


@pytest.mark.parametrize("greedy_root", [False, True])
def test_when_every_rollout_leaves_the_range_the_cheapest_first_step_that_stays_in_is_taken(greedy_root):
    """Near the upper angle limit at 4.5 rad/s every first step stays in range and
    every rollout leaves it later (checked here), so the cheapest first step is taken."""
    rollout = TrackRollout(load_tracking_controller("learned", n=5), greedy_root=greedy_root)
    p, lay = rollout.params, rollout.layout
    th = p.angle_max - 0.3
    mid = np.full(5, 0.5 * (p.x_min + p.x_max))
    obs = lay.build([[1, 1, 1, 1, 1]], [mid], [th], [4.5], [np.full(lay.lookahead + 1, th + 0.2)])
    rollout.reset()
    cand, costs, first, _, _ = _literal(rollout, obs[0], 0.0)
    assert not np.isfinite(costs).any() and np.isfinite(first).all()
    assert np.argmin(first) != 0                    # not simply the first candidate
    rollout.reset()
    a, _ = rollout.act_batch(obs)
    assert a[0] == cand[int(np.argmin(first))]


class _Reversed:
    """A base whose candidates come farthest first (so the cheapest is not the first one)."""

    def __init__(self, base):
        self.base, self.params, self.load_observer = base, base.params, base.load_observer

    def reset(self):
        self.base.reset()

    def propose(self, obs, load, k=None):
        s, motor, cand = self.base.propose(obs, load, k)
        return s, motor, cand[:, ::-1]


@pytest.mark.parametrize("greedy_root", [False, True])
def test_when_every_first_step_leaves_the_range_the_cheapest_one_is_taken(greedy_root):
    rollout = TrackRollout(_Reversed(load_tracking_controller("learned", n=5)), greedy_root=greedy_root)
    p, lay = rollout.params, rollout.layout
    th = p.angle_max - 0.05
    mid = np.full(5, 0.5 * (p.x_min + p.x_max))
    obs = lay.build([[1, 1, 1, 1, 1]], [mid], [th], [20.0], [np.full(lay.lookahead + 1, th - 0.5)])
    rollout.reset()
    cand, costs, first, _, raw = _literal(rollout, obs[0], 0.0)
    assert not np.isfinite(first).any() and np.argmin(raw) != 0
    rollout.reset()
    a, m = rollout.act_batch(obs)
    assert a[0] == cand[int(np.argmin(raw))] and np.isfinite(m[0])


@pytest.mark.parametrize("spec, n, reference, arms, seed, steps", [
    ("rollout:learned", 5, "stair", 4, 21, 8), ("rollout+greedy:learned", 8, "gait", 4, 21, 8),
    # gait episode 1 of seed 1000 at n = 12, where the braking check brakes now at step 12
    ("rollout+brake:learned", 12, "gait", 1, 1001, 16)])
def test_the_load_estimate_follows_the_state_the_chosen_rollout_predicts(spec, n, reference, arms, seed, steps):
    """The first step's prediction handed to the load observer is the chosen
    candidate's (a greedy root one, and a braking action taken now, too): the
    next estimate equals one from an observer that steps the model on the
    decision itself."""
    ctl = load_tracking_controller(spec, n=n)
    twin = LoadObserver(ctl.params, ctl.load_observer.plant)
    env = ERATrackVectorEnv(arms, params=ctl.params, reference=reference, load="task", autoreset_mode="Disabled")
    obs, _ = env.reset(seed=seed)
    ctl.reset()
    root = 0            # decisions that are not an actor's neighbour with its motor command
    braked = 0          # decisions at the motor's limit: braking now (the actor's tanh stays inside)
    largest = 0.0
    for step in range(steps):
        a, m = ctl.act_batch(obs)
        f = ctl.layout.split(obs)
        load = twin.observe(f)
        assert np.array_equal(load, ctl.load_observer.estimate)
        _, motor, cand = ctl.base.propose(obs, load)
        root += sum(not (a[i] in cand[i] and m[i] == motor[i]) for i in range(len(a)))
        braked += int(np.sum(np.abs(m) == 1.0))
        largest = max(largest, float(np.max(np.abs(load))))
        twin.expect(f, a, m, load)
        obs, *_ = env.step((a, m))
    assert largest > 0.1                  # a load was estimated (the gait's is 0 in its swing)
    assert (root > 0) == ctl.greedy_root
    assert (braked > 0) == (ctl.stop_steps > 0)


def test_a_rollout_decision_is_in_range_deterministic_and_the_same_for_a_republished_state(rollout):
    twin = load_tracking_controller("rollout:learned", n=5)
    env = ERATrackVectorEnv(4, params=rollout.params, reference="gait", load="task", autoreset_mode="Disabled")
    obs, _ = env.reset(seed=4)
    rollout.reset()
    for _ in range(6):
        a, m = rollout.act_batch(obs)
        assert a.dtype == np.int64 and np.all((0 <= a) & (a < 32)) and np.all(np.abs(m) <= 1.0)
        again = rollout.act_batch(obs)
        assert np.array_equal(a, again[0]) and np.array_equal(m, again[1])
        b = twin.act_batch(obs)
        assert np.array_equal(a, b[0]) and np.array_equal(m, b[1])
        obs, *_ = env.step((a, m))


def test_a_non_finite_motor_command_inside_a_rollout_is_the_plant_check_s_error_not_a_silent_rollout():
    """Past the root the plant's checks are skipped for the plant's own states
    and the actor's commands, unless a command is not finite: then checked, so
    it fails as at the root instead of being rolled out as NaN."""
    ctl = load_tracking_controller("rollout:learned", n=5)
    obs = _stair_states(ctl)
    ctl.reset()
    propose = ctl.base.propose

    def nan_inside(o, load, k=None):
        s, motor, cand = propose(o, load, k)
        return s, (np.full_like(motor, np.nan) if k == 1 else motor), cand
    ctl.base.propose = nan_inside
    with pytest.raises(ValueError, match="motor command must be finite"):
        ctl.act_batch(obs)


def test_rollouts_keep_every_held_out_gait_episode_in_range_where_the_planner_and_the_network_lose_some():
    """The figures docs/energy.md quotes (seed 1000, 8 gait episodes with their load):
    rollout:learned 8/8 at 13.22 deg RMS; beam 4/8; learned alone 5/8."""
    rows = {c: run_energy(c, "gait", n=5, episodes=8, seed=1000, timing_calls=0)
            for c in ("rollout:learned", "learned", "beam")}
    r = rows["rollout:learned"]
    assert r.completed == 8 and r.rms_error_deg == pytest.approx(13.22, abs=0.05) and r.residual_j < 1e-4
    assert rows["beam"].completed == 4 and rows["learned"].completed == 5
    # measured: x0.089 the beam's cost, x0.11 learned's
    assert r.cost < 0.15 * min(rows["beam"].cost, rows["learned"].cost)


def test_at_n_8_the_greedy_root_candidate_keeps_the_gait_episodes_that_rollouts_alone_lose():
    """The figures docs/energy.md quotes (seed 1000, 8 gait episodes with their load, n = 8):
    rollout+greedy:learned 8/8 at 18.66 deg RMS; rollout:learned 0/8."""
    rows = {c: run_energy(c, "gait", n=8, episodes=8, seed=1000, timing_calls=0)
            for c in ("rollout+greedy:learned", "rollout:learned")}
    r = rows["rollout+greedy:learned"]
    # measured: 8 and 0 (one episode either way is the margin a rounding change could move)
    assert r.completed >= 7 and rows["rollout:learned"].completed <= 1 and r.residual_j < 1e-4
    assert r.rms_error_deg == pytest.approx(18.66, abs=0.5) and r.cost < 0.2 * rows["rollout:learned"].cost


def test_at_n_12_rollouts_keep_stair_episodes_the_network_alone_loses():
    """The figures docs/energy.md quotes for the shipped n = 12 network (seed 1000,
    8 stair episodes with their load): rollout:learned 6/8, learned alone 0/8."""
    rows = {c: run_energy(c, "stair", n=12, episodes=8, seed=1000, timing_calls=0)
            for c in ("rollout:learned", "learned")}
    # measured: 6 and 0 (one episode either way is the margin a rounding change could move)
    assert rows["rollout:learned"].completed >= 5 and rows["learned"].completed <= 1
    assert rows["rollout:learned"].residual_j < 1e-4


def test_the_braking_check_picks_the_springs_against_the_motion_and_knows_a_lost_state():
    """The springs' torque r (k x + b) is positive over their whole travel (the
    preload b holds the arm up), so braking an arm that rises locks every spring
    and braking one that falls connects them all; an arm just under the upper
    limit at 20 rad/s cannot be kept in range, one at rest can."""
    ctl = load_tracking_controller("rollout+brake:learned", n=5)
    p = ctl.params
    assert ctl.stop_steps == 8 and ctl.greedy_root and ctl.name == "rollout+brake"
    mid = np.full((4, 5), 0.5 * (p.x_min + p.x_max))
    assert np.all(np.asarray(p.k) * p.x_min + np.asarray(p.b) > 0)
    th = np.array([0.0, 0.0, p.angle_max - 0.05, -0.3])
    om = np.array([1.0, -1.0, 20.0, 0.0])
    prev = np.array([0b10101, 0b10101, 31, 31])
    ok, action, motor, (th1, om1, x1) = ctl.brakes(ctl.load_observer.plant, mid, th, om, prev, np.zeros(4))
    assert ok.tolist() == [True, True, False, True]
    assert motor.tolist() == [-1.0, 1.0, -1.0, -1.0]         # at its limit against the velocity (0: as rising)
    # the first braking step, as the plant takes it
    r = ctl.load_observer.plant.step(mid, th, om, prev, action, motor, np.zeros(4), books=False)
    assert np.array_equal(th1, r.theta) and np.array_equal(om1, r.omega) and np.array_equal(x1, r.x)
    opposing = [int(bits_to_action((np.asarray(p.k) * mid[i] + np.asarray(p.b)) * np.sign(om[i] or 1.0) < 0))
                for i in range(4)]
    assert opposing == [0, 31, 0, 0]
    # falling near the lower limit with every spring locked and compressed (x < 0): only connecting
    # them all (their torque is still upward) stops it in range
    low = np.full((1, 5), 0.8 * p.x_min)
    fall = ctl.brakes(ctl.load_observer.plant, low, np.array([p.angle_min + 0.4]), np.array([-3.0]),
                      np.array([0]), np.zeros(1))
    assert fall[0][0] and fall[1][0] == 31 and fall[2][0] == 1.0
    # each is one of the three, the first that works: the clutches as they are, the opposing springs, none
    for i in range(4):
        tried = [int(prev[i]), opposing[i], 0]
        assert int(action[i]) in tried
        if ok[i]:
            first = tried.index(int(action[i]))
            for earlier in tried[:first]:       # an earlier one that works would have been taken
                one = ctl.brakes(ctl.load_observer.plant, mid[i:i + 1], th[i:i + 1], om[i:i + 1],
                                 np.array([earlier]), np.zeros(1))
                assert one[1][0] != earlier or not one[0][0]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_lazy_braking_search_is_the_cheapest_rollout_a_braking_check_of_all_keeps(seed):
    """cheapest_kept checks the cheapest rollout first, then the rest: it must
    pick what checking every rollout in range (brakes, every action stepped to
    the end) and taking the cheapest kept one picks, the lowest column among
    equal costs, and -1 where none is kept. On end states that braking keeps
    and loses (rising fast near the upper limit), with tied and infinite costs."""
    ctl = load_tracking_controller("rollout+brake:learned", n=5)
    p, plant = ctl.params, ctl.load_observer.plant
    rng = np.random.default_rng(seed)
    B, C = 7, 6
    R = B * C
    x = rng.uniform(0.6 * p.x_min, 0.6 * p.x_max, (R, 5))
    th = rng.uniform(p.angle_max - 0.5, p.angle_max - 0.05, R)
    om = rng.uniform(-2.0, 25.0, R)
    prev = rng.integers(0, 32, R)
    held = rng.uniform(-1.0, 1.0, R)
    per = rng.choice([0.5, 1.0, 2.0, np.inf], size=(B, C), p=[0.3, 0.3, 0.2, 0.2])   # ties and rollouts out
    per[0] = np.inf                                       # a state with every rollout out of range
    kept_all = ctl.brakes(plant, x, th, om, prev, held)[0].reshape(B, C)
    assert kept_all.any() and not kept_all.all()
    safe = np.where(kept_all, per, np.inf)
    want = np.where(np.isfinite(safe.min(axis=1)), np.argmin(safe, axis=1), -1)
    got = ctl.cheapest_kept(plant, per, x, th, om, prev, held)
    assert got.tolist() == want.tolist()
    assert got[0] == -1 and (got >= 0).any()
    # the second pass was needed somewhere: a state whose cheapest rollout is lost and a dearer one kept
    cheapest = np.argsort(per, axis=1, kind="stable")[:, 0]
    assert np.any((got >= 0) & (got != cheapest))
    # the early stop of any_works gives the same answer as every braking action stepped to the end
    assert np.array_equal(ctl.brakes(plant, x, th, om, prev, held, any_works=True)[0], kept_all.ravel())


def test_the_braking_check_keeps_the_gait_episode_that_rollouts_lose_at_n_12():
    """Gait episode 1 of seed 1000 at n = 12 (docs/energy.md): rollout+greedy
    speeds the arm into the swing and leaves the range at step 17 (the angle
    past its upper limit at 5.5 rad/s); with the braking check it runs its 200
    steps."""
    steps = {}
    for spec in ("rollout+greedy:learned", "rollout+brake:learned"):
        ctl = load_tracking_controller(spec, n=12)
        ctl.reset()
        env = ERATrackVectorEnv(1, params=ctl.params, reference="gait", load="task", autoreset_mode="Disabled")
        obs, _ = env.reset(seed=1001)        # episode 1 of a batch reset with seed 1000
        for s in range(env.max_episode_steps):
            obs, _, term, trunc, info = env.step(ctl.act_batch(obs))
            if term[0] or trunc[0]:
                break
        steps[spec] = (s + 1, int(info["outcome"][0]))
    assert steps == {"rollout+greedy:learned": (18, int(Outcome.ANGLE_OUT_OF_RANGE)),
                     "rollout+brake:learned": (200, int(Outcome.TIMEOUT))}


def test_at_n_12_the_braking_check_keeps_every_held_out_gait_and_stair_episode():
    """The figures docs/energy.md quotes (seed 1000, 8 episodes a task with their
    load, n = 12): rollout+brake:learned 8/8 gait at 28.23 deg RMS and 8/8 stair
    (rollout+greedy:learned: 4/8 and 6/8)."""
    gait = run_energy("rollout+brake:learned", "gait", n=12, episodes=8, seed=1000, timing_calls=0)
    stair = run_energy("rollout+brake:learned", "stair", n=12, episodes=8, seed=1000, timing_calls=0)
    assert gait.completed == 8 and stair.completed == 8
    assert gait.rms_error_deg == pytest.approx(28.23, abs=0.5) and stair.cost == pytest.approx(0.439, abs=0.05)
    assert gait.residual_j < 1e-4 and stair.residual_j < 1e-4


@pytest.mark.parametrize("kw, match", [
    ({"depth": 0}, "depth"), ({"depth": 6}, "depth"), ({"depth": True}, "depth"), ({"depth": 2.0}, "depth"),
    ({"margin_weight": float("nan")}, "margin_weight"), ({"margin_weight": -1.0}, "margin_weight"),
    ({"store_weight": float("inf")}, "store_weight"), ({"store_weight": 1e308}, "store_weight"),
    ({"greedy_root": 1}, "greedy_root"), ({"greedy_root": "yes"}, "greedy_root"),
    ({"greedy_root": None}, "greedy_root"),
    ({"stop_steps": -1}, "stop_steps"), ({"stop_steps": 101}, "stop_steps"), ({"stop_steps": True}, "stop_steps"),
    ({"stop_steps": 8.0}, "stop_steps"), ({"stop_steps": None}, "stop_steps"), ({"stop_steps": 2**70}, "stop_steps"),
])
def test_bad_rollout_settings_are_refused_with_their_name(kw, match):
    with pytest.raises(ValueError, match=match):
        TrackRollout(load_tracking_controller("learned", n=5), **kw)


def test_rollout_refuses_a_base_that_is_not_a_learned_controller():
    with pytest.raises(ValueError, match="learned tracking controller"):
        TrackRollout(load_tracking_controller("beam", n=5))


def test_rollout_specs_load_and_bad_ones_are_one_clear_error():
    from era_controller.artifacts import pretrained_dir
    import os
    ctl = load_tracking_controller("rollout:learned", n=5)
    assert isinstance(ctl, TrackRollout) and isinstance(ctl.base, TrackLearned) and ctl.depth == 4
    path = load_tracking_controller("rollout:" + os.path.join(pretrained_dir(), "track_n5"), n=5)
    assert isinstance(path, TrackRollout)
    assert tracking_spec("rollout:learned") == "rollout:learned"
    greedy = load_tracking_controller("rollout+greedy:learned", n=5)
    assert isinstance(greedy, TrackRollout) and greedy.greedy_root and not ctl.greedy_root
    assert greedy.name == "rollout+greedy" and isinstance(greedy.base, TrackLearned)
    assert tracking_spec("rollout+greedy:learned") == "rollout+greedy:learned"
    assert build_policy("rollout+greedy:learned", "", 0, 5, None, task="track").greedy_root
    brake = build_policy("rollout+brake:learned", "", 0, 5, None, task="track")
    assert brake.greedy_root and brake.stop_steps == 8 and tracking_spec("rollout+brake:learned")
    for bad in ("rollout:", "rollout:beam", "rollout:rollout:learned", "rollout:/no/such/artifact",
                "rollout:learned:3", "rollout+greedy:", "rollout+greedy:greedy", "rollout+greedy:rollout:learned",
                "rollout:rollout+greedy:learned", "rollout+greedy:/no/such/artifact", "rollout+brake:",
                "rollout+brake:beam", "rollout+brake:rollout:learned", "rollout:rollout+brake:learned"):
        with pytest.raises(argparse.ArgumentTypeError):
            tracking_spec(bad)
        with pytest.raises(ValueError):
            load_tracking_controller(bad, n=5)
        with pytest.raises(PolicySpecError):
            build_policy(bad, "", 0, 5, None, task="track")
    # a path that is not there is said to be missing, not answered with the list of names
    for bad, words in (("/no/such/art", "no era-hybrid artifact at '/no/such/art'"),
                       ("rollout:/no/such/art", "no era-hybrid artifact at '/no/such/art'"),
                       (os.path.abspath(__file__), "test_track_rollout.py' is not an era-hybrid artifact"),
                       # a name with an artifact's suffix, not on disk: refused by the check, not at the load
                       ("no_such_art.json", "no era-hybrid artifact at 'no_such_art.json'"),
                       ("rollout+brake:no_such_art.safetensors", "no era-hybrid artifact at 'no_such_art.safetensors'"),
                       ("nosuch", "one of beam, greedy")):
        with pytest.raises(argparse.ArgumentTypeError, match=words):
            tracking_spec(bad)
        # policy_node's task:=track says the same (a new user got the list of specs for a missing path)
        with pytest.raises(PolicySpecError, match=words) as got:
            build_policy(bad, "", 0, 5, None, task="track")
        assert "motor-only" not in str(got.value)        # what the node runs, less the other plant's baseline
    with pytest.raises(ValueError, match="no learned tracking controller shipped"):
        load_tracking_controller("rollout:learned", n=3)
    # the loader says why too (it said only what rollout: takes)
    with pytest.raises(ValueError, match="no era-hybrid artifact at 'no_such_art.json' \\(no such file\\)"):
        load_tracking_controller("rollout:no_such_art.json", n=5)
    goal = os.path.join(pretrained_dir(), "n5")            # a goal-task artifact
    with pytest.raises(PolicySpecError, match="cannot load"):
        build_policy("rollout:" + goal, "", 0, 5, None, task="track")
    assert isinstance(build_policy("rollout:learned", "", 0, 5, None, task="track"), TrackRollout)
