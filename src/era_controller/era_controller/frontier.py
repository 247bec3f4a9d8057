"""``era frontier``: tracking error against electrical power, the ERA against a motor alone.

    era frontier --tasks sine --n 5 --episodes 8 --seed 1000 --out docs/frontier_sine.png [--json]
        [--also rollout:learned ...]

The ERA's controller (``--controller``: ``beam``, the default, the
receding-horizon search over clutches x motor levels, the one-step
``greedy``, or the learned ``rollout:learned`` / ``rollout+greedy:learned`` /
``rollout+brake:learned`` / ``learned``, which run only
at the weight their networks were trained for; all minimise ``error^2 +
energy_weight * electrical J``) is run at each ``--weights`` value of the
YAML's ``tracking.energy_weight`` (``--also``: more ERA controllers beside
it, on the same episodes, in the table, the JSON's ``also`` and the plot);
the motor-only baseline (springs locked, the YAML's ``motor_only`` motor,
computed torque) at each ``--bandwidths`` value (rad/s). Every point is a row of
:func:`era_controller.energy.run_energy` on the same episodes (generator
seeds ``seed + i``); ``motor-ideal`` (zero error, inverse dynamics) is the
floor no motor-only controller beats.

Power, not energy per episode: an episode that leaves the range ends early,
so each point's energy is divided by the time it ran (``power_w``), and
``charged_power_w`` adds the stored energy it drew (a controller that
empties the springs is not given that energy). A point
is ``valid`` when every episode ran its full length. **Matched error**: for
each valid ERA point, the motor-only power at the same RMS error,
interpolated (linearly in log power) between the motor-only points around
it (``motor_points_valid`` False if one of them lost an episode); an ERA
error below every motor-only point is compared with the zero-error
``motor-ideal`` instead (``against``: ``interpolated`` or
``ideal``), outside on the other side with nothing (``none``).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from typing import List, Sequence, Tuple

from era_sim.params import load_params, with_plant

from .energy import (TASKS, EnergyRow, add_scale_argument, ideal_motor_only, params_of_args, preload_controllers,
                     run_energy)
from .tracking import LEARNED, ROLLOUT, ROLLOUT_BRAKE, ROLLOUT_GREEDY

__all__ = ["frontier", "matched_ratios", "add_parser", "WEIGHTS", "BANDWIDTHS"]

WEIGHTS = (0.0, 0.001, 0.01, 0.1, 1.0, 10.0)
#: the learned controllers, which run at the one weight their networks were trained for
LEARNED_SPECS = (LEARNED, ROLLOUT + LEARNED, ROLLOUT_GREEDY + LEARNED, ROLLOUT_BRAKE + LEARNED)
BANDWIDTHS = (3.0, 5.0, 8.0, 12.0, 15.0, 20.0, 30.0)


def _point(row: EnergyRow, setting: float, rate: float) -> dict:
    seconds = row.steps / rate
    drawn = max(0.0, -row.stored_change_j)
    return {"setting": setting, "rms_error_deg": row.rms_error_deg, "electrical_j": row.electrical_j,
            "seconds": seconds, "power_w": row.electrical_j / seconds if seconds else math.nan,
            "charged_power_w": (row.electrical_j + drawn) / seconds if seconds else math.nan,
            "completed": row.completed, "episodes": row.episodes, "valid": row.completed == row.episodes}


def matched_ratios(era: Sequence[dict], motor: Sequence[dict], ideal_power: float, key: str = "charged_power_w",
                   ideal_valid: bool = True):
    """Per valid ERA point: ``ratio`` = its ``key`` power over the motor-only
    power at the same RMS error (see the module docstring); ``ideal_valid``
    False: the zero-error torque exceeds the motor's limit somewhere, so the
    ideal is not reachable and a comparison with it is flagged
    (``motor_points_valid`` False)."""
    pts = sorted((m["rms_error_deg"], m["power_w"], m["valid"]) for m in motor
                 if math.isfinite(m["power_w"]) and m["power_w"] > 0)
    out = []
    for e in era:
        if not e["valid"]:
            continue
        err = e["rms_error_deg"]
        below = [p for p in pts if p[0] <= err]
        above = [p for p in pts if p[0] >= err]
        used: list = []
        if below and above:
            (e0, p0, _), (e1, p1, _) = used = [below[-1], above[0]]
            f = 0.0 if e1 == e0 else (err - e0) / (e1 - e0)
            motor_power, against = math.exp(math.log(p0) + f * (math.log(p1) - math.log(p0))), "interpolated"
        elif above:                       # more accurate than every motor-only setting
            motor_power, against = ideal_power, "ideal"
            used = [(0.0, ideal_power, ideal_valid)]
        else:
            motor_power, against = math.nan, "none"
        out.append({"setting": e["setting"], "rms_error_deg": err, "era_power_w": e[key],
                    "motor_power_w": motor_power, "against": against,
                    # False: a motor-only point it was interpolated from lost an episode out of range
                    "motor_points_valid": all(u[2] for u in used),
                    "ratio": e[key] / motor_power if motor_power == motor_power and motor_power > 0 else math.nan})
    return out


def frontier(task: str, n: int = 5, weights: Sequence[float] = WEIGHTS, bandwidths: Sequence[float] = BANDWIDTHS,
             episodes: int = 8, seed: int = 1000, params_file=None, params=None, controller: str = "beam",
             also: Sequence[Tuple[str, Sequence[float]]] = (), plant=None) -> dict:
    """The ERA's and the motor-only baseline's points on ``task``, and the
    matched-error ratios; ``also``: more ERA controllers, each with its weights,
    under ``"also"`` (each ``{"controller", "era", "matched"}``); ``plant``:
    the simulated actuator when it is not the controllers' model
    (:func:`era_controller.energy.run_energy`; the ideal baseline is computed
    on it)."""
    base = params if params is not None else load_params(n, params_file)
    rate = base.control_rate_hz

    def weighted(p, w: float):
        return None if p is None else with_plant(p, tracking=replace(p.plant.tracking, energy_weight=float(w)))

    def points(ctl: str, ws: Sequence[float]) -> List[dict]:
        return [_point(run_energy(ctl, task, n, episodes, seed, params=weighted(base, w), plant=weighted(plant, w),
                                  timing_calls=0), float(w), rate) for w in ws]

    motor = [_point(run_energy(f"motor-only:{b:g}", task, n, episodes, seed, params=base, plant=plant,
                               timing_calls=0), float(b), rate) for b in bandwidths]
    ideal = ideal_motor_only(task, n, episodes, seed, params=base if plant is None else plant)
    ideal_power = ideal.electrical_j / ideal.steps * rate

    def series(ctl: str, ws: Sequence[float]) -> dict:
        era = points(ctl, ws)
        return {"controller": ctl, "era": era,
                "matched": matched_ratios(era, motor, ideal_power, ideal_valid=ideal.completed == ideal.episodes)}

    main = series(controller, weights)
    return {"task": task, "n": n, "episodes": episodes, "seed": seed, "controller": controller,
            "plant": None if plant is None else plant.source, "model": None if plant is None else base.source,
            "era": main["era"],
            "motor_only": motor,
            "ideal_power_w": ideal_power, "ideal_within_limit": ideal.completed, "matched": main["matched"],
            "also": [series(c, ws) for c, ws in also]}


def _series(r: dict) -> List[dict]:
    """The ERA series of one task's result: the main controller's, then ``also``'s."""
    return [{"controller": r["controller"], "era": r["era"], "matched": r["matched"]}, *r.get("also", [])]


