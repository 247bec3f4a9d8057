"""Wolpertinger networks trained by imitating the planner (DAgger): ``era distill``.

    era distill --n 8 --k 256 --iterations 6 --episodes 40 --out runs/distill_n8

The beam-search planner (:class:`era_controller.policies.planner.BeamPlanner`)
scores within ~1 of the best return we know on the report's starts, but needs
10 ms (n=3) to 0.4 s (n=10) a decision. Temporal-difference training of the
report's DDPG + Wolpertinger, on the other hand, collapses from n = 8 on (the
report's Table 1 and ``era table1`` here). This trains the SAME networks,
actor and critic, saved in the same checkpoint format, by supervised
imitation instead:

* **labels**: every state visited is labelled with the planner's action;
* **DAgger** (Ross et al. 2011): iteration 0 follows the planner from
  training starts; every later iteration follows the current network policy
  and labels the states *it* reaches, so the data covers its own mistakes;
  the dataset is aggregated across iterations;
* **critic**: its scores of all 2^n actions of a state are logits, trained
  with cross-entropy towards the planner's action (so ``k = 2^n``, the
  exhaustive Wolpertinger lookup, is the planner's imitation);
* **actor**: regressed onto the label's normalised proto-action, so that a
  smaller ``k`` (the k integer neighbours of the proto-action) still contains
  the label;
* after every iteration the noise-free policy is evaluated on
  ``report_test_starts(eval_episodes, eval_seed)`` and the best is kept
  (``best.{safetensors,json}``; ``extra.method`` says how it was trained).

Episodes of the learner that run long are cut at ``label_steps`` for
labelling: a planner label is the expensive part (it is what the learner
saves at run time).
"""
from __future__ import annotations

import csv
import json
import os
import time
from typing import Optional

import numpy as np
import torch

from era_sim.layout import observation_width
from era_sim.rollout import BatchedArms

from .agent import WolpertingerAgent, WolpertingerConfig
from .checkpoint import save_checkpoint, versions
from .npzfile import read_arrays

__all__ = ["distill", "add_parser"]


def labelled_rollout(model, actor_fn, label_fn, rng, episodes: int, label_steps: int, label_map=None):
    """Run ``episodes`` training starts under ``actor_fn`` (batched); label each
    visited state (up to ``label_steps`` per episode) with ``label_fn``.
    Returns (observations (N, width), labels (N,)).

    ``label_map(label_fn, observations) -> labels`` labels a batch (default:
    one after another; :meth:`era_controller.distributed.Pool.map` spreads
    it over workers). Following the teacher (``actor_fn`` None), each step's
    states are labelled before the arms move on; following a learner, the
    labels cannot change where it goes, so every state of the rollout is
    labelled in one batch at the end. Either way a label is a function of its
    state alone: the result does not depend on how the batches are split."""
    label_map = label_map if label_map is not None else (lambda fn, obs: [fn(o) for o in obs])
    p, n = model.params, model.n
    arms = BatchedArms(p, episodes, rng=rng, max_episode_steps=min(label_steps, p.max_episode_steps), model=model)
    obs_all, lab_all = [], []
    while True:
        idx = arms.active_arms()
        if idx.size == 0:
            break
        obs = arms.observation(idx)
        obs_all.append(obs)
        if actor_fn is None:
            labels = np.asarray(label_map(label_fn, obs), dtype=np.int64).reshape(len(obs))
            lab_all.append(labels)
            arms.step(labels, idx)
        else:
            arms.step(np.asarray(actor_fn(obs), dtype=np.int64), idx)
    if not obs_all:
        return np.zeros((0, observation_width(n))), np.zeros(0, dtype=np.int64)
    X = np.concatenate(obs_all)
    if actor_fn is not None:
        lab_all = [np.asarray(label_map(label_fn, X), dtype=np.int64).reshape(len(X))]
    return X, np.concatenate(lab_all)


