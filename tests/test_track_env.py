"""The tracking task: references, loads, era_sim/ERA-track-v0 and its batched and discrete forms."""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import gymnasium as gym

import era_sim  # noqa: F401 - registers the envs
from era_sim.model import Outcome
from era_sim.params import load_params
from era_sim.tasks import LOAD_KINDS, REFERENCE_KINDS, cycle_phase, draw_tasks, min_jerk
from era_sim.track_env import TRACK_INFO_KEYS, DiscreteMotor, ERATrackEnv, ERATrackVectorEnv


def test_tasks_drawn_together_equal_tasks_drawn_alone_and_stay_in_range():
    p = load_params(5)
    rngs = lambda: [np.random.default_rng(s) for s in range(40)]  # noqa: E731
    together = draw_tasks(p, rngs(), 200)
    for j, g in enumerate(rngs()[:5]):
        alone = draw_tasks(p, [g], 200)
        assert np.array_equal(alone.reference[0], together.reference[j])
        assert alone.kind[0] == together.kind[j] and alone.load_constant[0] == together.load_constant[j]
    assert set(together.kind.tolist()) == set(range(len(REFERENCE_KINDS)))       # mixed draws every kind
    assert np.all(together.reference >= p.angle_min) and np.all(together.reference <= p.angle_max)
    # no jumps: a level change (up to 1.4 rad) is spread over its minimum-jerk transition
    assert np.abs(np.diff(together.reference, axis=1)).max() < 0.6


def test_min_jerk_starts_and_ends_at_rest():
    s = np.linspace(0, 1, 1001)
    y = min_jerk(s)
    assert y[0] == 0.0 and y[-1] == 1.0 and np.all(np.diff(y) >= 0)
    v = np.gradient(y, s)
    assert abs(v[0]) < 1e-3 and abs(v[-1]) < 1e-3


def test_the_stair_load_does_work_on_a_descending_arm_so_the_actuator_net_work_is_negative():
    """Over a stair cycle, the load pushes the arm down while it descends."""
    p = load_params(5)
    t = draw_tasks(p, [np.random.default_rng(0)], 400, reference="stair", load="task")
    assert LOAD_KINDS[t.load_kind[0]] == "stair"
    times = np.arange(400) / p.control_rate_hz
    ref = t.reference[0, :400]
    tau = t.load_at(np.broadcast_to(times, (1, 400)))[0]
    work = float(np.sum(tau[:-1] * np.diff(ref)))         # the load's work along the reference
    assert work > 0.0
    g = draw_tasks(p, [np.random.default_rng(0)], 400, reference="gait", load="task")
    assert LOAD_KINDS[g.load_kind[0]] == "gait" and np.abs(g.load_at(np.broadcast_to(times, (1, 400)))).max() > 1.0
    n = draw_tasks(p, [np.random.default_rng(0)], 10, reference="sine", load="task")
    assert LOAD_KINDS[n.load_kind[0]] == "none" and np.all(n.load_at(np.broadcast_to(times, (1, 400))) == 0.0)


def test_gymnasium_and_sb3_checkers_pass():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*(infinity|Box observation space).*")
        check_env(ERATrackEnv(n=3))
        check_env(DiscreteMotor(ERATrackEnv(n=3), levels=5))
        sb3_check(DiscreteMotor(ERATrackEnv(n=3), levels=5), warn=True)


def _act(rng, n, B):
    return rng.integers(0, 1 << n, B), rng.uniform(-1, 1, (B, 1)).astype(np.float32)


