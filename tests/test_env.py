import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import era_sim  # noqa: F401  (registers era_sim/ERA-v0)
from era_sim.env import AutoresetMode, ERAEnv, ERAVectorEnv
from era_sim.model import Outcome
from era_sim.params import load_params


@pytest.mark.parametrize("n", [1, 3, 10])
def test_check_env(n):
    env = gym.make("era_sim/ERA-v0", n=n, render_mode="rgb_array").unwrapped
    assert isinstance(env, ERAEnv)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        check_env(env)
    msgs = [str(x.message) for x in w]
    # only the (intentional) infinite bounds of displacement/angle/velocity remain
    assert all("infinity" in m for m in msgs), msgs


def test_registered_make_and_make_vec():
    env = gym.make("era_sim/ERA-v0", n=3)
    obs, info = env.reset(seed=0)
    assert obs.shape == (9,) and env.action_space.n == 8
    assert info["outcome"] == Outcome.RUNNING
    venv = gym.make_vec("era_sim/ERA-v0", num_envs=4, n=3)
    assert isinstance(venv.unwrapped, ERAVectorEnv)
    o, _ = venv.reset(seed=0)
    assert o.shape == (4, 9)


def test_reset_options_exact():
    p = load_params(3)
    env = ERAEnv(n=3)
    obs, info = env.reset(seed=5, options={"goal": 0.2, "angle": -0.3, "velocity": 0.05, "clutches": 6})
    np.testing.assert_array_equal(obs, np.concatenate([[0, 1, 1], -p.r * -0.3, [-0.3, 0.05, 0.2]]))
    obs, _ = env.reset(options={"clutches": [1, 0, 1], "angle": 0.1})
    np.testing.assert_array_equal(obs[:3], [1, 0, 1])
    np.testing.assert_array_equal(obs[3:6], -p.r * 0.1)
    assert obs[6] == 0.1
    assert env.observation_space.contains(obs)
    # options left out come from the training distribution
    assert 0.4 * p.angle_min <= env.reset(options={"goal": 0.0})[0][6] <= 0.4 * p.angle_max


def test_reset_seed_reproducible_and_options_dont_shift_stream():
    env = ERAEnv(n=4)
    a, _ = env.reset(seed=9)
    b, _ = env.reset(seed=9)
    np.testing.assert_array_equal(a, b)
    c, _ = env.reset(seed=9, options={"goal": 0.1})
    np.testing.assert_array_equal(c[:-1], a[:-1])
    assert c[-1] == 0.1


@pytest.mark.parametrize("opts,pattern", [
    ({"clutches": [1, 0]}, "clutches"),
    ({"clutches": [1, 0, 2]}, "clutches"),
    ({"clutches": 8}, "clutches"),
    ({"angle": 2.0}, "angle"),
    ({"goal": float("nan")}, "goal"),
    ({"velocity": float("inf")}, "velocity"),
    ({"goal": "up"}, "goal"),
    ({"spring_displacement": [0.0, 0.0]}, "spring_displacement"),
    ({"bogus": 1}, "unknown reset option"),
])
def test_bad_options(opts, pattern):
    env = ERAEnv(n=3)
    with pytest.raises(ValueError, match=pattern):
        env.reset(seed=0, options=opts)


