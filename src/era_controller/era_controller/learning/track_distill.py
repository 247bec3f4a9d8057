"""The learned tracking controller, trained by imitating the beam planner: ``era distill-track``.

    era distill-track --n 5 --out runs/track_n5

The networks of :mod:`.hybrid` (actor: proto-action and motor command;
critic: a score for each clutch action with that motor command), trained
the way that works for the goal task (``era distill``):

* **labels**: each state visited is labelled with the ``beam`` planner's
  clutch action and motor command (:class:`era_controller.tracking.TrackBeam`),
  given the same load estimate the learner sees (one
  :class:`era_controller.tracking.LoadObserver` follows the actions applied);
* **DAgger** (Ross et al. 2011): iteration 0 follows the planner, every
  later one follows the current networks and labels the states *they* reach
  (the fine-tuning on its own state distribution); data aggregated;
* **actor**: mean squared error of (normalised proto-action, motor) to the
  label's; **critic**: cross-entropy of its scores over the label's ``k``
  nearest clutch actions (the set a lookup near the label offers), each
  with the label's motor command, towards the label;
* after each iteration the controller is scored on validation episodes
  (``--val-seed``; not the test seeds of ``era energy``) by its mean
  episode cost (minus the return: squared tracking error, energy weight x
  electrical energy, the out-of-range penalty), and the best is kept.

Training episodes use seeds from :data:`TRAIN_SEED_BASE` on, disjoint from
the validation seed and from the test seeds (1000 on) the results quote.
"""
from __future__ import annotations

import json
import os
import time
from typing import Optional, Sequence

import numpy as np

from era_sim.layout import action_bits
from era_sim.params import load_params
from era_sim.track_env import ERATrackVectorEnv

from ..argtypes import checked_int
from ..tracking import LoadObserver, TrackBeam
from .npzfile import read_arrays
from .hybrid import TrackLearned, critic_inputs, network_inputs, save_hybrid, sizes_of

__all__ = ["distill_track", "collect_labels", "read_labels", "HybridNets", "TRAIN_SEED_BASE", "add_parser"]

#: the first training seed; with ``seed`` s, iteration i, task j uses TRAIN_SEED_BASE + 1000 s + 100 i + j
TRAIN_SEED_BASE = 100_000


def collect_labels(params, task: str, episodes: int, seed: int, beam: TrackBeam, policy=None):
    """Run ``episodes`` episodes of ``task`` under ``policy`` (None: the planner
    itself) and label every state visited while its episode runs with the
    planner's decision. Returns (obs (N, width), load (N,), actions (N,), motor (N,))."""
    from ..energy import TASKS

    ref, load_kind = TASKS[task]
    env = ERATrackVectorEnv(episodes, params=params, reference=ref, load=load_kind, autoreset_mode="Disabled")
    obs, _ = env.reset(seed=seed)
    observer = LoadObserver(params, beam.plant)
    if policy is not None:
        policy.reset()
    alive = np.ones(episodes, dtype=bool)
    out = ([], [], [], [])
    while alive.any():
        f = beam.layout.split(obs)
        est = observer.observe(f)
        idx = np.flatnonzero(alive)
        a_lab, m_lab = beam.act_batch(obs[idx], load=est[idx])
        for acc, v in zip(out, (obs[idx], est[idx], a_lab, m_lab)):
            acc.append(np.array(v))
        if policy is None:
            a, m = np.zeros(episodes, dtype=np.int64), np.zeros(episodes)
            a[idx], m[idx] = a_lab, m_lab
        else:
            a, m = policy.act_batch(obs)
        observer.expect(f, a, m, est)
        obs, _, term, trunc, _ = env.step((a, m))
        alive &= ~(term | trunc)
    return tuple(np.concatenate(v) for v in out)


