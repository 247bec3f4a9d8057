"""Shared pieces of the peer baselines: batched arms, evaluation, checkpoints, policy.

Batched arms
------------
The peers step their arms through the one batched rollout,
:class:`era_sim.rollout.BatchedArms` with ``restart=True``: each finished arm
restarts from a fresh training start (one generator seeded from the run
seed); a step gives the *terminal* observation of finished arms (so TD
targets / GAE can bootstrap truncated episodes from it) and the fresh start
separately. ``terminated`` = GOAL / ANGLE / SPRING end (no bootstrap);
``truncated`` = the 100-step limit (bootstrap). :func:`bench_envs` measures it
against :class:`era_sim.env.ERAVectorEnv`.

Checkpoints
-----------
The ``era-peer`` format of the one artifact container
(:mod:`era_controller.artifacts`: files, common metadata, checks, loader),
``format_version`` 2. Its own keys: ``method`` in ``dqn | bdq | ppo`` and
``sizes`` (method-specific layer sizes from which the exact tensor names and
shapes are derived, :func:`expected_shapes`).

Policy
------
:class:`PeerPolicy` runs the loaded weights in numpy float64 (no torch at
act time): DQN ``argmax_a Q``, BDQ per-branch argmax composed as
``sum_i bit_i << i``, PPO the mode of the factorised Bernoulli (bit i = 1 iff
logit_i > 0).  Specs: ``peer:<path>`` or ``peer:<method>:<path>`` (the
``era_controller.policy_specs`` entry point :func:`resolve_peer_spec`); a plain
artifact path loads a peer policy too.
"""
from __future__ import annotations

import time
from typing import Dict, List, Optional, Tuple

import numpy as np

from era_sim.layout import bits_to_action, observation_width
from era_sim.model import ERAModel
from era_sim.params import load_params

from ..artifacts import (ArtifactFormat, CheckpointError, load_artifact_policy, read_artifact, register_format,
                         show, write_artifact)
from ..learning.checkpoint import MAX_LAYER_WIDTH, MAX_LAYERS
from ..learning.policy import mlp_forward
from ..learning.scaling import observation_scaling as observation_scaling_np
from ..policies.base import Policy

__all__ = ["bench_envs", "evaluate_numpy_policy", "save_peer", "read_peer",
           "load_peer_policy", "PeerPolicy", "expected_shapes",
           "FORMAT", "METHODS", "resolve_peer_spec", "observation_scaling_np", "latency_p50"]

FORMAT = "era-peer"
#: 2: the actuator block records every field (version 1: n, k, b, r only)
FORMAT_VERSION = 2
METHODS = ("dqn", "bdq", "ppo")


def bench_envs(n: int = 5, num_envs: int = 64, steps: int = 300, seed: int = 0) -> dict:
    """Env-steps per second of :class:`era_sim.rollout.BatchedArms` vs :class:`ERAVectorEnv` (random actions)."""
    from era_sim.env import ERAVectorEnv
    from era_sim.rollout import BatchedArms
    p = load_params(n)
    rng = np.random.default_rng(seed)
    acts = rng.integers(0, 1 << n, size=(steps, num_envs))
    arms = BatchedArms(p, num_envs, seed=seed, restart=True)
    t = time.perf_counter()
    for a in acts:
        arms.step(a)
    t_arms = time.perf_counter() - t
    env = ERAVectorEnv(num_envs=num_envs, n=n)
    env.reset(seed=seed)
    t = time.perf_counter()
    for a in acts:
        env.step(a)
    t_vec = time.perf_counter() - t
    tot = steps * num_envs
    return {"n": n, "num_envs": num_envs, "batched_model_steps_per_s": tot / t_arms,
            "era_vector_env_steps_per_s": tot / t_vec}


# ----------------------------------------------------------------------
# numpy networks (what a loaded checkpoint runs; the MLP is learning.policy's)
# ----------------------------------------------------------------------
def _layer_names(prefix: str, sizes: List[int]) -> Dict[str, Tuple[int, ...]]:
    out = {}
    for i in range(len(sizes) - 1):
        out[f"{prefix}.layers.{i}.weight"] = (sizes[i + 1], sizes[i])
        out[f"{prefix}.layers.{i}.bias"] = (sizes[i + 1],)
    return out