def test_step_terminal_and_truncation():
    p = load_params(3)
    env = ERAEnv(n=3, max_episode_steps=7)
    # spring 2 holds the arm horizontal (see test_model): stays put, never locks (goal far)
    x2 = (p.gravity * p.mass * p.length / p.r[2] - p.b[2]) / p.k[2]
    env.reset(seed=0, options={"angle": 0.0, "velocity": 0.0, "goal": 0.5, "clutches": 4,
                               "spring_displacement": [0.0, 0.0, x2]})
    for t in range(7):
        obs, r, term, trunc, info = env.step(4)
        assert not term
        assert r == pytest.approx(-(0.5 - 0.0) ** 2)
        assert trunc == (t == 6)
    assert info["outcome"] == Outcome.TIMEOUT and info["steps"] == 7
    for k in ("torque", "elastic_energy", "gravitational_energy", "kinetic_energy", "spring_work"):
        assert k in info
    # terminal: falling arm with everything locked
    env.reset(seed=0, options={"angle": p.angle_min + 0.01, "velocity": -1.0})
    obs, r, term, trunc, info = env.step(0)
    assert term and not trunc and r == -200.0 and info["outcome"] == Outcome.ANGLE_OUT_OF_RANGE
    assert env.observation_space.contains(obs)
    with pytest.raises(ValueError):
        env.step(8)


def test_render_rgb():
    env = ERAEnv(n=5, render_mode="rgb_array")
    env.reset(seed=0, options={"clutches": 0b10101})
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    env.reset(seed=0, options={"clutches": 0})
    assert not np.array_equal(img, env.render())  # clutch colours are drawn
    assert ERAEnv(n=2).render() is None


def _single_envs(B, n, seed):
    envs = [ERAEnv(n=n, max_episode_steps=12) for _ in range(B)]
    obs = [e.reset(seed=seed + i)[0] for i, e in enumerate(envs)]
    return envs, np.stack(obs)


@pytest.mark.parametrize("n", [2, 5])
def test_vector_equals_single_next_step(n):
    B = 7
    venv = ERAVectorEnv(num_envs=B, n=n, max_episode_steps=12)
    vobs, vinfo = venv.reset(seed=40)
    envs, sobs = _single_envs(B, n, 40)
    np.testing.assert_array_equal(vobs, sobs)
    rng = np.random.default_rng(0)
    need_reset = np.zeros(B, dtype=bool)
    resets = 0
    for _ in range(120):
        acts = rng.integers(0, 1 << n, B)
        vo, vr, vt, vtr, vi = venv.step(acts)
        for i, e in enumerate(envs):
            if need_reset[i]:
                o, info = e.reset()
                r, t, tr = 0.0, False, False
                resets += 1
            else:
                o, r, t, tr, info = e.step(int(acts[i]))
            np.testing.assert_array_equal(vo[i], o)
            assert vr[i] == r and vt[i] == t and vtr[i] == tr
            for k, v in info.items():
                assert vi[k][i] == v, k
            need_reset[i] = t or tr
    assert resets > 10


def test_vector_same_step():
    B, n = 5, 3
    venv = ERAVectorEnv(num_envs=B, n=n, max_episode_steps=12, autoreset_mode=AutoresetMode.SAME_STEP)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    vobs, _ = venv.reset(seed=3)
    envs, sobs = _single_envs(B, n, 3)
    np.testing.assert_array_equal(vobs, sobs)
    rng = np.random.default_rng(1)
    finals = 0
    for _ in range(80):
        acts = rng.integers(0, 1 << n, B)
        vo, vr, vt, vtr, vi = venv.step(acts)
        for i, e in enumerate(envs):
            o, r, t, tr, info = e.step(int(acts[i]))
            assert vr[i] == r and vt[i] == t and vtr[i] == tr
            if t or tr:
                finals += 1
                assert vi["_final_obs"][i]
                np.testing.assert_array_equal(vi["final_obs"][i], o)
                assert vi["final_info"]["outcome"][i] == info["outcome"]
                o, info = e.reset()
            else:
                assert not vi.get("_final_obs", np.zeros(B, bool))[i]
            np.testing.assert_array_equal(vo[i], o)
            assert vi["outcome"][i] == info["outcome"]
    assert finals > 5


