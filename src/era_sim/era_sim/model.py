"""ERA dynamics: the published explicit-Euler model, vectorised.

A 1-DOF arm (point mass ``m`` at length ``L``, inertia ``J = m L^2``) is
driven by ``n`` affine springs (force ``k_i x_i + b_i``) wrapped on radius
``r_i``.  Each spring is either *engaged* (clutched to the output; it
stretches/relaxes with the joint) or *locked* (held in place, keeping its
elastic energy).  Angles are radians, ``theta = 0`` is the arm horizontal.

The action (an integer in ``[0, 2^n)``, bit ``i`` engaging spring ``i``) and
the observation are defined in :mod:`era_sim.layout`, their one owner.

One control step (``substeps = 1 / (rate * dt) = 5`` Euler substeps with the
action held), exactly as published::

    for each substep:
        F      = u * (k * x + b)
        tau    = r . F - g m L cos(theta)
        theta' = theta + dt * omega        # OLD omega
        x'     = x - dt * u * r * omega    # OLD omega
        omega' = omega + dt * tau / J      # tau of the OLD state

End conditions (checked after the control step, in this order)
--------------------------------------------------------------
=====  ======================  =======================================  ==========
code   Outcome                 condition                                reward
=====  ======================  =======================================  ==========
2      ANGLE_OUT_OF_RANGE      theta < angle_min or theta > angle_max   -200
3      SPRING_OUT_OF_RANGE     any x > x_max or any x < x_min           -200
1      GOAL_REACHED            goal-window < theta < goal+window and    +100
                               abs(omega) < lock_velocity
0      RUNNING                 otherwise                                -(goal-theta)^2
4      TIMEOUT                 (environment only: step limit reached)
5      ABORTED                 (ROS side: cancelled from outside)
=====  ======================  =======================================  ==========

Fast paths
----------
With ``u`` fixed over a control step the spring torque at substep ``s`` is
``u.(r (k x0 + b)) - (u.(r^2 k)) S_s`` with ``S_s`` the running sum of
``dt * omega``, so the 5 substeps run on one scalar per arm (or per arm and
action).  :meth:`ERAModel.step` steps ``B`` arms, each under its own action;
:meth:`ERAModel.step_all_actions` steps one state under all ``2^n`` actions,
with subset sums built by doubling (``A[2^j:2^(j+1)] = A[:2^j] + c_j``), and
the spring-range check done as an interval check on ``S``
(``x_min <= x0_i - r_i S <= x_max`` for every engaged spring; locked springs
must already be in range).  The results equal the literal loop
:func:`reference_step` to rounding (~1e-12); the per-arm subset sums are
accumulated in spring order in both paths so that ``step`` and
``step_all_actions`` give bit-identical ``theta``/``omega``/``reward`` for
the same action, and a batch of ``B`` arms gives bit-identical results to
``B`` single-arm calls (same code path, no BLAS reductions).

Energy bookkeeping (per arm, after the step unless noted)
----------------------------------------------------------
* ``elastic_energy`` = sum_i (k_i x_i^2 / 2 + b_i x_i)  (integral of k x + b from 0)
* ``gravitational_energy`` = m g L sin(theta)
* ``kinetic_energy`` = J omega^2 / 2
* ``spring_work`` = sum over substeps of (spring torque) * dt * omega_old: the
  work done by the springs on the arm in the step, consistent with the Euler
  scheme (``elastic(before) - elastic(after) = spring_work - sum k (dx)^2/2``).
* ``torque`` = net joint torque at the START of the step under the action
  (``r.(u (k x0 + b)) - g m L cos(theta0)``); ``spring_torque`` = its spring part.
"""
from __future__ import annotations

import math
from enum import IntEnum
from typing import NamedTuple, Optional, Tuple

import numpy as np

from .layout import action_bits, action_to_bits, observation_layout
from .params import ActuatorParams, load_params

__all__ = [
    "Outcome",
    "StepResult",
    "OneStep",
    "ERAModel",
    "subset_sums",
    "Start",
    "reference_step",
    "training_start",
    "start_from_uniforms",
    "start_one",
    "report_test_starts",
]


class Outcome(IntEnum):
    """End state of a control step / episode (ROS messages use these numbers)."""

    RUNNING = 0
    GOAL_REACHED = 1
    ANGLE_OUT_OF_RANGE = 2
    SPRING_OUT_OF_RANGE = 3
    TIMEOUT = 4
    ABORTED = 5


# Outcome's numbers as plain ints, for step_one (no IntEnum member lookup and int() a step)
_RUNNING, _GOAL = int(Outcome.RUNNING), int(Outcome.GOAL_REACHED)
_ANGLE_OUT, _SPRING_OUT = int(Outcome.ANGLE_OUT_OF_RANGE), int(Outcome.SPRING_OUT_OF_RANGE)


class StepResult:
    """Result of one control step (arrays over arms, or over actions).

    Fields: ``x`` (new spring_displacement, ``(..., n)``), ``theta``,
    ``omega``, ``reward``, ``outcome`` (int8 codes of :class:`Outcome`),
    ``torque`` (net joint torque at the start of the step), ``spring_torque``,
    ``elastic_energy``, ``gravitational_energy``, ``kinetic_energy`` (new
    state) and ``spring_work`` (over the step).
    """

    __slots__ = ("x", "theta", "omega", "reward", "outcome", "torque", "spring_torque",
                 "elastic_energy", "gravitational_energy", "kinetic_energy", "spring_work")

    def __init__(self, **kw):
        for k in self.__slots__:
            setattr(self, k, kw[k])

    @property
    def terminated(self) -> np.ndarray:
        return self.outcome != Outcome.RUNNING

    def __getitem__(self, idx) -> "StepResult":
        """Select arms (or actions) from every field."""
        return StepResult(**{k: getattr(self, k)[idx] for k in self.__slots__})

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__slots__}