def test_the_vector_env_equals_single_envs_step_for_step():
    B, n = 4, 3
    venv = ERATrackVectorEnv(B, n=n, max_episode_steps=30)
    envs = [ERATrackEnv(n=n, max_episode_steps=30) for _ in range(B)]
    vo, _ = venv.reset(seed=10)
    so = np.stack([e.reset(seed=10 + i)[0] for i, e in enumerate(envs)])
    assert np.array_equal(vo, so)
    rng = np.random.default_rng(0)
    done = np.zeros(B, dtype=bool)
    for _ in range(40):
        a, m = _act(rng, n, B)
        vo, vr, vt, vtr, vi = venv.step((a, m))
        for i, e in enumerate(envs):
            if done[i]:
                o, _ = e.reset()
                assert np.array_equal(vo[i], o) and vr[i] == 0.0
                continue
            o, r, t, tr, info = e.step((int(a[i]), m[i]))
            assert np.array_equal(vo[i], o) and vr[i] == r and vt[i] == t and vtr[i] == tr
            assert vi["electrical"][i] == info["electrical"] and vi["outcome"][i] == info["outcome"]
        done = vt | vtr
    assert set(TRACK_INFO_KEYS) <= set(vi)


def test_gymnasium_make_truncates_at_the_registered_length():
    """Under gymnasium.make its TimeLimit ends the episode at 200 steps, as truncation
    (greedy keeps a sine in range: the time limit, not a failure, ends it)."""
    from era_controller.tracking import load_tracking_controller

    env = gym.make("era_sim/ERA-track-v0", n=5, reference="sine", load="none")
    assert env.spec.max_episode_steps == load_params(5).plant.tracking.episode_steps == 200
    ctl = load_tracking_controller("greedy", n=5)
    obs, _ = env.reset(seed=0)
    steps = 0
    while True:
        a, m = ctl.act(obs)
        obs, r, term, trunc, info = env.step((a, np.array([m], np.float32)))
        steps += 1
        if term or trunc:
            break
    assert (steps, term, trunc) == (200, False, True)


def test_a_refused_option_leaves_the_vector_env_and_its_generators_as_they_were():
    a, b = ERATrackVectorEnv(3, n=3), ERATrackVectorEnv(3, n=3)
    a.reset(seed=4)
    b.reset(seed=4)
    for bad in ({"typo": 1}, {"reference_trajectory": [9.0]}, {"load_torque": 1.0}, "x"):
        with pytest.raises(ValueError):
            a.reset(seed=99, options=bad)
    oa, _ = a.reset()
    ob, _ = b.reset()
    assert np.array_equal(oa, ob)


def test_a_given_reference_trajectory_is_followed_and_bad_options_leave_the_env_as_it_was():
    env = ERATrackEnv(n=5)
    traj = np.linspace(-0.2, 0.1, 50)
    obs, info = env.reset(seed=0, options={"reference_trajectory": traj, "load_torque": 1.0})
    assert info["reference"] == traj[0] and env.state["angle"] == traj[0]
    assert np.array_equal(obs[-6:], traj[:6])
    before = env.state
    for bad in [{"reference_trajectory": [math.nan]}, {"reference_trajectory": [10.0]},
                {"reference_trajectory": []}, {"reference_trajectory": "abc"},
                {"reference_trajectory": [0.0], "load_torque": math.inf}, {"load_torque": 1.0},
                {"typo": 1}, {"reference_trajectory": [[0.0, 0.1]]}]:
        with pytest.raises(ValueError):
            env.reset(options=bad)
        assert env.state["angle"] == before["angle"] and env.state["steps"] == before["steps"]
    for bad in [(32, [0.0]), (0, [1.5]), (0, [math.nan]), 3, (0.5, [0.0]), ("a", [0.0]), (0, [0.0, 0.0])]:
        with pytest.raises(ValueError):
            env.step(bad)
    with pytest.raises(ValueError, match="reference must be one of"):
        ERATrackEnv(n=5, reference="zigzag")
    with pytest.raises(ValueError, match="load must be one of"):
        ERATrackEnv(n=5, load="wind")


def test_the_reward_is_tracking_error_plus_weighted_electrical_energy():
    env = ERATrackEnv(n=5, reference="gait")
    env.reset(seed=3)
    w = load_params(5).plant.tracking.energy_weight
    _, r, term, _, info = env.step((0, np.array([0.8], np.float32)))
    assert not term and info["electrical"] > 0
    assert r == pytest.approx(-(info["tracking_error"] ** 2) - w * info["electrical"], rel=1e-12)
    assert info["outcome"] == Outcome.RUNNING