def test_vector_reset_options_per_env():
    p = load_params(3)
    venv = ERAVectorEnv(num_envs=3, n=3)
    goals = np.array([0.1, -0.2, 0.3])
    obs, info = venv.reset(seed=0, options={"goal": goals, "angle": [0.0, 0.1, -0.1],
                                            "clutches": [0, 7, 5], "velocity": 0.0})
    np.testing.assert_array_equal(obs[:, -1], goals)
    np.testing.assert_array_equal(obs[:, 6], [0.0, 0.1, -0.1])
    np.testing.assert_array_equal(obs[:, 3:6], -p.r[None, :] * np.array([0.0, 0.1, -0.1])[:, None])
    np.testing.assert_array_equal(obs[:, :3], [[0, 0, 0], [1, 1, 1], [1, 0, 1]])
    assert np.all(obs[:, 7] == 0.0)
    obs2, _ = venv.reset(options={"reset_mask": [False, True, False], "goal": 0.05})
    np.testing.assert_array_equal(obs2[[0, 2]], obs[[0, 2]])
    assert obs2[1, -1] == 0.05
    with pytest.raises(ValueError):
        venv.reset(options={"goal": [0.1, 0.2]})
    with pytest.raises(ValueError):
        venv.step(np.array([0, 1]))


def test_fig3(tmp_path):
    from PIL import Image
    from era_sim.figures import torque_range, write_fig3
    a, mid, lo, hi = torque_range(load_params(5))
    assert len(a) == 32 and mid[0] == 0 and np.all(lo <= mid) and np.all(mid <= hi)
    p = load_params(5)
    assert mid[1] == pytest.approx(p.r[0] * p.b[0])
    out = write_fig3(str(tmp_path / "f.png"), n=5)
    assert Image.open(out).size[0] > 100


EXTREMES = [0.0, -0.0, 5e-324, 2.2e-309, 1e300, 1.7e308, float("inf"), float("-inf"), float("nan"), -1.0,
            10**400, True, "1", None, [], {}]


def test_env_actions_and_spring_displacement_refuse_the_extremes_by_name():
    from era_sim.env import ERAEnv, ERAVectorEnv

    env = ERAEnv(n=3)
    env.reset(seed=0)
    for bad in (float("inf"), float("nan"), 10**400, "1", None, [], {}, 8, -1, 2.5):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)
    venv = ERAVectorEnv(2, n=3)
    venv.reset(seed=0)
    for bad in ([float("inf")] * 2, [10**400] * 2, ["1", "1"], [8, 0], [0.5, 0]):
        with pytest.raises(ValueError, match="actions"):
            venv.step(bad)
    for value in EXTREMES:
        if value is None:   # None means "not given"
            continue
        for opt in ([value] * 3, value):
            if isinstance(opt, list) and type(value) is float and value == 0.0:
                env.check_options({"spring_displacement": opt})   # 0 is a valid displacement
                continue
            with pytest.raises(ValueError, match="spring_displacement"):
                env.check_options({"spring_displacement": opt})


def test_a_refused_reset_moves_neither_the_generator_nor_the_state():
    from era_sim.env import ERAEnv, ERAVectorEnv

    for make in (lambda: ERAEnv(n=3), lambda: ERAVectorEnv(3, n=3)):
        a, b = make(), make()
        a.reset(seed=5)
        b.reset(seed=5)
        before = {k: np.copy(v) for k, v in a.state.items()} if hasattr(a, "state") else None
        with pytest.raises(ValueError):
            a.reset(seed=99, options={"velocity": float("inf")})
        if before is not None:                                 # the state did not move
            assert all(np.array_equal(np.asarray(v), before[k]) for k, v in a.state.items())
        assert np.array_equal(a.reset()[0], b.reset()[0])     # nor did the generator


