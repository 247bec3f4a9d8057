"""Tracking tasks: reference trajectories and external loads, drawn per episode.

A :class:`TaskBatch` holds, for B arms, the reference angle at every control
step of the episode (and the look-ahead past its end) and the parameters of
the external load torque, evaluated at any substep time. Every draw comes
from the arm's own generator, so B arms drawn together equal B arms drawn
one by one with the same generators. Settings: YAML ``tracking.references``
and ``tracking.loads`` (:class:`era_sim.params.Tracking`).

References (``reference``), in radians, ``t`` from the episode start:

=========  ===================================================================
``steps``  levels ~ U(f angle_min, f angle_max), each held ~U(dwell_s), joined
           by minimum-jerk transitions of ~U(transition_s) (10 s^3 - 15 s^4 + 6 s^5)
``sine``   center ~ U(f angle_min, f angle_max) + A sin(2 pi F t + phase), A ~
           U(amplitude_deg) and F ~ U(frequency_hz), A cut to keep 90% of the range
``gait``   a knee-like cycle of ``period_s``: a small flexion bump in stance,
           a large one in swing, between ``low_deg`` and ``high_deg``; random phase
``stair``  stair descent: the joint yields from high to low over the stance
           (``stance_fraction`` of the cycle, minimum jerk), returns in swing
=========  ===================================================================

Loads (``load``), N m at the joint: ``none``; ``constant`` ~ U(torque);
``gait``: ``+amplitude sin(2 pi phi / stance)`` over the stance, 0 in swing;
``stair``: ``-amplitude sin(pi phi / stance)`` over the stance (pushing the
arm down while it descends: the load does work on the arm, so the actuator's
net work over a cycle is negative), 0 in swing. ``task`` pairs each periodic
reference with its own load (gait, stair) and the others with none; a load
follows the reference's cycle when there is one.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from .params import ActuatorParams

__all__ = ["REFERENCE_KINDS", "LOAD_KINDS", "TaskBatch", "draw_tasks", "check_kinds", "min_jerk", "cycle_phase"]

REFERENCE_KINDS = ("steps", "sine", "gait", "stair")
LOAD_KINDS = ("none", "constant", "gait", "stair")
#: what ``reference="mixed"`` and ``load="task"`` mean
MIXED, PAIRED = "mixed", "task"
# assumption: our gait-like shapes, not fitted to gait data: stance is 60% of the
# cycle (the textbook split of walking), a small stance flexion bump over
# [0, 0.35) of 0.3 of the range and the swing bump over [0.45, 1)
GAIT_STANCE = 0.6          # stance fraction of the gait cycle (load shape)


def min_jerk(s):
    """Minimum-jerk blend 10 s^3 - 15 s^4 + 6 s^5 of s in [0, 1] (clipped)."""
    s = np.clip(s, 0.0, 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


def cycle_phase(x):
    """``x mod 1`` (float64), as ``np.mod(x, 1.0)`` bit for bit but ~10x faster:
    ``x - floor(x)`` is exact where the fractional part is exact, and where
    ``np.mod`` adds 1 to a negative remainder both round the same exact sum
    (tested against ``np.mod``)."""
    x = np.asarray(x, dtype=np.float64)
    return x - np.floor(x)


def _bump(phi, a: float, b: float):
    """0.5 (1 - cos(2 pi (phi - a) / (b - a))) on [a, b), else 0."""
    inside = (phi >= a) & (phi < b)
    return np.where(inside, 0.5 * (1.0 - np.cos(2.0 * math.pi * (phi - a) / (b - a))), 0.0)


def gait_shape(phi):
    """The gait reference in [0, 1] over a cycle phase phi in [0, 1)."""
    return 0.3 * _bump(phi, 0.0, 0.35) + _bump(phi, 0.45, 1.0)


def stair_shape(phi, stance):
    """The stair reference in [0, 1]: 1 -> 0 over the stance, back to 1 in swing."""
    down = 1.0 - min_jerk(phi / stance)
    up = min_jerk((phi - stance) / (1.0 - stance))
    return np.where(phi < stance, down, up)


@dataclass
class TaskBatch:
    """B arms' tasks: ``reference`` (B, steps + 1) rad at the control steps
    (index k is time k / rate; past the end the last value holds),
    ``kind`` / ``load_kind`` (B,) indices into REFERENCE_KINDS / LOAD_KINDS,
    and the load's parameters (B,) each: ``load_constant``, ``load_gait``,
    ``load_stair`` (N m), ``period`` (s), ``phase`` (cycles), ``stance``."""

    reference: np.ndarray
    kind: np.ndarray
    load_kind: np.ndarray
    load_constant: np.ndarray
    load_gait: np.ndarray
    load_stair: np.ndarray
    period: np.ndarray
    phase: np.ndarray
    stance: np.ndarray

    def references_at(self, k) -> np.ndarray:
        """Reference at control step(s) ``k`` ((B,) or (B, K) ints), the last held past the end."""
        k = np.minimum(np.asarray(k), self.reference.shape[1] - 1)
        if k.ndim == 1:
            if len(k) and k.min() >= 0:        # one flat gather (cheaper than indexing by row and column)
                return np.take(self.reference, np.arange(len(k)) * self.reference.shape[1] + k)
            return self.reference[np.arange(len(k)), k]
        return np.take_along_axis(self.reference, k, axis=1)

    def window(self, k, width: int) -> np.ndarray:
        """(B, width): the reference at control steps ``k .. k + width - 1`` of
        each arm (``k`` (B,) non-negative ints), the last value held past the
        end: what ``references_at(k[:, None] + arange(width))`` gives, gathered
        time-major (a (B, width) view of a (width, B) array)."""
        k = np.asarray(k)
        T = self.reference.shape[1]
        if not len(k) or k.min() < 0:
            return self.references_at(k[:, None] + np.arange(width)[None, :])
        flat = np.minimum(np.arange(width)[:, None] + k[None, :], T - 1)
        flat += (np.arange(len(k)) * T)[None, :]
        return np.take(self.reference, flat).T

    def load_at(self, t) -> np.ndarray:
        """External torque (N m) at times ``t`` (s): (B,) or (B, S)."""
        t = np.asarray(t, dtype=np.float64)
        B = len(self.load_constant)
        if t.ndim == 0 or t.shape[0] != B:               # a time (row) shared by every arm
            t = np.broadcast_to(t, (B,) + (t.shape[1:] if t.ndim == 2 else ()))
        if t.ndim == 1:
            return self._load_by_time(t)
        return self._load_by_time(np.ascontiguousarray(t.T)).T

    def load_at_offsets(self, t0, offsets) -> np.ndarray:
        """(B, S): the load at times ``t0[:, None] + offsets[None, :]`` (s; ``t0``
        (B,), ``offsets`` (S,)), as :meth:`load_at` of those times (the same
        bits), computed time-major: the result is a (B, S) view of an (S, B)
        array, so each column ``[:, s]`` is contiguous."""
        t0 = np.asarray(t0, dtype=np.float64)
        offsets = np.asarray(offsets, dtype=np.float64)
        return self._load_by_time(offsets[:, None] + t0[None, :]).T

    def _load_by_time(self, t) -> np.ndarray:
        """The load at times ``t``: (B,) or time-major (S, B) (one row per sample time)."""
        row = (lambda a: a) if t.ndim == 1 else (lambda a: a[None, :])
        out = np.broadcast_to(row(self.load_constant), t.shape).copy()
        # the periodic shapes only for the arms that carry them (a mixed batch: half)
        for amp, shape in ((self.load_gait, "gait"), (self.load_stair, "stair")):
            idx = np.flatnonzero(amp)
            if not idx.size:
                continue
            ti = t[..., idx]
            phi = cycle_phase(ti / row(self.period[idx]) + row(self.phase[idx]))
            if shape == "gait":
                val = np.where(phi < GAIT_STANCE, np.sin((2.0 * math.pi / GAIT_STANCE) * phi), 0.0)
            else:
                st = row(self.stance[idx])
                val = np.where(phi < st, -np.sin(math.pi * phi / st), 0.0)
            out[..., idx] += row(amp[idx]) * val
        return out

    def select(self, idx) -> "TaskBatch":
        return TaskBatch(**{k: getattr(self, k)[idx] for k in self.__dataclass_fields__})

    def assign(self, idx, other: "TaskBatch") -> None:
        """Replace arms ``idx`` by ``other``'s (same reference length)."""
        for k in self.__dataclass_fields__:
            getattr(self, k)[idx] = getattr(other, k)


