"""The ERA with losses, a motor and an external load: the report's whole plant.

The report's model (:mod:`era_sim.model`) is lossless and has no motor; its
section 6 asks for "friction and elastic losses ... a motor for injecting
energy", and equation 1 has an external load ``f_ext(y, t)``. :class:`Plant`
steps that plant, with every term from ``params.plant``
(:class:`era_sim.params.PlantParams`, YAML ``losses`` and ``motor``).

One control step: ``substeps`` substeps of the plant's integrator
(``tracking.integrator``: ``rk4``, the default, classical Runge-Kutta with
every energy flow integrated beside the state; or ``report``, the report's
explicit Euler in its order), the clutch action and the motor command held.
The right-hand side (shown in the Euler form)::

    tau_s  = T0 - K S                              the springs (as era_sim.model)
    tau    = tau_s - g m L cos(theta)              the report's torque, then
             + tau_m                               motor: command * torque_limit
             - D omega                             elastomer hysteresis, D = sum_engaged r_i^2 c_i
             - c_v omega - tau_c tanh(omega / w)   joint viscous and Coulomb friction
             + tau_ext[s]                          external load at this substep
    theta' = theta + dt omega ;  S' = S + dt omega ;  omega' = omega + dt tau / J

With every loss zero, no motor torque and no load the added terms are exact
zeros, so the step is bit-identical to :meth:`ERAModel.step` (tested).

Energy, per arm and step (J), every flow integrated with the scheme's own
increments (Euler: ``dtheta = dt * omega_old``, power terms ``P * dt`` with
the old omega; RK4: each power through the same four stages as the state):

==================  ==========================================================
``motor_electrical``  what the motor drew from the supply: ``(tau_m omega + i^2 R) dt``
                    per substep; without regeneration a negative power is not
                    returned (it is ``braking``, burnt in the driver)
``clutch_electrical`` ``clutch_switch_energy`` per clutch whose state changed
``motor_work``      mechanical work of the motor on the joint, ``tau_m dtheta``
``load_work``       work of the external load on the joint, ``tau_ext dtheta``
``hysteresis``      dissipated in the elastomer, ``D omega^2 dt``
``viscous``         ``c_v omega^2 dt``;  ``coulomb``: ``tau_c tanh(omega/w) omega dt``
``copper``          ``i^2 R dt`` in the winding, ``i = tau_m / (G k_t)``
``braking``         negative electrical power not recovered (0 if regenerative)
``clutch``          = ``clutch_electrical`` (all of it dissipated)
``elastic``, ``kinetic``, ``gravitational``  stored, after the step
``residual``        change of stored energy minus (motor_work + load_work -
                    hysteresis - viscous - coulomb): the integrator's own
                    error, reported, not hidden (Euler: first order in dt,
                    ~4 J on a hard 2 s swing; RK4: ~1e-6 J an episode)
==================  ==========================================================

``motor_electrical = motor_work + copper + braking`` holds exactly (what the
arm gives back while braking feeds the copper loss and, the rest, the brake).
"""
from __future__ import annotations

import math
from typing import Dict, Optional

import numpy as np

from .model import ERAModel, Outcome
from .params import ActuatorParams, load_params

__all__ = ["Plant", "PlantStep", "ENERGY_KEYS", "DISSIPATION_KEYS", "SCHEMES"]

#: integrators: the report's explicit Euler (bit-identical to era_sim.model when
#: everything is off) and classical Runge-Kutta (the energy figures' default)
SCHEMES = ("report", "rk4")

#: per-step energy fields (J), in the order ActuatorState / EpisodeSummary carry them
ENERGY_KEYS = ("motor_electrical", "clutch_electrical", "motor_work", "load_work", "hysteresis", "viscous",
               "coulomb", "copper", "braking", "clutch", "elastic", "kinetic", "gravitational", "residual")
#: the dissipation mechanisms among them
DISSIPATION_KEYS = ("hysteresis", "viscous", "coulomb", "copper", "braking", "clutch")


