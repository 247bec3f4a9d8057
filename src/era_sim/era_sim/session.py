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
from dataclasses import dataclass, field, replace
from typing import Optional

import numpy as np

from .env import STARTS, ERAEnv
from .layout import bit_list, observation_layout, tracking_layout
from .plant import DISSIPATION_KEYS, ENERGY_KEYS
from .model import Outcome, report_test_starts
from .params import ActuatorParams, load_params



_RUNNING = int(Outcome.RUNNING)

#: what an arm session runs: the report's goal task (ERAEnv) or the tracking task (ERATrackEnv)
TASKS = ("goal", "track")


class CommandRejected(ValueError):
    """A clutch command that cannot be applied; the message says why and
    ``reason`` names the kind: ``not_running``, ``out_of_range``,
    ``wrong_length``, ``bits_disagree`` or ``stale``."""

    REASONS = ("not_running", "out_of_range", "wrong_length", "bits_disagree", "stale")

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(slots=True)
class StateSnapshot:
    """Everything an ActuatorState / JointState message carries.

    The sequences are tuples of Python floats (``clutches``: of bools), in
    the order of their message fields; ``observation`` is the layout's
    (``era_sim.layout``). Tuples, so a snapshot can be shared (by the
    transition that ends in it); the session never changes one it has
    handed out (an abort makes a new one).
    """

    episode: int
    step: int
    angle: float
    velocity: float
    goal: float
    torque: float
    spring_displacement: tuple
    spring_force: tuple
    clutches: tuple  # bool, length n
    reward: float
    outcome: int
    observation: tuple
    # the tracking task (the goal task: reference = goal, the rest 0 / empty)
    reference: float = 0.0
    motor_torque: float = 0.0
    electrical_energy: float = 0.0      # of the episode so far, J
    dissipated_energy: float = 0.0
    energy_residual: float = 0.0
    reference_ahead: tuple = ()


@dataclass(slots=True)
class TransitionRecord:
    """One step: the observations are tuples of floats (the layout's order)."""

    episode: int
    step: int
    observation: tuple
    action: int
    reward: float
    next_observation: tuple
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
    rms_tracking_error: float = 0.0
    #: the episode's totals of era_sim.plant.ENERGY_KEYS (the tracking task; empty for the goal task)
    energy: dict = field(default_factory=dict)
    stored_change: float = 0.0


