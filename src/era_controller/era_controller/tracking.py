"""Controllers for the tracking task (``era_sim/ERA-track-v0``): clutches and motor together.

A tracking controller maps (B, width) observations of
:class:`era_sim.layout.TrackingLayout` to ``(actions (B,), motor (B,))``:
the clutch action and the motor command in [-1, 1].

=================  ==========================================================
``greedy``         one-step search over every clutch action and ``levels``
                   motor commands (evenly spaced in [-1, 1]): the pair whose
                   predicted next state minimises the task's own step cost,
                   ``(reference[+1] - theta')^2 + energy_weight * E`` (the
                   plant model with its losses; the load, which the
                   observation does not carry, taken as zero); a state where
                   every pair leaves the range gets the cheapest anyway
``greedy-clutch``  the same search with the motor off (clutches alone)
``hold``           clutches locked, motor off (what the arm does untended)
``motor-only``     the baseline: the springs locked and the YAML's
                   ``motor_only`` motor (sized for the whole task) under
                   computed torque: ``J (a_ref + wn^2 e + 2 wn de) + m g L
                   cos(theta) + friction``, the reference's velocity and
                   acceleration from its look-ahead; ``motor-only:WN`` sets the
                   bandwidth wn (rad/s, default 15). Its plant is
                   :attr:`TrackingController.plant_params` (the big motor)
=================  ==========================================================

Every controller runs on :attr:`TrackingController.plant_params`: the
actuator itself, except for ``motor-only``, whose motor is ``motor_only``.
"""
from __future__ import annotations

from typing import Callable, Dict, Tuple

import numpy as np

from era_sim.layout import tracking_layout
from era_sim.params import ActuatorParams, load_params
from era_sim.plant import Plant

__all__ = ["TrackingController", "TrackGreedy", "TrackHold", "TrackMotorOnly", "tracking_spec",
           "load_tracking_controller", "TRACKING_CONTROLLERS"]


class TrackingController:
    """Base: ``act_batch(obs) -> (actions, motor)``."""

    name = "tracking"

    def __init__(self, params: ActuatorParams) -> None:
        if params.plant.tracking is None:
            raise ValueError(f"{params.source}: no tracking section")
        self.params = params
        self.plant_params = params          # the plant this controller is meant for
        self.n = params.n
        self.layout = tracking_layout(params.n, params.plant.tracking.lookahead)

    def _split(self, obs):
        obs = np.asarray(obs, dtype=np.float64)
        if obs.ndim == 1:
            obs = obs[None, :]
        return self.layout.split(obs)

    def act_batch(self, obs) -> Tuple[np.ndarray, np.ndarray]:  # pragma: no cover - interface
        raise NotImplementedError

    def act(self, obs) -> Tuple[int, float]:
        a, m = self.act_batch(np.asarray(obs, dtype=np.float64)[None, :])
        return int(a[0]), float(m[0])


class TrackHold(TrackingController):
    name = "hold"

    def act_batch(self, obs):
        f = self._split(obs)
        return np.zeros(len(f.angle), dtype=np.int64), np.zeros(len(f.angle))


class TrackGreedy(TrackingController):
    """One-step search over clutch actions x motor levels (see the module table)."""

    name = "greedy"

    def __init__(self, params: ActuatorParams, levels: int = 9, motor: bool = True) -> None:
        super().__init__(params)
        if not 1 <= int(levels) <= 1025:
            raise ValueError(f"levels must be within [1, 1025], got {levels}")
        self.plant = Plant(params)
        A = 1 << self.n
        lv = np.linspace(-1.0, 1.0, int(levels)) if motor and levels > 1 else np.zeros(1)
        if not motor or params.plant.motor.torque_limit == 0.0:
            lv = np.zeros(1)
        self.levels = lv
        self._cand_a = np.repeat(np.arange(A, dtype=np.int64), len(lv))     # (C,)
        self._cand_m = np.tile(lv, A)                                        # (C,)
        self.name = "greedy" if len(lv) > 1 else "greedy-clutch"

    def act_batch(self, obs):
        f = self._split(obs)
        B = len(f.angle)
        C = len(self._cand_a)
        prev = (f.clutches > 0.5).astype(np.int64) @ (1 << np.arange(self.n, dtype=np.int64))
        rep = lambda v: np.repeat(v, C, axis=0)   # noqa: E731 - each state once per candidate
        res = self.plant.step(rep(f.spring_displacement), rep(f.angle), rep(f.velocity), rep(prev),
                              np.tile(self._cand_a, B), np.tile(self._cand_m, B))
        target = rep(f.reference[:, 1] if f.reference.shape[1] > 1 else f.reference[:, 0])
        err = target - res.theta
        cost = err * err + self.params.plant.tracking.energy_weight * res.electrical
        cost = np.where(res.outcome != 0, cost + 1e6, cost).reshape(B, C)
        best = np.argmin(cost, axis=1)
        return self._cand_a[best], self._cand_m[best]


