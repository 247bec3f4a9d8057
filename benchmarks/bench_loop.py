"""Closed-loop benchmark: lockstep steps/s and realtime period jitter.

    source env.sh && python benchmarks/bench_loop.py [--quick] [--typed] [--wake]

Prints, first, the ceiling: a minimal rclpy ping-pong (``std_msgs/UInt64``
both ways, the nodes' executor and command QoS) in one process and across
two, round trips/s; then, for greedy at n = 5 and 10 (and ``random`` with
``--random``, whose decision costs next to nothing), each lockstep figure as
a fraction of the same-run ping-pong (one lockstep step is one round trip:
state out, command back):
- lockstep control steps/s with sim_node and policy_node in one process
  (one EventsExecutor), and in two processes (sim_node in a subprocess,
  talking over DDS on loopback);
- realtime at 20 Hz and 500 Hz: timer period jitter p50/p99/max and missed
  deadlines (periods over 1.5x nominal), with greedy answering every state.
With ``--realtime-khz [--seconds 60]``, instead: realtime at 1 kHz with
sim_node and policy_node in two processes, beside a same-run bare-timer
ceiling, with what missed each deadline (benchmarks/bench_realtime.py, which
it runs). With ``--wake``, first the cost of one ``publish()`` to a reader in another
process, with the reader's CPU busy (back to back) and idle (after a 2 ms
pause): what a two-process lockstep hop pays for waking the other side.
Figures, not assertions: the machine is shared and noisy.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

from era_sim.dds import prepare_process  # noqa: E402

prepare_process()  # DDS on loopback, no shared memory (era_sim/dds.py)
os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))


PING_TOPIC, PONG_TOPIC = "bench_ping", "bench_pong"


def _ponger(node):
    """Answer every ping with the same number on the pong topic."""
    from std_msgs.msg import UInt64

    from era_sim.rosutil import COMMAND_QOS
    pub = node.create_publisher(UInt64, PONG_TOPIC, COMMAND_QOS)
    node.create_subscription(UInt64, PING_TOPIC, pub.publish, COMMAND_QOS)
    return pub


def _pong_main(seconds: float) -> int:
    """--pong: the other process of ping_pong(two=True)."""
    return _serve("bench_pong", _ponger, seconds)


def _serve(name: str, setup, seconds: float) -> int:
    """A node ``name`` of its own process, ``setup(node)`` giving it its
    entities, spun for ``seconds``."""
    import rclpy

    from era_sim.rosutil import make_executor
    rclpy.init()
    ex = make_executor()
    node = rclpy.create_node(name)
    setup(node)
    ex.add_node(node)
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        ex.spin_once(timeout_sec=0.1)
    node.destroy_node()
    ex.shutdown()
    rclpy.shutdown()
    return 0


def ping_pong(two: bool, round_trips: int = 5000) -> dict:
    """Round trips/s of UInt64 ping -> pong -> ping, the next ping sent from the
    pong's callback (as the lockstep loop sends the next state from the
    command's): in one process (both nodes on one executor) or with the pong
    in a subprocess. Best of three runs."""
    import rclpy
    from std_msgs.msg import UInt64

    from era_sim.rosutil import COMMAND_QOS, make_executor

    rclpy.init()
    ex = make_executor()
    node = rclpy.create_node("bench_ping")
    pub = node.create_publisher(UInt64, PING_TOPIC, COMMAND_QOS)
    state = {"k": 0, "target": 0}

    def on_pong(msg):
        state["k"] = msg.data + 1
        if state["k"] < state["target"]:
            pub.publish(UInt64(data=state["k"]))
    sub = node.create_subscription(UInt64, PONG_TOPIC, on_pong, COMMAND_QOS)
    ex.add_node(node)
    other = None
    if two:
        other = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--pong", "120"])
    else:
        pong_node = rclpy.create_node("bench_pong")
        _ponger(pong_node)
        ex.add_node(pong_node)
    best = 0.0
    try:
        deadline = time.monotonic() + 30
        while (pub.get_subscription_count() == 0 or sub.get_publisher_count() == 0) and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        for rep_i in range(4):                  # the first: warm-up
            start_k = state["k"]
            state["target"] = start_k + round_trips
            t0 = time.perf_counter()
            pub.publish(UInt64(data=start_k))
            t_end = time.monotonic() + 60
            while state["k"] < state["target"] and time.monotonic() < t_end:
                ex.spin_once(timeout_sec=0.05)
            rate = (state["k"] - start_k) / (time.perf_counter() - t0)
            if rep_i:
                best = max(best, rate)
    finally:
        if other is not None:
            other.kill()
            other.wait()
        ex.shutdown()
        rclpy.shutdown()
    return {"round_trips_per_s": best}


def one_process(n: int, episodes: int, policy: str = "greedy") -> dict:
    """Best of three runs; also the process CPU time per step (all threads),
    which a busy machine inflates less than the wall time."""
    from era_controller.loop import run_loop

    run_loop(n=n, episodes=3, seed=1, policy=policy)  # warm-up (imports, discovery)
    best = None
    for _ in range(3):
        c0 = time.process_time()
        res = run_loop(n=n, episodes=episodes, seed=0, starts="train", policy=policy)
        cpu = time.process_time() - c0
        r = res.summary() | {"latency": res.latency[0], "cpu_us_per_step": 1e6 * cpu / res.steps}
        if best is None or r["steps_per_s"] > best["steps_per_s"]:
            best = r
    return best


def two_processes(n: int, episodes: int, controller: str = "", policy: str = "greedy") -> dict:
    """sim_node in a subprocess; policy_node and a listener here. ``controller``
    '' (sim_node's default: it binds its controller, on a SingleThreadedExecutor)
    or ``any`` (no binding: the EventsExecutor)."""
    import rclpy
    from rclpy.parameter import Parameter

    from era_msgs.msg import EpisodeSummary
    from era_sim.rosutil import STREAM_QOS, make_executor
    from era_controller.policy_node import PolicyNode

    rclpy.init()
    executor = make_executor()
    pol = PolicyNode(parameter_overrides=[Parameter("n", value=n), Parameter("policy", value=policy)])
    listener = rclpy.create_node("bench_listener")
    got = []
    listener.create_subscription(EpisodeSummary, "episodes", lambda m: got.append((time.perf_counter(), m.steps)),
                                 STREAM_QOS)
    executor.add_node(pol)
    executor.add_node(listener)
    sim = subprocess.Popen([sys.executable, "-m", "era_sim.sim_node", "--ros-args", "-p", f"n:={n}",
                            "-p", f"episodes:={episodes}", "-p", "seed:=0", "-p", "starts:=train",
                            "--log-level", "warn"] + (["-p", f"controller:={controller}"] if controller else []))
    try:
        deadline = time.monotonic() + 300
        while len(got) < episodes and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
    finally:
        sim.wait(timeout=60)
        lat = pol.latency_summary()
        pol.destroy_node()
        listener.destroy_node()
        executor.shutdown()
        rclpy.shutdown()
    # rate between the first and the last summary (excludes start-up and discovery)
    steps = sum(s for _, s in got[1:])
    wall = got[-1][0] - got[0][0]
    return {"episodes": len(got), "steps": steps, "wall_s": wall, "steps_per_s": steps / wall,
            "latency": lat}


def realtime(n: int, rate: float, seconds: float) -> dict:
    import rclpy
    from rclpy.parameter import Parameter

    from era_sim.rosutil import make_executor
    from era_sim.sim_node import SimNode
    from era_controller.policy_node import PolicyNode

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    ex = make_executor(ctx)
    pol = PolicyNode(context=ctx, parameter_overrides=[Parameter("n", value=n)])
    sim = SimNode(context=ctx, parameter_overrides=[
        Parameter("n", value=n), Parameter("mode", value="realtime"), Parameter("control_rate", value=rate),
        Parameter("seed", value=0), Parameter("command_timeout", value=max(0.05, 5.0 / rate))])
    ex.add_node(pol)
    ex.add_node(sim)
    try:
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:  # warm-up
            ex.spin_once(timeout_sec=0.01)
        sim.reset_tick_stats()
        held0 = sim.counters["commands_held"]
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.01)
        out = sim.period_stats() | {"held": sim.counters["commands_held"] - held0}
    finally:
        pol.destroy_node()
        sim.destroy_node()
        ex.shutdown()
        rclpy.shutdown(context=ctx)
    return out


def _reader(seconds: float) -> int:
    """--reader: a subscriber in its own process, for publish_cost()."""
    from era_msgs.msg import ClutchCommand
    from era_sim.rosutil import COMMAND_QOS

    return _serve("bench_reader", lambda node: node.create_subscription(
        ClutchCommand, "bench_wake", lambda data: None, COMMAND_QOS, raw=True), seconds)


def publish_cost(samples: int = 1000) -> dict:
    """p50 of one publish() of a ClutchCommand (bytes) to a reader in another
    process: back to back (the reader's CPU stays busy) and after a 2 ms pause
    (it has gone idle)."""
    import numpy as np
    import rclpy

    from era_msgs.msg import ClutchCommand
    from era_sim import cdr
    from era_sim.rosutil import COMMAND_QOS

    rclpy.init()
    node = rclpy.create_node("bench_writer")
    pub = node.create_publisher(ClutchCommand, "bench_wake", COMMAND_QOS)
    data = cdr.encode_command(0, 0, "era_joint", 0, 0, 5, [True, False, True, False, False], "greedy")
    reader = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--reader", "60"])
    out = {}
    try:
        deadline = time.monotonic() + 30
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)
        for label, pause in (("busy", 0.0), ("idle", 0.002)):
            ts = []
            for _ in range(samples):
                t = time.perf_counter()
                pub.publish(data)
                ts.append(time.perf_counter() - t)
                if pause:
                    time.sleep(pause)
            out[label] = round(float(np.median(ts)) * 1e6, 1)
    finally:
        reader.kill()
        reader.wait()
        node.destroy_node()
        rclpy.shutdown()
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer episodes, shorter realtime runs")
    ap.add_argument("--typed", action="store_true",
                    help="also run the one-process loop with rclpy's typed messages (ERA_FAST_CDR=0)")
    ap.add_argument("--wake", action="store_true",
                    help="first, publish() to another process with its CPU busy and idle")
    ap.add_argument("--random", action="store_true",
                    help="also the lockstep loop with the random policy (the loop's own plumbing)")
    ap.add_argument("--realtime-khz", action="store_true",
                    help="only realtime at 1 kHz, two processes (benchmarks/bench_realtime.py)")
    ap.add_argument("--seconds", type=float, default=60.0, help="with --realtime-khz: each run's length (60)")
    ap.add_argument("--reader", type=float, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--pong", type=float, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.reader is not None:
        return _reader(args.reader)
    if args.pong is not None:
        return _pong_main(args.pong)
    if args.realtime_khz:
        return subprocess.call([sys.executable, os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                                             "bench_realtime.py"), "--seconds", str(args.seconds)])
    episodes = 60 if args.quick else 300
    seconds = 3.0 if args.quick else 10.0
    print(f"executor: {os.environ.get('ERA_EXECUTOR', 'events')}; cores: {os.cpu_count()}")
    if args.wake:
        r = publish_cost()
        print(f"== publish() to a reader in another process (p50): its CPU busy {r['busy']} us, "
              f"idle (after a 2 ms pause) {r['idle']} us")
    ceiling = {two: ping_pong(two)["round_trips_per_s"] for two in (False, True)}
    print(f"== ceiling: rclpy ping-pong (UInt64, command QoS): one process {ceiling[False]:8.0f} round trips/s, "
          f"two processes {ceiling[True]:8.0f} round trips/s")
    for policy in (("greedy", "random") if args.random else ("greedy",)):
        print(f"== lockstep, {policy} (train starts, seed 0); x = fraction of the same-run ping-pong")
        for n in (5, 10):
            for typed in ((False, True) if args.typed else (False,)):
                # typed: rclpy's message objects instead of era_sim.cdr's bytes (the ratio)
                os.environ["ERA_FAST_CDR"] = "0" if typed else "1"
                r = one_process(n, episodes, policy)
                print(f"  n={n:2d} one process{' (typed msgs)' if typed else ''}: {r['steps_per_s']:8.0f} steps/s "
                      f"= x{r['steps_per_s'] / ceiling[False]:.2f}  ({r['steps']} steps in {r['wall_s']:.2f} s, "
                      f"{r['cpu_us_per_step']:.0f} us CPU a step; decision p50 {r['latency']['p50_us']} us, "
                      f"p99 {r['latency']['p99_us']} us)")
            os.environ["ERA_FAST_CDR"] = "1"
            for controller, what in (("", "controller bound"), ("any", "controller:=any")):
                r = two_processes(n, episodes, controller, policy)
                print(f"  n={n:2d} two processes ({what}): {r['steps_per_s']:8.0f} steps/s = "
                      f"x{r['steps_per_s'] / ceiling[True]:.2f}  ({r['steps']} steps in {r['wall_s']:.2f} s; "
                      f"decision p50 {r['latency']['p50_us']} us, p99 {r['latency']['p99_us']} us)")
    print("== realtime, greedy, one process")
    for n in (5,):
        for rate in (20.0, 500.0):
            r = realtime(n, rate, seconds)
            print(f"  n={n} {rate:5.0f} Hz: {r['ticks']} ticks  jitter p50 {r['jitter_p50_us']} us, "
                  f"p99 {r['jitter_p99_us']} us, max {r['jitter_max_us']} us; missed deadlines "
                  f"{r['missed_deadlines']}; held (no fresh command) {r['held']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
