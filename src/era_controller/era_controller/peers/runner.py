"""Training scaffolding shared by the peer methods: config, nets, replay, eval tracker."""
from __future__ import annotations

import csv
import json
import os
import time
from dataclasses import asdict, dataclass, field
from typing import Dict, List, Optional

import numpy as np
import torch
import torch.nn as nn

from era_sim.params import load_params

from .common import PeerPolicy, evaluate_numpy_policy, observation_scaling_np, save_peer
from ..artifacts import versions
from ..learning.agent import MLP

__all__ = ["PeerConfig", "MLP", "Replay", "Tracker", "linear"]


@dataclass
class PeerConfig:
    method: str = "dqn"
    n: int = 5
    steps: int = 300_000            # environment control steps (all arms together)
    seed: int = 0
    num_envs: int = 32
    gamma: float = 0.99
    reward_scale: float = 0.01      # rewards are multiplied by this for learning only
    lr: float = 5e-4
    hidden: List[int] = field(default_factory=lambda: [256, 256])
    batch_size: int = 256
    # value methods (dqn, bdq)
    buffer_size: int = 300_000
    learning_starts: int = 5_000
    updates_per_vector_step: int = 1
    eps_start: float = 1.0
    eps_end: float = 0.02
    eps_fraction: float = 0.3       # of the step budget
    tau: float = 0.005              # polyak target update per gradient step
    huber: bool = True
    grad_clip: float = 10.0
    branch_hidden: int = 128        # bdq
    value_hidden: int = 128         # bdq
    # ppo
    rollout: int = 128
    epochs: int = 4
    minibatch: int = 1024
    clip: float = 0.2
    gae_lambda: float = 0.95
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    lr_decay: bool = True
    # evaluation / limits
    eval_every: int = 25_000
    eval_episodes: int = 100
    eval_seed: int = 0
    max_wall_s: float = 480.0
    threads: int = 1

    def to_dict(self) -> dict:
        return asdict(self)


def linear(start: float, end: float, frac: float) -> float:
    return start + (end - start) * min(1.0, max(0.0, frac))


def tensors_np(module: nn.Module, prefix: str) -> Dict[str, np.ndarray]:
    return {f"{prefix}.{k}": v.detach().cpu().numpy().astype(np.float32)
            for k, v in module.state_dict().items()}


class Replay:
    """Circular replay of scaled observations (float32)."""

    def __init__(self, cap: int, obs_dim: int, act_dim: int, rng: np.random.Generator):
        self.cap, self.i, self.size = int(cap), 0, 0
        self.o = np.zeros((cap, obs_dim), np.float32)
        self.o2 = np.zeros((cap, obs_dim), np.float32)
        self.a = np.zeros((cap, act_dim), np.int64)
        self.r = np.zeros(cap, np.float32)
        self.d = np.zeros(cap, np.float32)
        self.rng = rng

    def add(self, o, a, r, o2, d):
        B = o.shape[0]
        idx = (self.i + np.arange(B)) % self.cap
        self.o[idx], self.a[idx], self.r[idx], self.o2[idx], self.d[idx] = o, a.reshape(B, -1), r, o2, d
        self.i = (self.i + B) % self.cap
        self.size = min(self.cap, self.size + B)

    def sample(self, bs: int):
        j = self.rng.integers(0, self.size, size=bs)
        return (torch.from_numpy(self.o[j]), torch.from_numpy(self.a[j]), torch.from_numpy(self.r[j]),
                torch.from_numpy(self.o2[j]), torch.from_numpy(self.d[j]))


