"""Hostile peers: a flood of bad commands must not stall the loop, and refusing
them must cost less than sending them."""

from __future__ import annotations

import os
import sys

import pytest

pytest.importorskip("rclpy", reason="needs the built workspace: source env.sh")

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks"))
from bench_flood import loop_rate  # noqa: E402


@pytest.mark.parametrize("junk", [False, True], ids=["out-of-range", "junk-bytes"])
def test_the_loop_keeps_stepping_under_a_flood_of_bad_commands(junk):
    """5,000 bad commands a second from another process: the lockstep loop
    keeps at least a fifth of its own rate (the benchmark's target is half at
    10,000/s; this leaves room for a busy CI machine), refuses them all by
    reason, and keeps its memory. Before the command queue was deep enough the
    flood evicted the controller's commands and the loop fell to 1% of its rate."""
    base = loop_rate(3, 2.0)
    flood = loop_rate(3, 2.0, {"rate": 5000.0, "junk": junk})
    assert flood["steps_per_s"] >= 0.2 * base["steps_per_s"], (base, flood)
    reason = "malformed" if junk else "out_of_range"
    assert flood["refused_by_reason"].get(reason, 0) >= 0.5 * flood["sent"], flood
    assert flood["rss_after_mb"] - flood["rss_before_mb"] < 20.0, flood


def test_a_slow_load_neither_stops_decisions_nor_parameter_answers(ros, monkeypatch):
    """A checkpoint that takes long to load (a slow disk, a big network) goes
    on loading in the background: the set is answered after ``load_wait``
    with "loading in the background", the lockstep loop goes on under the
    running policy, GetParameters is answered and still reads it, a second
    change is refused as "in progress"; once loaded the node sets the
    parameter itself and the policy takes over at the next decision. A load
    past ``load_timeout`` is abandoned and the running policy stays."""
    import threading
    import time

    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    import era_controller.policy_node as policy_node_module
    from era_controller.policy_node import BACKGROUND_LOAD, PolicyNode
    from era_sim.sim_node import SimNode

    real_build = policy_node_module.build_policy
    release = threading.Event()

    def slow_build(policy, checkpoint, k, n, params_file, task="goal"):
        if policy == "pd":  # stands for a checkpoint on a slow disk
            release.wait(30.0)
        return real_build(policy, checkpoint, k, n, params_file, task)

    monkeypatch.setattr(policy_node_module, "build_policy", slow_build)
    pol = ros.add(PolicyNode(context=ros.context, parameter_overrides=[Parameter("n", value=3)]))
    ros.add(SimNode(context=ros.context, parameter_overrides=[
        Parameter("n", value=3), Parameter("episodes", value=0), Parameter("seed", value=0)]))
    client = AsyncParameterClient(ros.node("param_client"), "/policy_node")
    ros.spin_until(lambda: client.services_are_ready(), what="policy_node's parameter services")
    ros.spin_until(lambda: pol.counters["decisions"] >= 20, what="the first decisions")

    t0 = time.monotonic()
    slow = client.set_parameters([Parameter("policy", value="pd")])
    ros.spin_until(slow.done, timeout=5.0, what="the slow set's answer")
    answer_s = time.monotonic() - t0
    result = slow.result().results[0]
    assert not result.successful and result.reason.startswith(BACKGROUND_LOAD), result
    assert pol.loading == "pd"
    before = pol.counters["decisions"]
    got = client.get_parameters(["policy"])
    ros.spin_until(got.done, timeout=5.0, what="GetParameters during the load")
    assert got.result().values[0].string_value == "greedy"
    second = client.set_parameters([Parameter("policy", value="random")])
    ros.spin_until(second.done, timeout=5.0, what="the second set's answer")
    result = second.result().results[0]
    assert not result.successful and "in progress" in result.reason, result
    ros.spin_for(0.5)
    assert pol.counters["decisions"] >= before + 20, "decisions stopped while the checkpoint loaded"
    assert pol.policy_label == "greedy" and pol.get_parameter("policy").value == "greedy"
    assert answer_s < 0.05 + 2.0, answer_s   # load_wait, and room for a busy machine
    release.set()
    ros.spin_until(lambda: pol.policy_label == "pd", what="pd to take over")
    assert pol.get_parameter("policy").value == "pd" and pol.loading is None

    # past load_timeout: abandoned, the running policy goes on
    release.clear()
    for params in ([Parameter("load_timeout", value=0.3)], [Parameter("policy", value="greedy")]):
        ros.spin_until(client.set_parameters(params).done, what="the set")
    ros.spin_until(lambda: pol.policy_label == "greedy", what="greedy to take over")
    late = client.set_parameters([Parameter("policy", value="pd")])
    ros.spin_until(late.done, timeout=10.0, what="the second slow set's answer")
    assert late.result().results[0].reason.startswith(BACKGROUND_LOAD)
    ros.spin_until(lambda: pol.counters["loads_timed_out"] == 1, what="the load to be abandoned")
    ros.spin_for(0.3)
    assert pol.policy_label == "greedy" and pol.get_parameter("policy").value == "greedy"
    assert pol.loading is None
    release.set()


