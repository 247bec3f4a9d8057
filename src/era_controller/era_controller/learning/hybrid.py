"""The learned tracking controller: Wolpertinger over the hybrid action, and its artifact format.

The tracking task's action is a clutch action (one of 2^n) and a motor
command in [-1, 1] (:mod:`era_controller.tracking`). The actor maps the
state to a *proto-action* for the clutches and the motor command itself;
the ``k`` clutch actions nearest the proto-action (the ``torque`` scheme of
:mod:`.neighbours` by default: actions ordered by the spring torque they
give at mid travel) are each scored by the critic **with that motor
command**, and the best is taken (report section 3.3, with the motor beside
the proto-action as section 6 asks). With ``safe`` (the default) a
candidate that the plant model (one RK4 step, the load estimate) says
leaves the range on this step is passed over while any other stays in:
the one-step check the beam makes at its first depth, k plant steps a
decision.

Inputs to both networks: the tracking observation
(:class:`era_sim.layout.TrackingLayout`, scaled by the stored
``obs_offset``/``obs_scale``) and one more column, the load estimate of
:class:`era_controller.tracking.LoadObserver` over ``2 m g L`` (the load is
not in the observation; the beam planner, which this imitates, uses the same
estimate). So the controller has state, like ``beam``: one instance per
stream of consecutive states, ``reset()`` between batches; a state
republished unchanged gets the same answer.

Artifact format ``era-hybrid`` (in the one container of
:mod:`era_controller.artifacts`; importing this module needs no torch):

=================  ========================================================
k                  neighbours scored at run time, in [1, 2^n]
neighbours         ``integer`` | ``hamming`` | ``torque``
lookahead          the tracking observation's look-ahead it was made for
actor_sizes        ``[width + 1, hidden..., 2]`` (proto-action, motor)
critic_sizes       ``[width + 1 + n + 1, hidden..., 1]`` (state, clutch
                   bits, motor)
plant              :func:`era_sim.params.plant_fields` of the actuator it
                   was made for (losses, motor, tracking rules: the common
                   fingerprint covers the report's fields only); a load
                   for another plant is refused with the fields that differ
=================  ========================================================

Tensors (float32): ``actor.layers.{i}.weight/bias`` and
``critic.layers.{i}.weight/bias`` for those sizes. Trained by
:mod:`.track_distill` (``era distill-track``).
"""
from __future__ import annotations

from dataclasses import replace
from typing import Dict, Optional, Tuple

import numpy as np

from era_sim.layout import action_bits, bits_to_action, tracking_layout
from era_sim.params import plant_fields, with_plant
from era_sim.plant import Plant

from ..artifacts import ArtifactFormat, CheckpointError, check_int, register_format, show, write_artifact
from ..tracking import LoadObserver, TrackingController
from .checkpoint import check_wolpertinger_keys, layer_sizes, layers_of, mlp_shapes
from .neighbours import make_neighbours
from .policy import mlp_forward

__all__ = ["TrackLearned", "HYBRID", "FORMAT", "FORMAT_VERSION", "save_hybrid", "input_width", "sizes_of",
           "network_inputs", "critic_inputs",
           "plant_differences"]

FORMAT = "era-hybrid"
FORMAT_VERSION = 1
_KEYS = ("k", "neighbours", "lookahead", "actor_sizes", "critic_sizes", "plant")


def network_inputs(obs, load, obs_offset, obs_scale, load_limit: float) -> np.ndarray:
    """The networks' (B, width + 1) input: the scaled observation, then the load
    estimate over ``load_limit`` (2 m g L). The critic reads this, then the
    clutch bits (n), then the motor command (1): :func:`critic_inputs`."""
    return np.concatenate([(np.asarray(obs, np.float64) - obs_offset) / obs_scale,
                           (np.asarray(load, np.float64) / load_limit)[:, None]], axis=1)


def critic_inputs(s, bits, motor):
    """(B, k, width + 1 + n + 1) torch critic input of states ``s`` (B, width + 1),
    clutch bits (B, k, n) and motor commands (B,): the training side of the
    order :class:`TrackLearned` splits its first layer by."""
    import torch
    k = bits.shape[1]
    return torch.cat([s[:, None, :].expand(-1, k, -1), bits, motor[:, None, None].expand(-1, k, 1)], dim=2)


def input_width(n: int, lookahead: int) -> int:
    """Columns the networks read: the tracking observation and the load estimate."""
    return tracking_layout(n, lookahead).width + 1


