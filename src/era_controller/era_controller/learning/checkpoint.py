"""The ``era-wolpertinger`` artifact format: DDPG + Wolpertinger networks.

Stored in the one artifact container (:mod:`era_controller.artifacts`: the
files, the common metadata, the checks, the loader); this module adds the
format's own keys, tensors and policy, and registers itself there.

Tensors (float32): ``actor.layers.{i}.weight`` ``(sizes[i+1], sizes[i])`` and
``actor.layers.{i}.bias`` ``(sizes[i+1],)`` for ``actor_sizes``, likewise
``critic.layers.*`` for ``critic_sizes`` (the state path) and
``critic.action_in.weight`` ``(critic_sizes[2], critic_action_dim)`` (the
action enters the second hidden layer). Nothing else.

Format keys
-----------
=================  ========================================================
k                  stored neighbour count, in [1, 2^n]
neighbours         ``integer`` | ``hamming`` | ``torque``
critic_action      ``scalar`` | ``scalar+bits`` | ``scalar+onehot``
actor_sizes        ``[width, hidden..., 1]`` (width: the observation's, era_sim.layout)
critic_sizes       ``[width, hidden..., 1]`` (>= 2 hidden layers)
critic_action_dim  d_a: 1 (scalar), 1+n (scalar+bits), 1+2^n (scalar+onehot)
=================  ========================================================

Importing this module needs no torch (only :func:`save_checkpoint` gets its
tensors from a torch agent).
"""
from __future__ import annotations

from typing import Dict, List, Optional, Tuple

from era_sim.layout import observation_width

from ..artifacts import (ArtifactFormat, CheckpointError, check_int, check_str, load_artifact_policy,
                         read_artifact, register_format, resolve_prefix, show, versions, write_artifact)

__all__ = ["CheckpointError", "FORMAT", "FORMAT_VERSION", "WOLPERTINGER", "save_checkpoint", "read_checkpoint",
           "load_checkpoint_policy", "resolve_prefix", "versions", "MAX_LAYER_WIDTH", "layer_sizes",
           "check_wolpertinger_keys",
           "layers_of", "mlp_shapes"]

FORMAT = "era-wolpertinger"
#: 2: the actuator block records every field (version 1: n, k, b, r only)
FORMAT_VERSION = 2
#: the widest layer a checkpoint may declare (today's widest is 1,024; the
#: n = 16 critic's input is 52 wide): a lying width cannot make a load
#: allocate gigabytes
MAX_LAYER_WIDTH = 1 << 16
#: how many layers (sizes entries) at most
MAX_LAYERS = 64
_KEYS = ("k", "neighbours", "critic_action", "actor_sizes", "critic_sizes", "critic_action_dim")


def layer_sizes(meta, key) -> List[int]:
    """``meta[key]``: a checked list of layer widths (2 to MAX_LAYERS integers in [1, MAX_LAYER_WIDTH])."""
    v = meta.get(key)
    if not isinstance(v, list) or not 2 <= len(v) <= MAX_LAYERS or any(
            isinstance(s, bool) or not isinstance(s, int) or not 1 <= s <= MAX_LAYER_WIDTH for s in v):
        raise CheckpointError(f"metadata: {key!r} must be a list of 2 to {MAX_LAYERS} integers in "
                              f"[1, {MAX_LAYER_WIDTH}], got {show(v)}")
    return v


def check_wolpertinger_keys(meta: dict, keys) -> int:
    """The keys a Wolpertinger format has in common: ``keys`` all present, n,
    k in [1, 2^n] and a known neighbour scheme. Returns n."""
    from .neighbours import SCHEMES

    missing = [k for k in keys if k not in meta]
    if missing:
        raise CheckpointError(f"metadata: missing key(s) {missing}")
    n = check_int(meta, "n", lo=1, hi=16)
    k = check_int(meta, "k")
    if not 1 <= k <= (1 << n):
        raise CheckpointError(f"metadata: k must be in [1, 2^n = {1 << n}], got {k}")
    check_str(meta, "neighbours", tuple(SCHEMES))
    return n


