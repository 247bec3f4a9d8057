"""Policy base class: observation parsing shared by all ERA policies.

The observation layout and the action encoding are :mod:`era_sim.layout`'s.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from era_sim.model import ERAModel
from era_sim.params import ActuatorParams, load_params

__all__ = ["Policy"]


class Policy:
    """Base: subclasses implement :meth:`act_batch`."""

    name = "policy"

    def __init__(self, n: int = 5, params_file=None, params: Optional[ActuatorParams] = None):
        self.params = params if params is not None else load_params(n, params_file)
        self.n = self.params.n
        self.model = ERAModel(self.params)

    @property
    def obs_dim(self) -> int:
        return self.params.obs_dim

    def _check_batch(self, obs) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(f"{self.name}: observations must have shape (B, {self.obs_dim}) for "
                             f"n={self.n}, got {obs.shape}")
        return obs

    def _check_one(self, obs) -> np.ndarray:
        """One observation as a float64 (obs_dim,) array, or ValueError naming the shape."""
        obs = np.asarray(obs, dtype=np.float64)
        if obs.shape != (self.obs_dim,):
            raise ValueError(f"{self.name}: observation must have shape ({self.obs_dim},) for "
                             f"n={self.n}, got {obs.shape}")
        return obs

    def act(self, obs) -> int:
        """Action number for one observation (era_sim.layout)."""
        return int(self.act_batch(self._check_one(obs)[None, :])[0])

    def _one(self, obs):
        """(x, theta, omega, goal) of one observation, shape-checked."""
        f = self.model.layout.split(self._check_one(obs)[None, :])
        return f.spring_displacement[0], float(f.angle[0]), float(f.velocity[0]), float(f.goal[0])

    def act_batch(self, obs) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def reset(self) -> None:
        """Called at episode starts (stateless policies ignore it)."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(n={self.n})"
