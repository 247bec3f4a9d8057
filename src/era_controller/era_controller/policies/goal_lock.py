"""``lock:<spec>``: any policy, except that it locks at the goal whenever it can.

An action that locks the arm at the goal this step ends the episode with
``reward_goal`` (+100). Every other continuation pays ``-(goal - theta)^2 <= 0``
a step and at most ``reward_goal`` at its end, so locking now is never worse
than anything else: taking it is exact, not a heuristic. The check is the
greedy controller's (highest one-step reward over all 2^n actions, which is a
lock whenever one exists, lowest action number among them) plus one model step
to see whether that action locks; it costs what one greedy decision costs.

Why it is here: the networks distilled from the planner time out on a few
starts in a thousand, hovering near the goal without taking a lock that was
there (``era eval --policy pretrained lock:pretrained --n 3 5 8 10 --episodes 1000``).
"""
from __future__ import annotations

import numpy as np

from era_sim.model import Outcome

from .base import Policy
from .greedy import GreedyPolicy

__all__ = ["GoalLockPolicy", "PREFIX"]

PREFIX = "lock:"


class GoalLockPolicy(Policy):
    """Wraps ``inner``: its action, or the goal lock when one step can reach it."""

    def __init__(self, inner: Policy):
        super().__init__(params=inner.params)
        self.inner = inner
        self.name = f"{PREFIX}{inner.name}"
        self._greedy = GreedyPolicy(params=inner.params)
        self.locks_taken = 0  # decisions where the lock replaced the inner policy's action

    def reset(self) -> None:
        self.inner.reset()

    def act(self, obs) -> int:
        x, th, om, g = self._one(obs)
        a = int(self.inner.act(obs))
        lock = self._greedy.act(obs)
        if lock != a:
            res = self.model.step(x[None, :], np.array([th]), np.array([om]), np.array([g]),
                                  np.array([lock]))
            if res.outcome[0] == Outcome.GOAL_REACHED:
                self.locks_taken += 1
                return int(lock)
        return a

    def act_batch(self, obs) -> np.ndarray:
        obs = self._check_batch(obs)
        a = np.asarray(self.inner.act_batch(obs), dtype=np.int64).copy()
        lock = self._greedy.act_batch(obs)
        idx = np.flatnonzero(lock != a)
        if idx.size:
            _, x, th, om, g = self.model.split_observation(obs[idx])
            res = self.model.step(x, th, om, g, lock[idx])
            take = idx[res.outcome == Outcome.GOAL_REACHED]
            a[take] = lock[take]
            self.locks_taken += int(take.size)
        return a

    def __repr__(self) -> str:
        return f"GoalLockPolicy({self.inner!r})"