def _validate(meta: dict) -> None:
    n = check_wolpertinger_keys(meta, _KEYS)
    enc = check_str(meta, "critic_action", ("scalar", "scalar+bits", "scalar+onehot"))
    obs_dim = observation_width(n)
    d_a = {"scalar": 1, "scalar+bits": 1 + n, "scalar+onehot": 1 + (1 << n)}[enc]
    a_sizes = layer_sizes(meta, "actor_sizes")
    c_sizes = layer_sizes(meta, "critic_sizes")
    if a_sizes[0] != obs_dim or a_sizes[-1] != 1:
        raise CheckpointError(f"metadata: actor_sizes {a_sizes} must start with the observation width "
                              f"{obs_dim} (n={n}) and end with 1")
    if c_sizes[0] != obs_dim or c_sizes[-1] != 1 or len(c_sizes) < 4:
        raise CheckpointError(f"metadata: critic_sizes {c_sizes} must start with the observation width "
                              f"{obs_dim} (n={n}), have >= 2 hidden layers and end with 1")
    cad = check_int(meta, "critic_action_dim")
    if cad != d_a:
        raise CheckpointError(f"metadata: critic_action_dim {cad} does not match critic_action "
                              f"{enc!r} for n={n} (expected {d_a})")
    ev = meta.get("evaluation")
    if isinstance(ev, dict) and "k" in ev:
        check_int(ev, "k", "metadata.evaluation")


def mlp_shapes(meta, nets=("actor", "critic")) -> Dict[str, Tuple[int, ...]]:
    """Tensor name -> shape of the MLPs ``nets`` (widths ``meta[f"{net}_sizes"]``)."""
    out = {}
    for net in nets:
        s = meta[f"{net}_sizes"]
        for i in range(len(s) - 1):
            out[f"{net}.layers.{i}.weight"] = (s[i + 1], s[i])
            out[f"{net}.layers.{i}.bias"] = (s[i + 1],)
    return out


def _shapes(meta) -> Dict[str, Tuple[int, ...]]:
    out = mlp_shapes(meta)
    out["critic.action_in.weight"] = (meta["critic_sizes"][2], meta["critic_action_dim"])
    return out


def layers_of(tensors, net, sizes):
    """[(W, b), ...] of the MLP ``net`` (tensors ``net.layers.{i}.weight/bias``) with widths ``sizes``."""
    return [(tensors[f"{net}.layers.{i}.weight"], tensors[f"{net}.layers.{i}.bias"])
            for i in range(len(sizes) - 1)]


def _build(meta, tensors, params, k: Optional[int] = None, name: Optional[str] = None, **_):
    """A greedy :class:`~era_controller.learning.policy.WolpertingerPolicy`
    scoring ``k`` neighbours (default: the stored k)."""
    import numpy as np

    from .policy import WolpertingerPolicy

    cn = meta["n"]
    kk = meta["k"] if k is None else k
    if isinstance(kk, bool) or not isinstance(kk, (int, np.integer)) or not 1 <= int(kk) <= (1 << cn):
        raise CheckpointError(f"k must be an integer in [1, 2^n = {1 << cn}], got {kk!r}")
    return WolpertingerPolicy(params, layers_of(tensors, "actor", meta["actor_sizes"]),
                              layers_of(tensors, "critic", meta["critic_sizes"]),
                              tensors["critic.action_in.weight"],
                              meta["obs_offset"], meta["obs_scale"], meta["neighbours"], int(kk),
                              meta["critic_action"], name=name or "wolpertinger")


WOLPERTINGER = register_format(ArtifactFormat(FORMAT, FORMAT_VERSION, _validate, _shapes, _build))


def save_checkpoint(prefix, agent, evaluation: Optional[dict] = None, extra: Optional[dict] = None) -> str:
    """Write the artifact of a :class:`WolpertingerAgent` (``prefix``, or ``prefix/policy``
    for a directory). ``evaluation``: the greedy score dict to record. Returns the prefix."""
    cfg = agent.cfg
    width = len(agent.obs_offset)
    meta = {"k": int(cfg.k), "neighbours": cfg.neighbours, "critic_action": cfg.critic_action,
            "actor_sizes": [width, *[int(h) for h in cfg.actor_hidden], 1],
            "critic_sizes": [width, *[int(h) for h in cfg.critic_hidden], 1],
            "critic_action_dim": int(agent.act_dim)}
    if extra:
        meta["extra"] = extra
    tensors = {name: t.numpy() if hasattr(t, "numpy") else t for name, t in agent.tensors().items()}
    return write_artifact(prefix, WOLPERTINGER, tensors, meta, agent.params, agent.obs_offset, agent.obs_scale,
                          cfg.to_dict(), evaluation)


def read_checkpoint(path) -> Tuple[dict, dict]:
    """Validated ``(metadata, {name: float32 array})`` of an ``era-wolpertinger`` artifact."""
    return read_artifact(path, expect_format=FORMAT)


def load_checkpoint_policy(path, n: Optional[int] = None, k: Optional[int] = None,
                           params_file=None, name: Optional[str] = None):
    """The greedy policy of an ``era-wolpertinger`` artifact (see
    :func:`era_controller.artifacts.load_artifact_policy`)."""
    return load_artifact_policy(path, n=n, params_file=params_file, expect_format=FORMAT, k=k, name=name)