@pytest.mark.parametrize("controller", ["", "policy_node", "any"])
def test_only_the_bound_controller_steers(ros, controller):
    """A sim_node process in realtime, driven by an in-process policy_node;
    once it commands, a second publisher floods valid commands for the
    running episode. Bound ('' : the first commander; a node name), sim_node
    ignores and counts every one of them, and says whom it obeys on
    /diagnostics; with ``any`` the flooder steers, as it did before."""
    import shutil
    import subprocess
    import time

    from rclpy.parameter import Parameter

    from diagnostic_msgs.msg import DiagnosticArray
    from era_controller.policy_node import PolicyNode
    from era_msgs.msg import ActuatorState, ClutchCommand, EpisodeSummary
    from era_sim.rosutil import COMMAND_QOS, STATE_LISTENER_QOS, STREAM_QOS

    pol = ros.add(PolicyNode(context=ros.context, parameter_overrides=[Parameter("n", value=3)]))
    watch = ros.node("watch")
    episodes, diags, states = [], [], []
    watch.create_subscription(EpisodeSummary, "/episodes", episodes.append, STREAM_QOS)
    watch.create_subscription(DiagnosticArray, "/diagnostics",
                              lambda m: diags.extend(s for s in m.status if s.name == "/sim_node"), 10)
    watch.create_subscription(ActuatorState, "/actuator_state", states.append, STATE_LISTENER_QOS)
    flooder = ros.node("flooder").create_publisher(ClutchCommand, "/clutch_command", COMMAND_QOS)
    # controller_timeout 5 s: a stall of this test process must not release the binding; command_timeout
    # 5 s: nor make sim_node hold a tick, which labels an episode that ends on it "hold" (a fresh-clone CI
    # run on a loaded machine failed so, ['hold', 'greedy', ...], with the binding intact)
    sim = subprocess.Popen([shutil.which("sim_node"), "--ros-args", "-p", "n:=3", "-p", "mode:=realtime",
                            "-p", "control_rate:=50.0", "-p", "seed:=0", "-p", "controller_timeout:=5.0",
                            "-p", "command_timeout:=5.0"]
                           + (["-p", f"controller:={controller}"] if controller else []),
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        ros.spin_until(lambda: pol.counters["decisions"] >= 10, timeout=30, what="the controller to command")
        ros.spin_until(lambda: diags, timeout=10, what="sim_node's diagnostics")
        accepted_before = int({kv.key: kv.value for kv in diags[-1].values}["commands_accepted"])
        seen = len(episodes)
        deadline = time.monotonic() + 4.0
        while time.monotonic() < deadline:   # 200 valid commands a second for the running step
            if states:
                s = states[-1]
                flooder.publish(ClutchCommand(episode=s.episode, step=s.step, action=7,
                                              clutches=[True] * 3, policy="flooder"))
            ros.spin_for(0.005)
        ros.spin_until(lambda: len(episodes) >= seen + 2 and diags, timeout=30, what="episodes under the flood")
        values = {kv.key: kv.value for kv in diags[-1].values}
    finally:
        sim.terminate()
        sim.wait(timeout=30)
    steered = [e for e in episodes[seen:] if e.policy == "flooder"]
    print(f"controller={controller!r}: {len(steered)} of {len(episodes) - seen} episodes steered by the flooder; "
          f"foreign commands refused {values.get('commands_foreign')}, accepted {values['commands_accepted']}, "
          f"bound to {values['controller']}")  # the figures of docs/reliability.md (pytest -s)
    if controller == "any":
        assert steered, "the flooder never steered: the test would not see a binding fail"
        assert values["controller"] == "any"
    else:
        assert not steered, [(e.episode, e.policy) for e in steered]
        assert int(values["commands_foreign"]) > 100 and int(values["refused_foreign"]) > 100, values
        # and the controller still steered all along: its commands accepted, its label on the episodes
        assert int(values["commands_accepted"]) >= accepted_before + 50, (accepted_before, values)
        assert all(e.policy == "greedy" for e in episodes[seen:]), [e.policy for e in episodes[seen:]]
        assert values["controller"].lstrip("/") == "policy_node", values