def read_labels(path, n: int, width: int):
    """(obs, load, actions, motor) of a labels.npz that distill_track wrote, checked."""
    z = read_arrays(path, {"obs": np.float64, "load": np.float64, "actions": np.int64, "motor": np.float64},
                    "a labels file of era distill-track")
    out = X, L, A, M = [z[k] for k in ("obs", "load", "actions", "motor")]
    if A.ndim != 1:
        raise ValueError(f"{path}: actions of shape {A.shape}, expected one per labelled state")
    N = len(A)
    if X.shape != (N, width) or L.shape != (N,) or M.shape != (N,):
        raise ValueError(f"{path}: labelled states for another actuator (obs {X.shape}), expected n={n}, "
                         f"width {width}")
    if N and not (A.min() >= 0 and A.max() < (1 << n) and np.all(np.isfinite(X)) and np.all(np.isfinite(L))
                  and np.all(np.abs(M) <= 1.0)):
        raise ValueError(f"{path}: labels out of range (actions in [0, 2^{n}), finite states, motor in [-1, 1])")
    return out


class HybridNets:
    """The torch actor and critic (names ``actor.layers.*``, ``critic.layers.*``)."""

    def __init__(self, n: int, lookahead: int, hidden, lr: float, seed: int):
        import torch

        from .agent import MLP
        torch.manual_seed(seed)
        self.actor_sizes, self.critic_sizes = sizes_of(n, lookahead, hidden)
        self.actor = MLP(self.actor_sizes, tanh=True)
        self.critic = MLP(self.critic_sizes)
        self.opt_a = torch.optim.Adam(self.actor.parameters(), lr=lr)
        self.opt_c = torch.optim.Adam(self.critic.parameters(), lr=lr)

    def tensors(self) -> dict:
        out = {}
        for net, mod in (("actor", self.actor), ("critic", self.critic)):
            for k, v in mod.state_dict().items():
                out[f"{net}.{k}"] = v.detach().cpu().numpy()
        return out

    def policy(self, params, offset, scale, neighbours: str, k: int) -> TrackLearned:
        return TrackLearned(params, self.actor.numpy_layers(), self.critic.numpy_layers(), offset, scale,
                            neighbours, k)


def _fit(nets: HybridNets, s: np.ndarray, actions: np.ndarray, motor: np.ndarray, scheme, k: int, epochs: int,
         batch: int, rng: np.random.Generator) -> dict:
    import torch
    import torch.nn.functional as F

    n = scheme.n
    z = scheme.normalise(scheme.proto_of_actions(actions))
    cand = scheme(scheme.proto_of_actions(actions), k)                       # (N, k) near each label
    hit = cand == actions[:, None]
    missing = ~hit.any(axis=1)
    cand[missing, 0] = actions[missing]
    target = np.argmax(cand == actions[:, None], axis=1)
    S = torch.as_tensor(s, dtype=torch.float32)
    Yz = torch.as_tensor(np.stack([z, motor], axis=1), dtype=torch.float32)
    bits = torch.as_tensor(np.array(action_bits(n)), dtype=torch.float32)
    C = torch.as_tensor(cand)
    T = torch.as_tensor(target)
    Mo = torch.as_tensor(motor, dtype=torch.float32)
    N = len(actions)
    la = lc = float("nan")
    for _ in range(epochs):
        perm = torch.as_tensor(rng.permutation(N))
        for i in range(0, N, batch):
            b = perm[i:i + batch]
            loss_a = F.mse_loss(nets.actor(S[b]), Yz[b])
            nets.opt_a.zero_grad(set_to_none=True)
            loss_a.backward()
            nets.opt_a.step()
            sb, cb = S[b], C[b]
            x = critic_inputs(sb, bits[cb], Mo[b])
            loss_c = F.cross_entropy(nets.critic(x)[..., 0], T[b])
            nets.opt_c.zero_grad(set_to_none=True)
            loss_c.backward()
            nets.opt_c.step()
            la, lc = float(loss_a.detach()), float(loss_c.detach())
    return {"actor_mse": la, "critic_ce": lc}