def fit_labels(agent: WolpertingerAgent, X: np.ndarray, Y: np.ndarray, epochs: int, batch: int,
         rng: np.random.Generator, max_candidates: int) -> dict:
    """Cross-entropy on the critic's scores of every action (or of the label
    plus ``max_candidates - 1`` sampled others when 2^n is larger), MSE of the
    actor's proto-action to the label's."""
    s_all = torch.as_tensor(agent.scale_obs(X))
    y_all = torch.as_tensor(Y)
    z_target = torch.as_tensor(agent.scheme.normalised_actions().astype(np.float32))[y_all]
    A = agent.num_actions
    every = torch.arange(A)[None, :]
    N = len(Y)
    lc = la = float("nan")
    for _ in range(epochs):
        perm = torch.as_tensor(rng.permutation(N))
        for i in range(0, N, batch):
            b = perm[i:i + batch]
            s, y = s_all[b], y_all[b]
            if A <= max_candidates:
                cand, target = every.expand(len(b), A), y
            else:   # the label in column 0, then sampled actions (a sampled softmax)
                others = torch.as_tensor(rng.integers(0, A, (len(b), max_candidates - 1)))
                cand, target = torch.cat([y[:, None], others], dim=1), torch.zeros(len(b), dtype=torch.long)
            logits = agent.critic.score_index(s, agent.features, cand)
            loss_c = torch.nn.functional.cross_entropy(logits, target)
            agent.opt_critic.zero_grad(set_to_none=True)
            loss_c.backward()
            agent.opt_critic.step()
            loss_a = torch.mean((agent.actor(s)[:, 0] - z_target[b]) ** 2)
            agent.opt_actor.zero_grad(set_to_none=True)
            loss_a.backward()
            agent.opt_actor.step()
            lc, la = float(loss_c.detach()), float(loss_a.detach())
    # imitation has no bootstrapped targets: the target copies are the networks
    agent.actor_t.load_state_dict(agent.actor.state_dict())
    agent.critic_t.load_state_dict(agent.critic.state_dict())
    return {"critic_ce": lc, "actor_mse": la}


