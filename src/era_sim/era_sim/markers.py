"""What RViz / Foxglove draw of the arm: marker geometry as plain data (no ROS).

:func:`arm_markers` gives one arm state as a list of :class:`MarkerSpec`;
sim_node turns them into a ``visualization_msgs/MarkerArray`` on ``markers``.
The frame is :data:`FRAME` (set it as RViz's fixed frame); the arm swings in
the x-z plane about the y axis, ``z`` up, ``angle`` from the horizontal
(report eq. 1: gravity pulls with ``-m g l cos(theta)``), so ``theta > 0``
lifts the tip.  The colours are the headless renderer's
(:mod:`era_sim.render`), so a picture and a marker agree.

Markers (``ns``/``id``): ``arm``/0 the link (a line from the pivot to the
tip), ``arm``/1 the tip, ``goal``/0 a sphere at the goal angle, ``limits``/0
the two angle limits (a line list), ``springs``/i one bar per spring beside
the arm, its height the displacement (from ``x = 0``, scaled to the range),
green engaged or blue-grey locked, and ``label``/0 a text: episode, step,
angle and goal in degrees.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import List, Optional, Sequence, Tuple

from .layout import bit_list
from .params import ActuatorParams
from .render import ARM_RGB, ENGAGED_RGB, GOAL_RGB, LIMIT_RGB, LOCKED_RGB

__all__ = ["FRAME", "MarkerSpec", "arm_markers", "ARROW", "CUBE", "SPHERE", "LINE_STRIP",
           "LINE_LIST", "TEXT_VIEW_FACING"]

FRAME = "era_base"
# visualization_msgs/Marker type constants (the message's own values)
ARROW, CUBE, SPHERE, LINE_STRIP, LINE_LIST, TEXT_VIEW_FACING = 0, 1, 2, 4, 5, 9

Vec = Tuple[float, float, float]


@dataclass
class MarkerSpec:
    """One marker: what a ``visualization_msgs/Marker`` needs besides the header."""

    ns: str
    id: int
    type: int
    position: Vec = (0.0, 0.0, 0.0)
    scale: Vec = (1.0, 1.0, 1.0)
    rgba: Tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    points: List[Vec] = field(default_factory=list)
    text: str = ""


def _rgba(rgb: Sequence[int], alpha: float = 1.0) -> Tuple[float, float, float, float]:
    return (rgb[0] / 255.0, rgb[1] / 255.0, rgb[2] / 255.0, alpha)


def _on_circle(radius: float, angle: float) -> Vec:
    return (radius * math.cos(angle), 0.0, radius * math.sin(angle))


def arm_markers(params: ActuatorParams, clutches: int, spring_displacement: Sequence[float],
                angle: float, goal: float, episode: int = 0, step: int = 0,
                reference: Optional[float] = None) -> List[MarkerSpec]:
    """The arm state as markers (see the module docstring). A non-finite angle
    or displacement (an arm that left its range) is drawn at its limit.
    ``reference`` (a tracking task's reference angle) replaces the goal."""
    p = params
    L = float(p.length)
    target = goal if reference is None else reference

    def clip(v: float, lo: float, hi: float) -> float:
        return min(max(v, lo), hi) if math.isfinite(v) else lo

    theta = clip(float(angle), p.angle_min - 0.5, p.angle_max + 0.5)
    tip = _on_circle(L, theta)
    width = 0.08 * L
    out = [
        MarkerSpec("arm", 0, LINE_STRIP, scale=(width, 0.0, 0.0), rgba=_rgba(ARM_RGB),
                   points=[(0.0, 0.0, 0.0), tip]),
        MarkerSpec("arm", 1, SPHERE, position=tip, scale=(1.5 * width,) * 3, rgba=_rgba((90, 90, 90))),
        MarkerSpec("goal", 0, SPHERE, position=_on_circle(L, clip(float(target), p.angle_min, p.angle_max)),
                   scale=(2.0 * width,) * 3, rgba=_rgba(GOAL_RGB)),
        MarkerSpec("limits", 0, LINE_LIST, scale=(0.2 * width, 0.0, 0.0), rgba=_rgba(LIMIT_RGB),
                   points=[(0.0, 0.0, 0.0), _on_circle(1.15 * L, p.angle_min),
                           (0.0, 0.0, 0.0), _on_circle(1.15 * L, p.angle_max)]),
    ]
    bits = bit_list(int(clutches), p.n)
    span = max(abs(p.x_min), abs(p.x_max)) or 1.0
    bar_w = 0.5 * L / max(p.n, 1)
    for i in range(p.n):
        x = clip(float(spring_displacement[i]), p.x_min, p.x_max)
        h = max(abs(x) / span * 0.5 * L, 1e-3)   # at least a sliver, so a bar at rest shows
        out.append(MarkerSpec("springs", i, CUBE,
                              position=(1.4 * L + 1.2 * i * bar_w, 0.0, math.copysign(h / 2.0, x)),
                              scale=(bar_w, bar_w, h),
                              rgba=_rgba(ENGAGED_RGB if bits[i] else LOCKED_RGB)))
    label = (f"episode {episode} step {step}  angle {math.degrees(angle):.1f} deg  "
             f"{'reference' if reference is not None else 'goal'} {math.degrees(target):.1f} deg")
    out.append(MarkerSpec("label", 0, TEXT_VIEW_FACING, position=(0.0, 0.0, 1.4 * L),
                          scale=(0.0, 0.0, 0.12 * L), rgba=(0.1, 0.1, 0.1, 1.0), text=label))
    return out
