"""Learning from transitions that arrive from outside (topics, bags), without ROS.

:class:`OnlineTrainer` learns from batches handed to :meth:`OnlineTrainer.add`:
each :meth:`OnlineTrainer.step` moves them into the agent's replay buffer and
runs the gradient updates they pay for; every ``save_every`` updates it writes a checkpoint
(atomically: temp files, then rename), evaluates it on fixed report starts,
and when it beats the best so far, points the ``<dir>/best`` symlink at it
and calls ``on_better(path, evaluation)``. :class:`ProcessTrainer` runs one
in a child process for ``trainer_node``; :func:`train_offline` runs one on bags.

Transitions are checked before they are used (observation width, finite, action
in range); bad ones are counted and dropped, never trained on.
"""

from __future__ import annotations

import math
import os
import time
from collections import deque
from typing import Callable, Optional

import numpy as np

from era_sim.layout import observation_width
from era_sim.params import is_whole

from .agent import WolpertingerAgent, WolpertingerConfig
from .checkpoint import save_checkpoint
from .train import evaluate_agent



class TransitionError(ValueError):
    """A transition that cannot be learned from."""


def check_transitions(n: int, obs, action, reward, next_obs, terminated) -> None:
    """Raise TransitionError unless the arrays are a valid batch for n springs."""
    width = observation_width(n)
    obs, next_obs = np.asarray(obs, np.float64), np.asarray(next_obs, np.float64)
    action, reward = np.asarray(action), np.asarray(reward, np.float64)
    if obs.ndim != 2 or obs.shape[1] != width or next_obs.shape != obs.shape:
        raise TransitionError(f"observations must have width {width} for n={n}, "
                              f"got {obs.shape} and {next_obs.shape}")
    m = obs.shape[0]
    if action.shape != (m,) or reward.shape != (m,) or np.asarray(terminated).shape != (m,):
        raise TransitionError("action, reward and terminated must have one entry per observation")
    if not (np.all(np.isfinite(obs)) and np.all(np.isfinite(next_obs)) and np.all(np.isfinite(reward))):
        raise TransitionError("non-finite observation or reward")
    if np.any(action < 0) or np.any(action >= (1 << n)) or not np.issubdtype(action.dtype, np.integer):
        raise TransitionError(f"action out of range [0, {1 << n})")


def _checked_batch(n: int, obs, action, reward, next_obs, terminated) -> tuple:
    """The batch as typed arrays, after :func:`check_transitions`."""
    check_transitions(n, obs, action, reward, next_obs, terminated)
    return (np.asarray(obs, np.float64), np.asarray(action, np.int64), np.asarray(reward, np.float64),
            np.asarray(next_obs, np.float64), np.asarray(terminated, bool))


def check_trainer_options(config: WolpertingerConfig, warmup=1000, save_every=2000, updates_per_transition=1.0,
                          eval_episodes=None, max_inbox=1_000_000) -> None:
    """Raise ``ValueError`` naming the option unless ``warmup``, ``save_every``
    and ``max_inbox`` are whole numbers >= 1, ``updates_per_transition`` a
    finite number > 0 and the episodes each checkpoint is scored on
    (``eval_episodes``, else the config's) within :func:`era_controller.evaluate.evaluate_policy`'s
    range: :class:`OnlineTrainer`'s options, checked by :class:`ProcessTrainer`
    before its learner process starts, so a bad one is refused where it was
    given (a name it does not take: ``TypeError``, there too)."""
    from ..argtypes import BOUNDS

    for name, v in (("warmup", warmup), ("save_every", save_every), ("max_inbox", max_inbox)):
        if not is_whole(v, 1, math.inf):
            raise ValueError(f"{name} must be a whole number >= 1, got {v!r:.40}")
    u = updates_per_transition
    if isinstance(u, bool) or not isinstance(u, (int, float, np.integer, np.floating)) or not (
            math.isfinite(u) and u > 0):
        raise ValueError(f"updates_per_transition must be a finite number > 0, got {u!r:.40}")
    e, most = config.eval_episodes if eval_episodes is None else eval_episodes, int(BOUNDS["eval_episodes"][1])
    if not is_whole(e, 1, most):
        raise ValueError(f"eval_episodes must be a whole number within [1, {most}], got {e!r:.40}")


