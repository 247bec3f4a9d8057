"""Gymnasium environments of the Energy-Recycling Actuator (ERA).

``ERAEnv`` (id ``era_sim/ERA-v0``) is the report's gym environment;
``ERAVectorEnv`` steps ``B`` of them in one numpy call.  Dynamics and end
conditions live in :mod:`era_sim.model`.

Action Space
------------
``Discrete(2**n)``: the action number; bit ``i`` (least significant first)
engages spring ``i`` (``1``) or locks it (``0``) (:mod:`era_sim.layout`).

Observation Space
-----------------
``Box(float64, shape=(observation_width(n),))``, the fields of
:mod:`era_sim.layout` in its column order: ``clutches`` (n, in [0, 1]),
``spring_displacement`` (n, m), ``angle`` (rad), ``velocity`` (rad/s), ``goal``
(rad, in [angle_min, angle_max]). Displacement, angle and velocity are
unbounded so that a terminal observation (which may lie just past a limit)
stays inside the box; leaving the ranges ends the episode.

Rewards
-------
``-200`` when the angle or any spring leaves its range, ``+100`` when the arm
locks at the goal (``|theta-goal| < 4 deg`` and ``|omega| < 0.05 rad/s``),
otherwise ``-(goal - theta)^2``.

Starting State
--------------
Training distribution: clutches random bits, ``omega ~ U(-0.1, 0.1)``,
``theta ~ U(0.4 angle_min, 0.4 angle_max)``, ``x = -r theta`` (all springs at
rest length for theta), ``goal ~ U(0.8 angle_min, 0.8 angle_max)``.
``reset(options=...)`` overrides any of ``goal``, ``angle``, ``velocity``,
``clutches`` (int bit mask or length-n 0/1 sequence) and
``spring_displacement`` (length n; default ``-r * angle``).  The start draws
are made from the env's generator whether or not options override them, so
a seed gives the same stream either way.

Episode End
-----------
Terminated: ``Outcome.GOAL_REACHED`` / ``ANGLE_OUT_OF_RANGE`` /
``SPRING_OUT_OF_RANGE`` (checked in that order: angle, spring, goal).
Truncated: after ``max_episode_steps`` control steps (default 100 = 5 s);
``info["outcome"]`` is then ``Outcome.TIMEOUT``. Made directly, the env
truncates itself at its ``max_episode_steps`` (the constructor's, else the
YAML's). Made by ``gymnasium.make`` (which registers the packaged YAML's
100 as the spec's ``max_episode_steps``), Gymnasium's ``TimeLimit`` does it,
so ``gymnasium.make(..., max_episode_steps=N)`` gives N-step episodes; the
env cannot see that wrapper, so the step it cuts reports the arm's own
outcome (``RUNNING``) beside ``truncated=True``. (Gymnasium applies a
registered wrapper outside its ``TimeLimit`` only by refusing the batched
``vector_entry_point``, which matters more.)

Info
----
``outcome`` (int, :class:`era_sim.model.Outcome`), ``steps``, ``torque``
(net joint torque at the start of the step), ``elastic_energy``,
``gravitational_energy``, ``kinetic_energy`` (after the step) and
``spring_work`` (work of the springs on the arm during the step).
"""
from __future__ import annotations

from typing import Any, Mapping, NamedTuple, Optional, Sequence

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

from .layout import bits_to_action, observation_layout
from .model import ERAModel, OneStep, Outcome, report_test_starts, start_from_uniforms, start_one
from .params import ActuatorParams, episode_steps_arg, load_params

__all__ = ["Advance", "ERAEnv", "ERAVectorEnv", "ENV_ID", "INFO_KEYS", "STARTS"]

ENV_ID = "era_sim/ERA-v0"
INFO_KEYS = ("outcome", "steps", "torque", "elastic_energy", "gravitational_energy",
             "kinetic_energy", "spring_work")
_OPTION_KEYS = ("goal", "angle", "velocity", "clutches", "spring_displacement")
#: start distributions: the report's training draws, or its test protocol
STARTS = ("train", "report")


