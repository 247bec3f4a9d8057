"""``lock:<spec>``: any policy, except that it locks at the goal whenever it can.

An action that locks the arm at the goal this step ends the episode with
``reward_goal`` (+100). Every other continuation pays ``-(goal - theta)^2 <= 0``
a step and at most ``reward_goal`` at its end, so locking now is never worse
than anything else: taking it is exact, not a heuristic. The check is
:meth:`era_sim.model.ERAModel.lock_action`: the lowest action whose step
locks, which is the greedy action whenever a lock exists. A bound rules out
most states far from the goal without a search; otherwise it costs less than
one greedy decision (no reward over all 2^n actions, springs checked only
inside the goal window).

Why it is here: the networks distilled from the planner time out on a few
starts in a thousand, hovering near the goal without taking a lock that was
there (``era eval --policy pretrained lock:pretrained --n 3 5 8 10 --episodes 1000``).
"""
from __future__ import annotations

import numpy as np

from .base import Policy

__all__ = ["GoalLockPolicy", "PREFIX"]

PREFIX = "lock:"


class GoalLockPolicy(Policy):
    """Wraps ``inner``: its action, or the goal lock when one step can reach it."""

    def __init__(self, inner: Policy):
        super().__init__(params=inner.params)
        self.inner = inner
        self.name = f"{PREFIX}{inner.name}"
        self.locks_taken = 0  # decisions where the lock replaced the inner policy's action

    def reset(self) -> None:
        self.inner.reset()

    def act(self, obs) -> int:
        a = int(self.inner.act(obs))
        return self._with_lock(a, *self._one(obs))

    def act_batch(self, obs) -> np.ndarray:
        obs = self._check_batch(obs)
        a = np.asarray(self.inner.act_batch(obs), dtype=np.int64).copy()
        _, x, th, om, g = self.model.split_observation(obs)
        for j in range(a.shape[0]):
            a[j] = self._with_lock(int(a[j]), x[j], th[j], om[j], g[j])
        return a

    def _with_lock(self, a: int, x, th, om, g) -> int:
        lock = self.model.lock_action(x, th, om, g)
        if lock < 0 or lock == a:
            return a
        self.locks_taken += 1
        return lock

    def __repr__(self) -> str:
        return f"GoalLockPolicy({self.inner!r})"