def expected_shapes(method: str, n: int, sizes: dict) -> Dict[str, Tuple[int, ...]]:
    """Exact tensor names/shapes a checkpoint of ``method`` must hold."""
    obs = observation_width(n)
    if method == "dqn":
        q = sizes["q"]
        if q[0] != obs or q[-1] != (1 << n):
            raise CheckpointError(f"metadata: dqn sizes.q {q} must start with {obs} and end with 2^n={1 << n}")
        return _layer_names("q", q)
    if method == "bdq":
        t, v, hb = sizes["torso"], sizes["value"], sizes["branch_hidden"]
        if t[0] != obs:
            raise CheckpointError(f"metadata: bdq sizes.torso {t} must start with {obs}")
        if v[0] != t[-1] or v[-1] != 1:
            raise CheckpointError(f"metadata: bdq sizes.value {v} must go from {t[-1]} to 1")
        out = _layer_names("torso", t)
        out.update(_layer_names("value", v))
        out.update({"branch.hidden.weight": (n, hb, t[-1]), "branch.hidden.bias": (n, hb),
                    "branch.out.weight": (n, 2, hb), "branch.out.bias": (n, 2)})
        return out
    if method == "ppo":
        a, c = sizes["actor"], sizes["critic"]
        if a[0] != obs or a[-1] != n:
            raise CheckpointError(f"metadata: ppo sizes.actor {a} must start with {obs} and end with n={n}")
        if c[0] != obs or c[-1] != 1:
            raise CheckpointError(f"metadata: ppo sizes.critic {c} must start with {obs} and end with 1")
        out = _layer_names("actor", a)
        out.update(_layer_names("critic", c))
        return out
    raise CheckpointError(f"metadata: method must be one of {list(METHODS)}, got {method!r}")


class PeerPolicy(Policy):
    """Greedy policy of a peer checkpoint, numpy float64."""

    def __init__(self, params, method: str, sizes: dict, tensors: Dict[str, np.ndarray],
                 obs_offset, obs_scale, name: Optional[str] = None):
        super().__init__(params=params)
        self.method = method
        self.name = name or f"peer-{method}"
        self.sizes = sizes
        self.obs_offset = np.asarray(obs_offset, dtype=np.float64)
        self.obs_scale = np.asarray(obs_scale, dtype=np.float64)
        T = {k: np.asarray(v, dtype=np.float64) for k, v in tensors.items()}

        def layers(prefix, sz):
            return [(T[f"{prefix}.layers.{i}.weight"], T[f"{prefix}.layers.{i}.bias"])
                    for i in range(len(sz) - 1)]
        if method == "dqn":
            self._q = layers("q", sizes["q"])
        elif method == "bdq":
            self._torso = layers("torso", sizes["torso"])
            self._value = layers("value", sizes["value"])
            self._bh_w, self._bh_b = T["branch.hidden.weight"], T["branch.hidden.bias"]
            self._bo_w, self._bo_b = T["branch.out.weight"], T["branch.out.bias"]
        elif method == "ppo":
            self._actor = layers("actor", sizes["actor"])
        else:
            raise CheckpointError(f"unknown method {method!r}")

    def scores(self, obs: np.ndarray) -> np.ndarray:
        """DQN: Q (B, 2^n); BDQ: per-branch Q (B, n, 2); PPO: logits (B, n)."""
        z = (obs - self.obs_offset) / self.obs_scale
        if self.method == "dqn":
            return mlp_forward(z, self._q)
        if self.method == "bdq":
            h = np.maximum(mlp_forward(z, self._torso), 0.0)
            v = mlp_forward(h, self._value)                                       # (B, 1)
            nb, k, H = self._bh_w.shape
            hb = np.maximum((h @ self._bh_w.reshape(nb * k, H).T).reshape(-1, nb, k) + self._bh_b, 0.0)
            adv = np.matmul(hb.transpose(1, 0, 2), self._bo_w.transpose(0, 2, 1)).transpose(1, 0, 2) \
                + self._bo_b                                                  # (B, n, 2)
            return v[:, :, None] + adv - adv.mean(axis=2, keepdims=True)
        return mlp_forward(z, self._actor)

    def act_batch(self, obs) -> np.ndarray:
        obs = self._check_batch(obs)
        s = self.scores(obs)
        if self.method == "dqn":
            return np.argmax(s, axis=1).astype(np.int64)
        if self.method == "bdq":
            return bits_to_action(np.argmax(s, axis=2))
        return bits_to_action(s > 0.0)


# ----------------------------------------------------------------------
# the era-peer artifact format
# ----------------------------------------------------------------------
def _posint_list(v, key) -> List[int]:
    if not isinstance(v, list) or not 2 <= len(v) <= MAX_LAYERS or any(
            isinstance(s, bool) or not isinstance(s, int) or not 1 <= s <= MAX_LAYER_WIDTH for s in v):
        raise CheckpointError(f"metadata: sizes.{key} must be a list of 2 to {MAX_LAYERS} integers in "
                              f"[1, {MAX_LAYER_WIDTH}], got {show(v)}")
    return v