def _observation_space(p: ActuatorParams) -> spaces.Box:
    low, high = observation_layout(p.n).bounds(p)
    return spaces.Box(low=low, high=high, dtype=np.float64)


def _clutch_mask(value: Any, n: int, B: Optional[int] = None) -> np.ndarray:
    """Clutches option -> int64 bit masks, shape (B,) (B=None: scalar shape ())."""
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"clutches: expected an int bit mask or a 0/1 sequence of length {n}, got {value!r}")
    arr = np.asarray(value)
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.integer)
                                   or np.issubdtype(arr.dtype, np.floating)
                                   or arr.dtype == bool):
        raise ValueError(f"clutches: expected an int bit mask or a 0/1 sequence of length {n}, got {value!r}")
    if np.issubdtype(arr.dtype, np.floating) and not np.all(np.isfinite(arr)):
        raise ValueError(f"clutches: must be finite, got {value!r}")
    per_env_shape = () if B is None else (B,)
    if arr.shape == per_env_shape or (B is not None and arr.ndim == 0):
        mask = np.broadcast_to(arr, per_env_shape)
        if np.any(mask != np.round(mask)) or np.any(mask < 0) or np.any(mask >= (1 << n)):
            raise ValueError(f"clutches: bit mask must be an integer in [0, {1 << n}), got {value!r}")
        return np.array(mask, dtype=np.int64)
    bits_shape = (n,) if B is None else (B, n)
    if arr.shape == bits_shape or (B is not None and arr.shape == (n,)):
        bits = np.broadcast_to(arr, bits_shape)
        if not np.all((bits == 0) | (bits == 1)):
            raise ValueError(f"clutches: entries must be 0 or 1, got {value!r}")
        return bits_to_action(bits)
    raise ValueError(f"clutches: expected an int bit mask or a 0/1 sequence of length {n}, "
                     f"got shape {arr.shape}")


_OUTCOMES = {int(o): o for o in Outcome}   # Outcome(code) without the enum call
_RUNNING = int(Outcome.RUNNING)


class Advance(NamedTuple):
    """:meth:`ERAEnv.advance`: the model's step (``OneStep``, Python floats),
    the env's outcome code (``TIMEOUT`` when it truncates), the two flags,
    and the next observation as a tuple of floats (``ObservationLayout.values``)."""

    result: OneStep
    outcome: int
    terminated: bool
    truncated: bool
    observation: tuple


def _action_int(action: Any, n: int) -> int:
    """An action as a Python int in [0, 2^n); ValueError otherwise."""
    if isinstance(action, (int, np.integer)) and not isinstance(action, (bool, np.bool_)):
        a = int(action)
    else:
        arr = np.asarray(action)
        if (arr.size != 1 or arr.dtype.kind not in "iuf" or not np.isfinite(arr.reshape(-1)[0])
                or float(arr.reshape(-1)[0]) != int(arr.reshape(-1)[0])):
            raise ValueError(f"action must be an integer in [0, {1 << n}), got {action!r}")
        a = int(arr.reshape(-1)[0])
    if not 0 <= a < (1 << n):
        raise ValueError(f"action must be an integer in [0, {1 << n}), got {action!r}")
    return a


def _float_option(name: str, value: Any, shape, lo=None, hi=None) -> np.ndarray:
    """A reset option as float64: numbers only (no bool, no text), finite, not
    subnormal, within ``[lo, hi]`` when given; ValueError naming ``name``."""
    if isinstance(value, (bool, np.bool_, str, bytes, Mapping)):
        raise ValueError(f"{name}: expected a number, got {value!r}")
    try:
        raw = np.asarray(value)
        if raw.dtype.kind not in "iuf":
            raise TypeError(raw.dtype)
        arr = raw.astype(np.float64)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name}: expected a number, got {value!r}") from None
    if shape is not None and arr.shape not in ((), shape):
        raise ValueError(f"{name}: expected shape {shape} (or a scalar), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite, got {value!r}")
    if np.any((arr != 0.0) & (np.abs(arr) < np.finfo(np.float64).tiny)):
        raise ValueError(f"{name}: subnormal values are refused, got {value!r}")
    if lo is not None and (np.any(arr < lo) or np.any(arr > hi)):
        raise ValueError(f"{name}: must be within [{lo:.6g}, {hi:.6g}], got {value!r}")
    if shape is None:
        return arr.astype(np.float64)
    return np.broadcast_to(arr, shape).astype(np.float64)


