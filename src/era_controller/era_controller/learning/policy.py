"""Greedy (noise-free) Wolpertinger policy evaluated in numpy float64.

Used both by training-time evaluation and by loaded checkpoints, so a score
recorded during training is reproduced exactly by the loaded checkpoint (same
weights, same arithmetic; float64 makes argmax ties between the k candidates
practically impossible to flip between machines).

Decision: ``z = actor(scale(obs))`` in ``[-1, 1]``; proto ``p = denormalise(z)``;
candidates ``C = neighbours(p)`` (B, k); ``a = C[argmax_j Q(scale(obs), enc(C_j))]``
(critic: ``relu(L1 relu(L0 s) + A enc(a))`` then the remaining layers)
(first maximum, i.e. the nearest candidate on ties).
"""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from era_sim.layout import action_bits

from ..policies.base import Policy
from .neighbours import NeighbourScheme, make_neighbours

__all__ = ["WolpertingerPolicy", "mlp_forward", "action_feature_table"]


def mlp_forward(x: np.ndarray, layers: Sequence[tuple], out: str = "linear") -> np.ndarray:
    """ReLU MLP; ``layers`` = [(W (out, in), b (out,)), ...]."""
    h = x
    for j, (W, b) in enumerate(layers):
        h = h @ W.T + b
        if j < len(layers) - 1:
            np.maximum(h, 0.0, out=h)
    if out == "tanh":
        h = np.tanh(h)
    return h


def action_feature_table(scheme: NeighbourScheme, encoding: str) -> np.ndarray:
    """(2^n, d) critic action features: normalised proto scalar [+ bits | + one-hot]."""
    A, n = scheme.num_actions, scheme.n
    cols = [scheme.normalised_actions()[:, None]]
    enc = encoding.lower()
    if enc == "scalar":
        pass
    elif enc == "scalar+bits":
        cols.append(2.0 * action_bits(n) - 1.0)
    elif enc == "scalar+onehot":
        cols.append(np.eye(A))
    else:
        raise ValueError(f"unknown critic action encoding {encoding!r}; "
                         "known: scalar, scalar+bits, scalar+onehot")
    return np.concatenate(cols, axis=1).astype(np.float64)


