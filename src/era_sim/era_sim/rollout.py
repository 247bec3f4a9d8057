"""The one batched rollout: ``B`` arms stepped together through :meth:`ERAModel.step`.

Evaluation, training, distillation and the peer baselines all step their arms
through :class:`BatchedArms` (one numpy call per control step for all arms);
:class:`era_sim.env.ERAVectorEnv` is the Gymnasium face of the same model.

Two ways an episode ends, as in the env: *terminated* (the model's outcome:
goal reached, angle or spring out of range) and *truncated* (``steps`` reached
``max_episode_steps``; outcome ``TIMEOUT``). Then the arm either

- stays ended (``restart=False``, fixed episodes: evaluation, labelling): it
  leaves :attr:`active` and its return, steps and outcome are final; or
- restarts at once from a fresh :func:`era_sim.model.training_start` drawn
  from the rollout's generator (``restart=True``, continuing training), after
  its episode's return is appended to :attr:`finished_returns`.

Starts are given (``starts=``, e.g. the report's test starts) or drawn from
the generator. Every array is float64 / int64, one row per arm.
"""

from __future__ import annotations

from typing import List, NamedTuple, Optional

import numpy as np

from .layout import bits_to_action
from .model import ERAModel, Outcome, Start, StepResult, report_test_starts, training_start
from .params import ActuatorParams

__all__ = ["BatchedArms", "ArmsStep", "rest_starts", "report_starts"]


class ArmsStep(NamedTuple):
    """What one :meth:`BatchedArms.step` did to the arms ``idx``."""

    idx: np.ndarray                      # the arms stepped
    result: StepResult                   # the model's step of those arms
    terminated: np.ndarray               # (len(idx),) bool
    truncated: np.ndarray                # (len(idx),) bool
    next_observation: Optional[np.ndarray]  # the state after the step, before any restart


def rest_starts(params: ActuatorParams, theta, omega, goal, clutches=None) -> Start:
    """Starts with every spring at rest for its angle (``x = -r * theta``);
    ``clutches``: action numbers (default all locked)."""
    theta = np.array(theta, dtype=np.float64)
    clutches = np.zeros(len(theta), np.int64) if clutches is None else np.array(clutches, dtype=np.int64)
    return Start(clutches, -np.asarray(params.r)[None, :] * theta[:, None], theta,
                 np.array(omega, dtype=np.float64), np.array(goal, dtype=np.float64))


def report_starts(params: ActuatorParams, count: int = 100, seed: int = 0) -> Start:
    """The report's test starts as a :class:`Start`: clutches zero, springs at rest."""
    return rest_starts(params, *report_test_starts(count, seed, params))


class BatchedArms:
    """``B`` arms and their episode bookkeeping (see the module doc).

    ``starts``: a :class:`Start` of B arms (``clutches`` as 0/1 bits or action
    numbers); default ``training_start(rng, size=num_arms)``. ``rng`` (or
    ``seed``): the generator of drawn starts and restarts.
    """

    def __init__(self, params: ActuatorParams, num_arms: Optional[int] = None, *, starts: Optional[Start] = None,
                 rng: Optional[np.random.Generator] = None, seed: Optional[int] = None,
                 max_episode_steps: Optional[int] = None, restart: bool = False,
                 model: Optional[ERAModel] = None) -> None:
        self.params = params
        self.model = model if model is not None else ERAModel(params)
        self.n = params.n
        self.max_episode_steps = int(params.max_episode_steps if max_episode_steps is None else max_episode_steps)
        if self.max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {max_episode_steps!r}")
        self.restart = bool(restart)
        self.rng = rng if rng is not None else np.random.default_rng(seed)
        if starts is None:
            if num_arms is None:
                raise ValueError("BatchedArms needs starts= or num_arms=")
            starts = training_start(self.rng, params, size=int(num_arms))
        clutches = np.asarray(starts.clutches)
        self.clutch = (bits_to_action(clutches) if clutches.ndim == 2 else clutches.astype(np.int64)).copy()
        self.x = np.array(starts.spring_displacement, dtype=np.float64)
        self.theta = np.array(starts.angle, dtype=np.float64)
        self.omega = np.array(starts.velocity, dtype=np.float64)
        self.goal = np.array(starts.goal, dtype=np.float64)
        B = self.theta.shape[0]
        self.num_arms = B
        self.steps = np.zeros(B, np.int64)
        self.returns = np.zeros(B)
        self.outcome = np.full(B, int(Outcome.RUNNING), np.int64)
        self.active = np.ones(B, bool)
        self.finished_returns: List[float] = []   # restart=True: the ended episodes' returns, in order

    # ------------------------------------------------------------------
    def active_arms(self) -> np.ndarray:
        """Indices of the arms still running."""
        return np.flatnonzero(self.active)

    def observation(self, idx: Optional[np.ndarray] = None) -> np.ndarray:
        """The observations of the arms ``idx`` (default: all)."""
        m = self.model
        if idx is None:
            return m.observation(m.action_bits[self.clutch], self.x, self.theta, self.omega, self.goal)
        return m.observation(m.action_bits[self.clutch[idx]], self.x[idx], self.theta[idx], self.omega[idx],
                             self.goal[idx])

    def step(self, actions, idx: Optional[np.ndarray] = None, next_observation: bool = False) -> ArmsStep:
        """Step the arms ``idx`` (default: all) under ``actions``; ended arms
        stay ended or restart (see the module doc)."""
        a = np.asarray(actions, dtype=np.int64)
        m = self.model
        if idx is None and not self.restart and not self.active.all():
            raise ValueError("BatchedArms.step: some arms have ended (restart=False): step active_arms(), "
                             "or restart_arms() them first")
        if idx is None:
            res = m.step(self.x, self.theta, self.omega, self.goal, a)
            # copies: a restart below must not write into the result handed back
            self.x, self.theta, self.omega, self.clutch = res.x.copy(), res.theta.copy(), res.omega.copy(), a.copy()
            self.returns += res.reward
            self.steps += 1
            steps = self.steps
            idx = np.arange(self.num_arms)
        else:
            res = m.step(self.x[idx], self.theta[idx], self.omega[idx], self.goal[idx], a)
            self.x[idx], self.theta[idx], self.omega[idx], self.clutch[idx] = res.x, res.theta, res.omega, a
            self.returns[idx] += res.reward
            self.steps[idx] += 1
            steps = self.steps[idx]
        term = res.outcome != Outcome.RUNNING
        trunc = ~term & (steps >= self.max_episode_steps)
        nxt = None
        if next_observation:
            nxt = m.observation(m.action_bits[a], res.x, res.theta, res.omega, self.goal[idx])
        done = term | trunc
        if done.any():
            ended = idx[done]
            self.outcome[ended] = np.where(trunc[done], int(Outcome.TIMEOUT), res.outcome[done])
            if self.restart:
                self.finished_returns.extend(self.returns[ended].tolist())
                self.restart_arms(ended)
            else:
                self.active[ended] = False
        return ArmsStep(idx, res, term, trunc, nxt)

    def restart_arms(self, idx: np.ndarray) -> None:
        """New training starts (from the rollout's generator) for the arms ``idx``."""
        s = training_start(self.rng, self.params, size=len(idx))
        self.clutch[idx] = bits_to_action(s.clutches)
        self.x[idx], self.theta[idx] = s.spring_displacement, s.angle
        self.omega[idx], self.goal[idx] = s.velocity, s.goal
        self.steps[idx] = 0
        self.returns[idx] = 0.0
        self.outcome[idx] = int(Outcome.RUNNING)
        self.active[idx] = True
