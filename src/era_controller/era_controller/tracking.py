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
``beam``           receding-horizon beam search over the same pairs (5 motor
                   levels): ``width`` (16) sequences kept per depth, for
                   ``horizon`` steps (the observation's look-ahead, 5), by
                   the summed step cost; a sequence that leaves the range is
                   dropped; at the last depth a cost for springs past half
                   their travel, ``margin_weight * sum max(0, |x - mid| /
                   half - 0.5)^2`` (the one-step search fills the springs
                   until they hit their limits); the first pair of the best
                   sequence is taken; ``store_weight`` (0.01) adds the
                   stored elastic energy (J) to that last cost; ``beam:WxL``
                   sets the width W and the motor levels L (at n = 12 the
                   default 16 x 5 is refused: ``beam:16x3`` fits). Its model: the
                   plant with one RK4 step a control step, and the load its
                   own estimate (``observer``, on by default: the velocity its
                   last prediction missed by, times J / T; so it has state:
                   one instance per stream of consecutive states, ``reset()``
                   between batches); the others take the load as zero
``hold``           clutches locked, motor off (what the arm does untended)
``learned``        the learned controller shipped for n
                   (``era_controller/pretrained/track_n<N>``, an ``era-hybrid``
                   artifact: :mod:`era_controller.learning.hybrid`); any path
                   of such an artifact works the same way
``rollout:NAME``   NAME (``learned`` or an artifact path) improved by
                   rollouts on the plant model: each of its k candidates
                   taken, its actor steering ``depth - 1`` (3) steps more,
                   the cheapest rollout's first action
                   (:class:`TrackRollout`); ``rollout+greedy:NAME``: the
                   same, with the one-step greedy clutch action (over all
                   2^n, motor off, the load taken as zero, as greedy takes
                   it) among the root candidates, once with the motor off
                   and once with the actor's motor command (the k
                   neighbours of the actor's proto-action appear to miss
                   the actions that keep the gait in range at n = 8 and
                   12; ``greedy_root``); ``rollout+brake:NAME``: that, with
                   a braking check (``stop_steps``: rollouts that end where
                   no braking keeps the arm in range come last, and where
                   every one does, it brakes now; it keeps the n = 12 gait)
``motor-only``     the baseline: the springs locked and the YAML's
                   ``motor_only`` motor (sized for the whole task) under
                   computed torque: ``J (a_ref + wn^2 e + 2 wn de) + m g L
                   cos(theta) + friction``, the reference's velocity and
                   acceleration from its look-ahead; ``motor-only:WN`` sets the
                   bandwidth wn (rad/s, default 15). Its plant is
                   :attr:`TrackingController.plant_params` (the big motor)
=================  ==========================================================

