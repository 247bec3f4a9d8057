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

__all__ = ["Plant", "PlantStep", "EveryAction", "OUT_OF_RANGE_COST", "cheapest_in_range", "ENERGY_KEYS",
           "DISSIPATION_KEYS", "CONTROL_ENERGY_KEYS", "SCHEMES"]

#: integrators: the report's explicit Euler (bit-identical to era_sim.model when
#: everything is off) and classical Runge-Kutta (the energy figures' default)
SCHEMES = ("report", "rk4")

#: per-step energy fields (J), in the order ActuatorState / EpisodeSummary carry them
ENERGY_KEYS = ("motor_electrical", "clutch_electrical", "motor_work", "load_work", "hysteresis", "viscous",
               "coulomb", "copper", "braking", "clutch", "elastic", "kinetic", "gravitational", "residual")
#: the dissipation mechanisms among them
DISSIPATION_KEYS = ("hysteresis", "viscous", "coulomb", "copper", "braking", "clutch")
#: the energy fields of a step without its books (``Plant.step(books=False)``): the
#: electrical energy and its parts, and the new state's elastic energy: what a controller's model reads
CONTROL_ENERGY_KEYS = ("motor_electrical", "clutch_electrical", "motor_work", "copper", "braking", "clutch",
                       "elastic")


class PlantStep:
    """One control step of B arms: ``x`` (B, n), ``theta``, ``omega``,
    ``outcome`` (ANGLE_/SPRING_OUT_OF_RANGE or RUNNING: the plant knows no
    goal), ``torque`` (net joint torque at the start of the step, motor and
    load included), ``motor_torque`` (N m), and ``energy``: a dict of (B,)
    arrays over :data:`ENERGY_KEYS` (:data:`CONTROL_ENERGY_KEYS` for a step
    without its books)."""

    __slots__ = ("x", "theta", "omega", "outcome", "torque", "motor_torque", "energy")

    def __init__(self, x, theta, omega, outcome, torque, motor_torque, energy) -> None:
        self.x, self.theta, self.omega, self.outcome = x, theta, omega, outcome
        self.torque, self.motor_torque, self.energy = torque, motor_torque, energy

    @property
    def electrical(self) -> np.ndarray:
        """Electrical energy drawn in the step: motor plus clutches (J)."""
        return self.energy["motor_electrical"] + self.energy["clutch_electrical"]


#: added to the cost of a step that leaves the range, so that a one-step search ranks such steps
#: after every step in range (and still by cost among themselves)
OUT_OF_RANGE_COST = 1e6


def cheapest_in_range(cost: np.ndarray, out: np.ndarray) -> np.ndarray:
    """(B,) each row's column of the least ``cost`` (B, C), one in range if any is
    (``out`` (B, C): the step leaves the range): the first among equal keys."""
    return np.argmin(cost + np.where(out, OUT_OF_RANGE_COST, 0.0), axis=1)


def _angle_out(p: ActuatorParams, th) -> np.ndarray:
    """Whether each angle ``th`` is out of the actuator's range."""
    return (th < p.angle_min) | (th > p.angle_max)