class WolpertingerPolicy(Policy):
    """Actor + critic + neighbour lookup, numpy float64, no exploration noise."""

    name = "wolpertinger"
    #: (state, candidate) rows of the critic's second layer built at a time
    #: (128 x 256 float64: 256 KB, in the core's cache)
    ROWS = 128
    #: consecutive actions a group in :meth:`_act_bounded`, and the 2^n from which it is used
    #: (at n = 10 the shipped network's bounds rule out too few actions to pay: docs/performance.md)
    GROUP, BOUND_FROM = 16, 2048
    #: k = 2^n: decide without the actor where it cannot matter (:meth:`_act_every`, the same
    #: decisions); False: always the candidates path, the decision as written out (for comparison)
    every_shortcut = True

    def __init__(self, params, actor_layers, critic_layers, critic_action_w, obs_offset, obs_scale,
                 scheme: str, k: int, encoding: str, name: Optional[str] = None):
        super().__init__(params=params)
        self.actor_layers = [(np.asarray(W, np.float64), np.asarray(b, np.float64))
                             for W, b in actor_layers]
        self.critic_layers = [(np.asarray(W, np.float64), np.asarray(b, np.float64))
                              for W, b in critic_layers]
        self.critic_action_w = np.asarray(critic_action_w, np.float64)
        self.obs_offset = np.asarray(obs_offset, np.float64)
        self.obs_scale = np.asarray(obs_scale, np.float64)
        self.scheme = make_neighbours(scheme, self.n, k, params=self.params)
        self.k = int(k)
        self.encoding = encoding
        self.features = action_feature_table(self.scheme, encoding)
        # action term of the critic's second layer, once per action: (2^n, H2)
        self.action_table = self.features @ self.critic_action_w.T
        self._buf = None        # _q's second-layer buffer, (ROWS, H), kept between calls
        # the actor's growth: |each layer's output| <= R |its input| + c (max row sum of |W|, max |b|),
        # so an input within _actor_safe of 0 cannot overflow it (_act_every's test for its NaN)
        grow, add = 1.0, 0.0
        with np.errstate(over="ignore", invalid="ignore"):   # huge weights: inf growth, nothing is safe
            for W, b in self.actor_layers:
                r, c = float(np.abs(W).sum(axis=1).max()), float(np.abs(b).max())
                grow, add = grow * r, add * r + c
            self._actor_safe = (1e300 - add) / max(grow, 1e-300)
        if not self._actor_safe > 0.0:                          # NaN (inf / inf): nothing is safe either
            self._actor_safe = 0.0
        self._build_bounds()
        if name:
            self.name = name

    def _build_bounds(self) -> None:
        """:meth:`_act_bounded`'s group bounds (2^n / GROUP, H) from the action
        table, where they pay: k = 2^n >= BOUND_FROM and the action term in the
        critic's last hidden layer (three layers); else None."""
        self._bound_rows = self._table_max = None
        A = len(self.action_table)
        if self.k == A >= self.BOUND_FROM and len(self.critic_layers) == 3 and A % self.GROUP == 0:
            grouped = self.action_table.reshape(A // self.GROUP, self.GROUP, -1)
            self._bound_rows = np.where(self.critic_layers[-1][0][0] > 0, grouped.max(axis=1), grouped.min(axis=1))
            self._table_max = self.action_table.max(axis=0)

    def proto(self, obs) -> np.ndarray:
        """(B,) proto-actions (proto space) for raw observations."""
        return self._proto_of((self._check_batch(obs) - self.obs_offset) / self.obs_scale)

    def _proto_of(self, s: np.ndarray) -> np.ndarray:
        """(B,) proto-actions for scaled observations ``s``: the actor's output, denormalised."""
        return self.scheme.denormalise(mlp_forward(s, self.actor_layers, "tanh")[:, 0])

    def act_batch(self, obs) -> np.ndarray:
        obs = self._check_batch(obs)
        s = (obs - self.obs_offset) / self.obs_scale
        if self.every_shortcut and self.k == len(self.action_table) and self.k > 1:
            return self._act_every(s)
        return self._act_candidates(s)

    def _act_candidates(self, s: np.ndarray, h1: Optional[np.ndarray] = None) -> np.ndarray:
        """The decision as the module says: the actor's k nearest, scored
        (``h1``: :meth:`_first_layers` of ``s``, if it was computed)."""
        cand = self.scheme(self._proto_of(s))                   # (B, k)
        if self.k == 1:
            return cand[:, 0].astype(np.int64)
        B = cand.shape[0]
        q = self.q_values(s, cand, h1)
        j = np.argmax(q, axis=1)
        return cand[np.arange(B), j].astype(np.int64)

    def _act_every(self, s: np.ndarray) -> np.ndarray:
        """:meth:`_act_candidates` when k = 2^n, without the actor where it
        cannot matter: the candidates are then every action, so the decision
        is the critic's best action, and the proto-action's order only picks
        among actions of exactly equal scores (the first in nearest-first
        order). Every action is scored as :meth:`q_values` scores it (the same
        bits), and a state goes the whole way (:meth:`_act_candidates`, with
        the same ``h1``: its answer, or its error) where its best score is
        shared or NaN, where the bounds leave a near-tie, where ``h1`` is not
        finite, or where its input is far enough from 0 (or NaN) that the
        actor could overflow and the old path refuse its proto-action."""
        h1 = self._first_layers(s)
        whole = ~(np.abs(s).max(axis=1, initial=0.0) < self._actor_safe) | ~np.isfinite(h1).all(axis=1)
        if self._bound_rows is not None:
            best, tied = self._act_bounded(h1, whole)
        else:
            q = self._q(h1, None, len(self.action_table))
            best = np.argmax(q, axis=1)
            top = q[np.arange(len(q)), best]
            tied = whole | np.isnan(top) | (np.count_nonzero(q == top[:, None], axis=1) > 1)
        if tied.any():
            best[tied] = self._act_candidates(s[tied], h1[tied])
        return best.astype(np.int64)

    def _act_bounded(self, h1: np.ndarray, skip: np.ndarray):
        """``(best, undecided)`` of :meth:`_act_every` with most actions ruled out by a bound.

        With the action term in the last hidden layer, ``q(a) = w . relu(h1 + A[a]) + b``
        and each term is monotone in ``A[a, j]`` (the sign of ``w_j`` says
        which way), so for a group of actions ``w . relu(h1 + U) + b`` bounds
        every one of them, with ``U_j`` the group's largest ``A[., j]`` where
        ``w_j > 0`` and its least elsewhere (:attr:`GROUP` consecutive
        actions a group). The group with the highest bound is scored first;
        every group whose bound is below that best score less a margin ``tol``
        cannot hold the best action, nor one within ``tol`` of it, and is
        skipped; the rest are scored exactly. ``tol`` is 8 times the most that
        rounding moves one computed sum (an H + 2 term sum of terms whose
        absolute values add up to at most ``S``: (H + 2) eps S), so a best
        score more than ``tol`` above every other is the best in any order of
        summation; a state with another score within ``tol`` of its best, or
        in ``skip``, is left undecided (for the whole path). (At n = 12, on the
        goal task's states, this leaves a few of the 256 groups:
        docs/performance.md.)"""
        W, b = self.critic_layers[-1]
        w, g = W[0], self.GROUP
        ub = self._q(h1, None, len(self._bound_rows), table=self._bound_rows)       # (B, groups)
        S = np.maximum(h1 + self._table_max, 0.0) @ np.abs(w) + abs(b[0])   # >= any action's |terms|
        tol = 8.0 * (h1.shape[1] + 2) * np.finfo(np.float64).eps * (1.0 + S)
        best = np.zeros(len(h1), dtype=np.int64)
        undecided = skip | ~np.isfinite(ub).all(axis=1) | ~np.isfinite(tol)
        for i in np.flatnonzero(~undecided):
            first = int(np.argmax(ub[i]))
            acts = np.arange(first * g, first * g + g)
            q = self._q(h1[i:i + 1], acts, g)[0]
            keep = np.flatnonzero(ub[i] >= q.max() - tol[i])
            rest = keep[keep != first]              # the first group is scored already
            if len(rest):
                more = (rest[:, None] * g + np.arange(g)).ravel()
                acts = np.concatenate([acts, more])
                q = np.concatenate([q, self._q(h1[i:i + 1], more, len(more))[0]])
            j = int(np.argmax(q))
            if np.isnan(q[j]) or np.count_nonzero(q >= q[j] - tol[i]) > 1:
                undecided[i] = True
            else:
                best[i] = acts[j]
        return best, undecided

    def q_values(self, s: np.ndarray, cand: np.ndarray, h1: Optional[np.ndarray] = None) -> np.ndarray:
        """Critic on scaled states s (B, D) and candidate actions (B, k) -> (B, k)
        (``h1``: :meth:`_first_layers` of ``s``, if it was computed).

        The (B k, H) second layer is the big array (4096 x 256 at n = 12). It
        is built and reduced ``ROWS`` (state, candidate) rows at a time in one
        buffer kept between calls: a chunk stays in the core's cache through
        its three passes (add, ReLU, the rest of the network), where the whole
        array did not, and a fresh array a decision cost more than the
        arithmetic. So one policy object is for one thread at a time, as in
        policy_node. When k = 2^n, every action is scored in its own order
        (no gather) and read back in the rows' order. On this build a row's
        score has the same bits in a chunk of any multiple of 4 rows (OpenBLAS
        takes the last ``rows % 4`` of a product by another kernel), so the
        shipped networks reproduce their recorded scores exactly; the first
        layers' ``h1`` differs in its last bits between a batch and one
        state."""
        k = cand.shape[1]
        h1 = self._first_layers(s) if h1 is None else h1
        if k == len(self.action_table):        # each row is every action (in nearest-first order)
            return np.take_along_axis(self._q(h1, None, k), cand, axis=1)
        return self._q(h1, cand.ravel(), k)

    def _first_layers(self, s: np.ndarray) -> np.ndarray:
        """(B, H) the critic's second layer without its action term."""
        (W0, b0), (W1, b1) = self.critic_layers[:2]
        return np.maximum(s @ W0.T + b0, 0.0) @ W1.T + b1

    def _q(self, h1: np.ndarray, flat: Optional[np.ndarray], k: int, table: Optional[np.ndarray] = None
           ) -> np.ndarray:
        """(B, k) scores from :meth:`_first_layers`' ``h1``: of the actions
        ``flat`` (B k,), or of every row of ``table`` (default: the action
        table) in its own order (``flat`` None)."""
        L = self.critic_layers
        table = self.action_table if table is None else table
        B, H = h1.shape
        every = flat is None
        rows = max(1, min(B * k, self.ROWS))
        if self._buf is None or self._buf.shape[0] < rows:
            self._buf = np.empty((max(rows, self.ROWS), H))
        q = np.empty(B * k)
        for c in range(0, B * k, rows):
            e = min(B * k, c + rows)
            h = self._buf[:e - c]
            if every and c // k == (e - 1) // k:      # one state's rows c % k .. (e-1) % k, in order
                np.add(table[c % k:c % k + e - c], h1[c // k], out=h)
            else:
                np.take(table, np.arange(c, e) % k if every else flat[c:e], axis=0, out=h)
                np.add(h, h1[np.arange(c, e) // k], out=h)
            np.maximum(h, 0.0, out=h)
            for W, b in L[2:-1]:
                h = np.maximum(h @ W.T + b, 0.0)
            W, b = L[-1]
            q[c:e] = (h @ W.T)[:, 0]
        return (q + L[-1][1][0]).reshape(B, k)

    def __repr__(self) -> str:
        return f"WolpertingerPolicy(n={self.n}, k={self.k}, scheme={self.scheme.name})"