Every controller runs on :attr:`TrackingController.plant_params`, which
:meth:`TrackingController.plant_of` gives (``motor-only``'s is the YAML's
``motor_only`` motor).
"""
from __future__ import annotations

import re
from typing import Callable, Dict, Tuple

import numpy as np

from era_sim.layout import action_bits, bits_to_action, tracking_layout
from era_sim.params import ActuatorParams, is_whole, load_params
from era_sim.plant import Plant, cheapest_in_range

__all__ = ["TrackingController", "LoadObserver", "spring_margin", "TrackGreedy", "TrackBeam", "TrackHold",
           "TrackMotorOnly", "TrackRollout", "tracking_spec", "is_tracking_spec", "load_tracking_controller",
           "TRACKING_CONTROLLERS", "LEARNED", "ROLLOUT", "ROLLOUT_GREEDY", "ROLLOUT_BRAKE", "BEAM_SIZED",
           "OTHER_PLANT", "tracking_spec_problem", "tracking_specs_text"]


class TrackingController:
    """Base: ``act_batch(obs) -> (actions, motor)``."""

    name = "tracking"

    def __init__(self, params: ActuatorParams) -> None:
        if params.plant.tracking is None:
            raise ValueError(f"{params.source}: no tracking section")
        self.params = params
        self.plant_params = self.plant_of(params)     # the plant this controller is meant for
        self.n = params.n
        self.layout = tracking_layout(params.n, params.plant.tracking.lookahead)

    def plant_of(self, params: ActuatorParams) -> ActuatorParams:
        """The plant this controller drives on the actuator ``params``: the
        actuator itself, except for the motor-only baseline (its big motor).
        The one place that says so, for the controller's own model and for a
        plant that differs from it (``era energy --plant-scale``)."""
        return params

    def _split(self, obs):
        obs = np.asarray(obs, dtype=np.float64)
        if obs.ndim == 1:
            obs = obs[None, :]
        return self.layout.split(obs)

    def act_batch(self, obs) -> Tuple[np.ndarray, np.ndarray]:  # pragma: no cover - interface
        raise NotImplementedError

    def reset(self) -> None:
        """Forget what the last states taught (a new batch of episodes); the
        stateless controllers have nothing to forget."""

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
        prev = bits_to_action(f.clutches > 0.5)
        # columns: every clutch action, each with every level (self._cand_a, self._cand_m)
        res = self.plant.step_every_action(f.spring_displacement, f.angle, f.velocity, prev, self.levels)
        target = f.reference[:, 1] if f.reference.shape[1] > 1 else f.reference[:, 0]
        err = target[:, None] - res.theta
        best = res.cheapest(err * err + self.params.plant.tracking.energy_weight * res.electrical)
        return self._cand_a[best], self._cand_m[best]


#: ``stop_steps`` of ``rollout+brake:`` (chosen on the validation episodes, seed 500: docs/energy.md)
BRAKE_STEPS = 8


def spring_margin(params: ActuatorParams, x) -> np.ndarray:
    """(B,) terminal cost of springs near their limits, ``x`` (B, n):
    ``sum max(0, |x - mid| / half - 0.5)^2`` (0 within half the travel of
    the middle; the look-ahead controllers' guard against filling the
    springs until they hit their limits)."""
    mid, half = 0.5 * (params.x_max + params.x_min), 0.5 * (params.x_max - params.x_min)
    u = np.maximum(np.abs(x - mid) / half - 0.5, 0.0)
    return np.sum(u * u, axis=1)


class LoadObserver:
    """The external load a controller cannot see, estimated from how its last
    prediction missed: a torque d held over the step T adds d T / J to the
    velocity, so ``d += J (omega - omega_predicted) / T``. A state that no
    prediction leads to (a new episode: the angle off by more than 0.05 rad or
    a spring by more than 5 mm; another batch size) starts again from 0; one
    reached under other clutches than decided (a command refused or late)
    keeps the estimate as it was. Clipped to twice m g L.

    One instance per stream of consecutive states: :meth:`observe` each
    state, then :meth:`expect` the decision taken in it; :meth:`reset`
    between batches. ``plant``: the prediction model (:class:`era_sim.plant.Plant`)."""

    #: a state this far from the prediction starts a new estimate (rad, m)
    FRESH_ANGLE, FRESH_SPRING = 0.05, 5e-3

    def __init__(self, params: ActuatorParams, plant: Plant) -> None:
        self.params, self.plant, self.n = params, plant, params.n
        self.limit = 2.0 * params.gravity * params.mass * params.length
        self.reset()

    def reset(self) -> None:
        self._expect = None                 # (theta, omega, x, action) predicted for the states now observed
        self.estimate = None                # (B,) N m
        self._last = None                   # (observation, decision): a state seen again gets the same answer

    def observe(self, f) -> np.ndarray:
        """The estimate (B,) N m for the states ``f`` (a :class:`era_sim.layout.TrackingObservation`)."""
        B = len(f.angle)
        if self._expect is None or len(self._expect[0]) != B:
            self.estimate = np.zeros(B)
            return self.estimate.copy()
        est = np.zeros(B) if self.estimate is None or len(self.estimate) != B else self.estimate
        th_pred, om_pred, x_pred, decided = self._expect
        applied = bits_to_action(f.clutches > 0.5)
        fresh = ((np.abs(f.angle - th_pred) > self.FRESH_ANGLE)
                 | (np.abs(f.spring_displacement - x_pred).max(axis=1) > self.FRESH_SPRING))
        update = est + self.params.inertia * (f.velocity - om_pred) * self.params.control_rate_hz
        est = np.where(fresh, 0.0, np.where(applied == decided, update, est))
        self.estimate = np.clip(est, -self.limit, self.limit)
        return self.estimate.copy()

    def expect(self, f, actions, motor, load, obs=None, predicted=None) -> None:
        """Record what the decision (``actions``, ``motor``) taken in ``f`` should lead to
        (``predicted``: its (theta, omega, x) if the caller stepped the plant on it
        already); with ``obs`` (the raw (B, width) observation), :meth:`recall` gives it back."""
        if predicted is None:
            nxt = self.plant.step(f.spring_displacement, f.angle, f.velocity, bits_to_action(f.clutches > 0.5),
                                  actions, motor, load, books=False)
            predicted = (nxt.theta, nxt.omega, nxt.x)
        self._expect = (*predicted, np.array(actions))
        self._last = None if obs is None else (np.array(obs, dtype=np.float64), (np.array(actions), np.array(motor)))

    def recall(self, obs):
        """The decision recorded for exactly this observation (republished unchanged), or None."""
        if self._last is not None and self._last[0].shape == obs.shape and np.array_equal(self._last[0], obs):
            return self._last[1][0].copy(), self._last[1][1].copy()
        return None


def _cheapest_first_step(cost: np.ndarray, outcome: np.ndarray, B: int, C: int) -> np.ndarray:
    """(B,) the index of each arm's cheapest first step of its C, one that stays in range if any
    does: what a look-ahead controller takes when every sequence leaves the range."""
    return cheapest_in_range(cost.reshape(B, C), (outcome != 0).reshape(B, C))


def _cost_weight(name: str, value) -> float:
    """A look-ahead cost weight, checked: finite, within [0, 1e6]."""
    v = float(value)
    if not (np.isfinite(v) and 0.0 <= v <= 1e6):
        raise ValueError(f"{name} must be within [0, 1e6], got {value!r}")
    return v


class TrackBeam(TrackingController):
    """Receding-horizon beam search over the hybrid action (see the module table)."""

    name = "beam"
    #: width x 2^n x levels: the most plant steps a depth per arm; the widest beam, the most levels
    MAX_ROWS, MAX_WIDTH, MAX_LEVELS = 200_000, 4096, 1025
    #: its size unless given (``beam``; any other is named ``beam:WxL``)
    WIDTH, LEVELS = 16, 5

    def __init__(self, params: ActuatorParams, horizon: int = 0, width: int = WIDTH, levels: int = LEVELS,
                 margin_weight: float = 1.0, store_weight: float = 0.01, observer: bool = True) -> None:
        super().__init__(params)
        from dataclasses import replace

        from era_sim.params import with_plant
        look = params.plant.tracking.lookahead
        horizon = int(horizon) or look
        if not 1 <= horizon <= look:
            raise ValueError(f"beam horizon must be within [1, lookahead = {look}], got {horizon}")
        if not 1 <= int(width) <= self.MAX_WIDTH or not 1 <= int(levels) <= self.MAX_LEVELS:
            raise ValueError(f"beam width must be within [1, {self.MAX_WIDTH}] and levels within "
                             f"[1, {self.MAX_LEVELS}], got {width}, {levels}")
        margin_weight, store_weight = _cost_weight("margin_weight", margin_weight), _cost_weight("store_weight",
                                                                                               store_weight)
        per_state = int(width) * (1 << self.n) * (int(levels) if levels > 1 else 1)
        if per_state > self.MAX_ROWS:
            fit = max(1, min(self.MAX_WIDTH, self.MAX_ROWS // ((1 << self.n) * 3)))
            raise ValueError(f"beam: width x 2^n x levels = {per_state:,} plant steps a depth per arm; at most "
                             f"{self.MAX_ROWS:,} (n = {self.n}: a smaller width or fewer levels, beam:WxL, "
                             f"e.g. beam:{fit}x3)")
        self.horizon, self.width, self.margin_weight = horizon, int(width), float(margin_weight)
        if (self.width, int(levels)) != (self.WIDTH, self.LEVELS):
            self.name = f"beam:{self.width}x{int(levels)}"
        self.store_weight = float(store_weight)
        self.observer = bool(observer)
        # its model: the plant with one RK4 step a control step (a prediction, not the energy books)
        self.plant = Plant(with_plant(params, tracking=replace(params.plant.tracking, rk4_substeps=1)))
        self.load_observer = LoadObserver(params, self.plant)
        self.reset()
        A = 1 << self.n
        lv = np.linspace(-1.0, 1.0, int(levels)) if levels > 1 and params.plant.motor.torque_limit else np.zeros(1)
        self._cand_a = np.repeat(np.arange(A, dtype=np.int64), len(lv))
        self._cand_m = np.tile(lv, A)

    def reset(self) -> None:
        """Forget the load estimate (a new batch of episodes)."""
        self.load_observer.reset()

    @property
    def load_estimate(self):
        """(B,) N m: the load estimate of the last decision, or None."""
        return self.load_observer.estimate

    def act_batch(self, obs, load=None):
        """``load``: the external torque now (N m, (B,)) if known; else, with
        ``observer``, its estimate from the last step (:class:`LoadObserver`)."""
        obs2 = np.atleast_2d(np.asarray(obs, dtype=np.float64))
        f = self._split(obs2)
        B, C, W = len(f.angle), len(self._cand_a), self.width
        if load is None and self.observer:
            again = self.load_observer.recall(obs2)
            if again is not None:                                  # republished: decided already
                return again
            load = self.load_observer.observe(f)
        weight = self.params.plant.tracking.energy_weight
        # the beam: per arm up to W states (row = arm * k + j), their cost so far and first decision
        arm = np.arange(B)
        x, th, om = f.spring_displacement, f.angle, f.velocity
        prev = bits_to_action(f.clutches > 0.5)
        cost = np.zeros(B)
        first_a = first_m = None
        fallback = None
        for d in range(self.horizon):
            k = len(arm) // B                                 # beam states per arm now
            rep = lambda v: np.repeat(v, C, axis=0)          # noqa: E731 - each state once per candidate
            a = np.tile(self._cand_a, len(arm))
            m = np.tile(self._cand_m, len(arm))
            res = self.plant.step(rep(x), rep(th), rep(om), rep(prev), a, m,
                                  None if load is None else np.repeat(load[arm], C), books=False)
            err = f.reference[np.repeat(arm, C), d + 1] - res.theta
            c = rep(cost) + err * err + weight * res.electrical
            if d == 0:
                first_a, first_m = a, m
                # every sequence leaves the range: the cheapest first step, one that stays in if any does
                fallback = _cheapest_first_step(c, res.outcome, B, C)
            else:
                first_a, first_m = rep(first_a), rep(first_m)
            c = np.where(res.outcome != 0, np.inf, c)
            total = c
            if d == self.horizon - 1:
                total = (c + self.margin_weight * spring_margin(self.params, res.x)
                         + self.store_weight * res.energy["elastic"])
            # keep the W best of each arm's k * C children
            per = total.reshape(B, k * C)
            keep = min(W, k * C)
            idx = np.argpartition(per, keep - 1, axis=1)[:, :keep] if keep < k * C else np.tile(np.arange(k * C),
                                                                                                 (B, 1))
            rows = (np.arange(B)[:, None] * (k * C) + idx).ravel()
            if d == self.horizon - 1:
                best = rows.reshape(B, keep)[np.arange(B), np.argmin(total[rows].reshape(B, keep), axis=1)]
                ok = np.isfinite(total[best])
                a_out = np.where(ok, first_a[best], self._cand_a[fallback])
                m_out = np.where(ok, first_m[best], self._cand_m[fallback])
                if self.observer:            # what this decision should lead to, for the next estimate
                    self.load_observer.expect(f, a_out, m_out, load, obs=obs2)
                return a_out, m_out
            x, th, om, prev, cost = res.x[rows], res.theta[rows], res.omega[rows], a[rows], c[rows]
            first_a, first_m = first_a[rows], first_m[rows]
            arm = np.repeat(np.arange(B), keep)
        raise AssertionError("unreachable")  # pragma: no cover


class TrackRollout(TrackingController):
    """A proposing controller's decisions improved by rollouts on the plant model.

    ``rollout:learned`` (or ``rollout:<an era-hybrid artifact>``) is one step of
    policy improvement by rollout (Bertsekas, *Rollout, Policy Iteration, and
    Distributed Reinforcement Learning*, 2020, ch. 2) with the learned
    controller of :mod:`era_controller.learning.hybrid` as the base policy
    (any ``base`` with its ``propose(obs, load, k) -> (inputs, motor,
    candidates)`` and a :class:`LoadObserver` as ``load_observer``):

    1. the base's ``k`` candidate clutch actions (the neighbours of the actor's
       proto-action), each with the actor's motor command, are taken on the
       plant model;
    2. from each resulting state the base's actor steers for ``depth - 1``
       more steps (the clutch action nearest its proto-action, its motor
       command: the actor's nearest-neighbour policy, cheaper than the base's
       own critic-scored decision, so the improvement is over that policy,
       not guaranteed over the base);
    3. each rollout is charged the task's own step cost, ``(reference[+d] -
       theta)^2 + energy_weight * electrical J``, summed, plus at its end
       ``margin_weight *`` :func:`spring_margin` and
       ``store_weight *`` the stored elastic energy (J); a rollout that leaves
       the range is out;
    4. the first action of the cheapest rollout is taken (every rollout out:
       the cheapest first step, one that stays in range if any does).

    The model is the base's own safety check's: the plant with one RK4 step a
    control step, and the external load the base's
    :class:`era_controller.tracking.LoadObserver` estimates, held over the
    rollout. The cost reads the reference at ``+1 .. +depth`` (``depth`` is at
    most the observation's look-ahead); the networks' inputs past the look-ahead
    hold its last sample. A decision costs ``k * depth`` plant steps and ``depth
    - 1`` actor passes over ``k`` rows, independent of ``2^n`` beyond the
    neighbour lookup.

    ``greedy_root`` (``rollout+greedy:``) adds two root candidates: the
    clutch action of a one-step search over all 2^n (the motor off, the task's
    step cost on the same model with the load taken as zero, as ``greedy``
    takes it, out-of-range steps last), once with the motor off and once with
    the actor's motor command; each is rolled out as the others, under the
    load estimate. It costs ``B 2^n`` more model steps a decision, searched
    ``2^16 >> n`` states at a time by :meth:`era_sim.plant.Plant.step_every_action`
    (its time and memory: docs/performance.md, ninth stop). (With the
    load estimate in the search too, it kept 0 of 8 validation gait episodes
    at n = 8, against 8 of 8 with it taken as zero: docs/energy.md.)

    ``stop_steps`` > 0 (``rollout+brake:``, with ``greedy_root``): a braking
    check (:meth:`brakes`) at the end of every rollout that stayed in range:
    can the arm still be kept in range for ``stop_steps`` more steps (or
    brought to rest) by holding one of three braking actions, the motor at its
    limit against the velocity? Rollouts that end where it cannot are ranked
    after all that end where it can, before those out of range; and where no rollout ends where it can,
    the braking action is taken now, if it keeps the arm in range from here.
    The check runs on the cheapest rollout first and on the others only where
    that one is lost (:meth:`cheapest_kept`: the same decision as checking
    them all, in half the time at n = 12: docs/performance.md, ninth stop).
    At n = 12 on the 16 test gait episodes it kept 16 (``rollout+greedy:`` 11)
    and 16 stair episodes (10); at n = 8 it lost gait episodes that
    ``rollout+greedy:`` keeps, so it is not the default (docs/energy.md).

    The defaults (``depth`` 4, ``margin_weight`` 0.3, ``store_weight`` 0) were
    chosen at n = 5 on the validation episodes of distill-track (seed 500, 8 per
    task), never on the test seeds ``era energy`` quotes (1000 on), and
    ``greedy_root`` on the same episodes at n = 5, 8 and 12; the trials are in
    docs/energy.md. It has state, like its base: one instance per stream
    of consecutive states, ``reset()`` between batches; a state republished
    unchanged gets the same answer.
    """

    name = "rollout"

    def __init__(self, base: TrackingController, depth: int = 4, margin_weight: float = 0.3,
                 store_weight: float = 0.0, greedy_root: bool = False, stop_steps: int = 0) -> None:
        if not callable(getattr(base, "propose", None)) or not isinstance(getattr(base, "load_observer", None),
                                                                          LoadObserver):
            raise ValueError(f"rollout needs a learned tracking controller (an era-hybrid artifact) as its base, "
                             f"got {type(base).__name__}")
        super().__init__(base.params)
        look = self.layout.lookahead
        if isinstance(depth, bool) or not isinstance(depth, (int, np.integer)) or not 1 <= depth <= look:
            raise ValueError(f"rollout depth must be an integer within [1, lookahead = {look}], got {depth!r}")
        self.base, self.depth = base, int(depth)
        self.margin_weight = _cost_weight("margin_weight", margin_weight)
        self.store_weight = _cost_weight("store_weight", store_weight)
        self._bits = action_bits(self.n).astype(np.float64)
        if not isinstance(greedy_root, (bool, np.bool_)):
            raise ValueError(f"greedy_root must be True or False, got {greedy_root!r}")
        self.greedy_root = bool(greedy_root)
        if self.greedy_root:
            self.name = "rollout+greedy"
        if not is_whole(stop_steps, 0, 100):
            raise ValueError(f"stop_steps must be an integer within [0, 100], got {stop_steps!r}")
        self.stop_steps = int(stop_steps)
        if self.stop_steps:          # the spec rollout+brake: is the greedy root and the check
            self.name = "rollout+brake" if self.greedy_root else "rollout+stop-check"
        self.reset()

    @property
    def load_observer(self):
        """The base's load estimate, which the rollouts use and this controller keeps."""
        return self.base.load_observer

    def reset(self) -> None:
        """Forget the load estimate (a new batch of episodes)."""
        self.base.reset()

    def _greedy_clutch(self, f, plant, weight) -> np.ndarray:
        """(B,) the clutch action of a one-step search over all 2^n from each
        state, the motor off, on ``plant`` with no load: the least
        ``(reference[+1] - theta')^2 + weight * E``, steps out of range last."""
        B = len(f.angle)
        prev = bits_to_action(f.clutches > 0.5)
        out = np.empty(B, dtype=np.int64)
        block = max(1, (1 << 16) >> self.n)          # states a call: at most 2^16 rows (about 0.1 GB)
        for s in range(0, B, block):
            e = min(B, s + block)
            res = plant.step_every_action(f.spring_displacement[s:e], f.angle[s:e], f.velocity[s:e], prev[s:e])
            err = f.reference[s:e, 1:2] - res.theta
            # every step out of range: the least cost anyway (the rollouts then decide)
            out[s:e] = res.cheapest(err * err + weight * res.electrical)
        return out

    def brakes(self, plant, x, th, om, prev, load, any_works: bool = False):
        """Whether each state can be kept in range for ``stop_steps`` control
        steps, or brought to rest in range before, by one of three braking
        actions held over them, each with the motor at its limit against the
        velocity: the clutches as they are; connected exactly the springs whose
        torque ``r (k x + b)`` opposes the velocity, the others locked; every
        spring locked. On ``plant`` (the rollouts' model) under ``load`` held.
        Returns ``(ok (R,), the first braking action that works (R,), its motor
        command (R,), its first step's (theta, omega, x))`` (the clutches as
        they are where none works). ``any_works``: ``ok`` only (the rest is
        None), a state's other actions no longer stepped once one has brought
        it to rest."""
        R, K = len(th), 3
        sgn = np.where(om >= 0.0, 1.0, -1.0)
        k, b = np.asarray(self.params.k), np.asarray(self.params.b)
        opposing = (k * x + b) * sgn[:, None] < 0.0        # spring i's torque r (k x + b) against the velocity
        acts = np.stack([prev, bits_to_action(opposing), np.zeros(R, dtype=np.int64)], axis=1)
        rep = lambda v: np.repeat(v, K, axis=0)  # noqa: E731 - each state once per braking action
        bx, bth, bom, bprev, bs = rep(x), rep(th), rep(om), rep(prev), rep(sgn)
        ba, bm = acts.ravel(), -bs
        stages = np.repeat(rep(load)[:, None], len(plant.load_offsets), axis=1)    # the load at every stage time
        ok = np.zeros(R * K, dtype=bool)
        alive = np.ones(R * K, dtype=bool)       # in range, still moving
        first = None
        for j in range(self.stop_steps):
            i = np.arange(R * K) if j == 0 else np.flatnonzero(alive)
            if not len(i):
                break
            # past the first step the inputs are the plant's own states and the actions above
            res = plant.step(bx[i], bth[i], bom[i], bprev[i], ba[i], bm[i], stages[i], books=False, checked=j > 0)
            if j == 0:
                first = (res.theta, res.omega, res.x)
            stopped = (res.outcome == 0) & (res.omega * bs[i] <= 0.0)
            ok[i[stopped]] = True
            alive[i[(res.outcome != 0) | stopped]] = False
            if any_works:
                alive &= ~np.repeat(ok.reshape(R, K).any(axis=1), K)
            bx[i], bth[i], bom[i], bprev[i] = res.x, res.theta, res.omega, ba[i]
        ok = (ok | alive).reshape(R, K)      # at rest in range, or still moving but in range all along
        if any_works:
            return ok.any(axis=1), None, None, None
        pick = np.argmax(ok, axis=1)             # the first that works (the clutches as they are first)
        row = np.arange(R) * K + pick
        return ok.any(axis=1), ba[row], bm[row], tuple(v[row] for v in first)

    def cheapest_kept(self, plant, per, x, th, om, prev, held) -> np.ndarray:
        """(B,) for each state the cheapest of its rollouts (``per`` (B, C) costs,
        inf out of range; their end states (B C, ...)) that ends where
        :meth:`brakes` keeps the arm in range, -1 where none does: the lowest
        column among equal costs, as ``argmin`` of the costs with the others
        set to inf (for costs that are >= 0 or inf, as the rollouts' sums are:
        a NaN is never kept here, where ``argmin`` would pick it). Checked
        lazily: the cheapest first (kept nearly always: one braking check on
        three rows), then all the others at once."""
        B, C = per.shape
        order = np.argsort(per, axis=1, kind="stable")     # cheapest first, ties by column
        best = np.full(B, -1, dtype=np.int64)
        for lo, hi in ((0, 1), (1, C)):
            todo = np.flatnonzero(best < 0)
            if not len(todo) or lo >= C:
                break
            cols = order[todo, lo:hi]
            finite = np.isfinite(per[todo[:, None], cols])   # a rollout out of range is never kept
            rows = (todo[:, None] * C + cols)[finite]
            if not len(rows):
                break                    # the rest are out of range too (sorted: inf last)
            kept = np.zeros(cols.shape, dtype=bool)
            kept[finite] = self.brakes(plant, x[rows], th[rows], om[rows], prev[rows], held[rows],
                                       any_works=True)[0]
            hit = kept.any(axis=1)
            best[todo[hit]] = cols[hit, np.argmax(kept[hit], axis=1)]
        return best

    def act_batch(self, obs):
        obs2 = np.atleast_2d(np.asarray(obs, dtype=np.float64))
        observer = self.base.load_observer
        again = observer.recall(obs2)
        if again is not None:
            return again
        f = self._split(obs2)
        load = observer.observe(f)
        _, motor, cand = self.base.propose(obs2, load)
        k = cand.shape[1]
        weight = self.params.plant.tracking.energy_weight
        plant = observer.plant
        motors = np.repeat(motor[:, None], k, axis=1)
        if self.greedy_root:
            g = self._greedy_clutch(f, plant, weight)[:, None]
            cand = np.concatenate([cand, g, g], axis=1)
            motors = np.concatenate([motors, np.zeros_like(g, dtype=np.float64), motor[:, None]], axis=1)
        B, C = cand.shape
        rep = lambda v: np.repeat(v, C, axis=0)  # noqa: E731 - each state once per candidate
        x, th, om, ref, held = (rep(f.spring_displacement), rep(f.angle), rep(f.velocity), rep(f.reference),
                                rep(load))
        prev = rep(bits_to_action(f.clutches > 0.5))
        a, m = cand.ravel(), motors.ravel()
        first_a, first_m = a, m
        cost = np.zeros(B * C)
        held_stages = np.broadcast_to(held[:, None], (B * C, len(plant.load_offsets)))
        for d in range(self.depth):
            # the root's inputs are checked; past it they are the plant's own states, the scheme's
            # actions and the actor's tanh (finite unless its input was not: then checked, to fail)
            trusted = d > 0 and np.isfinite(m).all()
            res = plant.step(x, th, om, prev, a, m, held_stages if trusted else held, checked=trusted, books=False)
            err = ref[:, d + 1] - res.theta
            cost = cost + err * err + weight * res.electrical
            if d == 0:
                predicted = (res.theta, res.omega, res.x)
                fallback = _cheapest_first_step(cost, res.outcome, B, C)
            out = res.outcome != 0
            cost = np.where(out, np.inf, cost)
            # a rollout out of range is over: its state is held (the networks never see a state past a limit)
            x, th, om = np.where(out[:, None], x, res.x), np.where(out, th, res.theta), np.where(out, om, res.omega)
            prev = np.where(out, prev, a)
            if d == self.depth - 1:
                cost = cost + self.margin_weight * spring_margin(self.params, x) \
                    + self.store_weight * res.energy["elastic"]
                break
            window = np.concatenate([ref[:, d + 1:], np.repeat(ref[:, -1:], d + 1, axis=1)], axis=1)
            o = self.layout.build(self._bits[prev], x, th, om, window)
            _, m, near = self.base.propose(o, held, 1)
            a = near[:, 0]
        per = cost.reshape(B, C)
        # the cheapest rollout that ends where braking keeps the arm in range; else (stop_steps) the
        # cheapest in range, braking now instead where that keeps it in range; else the fallback
        if self.stop_steps:
            best = self.cheapest_kept(plant, per, x, th, om, prev, held)
            none_safe = best < 0
        else:
            best, none_safe = np.argmin(per, axis=1), np.zeros(B, dtype=bool)
        best = np.where(none_safe, np.argmin(per, axis=1), best)
        best = np.where(np.isfinite(per[np.arange(B), best]), best, fallback)
        row = np.arange(B) * C + best
        actions, motors = first_a[row], first_m[row]
        predicted = tuple(v[row] for v in predicted)
        if self.stop_steps and none_safe.any():
            # no rollout ends where braking keeps the arm in range: brake now, where that does
            i = np.flatnonzero(none_safe)
            ok, ba, bm, bp = self.brakes(plant, f.spring_displacement[i], f.angle[i], f.velocity[i],
                                         bits_to_action(f.clutches[i] > 0.5), load[i])
            j = i[ok]
            actions[j], motors[j] = ba[ok], bm[ok]           # (fancy-indexed above: copies)
            for v, w in zip(predicted, bp):
                v[j] = w[ok]
        observer.expect(f, actions, motors, load, obs=obs2, predicted=predicted)
        return actions, motors


class TrackMotorOnly(TrackingController):
    """The motor-only baseline (see the module table)."""

    name = "motor-only"

    def __init__(self, params: ActuatorParams, bandwidth: float = 15.0) -> None:
        if not (np.isfinite(bandwidth) and 0.1 <= bandwidth <= 200.0):
            raise ValueError(f"motor-only bandwidth must be within [0.1, 200] rad/s, got {bandwidth}")
        super().__init__(params)
        self.wn = float(bandwidth)
        self.name = "motor-only" if bandwidth == 15.0 else f"motor-only:{bandwidth:g}"
        if self.layout.lookahead < 2:
            raise ValueError("motor-only needs a reference look-ahead of at least 2 steps")

    def plant_of(self, params: ActuatorParams) -> ActuatorParams:
        from era_sim.params import with_plant
        big = params.plant.motor_only
        if big is None:
            raise ValueError(f"{params.source}: no motor_only section (the baseline's motor)")
        if not big.torque_limit > 0.0:
            raise ValueError(f"{params.source}: motor_only.torque_limit must be > 0 for the motor-only baseline")
        return with_plant(params, motor=big)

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
    "beam": TrackBeam,
    "hold": TrackHold,
    "motor-only": TrackMotorOnly,
}


