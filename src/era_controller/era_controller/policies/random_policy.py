"""Uniform random policy (``seed`` kw for reproducibility)."""
from __future__ import annotations

import numpy as np

from .base import Policy

__all__ = ["RandomPolicy"]

_F64 = np.dtype(np.float64)     # one object: an array of native float64 has this very dtype


class RandomPolicy(Policy):
    """Uniform over the 2^n actions.

    The draws are one stream from the generator, whichever of :meth:`act`
    and :meth:`act_batch` takes them; :meth:`act` (the control loop's call)
    takes from ``BLOCK`` numbers drawn ahead, a list index instead of a
    generator call (docs/performance.md: x0.12 the time). Numpy's generator
    gives the same numbers drawn in blocks as one at a time, so one seed
    gives one sequence of actions however it is asked for (tested). The
    numbers drawn ahead are the policy's state: one thread at a time, and
    :meth:`seed` (not a new ``rng``) to start the stream again."""

    name = "random"
    #: integers drawn from the generator at a time for :meth:`act`
    BLOCK = 1024

    def __init__(self, n: int = 5, params_file=None, params=None, seed=None):
        super().__init__(n=n, params_file=params_file, params=params)
        self._one_shape = (self.obs_dim,)
        self.seed(seed)

    def seed(self, seed=None) -> None:
        """Start the stream again from ``seed`` (numbers drawn ahead are dropped)."""
        self.rng = np.random.default_rng(seed)
        self._drawn: list = []      # the stream's next numbers are _drawn[_next:]
        self._next = 0

    def _draw(self, count: int) -> np.ndarray:
        return self.rng.integers(0, 1 << self.n, size=count, dtype=np.int64)

    def act(self, obs) -> int:
        # _check_one's shape check, without its call and asarray for a float64 array
        if obs.__class__ is not np.ndarray or obs.dtype is not _F64 or obs.shape != self._one_shape:
            self._check_one(obs)
        i = self._next
        if i >= len(self._drawn):
            self._drawn, i = self._draw(self.BLOCK).tolist(), 0
        self._next = i + 1
        return self._drawn[i]

    def act_batch(self, obs) -> np.ndarray:
        count = self._check_batch(obs).shape[0]
        i = self._next
        ahead = len(self._drawn) - i
        if count <= ahead:
            self._next = i + count
            return np.array(self._drawn[i:i + count], dtype=np.int64)
        # what was drawn ahead, then the rest straight from the generator: nothing kept
        rest = np.array(self._drawn[i:], dtype=np.int64)
        self._drawn, self._next = [], 0
        return np.concatenate([rest, self._draw(count - ahead)])