class TrackLearned(TrackingController):
    """The numpy policy of an ``era-hybrid`` artifact (see the module doc)."""

    name = "learned"

    def __init__(self, params, actor_layers, critic_layers, obs_offset, obs_scale, neighbours: str = "torque",
                 k: Optional[int] = None, name: str = "learned", safe: bool = True) -> None:
        super().__init__(params)
        n, A = self.n, 1 << self.n
        self.k = A if k is None else int(k)
        if not 1 <= self.k <= A:
            raise ValueError(f"k must be in [1, 2^n = {A}], got {k}")
        self.scheme = make_neighbours(neighbours, n, self.k, params)
        self.actor = [(np.asarray(W, np.float64), np.asarray(b, np.float64)) for W, b in actor_layers]
        crit = [(np.asarray(W, np.float64), np.asarray(b, np.float64)) for W, b in critic_layers]
        self.obs_offset = np.asarray(obs_offset, np.float64)
        self.obs_scale = np.asarray(obs_scale, np.float64)
        w = self.layout.width + 1
        W0, self._b0 = crit[0]
        if W0.shape[1] != w + n + 1 or self.actor[0][0].shape[1] != w or self.actor[-1][0].shape[0] != 2:
            raise ValueError(f"network widths do not fit n={n}, look-ahead {self.layout.lookahead}")
        # the critic's first layer split by input: state (once per arm), bits (a table), motor
        self._w_state, self._w_motor = W0[:, :w], W0[:, w + n]
        self._h_bits = action_bits(n).astype(np.float64) @ W0[:, w:w + n].T         # (2^n, H)
        self._rest = crit[1:]
        self.name = name
        self.safe = bool(safe)
        self.load_observer = LoadObserver(
            params, Plant(with_plant(params, tracking=replace(params.plant.tracking, rk4_substeps=1))))
        self.reset()

    def reset(self) -> None:
        """Forget the load estimate (a new batch of episodes)."""
        self.load_observer.reset()

    def inputs(self, obs2: np.ndarray, load: np.ndarray) -> np.ndarray:
        """The networks' (B, width + 1) input (:func:`network_inputs`)."""
        return network_inputs(obs2, load, self.obs_offset, self.obs_scale, self.load_observer.limit)

    def scores(self, s: np.ndarray, cand: np.ndarray, motor: np.ndarray) -> np.ndarray:
        """(B, k) critic scores of the clutch actions ``cand`` (B, k), each with ``motor`` (B,)."""
        h = (s @ self._w_state.T + self._b0)[:, None, :] + self._h_bits[cand] + motor[:, None, None] * self._w_motor
        if not self._rest:
            return h[..., 0]
        B, k, H = h.shape       # 2-D for the matrix products (a 3-D matmul here is ~100x slower)
        return mlp_forward(np.maximum(h, 0.0).reshape(B * k, H), self._rest).reshape(B, k)

    def propose(self, obs2: np.ndarray, load: np.ndarray, k: Optional[int] = None):
        """The actor's answer for (B, width) observations with load estimates (B,):
        ``(s, motor, cand)``: the networks' input (B, width + 1), the motor
        command (B,) and the ``k`` (default :attr:`k`) clutch actions nearest
        the proto-action (B, k), nearest first."""
        s = self.inputs(obs2, load)
        out = mlp_forward(s, self.actor, out="tanh")
        return s, out[:, 1].copy(), self.scheme(self.scheme.denormalise(out[:, 0]), self.k if k is None else k)

    def act_batch(self, obs):
        obs2 = np.atleast_2d(np.asarray(obs, dtype=np.float64))
        again = self.load_observer.recall(obs2)
        if again is not None:
            return again
        f = self._split(obs2)
        load = self.load_observer.observe(f)
        s, motor, cand = self.propose(obs2, load)
        q = self.scores(s, cand, motor)
        B, k = cand.shape
        predicted = None
        if self.safe:
            rep = lambda v: np.repeat(v, k, axis=0)  # noqa: E731 - each state once per candidate
            res = self.load_observer.plant.step(
                rep(f.spring_displacement), rep(f.angle), rep(f.velocity), rep(bits_to_action(f.clutches > 0.5)),
                cand.ravel(), rep(motor), rep(load), books=False)
            out_of_range = res.outcome.reshape(B, k) != 0
            q = np.where(out_of_range & ~out_of_range.all(axis=1, keepdims=True), -np.inf, q)
        best = np.argmax(q, axis=1)
        actions = cand[np.arange(B), best]
        if self.safe:       # the chosen candidates' rows are the prediction the load observer needs
            row = np.arange(B) * k + best
            predicted = (res.theta[row], res.omega[row], res.x[row])
        self.load_observer.expect(f, actions, motor, load, obs=obs2, predicted=predicted)
        return actions, motor