#: the spec of the shipped learned controller (``pretrained/track_n<N>``)
LEARNED = "learned"
#: ``rollout:learned`` / ``rollout:<artifact>``: that learned controller improved by rollouts
#: (:class:`TrackRollout`)
ROLLOUT = "rollout:"
#: ``rollout+greedy:learned`` / ``rollout+greedy:<artifact>``: the same, with the one-step
#: greedy clutch action among the root candidates (``TrackRollout(greedy_root=True)``)
ROLLOUT_GREEDY = "rollout+greedy:"
#: ``rollout+brake:learned`` / ``rollout+brake:<artifact>``: the same as ``rollout+greedy:``, with
#: the braking check (``TrackRollout(greedy_root=True, stop_steps=BRAKE_STEPS)``)
ROLLOUT_BRAKE = "rollout+brake:"
_ROLLOUTS = {ROLLOUT: {}, ROLLOUT_GREEDY: {"greedy_root": True},        # prefix -> TrackRollout's settings
             ROLLOUT_BRAKE: {"greedy_root": True, "stop_steps": BRAKE_STEPS}}
#: ``beam:WxL``: the planner with width W and L motor levels (:class:`TrackBeam`; whole numbers of
#: up to 6 digits, their ranges the planner's own)
BEAM_SIZED = "beam:WxL"
_BEAM_SIZED = re.compile(r"beam:([0-9]{1,6})x([0-9]{1,6})")


