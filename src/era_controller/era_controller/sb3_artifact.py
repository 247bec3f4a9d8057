"""The ``era-sb3`` artifact format: a Stable-Baselines3 DQN or PPO policy as numpy.

An MLP from the observation to one score per clutch action (DQN: the Q
values; PPO: the action logits of its Discrete(2^n) head), with the
activation SB3 used (``relu``: DQN's default; ``tanh``: PPO's); the policy
takes the argmax, as SB3's ``predict(obs, deterministic=True)`` does.
Written by ``era import-sb3`` (:func:`era_controller.sb3.import_sb3`, the one
step that unpickles SB3's zip); read here with numpy only, so loading one
(``era eval``, policy_node, the peers table) never imports SB3 or unpickles.
"""

from __future__ import annotations

from typing import Dict, List, Optional, Tuple

import numpy as np

from era_sim.layout import observation_width

from .artifacts import ArtifactFormat, CheckpointError, register_format, show, write_artifact
from .learning.checkpoint import MAX_LAYER_WIDTH, MAX_LAYERS
from .policies.base import Policy

FORMAT = "era-sb3"
FORMAT_VERSION = 1
ALGOS = ("dqn", "ppo")
ACTIVATIONS = ("relu", "tanh")


def layer_shapes(sizes: List[int]) -> Dict[str, Tuple[int, ...]]:
    return {**{f"net.layers.{i}.weight": (sizes[i + 1], sizes[i]) for i in range(len(sizes) - 1)},
            **{f"net.layers.{i}.bias": (sizes[i + 1],) for i in range(len(sizes) - 1)}}


def _validate(meta: dict) -> None:
    for key in ("algo", "activation", "sizes"):
        if key not in meta:
            raise CheckpointError(f"metadata: missing key(s) {[key]}")
    if meta["algo"] not in ALGOS:
        raise CheckpointError(f"metadata: algo must be one of {list(ALGOS)}, got {show(meta['algo'])}")
    if meta["activation"] not in ACTIVATIONS:
        raise CheckpointError(f"metadata: activation must be one of {list(ACTIVATIONS)}, "
                              f"got {show(meta['activation'])}")
    sz = meta["sizes"]
    if not isinstance(sz, list) or not 2 <= len(sz) <= MAX_LAYERS or any(
            isinstance(s, bool) or not isinstance(s, int) or not 1 <= s <= MAX_LAYER_WIDTH for s in sz):
        raise CheckpointError(f"metadata: sizes must be a list of 2 to {MAX_LAYERS} integers in "
                              f"[1, {MAX_LAYER_WIDTH}], got {show(sz)}")
    n = meta["n"]
    if sz[0] != observation_width(n) or sz[-1] != 1 << n:
        raise CheckpointError(f"metadata: sizes {sz} must start with the observation width "
                              f"{observation_width(n)} and end with 2^n = {1 << n}")


class SB3Policy(Policy):
    """The greedy action of an imported SB3 network, numpy float64."""

    def __init__(self, params, algo: str, activation: str, sizes: List[int], tensors: Dict[str, np.ndarray],
                 name: Optional[str] = None):
        super().__init__(params=params)
        self.algo, self.activation = algo, activation
        self.name = name or f"sb3-{algo}"
        T = {k: np.asarray(v, dtype=np.float64) for k, v in tensors.items()}
        self._layers = [(T[f"net.layers.{i}.weight"], T[f"net.layers.{i}.bias"]) for i in range(len(sizes) - 1)]

    def scores(self, obs: np.ndarray) -> np.ndarray:
        """(B, 2^n): DQN's Q values or PPO's logits."""
        h = np.asarray(obs, dtype=np.float64)
        for j, (W, b) in enumerate(self._layers):
            h = h @ W.T + b
            if j < len(self._layers) - 1:
                h = np.maximum(h, 0.0) if self.activation == "relu" else np.tanh(h)
        return h

    def act_batch(self, obs) -> np.ndarray:
        return np.argmax(self.scores(self._check_batch(obs)), axis=1).astype(np.int64)


def _build(meta, tensors, params, name: Optional[str] = None, **_):
    return SB3Policy(params, meta["algo"], meta["activation"], meta["sizes"], tensors, name=name)


SB3_FORMAT = register_format(ArtifactFormat(FORMAT, FORMAT_VERSION, _validate,
                                            lambda meta: layer_shapes(meta["sizes"]), _build))


def save_sb3_artifact(prefix, params, algo: str, activation: str, layers: List[Tuple[np.ndarray, np.ndarray]],
                      training_config: dict) -> str:
    """Write ``layers`` [(W (out, in), b (out,)), ...] as an ``era-sb3`` artifact."""
    sizes = [int(layers[0][0].shape[1])] + [int(W.shape[0]) for W, _ in layers]
    tensors = {}
    for i, (W, b) in enumerate(layers):
        tensors[f"net.layers.{i}.weight"], tensors[f"net.layers.{i}.bias"] = W, b
    width = observation_width(params.n)
    return write_artifact(prefix, SB3_FORMAT, tensors, {"algo": algo, "activation": activation, "sizes": sizes},
                          params, np.zeros(width), np.ones(width), training_config, None)