class OneStep(NamedTuple):
    """:meth:`ERAModel.step_one` result: Python floats (``x``: list of n)."""

    x: list
    theta: float
    omega: float
    reward: float
    outcome: int
    torque: float
    spring_torque: float
    elastic_energy: float
    gravitational_energy: float
    kinetic_energy: float
    spring_work: float


def _rowsum_seq(M: np.ndarray) -> np.ndarray:
    """Sum over the last axis in column order (deterministic, shape-independent)."""
    acc = np.zeros(M.shape[:-1], dtype=np.float64)
    for i in range(M.shape[-1]):
        acc = acc + M[..., i]
    return acc


def subset_sums(c: np.ndarray) -> np.ndarray:
    """``out[..., a] = sum_{i in a} c[..., i]`` over the last axis (m wide), for
    every bit set ``a`` of the m entries: (..., 2^m), accumulated in index order."""
    c = np.asarray(c, dtype=np.float64)
    out = np.zeros(c.shape[:-1] + (1 << c.shape[-1],), dtype=np.float64)
    for j in range(c.shape[-1]):
        h = 1 << j
        out[..., h:2 * h] = out[..., :h] + c[..., j:j + 1]
    return out


class ERAModel:
    """Vectorised ERA dynamics built from :class:`ActuatorParams`."""

    def __init__(self, params: Optional[ActuatorParams] = None, n: int = 5,
                 params_file=None):
        if params is None:
            params = load_params(n, params_file)
        p = params
        self.params = p
        self.n = p.n
        self.num_actions = 1 << p.n
        self.action_bits = action_bits(p.n)                     # (A, n), read-only
        self.layout = observation_layout(p.n)
        self._k = np.asarray(p.k, dtype=np.float64)
        self._b = np.asarray(p.b, dtype=np.float64)
        self._r = np.asarray(p.r, dtype=np.float64)
        self._kr2 = self._r * self._r * self._k                 # r^2 k per spring
        self.engaged_radius = self.action_bits * self._r         # (A, n) u*r
        # subset sums of r^2 k over engaged springs, in spring order (doubling)
        self.stiffness_table = subset_sums(self._kr2)     # (A,)
        self.stiffness_table.setflags(write=False)
        self._stiffness_abs = subset_sums(np.abs(self._kr2))   # >= |stiffness_table| (lock bounds)
        self._gml = p.gravity * p.mass * p.length
        self._J = p.inertia
        self._dt = p.dt
        self._steps = p.substeps
        self._half_k = 0.5 * self._k
        # Python-float copies for step_one
        self._scalar = {"k": self._k.tolist(), "b": self._b.tolist(), "r": self._r.tolist(),
                        "ur": self.engaged_radius.tolist(), "half_k": self._half_k.tolist(),
                        "stiffness": self.stiffness_table.tolist()}

    # ------------------------------------------------------------------
    def spring_constants(self, rows: int) -> dict:
        """The per-spring constants ``r``, ``k``, ``b``, ``half_k`` repeated to
        (rows, n), read-only (the last size asked for is kept): for
        :meth:`spring_forces_torque` and :meth:`elastic_energy` on (rows, n)
        arrays. The same products, element by element, so the same bits; but
        numpy broadcasting an n-wide row over a batch runs its inner loop n
        elements at a time, ~5x slower at n = 5 than two full arrays."""
        rows = int(rows)
        cached = getattr(self, "_tiles", None)
        if cached is None or cached[0] != rows:
            tiles = {}
            for name, v in (("r", self._r), ("k", self._k), ("b", self._b), ("half_k", self._half_k)):
                a = np.ascontiguousarray(np.broadcast_to(v, (rows, self.n)))
                a.setflags(write=False)
                tiles[name] = a
            cached = self._tiles = (rows, tiles)
        return cached[1]

    def spring_forces_torque(self, x: np.ndarray, constants: Optional[dict] = None) -> np.ndarray:
        """Per-spring torque contribution ``r (k x + b)`` for displacements x[..., n]
        (``constants``: :meth:`spring_constants` of x's rows, for speed)."""
        c = constants
        r, k, b = (self._r, self._k, self._b) if c is None else (c["r"], c["k"], c["b"])
        return r * (k * x + b)

    def elastic_energy(self, x: np.ndarray, constants: Optional[dict] = None) -> np.ndarray:
        """sum_i k_i x_i^2/2 + b_i x_i over the last axis (``constants``: as
        :meth:`spring_forces_torque`)."""
        x = np.asarray(x, dtype=np.float64)
        half_k, b = (self._half_k, self._b) if constants is None else (constants["half_k"], constants["b"])
        return _rowsum_seq((half_k * x + b) * x)

    def _integrate(self, T0, K, theta, omega):
        dt, J, gml = self._dt, self._J, self._gml
        S = np.zeros(np.broadcast(T0, theta).shape)
        work = np.zeros_like(S)
        for _ in range(self._steps):
            tau_s = T0 - K * S
            tau = tau_s - gml * np.cos(theta)
            dth = dt * omega
            work = work + tau_s * dth
            theta = theta + dth
            S = S + dth
            omega = omega + dt * (tau / J)
        return theta, omega, S, work

    def _angle_and_goal(self, theta, omega, goal):
        """(angle out of range, locked at the goal, goal - theta): the reward's parts."""
        p = self.params
        angle_bad = (theta < p.angle_min) | (theta > p.angle_max)
        goal_ok = ((goal - p.goal_window < theta) & (theta < goal + p.goal_window)
                   & (np.abs(omega) < p.lock_velocity))
        return angle_bad, goal_ok, goal - theta

    def _classify(self, theta, omega, goal, spring_bad):
        p = self.params
        angle_bad, goal_ok, d = self._angle_and_goal(theta, omega, goal)
        reward = np.where(angle_bad | spring_bad, p.reward_invalid,
                          np.where(goal_ok, p.reward_goal, -(d * d)))
        outcome = np.where(angle_bad, np.int8(Outcome.ANGLE_OUT_OF_RANGE),
                           np.where(spring_bad, np.int8(Outcome.SPRING_OUT_OF_RANGE),
                                    np.where(goal_ok, np.int8(Outcome.GOAL_REACHED),
                                             np.int8(Outcome.RUNNING)))).astype(np.int8)
        return reward, outcome

    # ------------------------------------------------------------------
    def step(self, x, theta, omega, goal, action) -> StepResult:
        """Step ``B`` arms, arm ``j`` under ``action[j]``, one control step.

        ``x``: (B, n); ``theta``, ``omega``, ``goal``, ``action``: (B,).
        Returns a :class:`StepResult` of (B,) arrays (``x`` is (B, n)).
        """
        x = np.asarray(x, dtype=np.float64)
        theta = np.asarray(theta, dtype=np.float64)
        omega = np.asarray(omega, dtype=np.float64)
        goal = np.asarray(goal, dtype=np.float64)
        action = np.asarray(action, dtype=np.int64)
        if x.ndim != 2 or x.shape[1] != self.n:
            raise ValueError(f"x must have shape (B, {self.n}), got {x.shape}")
        if np.any(action < 0) or np.any(action >= self.num_actions):
            raise ValueError(f"action out of range [0, {self.num_actions})")
        u = self.action_bits[action]                            # (B, n)
        c0 = self.spring_forces_torque(x)                       # (B, n)
        T0 = np.zeros(theta.shape, dtype=np.float64)
        for i in range(self.n):
            T0 = T0 + u[:, i] * c0[:, i]
        K = self.stiffness_table[action]
        th, om, S, work = self._integrate(T0, K, theta, omega)
        x_new = x - self.engaged_radius[action] * S[:, None]
        p = self.params
        spring_bad = np.any(x_new > p.x_max, axis=1) | np.any(x_new < p.x_min, axis=1)
        reward, outcome = self._classify(th, om, goal, spring_bad)
        return StepResult(
            x=x_new, theta=th, omega=om, reward=reward, outcome=outcome,
            torque=T0 - self._gml * np.cos(theta), spring_torque=T0,
            elastic_energy=self.elastic_energy(x_new),
            gravitational_energy=self._gml * np.sin(th),
            kinetic_energy=0.5 * self._J * om * om,
            spring_work=work,
        )

    def step_one(self, x, theta: float, omega: float, goal: float, action: int) -> "OneStep":
        """Step ONE arm under ``action`` with Python floats (no numpy calls).

        For a single arm the numpy path is dominated by per-call overhead
        (about 100 us a step); this path does the same floating-point
        operations in the same order on Python floats, so its results are
        bit-identical to :meth:`step` (tested), in about a tenth of the time.
        ``x`` is a sequence of n floats (a ``list`` of Python floats is read
        as it is, never written); returns a :class:`OneStep`.
        """
        if not 0 <= action < self.num_actions:
            raise ValueError(f"action out of range [0, {self.num_actions})")
        c = self._scalar
        k, b, r, ur, half_k = c["k"], c["b"], c["r"], c["ur"][action], c["half_k"]
        n = self.n
        # a list (of Python floats) is read as it is, never written: x_new is a new list
        xs = (x if type(x) is list else x.tolist() if isinstance(x, np.ndarray) and x.ndim == 1
              and x.dtype == np.float64 else [float(v) for v in x])
        if len(xs) != n:
            raise ValueError(f"x must have n = {n} springs, got {len(xs)}")
        T0 = 0.0
        for i in range(n):
            if ur[i] != 0.0:  # u_i = 1: u_i * c0_i == c0_i exactly; u_i = 0 adds +-0.0
                T0 = T0 + r[i] * (k[i] * xs[i] + b[i])
        K = c["stiffness"][action]
        dt, J, gml = self._dt, self._J, self._gml
        th, om, S, work = float(theta), float(omega), 0.0, 0.0
        cos = math.cos
        for _ in range(self._steps):
            tau_s = T0 - K * S
            tau = tau_s - gml * cos(th)
            dth = dt * om
            work = work + tau_s * dth
            th = th + dth
            S = S + dth
            om = om + dt * (tau / J)
        p = self.params
        x_max, x_min = p.x_max, p.x_min
        # the springs after the step, their range and their energy in one pass
        # (each sum in the order of the springs, as the batched step adds them)
        spring_bad = False
        x_new = []
        elastic = 0.0
        for xi, ui, hk, bi in zip(xs, ur, half_k, b):
            v = xi - ui * S
            x_new.append(v)
            if v > x_max or v < x_min:
                spring_bad = True
            elastic = elastic + (hk * v + bi) * v
        angle_bad = th < p.angle_min or th > p.angle_max
        goal_ok = (goal - p.goal_window < th) and (th < goal + p.goal_window) and abs(om) < p.lock_velocity
        if angle_bad:
            reward, outcome = p.reward_invalid, _ANGLE_OUT
        elif spring_bad:
            reward, outcome = p.reward_invalid, _SPRING_OUT
        elif goal_ok:
            reward, outcome = p.reward_goal, _GOAL
        else:
            d = goal - th
            reward, outcome = -(d * d), _RUNNING
        # positional (x, theta, omega, reward, outcome, torque, spring_torque, elastic,
        # gravitational, kinetic, spring_work): a keyword NamedTuple call costs 2x
        return OneStep(x_new, th, om, float(reward), outcome, T0 - gml * cos(float(theta)), T0,
                       elastic, gml * math.sin(th), 0.5 * J * om * om, work)

    def all_actions_core(self, x, theta, omega, goal):
        """Batched all-action step of B states under all 2^n actions: x (B, n);
        theta, omega, goal (B,). Returns a dict of (B, A) fields (``theta``,
        ``omega``, ``S`` the running sum of ``dt * omega``, ...)."""
        p = self.params
        c0 = self.spring_forces_torque(x)                       # (B, n)
        T0 = subset_sums(c0)                              # (B, A)
        th, om, S, work = self._integrate(T0, self.stiffness_table, theta[:, None], omega[:, None])
        # spring range as an interval on S: engaged spring i is valid for
        # (x0_i - x_max)/r_i <= S <= (x0_i - x_min)/r_i; a locked one iff x0_i in range
        lo_on = (x - p.x_max) / self._r
        hi_on = (x - p.x_min) / self._r
        ok_off = (x <= p.x_max) & (x >= p.x_min)
        lo_off = np.where(ok_off, -np.inf, np.inf)
        hi_off = np.where(ok_off, np.inf, -np.inf)
        B, A = T0.shape
        LO = np.full((B, A), -np.inf)
        HI = np.full((B, A), np.inf)
        for j in range(self.n):
            h = 1 << j
            LO[:, h:2 * h] = np.maximum(LO[:, :h], lo_on[:, j:j + 1])
            HI[:, h:2 * h] = np.minimum(HI[:, :h], hi_on[:, j:j + 1])
            LO[:, :h] = np.maximum(LO[:, :h], lo_off[:, j:j + 1])
            HI[:, :h] = np.minimum(HI[:, :h], hi_off[:, j:j + 1])
        spring_bad = ~((S >= LO) & (S <= HI))
        reward, outcome = self._classify(th, om, goal[:, None], spring_bad)
        return dict(theta=th, omega=om, S=S, work=work, T0=T0, reward=reward, outcome=outcome)

    #: actions integrated at a time by :meth:`_one_state_integrate`: its six
    #: scratch arrays (64 KB each) stay in the core's cache, where whole
    #: 2^16-wide temporaries (512 KB each) did not
    INTEGRATE_CHUNK = 8192

    def _one_state_integrate(self, x, theta: float, omega: float):
        """Every action from ONE state: ``(T0, theta, omega, S)``, each (2^n,).

        The same operations in the same order as :meth:`_integrate` (so the
        same bits), in place, ``INTEGRATE_CHUNK`` actions at a time. theta and
        omega start as Python floats and become arrays once the actions'
        torques differ (omega after substep 1, theta after 2)."""
        T0 = subset_sums(self.spring_forces_torque(x))     # (A,)
        A = T0.shape[0]
        out_th, out_om, out_S = np.empty(A), np.empty(A), np.empty(A)
        ch = min(A, self.INTEGRATE_CHUNK)
        scratch = (np.empty(ch), np.empty(ch), np.empty(ch))
        for c in range(0, A, ch):
            e = min(A, c + ch)
            self._integrate_chunk(T0[c:e], self.stiffness_table[c:e], theta, omega,
                                  out_th[c:e], out_om[c:e], out_S[c:e], [b[:e - c] for b in scratch])
        return T0, out_th, out_om, out_S

    def _integrate_chunk(self, T0, K, theta: float, omega: float, out_th, out_om, out_S, scratch):
        """:meth:`_one_state_integrate` for one chunk of actions, into ``out_*``."""
        dt, J, gml = self._dt, self._J, self._gml
        tau, tmp, dth = scratch
        S, th, om = 0.0, theta, omega
        for _ in range(self._steps):
            np.multiply(K, S, out=tmp)
            np.subtract(T0, tmp, out=tau)                       # tau_s = T0 - K S
            if isinstance(th, np.ndarray):                      # tau = tau_s - gml cos(theta)
                np.cos(th, out=tmp)
                np.multiply(tmp, gml, out=tmp)
                np.subtract(tau, tmp, out=tau)
            else:
                np.subtract(tau, gml * math.cos(th), out=tau)
            if isinstance(om, np.ndarray):                      # dth = dt omega (old omega)
                np.multiply(om, dt, out=dth)
                d = dth
            else:
                d = dt * om
            if isinstance(th, np.ndarray) or isinstance(d, np.ndarray):
                np.add(th, d, out=out_th)
                th = out_th
            else:
                th = th + d
            if isinstance(S, np.ndarray) or isinstance(d, np.ndarray):
                np.add(S, d, out=out_S)
                S = out_S
            else:
                S = S + d
            np.divide(tau, J, out=tau)                          # omega += dt (tau / J)
            np.multiply(tau, dt, out=tau)
            np.add(om, tau, out=out_om)
            om = out_om
        if not isinstance(th, np.ndarray):
            out_th[:] = th
        if not isinstance(S, np.ndarray):
            out_S[:] = S

    def _direct_spring_check(self) -> bool:
        """Whether one-state spring checks use the new displacements (small
        2^n * n) rather than the interval bounds of :meth:`all_actions_core`."""
        return self.num_actions * self.n <= (1 << 14)

    def one_state_rewards(self, x, theta: float, omega: float, goal: float
                          ) -> Tuple[np.ndarray, np.ndarray]:
        """One-step reward and start torque of every action for ONE state, lean.

        What a controller needs at every decision: the same numbers as
        :meth:`all_action_rewards` for B = 1 (the integration is the same
        elementwise arithmetic on the same subset sums), with fewer, 1-D numpy
        calls. The first substep is shared by all actions (theta moves with
        the old omega), and for small ``2^n * n`` the spring check is done
        directly on the new displacements rather than by interval bounds.
        Returns ``(reward, torque)``, each (2^n,).
        """
        p = self.params
        x = np.asarray(x, dtype=np.float64).reshape(self.n)
        theta, omega, goal = float(theta), float(omega), float(goal)
        gml = self._gml
        if not self._direct_spring_check():
            r = self.all_actions_core(x[None, :], np.array([theta]), np.array([omega]), np.array([goal]))
            return r["reward"][0], r["T0"][0] - gml * math.cos(theta)
        T0, th, om, S = self._one_state_integrate(x, theta, omega)
        x_new = x - self.engaged_radius * S[:, None]
        spring_bad = (x_new > p.x_max).any(axis=1) | (x_new < p.x_min).any(axis=1)
        reward, _ = self._classify(th, om, goal, spring_bad)
        return reward, T0 - gml * math.cos(theta)

    def greedy_action(self, x, theta: float, omega: float, goal: float, max_probes: int = 8) -> int:
        """``argmax(one_state_rewards(...)[0])`` (lowest action on ties), faster.

        The reward is computed for every action without the spring-range
        check (the expensive (2^n, n) part); then the best action is checked
        alone, with the same arithmetic, and if one of its springs leaves the
        range it is marked invalid and the next best is tried. Each candidate
        taken this way is the first maximum of the full reward, because the
        unchecked rewards are upper bounds of the checked ones. After
        ``max_probes`` refusals, or when the best left is itself invalid, it
        falls back to the full computation. Equal to the full argmax (tested).
        """
        p = self.params
        x = np.asarray(x, dtype=np.float64).reshape(self.n)
        theta, omega, goal = float(theta), float(omega), float(goal)
        T0, th, om, S = self._one_state_integrate(x, theta, omega)
        angle_bad, goal_ok, d = self._angle_and_goal(th, om, goal)
        reward = np.where(angle_bad, p.reward_invalid, np.where(goal_ok, p.reward_goal, -(d * d)))
        xs = x.tolist()
        ur = self._scalar["ur"]
        r = self._scalar["r"]
        x_max, x_min, invalid = p.x_max, p.x_min, p.reward_invalid
        direct = self._direct_spring_check()
        for _ in range(max_probes):
            a = int(np.argmax(reward))
            if not reward[a] > invalid:
                break
            s_a = float(S[a])
            u = ur[a]
            if direct:
                bad = False
                for i in range(self.n):
                    v = xs[i] - u[i] * s_a
                    if v > x_max or v < x_min:
                        bad = True
                        break
            else:   # the interval bounds of all_actions_core, one action
                lo, hi = -math.inf, math.inf
                for i in range(self.n):
                    if u[i] != 0.0:
                        lo = max(lo, (xs[i] - x_max) / r[i])
                        hi = min(hi, (xs[i] - x_min) / r[i])
                    elif not (x_min <= xs[i] <= x_max):
                        lo, hi = math.inf, -math.inf
                bad = not (s_a >= lo and s_a <= hi)
            if not bad:
                return a
            reward[a] = invalid
        return int(np.argmax(self.one_state_rewards(x, theta, omega, goal)[0]))

    #: rounding allowance of the lock bounds: relative, then absolute (rad, rad/s); far above
    #: the rounding of a few substeps, far below any window
    _LOCK_SLACK = (1e-6, 1e-9)

    def _one_state(self, x, theta, omega, goal=0.0):
        """One state for the lock's methods: ``(x, theta, omega, goal, c0, bounds)``,
        ``c0`` each spring's torque ``r (k x + b)``, ``bounds`` :meth:`_reach_bounds`'s."""
        x = np.asarray(x, dtype=np.float64).reshape(self.n)
        c0 = self.spring_forces_torque(x)
        return x, float(theta), float(omega), float(goal), c0, self._reach_bounds(c0, float(omega))

    def _reach_bounds(self, c0, omega: float):
        """Bounds over every action for one state (``c0``: each spring's torque
        ``r (k x + b)``): ``(w_b, d_b, t_max, k_max)``;
        ``w_b``, ``d_b`` lists over substeps 0..N with ``|omega_s - omega| <=
        w_b[s]`` and ``|S_s - s dt omega| <= d_b[s]`` (S_s the running sum of
        ``dt omega``), from ``|T0| + gml <= t_max = sum |r (k x + b)| + gml``
        and ``|K| <= k_max = sum |r^2 k|``."""
        t_max = self._gml + float(np.abs(c0).sum())
        k_max = float(self._stiffness_abs[-1])                        # every spring engaged
        dt, J = self._dt, self._J
        w_b, d_b = [0.0], [0.0]
        for _ in range(self._steps):
            s_b = abs(omega) * dt * (len(d_b) - 1) + d_b[-1]          # |S_s| <= s dt |omega| + d_b[s]
            d_b.append(d_b[-1] + dt * w_b[-1])
            w_b.append(w_b[-1] + dt * (t_max + k_max * s_b) / J)
        return w_b, d_b, t_max, k_max

    def lock_reachable(self, x, theta: float, omega: float, goal: float) -> bool:
        """False only if no action can end this step locked at the goal.

        A sound bound, no search (:meth:`_reach_bounds`): the substeps cannot
        move theta by more than ``N dt |omega| + d_b[N]`` or omega by more
        than ``w_b[N]``; a lock needs theta within the goal window and
        ``|omega| < lock_velocity`` afterwards. Widened by ``_LOCK_SLACK``."""
        _, theta, omega, goal, _, bounds = self._one_state(x, theta, omega, goal)
        return self._reachable(theta, omega, goal, bounds)

    def _reachable(self, theta: float, omega: float, goal: float, bounds) -> bool:
        p = self.params
        w_b, d_b, _, _ = bounds
        rel, eps = 1.0 + self._LOCK_SLACK[0], self._LOCK_SLACK[1]
        s_b = self._steps * self._dt * abs(omega) + d_b[-1]
        return (abs(goal - theta) < (p.goal_window + s_b) * rel + eps
                and abs(omega) < (p.lock_velocity + w_b[-1]) * rel + eps)

    def lock_candidates(self, x, theta: float, omega: float, goal: float) -> np.ndarray:
        """The actions that may end this step locked from one state: a sound
        superset of those that do, in action order (:meth:`_candidates`)."""
        _, theta, omega, goal, c0, bounds = self._one_state(x, theta, omega, goal)
        return self._candidates(subset_sums(c0), theta, omega, goal, bounds)

    def _linear_end(self, theta: float, omega: float, bounds):
        """After N Euler substeps, exactly,
        ``omega_N = omega + dt/J sum_s tau_s`` and
        ``theta_N = theta + N dt omega + dt^2/J sum_s (N-1-s) tau_s``, with
        ``tau_s = T0 - K S_s - gml cos(theta_s)``, ``theta_s = theta + S_s``.
        Putting ``S_s = s dt omega`` (exact for s = 0 and 1) makes both linear
        in an action's (T0, K); the error of each tau_s is at most
        ``(|K| + gml) d_b[s]`` (``|cos a - cos b| <= |a - b|``). Returns, for
        omega_N and for theta_N, ``(v0, a, b, e, r)``: the centre
        ``v0 + a T0 - b K``, its error at most ``e (|K| + gml)``, and ``r`` the
        centre's own rounding (a few ulps of its largest terms). ``bounds``:
        :meth:`_reach_bounds`'s."""
        N, dt, J, gml = self._steps, self._dt, self._J, self._gml
        _, d_b, t_max, k_max = bounds
        s_c = [s * dt * omega for s in range(N)]                      # the centres of S_s
        cos_c = [math.cos(theta + v) for v in s_c]
        w = [N - 1 - s for s in range(N)]                             # theta_N's weight of tau_s
        om = (omega - dt / J * gml * sum(cos_c), dt / J * N, dt / J * sum(s_c), dt / J * sum(d_b[:N]))
        th = (theta + N * dt * omega - dt * dt / J * gml * sum(wi * ci for wi, ci in zip(w, cos_c)),
              dt * dt / J * sum(w), dt * dt / J * sum(wi * si for wi, si in zip(w, s_c)),
              dt * dt / J * sum(wi * di for wi, di in zip(w, d_b)))
        return tuple((v0, a, b, e, 1e-12 * (abs(a) * t_max + abs(b) * k_max + abs(v0))) for v0, a, b, e in (om, th))

    def end_state_bounds(self, x, theta: float, omega: float):
        """Every action's omega and theta after the step, bounded without
        integrating: ``(omega_c, omega_err, theta_c, theta_err)``, each (2^n,),
        with ``|omega_N - omega_c| <= omega_err`` and likewise theta
        (:meth:`_linear_end`; rounding not included)."""
        _, theta, omega, _, c0, bounds = self._one_state(x, theta, omega)
        T0 = subset_sums(c0)
        K, K_abs = self.stiffness_table, self._stiffness_abs
        out = []
        for v0, a, b, e, _ in self._linear_end(theta, omega, bounds):
            out += [v0 + a * T0 - b * K, e * (K_abs + self._gml)]
        return tuple(out)

    def _candidates(self, T0, theta: float, omega: float, goal: float, bounds) -> np.ndarray:
        """The actions that may end this step locked (a sound superset), in
        order: those whose omega_N and theta_N (:meth:`_linear_end`) may be
        inside the lock's window, widened by ``_LOCK_SLACK``. Omega first, on
        every action; theta on what is left."""
        p = self.params
        rel, eps = 1.0 + self._LOCK_SLACK[0], self._LOCK_SLACK[1]
        K, K_abs, gml = self.stiffness_table, self._stiffness_abs, self._gml
        (om0, a, b, e, r), th_lin = self._linear_end(theta, omega, bounds)
        om = a * T0
        om -= b * K
        om += om0
        np.abs(om, out=om)
        lim = (e * rel) * K_abs
        lim += (p.lock_velocity + e * gml) * rel + eps + r
        idx = np.flatnonzero(om < lim)
        if idx.size == 0:
            return idx
        th0, a, b, e, r = th_lin
        th = a * T0[idx] - b * K[idx] + (th0 - goal)
        lim = (e * rel) * K_abs[idx] + ((p.goal_window + e * gml) * rel + eps + r + 1e-12 * abs(goal))
        return idx[np.abs(th) < lim]

    def lock_action(self, x, theta: float, omega: float, goal: float) -> int:
        """The lowest action whose :meth:`step` ends at ``GOAL_REACHED``, or -1.

        The goal lock's check (``reward_goal`` is the highest reward there is,
        so this is also the greedy action whenever it is not -1), at a
        fraction of a greedy decision: :meth:`lock_reachable` rules out most
        states far from the goal; :meth:`lock_candidates` most actions of
        the rest, by a bound on their omega and theta. Only the actions left
        are integrated, with the arithmetic of :meth:`step` (the env's own
        end check), and their angle and spring ranges checked in order."""
        p = self.params
        x, theta, omega, goal, c0, bounds = self._one_state(x, theta, omega, goal)
        if not self._reachable(theta, omega, goal, bounds):
            return -1
        T0 = subset_sums(c0)
        idx = self._candidates(T0, theta, omega, goal, bounds)
        if idx.size == 0:
            return -1
        m = idx.size
        th, om, S = np.empty(m), np.empty(m), np.empty(m)
        self._integrate_chunk(T0[idx], self.stiffness_table[idx], theta, omega, th, om, S,
                              (np.empty(m), np.empty(m), np.empty(m)))
        angle_bad, goal_ok, _ = self._angle_and_goal(th, om, goal)
        keep = goal_ok & ~angle_bad
        idx, S = idx[keep], S[keep]
        if idx.size == 0:
            return -1
        x_new = x - self.engaged_radius[idx] * S[:, None]
        ok = ~(np.any(x_new > p.x_max, axis=1) | np.any(x_new < p.x_min, axis=1))
        return int(idx[np.argmax(ok)]) if ok.any() else -1

    def expand_all(self, x, theta, omega, goal) -> dict:
        """Every action from each of B states: the next states, for planners.

        ``x`` (B, n); ``theta``, ``omega``, ``goal`` (B,). Returns a dict of
        (B, 2^n) arrays ``theta``, ``omega``, ``reward``, ``outcome`` and
        ``x`` of shape (B, 2^n, n), equal to :meth:`step` of each pair.
        """
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        theta = np.atleast_1d(np.asarray(theta, dtype=np.float64))
        omega = np.atleast_1d(np.asarray(omega, dtype=np.float64))
        goal = np.atleast_1d(np.asarray(goal, dtype=np.float64))
        r = self.all_actions_core(x, theta, omega, goal)
        x_new = x[:, None, :] - self.engaged_radius[None, :, :] * r["S"][:, :, None]
        return {"theta": r["theta"], "omega": r["omega"], "reward": r["reward"],
                "outcome": r["outcome"], "x": x_new}

    def all_action_rewards(self, x, theta, omega, goal, chunk_elems: int = 1 << 18
                           ) -> Tuple[np.ndarray, np.ndarray]:
        """One-step reward and start torque of every action for B states.

        Returns ``(reward, torque)``, each (B, 2^n). Chunked over B so that a
        chunk holds about ``chunk_elems`` (state, action) pairs.
        """
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        theta = np.atleast_1d(np.asarray(theta, dtype=np.float64))
        omega = np.atleast_1d(np.asarray(omega, dtype=np.float64))
        goal = np.atleast_1d(np.asarray(goal, dtype=np.float64))
        B = x.shape[0]
        A = self.num_actions
        reward = np.empty((B, A))
        torque = np.empty((B, A))
        cs = max(1, chunk_elems // A)
        for s in range(0, B, cs):
            e = min(B, s + cs)
            r = self.all_actions_core(x[s:e], theta[s:e], omega[s:e], goal[s:e])
            reward[s:e] = r["reward"]
            torque[s:e] = r["T0"] - self._gml * np.cos(theta[s:e])[:, None]
        return reward, torque

    def step_all_actions(self, x, theta, omega, goal) -> StepResult:
        """Step ONE state (x (n,), scalars) under every action; fields are (2^n,) (x: (2^n, n))."""
        x = np.asarray(x, dtype=np.float64).reshape(1, self.n)
        th0 = np.asarray([theta], dtype=np.float64).reshape(1)
        om0 = np.asarray([omega], dtype=np.float64).reshape(1)
        g0 = np.asarray([goal], dtype=np.float64).reshape(1)
        r = self.all_actions_core(x, th0, om0, g0)
        S = r["S"][0]
        x_new = x - self.engaged_radius * S[:, None]
        th, om = r["theta"][0], r["omega"][0]
        T0 = r["T0"][0]
        return StepResult(
            x=x_new, theta=th, omega=om, reward=r["reward"][0], outcome=r["outcome"][0],
            torque=T0 - self._gml * np.cos(th0[0]), spring_torque=T0,
            elastic_energy=self.elastic_energy(x_new),
            gravitational_energy=self._gml * np.sin(th),
            kinetic_energy=0.5 * self._J * om * om,
            spring_work=r["work"][0],
        )

    # ------------------------------------------------------------------
    def observation(self, clutches, x, theta, omega, goal) -> np.ndarray:
        """The (B, width) observation (:mod:`era_sim.layout`) of B arms."""
        return self.layout.build(clutches, x, theta, omega, goal)

    def split_observation(self, obs):
        """Inverse of :meth:`observation`: (clutches, x, theta, omega, goal)."""
        return self.layout.split(obs)


# ----------------------------------------------------------------------
# ground truth: the literal per-arm loop of the published code
# ----------------------------------------------------------------------

def reference_step(params: ActuatorParams, x, theta: float, omega: float, goal: float,
                   action: int) -> dict:
    """One control step of ONE arm, literally the published loop, in pure Python.

    Returns a dict with the same keys as :class:`StepResult` (floats; ``x`` a list).
    """
    p = params
    n = p.n
    k = [float(v) for v in p.k]
    b = [float(v) for v in p.b]
    r = [float(v) for v in p.r]
    u = action_to_bits(int(action), n).tolist()
    x = [float(v) for v in x]
    theta = float(theta)
    omega = float(omega)
    goal = float(goal)
    g, m, L, dt = p.gravity, p.mass, p.length, p.dt
    J = m * L * L
    torque0 = None
    spring_torque0 = None
    work = 0.0
    for _ in range(p.substeps):
        F = [u[i] * (k[i] * x[i] + b[i]) for i in range(n)]
        tau_spring = sum(r[i] * F[i] for i in range(n))
        tau = tau_spring - g * m * L * math.cos(theta)
        if torque0 is None:
            torque0, spring_torque0 = tau, tau_spring
        theta_ddot = tau / J
        work += tau_spring * dt * omega
        theta = theta + dt * omega
        x = [x[i] - dt * u[i] * r[i] * omega for i in range(n)]
        omega = omega + dt * theta_ddot
    reward = -(goal - theta) ** 2
    outcome = Outcome.RUNNING
    if theta < p.angle_min or theta > p.angle_max:
        reward, outcome = p.reward_invalid, Outcome.ANGLE_OUT_OF_RANGE
    elif any(xi > p.x_max for xi in x) or any(xi < p.x_min for xi in x):
        reward, outcome = p.reward_invalid, Outcome.SPRING_OUT_OF_RANGE
    elif goal - p.goal_window < theta < goal + p.goal_window and abs(omega) < p.lock_velocity:
        reward, outcome = p.reward_goal, Outcome.GOAL_REACHED
    return dict(
        x=x, theta=theta, omega=omega, reward=reward, outcome=outcome,
        torque=torque0, spring_torque=spring_torque0,
        elastic_energy=sum(k[i] * x[i] ** 2 / 2 + b[i] * x[i] for i in range(n)),
        gravitational_energy=m * g * L * math.sin(theta),
        kinetic_energy=J * omega ** 2 / 2,
        spring_work=work,
    )


# ----------------------------------------------------------------------
# starts
# ----------------------------------------------------------------------

class Start(NamedTuple):
    """A start state: ``clutches`` (int8 bits), ``spring_displacement``, ``angle``, ``velocity``, ``goal``."""

    clutches: np.ndarray
    spring_displacement: np.ndarray
    angle: np.ndarray
    velocity: np.ndarray
    goal: np.ndarray


def start_from_uniforms(params: ActuatorParams, u: np.ndarray) -> Start:
    """Map uniforms ``u[..., n+3]`` in [0,1) to a training start.

    ``u[..., :n] < 0.5`` -> clutch bits; ``u[..., n]`` -> omega ~ U(omega_low, omega_high);
    ``u[..., n+1]`` -> theta ~ U(f_t angle_min, f_t angle_max);
    ``u[..., n+2]`` -> goal ~ U(f_g angle_min, f_g angle_max); ``x = -r * theta``.
    :func:`start_one` is the same for one start on Python floats: a change here is a change there
    (``tests/test_model.py`` holds them equal bit for bit).
    """
    p = params
    n = p.n
    u = np.asarray(u, dtype=np.float64)
    clutches = (u[..., :n] < 0.5).astype(np.int8)
    omega = p.omega_low + (p.omega_high - p.omega_low) * u[..., n]
    tlo, thi = p.theta_fraction * p.angle_min, p.theta_fraction * p.angle_max
    glo, ghi = p.goal_fraction * p.angle_min, p.goal_fraction * p.angle_max
    theta = tlo + (thi - tlo) * u[..., n + 1]
    goal = glo + (ghi - glo) * u[..., n + 2]
    x = -np.asarray(p.r) * np.asarray(theta)[..., None]
    return Start(clutches, x, theta, omega, goal)


def start_one(params: ActuatorParams, u) -> Tuple[int, list, float, float, float]:
    """:func:`start_from_uniforms` of ONE start, on Python floats: ``u`` the
    n + 3 uniforms; returns ``(clutch mask, x list, theta, omega, goal)``.
    The same operations in the same order, so bit-identical to it (tested);
    about a fifth of its time for one start (numpy's per-call overhead)."""
    p = params
    n = p.n
    u = [float(v) for v in u]
    mask = 0
    for i in range(n):
        if u[i] < 0.5:
            mask |= 1 << i
    omega = p.omega_low + (p.omega_high - p.omega_low) * u[n]
    tlo, thi = p.theta_fraction * p.angle_min, p.theta_fraction * p.angle_max
    glo, ghi = p.goal_fraction * p.angle_min, p.goal_fraction * p.angle_max
    theta = tlo + (thi - tlo) * u[n + 1]
    goal = glo + (ghi - glo) * u[n + 2]
    return mask, [-r * theta for r in np.asarray(p.r, dtype=np.float64).tolist()], theta, omega, goal


def training_start(rng: np.random.Generator, params: ActuatorParams,
                   size: Optional[int] = None) -> Start:
    """Draw training start(s) from ``rng``: one ``rng.random(n + 3)`` per start.

    Clutches random bits, omega ~ U(-0.1, 0.1), theta ~ U(0.4 angle_min, 0.4 angle_max),
    x = -r theta, goal ~ U(0.8 angle_min, 0.8 angle_max) (fractions from the YAML).
    ``size=None``: scalars (x and clutches of shape (n,)); else arrays of ``size``.
    """
    shape = (params.n + 3,) if size is None else (int(size), params.n + 3)
    return start_from_uniforms(params, rng.random(shape))


def report_test_starts(count: int = 100, seed: int = 0,
                       params: Optional[ActuatorParams] = None
                       ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The test protocol's fixed starts: ``(theta, omega, goal)`` arrays of ``count``.

    Same distribution as training (theta, omega, goal), clutches all zero and
    ``x = -r theta`` (the caller builds those).  Deterministic for a seed and
    independent of ``n`` (the angle limits are shared by every preset).
    """
    p = params if params is not None else load_params(1)
    u = np.random.default_rng(seed).random((int(count), 3))
    tlo, thi = p.theta_fraction * p.angle_min, p.theta_fraction * p.angle_max
    glo, ghi = p.goal_fraction * p.angle_min, p.goal_fraction * p.angle_max
    theta = tlo + (thi - tlo) * u[:, 0]
    omega = p.omega_low + (p.omega_high - p.omega_low) * u[:, 1]
    goal = glo + (ghi - glo) * u[:, 2]
    return theta, omega, goal