def _beam_size(text: str):
    """(width, levels) of a ``beam:WxL`` spec, or None."""
    m = _BEAM_SIZED.fullmatch(text)
    return None if m is None else (int(m.group(1)), int(m.group(2)))


def _rollout_of(text: str):
    """(prefix, the base's spec) of a rollout spec, or None."""
    for prefix in _ROLLOUTS:
        if text.startswith(prefix):
            return prefix, text[len(prefix):]
    return None


def _is_learned_spec(text: str) -> bool:
    """``learned`` or an artifact path."""
    from .artifacts import looks_like_artifact
    return text == LEARNED or looks_like_artifact(text)


def is_tracking_spec(text: str) -> bool:
    """Whether ``text`` names a tracking controller (a name, ``learned``, an artifact path
    that is on disk, or ``rollout:`` / ``rollout+greedy:`` / ``rollout+brake:`` and one of
    the last two). An artifact name that is not there (``x.json``) is not one: the
    arguments' and parameters' checks say so (:func:`tracking_spec_problem`), not the load."""
    rollout = _rollout_of(text)
    if rollout is None and (text in TRACKING_CONTROLLERS or _beam_size(text) is not None):
        return True
    inner = text if rollout is None else rollout[1]
    from .artifacts import artifact_on_disk
    return inner == LEARNED or (_is_learned_spec(inner) and artifact_on_disk(inner))


