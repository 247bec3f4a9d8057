"""k-nearest-neighbour action lookup for the Wolpertinger architecture.

The actor emits a *proto-action* ``p`` (a float in the scheme's proto space
``[proto_low, proto_high]``); a scheme maps ``B`` proto-actions to ``(B, k)``
int64 action numbers in ``[0, 2^n)``, which the critic then scores.

=========  ==================================================================
scheme     proto space and neighbours
=========  ==================================================================
integer    (the report's, section 3.3) proto in ``[0, 2^n - 1]``; round it,
           take ``k`` consecutive integers ``low = round(p) - k//2 ..
           low + k - 1``, the window shifted so it stays inside
           ``[0, 2^n - 1]``.  O(k), constant time in ``2^n``.
hamming    proto in ``[0, 2^n - 1]``; ``c = round(p)``; the ``k`` actions
           nearest to ``c`` in Hamming distance on the bits, ties broken by
           the lower XOR mask (``c ^ m`` for masks ``m`` sorted by
           ``(popcount(m), m)``, precomputed once; O(k) per lookup).
torque     every action is embedded by its torque at mid spring
           displacement, ``e(a) = sum_i u_i r_i (k_i x_mid + b_i)``
           (``x_mid = (x_min + x_max)/2``); proto in ``[min e, max e]``;
           the ``k`` actions with the nearest ``e`` (ties: lower sorted
           position).  Actions are pre-sorted by ``e``: a lookup is a binary
           search (O(log A)) and a window of ``2k`` candidates (O(k log k)).
=========  ==================================================================

``k = 1`` is plain DDPG (the single nearest action), ``k = 2^n`` is the
exhaustive search (every action, any order).  Rows are ordered nearest first
(the first column is the k=1 answer).

``proto_of_actions(a)`` gives each action's own position in proto space (the
value the critic sees for a discrete action), ``normalise``/``denormalise``
map the proto space to/from ``[-1, 1]`` (the actor's tanh range).
"""
from __future__ import annotations

from typing import Optional

import numpy as np

__all__ = ["NeighbourScheme", "IntegerNeighbours", "HammingNeighbours", "TorqueNeighbours",
           "make_neighbours", "SCHEMES"]


def _popcount(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=np.int64)
    c = np.zeros(a.shape, dtype=np.int64)
    v = a.copy()
    while np.any(v):
        c += v & 1
        v >>= 1
    return c


class NeighbourScheme:
    """Base class. Subclasses set ``proto_low``/``proto_high`` and ``_lookup``."""

    name = "base"

    def __init__(self, n: int, k: int):
        n = int(n)
        if not 1 <= n <= 16:
            raise ValueError(f"n must be in [1, 16], got {n}")
        A = 1 << n
        k = int(k)
        if not 1 <= k <= A:
            raise ValueError(f"k must be in [1, 2^n = {A}], got {k}")
        self.n, self.k, self.num_actions = n, k, A
        self.proto_low = 0.0
        self.proto_high = float(A - 1)

    # -- proto space -------------------------------------------------------
    def proto_of_actions(self, a) -> np.ndarray:
        """Position of discrete actions in proto space (float64)."""
        return np.asarray(a, dtype=np.float64)

    def normalise(self, p) -> np.ndarray:
        """Proto space -> [-1, 1]."""
        span = self.proto_high - self.proto_low
        if span <= 0:
            return np.zeros_like(np.asarray(p, dtype=np.float64))
        return 2.0 * (np.asarray(p, dtype=np.float64) - self.proto_low) / span - 1.0

    def denormalise(self, z) -> np.ndarray:
        """[-1, 1] -> proto space."""
        z = np.asarray(z, dtype=np.float64)
        return self.proto_low + (z + 1.0) * 0.5 * (self.proto_high - self.proto_low)

    def normalised_actions(self) -> np.ndarray:
        """(2^n,) normalised proto position of every action."""
        return self.normalise(self.proto_of_actions(np.arange(self.num_actions)))

    # -- lookup ------------------------------------------------------------
    def __call__(self, proto, k: Optional[int] = None) -> np.ndarray:
        """(B,) proto-actions (proto space) -> (B, k) int64 actions, nearest first."""
        k = self.k if k is None else int(k)
        if not 1 <= k <= self.num_actions:
            raise ValueError(f"k must be in [1, 2^n = {self.num_actions}], got {k}")
        p = np.asarray(proto, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(p)):
            raise ValueError("proto-actions must be finite")
        p = np.clip(p, self.proto_low, self.proto_high)
        return self._lookup(p, k)

    neighbours = __call__

    def _lookup(self, p: np.ndarray, k: int) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}(n={self.n}, k={self.k})"