@pytest.mark.parametrize("limit", [None, 3, 200])
def test_gymnasium_time_limit_decides_the_episode_length(limit):
    """The registered limit is the YAML's 100; ``gymnasium.make(...,
    max_episode_steps=N)`` gives N-step episodes (not the env's own 100).
    From angle -0.5 under action 3 the n = 3 arm swings for more than 300
    steps without ending."""
    import gymnasium as gym

    from era_sim import ENV_ID
    from era_sim.model import Outcome

    env = gym.make(ENV_ID, n=3) if limit is None else gym.make(ENV_ID, n=3, max_episode_steps=limit)
    expected = 100 if limit is None else limit
    assert env.spec.max_episode_steps == expected
    env.reset(seed=0, options={"angle": -0.5, "velocity": 0.0, "goal": 0.7, "clutches": 3})
    for step in range(1, 301):
        _, _, term, trunc, info = env.step(3)
        if term or trunc:
            break
    assert (step, term, trunc) == (expected, False, True)
    assert info["outcome"] == Outcome.RUNNING  # the TimeLimit cut it, the arm was running
    env.close()


def test_the_env_made_directly_truncates_itself():
    from era_sim.model import Outcome

    env = ERAEnv(n=3, max_episode_steps=7)
    env.reset(seed=0, options={"angle": -0.5, "velocity": 0.0, "goal": 0.7, "clutches": 3})
    for step in range(1, 20):
        _, _, term, trunc, info = env.step(3)
        if term or trunc:
            break
    assert (step, trunc, info["outcome"]) == (7, True, Outcome.TIMEOUT)


def test_vector_env_disabled_autoreset_and_masked_reset_infos():
    """DISABLED: an ended env is not reset by the next step; the caller's
    masked reset resets only it, and the info masks say which were reset."""
    import gymnasium as gym

    from era_sim import ENV_ID

    venv = gym.make_vec(ENV_ID, num_envs=3, n=3, autoreset_mode=AutoresetMode.DISABLED)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.DISABLED
    venv.reset(seed=0, options={"angle": np.array([-0.5, -0.5, 0.0]), "velocity": 0.0, "goal": 0.7,
                                "clutches": np.array([3, 3, 7])})
    for _ in range(10):   # env 2 (all clutches from angle 0) leaves the range at step 7; 0 and 1 swing on
        _, _, term, trunc, info = venv.step(np.array([3, 3, 7]))
        if term[2]:
            break
    assert term.tolist() == [False, False, True]
    _, _, term2, _, info2 = venv.step(np.array([3, 3, 7]))
    assert info2["steps"][2] == info["steps"][2] + 1   # not reset behind the caller's back
    mask = np.array([False, False, True])
    _, rinfo = venv.reset(options={"reset_mask": mask})
    assert rinfo["_outcome"].tolist() == mask.tolist() and rinfo["steps"][2] == 0
    _, _, _, _, info3 = venv.step(np.array([3, 3, 7]))
    assert info3["steps"].tolist() == [info2["steps"][0] + 1, info2["steps"][1] + 1, 1]


@pytest.mark.parametrize("n", [3, 10])
def test_the_one_arm_in_python_floats_steps_as_the_batched_model_bit_for_bit(n):
    """ERAEnv's arm lives in Python floats (begin/advance, what ArmSession
    steps with; reset/step are built on them): each observation, reward and
    outcome is the batched ERAModel.step's on the same state, byte for byte
    (the sign of a zero included), episode after episode, gymnasium.make's
    env (its TimeLimit truncating) as the plain one."""
    for env in (ERAEnv(n=n, max_episode_steps=15), gym.make("era_sim/ERA-v0", n=n, max_episode_steps=15)):
        e = env.unwrapped
        m = e.model
        rng = np.random.default_rng(n)
        ends = truncations = 0
        for episode in range(8):
            obs, _ = env.reset(seed=100 + episode if episode % 2 == 0 else None)
            s = e.state
            x, th, om, g = (np.array([s["spring_displacement"]]), np.array([s["angle"]]),
                            np.array([s["velocity"]]), np.array([s["goal"]]))
            assert obs.tobytes() == m.observation(m.action_bits[[s["clutches"]]], x, th, om, g)[0].tobytes()
            done = False
            while not done:
                act = int(rng.integers(0, 1 << n))
                obs, reward, term, trunc, info = env.step(act)
                ref = m.step(x, th, om, g, np.array([act]))
                x, th, om = ref.x, ref.theta, ref.omega
                want = m.observation(m.action_bits[[act]], x, th, om, g)[0]
                assert obs.tobytes() == want.tobytes() and np.float64(reward).tobytes() == ref.reward[0].tobytes()
                assert term == bool(ref.outcome[0] != Outcome.RUNNING)
                if not trunc:
                    assert info["outcome"] == int(ref.outcome[0])
                assert e.state["spring_displacement"].tobytes() == x[0].tobytes()
                done = term or trunc
                truncations += trunc
            ends += 1
        assert ends == 8 and truncations > 0


