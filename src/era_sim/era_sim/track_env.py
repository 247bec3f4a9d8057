"""The tracking task as Gymnasium environments: ``era_sim/ERA-track-v0``.

Follow a reference trajectory (:mod:`era_sim.tasks`: steps with minimum-jerk
transitions, sines, a gait-like cycle, stair descent; with or without an
external load) with the clutches and a small motor, on the plant with losses
(:mod:`era_sim.plant`; YAML ``losses``, ``motor``, ``tracking``).

Action Space
------------
``Tuple(Discrete(2**n), Box(-1, 1, (1,), float32))``: the clutch action
(:mod:`era_sim.layout`) and the motor torque as a fraction of its
``torque_limit``. :class:`DiscreteMotor` turns it into one ``Discrete(2**n *
levels)`` for discrete-action libraries (Stable-Baselines3's DQN, PPO).

Observation Space
-----------------
``Box(float64, (2n + 3 + H,))``: :class:`era_sim.layout.TrackingLayout`
(clutches, spring displacements, angle, velocity, the reference now and at
the next H = ``tracking.lookahead`` control steps).

Rewards
-------
``-(reference - theta)^2 - energy_weight * E``: ``reference`` at the step's
end, ``E`` the electrical energy of the step (motor and clutches, J);
``rewards.invalid`` (-200) when the angle or a spring leaves its range.

Starting State
--------------
At the reference's start, at rest: ``theta = reference(0)``, ``omega = 0``,
clutches all locked, ``x = -r theta``. ``reset(options=...)``:
``reference_trajectory`` (rad per control step, a sequence; the last value
holds past its end) replaces the drawn reference, with ``load_torque`` (N m,
constant; default 0) as its load. An option given as None is not given.

Episode End
-----------
Terminated only out of range (``Outcome.ANGLE_OUT_OF_RANGE`` /
``SPRING_OUT_OF_RANGE``); truncated after ``max_episode_steps``
(``tracking.episode_steps``, 200 = 10 s): registered with Gymnasium's time
limit, which truncates under ``gymnasium.make`` as for ``ERA-v0``.

Info
----
``outcome``, ``steps``, ``reference``, ``tracking_error`` (reference - theta),
``motor_torque`` (N m), ``electrical`` (J, motor + clutches), and every
per-step energy of :data:`era_sim.plant.ENERGY_KEYS`.
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np
import gymnasium as gym
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import VectorEnv
from gymnasium.vector.utils import batch_space

try:  # gymnasium >= 1.1
    from gymnasium.vector import AutoresetMode
except ImportError:  # pragma: no cover
    from gymnasium.vector.vector_env import AutoresetMode

from .layout import tracking_layout
from .model import Outcome
from .params import ActuatorParams, ParamsError, episode_steps_arg, load_params
from .plant import ENERGY_KEYS, Plant
from .tasks import LOAD_KINDS, MIXED, PAIRED, REFERENCE_KINDS, TaskBatch, check_kinds, draw_tasks

__all__ = ["TRACK_ENV_ID", "ERATrackEnv", "ERATrackVectorEnv", "DiscreteMotor", "TRACK_INFO_KEYS"]

TRACK_ENV_ID = "era_sim/ERA-track-v0"
TRACK_INFO_KEYS = ("outcome", "steps", "reference", "tracking_error", "motor_torque", "electrical") + ENERGY_KEYS
_FAILS = (int(Outcome.ANGLE_OUT_OF_RANGE), int(Outcome.SPRING_OUT_OF_RANGE))
_OPTION_KEYS = ("reference_trajectory", "load_torque")


def _tracking_params(n, params_file, params) -> ActuatorParams:
    p = params if params is not None else load_params(n, params_file)
    if p.plant.tracking is None:
        raise ParamsError(f"{p.source}: the tracking task needs a 'tracking' section in the actuator file")
    return p


class _TrackCore:
    """B tracking arms, vectorised: what both envs step."""

    def __init__(self, params: ActuatorParams, B: int, reference: str, load: str,
                 max_episode_steps: Optional[int], episodes_covered: int = 1) -> None:
        self.params = params
        self.plant = Plant(params)
        tr = params.plant.tracking
        self.reference_kind, self.load_kind = reference, load
        check_kinds(reference, load)
        self.lookahead = tr.lookahead
        self.layout = tracking_layout(params.n, tr.lookahead)
        self.max_steps = int(episode_steps_arg(max_episode_steps) or tr.episode_steps)
        # references cover `episodes_covered` episodes (a single env made by gymnasium.make
        # cannot see its TimeLimit, so it covers 4); past that the last value holds
        self.horizon = max(episodes_covered * tr.episode_steps, self.max_steps) + tr.lookahead
        self.B = B
        n = params.n
        self.x = np.zeros((B, n))
        self.theta = np.zeros(B)
        self.omega = np.zeros(B)
        self.clutches = np.zeros(B, dtype=np.int64)
        self.steps = np.zeros(B, dtype=np.int64)
        self.tasks: Optional[TaskBatch] = None
        self._ahead = np.arange(tr.lookahead + 1)[None, :]
        self._sub_t = self.plant.load_offsets       # when the plant samples the load in a step
        # the stored energy (elastic, kinetic, gravitational) of every arm's state, as the
        # plant computes it (its last step's, the reset arms' at their start); None: not yet
        self._stored: Optional[dict] = None
        # (B, H + 1): every arm's reference now and ahead (the observation's), kept from the
        # step that gathered it for the reward; None: gather it again
        self._window: Optional[np.ndarray] = None

    def observe(self) -> np.ndarray:
        if self._window is None:
            self._window = self.tasks.window(self.steps, self.lookahead + 1)
        ref = self._window
        bits = np.take(self.plant.model.action_bits, self.clutches, axis=0)
        return self.layout.build(bits, self.x, self.theta, self.omega, ref)

    def reset_arms(self, idx: np.ndarray, rngs, options: Optional[dict]) -> None:
        tasks = draw_tasks(self.params, rngs, self.horizon, self.reference_kind, self.load_kind)
        if options:
            unknown = set(options) - set(_OPTION_KEYS) - {"reset_mask"}
            if unknown:
                raise ValueError(f"unknown reset option(s) {sorted(unknown)}; known: {list(_OPTION_KEYS)}")
            if options.get("reference_trajectory") is not None:
                torque = options.get("load_torque")
                tasks = self._given_reference(tasks, options["reference_trajectory"], 0.0 if torque is None else torque)
            elif options.get("load_torque") is not None:
                raise ValueError("load_torque: only with reference_trajectory")
        if self.tasks is None:
            self.tasks = tasks if len(idx) == self.B else draw_tasks(
                self.params, [np.random.default_rng(0)] * self.B, self.horizon, self.reference_kind, self.load_kind)
        self.tasks.assign(idx, tasks)
        th0 = tasks.reference[:, 0]
        self.theta[idx] = th0
        self.omega[idx] = 0.0
        self.clutches[idx] = 0
        self.x[idx] = -np.asarray(self.params.r)[None, :] * th0[:, None]
        self.steps[idx] = 0
        if self._window is not None:
            self._window[idx] = tasks.window(np.zeros(len(idx), dtype=np.int64), self.lookahead + 1)
        if self._stored is not None:
            for k, v in self.plant.state_energy(self.x[idx], self.theta[idx], self.omega[idx]).items():
                self._stored[k][idx] = v

    def stored_energy(self, idx) -> dict:
        """The stored energy (J) of arms ``idx`` now: ``elastic``, ``kinetic``, ``gravitational``."""
        if self._stored is not None:
            return {k: v[idx] for k, v in self._stored.items()}
        return self.plant.state_energy(self.x[idx], self.theta[idx], self.omega[idx])

    def _given_reference(self, tasks: TaskBatch, traj, torque) -> TaskBatch:
        arr = reference_angles(self.params, traj, "reference_trajectory")
        ok = not isinstance(torque, bool) and isinstance(torque, (int, float, np.floating, np.integer))
        try:
            ok = ok and math.isfinite(float(torque)) and abs(float(torque)) <= 1e6
        except (OverflowError, ValueError, TypeError):
            ok = False
        if not ok:
            raise ValueError(f"load_torque: expected a finite number of N m within [-1e6, 1e6], got {torque!r:.60}")
        ref = np.full(tasks.reference.shape, arr[-1])
        m = min(arr.size, ref.shape[1])
        ref[:, :m] = arr[:m]
        out = tasks.select(slice(None))
        out.reference = ref
        out.load_constant = np.full(len(out.kind), float(torque))
        out.load_gait[:] = 0.0
        out.load_stair[:] = 0.0
        out.load_kind[:] = LOAD_KINDS.index("constant") if torque else 0
        return out

    def step(self, action: np.ndarray, motor: np.ndarray):
        p = self.params
        t0 = self.steps / p.control_rate_hz
        load = self.tasks.load_at_offsets(t0, self._sub_t)
        # action, motor: checked by the env (int64 in range, float64 in [-1, 1]); the rest is ours
        res = self.plant.step(self.x, self.theta, self.omega, self.clutches, action, motor, load,
                              stored=self._stored, checked=True)
        self.x, self.theta, self.omega = res.x, res.theta, res.omega
        self._stored = {k: res.energy[k].copy() for k in ("elastic", "kinetic", "gravitational")}  # info may be written
        self.clutches = action.astype(np.int64)
        self.steps = self.steps + 1
        self._window = self.tasks.window(self.steps, self.lookahead + 1)
        ref = self._window[:, 0].copy()                 # references_at(steps)
        err = ref - res.theta
        elec = res.electrical
        terminated = (res.outcome == _FAILS[0]) | (res.outcome == _FAILS[1])     # np.isin, ~10x cheaper
        reward = np.where(terminated, p.reward_invalid,
                          -(err * err) - p.plant.tracking.energy_weight * elec)
        info = {"outcome": res.outcome.astype(np.int64), "steps": self.steps.copy(), "reference": ref,
                "tracking_error": err, "motor_torque": res.motor_torque, "electrical": elec, **res.energy}
        return reward, terminated, info


def reference_angles(params: ActuatorParams, values, what: str) -> np.ndarray:
    """``values`` as a non-empty 1-D float64 array of finite angles within the
    arm's range, or ValueError naming ``what`` (anything else: strings, nested
    or ragged lists, huge integers, NaN)."""
    bad = ValueError(f"{what}: expected a non-empty 1-D sequence of finite angles (rad) within "
                     f"[{params.angle_min:.4f}, {params.angle_max:.4f}]")
    if isinstance(values, (str, bytes, dict)) or values is None or isinstance(values, bool):
        raise bad
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise bad from None
    if arr.ndim != 1 or arr.size == 0 or arr.size > 10_000_000 or not np.all(np.isfinite(arr)) \
            or np.any(arr < params.angle_min) or np.any(arr > params.angle_max):
        raise bad
    return arr


class ERATrackEnv(gym.Env):
    """One arm tracking a reference (see the module docstring for the tables).

    Args:
        n: spring count (a preset of the YAML file).
        params_file: optional YAML of the packaged file's shape (with ``tracking``).
        reference: ``mixed`` (default; a kind drawn per episode) or one of
            :data:`era_sim.tasks.REFERENCE_KINDS`.
        load: ``task`` (default: gait and stair references carry their load)
            or one of :data:`era_sim.tasks.LOAD_KINDS`.
        max_episode_steps: truncation (default the YAML's ``tracking.episode_steps``).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, n: int = 5, params_file=None, reference: str = MIXED, load: str = PAIRED,
                 max_episode_steps: Optional[int] = None, render_mode: Optional[str] = None,
                 params: Optional[ActuatorParams] = None) -> None:
        super().__init__()
        check_kinds(reference, load)
        self.params = _tracking_params(n, params_file, params)
        self.n = self.params.n
        self._max_steps_arg = episode_steps_arg(max_episode_steps)
        self._core = _TrackCore(self.params, 1, reference, load, max_episode_steps, episodes_covered=4)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self.action_space = spaces.Tuple((spaces.Discrete(1 << self.n),
                                          spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)))
        low, high = self._core.layout.bounds(self.params)
        self.observation_space = spaces.Box(low, high, dtype=np.float64)

    @property
    def max_episode_steps(self) -> int:
        return self._core.max_steps

    @property
    def truncates_itself(self) -> bool:
        """False under ``gymnasium.make`` without an explicit limit: its TimeLimit truncates."""
        return self._max_steps_arg is not None or self.spec is None

    @property
    def steps(self) -> int:
        """Control steps taken in the running episode."""
        return int(self._core.steps[0])

    @property
    def clutch_mask(self) -> int:
        """The clutches as an action number (bit i = spring i engaged)."""
        return int(self._core.clutches[0])

    @property
    def state(self) -> dict:
        c = self._core
        return {"clutches": int(c.clutches[0]), "spring_displacement": c.x[0].copy(), "angle": float(c.theta[0]),
                "velocity": float(c.omega[0]), "steps": int(c.steps[0]),
                "reference": float(c.tasks.references_at(c.steps)[0]),
                "reference_kind": REFERENCE_KINDS[int(c.tasks.kind[0])],
                "load_kind": LOAD_KINDS[int(c.tasks.load_kind[0])]}

    def check_options(self, options: Optional[dict]) -> None:
        """Raise ``ValueError`` (naming the option) if ``reset(options=...)`` would
        refuse ``options``; checked on a throwaway arm, so nothing here moves."""
        if options is not None and not isinstance(options, dict):
            raise ValueError(f"options must be a dict, got {type(options).__name__}")
        if options:
            _TrackCore(self.params, 1, self._core.reference_kind, self._core.load_kind, 1).reset_arms(
                np.arange(1), [np.random.default_rng(0)], options)

    def observation(self) -> np.ndarray:
        """The current observation (what the last reset or step returned, with
        the look-ahead of a reference replaced since)."""
        return self._core.observe()[0]

    def replace_reference(self, angles, from_step: Optional[int] = None) -> int:
        """Track ``angles`` (rad, one per control step) from control step
        ``from_step`` (default: the current one) on, the last value held past
        their end: a new trajectory replacing the running one at its start.
        Returns the first step replaced. ValueError (nothing changed) for bad angles."""
        c = self._core
        here = int(c.steps[0])
        start = here if from_step is None else int(from_step)
        if start < here:
            start = here            # the past is not rewritten: what is left of it starts now
        arr = reference_angles(self.params, angles, "reference")
        ref = c.tasks.reference
        if start >= ref.shape[1]:
            raise ValueError(f"reference: step {start} lies past the episode's reference ({ref.shape[1]} steps)")
        m = min(arr.size, ref.shape[1] - start)
        ref[0, start:start + m] = arr[:m]
        if m == arr.size:
            ref[0, start + m:] = arr[-1]
        c._window = None                                 # the look-ahead is read again
        return start

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        self.check_options(options)   # refused before the generator or the state moves
        super().reset(seed=seed)
        self._core.reset_arms(np.arange(1), [self.np_random], options)
        return self._core.observe()[0], self._info_at_rest()

    def _info_at_rest(self) -> dict:
        c = self._core
        e = c.plant.state_energy(c.x, c.theta, c.omega)
        info = {k: 0.0 for k in TRACK_INFO_KEYS}
        info.update({k: float(v[0]) for k, v in e.items()})
        ref = float(c.tasks.references_at(c.steps)[0])
        info.update(outcome=0, steps=0, reference=ref, tracking_error=ref - float(c.theta[0]))
        return info

    def step(self, action):
        a, m = _split_action(action, self.n)
        reward, terminated, info = self._core.step(np.array([a], dtype=np.int64), np.array([m], dtype=np.float64))
        term = bool(terminated[0])
        trunc = (not term) and self.truncates_itself and int(self._core.steps[0]) >= self.max_episode_steps
        out = {k: (int(v[0]) if np.asarray(v).dtype.kind in "iu" else float(v[0])) for k, v in info.items()}
        if trunc:
            out["outcome"] = int(Outcome.TIMEOUT)
        return self._core.observe()[0], float(reward[0]), term, trunc, out

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from .render import render_rgb
        c = self._core
        return render_rgb(self.params, int(c.clutches[0]), c.x[0], float(c.theta[0]),
                          float(c.tasks.references_at(c.steps)[0]))