class TrackMotorOnly(TrackingController):
    """The motor-only baseline (see the module table)."""

    name = "motor-only"

    def __init__(self, params: ActuatorParams, bandwidth: float = 15.0) -> None:
        super().__init__(params)
        from era_sim.params import with_plant
        big = params.plant.motor_only
        if big is None:
            raise ValueError(f"{params.source}: no motor_only section (the baseline's motor)")
        if not big.torque_limit > 0.0:
            raise ValueError(f"{params.source}: motor_only.torque_limit must be > 0 for the motor-only baseline")
        if not (np.isfinite(bandwidth) and 0.1 <= bandwidth <= 200.0):
            raise ValueError(f"motor-only bandwidth must be within [0.1, 200] rad/s, got {bandwidth}")
        self.plant_params = with_plant(params, motor=big)
        self.wn = float(bandwidth)
        self.name = "motor-only" if bandwidth == 15.0 else f"motor-only:{bandwidth:g}"
        if self.layout.lookahead < 2:
            raise ValueError("motor-only needs a reference look-ahead of at least 2 steps")

    def act_batch(self, obs):
        f = self._split(obs)
        p = self.params
        L = p.plant.losses
        h = 1.0 / p.control_rate_hz
        r0, r1, r2 = f.reference[:, 0], f.reference[:, 1], f.reference[:, 2]
        v_ref = (r2 - r0) / (2.0 * h)
        a_ref = (r2 - 2.0 * r1 + r0) / (h * h)
        e = r1 - f.angle
        a = a_ref + self.wn * self.wn * e + 2.0 * self.wn * (v_ref - f.velocity)
        tau = (p.inertia * a + p.gravity * p.mass * p.length * np.cos(f.angle) + L.joint_viscous * f.velocity
               + L.joint_coulomb * np.tanh(f.velocity / L.coulomb_velocity))
        limit = self.plant_params.plant.motor.torque_limit
        return np.zeros(len(e), dtype=np.int64), np.clip(tau / limit, -1.0, 1.0)


TRACKING_CONTROLLERS: Dict[str, Callable[[ActuatorParams], TrackingController]] = {
    "greedy": lambda p: TrackGreedy(p),
    "greedy-clutch": lambda p: TrackGreedy(p, motor=False),
    "hold": TrackHold,
    "motor-only": TrackMotorOnly,
}


def tracking_spec(text: str) -> str:
    """argparse type: a tracking controller name, or ``motor-only:WN`` with WN a number."""
    import argparse
    import math
    if text in TRACKING_CONTROLLERS or text == "motor-ideal":   # era energy's computed baseline
        return text
    if text.startswith("motor-only:"):
        try:
            if math.isfinite(float(text.split(":", 1)[1])):
                return text
        except ValueError:
            pass
    raise argparse.ArgumentTypeError(f"{text!r}: one of {sorted(TRACKING_CONTROLLERS)} or motor-only:WN (rad/s)")


def load_tracking_controller(spec: str, n: int = 5, params_file=None,
                             params: ActuatorParams = None) -> TrackingController:
    """A tracking controller by name (:data:`TRACKING_CONTROLLERS`; ``motor-only:WN``
    gives the baseline's bandwidth)."""
    p = params if params is not None else load_params(n, params_file)
    if isinstance(spec, str) and spec.startswith("motor-only:"):
        try:
            wn = float(spec.split(":", 1)[1])
        except ValueError:
            raise ValueError(f"motor-only:WN: WN must be a number (rad/s), got {spec!r}") from None
        return TrackMotorOnly(p, wn)
    if spec not in TRACKING_CONTROLLERS:
        raise ValueError(f"unknown tracking controller {spec!r}; known: {sorted(TRACKING_CONTROLLERS)}")
    return TRACKING_CONTROLLERS[spec](p)