class EveryAction:
    """:meth:`Plant.step_every_action`: (B, 2^n L) arrays, one row a state:
    ``theta``, ``omega``, ``electrical`` (the energy drawn in the step: motor
    plus clutches, J, as :attr:`PlantStep.electrical`) and ``outcome``, the
    last computed when first read (each action's new spring displacements:
    B 2^n L n values). A one-step search needs only :meth:`cheapest`, which
    reads the springs of the few columns it must."""

    __slots__ = ("theta", "omega", "electrical", "_plant", "_x", "_S", "_L", "_outcome")

    #: columns a state :meth:`cheapest` checks one at a time before it checks all of them
    ROUNDS = 8

    def __init__(self, plant: "Plant", x, theta, omega, electrical, S, L: int) -> None:
        self.theta, self.omega, self.electrical = theta, omega, electrical
        # the states' displacements copied (read later: a caller may reuse its array), B x n values
        self._plant, self._x, self._S, self._L, self._outcome = plant, np.array(x), S, L, None

    def _outcome_at(self, b, c) -> np.ndarray:
        """(len(b),) int8 outcome of column ``c`` of state ``b`` (index arrays), as :meth:`Plant.step`
        gives it: the new displacements ``x - u r S`` of those columns alone."""
        plant = self._plant
        moved = plant.model.engaged_radius[c // self._L] * self._S[b, c][:, None]      # u r S
        x_new = np.subtract(self._x[b], moved, out=moved)                                 # x - u r S
        return plant._outcome(self.theta[b, c], x_new)

    def _outcome_rows(self, rows) -> np.ndarray:
        """(R, 2^n L) outcome of every column of the states ``rows`` (an index array): the same
        products as :meth:`_outcome_at`, broadcast over the columns (indexing every column's pair
        instead took greedy's n = 12 p99 from 38-41 to 46-52 ms in a one-off A/B)."""
        plant, S = self._plant, self._S[rows]
        R, C = S.shape
        moved = np.repeat(plant.model.engaged_radius, self._L, axis=0)[None] * S.reshape(R, C, 1)   # u r S
        x_new = np.subtract(self._x[rows][:, None, :], moved, out=moved)                           # x - u r S
        return plant._outcome(self.theta[rows].ravel(), x_new.reshape(R * C, plant.n)).reshape(R, C)

    @property
    def outcome(self) -> np.ndarray:
        """(B, 2^n L) int8: ANGLE_/SPRING_OUT_OF_RANGE or RUNNING, as :meth:`Plant.step` gives it."""
        if self._outcome is None:
            self._outcome = self._outcome_rows(np.arange(len(self._S)))
        return self._outcome

    def cheapest(self, cost) -> np.ndarray:
        """(B,) each state's column of the least ``cost`` (B, 2^n L), one in
        range if any is: :func:`cheapest_in_range` of ``cost`` and
        ``outcome != 0``, the same column (the first among equal keys, the
        first NaN), with the springs read only where they can decide it. The
        key with the angle's check alone is a lower bound of the key, exact
        where the angle is out or the springs are in; the least of the lower
        bounds is the answer once its springs are read, and where they are
        out its key is made exact and the least taken again (:attr:`ROUNDS`
        times, then every column of the states left)."""
        cost = np.asarray(cost, dtype=np.float64)
        if cost.shape != self.theta.shape:
            raise ValueError(f"cheapest: cost must be {self.theta.shape} (one per state and column), "
                             f"got {cost.shape}")
        angle_bad = _angle_out(self._plant.params, self.theta)
        key = cost + np.where(angle_bad, OUT_OF_RANGE_COST, 0.0)
        exact = angle_bad.copy()
        best = np.empty(len(cost), dtype=np.int64)
        todo = np.arange(len(cost))
        for _ in range(self.ROUNDS):
            j = np.argmin(key[todo], axis=1)
            known = exact[todo, j]
            found = known.copy()
            # where the angle is in, the outcome is the springs'
            found[~known] = self._outcome_at(todo[~known], j[~known]) == 0
            best[todo[found]] = j[found]
            todo, j = todo[~found], j[~found]
            if not len(todo):
                return best
            key[todo, j] = cost[todo, j] + OUT_OF_RANGE_COST        # a spring out: the key is exact now
            exact[todo, j] = True
        best[todo] = cheapest_in_range(cost[todo], self._outcome_rows(todo) != 0)
        return best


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
        if self.scheme == "rk4":
            #: RK4 steps per control step (tracking.rk4_substeps; 0 there: integration.substeps)
            self.rk4_steps = (tr.rk4_substeps if tr is not None and tr.rk4_substeps else p.substeps)
            self._h = 1.0 / (p.control_rate_hz * self.rk4_steps)
            #: times (s after the control step's start) of the ``load`` columns step() takes: the stage times
            self.load_offsets = np.arange(2 * self.rk4_steps + 1) * (0.5 * self._h)
        else:
            self.load_offsets = np.arange(p.substeps) * p.dt     # Euler: one per substep, held over it
        self.load_offsets.setflags(write=False)

    def _constants(self, x):
        """The model's per-spring constants repeated to x's rows, for batches
        (where broadcasting an n-wide row is slow), else None."""
        return self.model.spring_constants(len(x)) if x.ndim == 2 and len(x) >= 256 else None

    def state_energy(self, x, theta, omega) -> Dict[str, np.ndarray]:
        """Stored energy of states: ``elastic``, ``kinetic``, ``gravitational`` (J)."""
        theta = np.asarray(theta, dtype=np.float64)
        omega = np.asarray(omega, dtype=np.float64)
        x = np.asarray(x, dtype=np.float64)
        return {"elastic": self.model.elastic_energy(x, self._constants(x)),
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
        S = len(self.load_offsets)
        if load is None:
            ld = None
        else:
            ld = np.asarray(load, dtype=np.float64)
            if ld.ndim == 1:
                ld = ld[:, None]
            if ld.ndim != 2 or ld.shape[0] not in (1, B) or ld.shape[1] not in (1, S):
                raise ValueError(f"plant: load must be ({B},) or ({B}, {S}) (one per load_offsets), got {ld.shape}")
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
        # numpy in place (out=, +=) into buffers of the call's own: the same operations
        # in the same order as the formulas in the comments, so the same bits, without
        # a fresh array per operation (which costs more than the arithmetic at B ~ 4096)
        S = np.zeros(theta0.shape)
        th, om = theta0.copy(), omega0.copy()
        torque0 = None
        copper_dt = p_copper * dt                 # the same every substep
        tau_s, tmp, viscous, coulomb, hysteresis, friction, extra, dth, p_el = (
            np.empty(theta0.shape) for _ in range(9))
        for s in range(self.params.substeps):
            np.multiply(K, S, out=tmp)
            np.subtract(T0, tmp, out=tau_s)                    # tau_s = T0 - K S
            tau = np.cos(th)
            tau *= gml
            np.subtract(tau_s, tau, out=tau)                   # tau = tau_s - g m L cos(theta)
            np.multiply(om, cv, out=viscous)                   # each loss torque computed once, for the
            np.divide(om, wc, out=coulomb)                     # torque and for its power
            np.tanh(coulomb, out=coulomb)
            coulomb *= tc                                      # tau_c tanh(omega / w)
            np.multiply(D, om, out=hysteresis)
            np.add(viscous, coulomb, out=friction)
            np.subtract(tau_m, hysteresis, out=extra)
            extra -= friction                                  # extra = tau_m - D omega - friction
            if load is not None:
                extra += load[:, s]
            tau += extra                      # + exact zeros when nothing is on: the report's step
            if torque0 is None:
                torque0 = tau
            np.multiply(om, dt, out=dth)                       # dth = dt omega
            W["motor_work"] += np.multiply(tau_m, dth, out=tmp)
            if load is not None:
                W["load_work"] += np.multiply(load[:, s], dth, out=tmp)
            W["hysteresis"] += np.multiply(hysteresis, dth, out=tmp)
            W["viscous"] += np.multiply(viscous, dth, out=tmp)
            W["coulomb"] += np.multiply(coulomb, dth, out=tmp)
            W["copper"] += copper_dt
            np.multiply(tau_m, om, out=p_el)
            p_el += p_copper                                   # P_el = tau_m omega + i^2 R
            if M.regenerative:
                W["motor_electrical"] += np.multiply(p_el, dt, out=tmp)
            else:
                np.maximum(p_el, 0.0, out=tmp)
                W["motor_electrical"] += np.multiply(tmp, dt, out=tmp)
                np.negative(p_el, out=tmp)
                np.maximum(tmp, 0.0, out=tmp)
                W["braking"] += np.multiply(tmp, dt, out=tmp)
            th += dth
            S += dth
            np.divide(tau, J, out=tmp)
            tmp *= dt
            om += tmp                                          # omega' = omega + dt tau / J
        return th, om, S, torque0

    def _rk4(self, T0, K, D, tau_m, p_copper, theta0, omega0, load, W, books: bool = True):
        """Classical Runge-Kutta on (theta, omega) with ``rk4_substeps`` steps of
        h, the load sampled at the stage times (``load_offsets``), and every
        energy flow the same method's quadrature of its power over the stages:
        the balance then holds to the method's order (the report's Euler
        injects energy at first order). The power integrals share the stage
        velocities: ``motor_work`` = tau_m (theta - theta0) exactly (the RK4
        theta increment is the quadrature of omega), ``hysteresis`` and
        ``viscous`` one quadrature of omega^2 times D and c_v. Without
        ``books``, only the electrical flows (motor work, copper, braking):
        the dissipation and load quadratures feed nothing else."""
        L, M = self.losses, self.motor
        cv, tc, wc = L.joint_viscous, L.joint_coulomb, L.coulomb_velocity
        h, gml, inv_j = self._h, self._gml, 1.0 / self._J
        coulomb, motor_on = tc != 0.0, bool(np.any(tau_m != 0.0))
        booked_load = books and load is not None
        inv_wc = 1.0 / wc
        Dv = D + cv                                   # elastomer + viscous damping, N m s/rad
        # tau = T0 - K (theta - theta0) - g m L cos(theta) + tau_m - Dv omega [- tau_c tanh(omega / w)] [+ ext]
        base = T0 + K * theta0 + tau_m

        # in place into the call's own buffers (as _euler): each line's formula in its comment
        shape = theta0.shape
        buf = lambda: np.empty(shape)                   # noqa: E731
        t1, t2, t3, t4, a1, a2, a3, a4, o2, o3, o4, ths, tmp, tmp2, tmp3 = (buf() for _ in range(15))
        f1, f2, f3, f4 = (buf() for _ in range(4)) if coulomb else (None,) * 4

        def torque(th, om, ext, tau, fc):
            np.multiply(K, th, out=tau)
            np.subtract(base, tau, out=tau)                 # base - K th
            tau -= np.multiply(np.cos(th, out=tmp), gml, out=tmp)   # - g m L cos(theta)
            tau -= np.multiply(Dv, om, out=tmp)             # - Dv omega
            if coulomb:
                np.multiply(om, inv_wc, out=fc)
                np.tanh(fc, out=fc)
                fc *= tc                                    # fc = tau_c tanh(omega / w)
                tau -= fc
            if ext is not None:
                tau += ext

        def braking(om, out):                               # electrical power not returned: max(-P_el, 0)
            np.multiply(tau_m, om, out=out)
            out += p_copper
            np.negative(out, out=out)
            return np.maximum(out, 0.0, out=out)

        def weighted(v1, v2, v3, v4, out):                  # out = v1 + 2 (v2 + v3) + v4 (v2, v3 in tmp3: free)
            np.add(v2, v3, out=out)
            out *= 2.0
            out += v1
            out += v4
            return out

        th, om = theta0.copy(), omega0.copy()     # updated in place, so the closures below see the step's

        def stage(o_prev, a_prev, step, ext, o, t, f, a):    # o = om + step a_prev; t = torque(th + step o_prev, o)
            np.multiply(a_prev, step, out=o)
            o += om
            np.multiply(o_prev, step, out=ths)
            np.add(ths, th, out=ths)
            torque(ths, o, ext, t, f)
            np.multiply(t, inv_j, out=a)                        # a = t / J

        torque0 = None
        q_om2 = np.zeros(shape) if books else 0.0          # weighted (1, 2, 2, 1) stage sums of the powers
        q_fc = np.zeros(shape) if coulomb and books else 0.0
        q_ext = np.zeros(shape) if booked_load else 0.0
        q_brake = np.zeros(shape) if motor_on and not M.regenerative else 0.0
        half = 0.5 * h
        for s in range(self.rk4_steps):
            e0, e1, e2 = (None, None, None) if load is None else (load[:, 2 * s], load[:, 2 * s + 1],
                                                                  load[:, 2 * s + 2])
            torque(th, om, e0, t1, f1)
            if torque0 is None:
                torque0 = t1.copy()
            o1 = om
            np.multiply(t1, inv_j, out=a1)
            stage(o1, a1, half, e1, o2, t2, f2, a2)
            stage(o2, a2, half, e1, o3, t3, f3, a3)
            stage(o3, a3, h, e2, o4, t4, f4, a4)
            if books:                                       # q_om2 += o1^2 + 2 (o2^2 + o3^2) + o4^2
                q_om2 += weighted(np.multiply(o1, o1, out=tmp), np.multiply(o2, o2, out=tmp2),
                                  np.multiply(o3, o3, out=tmp3), np.multiply(o4, o4, out=ths), tmp2)
            if coulomb and books:                           # q_fc += f1 o1 + 2 (f2 o2 + f3 o3) + f4 o4
                q_fc += weighted(np.multiply(f1, o1, out=tmp), np.multiply(f2, o2, out=tmp2),
                                 np.multiply(f3, o3, out=tmp3), np.multiply(f4, o4, out=ths), tmp2)
            if booked_load:                                 # q_ext += e0 o1 + 2 e1 (o2 + o3) + e2 o4
                np.add(o2, o3, out=tmp)
                np.multiply(e1, 2.0, out=tmp2)
                tmp2 *= tmp
                np.multiply(e0, o1, out=tmp)
                tmp += tmp2
                tmp += np.multiply(e2, o4, out=tmp2)
                q_ext += tmp
            if motor_on and not M.regenerative:             # q_brake += b(o1) + 2 (b(o2) + b(o3)) + b(o4)
                q_brake += weighted(braking(o1, tmp), braking(o2, tmp2), braking(o3, tmp3), braking(o4, ths), tmp2)
            w = h / 6.0
            th += np.multiply(weighted(o1, o2, o3, o4, tmp), w, out=tmp)    # th + w (o1 + 2 (o2 + o3) + o4)
            om += np.multiply(weighted(a1, a2, a3, a4, tmp), w, out=tmp)    # om + w (a1 + 2 (a2 + a3) + a4)
        w = h / 6.0
        S = th - theta0
        zeros = np.zeros(theta0.shape)
        W["motor_work"] = tau_m * S
        if books:
            W["hysteresis"] = D * (w * q_om2)
            W["viscous"] = cv * (w * q_om2)
            W["coulomb"] = zeros + w * q_fc
            W["load_work"] = zeros + w * q_ext
        W["copper"] = p_copper * (h * self.rk4_steps)
        W["braking"] = zeros + w * q_brake
        W["motor_electrical"] = W["motor_work"] + W["copper"] + W["braking"]
        return th, om, S, torque0

    def _integrate(self, T0, K, D, cmd, theta0, omega0, load, books):
        """The scheme's integration of rows with spring torque ``T0``, stiffness
        ``K`` and damping ``D`` (the clutch action's), motor command ``cmd``:
        ``(theta, omega, S, torque at the start, motor torque, energy flows)``."""
        M = self.motor
        tau_m = cmd * M.torque_limit
        amps = tau_m * self._amps_per_nm
        p_copper = amps * amps * M.winding_resistance
        if self.scheme == "report":
            zeros = np.zeros(theta0.shape)
            W = {k: zeros.copy() for k in ("motor_work", "load_work", "hysteresis", "viscous", "coulomb",
                                           "copper", "motor_electrical", "braking")}
            th, om, S, torque0 = self._euler(T0, K, D, tau_m, p_copper, theta0, omega0, load, W)
        else:
            W = {}
            th, om, S, torque0 = self._rk4(T0, K, D, tau_m, p_copper, theta0, omega0, load, W, books)
        return th, om, S, torque0, tau_m, W

    def _outcome(self, th, x_new) -> np.ndarray:
        """(R,) int8 outcome of rows with angles ``th`` and displacements ``x_new`` (R, n)."""
        p = self.params
        angle_bad = _angle_out(p, th)
        out = (x_new > p.x_max) | (x_new < p.x_min)
        spring_bad = out[:, 0].copy()
        for i in range(1, self.n):            # any over the springs, a column at a time (np.any(axis=1) is slow)
            spring_bad |= out[:, i]
        return np.where(angle_bad, np.int8(Outcome.ANGLE_OUT_OF_RANGE),
                        np.where(spring_bad, np.int8(Outcome.SPRING_OUT_OF_RANGE),
                                 np.int8(Outcome.RUNNING))).astype(np.int8)

    def step_every_action(self, x, theta, omega, prev_action, motor=0.0) -> "EveryAction":
        """Each of B states stepped one control step under every clutch action
        and each motor command of ``motor`` (a number or (L,) in [-1, 1]), no
        load: a one-step search's model. ``x`` (B, n); ``theta``, ``omega``,
        ``prev_action`` (B,). Column ``c`` of the (B, 2^n L) results is clutch
        action ``c // L`` with command ``motor[c % L]``; each entry is the same
        bits as :meth:`step` (``books=False``) of that state, action and
        command (for finite states: an infinite displacement spoils every
        action in ``step``, 0 x inf, here only those that engage it), but
        what does not depend on the action (the springs' torques, the
        argument checks) is computed once a state, the springs' summed
        torques for every action at once (:func:`era_sim.model.subset_sums`,
        in spring order as :meth:`step` sums them), the new displacements only
        where they are read (:attr:`EveryAction.outcome`, all of them;
        :meth:`EveryAction.cheapest`, a search's few) and their elastic energy
        never."""
        from .model import subset_sums

        x, theta0, omega0, prev, _, _, _ = self._check(x, theta, omega, prev_action, 0, 0.0, None)
        lv = np.asarray(motor, dtype=np.float64)
        if lv.ndim > 1 or not lv.size or not np.all(np.isfinite(lv)) or np.any(np.abs(lv) > 1.0):
            raise ValueError(f"plant: motor commands must be a number or (L,) numbers, finite and within "
                             f"[-1, 1] (every state gets each), got {motor!r}")
        lv = lv.reshape(-1)
        model = self.model
        B, A, L = len(theta0), 1 << self.n, len(lv)
        C = A * L
        T0 = np.repeat(subset_sums(model.spring_forces_torque(x)), L, axis=1).ravel()
        per = lambda table: np.tile(np.repeat(table, L), B)      # noqa: E731 - an action's, in each column
        th, om, S, _, _, W = self._integrate(T0, per(model.stiffness_table), per(self.damping_table),
                                             np.tile(lv, A * B), np.repeat(theta0, C), np.repeat(omega0, C),
                                             None, False)
        clutch = self.losses.clutch_switch_energy * self._popcount[prev[:, None] ^ np.repeat(np.arange(A), L)]
        shape = (B, C)
        return EveryAction(self, x, th.reshape(shape), om.reshape(shape), W["motor_electrical"].reshape(shape) + clutch,
                           S.reshape(shape), L)

    def step(self, x, theta, omega, prev_action, action, motor=0.0, load=None, *,
             stored: Optional[Dict[str, np.ndarray]] = None, checked: bool = False, books: bool = True) -> PlantStep:
        """Step B arms one control step.

        ``x`` (B, n); ``theta``, ``omega`` (B,); ``prev_action`` (the clutches
        before, for the switching loss) and ``action`` (B,) ints; ``motor``
        (B,) commands in [-1, 1] (fraction of ``torque_limit``); ``load``
        external torque (N m): ``None``, (B,) held, or (B, len(load_offsets)):
        at those times after the step's start (Euler: each substep's start,
        held over it; RK4: every stage time, h/2 apart).

        For a caller that steps the same arms again (the tracking env):
        ``stored``, :meth:`state_energy` of (x, theta, omega) if it has it (the
        last step's ``elastic``, ``kinetic``, ``gravitational``), is not
        computed again; ``checked=True`` skips the checks of the arguments,
        which must then be float64 (B, n) and (B,) arrays, int64 actions in
        range, (B,) motor commands in [-1, 1] and None or a (B, S) load.

        ``books=False`` (a controller's model): the energy of
        :data:`CONTROL_ENERGY_KEYS` only, without the dissipation and load
        quadratures, the state energies before and the balance; the state,
        outcome, torque and those fields are the same bits as with the books
        (RK4; the report's Euler books everything and returns those fields).
        """
        if checked:
            theta0, omega0, prev, act, cmd = theta, omega, prev_action, action, motor
        else:
            x, theta0, omega0, prev, act, cmd, load = self._check(x, theta, omega, prev_action, action, motor, load)
        model = self.model
        u = np.take(model.action_bits, act, axis=0)          # (np.take: as indexing, cheaper)
        c0 = model.spring_forces_torque(x, self._constants(x))
        T0 = np.zeros(theta0.shape, dtype=np.float64)
        uc = np.multiply(u, c0, out=c0).T     # each product as u[:, i] * c0[:, i]: the same bits, one call
        for i in range(self.n):               # summed in spring order, as ERAModel.step
            T0 += uc[i]
        K = np.take(model.stiffness_table, act)
        D = np.take(self.damping_table, act)
        th, om, S, torque0, tau_m, W = self._integrate(T0, K, D, cmd, theta0, omega0, load, books)
        moved = np.take(model.engaged_radius, act, axis=0)
        moved *= np.repeat(S, self.n).reshape(moved.shape)        # u r S (S repeated: a full-width product)
        x_new = np.subtract(x, moved, out=moved)                  # x - u r S
        outcome = self._outcome(th, x_new)
        clutch = self.losses.clutch_switch_energy * self._popcount[prev ^ act]
        # the electrical energy and its parts: every step's (CONTROL_ENERGY_KEYS less the elastic energy)
        energy = {"motor_electrical": W["motor_electrical"], "clutch_electrical": clutch,
                  "motor_work": W["motor_work"], "copper": W["copper"], "braking": W["braking"],
                  "clutch": clutch.copy()}
        if not books:
            energy["elastic"] = self.model.elastic_energy(x_new, self._constants(x_new))
            return PlantStep(x_new, th, om, outcome, torque0, tau_m, energy)
        before = self.state_energy(x, theta0, omega0) if stored is None else stored
        after = self.state_energy(x_new, th, om)
        stored = sum(after[k] - before[k] for k in after)
        flows = W["motor_work"] + W["load_work"] - W["hysteresis"] - W["viscous"] - W["coulomb"]
        energy.update(load_work=W["load_work"], hysteresis=W["hysteresis"], viscous=W["viscous"],
                      coulomb=W["coulomb"], **after, residual=stored - flows)
        return PlantStep(x_new, th, om, outcome, torque0, tau_m, energy)