def _kind_index(name: str, kinds: Sequence[str], extra: str, what: str) -> Optional[int]:
    if name == extra:
        return None
    if name not in kinds:
        raise ValueError(f"{what} must be one of {list(kinds) + [extra]}, got {name!r}")
    return kinds.index(name)


def check_kinds(reference: str, load: str) -> None:
    """ValueError unless ``reference`` and ``load`` name what :func:`draw_tasks` takes."""
    _kind_index(reference, REFERENCE_KINDS, MIXED, "reference")
    _kind_index(load, LOAD_KINDS, PAIRED, "load")


def draw_tasks(params: ActuatorParams, rngs: Sequence[np.random.Generator], steps: int,
               reference: str = MIXED, load: str = PAIRED) -> TaskBatch:
    """One task per generator: ``reference`` a kind or ``mixed`` (uniform over
    the kinds), ``load`` a kind or ``task`` (see the module docstring);
    ``steps``: control steps to cover (the reference array has ``steps + 1``).

    The draws are made arm by arm from each arm's generator (8 uniforms, and
    for a ``steps`` reference one row of 3 per level change); the shapes are
    then evaluated for all arms of a kind at once.
    """
    tr = params.plant.tracking
    if tr is None:
        raise ValueError("draw_tasks: the actuator file has no tracking section")
    ref_fixed = _kind_index(reference, REFERENCE_KINDS, MIXED, "reference")
    load_fixed = _kind_index(load, LOAD_KINDS, PAIRED, "load")
    p = params
    B = len(rngs)
    t = np.arange(int(steps) + 1) / p.control_rate_hz
    R, Ld = tr.references, tr.loads
    lo, hi = p.angle_min, p.angle_max
    cs = R["steps"]
    # how many level changes to draw: for at least 4 episodes (or ``steps``),
    # whatever ``steps`` is, so that envs that cover different horizons draw alike
    cover = max(int(steps), 4 * tr.episode_steps + tr.lookahead) / p.control_rate_hz
    n_changes = int(math.ceil(cover / (cs["dwell_s"][0] + cs["transition_s"][0]))) + 1
    U = np.empty((B, 8))
    seqs = {}
    for j, g in enumerate(rngs):
        g.random(out=U[j])           # every draw of an arm, kind or not, from its own generator
        kind = ref_fixed if ref_fixed is not None else int(U[j, 0] * len(REFERENCE_KINDS))
        if REFERENCE_KINDS[kind] == "steps":
            seqs[j] = g.random((n_changes, 3))
    kinds = (np.full(B, ref_fixed, dtype=np.int64) if ref_fixed is not None
             else np.minimum((U[:, 0] * len(REFERENCE_KINDS)).astype(np.int64), len(REFERENCE_KINDS) - 1))
    refs = np.zeros((B, len(t)))
    period = np.full(B, float(R["gait"]["period_s"]))
    stance = np.full(B, GAIT_STANCE)
    phase = U[:, 1].copy()
    ref_is = {k: kinds == i for i, k in enumerate(REFERENCE_KINDS)}      # kind masks (integer compares)

    idx = np.flatnonzero(ref_is["steps"])
    if idx.size:
        f = cs["levels_fraction"]
        D = np.stack([seqs[j] for j in idx])                                      # (b, J, 3)
        span = lambda v, r: r[0] + (r[1] - r[0]) * v                              # noqa: E731
        dwell, trans = span(D[:, :, 0], cs["dwell_s"]), span(D[:, :, 1], cs["transition_s"])
        levels = f * lo + (f * hi - f * lo) * np.concatenate([U[idx, 2:3], D[:, :, 2]], axis=1)   # (b, J+1)
        starts = np.cumsum(dwell, axis=1) + np.concatenate([np.zeros((len(idx), 1)),
                                                            np.cumsum(trans, axis=1)[:, :-1]], axis=1)
        # the last change started by t (transitions never overlap), per arm, in one flat search
        big = t[-1] + 10.0 * (cs["dwell_s"][1] + cs["transition_s"][1]) * (n_changes + 1)
        off = np.arange(len(idx))[:, None] * big
        last = np.searchsorted((starts + off).ravel(), (t[None, :] + off).ravel(), side="right").reshape(
            len(idx), len(t)) - 1 - np.arange(len(idx))[:, None] * starts.shape[1]
        jj = np.maximum(last, 0)
        rows = np.arange(len(idx))[:, None]
        s0 = starts[rows, jj]
        y0 = levels[rows, jj]
        y = y0 + (levels[rows, jj + 1] - y0) * min_jerk((t[None, :] - s0) / trans[rows, jj])
        refs[idx] = np.where(last < 0, levels[:, :1], y)
    idx = np.flatnonzero(ref_is["sine"])
    if idx.size:
        c = R["sine"]
        f = c["center_fraction"]
        center = f * lo + (f * hi - f * lo) * U[idx, 2]
        amp = np.radians(c["amplitude_deg"][0] + (c["amplitude_deg"][1] - c["amplitude_deg"][0]) * U[idx, 3])
        amp = np.clip(amp, 0.0, np.maximum(np.minimum(0.9 * hi - center, center - 0.9 * lo), 0.0))
        freq = c["frequency_hz"][0] + (c["frequency_hz"][1] - c["frequency_hz"][0]) * U[idx, 4]
        refs[idx] = center[:, None] + amp[:, None] * np.sin(2.0 * math.pi * (freq[:, None] * t[None, :]
                                                                             + U[idx, 5:6]))
    idx = np.flatnonzero(ref_is["gait"])
    if idx.size:
        c = R["gait"]
        low, high = math.radians(c["low_deg"]), math.radians(c["high_deg"])
        refs[idx] = low + (high - low) * gait_shape(cycle_phase(t[None, :] / period[idx, None] + phase[idx, None]))
    idx = np.flatnonzero(ref_is["stair"])
    if idx.size:
        c = R["stair"]
        period[idx], stance[idx] = c["period_s"], c["stance_fraction"]
        low, high = math.radians(c["low_deg"]), math.radians(c["high_deg"])
        phi = cycle_phase(t[None, :] / period[idx, None] + phase[idx, None])
        refs[idx] = low + (high - low) * stair_shape(phi, stance[idx, None])

    if load_fixed is not None:
        load_kinds = np.full(B, load_fixed, dtype=np.int64)
    else:
        load_kinds = np.where(ref_is["gait"], LOAD_KINDS.index("gait"),
                              np.where(ref_is["stair"], LOAD_KINDS.index("stair"), 0)).astype(np.int64)
    load_is = {k: load_kinds == i for i, k in enumerate(LOAD_KINDS)}
    a, b = Ld["constant"]["torque"]
    load_constant = np.where(load_is["constant"], a + (b - a) * U[:, 6], 0.0)
    load_gait = np.where(load_is["gait"], Ld["gait"]["amplitude"], 0.0)
    load_stair = np.where(load_is["stair"], Ld["stair"]["amplitude"], 0.0)
    other = load_is["stair"] & ~ref_is["stair"]   # a stair load on another reference: the stair's cycle
    period[other], stance[other] = R["stair"]["period_s"], R["stair"]["stance_fraction"]
    return TaskBatch(reference=refs, kind=kinds, load_kind=load_kinds, load_constant=load_constant,
                     load_gait=load_gait, load_stair=load_stair, period=period, phase=phase, stance=stance)
