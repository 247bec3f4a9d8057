"""Headless rendering of the ERA arm (numpy + PIL, no display), like report Fig. 2.

Left: the arm (beige) about its pivot, the goal marker (red ball) at the goal
angle and the angle limits (grey).  Right: one bar per spring: its track is
the displacement range [x_min, x_max], the fill the current displacement from
x = 0; green = engaged (clutched to the output), blue-grey = locked.
"""
from __future__ import annotations

import math

import numpy as np
from PIL import Image, ImageDraw

from .layout import bit_list
from .params import ActuatorParams

__all__ = ["render_rgb", "WIDTH", "HEIGHT", "ARM_RGB", "GOAL_RGB", "ENGAGED_RGB", "LOCKED_RGB", "LIMIT_RGB"]

WIDTH, HEIGHT = 600, 400
_BG = (255, 255, 255)
ARM_RGB = (204, 153, 102)
GOAL_RGB = (220, 30, 30)
ENGAGED_RGB = (40, 170, 70)
LOCKED_RGB = (110, 130, 160)
_TRACK = (225, 225, 225)
LIMIT_RGB = (170, 170, 170)


def render_rgb(params: ActuatorParams, clutches: int, spring_displacement, angle: float,
               goal: float) -> np.ndarray:
    """(HEIGHT, WIDTH, 3) uint8 image of one arm state."""
    p = params
    img = Image.new("RGB", (WIDTH, HEIGHT), _BG)
    d = ImageDraw.Draw(img)
    cx, cy = 200, 200
    scale = 160.0 / p.length              # px per m; the arm is 160 px
    L = p.length * scale

    def tip(a: float, rad: float = L):
        return cx + rad * math.cos(a), cy - rad * math.sin(a)

    for lim in (p.angle_min, p.angle_max):
        d.line([(cx, cy), tip(lim, L + 25)], fill=LIMIT_RGB, width=2)
    gx, gy = tip(goal)
    d.ellipse([gx - 9, gy - 9, gx + 9, gy + 9], fill=GOAL_RGB)
    if math.isfinite(angle):
        ex, ey = tip(angle)
        d.line([(cx, cy), (ex, ey)], fill=ARM_RGB, width=12)
        d.ellipse([ex - 7, ey - 7, ex + 7, ey + 7], fill=(90, 90, 90))
    d.ellipse([cx - 6, cy - 6, cx + 6, cy + 6], fill=(60, 60, 60))

    # spring bars
    n = p.n
    x = np.asarray(spring_displacement, dtype=np.float64)
    left, right, top, bottom = 400, 590, 40, 360
    w = (right - left) / n
    span = p.x_max - p.x_min

    def ypix(v: float) -> float:
        v = min(max(v, p.x_min), p.x_max)
        return bottom - (v - p.x_min) / span * (bottom - top)

    y0 = ypix(0.0)
    bits = bit_list(int(clutches), n)
    for i in range(n):
        x0 = left + i * w + 0.15 * w
        x1 = left + (i + 1) * w - 0.15 * w
        d.rectangle([x0, top, x1, bottom], fill=_TRACK)
        color = ENGAGED_RGB if bits[i] else LOCKED_RGB
        yv = ypix(float(x[i])) if math.isfinite(float(x[i])) else y0
        d.rectangle([x0, min(y0, yv), x1, max(y0, yv) + 1], fill=color)
    d.line([(left, y0), (right, y0)], fill=(0, 0, 0), width=1)
    return np.asarray(img, dtype=np.uint8)