#: the controllers of :data:`TRACKING_CONTROLLERS` that drive another plant than the arm's (the
#: motor-only baseline's motor): era energy and era frontier run them; policy_node, which drives
#: the arm, refuses them (its check: a controller's ``plant_params`` is not its ``params``)
OTHER_PLANT = ("motor-only",)


def tracking_specs_text(for_node: bool = False) -> str:
    """The tracking controllers' specs in words, for messages and parameter
    descriptors: :data:`TRACKING_CONTROLLERS` (``for_node``: less
    :data:`OTHER_PLANT`, what policy_node can run) and the learned ones, from
    the names that define them."""
    names = ", ".join(k for k in sorted(TRACKING_CONTROLLERS) if not (for_node and k in OTHER_PLANT))
    return (f"{names}, {BEAM_SIZED} (width, motor levels), {LEARNED}, an era-hybrid artifact path, "
            f"{ROLLOUT}{LEARNED} or {ROLLOUT}PATH, "
            f"{ROLLOUT_GREEDY}{LEARNED} or {ROLLOUT_GREEDY}PATH, {ROLLOUT_BRAKE}{LEARNED} or {ROLLOUT_BRAKE}PATH")


def tracking_spec(text: str) -> str:
    """argparse type: a tracking controller name, ``learned`` or an artifact path, or
    ``motor-only:WN`` with WN a number."""
    import argparse
    import math
    if is_tracking_spec(text) or text == "motor-ideal":   # era energy's computed baseline
        return text
    if text.startswith("motor-only:"):
        try:
            if math.isfinite(float(text.split(":", 1)[1])):
                return text
        except ValueError:
            pass
    raise argparse.ArgumentTypeError(f"{text!r}: {tracking_spec_problem(text)}")


