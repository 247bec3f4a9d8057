"""Uniform random policy (``seed`` kw for reproducibility)."""
from __future__ import annotations

import numpy as np

from .base import Policy

__all__ = ["RandomPolicy"]


class RandomPolicy(Policy):
    name = "random"

    def __init__(self, n: int = 5, params_file=None, params=None, seed=None):
        super().__init__(n=n, params_file=params_file, params=params)
        self.rng = np.random.default_rng(seed)

    def act(self, obs) -> int:
        """One draw, as ``act_batch`` of one row draws it (the same numbers from
        the same generator, tested), without building a batch: in a control
        loop this policy is the cost-free decision the loop's plumbing is
        measured with."""
        self._check_one(obs)
        return int(self.rng.integers(0, 1 << self.n, dtype=np.int64))

    def act_batch(self, obs) -> np.ndarray:
        obs = self._check_batch(obs)
        return self.rng.integers(0, 1 << self.n, size=obs.shape[0], dtype=np.int64)
