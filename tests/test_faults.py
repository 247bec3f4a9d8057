"""Faults injected into running nodes: killed controllers, a restarted simulator."""

from __future__ import annotations

import shutil
import signal
import subprocess

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="needs the built workspace: source env.sh")
from rclpy.parameter import Parameter  # noqa: E402

from era_msgs.msg import EpisodeSummary, Transition  # noqa: E402
from era_sim.layout import action_of_bools, observation_layout  # noqa: E402
from era_sim.rosutil import STREAM_QOS  # noqa: E402
from era_sim.sim_node import SimNode  # noqa: E402
from era_controller.policy_node import PolicyNode  # noqa: E402

from _era_helpers import stress_report  # noqa: E402

pytestmark = pytest.mark.fault


def _start(args):
    exe = shutil.which(args[0])
    assert exe, f"{args[0]} not on PATH: source env.sh"
    return subprocess.Popen([exe] + args[1:], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _stop(proc, sig=signal.SIGKILL):
    if proc.poll() is None:
        proc.send_signal(sig)
        proc.wait(timeout=30)


def test_killed_policy_process_realtime_sim_holds_and_resumes_with_a_new_controller(ros):
    sim = ros.add(SimNode(context=ros.context, parameter_overrides=[
        Parameter("n", value=3), Parameter("mode", value="realtime"), Parameter("control_rate", value=50.0),
        Parameter("command_timeout", value=0.1), Parameter("seed", value=0),
        Parameter("max_episode_steps", value=1_000_000)]))
    transitions = []
    ros.node("watch").create_subscription(Transition, "/transitions", transitions.append, STREAM_QOS)
    policy = _start(["policy_node", "--ros-args", "-p", "n:=3"])
    try:
        ros.spin_until(lambda: sim.counters["commands_accepted"] >= 10, timeout=30, what="the controller")
        _stop(policy, signal.SIGKILL)  # no goodbye
        held = sim.counters["commands_held"]
        ros.spin_until(lambda: sim.counters["commands_held"] >= held + 10, timeout=10, what="holding")
        # a defined command: the clutches the arm already had
        for t in transitions[-5:]:
            held = np.asarray(t.observation)[observation_layout(3).slices["clutches"]] > 0.5
            assert t.action == action_of_bools(held)
        assert sim.counters["commands_rejected"] == 0
        accepted = sim.counters["commands_accepted"]
        policy = _start(["policy_node", "--ros-args", "-p", "n:=3"])
        ros.spin_until(lambda: sim.counters["commands_accepted"] >= accepted + 10, timeout=30,
                       what="control by the new controller")
    finally:
        _stop(policy)
    # every transition the sim published through both controllers' lives arrived
    ros.spin_until(lambda: len(transitions) >= sim.counters["steps"], timeout=10, what="the last transitions")
    stress_report("killed_policy", published=sim.counters["steps"], received=len(transitions))
    order = [(t.episode, t.step) for t in transitions]
    assert order == sorted(order) and len(set(order)) == len(order) == sim.counters["steps"]


def test_restarted_sim_process_is_served_by_the_running_controller(ros):
    pol = ros.add(PolicyNode(context=ros.context, parameter_overrides=[Parameter("n", value=3)]))
    episodes = []
    ros.node("watch").create_subscription(EpisodeSummary, "/episodes", episodes.append, STREAM_QOS)
    args = ["sim_node", "--ros-args", "-p", "n:=3", "-p", "seed:=0", "-p", "episodes:=1000000"]
    sim = _start(args)
    try:
        ros.spin_until(lambda: len(episodes) >= 3, timeout=60, what="episodes from the first sim")
        _stop(sim, signal.SIGKILL)
        decisions = pol.counters["decisions"]
        seen = len(episodes)
        sim = _start(args)
        ros.spin_until(lambda: len(episodes) >= seen + 3, timeout=60, what="episodes from the restarted sim")
        assert pol.counters["decisions"] > decisions
        # the new sim starts its own episode count again, answered by the same controller
        assert any(e.episode == 0 for e in episodes[seen:])
    finally:
        _stop(sim)