def _split_action(action, n: int):
    """(clutch action int, motor fraction float) of one Tuple action, or ValueError."""
    try:
        a, m = action
    except (TypeError, ValueError):
        raise ValueError(f"action must be a (clutch action, motor) pair, got {action!r}") from None
    arr = np.asarray(a)
    if arr.shape != () or arr.dtype.kind not in "iuf" or not math.isfinite(float(arr)) \
            or not float(arr) == round(float(arr)) or not 0 <= float(arr) < (1 << n):
        raise ValueError(f"clutch action must be an integer in [0, {1 << n}), got {a!r}")
    mv = np.asarray(m, dtype=np.float64).reshape(-1) if np.asarray(m).dtype.kind in "iuf" else np.array([np.nan])
    if mv.shape != (1,) or not np.isfinite(mv[0]) or abs(mv[0]) > 1.0:
        raise ValueError(f"motor must be one number in [-1, 1], got {m!r}")
    return int(arr), float(mv[0])


class ERATrackVectorEnv(VectorEnv):
    """``num_envs`` tracking arms in one numpy step, with autoreset.

    Equal, step for step, to ``num_envs`` :class:`ERATrackEnv` seeded ``seed +
    i`` (NEXT_STEP: an ended arm is reset on its next step, which returns the
    reset observation with reward 0; DISABLED: the caller resets with
    ``reset(options={"reset_mask": ...})``). Actions: a pair of (B,) clutch
    actions and (B, 1) (or (B,)) motor commands. Infos: every key of
    :data:`TRACK_INFO_KEYS` as a (B,) array with its ``_key`` mask.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, n: int = 5, params_file=None, reference: str = MIXED,
                 load: str = PAIRED, max_episode_steps: Optional[int] = None,
                 autoreset_mode=AutoresetMode.NEXT_STEP, params: Optional[ActuatorParams] = None) -> None:
        check_kinds(reference, load)
        self.params = _tracking_params(n, params_file, params)
        self.n = self.params.n
        self.num_envs = int(num_envs)
        if self.num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        mode = AutoresetMode(autoreset_mode) if not isinstance(autoreset_mode, AutoresetMode) else autoreset_mode
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.DISABLED):
            raise ValueError(f"autoreset_mode must be NEXT_STEP or DISABLED, got {mode}")
        self.autoreset_mode = mode
        self.metadata = dict(self.metadata, autoreset_mode=mode)
        self._core = _TrackCore(self.params, self.num_envs, reference, load, max_episode_steps)
        self.max_episode_steps = self._core.max_steps
        self.single_action_space = spaces.Tuple((spaces.Discrete(1 << self.n),
                                                 spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)))
        low, high = self._core.layout.bounds(self.params)
        self.single_observation_space = spaces.Box(low, high, dtype=np.float64)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._rngs = [seeding.np_random(None)[0] for _ in range(self.num_envs)]
        self._autoreset = np.zeros(self.num_envs, dtype=bool)

    def reference_trajectories(self) -> np.ndarray:
        """(num_envs, horizon + 1) copy: every arm's reference (rad) at each control
        step of its episode, as drawn at its last reset (the last value holds past the end)."""
        return self._core.tasks.reference.copy()

    def load_torque_at(self, t) -> np.ndarray:
        """External torque (N m) on each arm at times ``t`` (s) from its episode's start:
        ``t`` (num_envs,) or (num_envs, K)."""
        return self._core.tasks.load_at(t)

    def reset(self, *, seed=None, options: Optional[dict] = None):
        B = self.num_envs
        if options is not None and not isinstance(options, dict):
            raise ValueError(f"options must be a dict, got {type(options).__name__}")
        if options and set(options) - {"reset_mask"}:   # refused before a generator or the state moves
            _TrackCore(self.params, 1, self._core.reference_kind, self._core.load_kind, 1).reset_arms(
                np.arange(1), [np.random.default_rng(0)], {k: v for k, v in options.items() if k != "reset_mask"})
        mask = np.ones(B, dtype=bool)
        if options and options.get("reset_mask") is not None:
            mask = np.asarray(options["reset_mask"], dtype=bool)
            if mask.shape != (B,):
                raise ValueError(f"reset_mask: expected shape ({B},), got {mask.shape}")
        if seed is not None:
            seeds = [seed + i for i in range(B)] if isinstance(seed, (int, np.integer)) else list(seed)
            if len(seeds) != B:
                raise ValueError(f"seed: expected an int or {B} seeds, got {len(seeds)}")
            self._rngs = [seeding.np_random(int(s))[0] for s in seeds]
        idx = np.flatnonzero(mask)
        self._core.reset_arms(idx, [self._rngs[i] for i in idx], options)
        self._autoreset[idx] = False
        c = self._core
        info = {k: np.zeros(B) for k in TRACK_INFO_KEYS}
        info.update(c.plant.state_energy(c.x, c.theta, c.omega))      # what is stored at the start
        info["reference"] = c.tasks.references_at(c.steps)
        info["tracking_error"] = info["reference"] - c.theta
        return c.observe(), _masked(info, mask)

    def step(self, actions):
        B = self.num_envs
        try:
            a, m = actions
        except (TypeError, ValueError):
            raise ValueError("actions must be a pair (clutch actions (B,), motor (B, 1))") from None
        a = np.asarray(a)
        m = np.asarray(m, dtype=np.float64).reshape(-1) if np.asarray(m).dtype.kind in "iuf" else None
        # (reductions rather than whole-array compares; NaN fails every comparison, so is refused)
        if a.shape != (B,) or a.dtype.kind not in "iuf" or (a.dtype.kind == "f" and not np.all(a == np.round(a))) \
                or not (0 <= a.min() and a.max() < (1 << self.n)):
            raise ValueError(f"clutch actions must be {B} integers in [0, {1 << self.n})")
        if m is None or m.shape != (B,) or not np.abs(m).max() <= 1.0:
            raise ValueError(f"motor must be {B} numbers in [-1, 1]")
        core = self._core
        reward, terminated, info = core.step(a.astype(np.int64), m)
        truncated = ~terminated & (core.steps >= self.max_episode_steps)
        info["outcome"] = np.where(truncated, np.int64(Outcome.TIMEOUT), info["outcome"])
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            idx = np.flatnonzero(self._autoreset)
            if idx.size:
                core.reset_arms(idx, [self._rngs[i] for i in idx], None)
                reward = reward.copy()
                reward[idx] = 0.0
                terminated[idx] = False
                truncated[idx] = False
                for k in info:
                    info[k] = np.array(info[k], dtype=np.float64 if k not in ("outcome", "steps") else np.int64)
                    info[k][idx] = 0
                info["reference"][idx] = core.tasks.reference[idx, 0]
                rest = core.stored_energy(idx)
                for k, v in rest.items():        # what is stored at the new start, as reset() reports
                    info[k][idx] = v
            self._autoreset = terminated | truncated
        return core.observe(), reward, terminated, truncated, _masked(info)


def _masked(info: dict, mask: Optional[np.ndarray] = None) -> dict:
    B = len(next(iter(info.values())))
    mask = np.ones(B, dtype=bool) if mask is None else mask
    out = {}
    for k, v in info.items():
        out[k] = v
        out["_" + k] = mask.copy()
    return out


class DiscreteMotor(gym.ActionWrapper):
    """The tracking env with one ``Discrete(2**n * levels)`` action, for
    discrete-action libraries: action ``a`` is clutch action ``a % 2**n`` and
    motor level ``a // 2**n`` of ``levels`` evenly spaced in [-1, 1]
    (``levels`` odd keeps 0, the motor off; default 5: -1, -0.5, 0, 0.5, 1)."""

    def __init__(self, env: gym.Env, levels: int = 5) -> None:
        super().__init__(env)
        if isinstance(levels, bool) or not isinstance(levels, (int, np.integer)) or not 2 <= levels <= 1024:
            raise ValueError(f"levels must be an integer in [2, 1024], got {levels!r}")
        self.clutch_actions = int(env.action_space[0].n)
        self.levels = np.linspace(-1.0, 1.0, int(levels))
        self.action_space = spaces.Discrete(self.clutch_actions * int(levels))

    def action(self, action):
        a = int(action)
        if not 0 <= a < self.action_space.n:
            raise ValueError(f"action must be an integer in [0, {self.action_space.n}), got {action!r}")
        return (a % self.clutch_actions, np.array([self.levels[a // self.clutch_actions]], dtype=np.float32))