class IntegerNeighbours(NeighbourScheme):
    """The report's scheme: ``k`` consecutive integers around ``round(p)``."""

    name = "integer"

    def _lookup(self, p, k):
        A = self.num_actions
        c = np.rint(p).astype(np.int64)
        low = np.clip(c - k // 2, 0, A - k)
        win = low[:, None] + np.arange(k, dtype=np.int64)[None, :]
        # nearest first: by |a - round(p)| (round(p) itself first; ties: lower action)
        order = np.argsort(np.abs(win - c[:, None]), axis=1, kind="stable")
        return np.take_along_axis(win, order, axis=1)


class HammingNeighbours(NeighbourScheme):
    """``k`` nearest actions by Hamming distance to ``round(p)``."""

    name = "hamming"

    def __init__(self, n, k):
        super().__init__(n, k)
        m = np.arange(self.num_actions, dtype=np.int64)
        self._masks = m[np.lexsort((m, _popcount(m)))]     # (popcount, value) order

    def _lookup(self, p, k):
        c = np.rint(p).astype(np.int64)
        return c[:, None] ^ self._masks[None, :k]


class TorqueNeighbours(NeighbourScheme):
    """``k`` nearest actions by their torque at mid spring displacement."""

    name = "torque"

    def __init__(self, n, k, params=None):
        super().__init__(n, k)
        if params is None:
            from era_sim.params import load_params
            params = load_params(n)
        if params.n != self.n:
            raise ValueError(f"params are for n={params.n}, scheme for n={self.n}")
        from era_sim.layout import action_bits
        x_mid = 0.5 * (params.x_min + params.x_max)
        per_spring = np.asarray(params.r) * (np.asarray(params.k) * x_mid + np.asarray(params.b))
        u = action_bits(self.n)
        emb = np.zeros(self.num_actions)
        for i in range(self.n):                      # spring order, deterministic
            emb = emb + u[:, i] * per_spring[i]
        self.embedding = emb
        self.embedding.setflags(write=False)
        self._order = np.argsort(emb, kind="stable").astype(np.int64)   # sorted pos -> action
        self._sorted = emb[self._order]
        self.proto_low = float(self._sorted[0])
        self.proto_high = float(self._sorted[-1])

    def proto_of_actions(self, a):
        return self.embedding[np.asarray(a, dtype=np.int64)]

    def _lookup(self, p, k):
        A = self.num_actions
        i = np.searchsorted(self._sorted, p)                 # O(log A)
        lo = np.clip(i - k, 0, max(A - 2 * k, 0))
        w = min(2 * k, A)
        pos = lo[:, None] + np.arange(w, dtype=np.int64)[None, :]
        d = np.abs(self._sorted[pos] - p[:, None])
        sel = np.argsort(d, axis=1, kind="stable")[:, :k]     # ties -> lower position
        return self._order[np.take_along_axis(pos, sel, axis=1)]


SCHEMES = {"integer": IntegerNeighbours, "hamming": HammingNeighbours, "torque": TorqueNeighbours}


def make_neighbours(scheme: str, n: int, k: int, params=None) -> NeighbourScheme:
    """Build a scheme by name (``integer``, ``hamming``, ``torque``)."""
    key = str(scheme).strip().lower()
    if key not in SCHEMES:
        raise ValueError(f"unknown neighbour scheme {scheme!r}; known: {', '.join(SCHEMES)}")
    if key == "torque":
        return TorqueNeighbours(n, k, params=params)
    return SCHEMES[key](n, k)