class OnlineTrainer:
    """A Wolpertinger agent trained on handed-in data (one thread; see ProcessTrainer)."""

    def __init__(self, config: WolpertingerConfig, checkpoint_dir: str, *, warmup: int = 1000,
                 save_every: int = 2000, updates_per_transition: float = 1.0,
                 on_better: Optional[Callable[[str, dict], None]] = None,
                 eval_episodes: Optional[int] = None, max_inbox: int = 1_000_000) -> None:
        check_trainer_options(config, warmup, save_every, updates_per_transition, eval_episodes, max_inbox)
        self.cfg = config
        self.agent = WolpertingerAgent(config)
        self.n = config.n
        self.dir = os.path.abspath(checkpoint_dir)
        os.makedirs(self.dir, exist_ok=True)
        self.warmup = int(warmup)
        self.save_every = int(save_every)
        self.ratio = float(updates_per_transition)
        self.on_better = on_better
        self.eval_episodes = int(config.eval_episodes if eval_episodes is None else eval_episodes)
        self._inbox: deque = deque(maxlen=max_inbox)
        self.received = 0
        self.rejected = 0
        self.updates = 0
        self.saves = 0
        self.best_score = -np.inf
        self.best_prefix: Optional[str] = None
        self.last_eval: Optional[dict] = None
        self._credit = 0.0

    # ------------------------------------------------------------------ input
    def add(self, obs, action, reward, next_obs, terminated) -> int:
        """Queue a checked batch (arrays with a leading batch axis); returns its size.

        The learning happens in :meth:`step`.
        """
        try:
            batch = _checked_batch(self.n, obs, action, reward, next_obs, terminated)
        except TransitionError:
            self.rejected += int(np.asarray(reward).size) or 1
            raise
        self._inbox.append(batch)
        self.received += len(batch[1])
        return len(batch[1])

    def drain_inbox(self) -> int:
        """Move the transitions handed to :meth:`add` into the replay buffer; returns how many."""
        batches = list(self._inbox)
        self._inbox.clear()
        a = self.agent
        added = 0
        for obs, action, reward, next_obs, term in batches:
            a.replay.add(a.scale_obs(obs), action, reward, a.scale_obs(next_obs),
                         term.astype(np.float32), raw=obs)
            added += len(action)
        return added

    # ------------------------------------------------------------------ learning
    def step(self, max_updates: int = 256) -> int:
        """Drain the inbox and run the updates it pays for; returns updates run.

        Called in a loop by the learner process (:func:`_worker`).
        """
        # Updates owed for the data received; when data arrives faster than the
        # learner can use it, the backlog is capped so fresh data keeps flowing in.
        self._credit = min(self._credit + self.drain_inbox() * self.ratio, 2.0 * max_updates)
        if len(self.agent.replay) < min(self.warmup, self.agent.replay.capacity):
            return 0
        todo = int(min(self._credit, max_updates))
        self.train_updates(todo)
        self._credit -= todo
        return todo

    def train_updates(self, count: int) -> None:
        """Run ``count`` gradient updates, checkpointing every ``save_every``."""
        for _ in range(int(count)):
            self.agent.update()
            self.updates += 1
            if self.updates % self.save_every == 0:
                self.checkpoint()

    def checkpoint(self) -> dict:
        """Save, evaluate, and promote to ``best`` when it beats the best so far.

        Each save is its own directory ``update_<N>/`` (policy.safetensors +
        policy.json, each written to a temp file and renamed); ``best`` is a
        symlink switched with one atomic rename once the directory is
        complete. A trainer killed while saving leaves at most one torn
        ``update_<N>/``, and ``best`` still names the last complete one.
        """
        ev = evaluate_agent(self.agent, self.eval_episodes, self.cfg.eval_seed)
        self.last_eval = ev
        name = f"update_{self.updates:08d}"
        target = os.path.join(self.dir, name)
        os.makedirs(target, exist_ok=True)
        save_checkpoint(target, self.agent, evaluation=ev,
                        extra={"source": "trainer", "updates": self.updates, "transitions": self.received})
        self.saves += 1
        if ev["mean_return"] > self.best_score:
            self.best_score = ev["mean_return"]
            link = os.path.join(self.dir, "best")
            tmp = os.path.join(self.dir, f".best-{os.getpid()}-{self.updates}")
            if os.path.lexists(tmp):
                os.unlink(tmp)
            os.symlink(name, tmp)
            os.replace(tmp, link)
            self.best_prefix = target
            if self.on_better is not None:
                self.on_better(target, ev)
        return ev

    def stats(self) -> dict:
        return {"received": self.received, "rejected": self.rejected, "replay": len(self.agent.replay),
                "updates": self.updates, "saves": self.saves,
                "best_score": None if self.best_prefix is None else round(self.best_score, 3),
                "last_eval": None if self.last_eval is None else round(self.last_eval["mean_return"], 3)}


