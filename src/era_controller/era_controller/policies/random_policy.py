"""Uniform random policy (``seed`` kw for reproducibility)."""
from __future__ import annotations

import numpy as np

from .base import Policy

__all__ = ["RandomPolicy"]

_F64 = np.dtype(np.float64)     # one object: an array of native float64 has this very dtype


class RandomPolicy(Policy):
    """Uniform over the 2^n actions.

    The draws come from one stream, ``BLOCK`` integers at a time from the
    generator, whichever of :meth:`act` and :meth:`act_batch` takes them: so
    one seed gives one sequence of actions however it is asked for (tested),
    and :meth:`act`, the control loop's call, costs a list index instead of
    a generator call (0.1 us against 3 to 4 us on the day measured: this
    policy is the cost-free decision that the loop's plumbing is measured
    with)."""

    name = "random"
    #: integers drawn from the generator at a time
    BLOCK = 1024

    def __init__(self, n: int = 5, params_file=None, params=None, seed=None):
        super().__init__(n=n, params_file=params_file, params=params)
        self.rng = np.random.default_rng(seed)
        self._drawn: list = []      # the stream's next numbers are _drawn[_next:]
        self._next = 0
        self._one_shape = (self.obs_dim,)

    def _take(self, count: int) -> list:
        """The stream's next ``count`` numbers."""
        drawn, i = self._drawn, self._next
        if i + count > len(drawn):
            rest = drawn[i:]
            more = max(self.BLOCK, count - len(rest))
            drawn = rest + self.rng.integers(0, 1 << self.n, size=more, dtype=np.int64).tolist()
            i = 0
            self._drawn = drawn
        self._next = i + count
        return drawn[i:i + count]

    def act(self, obs) -> int:
        # the shape is checked as _check_one does, without its copy for a float64 array
        if obs.__class__ is not np.ndarray or obs.dtype is not _F64 or obs.shape != self._one_shape:
            self._check_one(obs)
        i = self._next
        if i < len(self._drawn):
            self._next = i + 1
            return self._drawn[i]
        return self._take(1)[0]

    def act_batch(self, obs) -> np.ndarray:
        obs = self._check_batch(obs)
        return np.array(self._take(obs.shape[0]), dtype=np.int64)
