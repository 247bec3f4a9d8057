"""Fixed observation scaling shared by every learner (no torch import)."""
from __future__ import annotations

from typing import Tuple

import numpy as np

#: rad/s; velocity scale of the observation scaling (the arm rarely exceeds it
#: on a valid trajectory: the angle range is 2.27 rad, crossed in ~0.5 s)
OMEGA_SCALE = 5.0


def observation_scaling(params) -> Tuple[np.ndarray, np.ndarray]:
    """Fixed affine scaling ``(obs - offset) / scale`` from the actuator limits.

    clutches 0/1 -> -1/1; spring displacement and angle: centre and half-width
    of [x_min, x_max] / [angle_min, angle_max]; velocity / OMEGA_SCALE; goal like
    the angle.
    """
    p = params
    n = p.n
    xc, xs = 0.5 * (p.x_min + p.x_max), 0.5 * (p.x_max - p.x_min)
    ac, as_ = 0.5 * (p.angle_min + p.angle_max), 0.5 * (p.angle_max - p.angle_min)
    offset = np.concatenate([np.full(n, 0.5), np.full(n, xc), [ac, 0.0, ac]])
    scale = np.concatenate([np.full(n, 0.5), np.full(n, xs), [as_, OMEGA_SCALE, as_]])
    return offset.astype(np.float64), scale.astype(np.float64)