def distill_track(n: int, out_dir: str, k: Optional[int] = None, iterations: int = 4, episodes: int = 8,
                  tasks: Sequence[str] = ("sine", "steps", "gait", "stair"), epochs: int = 40, batch: int = 256,
                  lr: float = 1e-3, hidden=(128, 128), neighbours: str = "torque", beam_width: int = 16,
                  beam_levels: int = 5, seed: int = 0, val_episodes: int = 4, val_seed: int = 500,
                  params_file=None, max_wall_s: Optional[float] = None, threads: int = 1, start_from=(),
                  log=print) -> dict:
    """DAgger from the beam planner; writes ``out_dir``/best.*, last.*, labels.npz and
    summary.json. ``start_from``: labels.npz files of earlier runs (same n) to
    train on first (then use another ``seed``: it also picks the episodes).
    Returns the summary."""
    import torch

    from ..energy import run_energy

    torch.set_num_threads(int(threads))
    params = load_params(n, params_file)
    if params.plant.tracking is None:
        raise ValueError(f"{params.source}: no tracking section")
    A = 1 << int(n)
    k = min(A, 64) if k is None else int(k)
    if not 1 <= k <= A:
        raise ValueError(f"k must be within [1, 2^n = {A}], got {k}")
    if int(iterations) < 1 or not tasks or int(episodes) < 1 or int(epochs) < 1 or int(val_episodes) < 1:
        raise ValueError("iterations, episodes, epochs and val_episodes must be >= 1 and tasks not empty")
    from ..energy import TASKS
    unknown = [t for t in tasks if t not in TASKS]
    if unknown:
        raise ValueError(f"unknown task(s) {unknown}; known: {sorted(TASKS)}")
    look = params.plant.tracking.lookahead
    if look < 1:
        raise ValueError(f"{params.source}: tracking.lookahead is {look}; the learned controller needs >= 1")
    beam = TrackBeam(params, width=beam_width, levels=beam_levels, observer=False)
    nets = HybridNets(n, look, hidden, lr, seed)
    from .neighbours import make_neighbours
    scheme = make_neighbours(neighbours, n, k, params)
    rng = np.random.default_rng(seed + 10)
    # the labels to start from, read (and refused) before anything is written
    data = [np.zeros((0, beam.layout.width)), np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros(0)]
    for f in start_from:
        data = [np.concatenate([d, v]) for d, v in zip(data, read_labels(f, n, beam.layout.width))]
    os.makedirs(out_dir, exist_ok=True)
    config = {"method": "DAgger imitation of the beam planner (era distill-track)", "n": n, "k": k,
              "iterations": iterations, "episodes": episodes, "tasks": list(tasks), "epochs": epochs,
              "batch": batch, "lr": lr, "hidden": list(hidden), "neighbours": neighbours,
              "beam": {"width": beam_width, "levels": beam_levels, "horizon": beam.horizon,
                       "margin_weight": beam.margin_weight, "store_weight": beam.store_weight},
              "seed": seed, "train_seed_base": TRAIN_SEED_BASE, "val_seed": val_seed, "val_episodes": val_episodes}
    t0 = time.time()
    scaling = []            # (offset, scale): fixed by the first states trained on

    def fit(data):
        X, L, Ya, Ym = data
        if not scaling:
            scaling.extend((X.mean(axis=0), np.maximum(X.std(axis=0), 1e-3)))
        losses = _fit(nets, network_inputs(X, L, *scaling, beam.load_observer.limit), Ya, Ym, scheme, k, epochs,
                      batch, rng)
        return losses, nets.policy(params, *scaling, neighbours, k)

    best, rows, policy = np.inf, [], None
    if len(data[2]):        # labels of earlier runs: iteration 0 follows the networks trained on them
        _, policy = fit(data)
        log(f"started from {len(data[2])} labelled states in {len(start_from)} file(s)")
    for it in range(iterations):
        for j, task in enumerate(tasks):
            new = collect_labels(params, task, episodes, TRAIN_SEED_BASE + 1000 * seed + 100 * it + j, beam,
                                 policy)
            data = [np.concatenate([d, v]) for d, v in zip(data, new)]
        X, L, Ya, Ym = data
        losses, policy = fit(data)
        val = {t: run_energy(policy, t, params=params, episodes=val_episodes, seed=val_seed, timing_calls=0)
               for t in tasks}
        cost = float(np.mean([r.cost for r in val.values()]))
        wall = time.time() - t0
        row = {"iteration": it, "labels": int(len(Ya)), **losses, "val_cost": cost,
               "val_completed": {t: r.completed for t, r in val.items()}, "wall_s": wall}
        rows.append(row)
        log(f"iteration {it}: {len(Ya)} labels, actor MSE {losses['actor_mse']:.4f}, critic CE "
            f"{losses['critic_ce']:.3f}, validation cost {cost:.3f} "
            f"({', '.join(f'{t} {r.completed}/{r.episodes}' for t, r in val.items())}), {wall:.0f} s")
        evaluation = {"episodes": val_episodes, "seed": val_seed, "mean_return": -cost, "tasks": list(tasks),
                      "protocol": "era_controller.energy.run_energy, mean over the tasks of minus the return"}
        extra = dict(iteration=it, labels=int(len(Ya)), wall_s=wall)
        if cost < best:
            best = cost
            save_hybrid(os.path.join(out_dir, "best"), params, nets.tensors(), nets.actor_sizes,
                        nets.critic_sizes, *scaling, k, neighbours, config, evaluation, extra)
        np.savez_compressed(os.path.join(out_dir, "labels.npz"), obs=X, load=L, actions=Ya, motor=Ym)
        if max_wall_s is not None and wall > max_wall_s:
            log(f"stopping: wall time {wall:.0f} s > {max_wall_s:.0f} s")
            break
    save_hybrid(os.path.join(out_dir, "last"), params, nets.tensors(), nets.actor_sizes, nets.critic_sizes,
                *scaling, k, neighbours, config, evaluation, extra)
    summary = {"config": config, "iterations": rows, "best_val_cost": best, "wall_s": time.time() - t0,
               "best_checkpoint": os.path.join(out_dir, "best")}
    with open(os.path.join(out_dir, "summary.json"), "w") as fh:
        json.dump(summary, fh, indent=2)
    return summary