def _validate(meta: dict) -> None:
    for key in ("method", "sizes"):
        if key not in meta:
            raise CheckpointError(f"metadata: missing key(s) {[key]}")
    if meta["method"] not in METHODS:
        raise CheckpointError(f"metadata: method must be one of {list(METHODS)}, got {show(meta['method'])}")
    sz = meta["sizes"]
    if not isinstance(sz, dict):
        raise CheckpointError("metadata: 'sizes' must be an object")
    keys = {"dqn": ("q",), "bdq": ("torso", "value"), "ppo": ("actor", "critic")}[meta["method"]]
    for k in keys:
        _posint_list(sz.get(k), k)
    if meta["method"] == "bdq":
        hb = sz.get("branch_hidden")
        if isinstance(hb, bool) or not isinstance(hb, int) or not 1 <= hb <= MAX_LAYER_WIDTH:
            raise CheckpointError(f"metadata: sizes.branch_hidden must be an integer in [1, {MAX_LAYER_WIDTH}], "
                                  f"got {show(hb)}")
    expected_shapes(meta["method"], meta["n"], sz)


def _build(meta, tensors, params, method: Optional[str] = None, name: Optional[str] = None, **_):
    if method is not None and method != meta["method"]:
        raise CheckpointError(f"checkpoint holds a {meta['method']!r} policy, {method!r} was asked for")
    return PeerPolicy(params, meta["method"], meta["sizes"], tensors, meta["obs_offset"],
                      meta["obs_scale"], name=name or f"peer-{meta['method']}")


PEER = register_format(ArtifactFormat(FORMAT, FORMAT_VERSION, _validate,
                                      lambda meta: expected_shapes(meta["method"], meta["n"], meta["sizes"]),
                                      _build))


def save_peer(prefix: str, method: str, params, sizes: dict, tensors: Dict[str, np.ndarray],
              obs_offset, obs_scale, training_config: dict, evaluation: Optional[dict]) -> str:
    """Write a peer policy as an ``era-peer`` artifact; returns the prefix."""
    return write_artifact(prefix, PEER, tensors, {"method": method, "sizes": sizes}, params, obs_offset,
                          obs_scale, training_config, evaluation)


def read_peer(path) -> Tuple[dict, Dict[str, np.ndarray]]:
    """Validated ``(metadata, tensors)`` of a peer artifact; raises :class:`CheckpointError`."""
    return read_artifact(path, expect_format=FORMAT)


def load_peer_policy(path, n: Optional[int] = None, method: Optional[str] = None,
                     params_file=None, name: Optional[str] = None) -> PeerPolicy:
    """:class:`PeerPolicy` from an artifact; refuses another n, method or actuator."""
    return load_artifact_policy(path, n=n, params_file=params_file, expect_format=FORMAT, method=method,
                                name=name)


def resolve_peer_spec(spec: str, n: int = 5, params_file=None, **kw):
    """``peer:<path>`` / ``peer:<method>:<path>`` (an ``era_controller.policy_specs``
    entry point); ``None`` for other specs."""
    s = spec.strip()
    if not s.lower().startswith("peer:"):
        return None
    rest = s[5:]
    method = None
    head = rest.split(":", 1)
    if len(head) == 2 and head[0].lower() in METHODS:
        method, rest = head[0].lower(), head[1]
    return load_peer_policy(rest, n=n, method=method, params_file=params_file)


resolve_peer_spec.spec_forms = ("peer:[<method>:]<path>",)


# ----------------------------------------------------------------------
def evaluate_numpy_policy(policy: Policy, episodes: int = 100, seed: int = 0) -> dict:
    from ..evaluate import evaluate_policy
    r = evaluate_policy(policy, episodes=episodes, seed=seed, params=policy.params)
    return {"episodes": r.episodes, "seed": r.seed, "mean_return": r.mean_return, "stderr": r.stderr,
            "success_rate": r.success_rate, "mean_steps": r.mean_steps, "outcomes": r.outcomes,
            "protocol": "era_controller.evaluate.evaluate_policy (report_test_starts, clutches zero)"}


def latency_p50(policy: Policy, reps: int = 300, seed: int = 0) -> float:
    """Median seconds of one single-observation ``act()`` over report-start observations."""
    from era_sim.model import report_test_starts
    p = policy.params
    th, om, g = report_test_starts(100, seed, p)
    m = ERAModel(p)
    obs = m.observation(np.zeros((100, p.n)), -np.asarray(p.r)[None, :] * th[:, None], th, om, g)
    for i in range(20):
        policy.act(obs[i % 100])
    ts = []
    for i in range(reps):
        o = obs[i % 100]
        t = time.perf_counter()
        policy.act(o)
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))
