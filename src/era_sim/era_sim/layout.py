"""The contract between the arm and every controller: observation layout and action encoding.

This module is the only place that knows how an observation vector is laid
out and how an action number maps to clutch bits. Everything else (the model,
the environments, the policies, the learners, the nodes, the bag readers)
asks it, so adding an observation field is a change here plus the code that
fills or reads the new field.

Observation (float64, one row per arm)
--------------------------------------
=======================  =====  =========================================
field                    width  meaning
=======================  =====  =========================================
``clutches``             n      1.0 where spring i is engaged, else 0.0
``spring_displacement``  n      x_i, m
``angle``                1      theta, rad (0 = arm horizontal)
``velocity``             1      omega, rad/s
``goal``                 1      goal angle, rad
=======================  =====  =========================================

Tracking observation (:class:`TrackingLayout`, ``era_sim/ERA-track-v0``)
------------------------------------------------------------------------
``clutches`` (n), ``spring_displacement`` (n), ``angle``, ``velocity`` as above,
then ``reference`` (H + 1): the reference angle now and at the next H
control steps (rad; H = the YAML's ``tracking.lookahead``).

Action
------
An integer ``a`` in ``[0, 2^n)``; bit ``i`` (least significant first) engages
spring ``i`` (``u_i = (a >> i) & 1``), so neighbouring numbers give similar
torques (the presets are sorted by ascending offset; report section 3.3).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Dict, NamedTuple, Sequence, Tuple

import numpy as np

__all__ = ["ObservationLayout", "Observation", "observation_layout", "observation_width",
           "TrackingLayout", "TrackingObservation", "tracking_layout",
           "action_bits", "action_to_bits", "bits_to_action", "bit_list", "action_of_bools", "num_actions"]


class Observation(NamedTuple):
    """An observation split into its fields (views into the array)."""

    clutches: np.ndarray             # (B, n)
    spring_displacement: np.ndarray  # (B, n)
    angle: np.ndarray                # (B,)
    velocity: np.ndarray             # (B,)
    goal: np.ndarray                 # (B,)


#: the fields in column order: (name, one column per spring?, scalar field?)
_FIELDS: Tuple[Tuple[str, bool, bool], ...] = (
    ("clutches", True, False),
    ("spring_displacement", True, False),
    ("angle", False, True),
    ("velocity", False, True),
    ("goal", False, True),
)


def _bounds(width: int, clutches: slice, angles: slice, params) -> Tuple[np.ndarray, np.ndarray]:
    """Box bounds: clutches in [0, 1], the ``angles`` columns within the arm's
    angle limits, the rest unbounded."""
    low = np.full(width, -np.inf)
    high = np.full(width, np.inf)
    low[clutches], high[clutches] = 0.0, 1.0
    low[angles], high[angles] = params.angle_min, params.angle_max
    return low, high


class ObservationLayout:
    """Column layout of the observation for ``n`` springs (see the module doc).

    ``width``: columns; ``slices[name]``: the columns of a field (a ``slice``;
    a scalar field is ``slice(i, i + 1)`` and ``index[name] == i``);
    ``column_names``: one name per column (``clutches[0]``, ..., ``goal``).
    """

    __slots__ = ("n", "width", "slices", "index", "column_names", "field_names")

    def __init__(self, n: int) -> None:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        self.n = int(n)
        slices: Dict[str, slice] = {}
        index: Dict[str, int] = {}
        names = []
        col = 0
        for name, per_spring, scalar in _FIELDS:
            w = self.n if per_spring else 1
            slices[name] = slice(col, col + w)
            if scalar:
                index[name] = col
                names.append(name)
            else:
                names.extend(f"{name}[{i}]" for i in range(w))
            col += w
        self.width = col
        self.slices = slices
        self.index = index
        self.column_names = tuple(names)
        self.field_names = tuple(f[0] for f in _FIELDS)

    def __repr__(self) -> str:
        return f"ObservationLayout(n={self.n}, width={self.width})"

    def bounds(self, params) -> Tuple[np.ndarray, np.ndarray]:
        """(low, high) of a Box over this layout for an actuator ``params``:
        clutches in [0, 1], the goal within the angle limits, the rest
        unbounded (a terminal observation may lie just past a limit)."""
        return _bounds(self.width, self.slices["clutches"], self.slices["goal"], params)

    def build(self, clutches, spring_displacement, angle, velocity, goal) -> np.ndarray:
        """The (B, width) observation of B arms (each argument broadcast to B rows)."""
        clutches = np.atleast_2d(np.asarray(clutches, dtype=np.float64))
        x = np.atleast_2d(np.asarray(spring_displacement, dtype=np.float64))
        cols = [np.atleast_1d(np.asarray(v, dtype=np.float64))[:, None] for v in (angle, velocity, goal)]
        return np.concatenate([clutches, x] + cols, axis=1)

    def row(self, clutches, spring_displacement, angle: float, velocity: float, goal: float,
            out: "np.ndarray | None" = None) -> np.ndarray:
        """One arm's observation as a 1-D array (written into ``out`` if given):
        the per-message fast path of :meth:`build`."""
        obs = np.empty(self.width) if out is None else out
        s, i = self.slices, self.index
        obs[s["clutches"]] = clutches
        obs[s["spring_displacement"]] = spring_displacement
        obs[i["angle"]], obs[i["velocity"]], obs[i["goal"]] = angle, velocity, goal
        return obs

    def values(self, clutches, spring_displacement, angle: float, velocity: float, goal: float) -> tuple:
        """One arm's observation as a tuple (of Python floats, given sequences
        of floats of length n): what a per-step path builds when no numpy
        array is needed. The columns of :meth:`row`, written out in the order
        of ``_FIELDS`` (a test holds the two to one layout); the lengths are
        the caller's to get right (:meth:`row` checks them)."""
        return (*clutches, *spring_displacement, angle, velocity, goal)

    def check(self, obs: np.ndarray, what: str = "observation") -> np.ndarray:
        """``obs`` as a float64 (B, width) array, or ValueError naming the width."""
        obs = np.asarray(obs, dtype=np.float64)
        if obs.ndim != 2 or obs.shape[1] != self.width:
            raise ValueError(f"{what} must have shape (B, {self.width}) for n={self.n}, got {obs.shape}")
        return obs

    def split(self, obs) -> Observation:
        """Inverse of :meth:`build`: the fields of a (B, width) observation."""
        obs = self.check(obs)
        s, i = self.slices, self.index
        return Observation(obs[:, s["clutches"]], obs[:, s["spring_displacement"]],
                           obs[:, i["angle"]], obs[:, i["velocity"]], obs[:, i["goal"]])