def plot(results: Sequence[dict], out: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = min(2, len(results))
    rows = -(-len(results) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.6 * cols, 4.2 * rows), squeeze=False)
    for ax in axes.flat[len(results):]:
        ax.set_visible(False)
    for ax, r in zip(axes.flat, results):
        styles = ("o-", "^-", "v-", "D-", "x-")
        lines = [(r["motor_only"], "motor only (bandwidth, rad/s)", "s-", "power_w")]
        lines += [(e["era"], f"ERA + small motor, {e['controller']} (energy weight)", styles[i % len(styles)],
                   "charged_power_w") for i, e in enumerate(_series(r))]
        for pts, label, style, column in lines:
            xs = [p["rms_error_deg"] for p in pts]
            ys = [p[column] for p in pts]
            line, = ax.plot(xs, ys, style, label=label)
            for p, x, y in zip(pts, xs, ys):
                ax.annotate(f"{p['setting']:g}" + ("" if p["valid"] else "*"), (x, y), fontsize=7,
                            textcoords="offset points", xytext=(3, 3), color=line.get_color())
        ax.axhline(r["ideal_power_w"], color="grey", ls=":", label="motor only, zero error (ideal)")
        ax.set_yscale("log")
        ax.set_xlabel("RMS tracking error (deg)")
        ax.set_ylabel("electrical power (W; ERA: + spring energy drawn)")
        ax.set_title(f"{r['task']}, n = {r['n']}, {r['episodes']} episodes"
                     + (f"\nplant: {r['plant']}" if r.get("plant") else ""), fontsize=9 if r.get("plant") else None)
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].legend(fontsize=7, loc="center right")
    fig.text(0.01, 0.01, "* some episodes left the range (power over the time they ran)", fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def _table(r: dict) -> str:
    lines = [f"== {r['task']} (n = {r['n']}, {r['episodes']} episodes, seed {r['seed']}); motor-only ideal "
             f"(zero error): {r['ideal_power_w']:.2f} W, {r['ideal_within_limit']}/{r['episodes']} within its limit"
             + (f"; simulated plant: {r['plant']}, the controllers' model: {r['model']}" if r.get("plant") else ""),
             f"{'controller':<12} {'setting':>8} {'done':>5} {'rms_deg':>8} {'power_W':>9} {'charged_W':>9}"]
    rows = [*((f"ERA {e['controller']}", e["era"]) for e in _series(r)), ("motor-only", r["motor_only"])]
    width = max(12, *(len(name) for name, _ in rows))
    lines[1] = f"{'controller':<{width}}" + lines[1][12:]
    for name, pts in rows:
        for p in pts:
            lines.append(f"{name:<{width}} {p['setting']:>8g} {p['completed']:>2}/{p['episodes']:<2} "
                         f"{p['rms_error_deg']:>8.2f} {p['power_w']:>9.4f} {p['charged_power_w']:>9.4f}")
    for e, m in ((e, m) for e in _series(r) for m in e["matched"]):
        who = "" if e["controller"] == r["controller"] else f"{e['controller']} "
        head = f"matched: ERA {who}weight {m['setting']:g} at {m['rms_error_deg']:.2f} deg: "
        if not (m["ratio"] == m["ratio"] and m["ratio"] > 0):
            lines.append(head + "no motor-only point at or above that error")
            continue
        caveat = "" if m["motor_points_valid"] else (
            ", beyond its torque limit" if m["against"] == "ideal" else ", from points that lost an episode")
        ratio = f"1/{1 / m['ratio']:,.0f}" if m["ratio"] < 0.5 else f"x{m['ratio']:.2f}"
        lines.append(head + f"{m['era_power_w']:.4f} W against motor-only {m['motor_power_w']:.2f} W "
                            f"({m['against']}{caveat}): ratio {ratio}")
    return "\n".join(lines)


def _run(args: argparse.Namespace) -> int:
    params, plant = params_of_args(args, "era frontier")
    if params is None:
        return 2
    if params.plant.tracking is None:
        print(f"era frontier: error: {params.source}: no tracking section, so no tracking task", file=sys.stderr)
        return 2
    own = params.plant.tracking.energy_weight
    other = list(WEIGHTS) if args.weights is None else args.weights       # the weights of a controller that searches
    if args.controller in LEARNED_SPECS and args.weights is not None and any(w != own for w in args.weights):
        print(f"era frontier: error: {args.controller} runs only at the tracking.energy_weight its networks were "
              f"trained for ({own:g}, the actuator file's); got --weights {' '.join(f'{w:g}' for w in args.weights)}",
              file=sys.stderr)
        return 2
    weights = [own] if args.controller in LEARNED_SPECS else other
    also = [(c, [own] if c in LEARNED_SPECS else other)
            for c in dict.fromkeys(args.also) if c != args.controller]
    if not preload_controllers([args.controller, *(c for c, _ in also)], params, args, "era frontier"):
        return 2
    results = [frontier(t, args.n, weights, args.bandwidths, args.episodes, args.seed, params=params,
                        controller=args.controller, also=also, plant=plant) for t in args.tasks]
    if args.out:
        plot(results, args.out)
    print(json.dumps(results, indent=2) if args.json else "\n".join(_table(r) for r in results))
    return 0


def add_parser(subparsers) -> argparse.ArgumentParser:
    from .argtypes import checked_float, checked_int, output_file
    ap = subparsers.add_parser("frontier", help="tracking error against electrical power: ERA vs motor only")
    ap.add_argument("--n", type=checked_int(1, 16), default=5)
    ap.add_argument("--tasks", nargs="+", default=["sine"], choices=list(TASKS))
    ap.add_argument("--controller", default="beam", choices=["beam", "greedy", "greedy-clutch", *LEARNED_SPECS],
                    help="the ERA's controller (era_controller.tracking); the learned ones only at the energy "
                         "weight they were trained for (the YAML's)")
    ap.add_argument("--also", nargs="+", default=[], choices=["beam", "greedy", "greedy-clutch", *LEARNED_SPECS],
                    metavar="CONTROLLER",
                    help="more ERA controllers on the same episodes and plot (the learned ones at their own "
                         "weight, the others at --weights or its default; one given twice or as --controller runs "
                         "once)")
    ap.add_argument("--weights", nargs="+", type=checked_float(0.0, 1e6), default=None,
                    help=f"tracking.energy_weight values for the ERA's controllers that search, --controller's "
                         f"and --also's (default {list(WEIGHTS)}); {' and '.join(LEARNED_SPECS)} run at the YAML's "
                         "own")
    ap.add_argument("--bandwidths", nargs="+", type=checked_float(0.1, 200.0), default=list(BANDWIDTHS),
                    help="motor-only computed-torque bandwidths (rad/s)")
    ap.add_argument("--episodes", type=checked_int(1, 100_000), default=8)
    ap.add_argument("--seed", type=checked_int(0, 2**31 - 1), default=1000)
    ap.add_argument("--params-file", default=None)
    add_scale_argument(ap)
    ap.add_argument("--out", type=output_file, default=None, help="write the plot (PNG) here")
    ap.add_argument("--json", action="store_true")
    ap.set_defaults(func=_run)
    return ap