def test_advance_hands_its_state_as_a_tuple_and_begin_as_reset():
    """begin/advance return the observation reset/step would, as a tuple of floats."""
    a, b = ERAEnv(n=4), ERAEnv(n=4)
    obs, _ = a.reset(seed=3)
    values = b.begin(seed=3)
    assert type(values) is tuple and np.array(values).tobytes() == obs.tobytes()
    adv = b.advance(5)
    obs, reward, term, trunc, info = a.step(5)
    assert type(adv.observation) is tuple and np.array(adv.observation).tobytes() == obs.tobytes()
    assert (adv.result.reward, adv.terminated, adv.truncated, adv.outcome) == (reward, term, trunc, info["outcome"])


def test_a_plain_training_reset_is_the_general_one():
    """begin without options (the scalar start) and with options that change
    nothing (the general path through _draw_starts): the same start, the same
    generator after, reset for reset."""
    a, b = ERAEnv(n=5), ERAEnv(n=5)
    for k in range(40):
        seed = 7 if k == 0 else None
        assert a.begin(seed=seed) == b.begin(seed=seed, options={"goal": None})
        assert (a._c, a._xs, a._th, a._om, a._goal_f) == (b._c, b._xs, b._th, b._om, b._goal_f)
        assert type(a._c) is int and all(type(v) is float for v in a._xs)
    assert a.np_random.random() == b.np_random.random()


@pytest.mark.parametrize("bad", [-5, -1, True, 1.5, "10", 10**400, 2 * 10**9])
def test_a_bad_max_episode_steps_is_refused_by_every_env(bad):
    """Found by a new user: -5 was taken and every episode ended after one step;
    0 and None are the YAML's (documented), anything else in range is its own."""
    from era_sim.track_env import ERATrackEnv, ERATrackVectorEnv

    for make in (ERAEnv, ERATrackEnv, lambda **kw: ERAVectorEnv(2, **kw), lambda **kw: ERATrackVectorEnv(2, **kw)):
        with pytest.raises(ValueError, match="max_episode_steps: expected a whole number within"):
            make(max_episode_steps=bad)
        assert make(max_episode_steps=0).max_episode_steps == make(max_episode_steps=None).max_episode_steps
        assert make(max_episode_steps=7).max_episode_steps == 7


def test_era_sim_submodules_are_attributes_without_importing_ros():
    """Found by a new user: ``import era_sim; era_sim.env.ERAEnv`` raised
    AttributeError until something else had imported era_sim.env."""
    import subprocess
    import sys

    code = ("import sys, era_sim\n"
            "assert 'era_sim.env' not in sys.modules\n"          # lazy: not imported by import era_sim
            "for name in era_sim.LAZY_SUBMODULES:\n"
            "    assert getattr(era_sim, name).__name__ == 'era_sim.' + name\n"
            "assert era_sim.env.ERAEnv and era_sim.track_env.ERATrackEnv\n"
            "assert 'rclpy' not in sys.modules and 'torch' not in sys.modules, 'a submodule pulled ROS or torch'\n"
            "try:\n    era_sim.nosuch\nexcept AttributeError as e:\n    print('REFUSED', e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "REFUSED module 'era_sim' has no attribute 'nosuch'"
