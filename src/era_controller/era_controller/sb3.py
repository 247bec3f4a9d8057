"""Stable-Baselines3 on the batched ERA env, and SB3 models into the artifact format.

    from era_controller.sb3 import SB3VecEnv
    from stable_baselines3 import PPO

    env = SB3VecEnv(num_envs=16, n=3, seed=0)
    model = PPO("MlpPolicy", env, seed=0).learn(20_000)
    model.save("ppo_era")
    # era import-sb3 ppo_era.zip --out runs/ppo_era ; era eval --policy runs/ppo_era

- :class:`SB3VecEnv`: SB3's ``VecEnv`` over :class:`era_sim.env.ERAVectorEnv`
  (every arm in one numpy call), instead of SB3 wrapping single envs one by
  one; done envs are reset in the same step, their last observation in
  ``infos[i]["terminal_observation"]`` and ``infos[i]["TimeLimit.truncated"]``
  set for time-outs, as SB3 expects.
- ``action_masks()`` (``env_method("action_masks")``, what sb3-contrib's
  MaskablePPO asks for): per arm, the clutch actions that do not end the
  episode by leaving the angle or spring range in the next step (all
  actions when every one would).
- :func:`import_sb3`: an SB3 DQN, PPO or MaskablePPO ``MlpPolicy`` zip
  (the imported policy takes the argmax of all actions' scores: masks are
  not applied at act time) to an ``era-sb3``
  artifact (safetensors + JSON, :mod:`era_controller.sb3_artifact`). It
  unpickles the zip (SB3's format): run it only on models you trust. It is
  the one step that does; loading the artifact never unpickles.

This module imports Stable-Baselines3; nothing else in the project does.
"""

from __future__ import annotations

import os
from typing import List, Optional

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from era_sim.env import AutoresetMode, ERAVectorEnv

from .sb3_artifact import save_sb3_artifact


class SB3VecEnv(VecEnv):
    """SB3's VecEnv interface over one :class:`ERAVectorEnv` (see the module doc)."""

    def __init__(self, num_envs: int = 8, n: int = 5, params_file=None, max_episode_steps: Optional[int] = None,
                 seed: Optional[int] = None):
        from gymnasium import spaces

        self.venv = ERAVectorEnv(num_envs=num_envs, n=n, params_file=params_file,
                                 max_episode_steps=max_episode_steps, autoreset_mode=AutoresetMode.SAME_STEP)
        box = self.venv.single_observation_space
        # float32, as the observations SB3 gets (its policies compute in float32)
        obs_space = spaces.Box(box.low.astype(np.float32), box.high.astype(np.float32), dtype=np.float32)
        super().__init__(num_envs, obs_space, self.venv.single_action_space)
        self.n = self.venv.n
        self._actions = None
        self._first_seed = seed

    # ------------------------------------------------------------------ VecEnv
    def reset(self) -> np.ndarray:
        seeds = [s for s in self._seeds if s is not None] if self._seeds else []
        seed = seeds if len(seeds) == self.num_envs else self._first_seed
        self._first_seed = None
        obs, _ = self.venv.reset(seed=seed)
        self._reset_seeds()
        self._reset_options()
        return obs.astype(np.float32)

    def step_async(self, actions) -> None:
        self._actions = np.asarray(actions).reshape(self.num_envs).astype(np.int64)

    def step_wait(self):
        obs, reward, terminated, truncated, info = self.venv.step(self._actions)
        done = terminated | truncated
        infos: List[dict] = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(done):
            infos[i]["terminal_observation"] = np.asarray(info["final_obs"][i], dtype=np.float32)
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            infos[i]["outcome"] = int(info["final_info"]["outcome"][i])
        return obs.astype(np.float32), reward.astype(np.float32), done, infos

    def close(self) -> None:
        self.venv.close()

    def _indices(self, indices) -> List[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)

    # The arms share one batched env: attributes and methods are the batch's,
    # answered once and handed to every index asked for (setting one for some
    # arms only is refused rather than done for all).
    def get_attr(self, attr_name: str, indices=None) -> list:
        return [getattr(self.venv, attr_name) for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value, indices=None) -> None:
        if indices is not None and sorted(self._indices(indices)) != list(range(self.num_envs)):
            raise ValueError("SB3VecEnv: the arms share one batched env; set attributes for all of them")
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list:
        idx = self._indices(indices)
        if method_name == "action_masks":
            masks = self.action_masks()
            return [masks[i] for i in idx]
        result = getattr(self.venv, method_name)(*args, **kwargs)   # once, for the batch
        return [result for _ in idx]

    def env_is_wrapped(self, wrapper_class, indices=None) -> List[bool]:
        return [False for _ in self._indices(indices)]

    def action_masks(self) -> np.ndarray:
        """(num_envs, 2^n) bool (:meth:`era_sim.env.ERAVectorEnv.action_masks`)."""
        return self.venv.action_masks()


