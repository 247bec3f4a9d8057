"""Report Fig. 3: range of spring torque against action number.

For each action ``a`` the mid marker is the spring torque at ``x = 0``
(``sum_i u_i r_i b_i``) and the error bar spans the torque with every engaged
spring at ``x_min`` and at ``x_max`` (``sum_i u_i r_i (k_i x + b_i)``).
Written with matplotlib's Agg canvas (no display, no global backend change).
"""
from __future__ import annotations

import os
from typing import Optional, Tuple

import numpy as np

from .layout import action_bits
from .params import ActuatorParams, load_params

__all__ = ["torque_range", "write_fig3"]


def torque_range(params: ActuatorParams) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(actions, mid, at_x_min, at_x_max)`` spring torques (N m) for all 2^n actions."""
    p = params
    u = action_bits(p.n)
    r, k, b = np.asarray(p.r), np.asarray(p.k), np.asarray(p.b)
    mid = u @ (r * b)
    lo = u @ (r * (k * p.x_min + b))
    hi = u @ (r * (k * p.x_max + b))
    return np.arange(1 << p.n), mid, lo, hi


def write_fig3(out: str, n: int = 5, params_file=None, params: Optional[ActuatorParams] = None,
               dpi: int = 120) -> str:
    """Write the Fig. 3 PNG to ``out`` and return the path."""
    from matplotlib.figure import Figure
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    p = params if params is not None else load_params(n, params_file)
    a, mid, lo, hi = torque_range(p)
    fig = Figure(figsize=(max(6.0, min(16.0, 0.25 * len(a))), 4.0))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    yerr = np.vstack([mid - np.minimum(lo, hi), np.maximum(lo, hi) - mid])
    ms = 3 if len(a) <= 64 else 1
    ax.errorbar(a, mid, yerr=yerr, fmt="o", ms=ms, capsize=2 if len(a) <= 64 else 0,
                elinewidth=0.8)
    ax.set_xlabel("control input (action number)")
    ax.set_ylabel("spring torque (N m)")
    ax.set_title(f"ERA torque range, n = {p.n} (x from {p.x_min} to {p.x_max} m)")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    d = os.path.dirname(os.path.abspath(out))
    os.makedirs(d, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    return out