class TrackingObservation(NamedTuple):
    """A tracking observation split into its fields (views)."""

    clutches: np.ndarray             # (B, n)
    spring_displacement: np.ndarray  # (B, n)
    angle: np.ndarray                # (B,)
    velocity: np.ndarray             # (B,)
    reference: np.ndarray            # (B, H + 1): now, then the next H control steps


class TrackingLayout:
    """Columns of the tracking observation for ``n`` springs and look-ahead
    ``H`` (see the module doc); the arm's fields are :class:`ObservationLayout`'s."""

    __slots__ = ("n", "lookahead", "width", "slices", "index", "column_names")

    def __init__(self, n: int, lookahead: int) -> None:
        if isinstance(lookahead, bool) or not isinstance(lookahead, (int, np.integer)) or lookahead < 0:
            raise ValueError(f"lookahead must be a non-negative integer, got {lookahead!r}")
        arm = observation_layout(n)
        self.n, self.lookahead = arm.n, int(lookahead)
        self.slices = {k: arm.slices[k] for k in ("clutches", "spring_displacement", "angle", "velocity")}
        self.index = {"angle": arm.index["angle"], "velocity": arm.index["velocity"]}
        start = arm.index["goal"]
        self.slices["reference"] = slice(start, start + self.lookahead + 1)
        self.width = start + self.lookahead + 1
        self.column_names = arm.column_names[:start] + ("reference",) + tuple(
            f"reference[+{i}]" for i in range(1, self.lookahead + 1))

    def __repr__(self) -> str:
        return f"TrackingLayout(n={self.n}, lookahead={self.lookahead}, width={self.width})"

    def bounds(self, params) -> Tuple[np.ndarray, np.ndarray]:
        """(low, high): clutches in [0, 1], references within the angle limits, the rest unbounded."""
        return _bounds(self.width, self.slices["clutches"], self.slices["reference"], params)

    def build(self, clutches, spring_displacement, angle, velocity, reference) -> np.ndarray:
        """The (B, width) observation; ``reference`` (B, H + 1)."""
        clutches = np.atleast_2d(np.asarray(clutches, dtype=np.float64))
        x = np.atleast_2d(np.asarray(spring_displacement, dtype=np.float64))
        cols = [np.atleast_1d(np.asarray(v, dtype=np.float64)) for v in (angle, velocity)]
        ref = np.atleast_2d(np.asarray(reference, dtype=np.float64))
        if ref.shape[1] != self.lookahead + 1:
            raise ValueError(f"reference must have {self.lookahead + 1} columns, got {ref.shape}")
        B = len(x)
        if len(clutches) != B or len(cols[0]) != B or len(cols[1]) != B or len(ref) != B:
            raise ValueError(f"build: every field needs {B} rows, got {len(clutches)}, {B}, "
                             f"{len(cols[0])}, {len(cols[1])}, {len(ref)}")
        out = np.empty((B, self.width))      # filled column block by column block (cheaper than concatenate)
        sl = self.slices
        out[:, sl["clutches"]] = clutches
        out[:, sl["spring_displacement"]] = x
        out[:, self.index["angle"]] = cols[0]
        out[:, self.index["velocity"]] = cols[1]
        out[:, sl["reference"]] = ref
        return out

    def split(self, obs) -> TrackingObservation:
        obs = np.asarray(obs, dtype=np.float64)
        if obs.ndim != 2 or obs.shape[1] != self.width:
            raise ValueError(f"observation must have shape (B, {self.width}), got {obs.shape}")
        s, i = self.slices, self.index
        return TrackingObservation(obs[:, s["clutches"]], obs[:, s["spring_displacement"]],
                                   obs[:, i["angle"]], obs[:, i["velocity"]], obs[:, s["reference"]])