def _linear_layers(modules) -> list:
    import torch

    return [(m.weight.detach().to(torch.float64).numpy(), m.bias.detach().to(torch.float64).numpy())
            for m in modules if isinstance(m, torch.nn.Linear)]


def import_sb3(path: str, out: str, params_file=None) -> str:
    """Convert the SB3 DQN/PPO ``MlpPolicy`` zip at ``path`` to an ``era-sb3``
    artifact at ``out`` (a folder: ``out/policy``); returns the prefix.
    Unpickles ``path``: trusted input only (see the module doc)."""
    import torch
    import stable_baselines3
    from stable_baselines3 import DQN, PPO

    from era_sim.params import load_params

    from .artifacts import CheckpointError

    from stable_baselines3.common.save_util import load_from_zip_file

    if not os.path.isfile(path):
        raise CheckpointError(f"{path}: no such file")
    try:   # which algorithm saved it: its policy class, before building anything
        data, _, _ = load_from_zip_file(path, device="cpu", load_data=True)
    except Exception as exc:  # noqa: BLE001 - a bad zip raises anything from zipfile to pickle
        raise CheckpointError(f"{path}: not a Stable-Baselines3 DQN or PPO model ({exc})") from exc
    kind = getattr((data or {}).get("policy_class"), "__module__", "")
    if kind.startswith("stable_baselines3.dqn"):
        cls = DQN
    elif kind.startswith(("stable_baselines3.common.policies", "stable_baselines3.ppo")):
        cls = PPO
    elif kind.startswith("sb3_contrib.common.maskable"):
        from sb3_contrib import MaskablePPO as cls   # PPO's networks; masks are the env's at act time
    else:
        raise CheckpointError(f"{path}: not a Stable-Baselines3 DQN, PPO or MaskablePPO model "
                              f"(policy class {kind or '?'})")
    model = cls.load(path, device="cpu")
    policy = model.policy
    space = model.action_space
    if not hasattr(space, "n") or space.n & (space.n - 1) or space.n < 2:
        raise CheckpointError(f"{path}: the action space must be Discrete(2^n), got {space}")
    n = int(space.n).bit_length() - 1
    params = load_params(n, params_file)
    if isinstance(model, DQN):
        if type(policy.q_net.features_extractor).__name__ != "FlattenExtractor":
            raise CheckpointError(f"{path}: only DQN MlpPolicy with the default feature extractor is supported")
        algo, net = "dqn", policy.q_net.q_net
        layers = _linear_layers(net)
        acts = [m for m in net if not isinstance(m, torch.nn.Linear)]
    else:
        algo = "ppo"
        if getattr(policy, "share_features_extractor", True) is False or \
                type(policy.features_extractor).__name__ != "FlattenExtractor":
            raise CheckpointError(f"{path}: only PPO MlpPolicy with the default feature extractor is supported")
        layers = _linear_layers(policy.mlp_extractor.policy_net) + _linear_layers([policy.action_net])
        acts = [m for m in policy.mlp_extractor.policy_net if not isinstance(m, torch.nn.Linear)]
    kinds = {type(m).__name__ for m in acts}
    if not kinds <= {"ReLU", "Tanh"} or len(kinds) > 1:
        raise CheckpointError(f"{path}: activations {sorted(kinds)} are not supported (ReLU or Tanh)")
    activation = "tanh" if kinds == {"Tanh"} else "relu"
    os.makedirs(out, exist_ok=True)
    return save_sb3_artifact(out, params, algo, activation, layers, {
        "library": "stable-baselines3", "library_version": stable_baselines3.__version__, "algo": algo,
        "source": os.path.basename(path), "num_timesteps": int(model.num_timesteps)})
