"""Episode bookkeeping of one simulated arm, without ROS.

``ArmSession`` is what ``sim_node`` wraps: it owns an :class:`ERAEnv`, counts
episodes, validates clutch commands, steps, and describes every state,
transition and episode end as plain data that the node turns into messages.
Keeping it here (not in the node) means the rules are tested without a ROS
graph and the node stays a thin adapter.

Start distributions (``starts``):

=========  ====================================================================
``train``  the report's training distribution (``ERAEnv.reset`` draws)
``report`` the report's test protocol: ``report_test_starts(episodes, seed)``,
           clutches all zero; episode ``i`` starts at start ``i``, so a run
           through ROS gives the same episodes as ``era eval`` with that seed
=========  ====================================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from .env import STARTS, ERAEnv
from .layout import bit_list, observation_layout
from .model import Outcome, report_test_starts
from .params import ActuatorParams, load_params



class CommandRejected(ValueError):
    """A clutch command that cannot be applied; the message says why and
    ``reason`` names the kind: ``not_running``, ``out_of_range``,
    ``wrong_length``, ``bits_disagree`` or ``stale``."""

    REASONS = ("not_running", "out_of_range", "wrong_length", "bits_disagree", "stale")

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass
class StateSnapshot:
    """Everything an ActuatorState / JointState message carries."""

    episode: int
    step: int
    angle: float
    velocity: float
    goal: float
    torque: float
    spring_displacement: np.ndarray
    spring_force: np.ndarray
    clutches: np.ndarray  # bool, length n
    reward: float
    outcome: int
    observation: np.ndarray


@dataclass
class TransitionRecord:
    episode: int
    step: int
    observation: np.ndarray
    action: int
    reward: float
    next_observation: np.ndarray
    terminated: bool
    truncated: bool


@dataclass
class EpisodeRecord:
    episode: int
    steps: int
    episode_return: float
    outcome: int
    policy: str
    goal: float
    start_angle: float
    start_velocity: float


@dataclass
class StepRecord:
    transition: TransitionRecord
    state: StateSnapshot
    ended: Optional[EpisodeRecord]


@dataclass
class _Episode:
    number: int
    goal: float
    start_angle: float
    start_velocity: float
    episode_return: float = 0.0
    last_policy: str = ""
    last_reward: float = 0.0
    outcome: int = int(Outcome.RUNNING)


class ArmSession:
    """One arm's episodes: reset, validate, step, summarise.

    Args:
        n / params_file / params: the actuator (see :func:`era_sim.params.load_params`).
        seed: seeds the start draws (``None``: nondeterministic).
        max_episode_steps: truncation limit (``None``: the YAML's, 100).
        starts: ``"train"`` or ``"report"`` (see the module docstring).
        episodes: how many episodes to run (0: forever); with ``starts="report"``
            it is also how many report starts are drawn (100 when 0).
    """

    def __init__(self, n: int = 5, params_file: Optional[str] = None, *,
                 params: Optional[ActuatorParams] = None, seed: Optional[int] = None,
                 max_episode_steps: Optional[int] = None, starts: str = "train",
                 episodes: int = 0) -> None:
        if starts not in STARTS:
            raise ValueError(f"starts must be one of {STARTS}, got {starts!r}")
        if episodes < 0:
            raise ValueError(f"episodes must be >= 0 (0: forever), got {episodes}")
        self.params = params if params is not None else load_params(n, params_file)
        self.n = self.params.n
        self.env = ERAEnv(params=self.params, max_episode_steps=max_episode_steps)
        self.max_episode_steps = self.env.max_episode_steps
        self.starts = starts
        self.episodes = int(episodes)
        self.seed = seed
        self._report_starts = None
        if starts == "report":
            count = self.episodes or 100
            self._report_starts = report_test_starts(count, 0 if seed is None else seed, self.params)
        self._first_reset_seed = seed
        self._gml = self.params.gravity * self.params.mass * self.params.length
        self._layout = observation_layout(self.params.n)
        self.completed = 0  # episodes ended (any outcome)
        self._episode: Optional[_Episode] = None
        self._next_number = 0
        self._obs = None
        self._state: Optional[StateSnapshot] = None

    # ------------------------------------------------------------------ state
    @property
    def done(self) -> bool:
        """True once the requested number of episodes has ended."""
        return self.episodes > 0 and self.completed >= self.episodes

    @property
    def running(self) -> bool:
        return self._episode is not None and self._episode.outcome == Outcome.RUNNING

    @property
    def state(self) -> StateSnapshot:
        if self._state is None:
            raise RuntimeError("no episode started yet")
        return self._state

    @property
    def episode(self) -> int:
        return self._episode.number if self._episode is not None else -1

    @property
    def step_index(self) -> int:
        return self.env.steps

    @property
    def clutch_mask(self) -> int:
        return self.env.clutch_mask

    def _snapshot(self, reward: float, outcome: int) -> StateSnapshot:
        # Everything from the observation [bits, x, theta, omega, goal]: it
        # is the env's state, and reading it costs no dict or copy per field.
        obs = self._obs
        p = self.params
        sl, ix = self._layout.slices, self._layout.index
        bits = obs[sl["clutches"]] != 0.0
        x = obs[sl["spring_displacement"]].copy()
        angle = float(obs[ix["angle"]])
        force = bits * (p.k * x + p.b)
        torque = float(np.dot(p.r, force) - self._gml * math.cos(angle))
        return StateSnapshot(
            episode=self._episode.number, step=self.env.steps, angle=angle,
            velocity=float(obs[ix["velocity"]]), goal=float(obs[ix["goal"]]), torque=torque,
            spring_displacement=x, spring_force=force, clutches=bits, reward=reward,
            outcome=int(outcome), observation=obs.copy())

    # ------------------------------------------------------------------ episodes
    def check_options(self, options: Optional[dict]) -> None:
        """Raise ``ValueError`` if ``options`` would be refused by :meth:`start`.

        Checked on a throwaway draw, so the start generator does not move.
        """
        self.env.check_options(options)

    def start(self, options: Optional[dict] = None, seed: Optional[int] = None) -> StateSnapshot:
        """Start the next episode (the caller ends the running one first).

        ``options`` as :meth:`ERAEnv.reset` (goal, angle, velocity, clutches);
        ``None`` draws from ``starts``. ``seed`` reseeds the start generator.
        Raises ``ValueError`` (state unchanged) for bad options.
        """
        if self.running:
            raise RuntimeError("episode still running: abort() it first")
        number = self._next_number
        if options is None and self._report_starts is not None:
            theta, omega, goal = self._report_starts
            i = number % len(theta)
            options = {"angle": float(theta[i]), "velocity": float(omega[i]),
                       "goal": float(goal[i]), "clutches": 0}
        if seed is None and self._first_reset_seed is not None:
            seed, self._first_reset_seed = self._first_reset_seed, None
        # ERAEnv.reset validates options before touching its state, so a bad
        # request leaves the previous (ended) episode as it was.
        obs, _ = self.env.reset(seed=seed, options=options)
        self._obs = obs
        s = self.env.state
        self._next_number = number + 1
        self._episode = _Episode(number=number, goal=s["goal"], start_angle=s["angle"],
                                 start_velocity=s["velocity"])
        self._state = self._snapshot(0.0, Outcome.RUNNING)
        return self._state

    def abort(self, policy: str = "") -> Optional[EpisodeRecord]:
        """End the running episode as ABORTED; ``None`` if none is running."""
        if not self.running:
            return None
        self._episode.outcome = int(Outcome.ABORTED)
        self._state.outcome = int(Outcome.ABORTED)
        return self._finish(policy or self._episode.last_policy)

    def _finish(self, policy: str) -> EpisodeRecord:
        ep = self._episode
        self.completed += 1
        return EpisodeRecord(episode=ep.number, steps=self.env.state["steps"],
                             episode_return=ep.episode_return, outcome=ep.outcome, policy=policy,
                             goal=ep.goal, start_angle=ep.start_angle,
                             start_velocity=ep.start_velocity)

    # ------------------------------------------------------------------ commands
    def check_command(self, episode: int, step: int, action: int, clutches) -> None:
        """Raise :class:`CommandRejected` unless the command answers the current step.

        ``clutches`` must have length n and agree with ``action`` bit for bit.
        """
        if not self.running:
            raise CommandRejected("not_running", "no episode is running")
        if not 0 <= action < (1 << self.n):
            raise CommandRejected("out_of_range", f"action {action} out of range [0, {1 << self.n}) for n={self.n}")
        if len(clutches) != self.n:
            raise CommandRejected("wrong_length", f"clutches has length {len(clutches)}, expected n={self.n}")
        bits = bit_list(action, self.n)
        if [bool(c) for c in clutches] != bits:
            raise CommandRejected("bits_disagree", f"clutches {[int(bool(c)) for c in clutches]} disagree with "
                                                   f"action {action} (bits {[int(b) for b in bits]})")
        if episode != self._episode.number or step != self.step_index:
            raise CommandRejected("stale", f"stale command for episode {episode} step {step}; current is "
                                           f"episode {self._episode.number} step {self.step_index}")

    def apply(self, action: int, policy: str = "") -> StepRecord:
        """Step the running episode under ``action`` (already validated)."""
        if not self.running:
            raise RuntimeError("no episode is running")
        obs = self._obs
        step = self.step_index
        next_obs, reward, terminated, truncated, info = self.env.step(int(action))
        self._obs = next_obs
        ep = self._episode
        ep.episode_return += reward
        ep.last_policy = policy
        outcome = int(info["outcome"])
        ended = None
        if terminated or truncated:
            ep.outcome = outcome
        self._state = self._snapshot(reward, outcome)
        if terminated or truncated:
            ended = self._finish(policy)
        transition = TransitionRecord(episode=ep.number, step=step, observation=obs, action=int(action),
                                      reward=float(reward), next_observation=next_obs.copy(),
                                      terminated=bool(terminated), truncated=bool(truncated))
        return StepRecord(transition=transition, state=self._state, ended=ended)