def transitions_from_bags(paths, n: int) -> dict:
    """The transitions of one or several bags (or folders of bags), checked for n."""
    from era_sim.bag import read_transitions

    t = read_transitions(paths, n=n)
    check_transitions(n, t["obs"], t["action"], t["reward"], t["next_obs"], t["terminated"])
    return t


def train_offline(bags, config: WolpertingerConfig, out_dir: str, updates: int,
                  save_every: int = 2000, progress: bool = True) -> dict:
    """Fill the replay buffer from bags and train for ``updates`` steps (no env)."""
    import torch

    torch.set_num_threads(1)
    t = transitions_from_bags(bags, config.n)
    m = len(t["action"])
    cfg = config
    if cfg.replay_size < m:
        cfg = WolpertingerConfig.from_dict({**cfg.to_dict(), "replay_size": m})
    trainer = OnlineTrainer(cfg, out_dir, warmup=min(m, cfg.batch_size), save_every=save_every)
    trainer.add(t["obs"], t["action"], t["reward"], t["next_obs"], t["terminated"])
    trainer.drain_inbox()
    t0 = time.time()
    while trainer.updates < updates:
        trainer.train_updates(min(1000, updates - trainer.updates))
        if progress:
            print(f"\rupdates {trainer.updates}/{updates}  best {trainer.best_score:.2f}", end="", flush=True)
    if trainer.updates % save_every:
        trainer.checkpoint()
    if progress:
        print()
    return {"transitions": m, "episodes": int((t["terminated"] | t["truncated"]).sum()),
            "updates": trainer.updates, "best_score": trainer.best_score,
            "best": trainer.best_prefix, "wall_s": time.time() - t0}


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("train-bags", help="train offline from recorded bags (no simulator steps)")
    p.add_argument("bags", nargs="+", help="bags, or folders holding bags")
    p.add_argument("--n", type=int, required=True, help="number of springs the bags were recorded with")
    p.add_argument("--k", type=int, default=3)
    p.add_argument("--neighbours", default="integer", choices=("integer", "hamming", "torque"))
    p.add_argument("--updates", type=int, default=20_000, help="gradient updates (default 20000)")
    p.add_argument("--save-every", type=int, default=2000)
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--eval-episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="checkpoint directory (best.* is the best)")
    p.set_defaults(func=_run_train_bags)


def _run_train_bags(args) -> int:
    cfg = WolpertingerConfig(n=args.n, k=args.k, neighbours=args.neighbours, batch_size=args.batch_size,
                             eval_episodes=args.eval_episodes, seed=args.seed)
    r = train_offline(args.bags, cfg, args.out, args.updates, save_every=args.save_every)
    print(f"train-bags: {r['transitions']} transitions ({r['episodes']} episodes), {r['updates']} updates "
          f"in {r['wall_s']:.1f} s; best {r['best_score']:.3f} on {args.eval_episodes} report starts -> {r['best']}")
    return 0