@lru_cache(maxsize=None)
def tracking_layout(n: int, lookahead: int) -> TrackingLayout:
    """The (shared) tracking layout for ``n`` springs and look-ahead ``lookahead``."""
    return TrackingLayout(n, lookahead)


@lru_cache(maxsize=None)
def observation_layout(n: int) -> ObservationLayout:
    """The (shared, immutable by convention) layout for ``n`` springs."""
    return ObservationLayout(n)


def observation_width(n: int) -> int:
    """Columns of the observation for ``n`` springs."""
    return observation_layout(n).width


def num_actions(n: int) -> int:
    """``2^n``: how many clutch actions ``n`` springs have."""
    return 1 << int(n)


@lru_cache(maxsize=None)
def _bit_table(n: int) -> np.ndarray:
    a = np.arange(1 << n, dtype=np.int64)[:, None]
    table = ((a >> np.arange(n, dtype=np.int64)[None, :]) & 1).astype(np.float64)
    table.setflags(write=False)
    return table


def action_bits(n: int) -> np.ndarray:
    """The (2^n, n) read-only float64 table ``[a, i] = (a >> i) & 1``."""
    return _bit_table(int(n))


def action_to_bits(action, n: int) -> np.ndarray:
    """Action number(s) -> 0/1 int64 bits, shape ``action.shape + (n,)``."""
    a = np.asarray(action, dtype=np.int64)
    return (a[..., None] >> np.arange(n, dtype=np.int64)) & 1


def bits_to_action(bits) -> np.ndarray:
    """0/1 (or bool) bits, last axis = springs -> int64 action number(s)."""
    b = np.asarray(bits).astype(np.int64)
    return (b << np.arange(b.shape[-1], dtype=np.int64)).sum(axis=-1)


def bit_list(action: int, n: int) -> list:
    """One action as a list of n bools (a message's ``clutches`` field)."""
    return [bool(int(action) >> i & 1) for i in range(n)]


def action_of_bools(clutches: Sequence) -> int:
    """A sequence of truthy/falsy clutch states -> the action number (Python int)."""
    return int(sum(1 << i for i, c in enumerate(clutches) if c))

