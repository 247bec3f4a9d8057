"""Stable-Baselines3 on the batched env, MaskablePPO's masks, and SB3 models as artifacts."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="stable-baselines3 is in requirements.lock: run make setup")

from era_sim.env import ERAEnv, ERAVectorEnv  # noqa: E402
from era_sim.layout import observation_layout  # noqa: E402
from era_sim.model import ERAModel, Outcome  # noqa: E402
from era_controller.sb3 import SB3VecEnv, import_sb3  # noqa: E402


def test_the_adapter_is_an_sb3_vecenv_with_terminal_observations_and_time_limits():
    from stable_baselines3.common.vec_env import VecEnv

    env = SB3VecEnv(num_envs=4, n=3, max_episode_steps=5, seed=0)
    assert isinstance(env, VecEnv) and env.num_envs == 4
    obs = env.reset()
    assert obs.shape == (4, observation_layout(3).width) and obs.dtype == np.float32
    seen_timeout = False
    for _ in range(12):
        obs, reward, done, infos = env.step(np.full(4, 3))
        assert reward.shape == (4,) and done.shape == (4,)
        for i in np.flatnonzero(done):
            assert infos[i]["terminal_observation"].shape == obs.shape[1:]
            assert infos[i]["TimeLimit.truncated"] == (infos[i]["outcome"] == Outcome.TIMEOUT)
            seen_timeout |= infos[i]["TimeLimit.truncated"]
    assert seen_timeout
    # the same seeded arms as the plain vector env
    again = SB3VecEnv(num_envs=4, n=3, seed=7).reset()
    ref, _ = ERAVectorEnv(num_envs=4, n=3).reset(seed=7)
    np.testing.assert_array_equal(again, ref.astype(np.float32))


def test_action_masks_leave_out_exactly_the_actions_that_fail_next_step():
    env = ERAEnv(n=3)
    model = ERAModel(n=3)
    for seed in range(5):
        env.reset(seed=seed)
        mask = env.action_masks()
        s = env.state
        res = model.step_all_actions(s["spring_displacement"], s["angle"], s["velocity"], s["goal"])
        fails = np.isin(res.outcome, [Outcome.ANGLE_OUT_OF_RANGE, Outcome.SPRING_OUT_OF_RANGE])
        expected = ~fails if not fails.all() else np.ones_like(fails)
        np.testing.assert_array_equal(mask, expected)
    venv = SB3VecEnv(num_envs=3, n=3, seed=0)
    venv.reset()
    masks = np.stack(venv.env_method("action_masks"))
    assert masks.shape == (3, 8) and masks.any(axis=1).all()


def test_ppo_and_maskable_ppo_train_on_the_batched_env():
    from sb3_contrib import MaskablePPO
    from stable_baselines3 import PPO

    for cls in (PPO, MaskablePPO):
        env = SB3VecEnv(num_envs=8, n=3, seed=0)
        model = cls("MlpPolicy", env, n_steps=64, batch_size=128, n_epochs=1, seed=0, device="cpu")
        model.learn(total_timesteps=1024)
        assert model.num_timesteps >= 1024


@pytest.mark.parametrize("algo", ["dqn", "ppo", "maskable"])
def test_an_imported_sb3_model_acts_as_sb3_does_and_loads_without_sb3(algo, tmp_path, capsys):
    from stable_baselines3 import DQN, PPO

    from era_controller.policies import load_policy

    env = SB3VecEnv(num_envs=4, n=3, seed=0)
    if algo == "dqn":
        model = DQN("MlpPolicy", env, learning_starts=50, buffer_size=1000, seed=0, device="cpu")
    elif algo == "ppo":
        model = PPO("MlpPolicy", env, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    else:
        from sb3_contrib import MaskablePPO

        model = MaskablePPO("MlpPolicy", env, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=256)
    zip_path = str(tmp_path / f"{algo}.zip")
    model.save(zip_path)
    prefix = import_sb3(zip_path, str(tmp_path / "art"))
    policy = load_policy(str(tmp_path / "art"), n=3)
    rng = np.random.default_rng(0)
    obs = np.stack([ERAVectorEnv(num_envs=64, n=3).reset(seed=int(rng.integers(1 << 30)))[0] for _ in range(2)])
    obs = obs.reshape(-1, obs.shape[-1])
    expected, _ = model.predict(obs.astype(np.float32), deterministic=True)   # (MaskablePPO: no masks)
    np.testing.assert_array_equal(policy.act_batch(obs), expected)
    assert prefix.endswith("policy")
    # the command line: era import-sb3, then era eval on the artifact
    from era_controller.cli import main

    assert main(["import-sb3", zip_path, "--out", str(tmp_path / "cli")]) == 0
    assert main(["eval", "--policy", str(tmp_path / "cli"), "--n", "3", "--episodes", "5", "--json"]) == 0
    # and the peers table takes the artifact as a row of its own, scored as era eval scores it
    import json
    from era_controller.evaluate import evaluate_policy
    capsys.readouterr()
    assert main(["peers", "table", str(tmp_path / "cli"), "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert row["method"] == "era-sb3:" + {"dqn": "dqn", "ppo": "ppo", "maskable": "ppo"}[algo]
    assert row["train_env_steps"] == model.num_timesteps and row["n"] == 3
    assert row["mean_return"] == pytest.approx(evaluate_policy(policy, 100, 0).mean_return, abs=1e-9)


def test_import_refuses_what_is_not_an_sb3_model(tmp_path):
    from era_controller.artifacts import CheckpointError

    bad = tmp_path / "x.zip"
    bad.write_bytes(b"PK\x03\x04 not really")
    with pytest.raises(CheckpointError, match="not a Stable-Baselines3"):
        import_sb3(str(bad), str(tmp_path / "out"))
    with pytest.raises(CheckpointError, match="no such file"):
        import_sb3(str(tmp_path / "missing.zip"), str(tmp_path / "out"))


class _AsSB3:
    """A project policy with SB3's predict() signature (what evaluate_policy calls)."""

    def __init__(self, policy):
        self.policy = policy

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return self.policy.act_batch(np.asarray(obs, dtype=np.float64)), state