@dataclass(slots=True)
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
    squared_error: float = 0.0
    energy: dict = field(default_factory=dict)
    stored_start: float = 0.0
    stored_now: float = 0.0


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
                 episodes: int = 0, task: str = "goal") -> None:
        if starts not in STARTS:
            raise ValueError(f"starts must be one of {STARTS}, got {starts!r}")
        if task not in TASKS:
            raise ValueError(f"task must be one of {TASKS}, got {task!r}")
        if task == "track" and starts != "train":
            raise ValueError("starts=report is the goal task's test protocol; the tracking task draws its "
                             "references from the seed (starts=train)")
        self.task = task
        if episodes < 0:
            raise ValueError(f"episodes must be >= 0 (0: forever), got {episodes}")
        self.params = params if params is not None else load_params(n, params_file)
        self.n = self.params.n
        if task == "track":
            from .track_env import ERATrackEnv
            self.env = ERATrackEnv(params=self.params, max_episode_steps=max_episode_steps)
        else:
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
        self._layout = (tracking_layout(self.params.n, self.params.plant.tracking.lookahead)
                        if task == "track" else observation_layout(self.params.n))
        self.completed = 0  # episodes ended (any outcome)
        self._episode: Optional[_Episode] = None
        self._next_number = 0
        self._obs = None
        self._state: Optional[StateSnapshot] = None
        self._bits: dict = {}   # check_static: each action's clutch bits, built once (a dict: 2^16 at n = 16)
        self._clutch_tuples: dict = {}    # _snapshot: the observation's clutch bits -> a tuple of bools
        lay = self._layout
        self._columns = (lay.slices["clutches"], lay.slices["spring_displacement"], lay.index["angle"],
                         lay.index["velocity"])
        self._i_goal = lay.index["goal"] if task == "goal" else None
        p = self.params
        self._k, self._b, self._r = p.k.tolist(), p.b.tolist(), p.r.tolist()
        #: check_command: the largest |motor_torque| (the goal task has no motor)
        self._motor_limit = p.plant.motor.torque_limit if task == "track" else 0.0

    # ------------------------------------------------------------------ state
    @property
    def done(self) -> bool:
        """True once the requested number of episodes has ended."""
        return self.episodes > 0 and self.completed >= self.episodes

    @property
    def running(self) -> bool:
        ep = self._episode
        return ep is not None and ep.outcome == _RUNNING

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

    def _snapshot(self, reward: float, outcome: int, motor_torque: float = 0.0) -> StateSnapshot:
        # Everything from the observation (a tuple of floats: the env's
        # state), in Python floats: a per-step path, where numpy on n numbers
        # costs more in calls than in arithmetic.
        obs = self._obs
        c_sl, x_sl, i_angle, i_velocity = self._columns
        bits, x, angle = obs[c_sl], obs[x_sl], obs[i_angle]
        # engaged springs push k x + b; a free one 0 (bits * (k x + b), as numpy multiplied it),
        # summed in a plain sequential sum: sum() of floats is compensated from Python 3.12 on
        # (the Docker image's), which would give other last bits than 3.11's
        force = []
        spring = 0.0
        for c, k, xi, b, r in zip(bits, self._k, x, self._b, self._r):
            f = c * (k * xi + b)
            force.append(f)
            spring = spring + r * f
        force = tuple(force)
        torque = spring - self._gml * math.cos(angle)
        clutches = self._clutch_tuples.get(bits)
        if clutches is None:
            clutches = tuple([c != 0.0 for c in bits])
            if len(self._clutch_tuples) < 4096:      # each action's once (2^16 at n = 16: not all)
                self._clutch_tuples[bits] = clutches
        velocity = obs[i_velocity]
        if self._i_goal is not None:       # the goal task
            goal = obs[self._i_goal]
            return StateSnapshot(self._episode.number, self.env.steps, angle, velocity, goal, torque, x, force,
                                 clutches, reward, int(outcome), obs, goal)
        ref = obs[self._layout.slices["reference"]]
        e = self._episode.energy
        return StateSnapshot(
            episode=self._episode.number, step=self.env.steps, angle=angle,
            velocity=velocity, goal=ref[0], torque=torque + motor_torque,
            spring_displacement=x, spring_force=force, clutches=clutches, reward=reward,
            outcome=int(outcome), observation=obs, reference=ref[0], motor_torque=motor_torque,
            electrical_energy=e.get("motor_electrical", 0.0) + e.get("clutch_electrical", 0.0),
            dissipated_energy=sum(e.get(k, 0.0) for k in DISSIPATION_KEYS),
            energy_residual=e.get("residual", 0.0), reference_ahead=ref[1:])

    # ------------------------------------------------------------------ episodes
    def replace_reference(self, angles, from_step: Optional[int] = None) -> int:
        """The tracking task: track ``angles`` (rad per control step) from
        ``from_step`` (default now) on (:meth:`ERATrackEnv.replace_reference`);
        the returned step is the first replaced. ValueError for the goal task
        or bad angles (nothing changes)."""
        if self.task != "track":
            raise ValueError("a reference trajectory needs the tracking task (task=track)")
        if not self.running:
            raise ValueError("no episode is running")
        start = self.env.replace_reference(angles, from_step)
        self._obs = tuple(self.env.observation().tolist())           # the look-ahead it now sees
        st = self._state
        self._state = self._snapshot(st.reward, st.outcome, st.motor_torque)
        return start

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
        if options is None and self._report_starts is not None and self.task == "goal":
            theta, omega, goal = self._report_starts
            i = number % len(theta)
            options = {"angle": float(theta[i]), "velocity": float(omega[i]),
                       "goal": float(goal[i]), "clutches": 0}
        if seed is None and self._first_reset_seed is not None:
            seed, self._first_reset_seed = self._first_reset_seed, None
        # ERAEnv.reset validates options before touching its state, so a bad
        # request leaves the previous (ended) episode as it was.
        if self.task == "goal":
            # nothing stored is booked in the goal task (no energy books), so no info to build; the
            # start is read from the observation (env.state builds a dict and an array)
            self._obs = obs = self.env.begin(seed=seed, options=options)
            stored = 0.0
            _, _, i_angle, i_velocity = self._columns
            goal, angle, velocity = obs[self._i_goal], obs[i_angle], obs[i_velocity]
        else:
            obs, info = self.env.reset(seed=seed, options=options)
            self._obs = tuple(obs.tolist())
            stored = sum(float(info.get(k, 0.0)) for k in ("elastic", "kinetic", "gravitational"))
            s = self.env.state
            goal, angle, velocity = s.get("reference", 0.0), s["angle"], s["velocity"]
        self._next_number = number + 1
        self._episode = _Episode(number=number, goal=goal, start_angle=angle, start_velocity=velocity,
                                 stored_start=stored, stored_now=stored)
        self._state = self._snapshot(0.0, Outcome.RUNNING)
        return self._state

    def abort(self, policy: str = "") -> Optional[EpisodeRecord]:
        """End the running episode as ABORTED; ``None`` if none is running."""
        if not self.running:
            return None
        self._episode.outcome = int(Outcome.ABORTED)
        self._state = replace(self._state, outcome=int(Outcome.ABORTED))   # a new one: readers keep theirs
        return self._finish(policy or self._episode.last_policy)

    def _finish(self, policy: str) -> EpisodeRecord:
        ep = self._episode
        self.completed += 1
        steps = self.env.steps
        return EpisodeRecord(episode=ep.number, steps=steps,
                             episode_return=ep.episode_return, outcome=ep.outcome, policy=policy,
                             goal=ep.goal, start_angle=ep.start_angle,
                             start_velocity=ep.start_velocity,
                             rms_tracking_error=math.sqrt(ep.squared_error / steps) if steps else 0.0,
                             energy=dict(ep.energy), stored_change=ep.stored_now - ep.stored_start)

    # ------------------------------------------------------------------ commands
    def expects(self, episode: int, step: int) -> bool:
        """Whether an episode is running and ``(episode, step)`` is its current
        step: :meth:`check_command` less :meth:`check_static`."""
        ep = self._episode
        return ep is not None and ep.outcome == _RUNNING and episode == ep.number and step == self.env.steps

    def check_command(self, episode: int, step: int, action: int, clutches, motor_torque: float = 0.0) -> None:
        """Raise :class:`CommandRejected` unless the command answers the current step.

        ``clutches`` must have length n and agree with ``action`` bit for bit;
        ``motor_torque`` (N m) must be 0 for the goal task (it has no motor)
        and within the motor's limit for the tracking task. It is
        :meth:`expects` and :meth:`check_static`, nothing else (sim_node's
        short path, ``cdr.CommandMatcher``, relies on that: a check that
        depends on the state belongs in :meth:`expects`).
        """
        ep = self._episode
        if ep is None or ep.outcome != _RUNNING:
            raise CommandRejected("not_running", "no episode is running")
        self.check_static(action, clutches, motor_torque)
        if episode != ep.number or step != self.env.steps:
            raise CommandRejected("stale", f"stale command for episode {episode} step {step}; current is "
                                           f"episode {self._episode.number} step {self.step_index}")

    def check_static(self, action: int, clutches, motor_torque: float = 0.0) -> None:
        """The part of :meth:`check_command` that depends on the command alone
        (its action, clutches and motor torque against this actuator), never
        on the episode or the step: a command that passes once passes again."""
        limit = self._motor_limit
        if not (isinstance(motor_torque, (int, float)) and math.isfinite(motor_torque)
                and abs(motor_torque) <= limit):
            what = "the goal task has no motor: motor_torque must be 0" if self.task == "goal" else (
                f"motor_torque must be finite and within +-{limit} N m")
            raise CommandRejected("out_of_range", f"{what}, got {motor_torque!r}")
        if not 0 <= action < (1 << self.n):
            raise CommandRejected("out_of_range", f"action {action} out of range [0, {1 << self.n}) for n={self.n}")
        if len(clutches) != self.n:
            raise CommandRejected("wrong_length", f"clutches has length {len(clutches)}, expected n={self.n}")
        bits = self._bits.get(action)
        if bits is None:
            bits = self._bits[action] = bit_list(action, self.n)
        # a list of bools (what the codec gives) compares as it is; anything else bool by bool
        if not (type(clutches) is list and clutches == bits) and [bool(c) for c in clutches] != bits:
            raise CommandRejected("bits_disagree", f"clutches {[int(bool(c)) for c in clutches]} disagree with "
                                                   f"action {action} (bits {[int(b) for b in bits]})")

    def apply(self, action: int, policy: str = "", motor_torque: float = 0.0) -> StepRecord:
        """Step the running episode under ``action`` (and, for the tracking task,
        ``motor_torque`` N m), both already validated."""
        ep = self._episode
        if ep is None or ep.outcome != _RUNNING:
            raise RuntimeError("no episode is running")
        obs = self._obs
        step = self.env.steps
        if self.task == "goal":
            res, outcome, terminated, truncated, next_obs = self.env.advance(int(action))
            reward = res.reward
        else:
            limit = self.params.plant.motor.torque_limit
            frac = motor_torque / limit if limit else 0.0
            next_obs, reward, terminated, truncated, info = self.env.step(
                (int(action), np.array([frac], dtype=np.float64)))
            next_obs = tuple(next_obs.tolist())
            outcome = int(info["outcome"])
        self._obs = next_obs
        if self.task == "track":
            for k in ENERGY_KEYS:
                if k not in ("elastic", "kinetic", "gravitational"):
                    ep.energy[k] = ep.energy.get(k, 0.0) + float(info[k])
            ep.squared_error += float(info["tracking_error"]) ** 2
            ep.stored_now = float(info["elastic"] + info["kinetic"] + info["gravitational"])
        ep.episode_return += reward
        ep.last_policy = policy
        ended = None
        if terminated or truncated:
            ep.outcome = outcome
        self._state = self._snapshot(reward, outcome, motor_torque if self.task == "track" else 0.0)
        if terminated or truncated:
            ended = self._finish(policy)
        # positional: built every step (the order of TransitionRecord's fields)
        transition = TransitionRecord(ep.number, step, obs, int(action), float(reward), next_obs,
                                      bool(terminated), bool(truncated))
        return StepRecord(transition, self._state, ended)
