"""``era fig-energy``: one tracking episode as a figure: where the energy went.

    era fig-energy --task gait --controller greedy --n 5 --seed 1000 --out energy_gait.png

Four panels over time: the reference and the angle (degrees); the clutch
pattern (one row per spring, dark = engaged); the motor torque (N m) and the
load torque; the cumulative energy (J): electrical drawn (motor, clutches),
dissipated by each mechanism, the load's work and the change in stored
energy. Written with matplotlib's Agg canvas (no display).
"""
from __future__ import annotations

import argparse
from typing import Dict

import numpy as np

from era_sim.layout import bit_list
from era_sim.params import load_params
from era_sim.plant import DISSIPATION_KEYS
from era_sim.track_env import ERATrackVectorEnv

from .energy import TASKS
from .tracking import BEAM_SIZED, TRACKING_CONTROLLERS, load_tracking_controller, tracking_spec

__all__ = ["episode_trace", "write_fig_energy", "add_parser"]


def episode_trace(controller: str, task: str, n: int = 5, seed: int = 1000, params_file=None) -> Dict[str, np.ndarray]:
    """The per-step arrays of one episode (until it ends): ``time``, ``reference``,
    ``angle``, ``clutches`` (steps, n), ``motor_torque``, ``load_torque`` and every
    energy of the step's info; ``stored`` (after each step) and ``stored_start``."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; known: {sorted(TASKS)}")
    params = load_params(n, params_file)
    ctl = load_tracking_controller(controller, params=params)
    ref, load = TASKS[task]
    env = ERATrackVectorEnv(1, params=ctl.plant_params, reference=ref, load=load, autoreset_mode="Disabled")
    obs, info = env.reset(seed=seed)
    out: Dict[str, list] = {k: [] for k in ("reference", "angle", "clutches", "motor_torque",
                                            "motor_electrical", "clutch_electrical", "load_work", "stored",
                                            *DISSIPATION_KEYS)}
    stored_start = float((info["elastic"] + info["kinetic"] + info["gravitational"])[0])
    angle0 = float(info["reference"][0] - info["tracking_error"][0])     # the start angle
    while True:
        a, m = ctl.act_batch(obs)
        obs, _, term, trunc, info = env.step((a, m))
        out["reference"].append(info["reference"][0])
        out["angle"].append(info["reference"][0] - info["tracking_error"][0])
        out["clutches"].append(bit_list(int(a[0]), n))
        out["motor_torque"].append(info["motor_torque"][0])
        for k in ("motor_electrical", "clutch_electrical", "load_work", *DISSIPATION_KEYS):
            out[k].append(info[k][0])
        out["stored"].append(info["elastic"][0] + info["kinetic"][0] + info["gravitational"][0])
        if term[0] or trunc[0]:
            break
    res = {k: np.asarray(v, dtype=np.float64) for k, v in out.items()}
    res["time"] = np.arange(1, len(res["angle"]) + 1) / params.control_rate_hz
    travel = np.diff(np.concatenate([[angle0], res["angle"]]))
    with np.errstate(divide="ignore", invalid="ignore"):
        res["load_torque"] = np.where(np.abs(travel) > 1e-9, res["load_work"] / travel, 0.0)
    res["stored_start"] = np.float64(stored_start)
    return res


def write_fig_energy(out: str, trace: Dict[str, np.ndarray], title: str = "", dpi: int = 110) -> str:
    from matplotlib.figure import Figure
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    t = trace["time"]
    fig = Figure(figsize=(9.0, 9.0))
    ax = fig.subplots(4, 1, sharex=True)
    ax[0].plot(t, np.degrees(trace["reference"]), "k--", lw=1.2, label="reference")
    ax[0].plot(t, np.degrees(trace["angle"]), "C0", lw=1.5, label="angle")
    ax[0].set_ylabel("deg")
    ax[0].legend(loc="upper right", fontsize=8)
    c = trace["clutches"]
    ax[1].imshow(c.T, aspect="auto", cmap="Greens", interpolation="nearest", origin="lower",
                 extent=(t[0] - 0.025, t[-1] + 0.025, -0.5, c.shape[1] - 0.5), vmin=0, vmax=1.3)
    ax[1].set_ylabel("spring (engaged)")
    ax[2].plot(t, trace["motor_torque"], "C3", lw=1.2, label="motor")
    ax[2].plot(t, trace["load_torque"], "C7", lw=1.0, label="load (mean over step)")
    ax[2].set_ylabel("N m")
    ax[2].legend(loc="upper right", fontsize=8)
    for k, style in (("motor_electrical", "C3"), ("clutch_electrical", "C2"), ("load_work", "C7")):
        ax[3].plot(t, np.cumsum(trace[k]), style, lw=1.5, label=k.replace("_", " "))
    for i, k in enumerate(DISSIPATION_KEYS):
        ax[3].plot(t, np.cumsum(trace[k]), f"C{4 + i}", lw=1.0, ls=":", label=f"lost: {k}")
    ax[3].plot(t, trace["stored"] - trace["stored_start"], "k", lw=1.0, label="stored change")
    ax[3].set_ylabel("J (cumulative)")
    ax[3].set_xlabel("time (s)")
    ax[3].legend(loc="upper left", fontsize=7, ncol=3)
    if title:
        ax[0].set_title(title)
    fig.tight_layout()
    FigureCanvasAgg(fig)
    fig.savefig(out, dpi=dpi)
    return out


def _run(args: argparse.Namespace) -> int:
    trace = episode_trace(args.controller, args.task, args.n, args.seed, args.params_file)
    out = args.out or f"energy_{args.task}_{args.controller}_n{args.n}.png"
    rms = float(np.degrees(np.sqrt(np.mean((trace["reference"] - trace["angle"]) ** 2))))
    elec = float(np.sum(trace["motor_electrical"] + trace["clutch_electrical"]))
    write_fig_energy(out, trace, f"{args.task}, {args.controller}, n={args.n}, seed {args.seed}: "
                                 f"RMS {rms:.2f} deg, electrical {elec:.2f} J, {len(trace['time'])} steps")
    print(out)
    return 0


def add_parser(subparsers) -> argparse.ArgumentParser:
    from .argtypes import checked_int, output_file
    ap = subparsers.add_parser("fig-energy", help="one tracking episode: angle, clutches, torques, energy")
    ap.add_argument("--task", default="gait", choices=list(TASKS))
    ap.add_argument("--controller", default="greedy", type=tracking_spec,
                    help=f"one of {sorted(TRACKING_CONTROLLERS)}, {BEAM_SIZED} (the planner's width and motor levels), "
                         "or motor-only:WN (bandwidth, rad/s)")
    ap.add_argument("--n", type=checked_int(1, 16), default=5)
    ap.add_argument("--seed", type=checked_int(0, 2**31 - 1), default=1000)
    ap.add_argument("--params-file", default=None)
    ap.add_argument("--out", type=output_file, default=None,
                    help="PNG path (default energy_<task>_<controller>_n<N>.png)")
    ap.set_defaults(func=_run)
    return ap
