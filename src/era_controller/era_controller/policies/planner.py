"""Receding-horizon beam search over the known model: a reference, not a controller.

At every decision the planner expands each of ``width`` beam states under all
2^n actions for up to ``horizon`` control steps with the simulator's own
model (the same equations the episode is scored with), and takes the first
action of the best sequence found:

* a sequence that locks at the goal (+100) is final; the best is the one
  with the highest return (reaching sooner accrues fewer penalties);
* one that leaves the angle or spring range (-200) is dropped;
* otherwise the beam keeps the ``width`` running sequences with the highest
  return so far less ``velocity_weight * omega^2`` (a fast arm may not be
  able to stop in range, beyond what the horizon sees), one per (angle,
  velocity) cell so it does not fill with near-copies; after the horizon the
  best running one decides.

With ``candidates=M`` (0: all 2^n) each beam state is expanded under M
actions only: those whose start torque is nearest to M torques spread evenly
between the state's smallest and largest (the torque of every action is one
cheap subset sum, its full step is not). That keeps the cost at
``width * horizon * M`` model steps for n = 12 and 16, where all 2^n would
take seconds a decision (from n = 13 the M nearest actions are found by meet
in the middle, :func:`nearest_subset_sums`, not by sorting all 2^n torques of
every beam state). It is a heuristic with no guarantee either way; on
the 100 test starts at n = 10, M = 64 scores 98.69 against the full search's
98.08 (the full beam fills with near-copies of a few states' children), at
80.5 ms a decision beside two training jobs against 363.9 ms idle
(``benchmarks/bench_planner.py``, with and without ``--candidates 64``).

Its return is an achievable figure for what a policy can score on a start;
its decision time (``width * horizon * 2^n`` model steps, milliseconds to
seconds) is what makes it a reference rather than a 20 Hz controller.
"""
from __future__ import annotations

import numpy as np

from era_sim.model import Outcome, subset_sums

from .base import Policy

__all__ = ["BeamPlanner", "nearest_subset_sums", "MITM_MIN_N"]

#: from this n on, candidate actions come from :func:`nearest_subset_sums`
#: (meet in the middle) instead of sorting all 2^n torques of every beam state
MITM_MIN_N = 13