def add_parser(subparsers) -> None:
    from ..energy import TASKS
    p = subparsers.add_parser("distill-track", help="train the learned tracking controller (imitating beam)",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=checked_int(1, 16), default=5)
    p.add_argument("--k", type=checked_int(1, 1 << 16), default=None, help="neighbours scored (default min(2^n, 64))")
    p.add_argument("--iterations", type=checked_int(1, 1000), default=4)
    p.add_argument("--episodes", type=checked_int(1, 10_000), default=8, help="episodes per task and iteration")
    p.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    p.add_argument("--epochs", type=checked_int(1, 100_000), default=40)
    p.add_argument("--hidden", type=checked_int(1, 4096), nargs="+", default=[128, 128])
    p.add_argument("--neighbours", choices=("integer", "hamming", "torque"), default="torque")
    p.add_argument("--beam-width", type=checked_int(1, 4096), default=16)
    p.add_argument("--beam-levels", type=checked_int(1, 1025), default=5)
    p.add_argument("--seed", type=checked_int(0, 2**31 - 1), default=0)
    p.add_argument("--val-episodes", type=checked_int(1, 10_000), default=4)
    p.add_argument("--val-seed", type=checked_int(0, 2**31 - 1), default=500)
    p.add_argument("--params-file", default=None)
    p.add_argument("--max-wall-s", type=float, default=None)
    p.add_argument("--data", nargs="+", default=[], metavar="NPZ",
                   help="labels.npz of earlier runs to start from (then pass another --seed)")
    p.add_argument("--out", required=True)
    p.set_defaults(func=_run)


def _run(args) -> int:
    s = distill_track(args.n, args.out, k=args.k, iterations=args.iterations, episodes=args.episodes,
                      tasks=args.tasks, epochs=args.epochs, hidden=args.hidden, neighbours=args.neighbours,
                      beam_width=args.beam_width, beam_levels=args.beam_levels, seed=args.seed,
                      val_episodes=args.val_episodes, val_seed=args.val_seed, params_file=args.params_file,
                      max_wall_s=args.max_wall_s, start_from=args.data)
    print(f"best validation cost {s['best_val_cost']:.3f}: {s['best_checkpoint']}")
    return 0
