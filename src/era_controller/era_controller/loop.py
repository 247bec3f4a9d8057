"""The closed loop in one process: sim_node and policy_node in one executor.

    closed_loop --n 5 --policy greedy --episodes 20 --starts report --seed 0
    python -m era_controller.loop ...          (the same)

Composes one ``sim_node`` and one ``policy_node`` per arm (``--arms 2`` puts
them in namespaces ``arm0``, ``arm1``, ...) in one EventsExecutor, prints one
line per episode (start, goal, steps, return, outcome) and a summary, and
exits when every arm has run its episodes. The nodes are the same classes
that ``ros2 run era_sim sim_node`` / ``ros2 run era_controller policy_node``
start, talking over the same topics.

``--record [DIR]`` adds one ``record_node`` (era_sim.record_node) that records
every arm's topics (actuator_state, clutch_command, transitions, episodes,
joint_states; ``/arm0/...`` with ``--arms``) into one rosbag2 bag: DIR, or a new
``rosbag2_YYYY_MM_DD-HH_MM_SS`` folder here; ``--storage mcap|sqlite3``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field
from typing import List, Optional

import numpy as np

from .argtypes import ArgumentParser


@dataclass
class LoopResult:
    """Per-episode records of one run (every arm) and its wall time."""

    episodes: List[dict] = field(default_factory=list)
    wall_s: float = 0.0
    steps: int = 0
    latency: List[dict] = field(default_factory=list)
    interrupted: bool = False    # stopped (Ctrl-C) before every episode had run
    #: when each summary arrived (perf_counter s), in the order of ``episodes``
    summary_times: List[float] = field(default_factory=list)

    def steady_steps_per_s(self) -> float:
        """Steps/s between each arm's first and last summary (its episodes
        after the first, over the time they took), summed over the arms: the
        loop's own rate, without the start (discovery, the first state) that
        ``wall_s`` includes. NaN unless every arm has two summaries."""
        by_arm: dict = {}
        for e, t in zip(self.episodes, self.summary_times):
            by_arm.setdefault(e.get("arm", 0), []).append((t, e["steps"]))
        rate = 0.0
        for runs in by_arm.values():
            if len(runs) < 2 or runs[-1][0] <= runs[0][0]:
                return float("nan")
            rate += sum(steps for _, steps in runs[1:]) / (runs[-1][0] - runs[0][0])
        return rate if by_arm else float("nan")

    @property
    def returns(self) -> np.ndarray:
        return np.array([e["return"] for e in self.episodes])

    def summary(self) -> dict:
        r = self.returns
        n = len(r)
        return {
            "episodes": n,
            "mean_return": float(r.mean()) if n else float("nan"),
            "stderr": float(r.std(ddof=1) / math.sqrt(n)) if n > 1 else float("nan"),
            "success_rate": float(np.mean([e["outcome"] == "GOAL_REACHED" for e in self.episodes])) if n else 0.0,
            "mean_steps": float(np.mean([e["steps"] for e in self.episodes])) if n else float("nan"),
            "steps": self.steps,
            "wall_s": self.wall_s,
            "steps_per_s": self.steps / self.wall_s if self.wall_s > 0 else float("nan"),
        }


def _param(name, value):
    from rclpy.parameter import Parameter

    return Parameter(name, value=value)


def run_loop(n: int = 5, policy: str = "greedy", episodes: int = 10, seed: int = 0,
             starts: str = "report", mode: str = "lockstep", arms: int = 1,
             checkpoint: str = "", k: int = 0, control_rate: Optional[float] = None,
             params_file: str = "", max_episode_steps: Optional[int] = None,
             on_episode=None, timeout: Optional[float] = None, extra_nodes=None,
             context=None) -> LoopResult:
    """Run the loop until every arm has run ``episodes``; return what happened.

    ``on_episode(arm, EpisodeSummary)`` is called for each summary (printing).
    ``extra_nodes(context, namespaces) -> [Node]`` adds nodes (e.g. a recorder).
    ``context``: an initialised rclpy Context to use (tests); else one is made.
    ``control_rate``, ``max_episode_steps``: ``None`` takes the actuator YAML's.
    """
    import rclpy
    from rclpy.node import Node
    from rclpy.task import Future

    from era_msgs.msg import EpisodeSummary
    from era_sim.model import Outcome
    from era_sim.dds import prepare_process
    from era_sim.rosutil import STREAM_QOS, StopSignals, close_node, make_executor
    from era_sim.sim_node import SimNode

    from .policy_node import PolicyNode

    own_context = context is None
    if own_context:
        prepare_process()  # DDS on loopback, before our participant exists
        context = rclpy.Context()
        from rclpy.signals import SignalHandlerOptions

        # signals are handled by the loop below (StopSignals), not by rclpy
        rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    executor = make_executor(context)
    namespaces = [f"arm{i}" for i in range(arms)] if arms > 1 else [""]
    nodes = []
    result = LoopResult()
    try:
        sims, policies = [], []
        # extra nodes (a recorder) first, so they hear the very first messages
        if extra_nodes is not None:
            nodes += list(extra_nodes(context, namespaces))
        for arm, ns in enumerate(namespaces):
            # the controller first, so the first state finds it listening
            # strict: a policy that does not load fails the run (the user asked for it), no fallback
            pol = PolicyNode(namespace=ns, context=context, strict=True, parameter_overrides=[
                _param("n", n), _param("params_file", params_file), _param("policy", policy),
                _param("checkpoint", checkpoint), _param("k", k)])
            overrides = [_param("n", n), _param("params_file", params_file), _param("mode", mode),
                         # arm i draws its starts with seed + i: arms are not copies of each other
                         _param("seed", seed + arm if seed >= 0 else seed), _param("episodes", episodes),
                         _param("starts", starts)]
            if control_rate is not None:
                overrides.append(_param("control_rate", float(control_rate)))
            if max_episode_steps is not None:
                overrides.append(_param("max_episode_steps", int(max_episode_steps)))
            sim = SimNode(namespace=ns, context=context, parameter_overrides=overrides)
            policies.append(pol)
            sims.append(sim)
            nodes += [pol, sim]
        listener = Node("loop_listener", context=context)
        nodes.append(listener)

        expected = episodes * arms
        all_done = Future()

        def make_cb(arm):
            def cb(msg):
                rec = {"arm": arm, "episode": msg.episode, "start_angle": msg.start_angle,
                       "start_velocity": msg.start_velocity, "goal": msg.goal, "steps": msg.steps,
                       "return": msg.episode_return, "outcome": Outcome(msg.outcome).name,
                       "policy": msg.policy}
                result.episodes.append(rec)
                result.summary_times.append(time.perf_counter())
                if on_episode is not None:
                    on_episode(rec)
                if len(result.episodes) >= expected and not all_done.done():
                    all_done.set_result(True)
            return cb

        for i, ns in enumerate(namespaces):
            topic = f"/{ns}/episodes" if ns else "/episodes"
            listener.create_subscription(EpisodeSummary, topic, make_cb(i), STREAM_QOS)
        for node in nodes:
            executor.add_node(node)
        t0 = time.perf_counter()
        # Ctrl-C / SIGTERM only set a flag (StopSignals: an exception raised
        # inside a callback called from the executor's C++ is unsafe); a 10 Hz
        # timer turns it into the end of the spin, which otherwise stays in
        # the executor (no Python round per callback) until the last summary
        with StopSignals() as stop:
            def check_stop():
                if stop.requested is not None and not all_done.done():
                    all_done.set_result(False)
            stop_timer = listener.create_timer(0.1, check_stop)
            executor.spin_until_future_complete(all_done, timeout_sec=timeout)
            listener.destroy_timer(stop_timer)
        result.interrupted = stop.requested is not None or not all_done.done()
        if not all_done.done() and stop.requested is None and timeout is not None and context.ok():
            raise TimeoutError(f"closed loop: {len(result.episodes)} of {expected} episodes "
                               f"after {timeout:.1f} s")
        result.wall_s = time.perf_counter() - t0
        # nodes that must see the whole run (a recorder) get its tail before teardown
        drain = [nd for nd in nodes if hasattr(nd, "caught_up")] if context.ok() else []
        drain_end = time.monotonic() + 5.0
        done_episodes = len(result.episodes)
        while drain and not all(nd.caught_up(done_episodes) for nd in drain) \
                and time.monotonic() < drain_end:
            executor.spin_once(timeout_sec=0.01)
        result.steps = sum(s.counters["steps"] for s in sims)
        result.latency = [p.latency_summary() for p in policies]
        return result
    finally:
        close_node(executor, *nodes)
        if own_context and context.ok():
            rclpy.shutdown(context=context)


def format_episode(rec: dict) -> str:
    return (f"{'arm%d ' % rec['arm'] if rec.get('arms', 1) > 1 else ''}episode {rec['episode']:4d}  "
            f"start {math.degrees(rec['start_angle']):7.2f} deg  goal {math.degrees(rec['goal']):7.2f} deg  "
            f"steps {rec['steps']:3d}  return {rec['return']:9.3f}  {rec['outcome']}")


def build_parser(parser: Optional[argparse.ArgumentParser] = None) -> argparse.ArgumentParser:
    p = parser or ArgumentParser(prog="closed_loop", description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=5, help="number of springs (default 5)")
    from .policies import known_specs

    p.add_argument("--policy", default="greedy",
                   help="a policy spec: " + " | ".join(known_specs()) + " (default greedy)")
    p.add_argument("--checkpoint", default="", help="checkpoint path (policy 'checkpoint')")
    p.add_argument("--k", type=int, default=0, help="Wolpertinger neighbours (0: the checkpoint's)")
    p.add_argument("--episodes", type=int, default=10, help="episodes per arm (default 10)")
    p.add_argument("--seed", type=int, default=0, help="start seed (default 0)")
    p.add_argument("--starts", choices=("report", "train"), default="report",
                   help="report: the report's test starts (clutches zero); train: training draws")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument("--control-rate", type=float, default=None,
                   help="Hz (realtime; default: the actuator YAML's control rate)")
    p.add_argument("--arms", type=int, default=1,
                   help="arms, each in its own namespace; arm i draws its starts with seed + i")
    p.add_argument("--params-file", default="", help="actuator YAML (default: packaged)")
    p.add_argument("--quiet", action="store_true", help="summary only")
    p.add_argument("--record", nargs="?", const="", default=None, metavar="DIR",
                   help="record the run into a rosbag2 bag DIR (default: a new "
                        "rosbag2_YYYY_MM_DD-HH_MM_SS folder here)")
    p.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap",
                   help="bag storage with --record (default mcap)")
    return p


def record_nodes(output: str = "", storage: str = "mcap", max_episodes: int = 0):
    """``extra_nodes`` for :func:`run_loop`: one record_node for every arm's topics.
    Returns (factory, holder); holder["node"] is the RecordNode once made."""
    holder = {}

    def factory(context, namespaces):
        from era_sim.record_node import DEFAULT_TOPICS, RecordNode

        topics = [f"/{ns}/{t}" if ns else f"/{t}" for ns in namespaces for t in DEFAULT_TOPICS]
        node = RecordNode(context=context, parameter_overrides=[
            _param("output", output), _param("storage", storage), _param("topics", topics),
            _param("max_episodes", max_episodes)])
        holder["node"] = node
        return [node]
    return factory, holder


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("run", help="the closed loop (sim_node + policy_node) in one process")
    build_parser(p)
    p.set_defaults(func=run_command)


def main(argv=None) -> int:
    return run_command(build_parser().parse_args(argv))


def run_command(args) -> int:
    if args.episodes < 1:
        print("closed_loop: --episodes must be >= 1", file=sys.stderr)
        return 2
    print(f"closed loop: n={args.n} policy={args.policy} mode={args.mode} starts={args.starts} "
          f"seed={args.seed} episodes={args.episodes} arms={args.arms}")

    def show(rec):
        if not args.quiet:
            rec = dict(rec, arms=args.arms)
            print(format_episode(rec), flush=True)

    extra, holder = None, {}
    record = getattr(args, "record", None)
    if record is not None:
        from era_sim.bag import BagError, new_bag_path

        try:
            bag_path = new_bag_path(record)  # refuse an existing bag before running
        except BagError as exc:
            print(f"closed_loop: {exc}", file=sys.stderr)
            return 2
        extra, holder = record_nodes(str(bag_path), getattr(args, "storage", "mcap"))
    try:
        res = run_loop(n=args.n, policy=args.policy, episodes=args.episodes, seed=args.seed,
                       starts=args.starts, mode=args.mode, arms=args.arms, checkpoint=args.checkpoint,
                       k=args.k, control_rate=args.control_rate, params_file=args.params_file,
                       on_episode=show, extra_nodes=extra)
    except (ValueError, OSError) as exc:
        print(f"closed_loop: {exc}", file=sys.stderr)
        return 2
    s = res.summary()
    lat = res.latency[0]
    if res.interrupted:
        print(f"interrupted after {s['episodes']} of {args.episodes * args.arms} episodes")
    policy_names = sorted({e["policy"] for e in res.episodes})
    spread = (f"+- {s['stderr']:.3f} s.e." if math.isfinite(s["stderr"])
              else f"{'one episode' if s['episodes'] == 1 else 'no episode'}: no s.e.")
    print(f"summary: {s['episodes']} episode{'' if s['episodes'] == 1 else 's'}  mean return {s['mean_return']:.3f} "
          f"({spread})  success {100 * s['success_rate']:.1f}%  "
          f"mean steps {s['mean_steps']:.1f}  policy {', '.join(policy_names)}")
    timed = (f"decision latency p50 {lat['p50_us']} us, p99 {lat['p99_us']} us, max {lat['max_us']} us"
             if lat["decisions"] else "no decision")
    print(f"         {s['steps']} control steps in {s['wall_s']:.2f} s ({s['steps_per_s']:.0f} steps/s); {timed}")
    rec = holder.get("node")
    if rec is not None:
        w = rec.writer
        print(f"recorded: {w.message_count} messages ({w.counters_total_bytes()} B of messages) in {rec.path} "
              f"({w.storage}, {len(w.files)} file(s)); read it with `era bag episodes {rec.path}`")
    return 130 if res.interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