# ---------------------------------------------------------------- the artifact format
def plant_differences(recorded: dict, params) -> list:
    """Dotted names of the plant fields (losses, motor, tracking) that differ from ``recorded``."""
    now = plant_fields(params)
    out = []

    def walk(a, b, where):
        if isinstance(a, dict) and isinstance(b, dict):
            for key in sorted(set(a) | set(b)):
                walk(a.get(key), b.get(key), f"{where}.{key}" if where else str(key))
        elif a != b:
            out.append(where or "plant")
    walk(recorded, now, "")
    return out


def _obs_width(meta: dict) -> int:
    n = check_int(meta, "n", lo=1, hi=16)
    look = check_int(meta, "lookahead", lo=1, hi=1000)
    plant = meta.get("plant")
    track = plant.get("tracking") if isinstance(plant, dict) else None
    if not isinstance(track, dict) or track.get("lookahead") != look:
        raise CheckpointError(f"metadata: lookahead {look} differs from the plant's tracking.lookahead "
                              f"{show(track.get('lookahead') if isinstance(track, dict) else None)}")
    return tracking_layout(n, look).width


def _validate(meta: dict) -> None:
    n = check_wolpertinger_keys(meta, _KEYS)
    w = _obs_width(meta) + 1
    a, c = layer_sizes(meta, "actor_sizes"), layer_sizes(meta, "critic_sizes")
    if a[0] != w or a[-1] != 2:
        raise CheckpointError(f"metadata: actor_sizes {a} must start with {w} (observation and load) and end with 2")
    if c[0] != w + n + 1 or c[-1] != 1:
        raise CheckpointError(f"metadata: critic_sizes {c} must start with {w + n + 1} (observation, load, "
                              f"clutch bits, motor) and end with 1")
    if not isinstance(meta["plant"], dict):
        raise CheckpointError("metadata: 'plant' must be an object (era_sim.params.plant_fields)")


def _build(meta, tensors, params, k: Optional[int] = None, name: Optional[str] = None, **_) -> TrackLearned:
    if params.plant.tracking is None:
        raise CheckpointError(f"{params.source}: no tracking section, so no tracking task for this artifact")
    diff = plant_differences(meta["plant"], params)
    if diff:
        raise CheckpointError(f"artifact was made for another plant; this one ({params.source}) differs in "
                              f"{', '.join(diff[:8])}{' ...' if len(diff) > 8 else ''}")
    kk = meta["k"] if k is None else k
    if isinstance(kk, bool) or not isinstance(kk, (int, np.integer)) or not 1 <= int(kk) <= (1 << params.n):
        raise CheckpointError(f"k must be an integer in [1, 2^n = {1 << params.n}], got {kk!r}")
    return TrackLearned(params, layers_of(tensors, "actor", meta["actor_sizes"]),
                        layers_of(tensors, "critic", meta["critic_sizes"]), meta["obs_offset"], meta["obs_scale"],
                        meta["neighbours"], int(kk), name=name or "learned")


HYBRID = register_format(ArtifactFormat(FORMAT, FORMAT_VERSION, _validate, lambda m: mlp_shapes(m), _build,
                                        obs_width=_obs_width, task="track"))


def save_hybrid(prefix, params, tensors: Dict[str, np.ndarray], actor_sizes, critic_sizes, obs_offset, obs_scale,
                k: int, neighbours: str, training_config: dict, evaluation: Optional[dict] = None,
                extra: Optional[dict] = None) -> str:
    """Write an ``era-hybrid`` artifact (``prefix`` or ``prefix/policy``); returns the prefix."""
    meta = {"k": int(k), "neighbours": neighbours, "lookahead": int(params.plant.tracking.lookahead),
            "actor_sizes": [int(s) for s in actor_sizes], "critic_sizes": [int(s) for s in critic_sizes],
            "plant": plant_fields(params)}
    if extra:
        meta["extra"] = extra
    return write_artifact(prefix, HYBRID, tensors, meta, params, obs_offset, obs_scale, training_config,
                          evaluation)


def sizes_of(n: int, lookahead: int, hidden) -> Tuple[list, list]:
    """(actor_sizes, critic_sizes) for hidden widths ``hidden``."""
    w = input_width(n, lookahead)
    return [w, *map(int, hidden), 2], [w + n + 1, *map(int, hidden), 1]
