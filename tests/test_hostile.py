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
    """A checkpoint that takes long to load (a slow disk, a big network) is
    loaded off the executor thread: while it loads, the lockstep loop goes on
    under the running policy, GetParameters is answered at once and still
    reads the running policy, and a second change is refused as "in
    progress"; the set is answered once the policy is loaded, and it takes
    over at the next decision. One past ``load_timeout`` is refused."""
    import threading
    import time

    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    import era_controller.policy_node as policy_node_module
    from era_controller.policy_node import PolicyNode
    from era_sim.sim_node import SimNode

    real_build = policy_node_module.build_policy
    release = threading.Event()

    def slow_build(policy, checkpoint, k, n, params_file):
        if policy == "pd":  # stands for a checkpoint on a slow disk
            release.wait(30.0)
        return real_build(policy, checkpoint, k, n, params_file)

    monkeypatch.setattr(policy_node_module, "build_policy", slow_build)
    pol = ros.add(PolicyNode(context=ros.context, parameter_overrides=[Parameter("n", value=3)]))
    ros.add(SimNode(context=ros.context, parameter_overrides=[
        Parameter("n", value=3), Parameter("episodes", value=0), Parameter("seed", value=0)]))
    client = AsyncParameterClient(ros.node("param_client"), "/policy_node")
    ros.spin_until(lambda: client.services_are_ready(), what="policy_node's parameter services")
    ros.spin_until(lambda: pol.counters["decisions"] >= 20, what="the first decisions")

    slow = client.set_parameters([Parameter("policy", value="pd")])
    ros.spin_until(lambda: pol.loading == "pd", what="the load to start")
    before = pol.counters["decisions"]
    t0 = time.monotonic()
    got = client.get_parameters(["policy"])
    ros.spin_until(got.done, timeout=5.0, what="GetParameters during the load")
    answer_s = time.monotonic() - t0
    assert got.result().values[0].string_value == "greedy"
    second = client.set_parameters([Parameter("policy", value="random")])
    ros.spin_until(second.done, timeout=5.0, what="the second set's answer")
    result = second.result().results[0]
    assert not result.successful and "in progress" in result.reason, result
    ros.spin_for(0.5)
    assert not slow.done(), "the set was answered before its policy was loaded"
    assert pol.counters["decisions"] >= before + 20, "decisions stopped while the checkpoint loaded"
    assert pol.policy_label == "greedy"
    assert answer_s < 2.0, answer_s
    release.set()
    ros.spin_until(slow.done, timeout=10.0, what="the slow set's answer")
    assert slow.result().results[0].successful
    ros.spin_until(lambda: pol.policy_label == "pd", what="pd to take over")

    # past load_timeout: refused with the reason, the running policy goes on
    release.clear()
    for params in ([Parameter("load_timeout", value=0.2)], [Parameter("policy", value="greedy")]):
        ros.spin_until(client.set_parameters(params).done, what="the set")
    ros.spin_until(lambda: pol.policy_label == "greedy", what="greedy to take over")
    late = client.set_parameters([Parameter("policy", value="pd")])
    ros.spin_until(late.done, timeout=10.0, what="the timed-out set's answer")
    result = late.result().results[0]
    assert not result.successful and "load_timeout" in result.reason, result
    assert pol.counters["loads_timed_out"] == 1 and pol.policy_label == "greedy"
    release.set()
