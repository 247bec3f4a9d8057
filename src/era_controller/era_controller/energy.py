"""``era energy``: tracking error and energy of tracking controllers, task by task.

    era energy --n 5 --controller greedy greedy-clutch --episodes 8 --seed 1000 [--json] [--ray ADDRESS]

For every task (``steps``, ``sine``: no load; ``gait``, ``stair``: with their
loads, :mod:`era_sim.tasks`) and controller
(:mod:`era_controller.tracking`), ``--episodes`` episodes of
``era_sim/ERA-track-v0`` (the batched env; episode i starts from generator
seed ``seed + i``, the same for every controller) are run to their end. An
episode that leaves the range ends there; ``completed`` says how many ran
their full length, and every figure covers the steps that were run.

==================  ==========================================================
``rms_error_deg``   root mean square of reference - angle over every step
``electrical_j``    motor + clutch electrical energy per episode (mean)
``motor_j``         of it, the motor's; ``clutch_j`` the clutches'
``dissipated_j``    per mechanism (hysteresis, viscous, coulomb, copper,
                    braking, clutch), per episode
``load_work_j``     work of the external load on the arm, per episode
``stored_change_j`` stored energy at the end minus at the start (elastic +
                    kinetic + gravitational), per episode: energy drawn from
                    the springs counts against a controller here
``residual_j``      the largest |balance residual| of an episode (the integrator's error)
``motor-ideal``     (a controller name) the motor-only baseline at zero error,
                    computed by inverse dynamics (:func:`ideal_motor_only`)
``decision_ms``     p50 / p99 of one controller call for one state, on one
                    BLAS thread (as policy_node's ``blas_threads`` default)
``cost``            minus the return per episode (mean): the task's own
                    objective, squared error + weight x electrical J + the
                    out-of-range penalty (motor-ideal: weight x its J)
==================  ==========================================================
"""
from __future__ import annotations

import argparse
import copy
import functools
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Dict, List, Optional, Sequence

import numpy as np

from era_sim import rt
from era_sim.params import load_params, plant_fields
from era_sim.plant import DISSIPATION_KEYS
from era_sim.track_env import ERATrackVectorEnv

from .tracking import BEAM_SIZED, TRACKING_CONTROLLERS, load_tracking_controller, tracking_spec

__all__ = ["EnergyRow", "TASKS", "run_energy", "ideal_motor_only", "energy_row", "scaled_params", "mismatch_check",
           "preload_controllers", "add_parser"]

#: task name -> (reference kind, load kind)
TASKS = {"steps": ("steps", "none"), "sine": ("sine", "none"), "gait": ("gait", "gait"),
         "stair": ("stair", "stair")}


@dataclass
class EnergyRow:
    task: str
    controller: str
    n: int
    episodes: int
    completed: int
    steps: float
    rms_error_deg: float
    electrical_j: float
    motor_j: float
    clutch_j: float
    load_work_j: float
    stored_change_j: float
    residual_j: float
    decision_ms_p50: float
    decision_ms_p99: float
    dissipated_j: Dict[str, float] = field(default_factory=dict)
    #: mean episode cost: minus the return (squared error, weight x electrical J, out-of-range penalty)
    cost: float = math.nan
    #: the simulated plant, when it is not the controller's model (``--plant-scale``); None: the model's
    plant: Optional[str] = None
    #: the controller's model (the actuator file and its ``--scale``), when ``plant`` is set
    model: Optional[str] = None

    def as_dict(self) -> dict:
        return asdict(self)