def distill(n: int, out_dir: str, k: Optional[int] = None, iterations: int = 6, episodes: int = 40,
            label_steps: int = 40, epochs: int = 30, batch: int = 256, lr: float = 1e-3,
            hidden=(256, 256), planner_width: int = 32, planner_horizon: int = 16,
            planner_candidates: int = 0, seed: int = 0, neighbours: str = "integer",
            critic_action: str = "scalar+onehot", eval_episodes: int = 100, eval_seed: int = 0,
            max_candidates: int = 1024,
            max_wall_s: Optional[float] = None, threads: int = 1, data=(), log=print, pool=None) -> dict:
    """Train by DAgger from the planner; write ``out_dir``/best.*, last.*,
    iterations.csv, summary.json and labels.npz (every labelled state so far).
    ``data``: labels.npz files of earlier runs (same n) to start from; with
    them, iteration 0 follows the network trained on them, not the planner.
    ``pool``: an :class:`era_controller.distributed.Pool` that computes the
    planner labels (one task a state; on Ray, spread over its workers), with
    a progress bar; the networks train here either way, and the result is
    the same as without it. Returns the summary."""
    from ..evaluate import evaluate_policy
    from ..policies.planner import BeamPlanner

    torch.set_num_threads(int(threads))
    A = 1 << int(n)
    k = A if k is None else int(k)
    cfg = WolpertingerConfig(n=n, k=k, neighbours=neighbours, critic_action=critic_action,
                             actor_hidden=tuple(hidden), critic_hidden=tuple(hidden), lr_actor=lr,
                             lr_critic=lr, seed=seed,
                             eval_episodes=eval_episodes, eval_seed=eval_seed, eval_target_networks=False,
                             model_targets=False, episodes=iterations)
    agent = WolpertingerAgent(cfg)
    planner = BeamPlanner(params=agent.params, width=planner_width, horizon=planner_horizon,
                          candidates=planner_candidates)
    model = agent.model
    rng = np.random.default_rng(seed + 10)
    # the labels to start from, read (and refused) before anything is written
    X = np.zeros((0, observation_width(n)))
    Y = np.zeros(0, dtype=np.int64)
    for f in data:
        z = read_arrays(f, {"obs": np.float64, "labels": np.int64}, "a labels file of era distill")
        if z["obs"].ndim != 2 or z["obs"].shape[1] != observation_width(n) or z["labels"].shape != (len(z["obs"]),):
            raise ValueError(f"{f}: labelled states for another n (obs {z['obs'].shape}), expected n={n}")
        if len(z["labels"]) and not (0 <= z["labels"].min() and z["labels"].max() < A
                                     and np.all(np.isfinite(z["obs"]))):
            raise ValueError(f"{f}: labels outside [0, 2^{n}) or non-finite states")
        X, Y = np.concatenate([X, z["obs"]]), np.concatenate([Y, z["labels"]])
    os.makedirs(out_dir, exist_ok=True)
    method = {"method": "DAgger imitation of the beam-search planner (era distill)",
              "planner": {"width": planner_width, "horizon": planner_horizon,
                          "velocity_weight": planner.velocity_weight, "candidates": planner.candidates},
              "iterations": iterations, "episodes_per_iteration": episodes, "label_steps": label_steps,
              "epochs": epochs, "batch": batch, "lr": lr, "max_candidates": max_candidates}
    with open(os.path.join(out_dir, "config.json"), "w") as fh:
        json.dump({"config": cfg.to_dict(), "distill": method, "versions": versions(),
                   "started": time.strftime("%Y-%m-%dT%H:%M:%S")}, fh, indent=2)
    t0 = time.time()
    if len(Y):
        fit_labels(agent, X, Y, epochs, batch, rng, max_candidates)
        log(f"started from {len(Y)} labelled states in {len(data)} file(s)")
    best, best_eval, rows = -np.inf, None, []
    csv_path = os.path.join(out_dir, "iterations.csv")
    with open(csv_path, "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["iteration", "labels", "new_labels", "critic_ce", "actor_mse", "eval", "stderr",
                     "success", "mean_steps", "wall_s"])
        for it in range(iterations):
            actor_fn = None if it == 0 and not len(Y) else agent.greedy_policy().act_batch
            if pool is None:
                Xn, Yn = labelled_rollout(model, actor_fn, planner.act, rng, episodes, label_steps)
            else:
                with pool.progress(0, f"iteration {it} labels", "label") as bar:
                    Xn, Yn = labelled_rollout(model, actor_fn, planner.act, rng, episodes, label_steps,
                                              label_map=lambda fn, obs: pool.map(fn, obs, bar=bar))
            X, Y = np.concatenate([X, Xn]), np.concatenate([Y, Yn])
            np.savez_compressed(os.path.join(out_dir, "labels.npz"), obs=X, labels=Y)
            losses = fit_labels(agent, X, Y, epochs, batch, rng, max_candidates)
            r = evaluate_policy(agent.greedy_policy(), episodes=eval_episodes, seed=eval_seed,
                                params=agent.params)
            ev = {"episodes": r.episodes, "seed": r.seed, "k": k, "mean_return": r.mean_return,
                  "stderr": r.stderr, "success_rate": r.success_rate, "mean_steps": r.mean_steps,
                  "outcomes": r.outcomes,
                  "protocol": "era_controller.evaluate.evaluate_policy (report_test_starts, clutches zero)"}
            wall = time.time() - t0
            row = [it, len(Y), len(Yn), f"{losses['critic_ce']:.4f}", f"{losses['actor_mse']:.5f}",
                   f"{r.mean_return:.4f}", f"{r.stderr:.4f}", f"{r.success_rate:.3f}", f"{r.mean_steps:.2f}",
                   f"{wall:.1f}"]
            wr.writerow(row)
            fh.flush()
            rows.append({"iteration": it, "labels": int(len(Y)), "new_labels": int(len(Yn)),
                         "eval": r.mean_return, "success": r.success_rate, "wall_s": wall})
            log(f"iteration {it}: {len(Y)} labels (+{len(Yn)}), critic CE {losses['critic_ce']:.3f}, "
                f"eval {r.mean_return:.3f} +- {r.stderr:.3f} ({100 * r.success_rate:.0f}% goals, "
                f"{r.mean_steps:.1f} steps), {wall:.0f} s")
            extra = dict(method, iteration=it, labels=int(len(Y)), wall_s=wall)
            if r.mean_return > best:
                best, best_eval = r.mean_return, dict(ev, iteration=it)
                save_checkpoint(os.path.join(out_dir, "best"), agent, best_eval, extra=extra)
            if max_wall_s is not None and wall > max_wall_s:
                log(f"stopping: wall time {wall:.0f} s > {max_wall_s:.0f} s")
                break
    save_checkpoint(os.path.join(out_dir, "last"), agent, ev, extra=extra)
    summary = {"best_score": best, "best_eval": best_eval, "iterations": rows, "labels": int(len(Y)),
               "wall_s": time.time() - t0, "best_checkpoint": os.path.join(out_dir, "best"),
               "distill": method, "n": n, "k": k}
    with open(os.path.join(out_dir, "summary.json"), "w") as fh:
        json.dump(summary, fh, indent=2)
    return summary


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("distill", help="train Wolpertinger networks by imitating the planner (DAgger)",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, required=True)
    p.add_argument("--k", type=int, default=None, help="Wolpertinger neighbours at run time (default 2^n)")
    p.add_argument("--iterations", type=int, default=6)
    p.add_argument("--episodes", type=int, default=40, help="training starts rolled out per iteration")
    p.add_argument("--label-steps", type=int, default=40, help="labelled steps per episode at most")
    p.add_argument("--epochs", type=int, default=30, help="passes over the aggregated data per iteration")
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    p.add_argument("--planner-width", type=int, default=32)
    p.add_argument("--planner-horizon", type=int, default=16)
    p.add_argument("--planner-candidates", type=int, default=0,
                   help="actions the planner expands per state, spread by torque (0: all 2^n; "
                        "64 makes n = 12 and 16 affordable)")
    p.add_argument("--neighbours", choices=("integer", "hamming", "torque"), default="integer",
                   help="the actor's neighbour scheme (default integer; torque: by each action's torque)")
    p.add_argument("--critic-action", choices=("scalar", "scalar+bits", "scalar+onehot"),
                   default="scalar+onehot",
                   help="the critic's action input (default scalar+onehot: 2^n + 1 wide; scalar+bits: "
                        "n + 1, what fits n = 16)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-episodes", type=int, default=100)
    p.add_argument("--max-wall-s", type=float, default=None)
    p.add_argument("--data", nargs="+", default=[], metavar="NPZ",
                   help="labels.npz of earlier runs to start from (the labels are the costly part)")
    p.add_argument("--out", required=True)
    from ..distributed import add_arguments
    add_arguments(p, unit="label")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from ..distributed import pool_of
    if args.n < 1 or args.iterations < 1 or args.episodes < 1:
        raise ValueError("--n, --iterations and --episodes must be >= 1")
    with pool_of(args) as pool:
        s = distill(args.n, args.out, k=args.k, iterations=args.iterations, episodes=args.episodes,
                    label_steps=args.label_steps, epochs=args.epochs, hidden=args.hidden,
                    planner_width=args.planner_width, planner_horizon=args.planner_horizon,
                    planner_candidates=args.planner_candidates, seed=args.seed,
                    neighbours=args.neighbours, critic_action=args.critic_action,
                    eval_episodes=args.eval_episodes, max_wall_s=args.max_wall_s, data=args.data,
                    pool=pool)
    print(f"best {s['best_score']:.3f} at iteration {s['best_eval']['iteration']} "
          f"({s['labels']} planner labels, {s['wall_s']:.0f} s); checkpoint {s['best_checkpoint']}")
    return 0
