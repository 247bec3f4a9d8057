"""Training loop of the Wolpertinger agent and the ``era train`` subcommand.

    era train --n 5 --k 3 --neighbours integer --episodes 2000 --seed 0 --out runs/n5_k3

``num_envs`` arms are stepped together through :class:`era_sim.model.ERAModel`
(one batched actor/critic pass per step for all arms); each finished arm is
logged as one episode and restarted from a fresh training start
(:func:`era_sim.model.training_start`, one generator seeded from the config).

Outputs in ``out_dir``:

* ``config.json`` -- full :class:`WolpertingerConfig`, versions, start time
* ``episodes.csv`` -- one row per episode: ``episode, return, steps, outcome,
  avg64, eval, wall_s`` (``eval`` only on rows where an evaluation ran)
* ``best.{safetensors,json}`` -- checkpoint with the best evaluation so far
* ``last.{safetensors,json}`` -- the final weights
* ``summary.json`` -- best score, episodes, env steps, updates, wall time

Evaluation: every ``eval_every`` episodes, the noise-free policy (numpy
float64, exactly what a loaded checkpoint runs) on
``report_test_starts(eval_episodes, eval_seed)`` through
:func:`era_controller.evaluate.evaluate_policy` (clutches zero).  Early stop
when the score reaches ``target_score`` or has not improved for ``patience``
evaluations, or after ``max_wall_s``.

Runs behind the shipped checkpoints (2-core machine shared with other jobs,
one torch thread; scores on ``report_test_starts(100, 0)``)::

    era train --n 3 --k 4 --episodes 10000 --target-score 99.0 --max-wall-s 360 --out runs/n3
        best 98.702 at episode 740 (111 s wall), 100/100 goals, mean 14.7 steps
    era table1 --n 5 --k 3 --budget-s 5=360 --out runs/table1
        (= era train --n 5 --k 3 --episodes 1000000 --max-wall-s 360 --out runs/table1/n5_k3)
        best 98.920 at episode 740 (241 s wall), 100/100 goals, mean 14.1 steps
        (replaced the earlier k=8 checkpoint, 97.13 at episode 1800)

Neither reaches 99.0: with every episode locked at the goal the
n=3 agent still pays ~1.3 of tracking penalty per episode (the mean squared
start error (goal - theta0)^2 on these 100 starts is 0.42, and the arm starts
nearly at rest, so the first steps alone cost a good part of the 1.0 budget),
and so does n=5 (~1.1 per episode at 14 steps).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
from collections import deque

import numpy as np
import torch

from era_sim.model import ERAModel, Outcome
from era_sim.rollout import BatchedArms

from ..argtypes import ArgumentParser, checked_bool
from .agent import WolpertingerAgent, WolpertingerConfig
from .checkpoint import save_checkpoint, versions

__all__ = ["train", "add_train_parser", "add_parser", "run_train", "evaluate_agent"]


def evaluate_agent(agent: WolpertingerAgent, episodes: int, seed: int) -> dict:
    from ..evaluate import evaluate_policy
    pol = agent.greedy_policy()
    r = evaluate_policy(pol, episodes=episodes, seed=seed, params=agent.params,
                        max_episode_steps=agent.cfg.max_episode_steps)
    return {"episodes": r.episodes, "seed": r.seed, "k": agent.cfg.k,
            "mean_return": r.mean_return, "stderr": r.stderr, "success_rate": r.success_rate,
            "mean_steps": r.mean_steps, "outcomes": r.outcomes,
            "protocol": "era_controller.evaluate.evaluate_policy (report_test_starts, clutches zero)"}


def _noise(cfg: WolpertingerConfig, episode: int) -> float:
    f = min(1.0, episode / max(1, cfg.noise_decay_episodes))
    return cfg.noise_start + (cfg.noise_end - cfg.noise_start) * f


def train(config: WolpertingerConfig, out_dir: str, progress: bool = True, threads: int = 1,
          log=None) -> dict:
    """Train, writing logs and checkpoints to ``out_dir``; returns the summary dict."""
    cfg = config
    torch.set_num_threads(int(threads))
    os.makedirs(out_dir, exist_ok=True)
    t0 = time.time()
    agent = WolpertingerAgent(cfg)
    p = agent.params
    model = ERAModel(p)
    T = int(cfg.max_episode_steps or p.max_episode_steps)
    with open(os.path.join(out_dir, "config.json"), "w", encoding="utf-8") as fh:
        json.dump({"config": cfg.to_dict(), "versions": versions(),
                   "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                   "torch_threads": int(threads)}, fh, indent=2)

    rng = np.random.default_rng(cfg.seed)
    B = int(cfg.num_envs)
    # the same generator draws the starts, the restarts and the warm-up actions
    arms = BatchedArms(p, B, rng=rng, max_episode_steps=T, model=model)

    csv_fh = open(os.path.join(out_dir, "episodes.csv"), "w", newline="", encoding="utf-8")
    wr = csv.writer(csv_fh)
    wr.writerow(["episode", "return", "steps", "outcome", "avg64", "eval", "wall_s"])
    recent = deque(maxlen=64)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=cfg.episodes, desc=f"n={cfg.n} k={cfg.k} {cfg.neighbours}", unit="ep",
                   dynamic_ncols=True, file=sys.stderr)
    episodes = 0
    env_steps = 0
    credit = 0.0
    best = -math.inf
    best_eval = None
    last_eval = None
    evals_since_best = 0
    stop_reason = "episodes"
    history = []
    next_eval = cfg.eval_every if cfg.eval_every else None
    t_learn = time.time()
    try:
        while episodes < cfg.episodes:
            obs = arms.observation()
            if env_steps < cfg.warmup_steps:
                a = rng.integers(0, agent.num_actions, size=B).astype(np.int64)
            else:
                a, _ = agent.act(obs, _noise(cfg, episodes))
            # fixed episodes here: this loop logs each ended arm, then restarts it
            st = arms.step(a, next_observation=True)
            res, term, trunc = st.result, st.terminated, st.truncated
            env_steps += B
            agent.replay.add(agent.scale_obs(obs), a, res.reward, agent.scale_obs(st.next_observation),
                             term.astype(np.float32), raw=obs)
            if len(agent.replay) >= max(cfg.batch_size, cfg.warmup_steps):
                credit += B * cfg.updates_per_step
                while credit >= 1.0:
                    agent.update()
                    credit -= 1.0
            done = term | trunc
            if done.any():
                idx = np.flatnonzero(done)
                for i in idx:
                    episodes += 1
                    recent.append(float(arms.returns[i]))
                    avg = float(np.mean(recent))
                    outc = Outcome(int(arms.outcome[i]))
                    ev_val = ""
                    if next_eval is not None and episodes >= next_eval:
                        next_eval += cfg.eval_every
                        last_eval = evaluate_agent(agent, cfg.eval_episodes, cfg.eval_seed)
                        score = last_eval["mean_return"]
                        ev_val = f"{score:.6f}"
                        history.append({"episode": episodes, "wall_s": time.time() - t0, **last_eval})
                        if score > best:
                            best, best_eval, evals_since_best = score, dict(last_eval, episode=episodes), 0
                            save_checkpoint(os.path.join(out_dir, "best"), agent, best_eval,
                                            extra={"episode": episodes, "env_steps": env_steps,
                                                   "wall_s": time.time() - t0})
                        else:
                            evals_since_best += 1
                    wr.writerow([episodes, f"{arms.returns[i]:.6f}", int(arms.steps[i]), outc.name, f"{avg:.6f}",
                                 ev_val, f"{time.time() - t0:.3f}"])
                    if bar is not None:
                        bar.update(1)
                        bar.set_postfix(avg64=f"{avg:.2f}", eval=(f"{last_eval['mean_return']:.2f}"
                                                                  if last_eval else "-"),
                                        best=(f"{best:.2f}" if best_eval else "-"), refresh=False)
                    if cfg.target_score is not None and best_eval is not None and best >= cfg.target_score:
                        stop_reason = "target_score"
                    elif cfg.patience is not None and evals_since_best >= cfg.patience:
                        stop_reason = "patience"
                    elif cfg.max_wall_s is not None and time.time() - t0 >= cfg.max_wall_s:
                        stop_reason = "max_wall_s"
                    if stop_reason != "episodes" or episodes >= cfg.episodes:
                        break
                if stop_reason != "episodes":
                    break
                csv_fh.flush()
                arms.restart_arms(idx)
                agent.reset_noise(done)
    finally:
        csv_fh.close()
        if bar is not None:
            bar.close()
    if best_eval is None:   # never evaluated (short run): evaluate once now
        last_eval = evaluate_agent(agent, cfg.eval_episodes, cfg.eval_seed)
        best, best_eval = last_eval["mean_return"], dict(last_eval, episode=episodes)
        history.append({"episode": episodes, "wall_s": time.time() - t0, **last_eval})
        save_checkpoint(os.path.join(out_dir, "best"), agent, best_eval,
                        extra={"episode": episodes, "env_steps": env_steps, "wall_s": time.time() - t0})
    wall = time.time() - t0
    final_eval = last_eval if last_eval is not None and history and history[-1]["episode"] == episodes \
        else evaluate_agent(agent, cfg.eval_episodes, cfg.eval_seed)
    save_checkpoint(os.path.join(out_dir, "last"), agent, final_eval,
                    extra={"episode": episodes, "env_steps": env_steps, "wall_s": wall})
    summary = {"best_score": best, "best_episode": best_eval.get("episode"), "best_eval": best_eval,
               "final_eval": final_eval, "episodes": episodes, "env_steps": env_steps,
               "updates": agent.updates, "wall_s": wall, "stop_reason": stop_reason,
               "env_steps_per_s": env_steps / max(wall, 1e-9),
               "updates_per_s": agent.updates / max(time.time() - t_learn, 1e-9),
               "evals": history, "best_checkpoint": os.path.join(out_dir, "best")}
    with open(os.path.join(out_dir, "summary.json"), "w", encoding="utf-8") as fh:
        json.dump(summary, fh, indent=2)
    return summary


# ----------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------
_CLI_FIELDS = {  # config field -> (type, help)
    "n": (int, "spring count (preset)"),
    "k": (int, "neighbours scored by the critic (1 = plain DDPG, 2^n = exhaustive)"),
    "neighbours": (str, "neighbour scheme: integer | hamming | torque"),
    "episodes": (int, "training episodes"),
    "seed": (int, "seed (networks, starts, noise, replay)"),
    "num_envs": (int, "parallel arms"),
    "updates_per_step": (float, "gradient updates per env step"),
    "batch_size": (int, None), "replay_size": (int, None),
    "lr_actor": (float, None), "lr_critic": (float, None), "tau": (float, None),
    "gamma": (float, None), "reward_scale": (float, None),
    "critic_action": (str, "scalar | scalar+bits | scalar+onehot"),
    "noise": (str, "gaussian | ou"), "noise_start": (float, None), "noise_end": (float, None),
    "noise_decay_episodes": (int, None), "random_action_prob": (float, None),
    "warmup_steps": (int, None), "policy_delay": (int, None), "target_noise": (float, None),
    "grad_clip": (float, None),
    "model_target_actions": (int, "model_targets: actions backed up per sampled state (0 = all 2^n)"),
    "model_target_k": (int, "model_targets: candidates scored at each next state (0 = k)"),
    "eval_every": (int, "episodes between evaluations"), "eval_episodes": (int, None),
    "eval_seed": (int, None), "target_score": (float, "stop when the evaluation reaches it"),
    "patience": (int, "stop after N evaluations without improvement"),
    "max_wall_s": (float, "stop after this many seconds"),
    "max_episode_steps": (int, None), "params_file": (str, "actuator YAML"),
}


def add_train_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``era train`` on an argparse subparsers object."""
    ap = subparsers.add_parser("train", help="train a DDPG + Wolpertinger controller",
                               description="Train a DDPG + Wolpertinger controller (see "
                                           "era_controller.learning.train).")
    ap.add_argument("--out", required=True, help="output directory (logs, checkpoints)")
    ap.add_argument("--preset", choices=["default", "report"], default="default",
                    help="base config: tuned defaults, or the report's code settings")
    for name, (typ, hlp) in _CLI_FIELDS.items():
        ap.add_argument("--" + name.replace("_", "-"), dest=name, type=typ, default=None, help=hlp)
    ap.add_argument("--twin-critics", dest="twin_critics", type=checked_bool, default=None)
    ap.add_argument("--grad-inverter", dest="grad_inverter", type=checked_bool, default=None)
    ap.add_argument("--eval-target-networks", dest="eval_target_networks", type=checked_bool, default=None,
                    help="evaluate and checkpoint the target (Polyak-averaged) networks")
    ap.add_argument("--model-targets", dest="model_targets", type=checked_bool, default=None,
                    help="simulator all-action backups (see WolpertingerConfig)")
    ap.add_argument("--hidden", type=int, nargs="+", default=None, help="actor and critic hidden sizes")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    ap.add_argument("--no-progress", action="store_true")
    ap.set_defaults(func=run_train)
    return ap


