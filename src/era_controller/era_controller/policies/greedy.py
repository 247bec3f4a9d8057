"""Model-based one-step policies of the report: greedy and PD torque matching.

Both simulate all 2^n actions for one control step with
:meth:`era_sim.model.ERAModel.all_action_rewards` (vectorised over actions,
chunked over the batch to bound memory at n = 16).
"""
from __future__ import annotations

import numpy as np

from .base import Policy

__all__ = ["GreedyPolicy", "PDPolicy"]


class GreedyPolicy(Policy):
    """argmax over actions of the one-step reward; lowest action number on ties."""

    name = "greedy"

    def __init__(self, n: int = 5, params_file=None, params=None, chunk_elems: int = 1 << 18):
        super().__init__(n=n, params_file=params_file, params=params)
        self.chunk_elems = int(chunk_elems)

    def act(self, obs) -> int:
        x, th, om, g = self._one(obs)
        return self.model.greedy_action(x, th, om, g)   # = argmax(one_state_rewards), lowest index

    def act_batch(self, obs) -> np.ndarray:
        obs = self._check_batch(obs)
        _, x, th, om, g = self.model.split_observation(obs)
        reward, _ = self.model.all_action_rewards(x, th, om, g, self.chunk_elems)
        return np.argmax(reward, axis=1).astype(np.int64)   # first max = lowest index


class PDPolicy(Policy):
    """Torque matching to ``target = kp (goal - theta) - kd omega``.

    Among actions whose one-step reward is > ``reward_invalid`` (-200), take the
    one whose net torque at the CURRENT state is closest to the target (lowest
    action number on ties); if no action is valid, act greedily.
    """

    name = "pd"

    def __init__(self, n: int = 5, params_file=None, params=None, kp: float = 2.5, kd: float = 0.9,
                 chunk_elems: int = 1 << 18):
        super().__init__(n=n, params_file=params_file, params=params)
        self.kp, self.kd = float(kp), float(kd)
        self.chunk_elems = int(chunk_elems)

    def act(self, obs) -> int:
        x, th, om, g = self._one(obs)
        reward, torque = self.model.one_state_rewards(x, th, om, g)
        return int(self._choose(reward[None, :], torque[None, :], np.array([th]), np.array([om]),
                                np.array([g]))[0])

    def act_batch(self, obs) -> np.ndarray:
        obs = self._check_batch(obs)
        _, x, th, om, g = self.model.split_observation(obs)
        reward, torque = self.model.all_action_rewards(x, th, om, g, self.chunk_elems)
        return self._choose(reward, torque, th, om, g)

    def _choose(self, reward, torque, th, om, g) -> np.ndarray:
        target = self.kp * (g - th) - self.kd * om
        valid = reward > self.params.reward_invalid
        err = np.where(valid, np.abs(torque - target[:, None]), np.inf)
        pd = np.argmin(err, axis=1)
        greedy = np.argmax(reward, axis=1)
        return np.where(valid.any(axis=1), pd, greedy).astype(np.int64)