class Tracker:
    """Evaluates on the report protocol, keeps the best checkpoint, writes logs/summary."""

    def __init__(self, cfg: PeerConfig, out_dir: str, sizes: dict, log=print):
        self.cfg, self.out, self.sizes, self.log = cfg, out_dir, sizes, log
        os.makedirs(out_dir, exist_ok=True)
        self.params = load_params(cfg.n)
        self.offset, self.scale = observation_scaling_np(self.params)
        self.t0 = time.time()
        self.best = -float("inf")
        self.best_eval: Optional[dict] = None
        self.best_step = 0
        self.history: List[dict] = []
        self.next_eval = cfg.eval_every
        with open(os.path.join(out_dir, "config.json"), "w", encoding="utf-8") as fh:
            json.dump({"config": cfg.to_dict(), "versions": versions(), "sizes": sizes,
                       "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}, fh, indent=2)
        self._csv = open(os.path.join(out_dir, "evals.csv"), "w", newline="", encoding="utf-8")
        self._wr = csv.writer(self._csv)
        self._wr.writerow(["env_steps", "wall_s", "mean_return", "success_rate", "train_avg_return", "extra"])

    def scale_obs(self, obs: np.ndarray) -> np.ndarray:
        return ((obs - self.offset) / self.scale).astype(np.float32)

    def policy(self, tensors) -> PeerPolicy:
        return PeerPolicy(self.params, self.cfg.method, self.sizes, tensors, self.offset, self.scale)

    def wall(self) -> float:
        return time.time() - self.t0

    def out_of_time(self) -> bool:
        return self.wall() > self.cfg.max_wall_s

    def maybe_eval(self, env_steps: int, tensors_fn, train_returns: List[float], extra: str = "",
                   force: bool = False) -> None:
        if not force and env_steps < self.next_eval:
            return
        while self.next_eval <= env_steps:
            self.next_eval += self.cfg.eval_every
        tensors = tensors_fn()
        ev = evaluate_numpy_policy(self.policy(tensors), self.cfg.eval_episodes, self.cfg.eval_seed)
        ev["env_steps"] = int(env_steps)
        tr = float(np.mean(train_returns[-200:])) if train_returns else float("nan")
        self.history.append({"env_steps": int(env_steps), "wall_s": round(self.wall(), 2),
                             "mean_return": ev["mean_return"], "success_rate": ev["success_rate"]})
        self._wr.writerow([env_steps, f"{self.wall():.1f}", f"{ev['mean_return']:.3f}",
                           f"{ev['success_rate']:.3f}", f"{tr:.3f}", extra])
        self._csv.flush()
        if ev["mean_return"] > self.best:
            self.best, self.best_eval, self.best_step = ev["mean_return"], ev, int(env_steps)
            save_peer(os.path.join(self.out, "best"), self.cfg.method, self.params, self.sizes, tensors,
                      self.offset, self.scale, self.cfg.to_dict(), ev)
        self.log(f"[{self.cfg.method} n={self.cfg.n}] steps={env_steps} wall={self.wall():.0f}s "
                 f"test={ev['mean_return']:.2f} succ={ev['success_rate']:.2f} train_avg={tr:.1f} "
                 f"best={self.best:.2f} {extra}")

    def finish(self, env_steps: int, tensors_fn, train_returns, updates: int) -> dict:
        if not self.history or self.history[-1]["env_steps"] != int(env_steps):
            self.maybe_eval(env_steps, tensors_fn, train_returns, force=True)
        tensors = tensors_fn()
        save_peer(os.path.join(self.out, "last"), self.cfg.method, self.params, self.sizes, tensors,
                  self.offset, self.scale, self.cfg.to_dict(), self.history[-1] if self.history else None)
        summary = {"method": self.cfg.method, "n": self.cfg.n, "seed": self.cfg.seed,
                   "env_steps": int(env_steps), "budget_steps": int(self.cfg.steps),
                   "hit_wall_limit": env_steps < self.cfg.steps, "updates": int(updates),
                   "wall_s": self.wall(), "best_mean_return": self.best, "best_env_steps": self.best_step,
                   "best_eval": self.best_eval, "history": self.history,
                   "train_episodes": len(train_returns)}
        with open(os.path.join(self.out, "summary.json"), "w", encoding="utf-8") as fh:
            json.dump(summary, fh, indent=2)
        self._csv.close()
        return summary
