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
def test_an_imported_sb3_model_acts_as_sb3_does_and_loads_without_sb3(algo, tmp_path):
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


def test_import_refuses_what_is_not_an_sb3_model(tmp_path):
    from era_controller.artifacts import CheckpointError

    bad = tmp_path / "x.zip"
    bad.write_bytes(b"PK\x03\x04 not really")
    with pytest.raises(CheckpointError, match="not a Stable-Baselines3"):
        import_sb3(str(bad), str(tmp_path / "out"))
    with pytest.raises(CheckpointError, match="no such file"):
        import_sb3(str(tmp_path / "missing.zip"), str(tmp_path / "out"))