def nearest_subset_sums(forces: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """For each row ``w`` and target ``t``: the action (a bit set over the n
    springs) whose torque ``sum_{i in a} forces[w, i]`` is nearest to ``t``.

    Meet in the middle: the subset sums of the low ``n // 2`` springs and of
    the high ones (2^(n/2) each); the high ones sorted; for every low sum a
    binary search for ``t - low``. O(2^(n/2) log) a target instead of the
    O(2^n log 2^n) sort of every torque: at n = 16, 256 sums instead of
    65,536. Exact up to float rounding (the sums are added in another order
    than ERAModel's, so of two actions whose torques differ by ~1e-16 either
    may be returned); ties go to the lower low-half action.
    ``forces``: (W, n); ``targets``: (W, M); returns (W, M) int64.
    """
    forces = np.asarray(forces, dtype=np.float64)
    targets = np.asarray(targets, dtype=np.float64)
    W, n = forces.shape
    h = n // 2
    low = subset_sums(forces[:, :h])                          # (W, 2^h)
    high = subset_sums(forces[:, h:])                         # (W, 2^(n-h))
    order = np.argsort(high, axis=1, kind="stable")
    hs = np.take_along_axis(high, order, axis=1)
    nh = hs.shape[1]
    q = targets[:, :, None] - low[:, None, :]                  # (W, M, 2^h): wanted high sum
    pos = np.stack([np.searchsorted(hs[w], q[w]) for w in range(W)])
    cand = np.stack([np.clip(pos - 1, 0, nh - 1), np.clip(pos, 0, nh - 1)], axis=-1)  # (W, M, 2^h, 2)
    rows = np.arange(W)[:, None, None, None]
    err = np.abs(q[..., None] - hs[rows, cand])                # |low + high - t|
    M, L = targets.shape[1], low.shape[1]
    flat = err.reshape(W, M, 2 * L).argmin(axis=2)             # (W, M): best (low, side)
    lo_idx = flat // 2
    hi_sorted = np.take_along_axis(cand.reshape(W, M, 2 * L), flat[..., None], axis=2)[..., 0]
    hi_idx = order[np.arange(W)[:, None], hi_sorted]
    return (lo_idx.astype(np.int64) | (hi_idx.astype(np.int64) << h))


class BeamPlanner(Policy):
    """Beam search (``horizon`` steps, ``width`` states) over all 2^n actions."""

    name = "planner"

    def __init__(self, n: int = 5, params_file=None, params=None, horizon: int = 16, width: int = 32,
                 cell: tuple = (0.002, 0.01), velocity_weight: float = 0.01, candidates: int = 0):
        super().__init__(n=n, params_file=params_file, params=params)
        if horizon < 1 or width < 1:
            raise ValueError(f"planner: horizon and width must be >= 1, got {horizon}, {width}")
        if int(candidates) < 0 or int(candidates) == 1:
            raise ValueError(f"planner: candidates must be 0 (all actions) or >= 2, got {candidates}")
        self.horizon, self.width = int(horizon), int(width)
        self.candidates = int(candidates) if int(candidates) < self.model.num_actions else 0
        self.cell = (float(cell[0]), float(cell[1]))
        self.velocity_weight = float(velocity_weight)

    def act(self, obs) -> int:
        x, th, om, g = self._one(obs)
        return self._plan(np.asarray(x, dtype=np.float64), th, om, g)

    def expand_states(self, bx, bth, bom, goal) -> dict:
        """Next states of the W beam states under their candidate actions:
        arrays (W, M) (``x``: (W, M, n)) and the actions themselves."""
        A = self.model.num_actions
        W = bth.shape[0]
        if not self.candidates:
            e = self.model.expand_all(bx, bth, bom, np.full(bth.shape, goal))
            e["action"] = np.broadcast_to(np.arange(A)[None, :], (W, A))
            return e
        M = self.candidates
        if self.n >= MITM_MIN_N:
            f = self.model.spring_forces_torque(bx)                                 # (W, n)
            lo, hi = np.minimum(f, 0.0).sum(axis=1), np.maximum(f, 0.0).sum(axis=1)
            targets = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, M)[None, :]
            act = nearest_subset_sums(f, targets)                                   # (W, M)
        else:
            act = self._nearest_by_sort(bx, M)
        res = self.model.step(np.repeat(bx, M, axis=0), np.repeat(bth, M), np.repeat(bom, M),
                              np.full(W * M, goal), act.ravel())
        return {"theta": res.theta.reshape(W, M), "omega": res.omega.reshape(W, M),
                "reward": res.reward.reshape(W, M), "outcome": res.outcome.reshape(W, M),
                "x": res.x.reshape(W, M, self.n), "action": act}

    def _nearest_by_sort(self, bx, M: int) -> np.ndarray:
        """The M actions nearest to M torques spread over each state's range,
        by sorting all 2^n torques (W, M): the n <= 12 rule behind the
        published figures."""
        A = self.model.num_actions
        W = bx.shape[0]
        torque = subset_sums(self.model.spring_forces_torque(bx))     # (W, A)
        order = np.argsort(torque, axis=1, kind="stable")
        ts = np.take_along_axis(torque, order, axis=1)
        targets = ts[:, :1] + (ts[:, -1:] - ts[:, :1]) * np.linspace(0.0, 1.0, M)[None, :]
        pos = np.clip(np.array([np.searchsorted(ts[w], targets[w]) for w in range(W)]), 0, A - 1)
        lower = np.clip(pos - 1, 0, A - 1)
        rows = np.arange(W)[:, None]
        pick = np.where(np.abs(ts[rows, lower] - targets) <= np.abs(ts[rows, pos] - targets), lower, pos)
        return order[rows, pick]                                                    # (W, M)

    def act_batch(self, obs) -> np.ndarray:
        obs = self._check_batch(obs)
        return np.array([self.act(o) for o in obs], dtype=np.int64)

    def _plan(self, x, theta, omega, goal) -> int:
        bx = x[None, :]
        bth, bom = np.array([theta]), np.array([omega])
        first = np.array([-1], dtype=np.int64)
        ret = np.array([0.0])
        best_goal = (-np.inf, -1)
        best_run = (-np.inf, -1)
        for depth in range(self.horizon):
            e = self.expand_states(bx, bth, bom, goal)
            cum = ret[:, None] + e["reward"]                                   # (W, M)
            fa = np.broadcast_to(first[:, None], cum.shape) if depth else e["action"]
            reached = e["outcome"] == Outcome.GOAL_REACHED
            if reached.any():
                i = np.argmax(np.where(reached, cum, -np.inf))
                if cum.flat[i] > best_goal[0]:
                    best_goal = (float(cum.flat[i]), int(fa.flat[i]))
            running = e["outcome"] == Outcome.RUNNING
            if not running.any():
                break
            flat = np.flatnonzero(running.ravel())
            # rank by return so far, less a kinetic-energy term: a fast arm may
            # be unable to stop in range, which a short horizon cannot see
            key = cum.ravel()[flat] - self.velocity_weight * e["omega"].ravel()[flat] ** 2
            order = flat[np.argsort(-key, kind="stable")]
            th, om = e["theta"].ravel()[order], e["omega"].ravel()[order]
            cells = np.stack([np.round(th / self.cell[0]), np.round(om / self.cell[1])], axis=1)
            _, keep = np.unique(cells, axis=0, return_index=True)
            keep = np.sort(keep)[: self.width]
            pick = order[keep]
            bx = e["x"].reshape(-1, self.n)[pick]
            bth, bom = th[keep], om[keep]
            ret, first = cum.ravel()[pick], fa.ravel()[pick]
            if ret[0] > best_run[0] or depth == self.horizon - 1:
                best_run = (float(ret[0]), int(first[0]))
        if best_goal[1] >= 0:
            return best_goal[1]
        if best_run[1] >= 0:
            return best_run[1]
        # every action ends the episode invalid at once: least bad one-step reward
        reward, _ = self.model.one_state_rewards(x, theta, omega, goal)
        return int(np.argmax(reward))