# ---------------------------------------------------------------------- process
def _worker(config_dict: dict, checkpoint_dir: str, options: dict, inbox, outbox) -> None:
    """Learner process: OnlineTrainer.step in a loop, fed by ``inbox``.

    Messages in: ``("data", obs, action, reward, next_obs, terminated)``, ``("stop",)``.
    Messages out: ``("better", path, evaluation)``, ``("stats", dict)``, ``("error", text)``.
    """
    import queue as _queue

    import torch

    torch.set_num_threads(1)
    try:
        trainer = OnlineTrainer(WolpertingerConfig.from_dict(config_dict), checkpoint_dir,
                                on_better=lambda path, ev: outbox.put(("better", path, ev)), **options)
        last_stats = 0.0
        while True:
            idle = trainer.step() == 0
            try:
                msg = inbox.get(timeout=0.05) if idle else inbox.get_nowait()
            except _queue.Empty:
                msg = None
            while msg is not None:
                if msg[0] == "stop":
                    outbox.put(("stats", trainer.stats()))
                    return
                trainer.add(*msg[1:])
                try:
                    msg = inbox.get_nowait()
                except _queue.Empty:
                    msg = None
            if time.monotonic() - last_stats > 0.5:
                outbox.put(("stats", trainer.stats()))
                last_stats = time.monotonic()
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which stays up
        outbox.put(("error", f"{type(exc).__name__}: {exc}"))


class ProcessTrainer:
    """:class:`OnlineTrainer` in a child process, so learning never competes
    with the caller's threads for the GIL (a learner thread beside a busy
    rclpy executor made a handful of updates a second instead of ~200).

    :meth:`add` checks and buffers transitions; :meth:`poll` (call it from a
    timer) ships them to the learner and collects its news: promotions go
    to ``on_better``, statistics to :meth:`stats`.
    """

    def __init__(self, config: WolpertingerConfig, checkpoint_dir: str, *,
                 on_better: Optional[Callable[[str, dict], None]] = None, **options) -> None:
        import multiprocessing as mp

        check_trainer_options(config, **options)
        self.cfg = config
        self.n = config.n
        self.dir = os.path.abspath(checkpoint_dir)
        self.warmup = int(options.get("warmup", 1000))
        self.on_better = on_better
        self._pending: list = []
        self.received = 0
        self.rejected = 0
        self.error: Optional[str] = None
        self._stats: dict = {}
        self.best_prefix: Optional[str] = None
        ctx = mp.get_context("spawn")  # never fork a process that runs DDS threads
        self._inbox, self._outbox = ctx.Queue(), ctx.Queue()
        # A Queue's feeder thread writes into a pipe only the learner reads. Once
        # the learner is gone (stopped, terminated, killed) a full pipe blocks that
        # thread for good, and multiprocessing joins it at interpreter exit: the
        # process never exits (seen: pytest hung after its summary, its main thread
        # in multiprocessing.queues._finalize_join, the feeder in send_bytes). What
        # is still queued for a learner that is gone is worth nothing: never join.
        self._inbox.cancel_join_thread()
        self._stopped = False
        self._proc = ctx.Process(target=_worker, name="era-learner", daemon=True,
                                 args=(config.to_dict(), self.dir, options, self._inbox, self._outbox))
        self._proc.start()

    def add(self, obs, action, reward, next_obs, terminated) -> int:
        try:
            batch = _checked_batch(self.n, obs, action, reward, next_obs, terminated)
        except TransitionError:
            self.rejected += int(np.asarray(reward).size) or 1
            raise
        self._pending.append(batch)
        self.received += len(batch[1])
        return len(batch[1])

    def poll(self) -> None:
        import queue as _queue

        if self._pending and not self._stopped:
            parts = list(zip(*self._pending))
            self._pending = []
            self._inbox.put(("data", *[np.concatenate(p) for p in parts]))
        while True:
            try:
                msg = self._outbox.get_nowait()
            except _queue.Empty:
                break
            if msg[0] == "better":
                self.best_prefix = msg[1]
                if self.on_better is not None:
                    self.on_better(msg[1], msg[2])
            elif msg[0] == "stats":
                self._stats = msg[1]
            elif msg[0] == "error":
                self.error = msg[1]
        if self.error is None and not self._proc.is_alive():
            self.error = f"learner process exited with code {self._proc.exitcode}"

    def stats(self) -> dict:
        return {**self._stats, "received": self.received, "rejected": self.rejected}

    @property
    def updates(self) -> int:
        return int(self._stats.get("updates", 0))

    @property
    def learner_pid(self) -> Optional[int]:
        """The learner process's pid (for diagnostics and fault tests)."""
        return self._proc.pid

    def stop(self, timeout: float = 30.0) -> None:
        if self._proc.is_alive():
            self.poll()
            self._inbox.put(("stop",))
            self._proc.join(timeout)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(5)
        self.poll()
        self._stopped = True
        self._inbox.close()