_FAILS = (int(Outcome.ANGLE_OUT_OF_RANGE), int(Outcome.SPRING_OUT_OF_RANGE))


def _masks_of(model, x, theta, omega, goal) -> np.ndarray:
    """(B, 2^n) bool: the actions that do not leave the angle or spring range
    in the next control step; all True for a state where every one would."""
    ok = ~np.isin(model.all_actions_core(x, theta, omega, goal)["outcome"], _FAILS)
    ok[~ok.any(axis=1)] = True
    return ok


class _StateMixin:
    """Shared start/observation/info code of the single and the vector env."""

    model: ERAModel
    params: ActuatorParams

    def _apply_options(self, start: dict, options: Optional[dict], B: Optional[int]) -> dict:
        """Override drawn start values (arrays of leading size B or 1) with options."""
        if not options:
            return start
        if not isinstance(options, dict):
            raise ValueError(f"options must be a dict, got {type(options).__name__}")
        p = self.params
        n = p.n
        unknown = set(options) - set(_OPTION_KEYS) - {"reset_mask"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; known: {list(_OPTION_KEYS)}")
        size = 1 if B is None else B
        shape = (size,)
        out = dict(start)
        if options.get("goal") is not None:
            v = options["goal"]
            out["goal"] = _float_option("goal", v if B is not None else [v] if np.ndim(v) == 0 else v,
                                        shape, p.angle_min, p.angle_max)
        if options.get("angle") is not None:
            v = options["angle"]
            out["angle"] = _float_option("angle", v if B is not None else [v] if np.ndim(v) == 0 else v,
                                         shape, p.angle_min, p.angle_max)
            out["x"] = -np.asarray(p.r)[None, :] * out["angle"][:, None]
        if options.get("velocity") is not None:
            v = options["velocity"]
            out["velocity"] = _float_option("velocity", v if B is not None else [v] if np.ndim(v) == 0 else v,
                                            shape, -p.velocity_limit, p.velocity_limit)
        if options.get("clutches") is not None:
            m = _clutch_mask(options["clutches"], n, B)
            out["clutches"] = np.atleast_1d(m)
        if options.get("spring_displacement") is not None:
            # numbers only, checked like every option, then the shape
            v = _float_option("spring_displacement", options["spring_displacement"], None, p.x_min, p.x_max)
            if v.shape not in ((n,), (size, n)):
                raise ValueError(f"spring_displacement: expected length {n}"
                                 + ("" if B is None else f" or shape ({B}, {n})"))
            out["x"] = np.broadcast_to(v, (size, n)).astype(np.float64)
        elif options.get("angle") is not None:
            x = out["x"]
            if np.any(x < p.x_min) or np.any(x > p.x_max):
                raise ValueError("angle: the springs' rest displacement -r*angle is outside "
                                 f"[{p.x_min}, {p.x_max}]")
        return out

    def check_options(self, options: Optional[dict]) -> None:
        """Raise ``ValueError`` (naming the option) if ``reset(options=...)``
        would refuse ``options``; checked on a throwaway draw, so neither the
        state nor the start generator moves."""
        if options is not None:
            self._apply_options(self._draw_starts([np.random.default_rng(0)]), options, None)

    def _init_starts(self, starts: str, report_seed: int) -> None:
        if starts not in STARTS:
            raise ValueError(f"starts must be one of {STARTS}, got {starts!r}")
        self.starts = starts
        self._report_seed = int(report_seed)
        self._report_next = 0
        self._report_cache = None

    def _restart_report(self, seed: Optional[int]) -> None:
        """A reset with a seed restarts the report protocol at start 0 of that seed."""
        if seed is not None:
            self._report_seed, self._report_next, self._report_cache = int(seed), 0, None

    def _take_report_starts(self, start: dict, count: int) -> dict:
        """Replace ``count`` drawn starts by the next report test starts
        (:func:`era_sim.model.report_test_starts`: clutches 0, ``x = -r theta``)."""
        i0 = self._report_next
        cache = self._report_cache
        if cache is None or i0 + count > len(cache[0]):
            size = max(100, 2 * (i0 + count))   # the protocol's rows do not depend on the count
            cache = self._report_cache = report_test_starts(size, self._report_seed, self.params)
        theta, omega, goal = (a[i0:i0 + count] for a in cache)
        self._report_next = i0 + count
        return dict(start, clutches=np.zeros(count, dtype=np.int64), angle=theta.copy(),
                    velocity=omega.copy(), goal=goal.copy(),
                    x=-np.asarray(self.params.r)[None, :] * theta[:, None])

    def _draw_starts(self, rngs: Sequence[np.random.Generator]) -> dict:
        u = np.stack([g.random(self.params.n + 3) for g in rngs])
        s = start_from_uniforms(self.params, u)
        mask = bits_to_action(s.clutches)
        return {"clutches": mask, "x": s.spring_displacement, "angle": s.angle,
                "velocity": s.velocity, "goal": s.goal}

    def _state_info(self, clutches, x, theta, omega) -> dict:
        """Info arrays for start states (no step taken)."""
        m = self.model
        u = m.action_bits[clutches]
        c0 = m.spring_forces_torque(x)
        T0 = np.zeros(theta.shape)
        for i in range(m.n):
            T0 = T0 + u[:, i] * c0[:, i]
        p = self.params
        gml = p.gravity * p.mass * p.length
        return {
            "outcome": np.zeros(theta.shape, dtype=np.int64),
            "steps": np.zeros(theta.shape, dtype=np.int64),
            "torque": T0 - gml * np.cos(theta),
            "elastic_energy": m.elastic_energy(x),
            "gravitational_energy": gml * np.sin(theta),
            "kinetic_energy": 0.5 * p.inertia * omega * omega,
            "spring_work": np.zeros(theta.shape),
        }

    @staticmethod
    def _step_info(res, outcome, steps) -> dict:
        return {
            "outcome": outcome.astype(np.int64),
            "steps": steps.astype(np.int64),
            "torque": res.torque,
            "elastic_energy": res.elastic_energy,
            "gravitational_energy": res.gravitational_energy,
            "kinetic_energy": res.kinetic_energy,
            "spring_work": res.spring_work,
        }


class ERAEnv(_StateMixin, gym.Env):
    """The ERA arm as a Gymnasium env (see the module docstring for the tables).

    Args:
        n: spring count (a preset of the YAML file).
        params_file: optional YAML file of the packaged file's shape.
        max_episode_steps: control steps before truncation (default: YAML, 100).
        render_mode: ``None`` or ``"rgb_array"``.
        params: an :class:`ActuatorParams` instead of ``n``/``params_file``.
        starts: ``"train"`` (the training draws) or ``"report"``: reset ``i``
            (counted from construction or from the last ``reset(seed=s)``,
            which makes ``s`` the protocol's seed) starts at report test
            start ``i`` of seed ``report_seed``, as ``era eval --seed`` does,
            so SB3's ``evaluate_policy`` and ``era eval`` score the same episodes.
        report_seed: the test protocol's seed until a ``reset(seed=...)``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, n: int = 5, params_file=None, max_episode_steps: Optional[int] = None,
                 render_mode: Optional[str] = None, params: Optional[ActuatorParams] = None,
                 starts: str = "train", report_seed: int = 0):
        super().__init__()
        self._init_starts(starts, report_seed)
        self.params = params if params is not None else load_params(n, params_file)
        self.model = ERAModel(self.params)
        self.n = self.params.n
        self._max_steps_arg = episode_steps_arg(max_episode_steps)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self.action_space = spaces.Discrete(1 << self.n)
        self.observation_space = _observation_space(self.params)
        # The one arm's state as Python numbers (what advance steps with);
        # the (1, ...) arrays the shared state methods read are built from it.
        self._c = 0
        self._xs = (-self.params.r * 0.0).tolist()
        self._th = self._om = self._goal_f = 0.0
        self._steps = 0
        self._outcome = Outcome.RUNNING
        self._num_actions = 1 << self.n
        self._bits_list = self.model.action_bits.tolist()
        self._layout = observation_layout(self.n)
        self._refresh_episode_constants()

    def _refresh_episode_constants(self) -> None:
        """What :meth:`advance` reads every step and only a reset changes: the
        truncation rule (``spec`` is set by ``gymnasium.make`` after
        construction, so a reset reads it again; a change mid-episode
        applies from the next reset)."""
        self._truncates = self.truncates_itself
        self._max_steps = self.max_episode_steps

    # the state as the (1, ...) arrays of the methods shared with the vector env
    @property
    def _clutches(self) -> np.ndarray:
        return np.array([self._c], dtype=np.int64)

    @property
    def _x(self) -> np.ndarray:
        return np.array([self._xs], dtype=np.float64)

    @property
    def _theta(self) -> np.ndarray:
        return np.array([self._th])

    @property
    def _omega(self) -> np.ndarray:
        return np.array([self._om])

    @property
    def _goal(self) -> np.ndarray:
        return np.array([self._goal_f])

    def action_masks(self) -> np.ndarray:
        """(2^n,) bool: the actions that do not end the episode by leaving the
        angle or spring range in the next step (all, if every one would): what
        sb3-contrib's MaskablePPO asks an env for."""
        return _masks_of(self.model, self._x, self._theta, self._omega, self._goal)[0]

    @property
    def max_episode_steps(self) -> int:
        """The env's own episode length: the constructor's, else the YAML's."""
        return self._max_steps_arg or int(self.params.max_episode_steps)

    @property
    def truncates_itself(self) -> bool:
        """False when made by ``gymnasium.make`` without an explicit limit:
        its ``TimeLimit`` truncates then (see the module docstring)."""
        return self._max_steps_arg is not None or self.spec is None

    # --- state access (for ROS nodes, tests) -----------------------------
    @property
    def steps(self) -> int:
        """Control steps taken in the running episode."""
        return self._steps

    @property
    def clutch_mask(self) -> int:
        """The clutches as an action number (bit i = spring i engaged)."""
        return self._c

    @property
    def state(self) -> dict:
        """Current state: clutches (int mask), spring_displacement, angle, velocity, goal, steps."""
        return {"clutches": self._c, "spring_displacement": np.array(self._xs, dtype=np.float64),
                "angle": self._th, "velocity": self._om,
                "goal": self._goal_f, "steps": self._steps, "outcome": int(self._outcome)}

    @staticmethod
    def _scalar_info(info: dict) -> dict:
        return {k: (int(v[0]) if v.dtype.kind in "iu" else float(v[0])) for k, v in info.items()}

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        values = self.begin(seed=seed, options=options)
        info = self._scalar_info(self._state_info(self._clutches, self._x, self._theta, self._omega))
        return np.array(values), info

    def begin(self, *, seed: Optional[int] = None, options: Optional[dict] = None) -> tuple:
        """:meth:`reset`'s change of state, without the info dict: the first
        observation as a tuple of floats (``ObservationLayout.values``), for
        the caller :meth:`advance` is for."""
        self.check_options(options)   # refused before the generator or the state moves
        super().reset(seed=seed)
        if not options and self.starts == "train":
            # a training draw alone: _draw_starts's uniforms, turned into the start on Python floats
            self._c, self._xs, self._th, self._om, self._goal_f = start_one(
                self.params, self.np_random.random(self.n + 3))
        else:
            start = self._draw_starts([self.np_random])
            if self.starts == "report":
                self._restart_report(seed)
                start = self._take_report_starts(start, 1)
            start = self._apply_options(start, options, None)
            self._c = int(np.asarray(start["clutches"], dtype=np.int64).reshape(1)[0])
            self._xs = np.asarray(start["x"], dtype=np.float64).reshape(1, self.n)[0].tolist()
            self._th = float(np.asarray(start["angle"], dtype=np.float64).reshape(1)[0])
            self._om = float(np.asarray(start["velocity"], dtype=np.float64).reshape(1)[0])
            self._goal_f = float(np.asarray(start["goal"], dtype=np.float64).reshape(1)[0])
        self._steps = 0
        self._outcome = Outcome.RUNNING
        self._refresh_episode_constants()
        return self._layout.values(self._bits_list[self._c], self._xs, self._th, self._om, self._goal_f)

    def advance(self, action) -> "Advance":
        """:meth:`step`'s change of state, without the observation array and
        the info dict it builds from it: for a caller that steps one arm many
        times a second and reads Python floats (``ArmSession``). The
        result's ``x`` list is the env's own state from then on: read it,
        never write it (the observation tuple is the copy to keep)."""
        act = action if type(action) is int and 0 <= action < self._num_actions else _action_int(action, self.n)
        goal = self._goal_f
        # One arm: the scalar path (bit-identical to ERAModel.step, ~20x faster).
        res = self.model.step_one(self._xs, self._th, self._om, goal, act)
        self._xs, self._th, self._om, self._c = res.x, res.theta, res.omega, act
        self._steps += 1
        terminated = res.outcome != _RUNNING
        truncated = (not terminated) and self._truncates and self._steps >= self._max_steps
        outcome = int(Outcome.TIMEOUT) if truncated else res.outcome
        self._outcome = _OUTCOMES[outcome]
        return Advance(res, outcome, terminated, truncated,
                       self._layout.values(self._bits_list[act], res.x, res.theta, res.omega, goal))

    def step(self, action):
        res, outcome, terminated, truncated, values = self.advance(action)
        info = {"outcome": outcome, "steps": self._steps, "torque": res.torque,
                "elastic_energy": res.elastic_energy, "gravitational_energy": res.gravitational_energy,
                "kinetic_energy": res.kinetic_energy, "spring_work": res.spring_work}
        return np.array(values), res.reward, terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from .render import render_rgb
        return render_rgb(self.params, self._c, np.array(self._xs), self._th, self._goal_f)


class ERAVectorEnv(_StateMixin, VectorEnv):
    """``num_envs`` ERA arms stepped together in one numpy call, with autoreset.

    Equal, step for step, to ``num_envs`` :class:`ERAEnv` seeded ``seed + i``
    (or ``seed[i]``) and reset when done (NEXT_STEP: on the following step,
    which then returns the reset observation with reward 0 and no
    termination; SAME_STEP: in the same step, the terminal observation/info
    under ``infos["final_obs"]`` / ``infos["final_info"]`` with masks
    ``infos["_final_obs"]`` / ``infos["_final_info"]``, as in
    :class:`gymnasium.vector.SyncVectorEnv`; DISABLED: never, the caller
    resets ended envs with ``reset(options={"reset_mask": ...})``).
    ``autoreset_mode`` is a constructor kwarg, and so a ``gymnasium.make_vec``
    kwarg: Gymnasium refuses ``vector_kwargs`` for a vector entry point.

    ``reset(options=...)`` takes the single env's options, each a scalar
    (all envs) or a per-env array (``clutches``: (B,) masks or (B, n) bits),
    and ``reset_mask`` (B,) bool to reset only some envs (the returned info's
    ``_key`` masks are then that mask).
    Infos: every key of :data:`INFO_KEYS` as a (B,) array with its ``_key`` mask.
    ``starts="report"``: the report test starts in turn (a reset's envs in
    index order, then each autoreset in index order), from start 0 of
    ``report_seed`` (or of ``seed`` / ``seed[0]`` after a seeded reset).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20,
                "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, n: int = 5, params_file=None,
                 max_episode_steps: Optional[int] = None, render_mode: Optional[str] = None,
                 autoreset_mode=AutoresetMode.NEXT_STEP, params: Optional[ActuatorParams] = None,
                 starts: str = "train", report_seed: int = 0):
        self._init_starts(starts, report_seed)
        self.params = params if params is not None else load_params(n, params_file)
        self.model = ERAModel(self.params)
        self.n = self.params.n
        self.num_envs = int(num_envs)
        if self.num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.max_episode_steps = int(episode_steps_arg(max_episode_steps) or self.params.max_episode_steps)
        mode = AutoresetMode(autoreset_mode) if not isinstance(autoreset_mode, AutoresetMode) else autoreset_mode
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED):
            raise ValueError(f"autoreset_mode must be NEXT_STEP, SAME_STEP or DISABLED, got {mode}")
        self.autoreset_mode = mode
        self.metadata = dict(self.metadata, autoreset_mode=mode)
        if render_mode is not None and render_mode != "rgb_array":
            raise ValueError(f"render_mode must be 'rgb_array' or None, got {render_mode!r}")
        self.render_mode = render_mode
        self.single_action_space = spaces.Discrete(1 << self.n)
        self.single_observation_space = _observation_space(self.params)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        B = self.num_envs
        self._rngs = [seeding.np_random(None)[0] for _ in range(B)]
        self._clutches = np.zeros(B, dtype=np.int64)
        self._x = np.zeros((B, self.n))
        self._theta = np.zeros(B)
        self._omega = np.zeros(B)
        self._goal = np.zeros(B)
        self._steps = np.zeros(B, dtype=np.int64)
        self._autoreset = np.zeros(B, dtype=bool)

    def _obs(self) -> np.ndarray:
        return self.model.observation(self.model.action_bits[self._clutches], self._x,
                                      self._theta, self._omega, self._goal)

    def action_masks(self) -> np.ndarray:
        """(num_envs, 2^n) bool: per arm, :meth:`ERAEnv.action_masks`."""
        return _masks_of(self.model, self._x, self._theta, self._omega, self._goal)

    def _with_masks(self, info: dict, mask: Optional[np.ndarray] = None) -> dict:
        mask = np.ones(self.num_envs, dtype=bool) if mask is None else mask
        out = {}
        for k, v in info.items():
            out[k] = v
            out["_" + k] = mask.copy()
        return out

    def _reset_envs(self, idx: np.ndarray, options: Optional[dict] = None, rngs=None,
                    dry_run: bool = False) -> dict:
        """Draw starts for env indices ``idx`` (one rng draw each, from ``rngs``
        or the envs' own) and set them (``dry_run``: only check the options)."""
        start = self._draw_starts(rngs if rngs is not None else [self._rngs[i] for i in idx])
        if self.starts == "report" and not dry_run:
            start = self._take_report_starts(start, len(idx))   # in env order, then autoresets in order
        if options:
            opts = {}
            for k, v in options.items():
                if k == "reset_mask":
                    continue
                a = np.asarray(v) if k != "clutches" else v
                if k in ("goal", "angle", "velocity") and np.ndim(a) == 1:
                    if a.shape[0] != self.num_envs:
                        raise ValueError(f"{k}: expected a scalar or {self.num_envs} values, got shape {a.shape}")
                    a = a[idx]
                elif k == "clutches":
                    arr = np.asarray(v)
                    if arr.ndim == 1 and arr.shape[0] == self.num_envs:
                        a = _clutch_mask(arr, self.n, self.num_envs)[idx]   # per-env masks
                    elif arr.ndim == 2:
                        if arr.shape != (self.num_envs, self.n):
                            raise ValueError(f"clutches: expected shape ({self.num_envs}, {self.n}), got {arr.shape}")
                        a = _clutch_mask(arr, self.n, self.num_envs)[idx]   # per-env bits
                    else:  # one mask or one length-n bit vector for all envs
                        a = np.full(len(idx), _clutch_mask(arr, self.n, None), dtype=np.int64)
                elif k == "spring_displacement" and np.ndim(a) == 2:
                    if a.shape[0] != self.num_envs:
                        raise ValueError(f"spring_displacement: expected shape ({self.num_envs}, {self.n})")
                    a = a[idx]
                opts[k] = a
            start = self._apply_options(start, opts, len(idx))
        if dry_run:
            return start
        self._clutches[idx] = start["clutches"]
        self._x[idx] = start["x"]
        self._theta[idx] = start["angle"]
        self._omega[idx] = start["velocity"]
        self._goal[idx] = start["goal"]
        self._steps[idx] = 0
        self._autoreset[idx] = False
        return start

    def reset(self, *, seed=None, options: Optional[dict] = None):
        B = self.num_envs
        if options and options.get("reset_mask") is not None:
            mask = np.asarray(options["reset_mask"], dtype=bool)
            if mask.shape != (B,):
                raise ValueError(f"reset_mask: expected shape ({B},), got {mask.shape}")
        else:
            mask = np.ones(B, dtype=bool)
        idx = np.flatnonzero(mask)
        seeds = None
        if seed is not None:
            seeds = [seed + i for i in range(B)] if isinstance(seed, (int, np.integer)) else list(seed)
            if len(seeds) != B:
                raise ValueError(f"seed: expected an int or {B} seeds, got {len(seeds)}")
        if options:   # refused before any generator or state moves: a dry run on throwaway draws
            self._reset_envs(idx, options, rngs=[np.random.default_rng(0) for _ in idx], dry_run=True)
        if seeds is not None:
            self._rngs = [seeding.np_random(int(s))[0] for s in seeds]
            self._restart_report(seeds[0])
        self._reset_envs(idx, options)
        info = self._state_info(self._clutches, self._x, self._theta, self._omega)
        return self._obs(), self._with_masks(info, mask)   # the info of the envs reset, masked

    def step(self, actions):
        B = self.num_envs
        act = np.asarray(actions)
        if act.shape != (B,) or act.dtype.kind not in "iuf" or not np.all(act == np.round(act)) \
                or np.any(act < 0) or np.any(act >= (1 << self.n)):
            raise ValueError(f"actions must be {B} integers in [0, {1 << self.n}), got {actions!r}")
        act = act.astype(np.int64)
        res = self.model.step(self._x, self._theta, self._omega, self._goal, act)
        self._x, self._theta, self._omega = res.x, res.theta, res.omega
        self._clutches = act.copy()
        self._steps = self._steps + 1
        terminated = res.outcome != Outcome.RUNNING
        truncated = ~terminated & (self._steps >= self.max_episode_steps)
        outcome = np.where(truncated, np.int64(Outcome.TIMEOUT), res.outcome.astype(np.int64))
        reward = res.reward.copy()
        info = self._step_info(res, outcome, self._steps)

        if self.autoreset_mode == AutoresetMode.DISABLED:
            # the caller resets ended envs: reset(options={"reset_mask": terminated | truncated})
            return self._obs(), reward, terminated, truncated, self._with_masks(info)
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            idx = np.flatnonzero(self._autoreset)
            if idx.size:
                self._reset_envs(idx)
                rinfo = self._state_info(self._clutches[idx], self._x[idx], self._theta[idx],
                                         self._omega[idx])
                for k in info:
                    info[k] = info[k].copy()
                    info[k][idx] = rinfo[k]
                reward[idx] = 0.0
                terminated[idx] = False
                truncated[idx] = False
            self._autoreset = terminated | truncated
            return self._obs(), reward, terminated, truncated, self._with_masks(info)

        # SAME_STEP
        done = terminated | truncated
        infos = self._with_masks(info)
        if done.any():
            idx = np.flatnonzero(done)
            final_obs_all = self._obs()
            final_obs = np.full(B, None, dtype=object)
            for i in idx:
                final_obs[i] = final_obs_all[i]
            infos["final_obs"] = final_obs
            infos["_final_obs"] = done.copy()
            infos["final_info"] = self._with_masks({k: v.copy() for k, v in info.items()}, done.copy())
            infos["_final_info"] = done.copy()
            self._reset_envs(idx)
            rinfo = self._state_info(self._clutches[idx], self._x[idx], self._theta[idx], self._omega[idx])
            for k in info:
                arr = infos[k].copy()
                arr[idx] = rinfo[k]
                infos[k] = arr
        return self._obs(), reward, terminated, truncated, infos

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from .render import render_rgb
        return [render_rgb(self.params, int(self._clutches[i]), self._x[i], float(self._theta[i]),
                           float(self._goal[i])) for i in range(self.num_envs)]