@pytest.mark.parametrize("seed", [0, 7])
def test_sb3_evaluate_policy_on_the_report_starts_scores_what_era_eval_scores(seed):
    """The issue: SB3's evaluate_policy gave greedy 62.7 where era eval gave
    11.1 (different start distributions). With starts="report" and the
    protocol's seed they are the same episodes, so the same returns."""
    import gymnasium as gym
    from stable_baselines3.common.evaluation import evaluate_policy as sb3_evaluate
    from stable_baselines3.common.vec_env import DummyVecEnv
    import era_sim  # noqa: F401 - registers the env
    from era_controller.evaluate import evaluate_policy, run_episodes
    from era_controller.policies import load_policy
    from era_sim.model import report_test_starts

    pol = load_policy("greedy", n=3)
    episodes = 12
    ours = evaluate_policy(pol, episodes=episodes, seed=seed)
    from stable_baselines3.common.monitor import Monitor
    venv = DummyVecEnv([lambda: Monitor(gym.make("era_sim/ERA-v0", n=3, starts="report", report_seed=seed))])
    rewards, lengths = sb3_evaluate(_AsSB3(pol), venv, n_eval_episodes=episodes, deterministic=True,
                                    return_episode_rewards=True)
    theta, omega, goal = report_test_starts(episodes, seed, pol.params)
    ret, steps, _ = run_episodes(pol, theta, omega, goal, pol.params)
    # Monitor rounds each return to 6 decimals; otherwise the very same episodes
    assert rewards == pytest.approx(list(ret), abs=1e-6)
    assert lengths == list(steps)
    assert np.mean(rewards) == pytest.approx(ours.mean_return, abs=1e-6)


def test_report_starts_restart_with_a_seed_and_run_in_order_in_the_vector_env():
    from era_sim.model import report_test_starts

    theta, omega, goal = report_test_starts(6, 3)
    env = ERAEnv(n=3, starts="report", report_seed=5)
    env.reset(seed=3)                               # a seed restarts the protocol with that seed
    got = [env.state["angle"]]
    for _ in range(2):
        env.reset()
        got.append(env.state["angle"])
    assert got == list(theta[:3]) and env.state["clutches"] == 0
    assert env.state["goal"] == goal[2] and env.state["velocity"] == omega[2]
    # options still override a report start
    env.reset(options={"goal": 0.1})
    assert env.state["goal"] == 0.1 and env.state["angle"] == theta[3]
    venv = ERAVectorEnv(2, n=3, starts="report", autoreset_mode="Disabled")
    venv.reset(seed=3)
    assert list(venv._theta) == list(theta[:2])
    venv.reset(options={"reset_mask": np.array([False, True])})
    assert venv._theta[1] == theta[2] and venv._theta[0] == theta[0]
    with pytest.raises(ValueError, match="starts must be one of"):
        ERAEnv(n=3, starts="test")