def test_discrete_motor_maps_one_integer_to_clutches_and_a_level():
    env = DiscreteMotor(ERATrackEnv(n=3), levels=5)
    assert env.action_space.n == 8 * 5
    a, m = env.action(8 * 4 + 6)
    assert a == 6 and m[0] == 1.0
    assert env.action(8 * 2 + 1)[1][0] == 0.0          # the middle level: motor off
    with pytest.raises(ValueError):
        env.action(40)
    with pytest.raises(ValueError):
        DiscreteMotor(ERATrackEnv(n=3), levels=1)


def test_sb3_ppo_trains_a_few_steps_on_the_discrete_tracking_env():
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env(lambda: DiscreteMotor(ERATrackEnv(n=3)), n_envs=2, seed=0)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(256)
    assert model.num_timesteps >= 256


def test_load_at_takes_a_time_or_a_time_row_shared_by_every_arm():
    p = load_params(5)
    t = draw_tasks(p, [np.random.default_rng(i) for i in range(3)], 40, reference="mixed", load="gait")
    assert np.all(t.load_at(0.1) != 0.0)                    # every arm carries the gait load
    np.testing.assert_array_equal(t.load_at(0.37), t.load_at(np.full(3, 0.37)))
    row = np.array([[0.0, 0.01, 0.02]])
    np.testing.assert_array_equal(t.load_at(row), t.load_at(np.repeat(row, 3, axis=0)))
    assert t.load_at(row).shape == (3, 3)


def test_cycle_phase_is_np_mod_1_bit_for_bit():
    """The phases of the periodic references and loads: x - floor(x) in place of
    np.mod(x, 1.0), equal to the last bit (the sign of zero included) on
    negative, tiny, huge, integral and the task's own arguments."""
    rng = np.random.default_rng(0)
    tiny = np.finfo(np.float64).tiny
    x = np.concatenate([rng.uniform(-50, 50, 100_000), rng.uniform(0, 40, 100_000) / 1.1 + rng.random(100_000),
                        np.ldexp(rng.uniform(-1, 1, 20_000), rng.integers(-1074, 60, 20_000)),
                        np.arange(-20, 21, dtype=np.float64), np.nextafter(np.arange(-5.0, 6.0), np.inf),
                        np.nextafter(np.arange(-5.0, 6.0), -np.inf), [0.0, -0.0, tiny, -tiny, 5e-324, -5e-324,
                                                                     1e300, -1e300, 0.5, -0.5, 2.0 ** 52 + 1]])
    got, want = cycle_phase(x), np.mod(x, 1.0)
    assert np.array_equal(got.view(np.int64), want.view(np.int64))


def test_reference_window_equals_references_at_inside_and_past_the_end():
    p = load_params(5)
    t = draw_tasks(p, [np.random.default_rng(i) for i in range(6)], 30)
    T = t.reference.shape[1]
    for k in (np.zeros(6, dtype=np.int64), np.array([0, 3, 9, T - 6, 17, 2]), np.array([T - 1, T + 4, 0, T - 3, 5, 1])):
        np.testing.assert_array_equal(t.window(k, 6), t.references_at(k[:, None] + np.arange(6)[None, :]))
        assert t.window(k, 6).shape == (6, 6)


def test_load_at_offsets_is_load_at_of_the_same_times():
    p = load_params(5)
    t = draw_tasks(p, [np.random.default_rng(i) for i in range(64)], 40, reference="mixed", load="task")
    assert set(t.load_kind.tolist()) >= {LOAD_KINDS.index("gait"), LOAD_KINDS.index("stair"), 0}
    t0 = np.random.default_rng(1).integers(0, 200, 64) / 20.0
    for off in (np.arange(5) * 0.01, np.arange(11) * 0.005):
        got = t.load_at_offsets(t0, off)
        assert got.shape == (64, len(off))
        assert np.array_equal(got, t.load_at(t0[:, None] + off[None, :]))
