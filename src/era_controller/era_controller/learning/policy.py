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
        self._buf = None        # q_values' second-layer buffer, (B k, H), kept between calls
        if name:
            self.name = name

    def proto(self, obs) -> np.ndarray:
        """(B,) proto-actions (proto space) for raw observations."""
        s = (self._check_batch(obs) - self.obs_offset) / self.obs_scale
        z = mlp_forward(s, self.actor_layers, "tanh")[:, 0]
        return self.scheme.denormalise(z)

    def act_batch(self, obs) -> np.ndarray:
        obs = self._check_batch(obs)
        s = (obs - self.obs_offset) / self.obs_scale
        z = mlp_forward(s, self.actor_layers, "tanh")[:, 0]
        cand = self.scheme(self.scheme.denormalise(z))          # (B, k)
        if self.k == 1:
            return cand[:, 0].astype(np.int64)
        B = cand.shape[0]
        q = self.q_values(s, cand)
        j = np.argmax(q, axis=1)
        return cand[np.arange(B), j].astype(np.int64)

    def q_values(self, s: np.ndarray, cand: np.ndarray) -> np.ndarray:
        """Critic on scaled states s (B, D) and candidate actions (B, k) -> (B, k).

        The (B k, H) second layer is the big array (4096 x 256 at n = 12). It
        is built and reduced ``ROWS`` (state, candidate) rows at a time in one
        buffer kept between calls: a chunk stays in the core's cache through
        its three passes (add, ReLU, the rest of the network), where the whole
        array did not, and a fresh array a decision cost more than the
        arithmetic. So one policy object is for one thread at a time, as in
        policy_node. When k = 2^n, every action is scored in its own order
        (no gather) and read back in the rows' order. The chunks give the same
        bits as one product as long as the BLAS computes each row's dot
        product alike whatever the number of rows (true of this build: the
        shipped networks reproduce their recorded scores exactly)."""
        L = self.critic_layers
        W0, b0 = L[0]
        W1, b1 = L[1]
        h1 = np.maximum(s @ W0.T + b0, 0.0) @ W1.T + b1                 # (B, H)
        B, k = cand.shape
        H = h1.shape[1]
        every = k == len(self.action_table)     # each row is every action (in nearest-first order)
        rows = max(1, min(B * k, self.ROWS))
        if self._buf is None or self._buf.shape != (rows, H):
            self._buf = np.empty((rows, H))
        flat = None if every else cand.ravel()
        q = np.empty(B * k)
        for c in range(0, B * k, rows):
            e = min(B * k, c + rows)
            h = self._buf[:e - c]
            if every and c // k == (e - 1) // k:      # one state's actions c % k .. (e-1) % k, in order
                np.add(self.action_table[c % k:c % k + e - c], h1[c // k], out=h)
            else:
                np.take(self.action_table, np.arange(c, e) % k if every else flat[c:e], axis=0, out=h)
                np.add(h, h1[np.arange(c, e) // k], out=h)
            np.maximum(h, 0.0, out=h)
            for W, b in L[2:-1]:
                h = np.maximum(h @ W.T + b, 0.0)
            W, b = L[-1]
            q[c:e] = (h @ W.T)[:, 0]
        q = (q + L[-1][1][0]).reshape(B, k)
        return np.take_along_axis(q, cand, axis=1) if every else q

    def __repr__(self) -> str:
        return f"WolpertingerPolicy(n={self.n}, k={self.k}, scheme={self.scheme.name})"
