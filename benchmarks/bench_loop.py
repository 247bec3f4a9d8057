"""Closed-loop benchmark: lockstep steps/s and realtime period jitter.

    source env.sh && python benchmarks/bench_loop.py [--quick] [--typed] [--wake]

Prints, first, what one spin of rclpy's SingleThreadedExecutor costs with
nothing ready (sim_node's executor when it binds its controller: one spin a
lockstep step) for sim_node, for sim_node with rclpy's default QoS-event
handlers (one Python Waitable per publisher and subscription, tested on every
spin; sim_node leaves them out: era_sim.rosutil.GraphQosEvents) and for a
bare node. Then the ceiling: a minimal rclpy ping-pong (``std_msgs/UInt64``
both ways, the nodes' executor and QoS) in one process and across two, round
trips/s, and across two with the ping's side (the simulator's) on rclpy's
SingleThreadedExecutor taking each pong with its MessageInfo (what sim_node
runs when it binds its controller, its default: the ceiling the bound
two-process loop is held to; the EventsExecutor cannot give a MessageInfo);
beside it the same ping-pong with the loop's own two messages as
bytes and no work (the loop's plumbing alone), and with the least work any
lockstep step does (read the command as the nodes do, one model step, pack
the state on one side; decode, the observation array, a random draw, pack
the command as the nodes do on the other): the floor of a Python loop,
without the nodes' checks and books. It is measured again for n = 5 and 10
just before each one-process random run (the nodes' step beyond it is
printed), and with greedy's own decision in one and in two processes (the
floor under greedy's x1.25 target). Then, for ``random`` (whose
decision costs next to nothing: the figure is the loop's own plumbing) and
greedy at n = 5 and 10, each lockstep figure as a fraction of the same-run
ping-pong (one lockstep step is one round trip: state out, command back):
- lockstep control steps/s with sim_node and policy_node in one process
  (one EventsExecutor), and where a step's time goes there (sim_node's
  callback, policy_node's, the executor and DDS);
- the same in two processes (sim_node in a subprocess, talking over DDS on
  loopback);
- for greedy, each step against the round trip plus greedy's own decision
  (timed alone in the same run): the target is at most x1.25;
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

from benchlib import record  # noqa: E402
from era_sim.dds import prepare_process  # noqa: E402

prepare_process()  # DDS on loopback, no shared memory (era_sim/dds.py)
os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))


PING_TOPIC, PONG_TOPIC = "bench_ping", "bench_pong"
#: where the bound two-process figures run: sim_node binding its controller (its default)
BOUND_WHERE = "two processes, the simulator's side on a SingleThreadedExecutor with MessageInfo"


def _messages():
    """One ActuatorState and one ClutchCommand (n = 5) as the codec packs them."""
    from era_sim import cdr
    from era_sim.layout import bit_list
    state = cdr.encode_state(0, 0, "era_joint", 0, 0, 0.1, 0.2, 0.3, 0.4, [0.001] * 5, [-1.5] * 5,
                             [True, False, True, False, False], -0.04, 0, 0.3)
    return state, cdr.encode_command(0, 0, "era_joint", 0, 0, 5, bit_list(5, 5), "random", 0.0)


def _clutch_bits(n: int) -> list:
    """Each action's clutches as the codec packs them (era_sim.layout's bits)."""
    from era_sim.layout import bit_list
    return [bit_list(a, n) for a in range(1 << n)]


def _least_controller(n: int = 5, policy: str = "random"):
    """The least any lockstep controller does with a state's bytes: decode
    them, build the observation array a policy takes, decide (``random``: a
    draw as that policy makes it; otherwise ``policy.act``, the node's
    decision), pack the command (the nodes' way: ``cdr.CommandPacker``
    after the state's head). Returns ``bytes -> bytes``."""
    import numpy as np

    from era_sim import cdr
    from era_sim.layout import observation_layout
    lay, rng, packer = observation_layout(n), np.random.default_rng(0), cdr.CommandPacker(n)
    decide = None
    if policy != "random":
        from era_controller.policies import load_policy
        decide = load_policy(policy, n=n).act

    def answer(data):
        v = cdr.decode_state(data, n)
        obs = np.array(lay.values(v.clutches, v.spring_displacement, v.angle, v.velocity, v.goal), dtype=np.float64)
        a = int(rng.integers(0, 1 << n, dtype=np.int64)) if decide is None else int(decide(obs))
        return packer.pack(v.head, v.episode, v.step, a, policy)
    return answer


def _least_start(p) -> tuple:
    """The least simulator's start (x, theta, omega, goal), for actuator ``p``."""
    return (-p.r * 0.1).tolist(), 0.1, 0.0, 0.5


def _least_simulator(n: int = 5):
    """The least any lockstep simulator does with a command's bytes: read
    them (the nodes' way: ``cdr.CommandMatcher`` on the head it sent, a
    decode when that does not know them), step the arm once
    (``ERAModel.step_one``, a new start when it ends), pack the next state
    after its head (its spring_force field carries the displacements: the
    same bytes, no force computed). No checks. Returns ``bytes -> bytes``."""
    from era_sim import cdr
    from era_sim.model import ERAModel, Outcome
    from era_sim.params import load_params
    p = load_params(n)
    model = ERAModel(p)
    start = _least_start(p)
    arm = {"state": start, "step": 0}
    bits = _clutch_bits(n)
    matcher, head = cdr.CommandMatcher(), cdr.head(0, 0, "era_joint")    # every state's head: one stamp

    def answer(data):
        known = matcher.match(data, head)
        if known is None:
            c = cdr.decode_command(data)
            matcher.learn(data, c)
            episode, action = c.episode, c.action
        else:
            episode, action = known[0], known[2]
        x, th, om, goal = arm["state"]
        r = model.step_one(x, th, om, goal, action)
        ended = r.outcome != Outcome.RUNNING
        arm["state"] = start if ended else (r.x, r.theta, r.omega, goal)
        arm["step"] = 0 if ended else arm["step"] + 1
        return cdr.encode_state_after(head, episode, arm["step"], r.theta, r.omega, goal, r.torque, r.x, r.x,
                                      bits[action], r.reward, r.outcome)
    return answer


def _first_state(n: int) -> bytes:
    """An ActuatorState for n springs (the least simulator's start) as the codec packs it."""
    from era_sim import cdr
    from era_sim.params import load_params
    x, theta, omega, goal = _least_start(load_params(n))
    return cdr.encode_state(0, 0, "era_joint", 0, 0, theta, omega, goal, 0.0, x, x, [False] * n, 0.0, 0)


def _ponger(node, raw: bool = False, work: bool = False, n: int = 5, policy: str = "random"):
    """Answer every ping on the pong topic, with the nodes' QoS (the ping as
    the state topic: STATE_QOS out, STATE_LISTENER_QOS in; the pong as the
    command topic): the same UInt64 (typed), or a ClutchCommand's bytes
    (``raw``, as the nodes publish; ``work``: the command
    :func:`_least_controller` makes of the state)."""
    from std_msgs.msg import UInt64

    from era_msgs.msg import ActuatorState, ClutchCommand
    from era_sim.rosutil import COMMAND_QOS, STATE_LISTENER_QOS
    if work:
        answer = _least_controller(n, policy)
        pub = node.create_publisher(ClutchCommand, PONG_TOPIC, COMMAND_QOS)
        node.create_subscription(ActuatorState, PING_TOPIC, lambda data: pub.publish(answer(data)),
                                 STATE_LISTENER_QOS, raw=True)
    elif raw:
        command = _messages()[1]
        pub = node.create_publisher(ClutchCommand, PONG_TOPIC, COMMAND_QOS)
        node.create_subscription(ActuatorState, PING_TOPIC, lambda data: pub.publish(command),
                                 STATE_LISTENER_QOS, raw=True)
    else:
        pub = node.create_publisher(UInt64, PONG_TOPIC, COMMAND_QOS)
        node.create_subscription(UInt64, PING_TOPIC, pub.publish, STATE_LISTENER_QOS)
    return pub


def _pong_main(seconds: float, raw: bool, work: bool = False, n: int = 5, policy: str = "random") -> int:
    """--pong / --pong-raw / --pong-work (with --pong-n, --pong-policy): the other process of ping_pong(two=True)."""
    return _serve("bench_pong", lambda node: _ponger(node, raw, work, n, policy), seconds)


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


def ping_pong(two: bool, round_trips: int = 5000, raw: bool = False, work: bool = False, n: int = 5,
              policy: str = "random", bound: bool = False) -> dict:
    """Round trips/s of ping -> pong -> ping, the next ping sent from the
    pong's callback (as the lockstep loop sends the next state from the
    command's), with the nodes' executor and QoS: in one process (both nodes
    on one executor) or with the pong in a subprocess. ``raw``: the loop's
    own two messages as bytes (an ActuatorState out, a ClutchCommand back)
    instead of ``std_msgs/UInt64``: the loop's plumbing with no work at all.
    ``work`` (with ``raw``): each side does the least a lockstep loop must
    (:func:`_least_simulator`, :func:`_least_controller`): the loop's floor
    in Python, without the nodes' checks and bookkeeping, for ``n`` springs,
    deciding as ``policy`` does (``random``: its draw). ``bound`` (two
    processes): the ping's side, the simulator's, on rclpy's
    SingleThreadedExecutor, taking each pong with its MessageInfo, as sim_node
    does when it binds its controller (its default): that loop's ceiling and
    floor. Best of three runs."""
    import rclpy
    from std_msgs.msg import UInt64

    from era_msgs.msg import ActuatorState, ClutchCommand
    from era_sim.rosutil import COMMAND_QOS, STATE_QOS, make_executor

    if bound and not two:
        raise ValueError("ping_pong: bound is a two-process configuration (sim_node in its own process)")
    rclpy.init()
    ex = make_executor(kind="single" if bound else None)
    node = rclpy.create_node("bench_ping")
    state = {"k": 0, "target": 0}
    if raw:
        ping_bytes = _first_state(n) if work else _messages()[0]
        pub = node.create_publisher(ActuatorState, PING_TOPIC, STATE_QOS)
        simulate = _least_simulator(n) if work else None

        def send(k):
            pub.publish(ping_bytes)

        def on_pong(data):
            state["k"] += 1
            if state["k"] < state["target"]:
                pub.publish(simulate(data) if work else ping_bytes)
        sub = node.create_subscription(ClutchCommand, PONG_TOPIC, (lambda data, info: on_pong(data)) if bound
                                       else on_pong, COMMAND_QOS, raw=True)
    else:
        pub = node.create_publisher(UInt64, PING_TOPIC, STATE_QOS)

        def send(k):
            pub.publish(UInt64(data=k))

        def on_pong(msg):
            state["k"] = msg.data + 1
            if state["k"] < state["target"]:
                send(state["k"])
        sub = node.create_subscription(UInt64, PONG_TOPIC, (lambda msg, info: on_pong(msg)) if bound else on_pong,
                                       COMMAND_QOS)
    ex.add_node(node)
    other = None
    if two:
        other = subprocess.Popen([sys.executable, os.path.abspath(__file__),
                                  "--pong-work" if work else "--pong-raw" if raw else "--pong", "120",
                                  "--pong-n", str(n), "--pong-policy", policy])
    else:
        pong_node = rclpy.create_node("bench_pong")
        _ponger(pong_node, raw, work, n, policy)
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
            send(start_k)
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
    """Best of three runs, each its rate between the first and the last
    summary (as the two-process figure: without the start and discovery);
    also the process CPU time per step (all threads, the whole run), which a
    busy machine inflates less than the wall time."""
    from era_controller.loop import run_loop

    run_loop(n=n, episodes=3, seed=1, policy=policy)  # warm-up (imports, discovery)
    best = None
    for _ in range(3):
        c0 = time.process_time()
        res = run_loop(n=n, episodes=episodes, seed=0, starts="train", policy=policy)
        cpu = time.process_time() - c0
        r = res.summary() | {"latency": res.latency[0], "cpu_us_per_step": 1e6 * cpu / res.steps,
                             "steps_per_s": res.steady_steps_per_s()}
        b = None if best is None else best["steps_per_s"]
        if b is None or b != b or r["steps_per_s"] > b:   # a NaN best (one summary) is replaced
            best = r
    return best


def callback_parts(n: int, episodes: int, policy: str) -> dict:
    """Where a one-process step goes: us a step in sim_node's command callback
    (judge, step the arm, publish the state) and in policy_node's state
    callback (read, decide, publish the command), each wrapped in
    perf_counter calls in a run of its own (the wrapping costs about a
    microsecond); the rest of the step is the executor and DDS."""
    from era_controller.loop import run_loop
    from era_controller.policy_node import PolicyNode
    from era_sim.sim_node import SimNode

    spent = {"sim": 0.0, "policy": 0.0}
    wrapped = [(SimNode, "_on_command_bytes", "sim"), (PolicyNode, "_on_state_bytes", "policy")]
    originals = [getattr(cls, name) for cls, name, _ in wrapped]

    def timed(f, key):
        def g(self, *a):
            t = time.perf_counter()
            try:
                return f(self, *a)
            finally:
                spent[key] += time.perf_counter() - t
        return g
    for (cls, name, key), f in zip(wrapped, originals):
        setattr(cls, name, timed(f, key))
    try:
        res = run_loop(n=n, episodes=episodes, seed=0, starts="train", policy=policy)
    finally:
        for (cls, name, _), f in zip(wrapped, originals):
            setattr(cls, name, f)
    step = 1.0 / res.steady_steps_per_s()    # as one_process times it
    return {"step_us": 1e6 * step, "sim_us": 1e6 * spent["sim"] / res.steps,
            "policy_us": 1e6 * spent["policy"] / res.steps}


def decision_us(n: int, policy: str, states: int = 2000) -> float:
    """The mean of one ``policy.act`` (us; the mean, as the step it is set
    against is a mean) on the states the loop meets (train starts, seed 0,
    the policy's own actions): the decision alone."""
    import numpy as np

    from era_controller.policies import load_policy
    from era_sim.env import ERAEnv

    pol, env = load_policy(policy, n=n), ERAEnv(n=n, starts="train")
    obs, _ = env.reset(seed=0)
    ts, ep = [], 0
    while len(ts) < states:
        t = time.perf_counter()
        a = pol.act(obs)
        ts.append(time.perf_counter() - t)
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            ep += 1
            obs, _ = env.reset(seed=ep)
    return 1e6 * float(np.mean(ts))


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


def spin_cost(n: int = 5, spins: int = 2000) -> dict:
    """us per ``spin_once(timeout_sec=0)`` with nothing ready, on rclpy's
    SingleThreadedExecutor (sim_node's when it binds its controller: one such
    spin a lockstep step): sim_node as it is (no QoS-event Waitables,
    rosutil.GraphQosEvents), sim_node with rclpy's default event handlers on
    every publisher and subscription (as before), and a bare node with one
    subscription (the ping-pong's). Interleaved, 5 rounds; the medians."""
    import statistics

    import rclpy
    from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from std_msgs.msg import UInt64

    from era_sim.sim_node import SimNode

    class DefaultEvents(SimNode):
        """sim_node with rclpy's default QoS-event handlers (explicit callbacks are kept as given)."""

        def create_publisher(self, *args, event_callbacks=None, **kwargs):
            return super().create_publisher(*args, event_callbacks=event_callbacks or PublisherEventCallbacks(),
                                            **kwargs)

        def create_subscription(self, *args, event_callbacks=None, **kwargs):
            return super().create_subscription(
                *args, event_callbacks=event_callbacks or SubscriptionEventCallbacks(), **kwargs)

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    over = [Parameter("n", value=n), Parameter("episodes", value=0)]
    nodes = {"sim_node": SimNode("spin_sim", message_info=True, context=ctx, parameter_overrides=over),
             "defaults": DefaultEvents("spin_sim_defaults", message_info=True, context=ctx,
                                       parameter_overrides=over),
             "bare": rclpy.create_node("spin_bare", context=ctx)}
    nodes["bare"].create_subscription(UInt64, "spin_bare", lambda m: None, 10)
    executors = {}
    for key, node in nodes.items():
        executors[key] = SingleThreadedExecutor(context=ctx)
        executors[key].add_node(node)
    got = {key: [] for key in nodes}
    try:
        for _ in range(6):                   # the first round: warm-up
            for key, ex in executors.items():
                t = time.perf_counter()
                for _ in range(spins // 5):
                    ex.spin_once(timeout_sec=0)
                got[key].append(1e6 * (time.perf_counter() - t) / (spins // 5))
        waitables = {key: len(list(node.waitables)) for key, node in nodes.items()}
    finally:
        for ex in executors.values():
            ex.shutdown()
        for node in nodes.values():
            node.destroy_node()
        rclpy.shutdown(context=ctx)
    return {key: statistics.median(v[1:]) for key, v in got.items()} | {"waitables": waitables}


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


def bare_timer(rate: float, seconds: float) -> dict:
    """A timer at ``rate`` doing nothing but note when it ran, on the nodes'
    executor in this process: the same-run ceiling of :func:`realtime`."""
    import rclpy

    from era_sim import rt
    from era_sim.rosutil import make_executor

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    ex = make_executor(ctx)
    node = rclpy.create_node("bench_bare_timer", context=ctx)
    starts = []
    node.create_timer(1.0 / rate, lambda: starts.append(time.monotonic_ns()))
    ex.add_node(node)
    try:
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.01)
    finally:
        node.destroy_node()
        ex.shutdown()
        rclpy.shutdown(context=ctx)
    return rt.jitter_stats(starts[1:], 1.0 / rate)     # from the second: the first period starts at creation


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


def _record_loop(key: str, what: str, rate: float, ceiling: float, where: str, policy: str,
                 readme: bool = False) -> None:
    """A lockstep rate against the same-run ping-pong; random's carries the issue's x0.50 target."""
    ratio = rate / ceiling
    record(key, what, rate, "steps/s", baseline=ceiling, baseline_unit="round trips/s",
           baseline_what=f"UInt64 ping-pong, {where}",
           ratio=ratio, ratio_what="the ping-pong", target=">= x0.50" if policy == "random" else "",
           met=bool(ratio >= 0.5) if policy == "random" else None, readme=readme)


def _print_step_parts(key: str, what: str, step_us: float, rtt_us: float, decision: "float | None",
                      readme: bool = False) -> None:
    """The greedy target: a step costs at most the round trip plus the decision plus 25%."""
    if decision is None:
        return
    bound = rtt_us + decision
    print(f"        step {step_us:.0f} us = x{step_us / bound:.2f} of round trip {rtt_us:.1f} + decision "
          f"{decision:.1f} us (means, same run; target <= x1.25)")
    record(f"{key}_step_parts", f"{what}: its step against the round trip + greedy's decision (timed alone)",
           step_us,
           "us", baseline=bound, baseline_what=f"round trip {rtt_us:.1f} us + decision {decision:.1f} us",
           ratio=step_us / bound, ratio_what="the round trip + decision", target="<= x1.25",
           met=bool(step_us / bound <= 1.25), readme=readme)


def _least_greedy(n: int, decision: float, rtt: dict) -> None:
    """The floor of the greedy target: the least a lockstep step does with
    greedy's decision (the codec, one model step, the observation array,
    ``policy.act``; no checks, books or episode ends), against the round
    trip plus the decision, in one and in two processes, and in two with the
    simulator's side on the SingleThreadedExecutor (``rtt["bound"]``, as
    sim_node binding its controller)."""
    for two, tag, where in ((False, "one", "one process"), (True, "two", "two processes"),
                            ("bound", "two_bound", BOUND_WHERE)):
        rate = ping_pong(bool(two), round_trips=2000, raw=True, work=True, n=n, policy="greedy",
                         bound=two == "bound")["round_trips_per_s"]
        bound = rtt[two] + decision
        print(f"        the least greedy step, n = {n}, {where}: {1e6 / rate:.0f} us = x{1e6 / rate / bound:.2f} of "
              f"round trip {rtt[two]:.1f} + decision {decision:.1f} us (the floor under the x1.25 target)")
        record(f"least_greedy_n{n}_{tag}", f"the least a lockstep step does with greedy's decision (no checks, "
               f"books or episode ends), n = {n}, {where}", 1e6 / rate, "us", baseline=bound,
               baseline_what=f"round trip {rtt[two]:.1f} us + decision {decision:.1f} us", ratio=1e6 / rate / bound,
               ratio_what="the round trip + decision")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer episodes, shorter realtime runs")
    ap.add_argument("--typed", action="store_true",
                    help="also run the one-process loop with rclpy's typed messages (ERA_FAST_CDR=0)")
    ap.add_argument("--wake", action="store_true",
                    help="first, publish() to another process with its CPU busy and idle")
    ap.add_argument("--realtime-khz", action="store_true",
                    help="only realtime at 1 kHz, two processes (benchmarks/bench_realtime.py)")
    ap.add_argument("--seconds", type=float, default=60.0, help="with --realtime-khz: each run's length (60)")
    ap.add_argument("--reader", type=float, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--pong", type=float, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--pong-raw", type=float, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--pong-work", type=float, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--pong-n", type=int, default=5, help=argparse.SUPPRESS)
    ap.add_argument("--pong-policy", default="random", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.reader is not None:
        return _reader(args.reader)
    if args.pong_work is not None:
        return _pong_main(args.pong_work, raw=True, work=True, n=args.pong_n, policy=args.pong_policy)
    if args.pong is not None or args.pong_raw is not None:
        return _pong_main(args.pong if args.pong is not None else args.pong_raw, raw=args.pong is None)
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
    sc = spin_cost()
    print(f"== rclpy's SingleThreadedExecutor, one spin_once with nothing ready (sim_node's, binding its "
          f"controller, once a lockstep step): sim_node {sc['sim_node']:.1f} us ({sc['waitables']['sim_node']} "
          f"QoS-event Waitables), with rclpy's default QoS-event handlers {sc['defaults']:.1f} us "
          f"({sc['waitables']['defaults']}), a bare node with one subscription {sc['bare']:.1f} us")
    record("spin_sim_node", "one SingleThreadedExecutor spin_once with nothing ready, sim_node (n = 5, binding)",
           sc["sim_node"], "us", baseline=sc["defaults"], baseline_what="the same with rclpy's default QoS-event "
           f"handlers ({sc['waitables']['defaults']} Waitables)", ratio=sc["sim_node"] / sc["defaults"],
           ratio_what="with rclpy's default handlers")
    record("spin_bare", "one SingleThreadedExecutor spin_once with nothing ready, a bare node with one "
           "subscription", sc["bare"], "us", baseline=sc["sim_node"], baseline_what="sim_node's",
           ratio=sc["bare"] / sc["sim_node"], ratio_what="sim_node's")
    ceiling = {two: ping_pong(two)["round_trips_per_s"] for two in (False, True)}
    floor = {two: ping_pong(two, raw=True)["round_trips_per_s"] for two in (False, True)}
    least = {two: ping_pong(two, raw=True, work=True)["round_trips_per_s"] for two in (False, True)}
    # sim_node binding its controller runs on the SingleThreadedExecutor (the MessageInfo): its own ceiling
    bound_ceiling = ping_pong(True, bound=True)["round_trips_per_s"]
    bound_least = ping_pong(True, raw=True, work=True, bound=True)["round_trips_per_s"]
    rtt = {two: 1e6 / ceiling[two] for two in (False, True)}
    rtt["bound"] = 1e6 / bound_ceiling
    print(f"== ceiling: rclpy ping-pong (UInt64 typed, the nodes' executor and QoS): one process "
          f"{ceiling[False]:8.0f} round trips/s ({rtt[False]:.1f} us), two processes {ceiling[True]:8.0f} "
          f"({rtt[True]:.1f} us)")
    print(f"   two processes, the ping's side on rclpy's SingleThreadedExecutor taking each pong with its "
          f"MessageInfo (as sim_node when it binds its controller, its default): {bound_ceiling:8.0f} round trips/s "
          f"({1e6 / bound_ceiling:.1f} us, x{bound_ceiling / ceiling[True]:.2f} the EventsExecutor's); the least "
          f"step there {bound_least:8.0f} (x{bound_least / bound_ceiling:.2f})")
    record("pingpong_two_bound", f"rclpy ping-pong (UInt64), {BOUND_WHERE}", bound_ceiling, "round trips/s",
           baseline=ceiling[True], baseline_what="the EventsExecutor's", ratio=bound_ceiling / ceiling[True],
           ratio_what="the EventsExecutor's ping-pong")
    record("least_step_two_bound", "the least a lockstep step does (the nodes' codec, one model step, random draw; "
           f"no checks, books or episode ends), {BOUND_WHERE}", bound_least, "round trips/s", baseline=bound_ceiling,
           baseline_what="UInt64 ping-pong on the same executors", ratio=bound_least / bound_ceiling,
           ratio_what="that ping-pong")
    print(f"   the loop's own two messages as bytes, no work (its plumbing alone): one process "
          f"{floor[False]:8.0f} round trips/s (x{floor[False] / ceiling[False]:.2f} the UInt64 ping-pong), "
          f"two processes {floor[True]:8.0f} (x{floor[True] / ceiling[True]:.2f})")
    print(f"   the least a lockstep step does (read the command, one model step, pack the state; decode the "
          f"state, observation array, random draw, pack the command; the nodes' codec), no checks, books or "
          f"episode ends: one process {least[False]:8.0f} "
          f"round trips/s (x{least[False] / ceiling[False]:.2f}), two processes {least[True]:8.0f} "
          f"(x{least[True] / ceiling[True]:.2f})")
    for two in (False, True):
        where = "two processes" if two else "one process"
        record(f"pingpong_{'two' if two else 'one'}", f"rclpy ping-pong (UInt64), {where}", ceiling[two],
               "round trips/s")
        record(f"least_step_{'two' if two else 'one'}",
               f"the least a lockstep step does (the nodes' codec, one model step, random draw; no checks, books or "
               f"episode ends), {where}",
               least[two], "round trips/s", baseline=ceiling[two], baseline_what="UInt64 ping-pong",
               ratio=least[two] / ceiling[two], ratio_what="the UInt64 ping-pong", readme=not two)
        record(f"plumbing_{'two' if two else 'one'}", f"the loop's own messages as bytes, no work, {where}",
               floor[two], "round trips/s", baseline=ceiling[two], baseline_what="UInt64 ping-pong",
               ratio=floor[two] / ceiling[two], ratio_what="the UInt64 ping-pong")
    for policy in ("random", "greedy"):
        print(f"== lockstep, {policy} (train starts, seed 0); x = fraction of the same-run UInt64 ping-pong"
              + (" (target >= x0.50)" if policy == "random" else ""))
        for n in (5, 10):
            dec = decision_us(n, policy) if policy == "greedy" else None
            if dec is not None:
                _least_greedy(n, dec, rtt)
            for typed in ((False, True) if args.typed else (False,)):
                # typed: rclpy's message objects instead of era_sim.cdr's bytes (the ratio)
                os.environ["ERA_FAST_CDR"] = "0" if typed else "1"
                if policy == "random" and not typed:   # the floor for this n, measured just before
                    least_now = ping_pong(False, raw=True, work=True, n=n)["round_trips_per_s"]
                r = one_process(n, episodes, policy)
                print(f"  n={n:2d} one process{' (typed msgs)' if typed else ''}: {r['steps_per_s']:8.0f} steps/s "
                      f"= x{r['steps_per_s'] / ceiling[False]:.2f}  ({r['steps']} steps, {r['wall_s']:.2f} s with the "
                      f"start; the rate from the first summary to the last, "
                      f"{r['cpu_us_per_step']:.0f} us CPU a step; latency p50 {r['latency']['p50_us']} us, "
                      f"p99 {r['latency']['p99_us']} us)")
                if not typed:
                    # the README's rows: random's steps against the ping-pong, greedy's step parts
                    _record_loop(f"{policy}_n{n}_one", f"lockstep loop, {policy}, one process, n = {n}",
                                 r["steps_per_s"], ceiling[False], "one process", policy,
                                 readme=n == 5 and policy == "random")
                    if policy == "random":
                        extra = 1e6 / r["steps_per_s"] - 1e6 / least_now
                        left = 2 * rtt[False] - 1e6 / least_now
                        print(f"        beyond the least step for n = {n} (measured just before: "
                              f"x{least_now / ceiling[False]:.2f}): {extra:.1f} us a step for all the nodes do "
                              f"besides (checks, books, episode ends, the loop's listener); x0.50 leaves them "
                              f"{left:.1f} us"
                              + (" (the floor itself is below x0.50 in this run)" if left < 0 else ""))
                        record(f"random_n{n}_one_beyond_least", f"random, n = {n}, one process: the step beyond "
                               "the least a lockstep step does (checks, books, episode ends, the listener)", extra,
                               "us", baseline=rtt[False], baseline_what="the UInt64 round trip",
                               ratio=extra / rtt[False], ratio_what="round trips")
                        record(f"least_step_n{n}_one_now", f"the least a lockstep step does, n = {n}, one "
                               "process, just before the loop", least_now, "round trips/s", baseline=ceiling[False],
                               baseline_what="UInt64 ping-pong", ratio=least_now / ceiling[False],
                               ratio_what="the UInt64 ping-pong")
                    _print_step_parts(f"{policy}_n{n}_one", f"lockstep loop, {policy}, one process, n = {n}",
                                      1e6 / r["steps_per_s"], rtt[False], dec, readme=n == 5)
            os.environ["ERA_FAST_CDR"] = "1"
            parts = callback_parts(n, episodes, policy)
            print(f"        where a one-process step goes (a run of its own, {parts['step_us']:.0f} us a step): "
                  f"sim_node's callback {parts['sim_us']:.1f} us, policy_node's {parts['policy_us']:.1f} us, "
                  f"the executor and DDS {parts['step_us'] - parts['sim_us'] - parts['policy_us']:.1f} us")
            for part in ("sim", "policy"):
                record(f"{policy}_n{n}_{part}_callback", f"{policy}, n = {n}: {part}_node's callback a step",
                       parts[f"{part}_us"], "us", baseline=parts["step_us"], baseline_what="the step (same run)",
                       ratio=parts[f"{part}_us"] / parts["step_us"], ratio_what="of the step")
            for controller, what in (("", "controller bound"), ("any", "controller:=any")):
                r = two_processes(n, episodes, controller, policy)
                # each against the ping-pong on its own executors: bound, sim_node's SingleThreadedExecutor
                top, where = (bound_ceiling, BOUND_WHERE) if controller == "" else (ceiling[True], "two processes")
                also = (f"; x{r['steps_per_s'] / ceiling[True]:.2f} of the EventsExecutor's ping-pong"
                        if controller == "" else "")
                print(f"  n={n:2d} two processes ({what}): {r['steps_per_s']:8.0f} steps/s = "
                      f"x{r['steps_per_s'] / top:.2f} of the ping-pong on its executors{also}  ({r['steps']} "
                      f"steps in {r['wall_s']:.2f} s; latency p50 {r['latency']['p50_us']} us, "
                      f"p99 {r['latency']['p99_us']} us)")
                tag = f"{policy}_n{n}_two_{'bound' if controller == '' else 'any'}"
                _record_loop(tag, f"lockstep loop, {policy}, two processes ({what}), n = {n}", r["steps_per_s"],
                             top, where, policy, readme=n == 5 and controller == "" and policy == "random")
                if controller == "":          # and against the EventsExecutor's, for the record
                    record(f"{tag}_events", f"lockstep loop, {policy}, two processes ({what}), n = {n}, against "
                           "the EventsExecutor's ping-pong", r["steps_per_s"], "steps/s", baseline=ceiling[True],
                           baseline_unit="round trips/s", baseline_what="UInt64 ping-pong, two processes, "
                           "EventsExecutor", ratio=r["steps_per_s"] / ceiling[True], ratio_what="that ping-pong")
                _print_step_parts(tag, f"lockstep loop, {policy}, two processes ({what}), n = {n}",
                                  1e6 / r["steps_per_s"], rtt["bound" if controller == "" else True], dec,
                                  readme=controller == "")
    print("== realtime, greedy, one process; beside each, a bare timer at the same rate (same executor, "
          "this process, nothing else to do)")
    for n in (5,):
        for rate in (20.0, 500.0):
            bare = bare_timer(rate, seconds)
            r = realtime(n, rate, seconds)
            print(f"  n={n} {rate:5.0f} Hz: {r['ticks']} ticks  jitter p50 {r['jitter_p50_us']} us, "
                  f"p99 {r['jitter_p99_us']} us, max {r['jitter_max_us']} us; missed deadlines "
                  f"{r['missed_deadlines']}; held (no fresh command) {r['held']}")
            print(f"         bare timer: jitter p50 {bare['jitter_p50_us']} us, p99 {bare['jitter_p99_us']} us, "
                  f"max {bare['jitter_max_us']} us; missed deadlines {bare['missed_deadlines']}")
            record(f"realtime_{rate:.0f}hz_p99", f"realtime {rate:.0f} Hz, one process, greedy n = {n}: period "
                   f"jitter p99 ({r['missed_deadlines']} missed deadlines in {r['ticks']} ticks)",
                   r["jitter_p99_us"], "us", baseline=bare["jitter_p99_us"],
                   baseline_what=f"a bare timer's ({bare['missed_deadlines']} missed)",
                   ratio=r["jitter_p99_us"] / bare["jitter_p99_us"], ratio_what="the bare timer's")
    return 0


if __name__ == "__main__":
    sys.exit(main())