class PlantStep:
    """One control step of B arms: ``x`` (B, n), ``theta``, ``omega``,
    ``outcome`` (ANGLE_/SPRING_OUT_OF_RANGE or RUNNING: the plant knows no
    goal), ``torque`` (net joint torque at the start of the step, motor and
    load included), ``motor_torque`` (N m), and ``energy``: a dict of (B,)
    arrays over :data:`ENERGY_KEYS`."""

    __slots__ = ("x", "theta", "omega", "outcome", "torque", "motor_torque", "energy")

    def __init__(self, x, theta, omega, outcome, torque, motor_torque, energy) -> None:
        self.x, self.theta, self.omega, self.outcome = x, theta, omega, outcome
        self.torque, self.motor_torque, self.energy = torque, motor_torque, energy

    @property
    def electrical(self) -> np.ndarray:
        """Electrical energy drawn in the step: motor plus clutches (J)."""
        return self.energy["motor_electrical"] + self.energy["clutch_electrical"]


class Plant:
    """Vectorised ERA plant with losses, motor and load (see the module docstring)."""

    def __init__(self, params: Optional[ActuatorParams] = None, n: int = 5, params_file=None,
                 scheme: Optional[str] = None) -> None:
        self.params = params if params is not None else load_params(n, params_file)
        tr = self.params.plant.tracking
        self.scheme = scheme if scheme is not None else (tr.integrator if tr is not None else "rk4")
        if self.scheme not in SCHEMES:
            raise ValueError(f"scheme must be one of {SCHEMES}, got {self.scheme!r}")
        self.model = ERAModel(self.params)
        p = self.params
        self.n = p.n
        L, M = p.plant.losses, p.plant.motor
        self.losses, self.motor = L, M
        # elastomer damping per spring (N s/m) and its subset sums of r^2 c (N m s/rad)
        c = L.spring_loss_factor * np.asarray(p.k) / (2.0 * math.pi * L.spring_loss_frequency_hz)
        from .model import subset_sums
        self.damping_table = subset_sums(np.asarray(p.r) ** 2 * c)
        self.damping_table.setflags(write=False)
        A = 1 << self.n
        self._popcount = np.array([bin(a).count("1") for a in range(A)], dtype=np.float64)
        self._dt, self._J, self._gml = p.dt, p.inertia, p.gravity * p.mass * p.length
        self._amps_per_nm = 1.0 / (M.gear_ratio * M.torque_constant)

    def state_energy(self, x, theta, omega) -> Dict[str, np.ndarray]:
        """Stored energy of states: ``elastic``, ``kinetic``, ``gravitational`` (J)."""
        theta = np.asarray(theta, dtype=np.float64)
        omega = np.asarray(omega, dtype=np.float64)
        return {"elastic": self.model.elastic_energy(np.asarray(x, dtype=np.float64)),
                "kinetic": 0.5 * self._J * omega * omega,
                "gravitational": self._gml * np.sin(theta)}

    def _check(self, x, theta, omega, prev_action, action, motor, load):
        x = np.asarray(x, dtype=np.float64)
        theta = np.asarray(theta, dtype=np.float64)
        omega = np.asarray(omega, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.n or theta.shape != (x.shape[0],) or omega.shape != theta.shape:
            raise ValueError(f"plant: x must be (B, {self.n}) and theta, omega (B,), got {x.shape}, "
                             f"{theta.shape}, {omega.shape}")
        B = x.shape[0]
        acts = []
        for name, a in (("prev_action", prev_action), ("action", action)):
            a = np.broadcast_to(np.asarray(a), (B,))
            if a.dtype.kind not in "iu" or np.any(a < 0) or np.any(a >= (1 << self.n)):
                raise ValueError(f"plant: {name} must be integers in [0, {1 << self.n}), got {a!r}")
            acts.append(a.astype(np.int64))
        m = np.broadcast_to(np.asarray(motor, dtype=np.float64), (B,))
        if not np.all(np.isfinite(m)) or np.any(np.abs(m) > 1.0):
            raise ValueError(f"plant: motor command must be finite and within [-1, 1], got {motor!r}")
        S = self.params.substeps
        if load is None:
            ld = None
        else:
            ld = np.asarray(load, dtype=np.float64)
            if ld.ndim == 1:
                ld = ld[:, None]
            ld = np.broadcast_to(ld, (B, S))
            if not np.all(np.isfinite(ld)):
                raise ValueError("plant: load torque must be finite")
        return x, theta, omega, acts[0], acts[1], m, ld

    def _euler(self, T0, K, D, tau_m, p_copper, theta0, omega0, load, W):
        """The report's explicit Euler (theta and the springs move with the OLD
        omega), every flow booked with its increments."""
        L, M = self.losses, self.motor
        cv, tc, wc = L.joint_viscous, L.joint_coulomb, L.coulomb_velocity
        dt, J, gml = self._dt, self._J, self._gml
        S = np.zeros(theta0.shape)
        th, om = theta0, omega0
        torque0 = None
        for s in range(self.params.substeps):
            tau_s = T0 - K * S
            tau = tau_s - gml * np.cos(th)
            friction = cv * om + tc * np.tanh(om / wc)
            extra = tau_m - D * om - friction
            if load is not None:
                extra = extra + load[:, s]
            tau = tau + extra                 # + exact zeros when nothing is on: the report's step
            if torque0 is None:
                torque0 = tau
            dth = dt * om
            W["motor_work"] = W["motor_work"] + tau_m * dth
            if load is not None:
                W["load_work"] = W["load_work"] + load[:, s] * dth
            W["hysteresis"] = W["hysteresis"] + D * om * dth
            W["viscous"] = W["viscous"] + cv * om * dth
            W["coulomb"] = W["coulomb"] + tc * np.tanh(om / wc) * dth
            W["copper"] = W["copper"] + p_copper * dt
            p_el = tau_m * om + p_copper
            if M.regenerative:
                W["motor_electrical"] = W["motor_electrical"] + p_el * dt
            else:
                W["motor_electrical"] = W["motor_electrical"] + np.maximum(p_el, 0.0) * dt
                W["braking"] = W["braking"] + np.maximum(-p_el, 0.0) * dt
            th = th + dth
            S = S + dth
            om = om + dt * (tau / J)
        return th, om, S, torque0

    def _rk4(self, T0, K, D, tau_m, p_copper, theta0, omega0, load, W):
        """Classical Runge-Kutta on (theta, omega, S) and, beside them, every
        energy flow as an integral of its power: the balance then holds to the
        method's order (the report's Euler injects energy at first order)."""
        L, M = self.losses, self.motor
        cv, tc, wc = L.joint_viscous, L.joint_coulomb, L.coulomb_velocity
        dt, J, gml = self._dt, self._J, self._gml
        regen = M.regenerative

        # S (the springs' travel) moves with omega as theta does: S = theta - theta0
        Dv = D + cv                                   # elastomer + viscous damping, N m s/rad

        def f(th, om, ext):
            om2 = om * om
            p_m = tau_m * om
            tau = (T0 - K * (th - theta0)) - gml * np.cos(th) + (tau_m - Dv * om)
            powers = {"motor_work": p_m, "hysteresis": D * om2, "viscous": cv * om2}
            if tc != 0.0:
                fric_c = tc * np.tanh(om / wc)
                tau = tau - fric_c
                powers["coulomb"] = fric_c * om
            if ext is not None:
                tau = tau + ext
                powers["load_work"] = ext * om
            p_el = p_m + p_copper
            if regen:
                powers["motor_electrical"] = p_el
            else:
                drawn = np.maximum(p_el, 0.0)
                powers["motor_electrical"] = drawn
                powers["braking"] = drawn - p_el          # max(-p, 0)
            return om, tau / J, powers, tau

        th, om = theta0, omega0
        torque0 = None
        for s in range(self.params.substeps):
            ext = None if load is None else load[:, s]      # held over the substep
            k1 = f(th, om, ext)
            if torque0 is None:
                torque0 = k1[3]
            k2 = f(th + 0.5 * dt * k1[0], om + 0.5 * dt * k1[1], ext)
            k3 = f(th + 0.5 * dt * k2[0], om + 0.5 * dt * k2[1], ext)
            k4 = f(th + dt * k3[0], om + dt * k3[1], ext)
            w = dt / 6.0
            th = th + w * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
            om = om + w * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
            for key in k1[2]:
                W[key] = W[key] + w * (k1[2][key] + 2.0 * (k2[2][key] + k3[2][key]) + k4[2][key])
            W["copper"] = W["copper"] + p_copper * dt
        S = th - theta0
        return th, om, S, torque0

    def step(self, x, theta, omega, prev_action, action, motor=0.0, load=None) -> PlantStep:
        """Step B arms one control step.

        ``x`` (B, n); ``theta``, ``omega`` (B,); ``prev_action`` (the clutches
        before, for the switching loss) and ``action`` (B,) ints; ``motor``
        (B,) commands in [-1, 1] (fraction of ``torque_limit``); ``load``
        external torque (N m): ``None``, (B,) held, or (B, substeps) per substep.
        """
        x, theta0, omega0, prev, act, cmd, load = self._check(x, theta, omega, prev_action, action, motor, load)
        model, p = self.model, self.params
        L, M = self.losses, self.motor
        u = model.action_bits[act]
        c0 = model.spring_forces_torque(x)
        T0 = np.zeros(theta0.shape, dtype=np.float64)
        for i in range(self.n):               # spring order, as ERAModel.step
            T0 = T0 + u[:, i] * c0[:, i]
        K = model.stiffness_table[act]
        D = self.damping_table[act]
        tau_m = cmd * M.torque_limit
        amps = tau_m * self._amps_per_nm
        p_copper = amps * amps * M.winding_resistance
        zeros = np.zeros(theta0.shape)
        W = {k: zeros.copy() for k in ("motor_work", "load_work", "hysteresis", "viscous", "coulomb",
                                       "copper", "motor_electrical", "braking")}
        if self.scheme == "report":
            th, om, S, torque0 = self._euler(T0, K, D, tau_m, p_copper, theta0, omega0, load, W)
        else:
            th, om, S, torque0 = self._rk4(T0, K, D, tau_m, p_copper, theta0, omega0, load, W)
        x_new = x - model.engaged_radius[act] * S[:, None]
        angle_bad = (th < p.angle_min) | (th > p.angle_max)
        spring_bad = np.any(x_new > p.x_max, axis=1) | np.any(x_new < p.x_min, axis=1)
        outcome = np.where(angle_bad, np.int8(Outcome.ANGLE_OUT_OF_RANGE),
                           np.where(spring_bad, np.int8(Outcome.SPRING_OUT_OF_RANGE),
                                    np.int8(Outcome.RUNNING))).astype(np.int8)
        clutch = L.clutch_switch_energy * self._popcount[prev ^ act]
        before = self.state_energy(x, theta0, omega0)
        after = self.state_energy(x_new, th, om)
        stored = sum(after[k] - before[k] for k in after)
        flows = W["motor_work"] + W["load_work"] - W["hysteresis"] - W["viscous"] - W["coulomb"]
        energy = {"motor_electrical": W["motor_electrical"], "clutch_electrical": clutch,
                  "motor_work": W["motor_work"], "load_work": W["load_work"], "hysteresis": W["hysteresis"],
                  "viscous": W["viscous"], "coulomb": W["coulomb"], "copper": W["copper"],
                  "braking": W["braking"], "clutch": clutch.copy(), **after, "residual": stored - flows}
        return PlantStep(x_new, th, om, outcome, torque0, tau_m, energy)