def run_energy(controller, task: str, n: int = 5, episodes: int = 8, seed: int = 1000,
               params_file=None, timing_calls: int = 50, params=None, plant=None) -> EnergyRow:
    """One row: ``episodes`` episodes of ``task`` under ``controller`` (a spec,
    or a :class:`TrackingController`, which is reset first) (``params``, if
    given, instead of loading ``n`` / ``params_file``).

    ``plant``: the actuator simulated, when it is not the one the controller
    was built for (a model mismatch: the controller keeps ``params`` as its
    model, and a learned artifact its own plant): the same ``n`` and
    ``tracking`` section (the observation and the cost), any losses and
    motors (see :func:`mismatch_check`)."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; known: {sorted(TASKS)}")
    if not isinstance(controller, str):
        if params is not None and (params.n != controller.params.n or plant_fields(params)
                                   != plant_fields(controller.params)):
            raise ValueError(f"run_energy: the controller is for another actuator than params ({params.source})")
        params = controller.params
    params = params if params is not None else load_params(n, params_file)
    if isinstance(controller, str):
        ctl = load_tracking_controller(controller, params=params)
        # decisions are timed on a second instance: a controller with state (beam's load
        # estimate) must see only its own batch's steps
        timer = load_tracking_controller(controller, params=params) if timing_calls else None
    else:
        ctl = controller
        timer = copy.deepcopy(ctl) if timing_calls else None
    for c in (ctl, timer):
        if c is not None:
            c.reset()
    if plant is not None:
        mismatch_check(params, plant)
    ref, load = TASKS[task]
    simulated = ctl.plant_params if plant is None else ctl.plant_of(plant)
    env = ERATrackVectorEnv(episodes, params=simulated, reference=ref, load=load, autoreset_mode="Disabled")
    obs, info0 = env.reset(seed=seed)     # its info: the stored energy at the start
    stored_start = info0["elastic"] + info0["kinetic"] + info0["gravitational"]
    alive = np.ones(episodes, dtype=bool)
    acc = {k: np.zeros(episodes) for k in ("se", "steps", "cost", "motor_electrical", "clutch_electrical", "load_work",
                                           *DISSIPATION_KEYS)}
    res_max = np.zeros(episodes)
    stored = stored_start.copy()
    times: List[float] = []
    while alive.any():
        if len(times) < timing_calls:
            one = obs[int(np.flatnonzero(alive)[0])]
            with rt.blas_threads():          # as policy_node decides (its blas_threads default)
                t0 = time.perf_counter()
                timer.act(one)
                times.append(time.perf_counter() - t0)
        a, m = ctl.act_batch(obs)
        obs, reward, term, trunc, info = env.step((a, m))
        e = lambda k: np.where(alive, info[k], 0.0)   # noqa: E731 - only the steps of running episodes
        acc["cost"] -= np.where(alive, reward, 0.0)
        acc["se"] += e("tracking_error") ** 2
        acc["steps"] += alive
        for k in ("motor_electrical", "clutch_electrical", "load_work", *DISSIPATION_KEYS):
            acc[k] += e(k)
        res_max = np.maximum(res_max, np.abs(e("residual")))
        now = info["elastic"] + info["kinetic"] + info["gravitational"]
        stored = np.where(alive, now, stored)
        alive &= ~(term | trunc)
    stored_change = stored - stored_start
    ms = np.asarray(times) * 1e3
    return EnergyRow(
        task=task, controller=controller if isinstance(controller, str) else ctl.name, n=params.n, episodes=episodes,
        completed=int(np.sum(acc["steps"] >= env.max_episode_steps)), steps=float(acc["steps"].mean()),
        rms_error_deg=float(np.degrees(np.sqrt(acc["se"].sum() / acc["steps"].sum()))),
        electrical_j=float((acc["motor_electrical"] + acc["clutch_electrical"]).mean()),
        motor_j=float(acc["motor_electrical"].mean()), clutch_j=float(acc["clutch_electrical"].mean()),
        load_work_j=float(acc["load_work"].mean()), stored_change_j=float(stored_change.mean()),
        residual_j=float(res_max.max()), decision_ms_p50=float(np.percentile(ms, 50)) if ms.size else math.nan,
        decision_ms_p99=float(np.percentile(ms, 99)) if ms.size else math.nan,
        dissipated_j={k: float(acc[k].mean()) for k in DISSIPATION_KEYS}, cost=float(acc["cost"].mean()),
        plant=None if plant is None else plant.source, model=None if plant is None else params.source)


def mismatch_check(model, plant) -> None:
    """Refuse (ValueError) a simulated ``plant`` that a controller built for
    ``model`` cannot run on: another number of springs, another arm (any
    field of the actuator's fingerprint: geometry, springs, rates, limits,
    episode rules), or another ``tracking`` section (its look-ahead shapes
    the observation, its weight the cost being compared). Only the losses
    and the motors may differ."""
    from era_sim.params import actuator_fields, fingerprint_differences

    if plant.n != model.n:
        raise ValueError(f"the simulated plant has n = {plant.n}, the controller's model n = {model.n}")
    arm = fingerprint_differences(actuator_fields(model), plant)
    if arm:
        raise ValueError(f"the simulated plant ({plant.source}) is another arm than the controller model's "
                         f"({model.source}): it differs in {', '.join(arm)}; only losses and motors may differ")
    if plant.plant.tracking != model.plant.tracking:
        raise ValueError(f"the simulated plant's tracking section ({plant.source}) differs from the controller "
                         f"model's ({model.source}): the observation or the cost would not be the same")


#: the pseudo-controller of the exact motor-only baseline (see :func:`ideal_motor_only`)
IDEAL = "motor-ideal"


def ideal_motor_only(task: str, n: int = 5, episodes: int = 8, seed: int = 1000, params_file=None,
                     params=None) -> EnergyRow:
    """The motor-only baseline at zero tracking error, computed, not simulated.

    With the springs locked the joint torque along a trajectory is fixed:
    ``tau = J theta'' + m g L cos(theta) + c_v theta' + tau_c tanh(theta'/w) - tau_load``
    on the same references and loads (episode i: seed ``seed + i``), the
    derivatives by central differences over the control steps. The motor
    (YAML ``motor_only``) then draws ``max(tau omega + R i^2, 0)`` (all of it
    with regeneration), ``i = tau / (G k_t)``: no controller can track
    perfectly for less. ``completed`` counts the episodes whose torque stays
    within the motor's limit.
    """
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; known: {sorted(TASKS)}")
    params = params if params is not None else load_params(n, params_file)
    M, L = params.plant.motor_only, params.plant.losses
    if M is None:
        raise ValueError(f"{params.source}: no motor_only section (the baseline's motor)")
    ref, load = TASKS[task]
    env = ERATrackVectorEnv(episodes, params=params, reference=ref, load=load, autoreset_mode="Disabled")
    env.reset(seed=seed)
    steps = env.max_episode_steps
    h = 1.0 / params.control_rate_hz
    theta = env.reference_trajectories()[:, :steps + 1]
    omega = np.gradient(theta, h, axis=1)
    alpha = np.gradient(omega, h, axis=1)
    t = np.broadcast_to(np.arange(steps + 1) * h, theta.shape)
    load_torque = env.load_torque_at(t)
    tau = (params.inertia * alpha + params.gravity * params.mass * params.length * np.cos(theta)
           + L.joint_viscous * omega + L.joint_coulomb * np.tanh(omega / L.coulomb_velocity) - load_torque)
    amps = tau / (M.gear_ratio * M.torque_constant)
    copper = M.winding_resistance * amps * amps
    p_el = tau * omega + copper
    drawn = p_el if M.regenerative else np.maximum(p_el, 0.0)
    braking = drawn - p_el
    k = slice(0, steps)                       # one power sample per control step, held over it
    e = lambda x: float((x[:, k] * h).sum(axis=1).mean())   # noqa: E731
    visc = L.joint_viscous * omega * omega
    coul = L.joint_coulomb * np.tanh(omega / L.coulomb_velocity) * omega
    return EnergyRow(task=task, controller=IDEAL, n=n, episodes=episodes,
                     completed=int(np.sum(np.abs(tau).max(axis=1) <= M.torque_limit)), steps=float(steps),
                     rms_error_deg=0.0, electrical_j=e(drawn), motor_j=e(drawn), clutch_j=0.0,
                     load_work_j=e(load_torque * omega), stored_change_j=0.0, residual_j=0.0,
                     decision_ms_p50=0.0, decision_ms_p99=0.0, cost=params.plant.tracking.energy_weight * e(drawn),
                     dissipated_j={"hysteresis": 0.0, "viscous": e(visc), "coulomb": e(coul), "copper": e(copper),
                                   "braking": e(braking), "clutch": 0.0})


#: the YAML sections whose numbers --scale may multiply
SCALABLE_SECTIONS = ("losses", "motor", "motor_only")


def scaled_params(n: int = 5, params_file=None, scales: Sequence[str] = (), option: str = "--scale"):
    """The actuator of ``n`` / ``params_file`` with YAML values multiplied:
    each of ``scales`` is ``FIELD=FACTOR``, a field of ``losses`` or ``motor``
    (``joint_viscous=2``) or ``motor_only.FIELD``. The changed document goes
    through the YAML's own validation (era_sim.params), so a result out of
    its range (0 where the plant divides, a subnormal, past a limit) is one
    ParamsError naming the field; anything else malformed, one ValueError
    naming ``option`` (the command-line option the scales came from)."""

    from era_sim.params import load_yaml, params_from_dict

    if not scales:
        return load_params(n, params_file)
    doc = copy.deepcopy(load_yaml(params_file))
    for item in scales:
        key, sep, factor_text = str(item).partition("=")
        try:
            factor = float(factor_text)
        except ValueError:
            factor = math.nan
        if not sep or not math.isfinite(factor) or not 0.0 <= factor <= 1e6:
            raise ValueError(f"{option} {item!r}: expected FIELD=FACTOR with a factor in [0, 1e6]")
        section, dot, name = key.rpartition(".")
        if not dot:
            owners = [sec for sec in ("losses", "motor") if isinstance(doc.get(sec), dict) and name in doc[sec]]
            if len(owners) > 1:
                raise ValueError(f"{option} {item!r}: {name} is in both losses and motor; write losses.{name} "
                                 f"or motor.{name}")
            section = owners[0] if owners else ""
        table = doc.get(section) if section in SCALABLE_SECTIONS else None
        value = table.get(name) if isinstance(table, dict) else None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            known = sorted(k for sec in ("losses", "motor") if isinstance(doc.get(sec), dict)
                           for k, v in doc[sec].items() if not isinstance(v, bool))
            raise ValueError(f"{option} {item!r}: no number {key!r} in the actuator file; known: {known} "
                             f"(also as losses.<field>, motor.<field>) and motor_only.<field>")
        table[name] = value * factor
    return params_from_dict(doc, n, source=f"{params_file or 'packaged'} scaled {' '.join(map(str, scales))}")


def _table(rows: Sequence[EnergyRow]) -> str:
    head = (f"{'task':<6} {'controller':<14} {'n':>2} {'done':>5} {'rms_deg':>8} {'elec_J':>8} {'motor_J':>8} "
            f"{'clutch_J':>8} {'load_J':>8} {'dStored':>8} {'resid_J':>8} {'ms_p50':>7} {'ms_p99':>7} {'cost':>8}"
            "  dissipated J")
    out = [head]
    for r in rows:
        d = " ".join(f"{k}={v:.3g}" for k, v in r.dissipated_j.items())
        out.append(f"{r.task:<6} {r.controller:<14} {r.n:>2} {r.completed:>2}/{r.episodes:<2} "
                   f"{r.rms_error_deg:>8.2f} {r.electrical_j:>8.3f} {r.motor_j:>8.3f} {r.clutch_j:>8.3f} "
                   f"{r.load_work_j:>8.2f} {r.stored_change_j:>8.2f} {r.residual_j:>8.1e} "
                   f"{r.decision_ms_p50:>7.2f} {r.decision_ms_p99:>7.2f} {r.cost:>8.3f}  {d}")
    return "\n".join(out)


def params_of_args(args: argparse.Namespace, prog: str):
    """``(model, plant)``: the actuator of ``--n``, ``--params-file`` and
    ``--scale`` (the controllers' model), and the simulated plant when
    ``--plant-scale`` makes it another (else None); ``(None, None)`` (the
    reason on stderr) if they are refused."""
    try:
        model = scaled_params(args.n, args.params_file, args.scale)
    except ValueError as exc:                   # ParamsError too
        print(f"{prog}: {exc}", file=sys.stderr)
        return None, None
    if not args.plant_scale:
        return model, None
    try:
        limits = [s for s in args.plant_scale if str(s).partition("=")[0].rpartition(".")[2] == "torque_limit"]
        if limits:
            raise ValueError(f"--plant-scale {limits[0]!r}: a motor command is a fraction of the torque limit, so "
                             "a limit scaled in the plant only is a command gain, not a stronger motor; scale "
                             "it with --scale")
        # --scale was checked just above: a refusal here is one of --plant-scale's
        plant = scaled_params(args.n, args.params_file, [*args.scale, *args.plant_scale], "--plant-scale")
    except ValueError as exc:
        text = str(exc)
        print(f"{prog}: {text if text.startswith('--plant-scale') else '--plant-scale: ' + text}", file=sys.stderr)
        return None, None
    return model, plant


def preload_controllers(specs: Sequence[str], params, args: argparse.Namespace, prog: str) -> bool:
    """Build each controller of ``specs`` once on ``params``, so that a missing
    or mismatched one is refused before any run; False (the reason on
    stderr, with the way to run a learned artifact on a changed plant when
    ``--scale`` made it refuse) if one is."""
    for spec in dict.fromkeys(specs):
        if spec == IDEAL:
            continue
        try:
            load_tracking_controller(spec, params=params)
        except ValueError as exc:           # CheckpointError too
            hint = (" (--scale changes the controllers' model too, and a learned artifact runs only on the plant "
                    "it was trained for; --plant-scale changes the simulated plant alone)") if args.scale else ""
            print(f"{prog}: error: {spec}: {exc}{hint}", file=sys.stderr)
            return False
    return True


def energy_row(pair, n: int = 5, episodes: int = 8, seed: int = 1000, params=None, plant=None) -> EnergyRow:
    """One task of ``era energy``: the row of a ``(task, controller)`` pair
    (``plant``: see :func:`run_energy`; the ideal baseline is computed on it)."""
    task, controller = pair
    if controller == IDEAL:
        if plant is None:
            return ideal_motor_only(task, n, episodes, seed, params=params)
        model = params if params is not None else load_params(n)
        mismatch_check(model, plant)
        return replace(ideal_motor_only(task, n, episodes, seed, params=plant), plant=plant.source,
                       model=model.source)
    return run_energy(controller, task, n, episodes, seed, params=params, plant=plant)


def _run(args: argparse.Namespace) -> int:
    from .distributed import pool_of        # the CLI's (the frontier and figures use this module too)
    params, plant = params_of_args(args, "era energy")
    if params is None or not preload_controllers(args.controller, params, args, "era energy"):
        return 2
    pairs = [(t, c) for t in args.tasks for c in args.controller]
    task = functools.partial(energy_row, n=args.n, episodes=args.episodes, seed=args.seed, params=params,
                             plant=plant)
    with pool_of(args) as pool, pool.progress(0, "energy", "row") as bar:
        rows = pool.map(task, pairs, bar=bar)
    if args.json:
        print(json.dumps([r.as_dict() for r in rows], indent=2))
    else:
        print((f"simulated plant: {plant.source}; the controllers' model: {params.source}\n" if plant else "")
              + _table(rows))
    return 0


def add_scale_argument(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--scale", nargs="+", default=[], metavar="FIELD=FACTOR",
                    help="multiply plant fields, e.g. spring_loss_factor=2 motor_only.winding_resistance=0.5, "
                         "in the simulated plant and in the controllers' model (the sensitivity of a figure to an "
                         "assumed value)")
    ap.add_argument("--plant-scale", nargs="+", default=[], metavar="FIELD=FACTOR",
                    help="the same, in the simulated plant only: the controllers keep the model of "
                         "--params-file/--scale (a wrong assumption; a learned artifact runs under it, and is "
                         "refused under --scale); not torque_limit (a motor command is a fraction of it)")


def add_parser(subparsers) -> argparse.ArgumentParser:
    from .argtypes import checked_int
    from .distributed import add_arguments
    ap = subparsers.add_parser("energy", help="tracking error and energy of tracking controllers, per task")
    ap.add_argument("--n", type=checked_int(1, 16), default=5)
    ap.add_argument("--controller", nargs="+", default=["greedy", "greedy-clutch"],
                    type=tracking_spec,
                    help=f"one of {sorted(TRACKING_CONTROLLERS)}, {BEAM_SIZED} (the planner with width W and L "
                         "motor levels), learned (the shipped learned controller), an "
                         "era-hybrid artifact path, rollout:learned or rollout:PATH (that controller improved by "
                         "rollouts on the plant model), rollout+greedy:learned or rollout+greedy:PATH (the same "
                         "with the one-step greedy clutch action among the rollouts), rollout+brake:learned or "
                         "rollout+brake:PATH (that with a braking check: at n = 12 it keeps the gait), or "
                         "motor-only:WN "
                         "(bandwidth, rad/s)")
    ap.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    ap.add_argument("--episodes", type=checked_int(1, 100_000), default=8)
    ap.add_argument("--seed", type=checked_int(0, 2**31 - 1), default=1000,
                    help="episode i uses generator seed SEED + i (held out from any training seeds)")
    ap.add_argument("--params-file", default=None)
    add_scale_argument(ap)
    ap.add_argument("--json", action="store_true")
    add_arguments(ap, unit="(task, controller) row")
    ap.set_defaults(func=_run)
    return ap