add_parser = add_train_parser   # era_controller.cli SUBCOMMAND_MODULES convention


def config_from_args(args) -> WolpertingerConfig:
    kw = {}
    for name in list(_CLI_FIELDS) + ["twin_critics", "grad_inverter", "model_targets", "eval_target_networks"]:
        v = getattr(args, name, None)
        if v is not None:
            kw[name] = v
    if getattr(args, "hidden", None):
        kw["actor_hidden"] = kw["critic_hidden"] = tuple(args.hidden)
    if getattr(args, "preset", "default") == "report":
        return WolpertingerConfig.report(**kw)
    return WolpertingerConfig(**kw)


def run_train(args) -> int:
    cfg = config_from_args(args)
    summary = train(cfg, args.out, progress=not args.no_progress, threads=args.threads)
    be = summary["best_eval"]
    print(f"best eval {summary['best_score']:.3f} (episode {summary['best_episode']}, "
          f"success {be['success_rate']:.2f}) on {be['episodes']} report starts seed {be['seed']}; "
          f"{summary['episodes']} episodes, {summary['env_steps']} env steps, {summary['updates']} updates, "
          f"wall {summary['wall_s']:.1f} s ({summary['stop_reason']}); checkpoint {summary['best_checkpoint']}")
    return 0


def main(argv=None) -> int:
    ap = ArgumentParser(prog="era-train")
    sub = ap.add_subparsers(dest="command")
    add_train_parser(sub)
    args = ap.parse_args(["train"] + list(sys.argv[1:] if argv is None else argv))
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