def tracking_spec_problem(text: str, for_node: bool = False) -> str:
    """Why ``text`` (not :func:`is_tracking_spec`) names no tracking controller, in
    words: a path that does not exist or is not an artifact, or else the specs
    there are (``for_node``: those policy_node runs)."""
    import os

    from .artifacts import looks_like_artifact
    rollout = _rollout_of(text)
    inner = rollout[1] if rollout else text
    if os.sep in inner or looks_like_artifact(inner):     # meant as a path (a name with a suffix is one)
        if os.path.exists(inner):
            return f"{inner!r} is not an era-hybrid artifact"
        return f"no era-hybrid artifact at {inner!r} (no such file)"
    return f"one of {tracking_specs_text(for_node)}" + ("" if for_node else ", or motor-only:WN (rad/s)")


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
    sized = _beam_size(spec) if isinstance(spec, str) else None
    if sized is not None:
        return TrackBeam(p, width=sized[0], levels=sized[1])
    rollout = _rollout_of(spec) if isinstance(spec, str) else None
    if rollout is not None:
        prefix, inner = rollout
        if not is_tracking_spec(spec):
            raise ValueError(f"{spec!r}: {prefix} takes {LEARNED} or an era-hybrid artifact path: "
                             f"{tracking_spec_problem(inner)}")
        return TrackRollout(load_tracking_controller(inner, params=p), **_ROLLOUTS[prefix])
    if spec not in TRACKING_CONTROLLERS and _is_learned_spec(spec):
        import os

        from .artifacts import CheckpointError, load_artifact_policy, pretrained_dir
        path = os.path.join(pretrained_dir(), f"track_n{p.n}") if spec == LEARNED else spec
        if spec == LEARNED and not os.path.isfile(path + ".json"):
            raise CheckpointError(f"no learned tracking controller shipped for n={p.n} ({path}.json)")
        return load_artifact_policy(path, n=p.n, params=p, name="learned", task="track")  # format by entry point
    if spec not in TRACKING_CONTROLLERS:
        raise ValueError(f"unknown tracking controller {spec!r}; known: {sorted(TRACKING_CONTROLLERS)}")
    return TRACKING_CONTROLLERS[spec](p)
