"""sim_node and policy_node closing the loop, in one in-process executor."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="needs the built workspace: source env.sh")
from rclpy.parameter import Parameter  # noqa: E402

from era_msgs.msg import ActuatorState, ClutchCommand, EpisodeSummary, Transition  # noqa: E402
from era_msgs.srv import ResetEpisode  # noqa: E402
from era_sim.env import ERAEnv  # noqa: E402
from era_sim.layout import action_of_bools, observation_layout  # noqa: E402
from era_sim.model import Outcome, report_test_starts  # noqa: E402
from era_sim.rosutil import STREAM_QOS  # noqa: E402
from era_sim.sim_node import SimNode  # noqa: E402
from era_controller.param_client import ParameterClient, get_parameter, set_parameter  # noqa: E402
from era_controller.policies import load_policy  # noqa: E402
from era_controller.policy_node import PolicyNode  # noqa: E402


def P(name, value):
    return Parameter(name, value=value)


def make_sim(ros, ns="", **params):
    params.setdefault("n", 3)
    overrides = [P(k, v) for k, v in params.items()]
    return ros.add(SimNode(namespace=ns, context=ros.context, parameter_overrides=overrides))


def make_policy(ros, ns="", **params):
    params.setdefault("n", 3)
    overrides = [P(k, v) for k, v in params.items()]
    return ros.add(PolicyNode(namespace=ns, context=ros.context, parameter_overrides=overrides))


class Recorder:
    """Collects what the loop publishes under one namespace."""

    def __init__(self, ros, ns=""):
        prefix = f"/{ns}/" if ns else "/"
        self.node = ros.node(f"recorder{'_' + ns if ns else ''}")
        self.episodes, self.transitions, self.commands, self.states = [], [], [], []
        self.node.create_subscription(EpisodeSummary, prefix + "episodes", self.episodes.append, STREAM_QOS)
        self.node.create_subscription(Transition, prefix + "transitions", self.transitions.append, STREAM_QOS)
        self.node.create_subscription(ClutchCommand, prefix + "clutch_command", self.commands.append, 100)
        self.node.create_subscription(ActuatorState, prefix + "actuator_state", self.states.append, 100)

    def episode(self, number):
        found = [e for e in self.episodes if e.episode == number]
        return found[0] if found else None


def env_return(n, policy_spec, angle, velocity, goal):
    """The same episode in the plain Gymnasium env, no ROS."""
    env = ERAEnv(n=n)
    obs, _ = env.reset(options={"angle": angle, "velocity": velocity, "goal": goal, "clutches": 0})
    policy = load_policy(policy_spec, n=n)
    total, steps = 0.0, 0
    while True:
        obs, r, term, trunc, info = env.step(policy.act(obs))
        total += r
        steps += 1
        if term or trunc:
            return total, steps, info["outcome"]


def reset_to(ros, client, angle, velocity, goal, clutches=0):
    req = ResetEpisode.Request(randomize=False, goal=goal, angle=angle, velocity=velocity,
                               clutches=clutches, seed=-1)
    return ros.call(client, req)


def test_greedy_closes_the_loop_and_equals_the_core_env_exactly(ros):
    n = 3
    rec = Recorder(ros)
    make_policy(ros, n=n, policy="greedy")
    sim = make_sim(ros, n=n, episodes=1, seed=0)
    client = rec.node.create_client(ResetEpisode, "/reset_episode")
    ros.spin_until(lambda: sim.done, what="the first (random) episode")
    theta, omega, goal = report_test_starts(5, seed=0)
    reached = 0
    for i in range(5):
        resp = reset_to(ros, client, theta[i], omega[i], goal[i])
        assert resp.success, resp.message
        number = resp.state.episode
        assert (resp.state.angle, resp.state.velocity, resp.state.goal) == (theta[i], omega[i], goal[i])
        assert resp.state.step == 0 and not any(resp.state.clutches)
        ros.spin_until(lambda: rec.episode(number) is not None, what=f"episode {number}")
        summary = rec.episode(number)
        expected, steps, outcome = env_return(n, "greedy", theta[i], omega[i], goal[i])
        assert summary.episode_return == expected  # exactly, not approximately
        assert (summary.steps, summary.outcome) == (steps, outcome)
        assert summary.policy == "greedy"
        reached += summary.outcome == Outcome.GOAL_REACHED
        # every step of the episode was published as a transition, in order
        steps_seen = [t.step for t in rec.transitions if t.episode == number]
        assert steps_seen == list(range(steps))
    assert reached >= 1
    assert sim.counters["commands_rejected"] == 0


def test_lockstep_is_deterministic_for_a_seed(ros):
    runs = []
    for arm in ("a", "b"):
        rec = Recorder(ros, arm)
        make_policy(ros, arm, n=3, policy="greedy")
        sim = make_sim(ros, arm, n=3, episodes=3, seed=5, starts="train")
        ros.spin_until(lambda: sim.done and len(rec.episodes) == 3, what=f"3 episodes of {arm}")
        runs.append([(e.episode, e.steps, e.episode_return, e.outcome, e.goal, e.start_angle)
                     for e in rec.episodes])
    assert runs[0] == runs[1]


def test_reset_ends_the_running_episode_as_aborted_and_rejects_bad_requests(ros):
    rec = Recorder(ros)
    sim = make_sim(ros, n=3, episodes=0, seed=1)  # no controller: the episode waits at step 0
    client = rec.node.create_client(ResetEpisode, "/reset_episode")
    ros.spin_until(lambda: rec.states, what="the first state")
    before = sim.session.state
    bad = [
        ResetEpisode.Request(randomize=False, goal=0.1, angle=float("nan"), velocity=0.0),
        ResetEpisode.Request(randomize=False, goal=0.1, angle=3.0, velocity=0.0),
        ResetEpisode.Request(randomize=False, goal=0.1, angle=0.0, velocity=0.0, clutches=8),
        ResetEpisode.Request(randomize=False, goal=float("inf"), angle=0.0, velocity=0.0),
    ]
    for req in bad:
        resp = ros.call(client, req)
        assert not resp.success and resp.message.startswith("rejected:"), resp.message
        assert sim.session.state is before  # nothing moved
    assert rec.episodes == []
    resp = reset_to(ros, client, 0.1, 0.0, 0.3, clutches=0b101)
    assert resp.success and resp.state.episode == before.episode + 1
    assert list(resp.state.clutches) == [True, False, True]
    ros.spin_until(lambda: rec.episodes, what="the aborted summary")
    assert rec.episodes[0].episode == before.episode
    assert rec.episodes[0].outcome == Outcome.ABORTED


def test_malformed_commands_are_rejected_and_the_state_does_not_move(ros):
    rec = Recorder(ros)
    sim = make_sim(ros, n=3, seed=2)
    pub = rec.node.create_publisher(ClutchCommand, "/clutch_command", 10)
    ros.spin_until(lambda: rec.states and pub.get_subscription_count() > 0, what="sim to listen")
    s0 = sim.session.state
    ep = s0.episode

    def cmd(action, clutches, step=0, episode=ep):
        return ClutchCommand(episode=episode, step=step, action=action, clutches=clutches, policy="fuzz")

    bad = [cmd(8, [False] * 3), cmd(2**31, [False] * 3), cmd(1, [True, False]),
           cmd(1, [True, False, False, False]), cmd(3, [True, False, False])]
    stale = [cmd(1, [True, False, False], step=1), cmd(1, [True, False, False], episode=ep + 1)]
    for m in bad + stale:
        pub.publish(m)
    ros.spin_until(lambda: sim.counters["commands_rejected"] == len(bad)
                   and sim.counters["commands_stale"] == len(stale), what="all commands to be judged")
    assert sim.counters["steps"] == 0 and sim.counters["commands_accepted"] == 0
    assert sim.session.state is s0 and rec.transitions == []
    # and a good one still steps
    pub.publish(cmd(5, [True, False, True]))
    ros.spin_until(lambda: rec.transitions, what="the good command's transition")
    assert sim.counters["steps"] == 1 and rec.transitions[0].action == 5


def test_two_arms_in_two_namespaces_do_not_hear_each_other(ros):
    rec_a, rec_b = Recorder(ros, "arm_a"), Recorder(ros, "arm_b")
    make_policy(ros, "arm_a", n=3)
    sim_a = make_sim(ros, "arm_a", n=3, episodes=2, seed=0)
    sim_b = make_sim(ros, "arm_b", n=3, episodes=2, seed=0)
    ros.spin_until(lambda: sim_a.done and len(rec_a.episodes) == 2, what="arm_a's episodes")
    ros.spin_for(0.3)
    assert sim_a.counters["steps"] > 0
    assert sim_b.counters["steps"] == 0
    assert sim_b.counters["commands_accepted"] + sim_b.counters["commands_stale"] == 0
    assert rec_b.transitions == [] and rec_b.commands == []
    assert len(rec_a.episodes) == 2


def test_policy_swap_takes_effect_at_a_step_boundary_and_bad_swaps_are_refused(ros):
    rec = Recorder(ros)
    pol = make_policy(ros, n=3, policy="greedy")
    sim = make_sim(ros, n=3, episodes=0, seed=3, starts="train")
    client_node = ros.node("param_client")
    ros.spin_until(lambda: len(rec.commands) >= 20, what="20 decisions")
    # bad swaps: refused with the reason, the running policy keeps running
    for name, value, words in [("policy", "no_such_policy", "unknown policy"),
                               ("checkpoint", "/no/such/checkpoint", "cannot load"),
                               ("policy", "checkpoint", "checkpoint parameter is empty"),
                               ("fallback", "nope", "unknown policy"),
                               ("policy", "lock:nope", "unknown policy"),
                               ("policy", "lock:", "needs one policy spec"),
                               # rclpy's own refusals, in words (a new user met "expected '2' got '4'")
                               ("k", "abc", "k takes an integer, got a string ('abc')"),
                               ("load_wait", "nan", "load_wait takes a double, got a string ('nan')"),
                               ("nosuchparam", 1, "/policy_node has no parameter 'nosuchparam'")]:
        ok, reason = set_parameter(client_node, ros.executor, "/policy_node", name, value)
        assert not ok and words in reason, reason
    assert get_parameter(client_node, ros.executor, "/policy_node", "policy") == "greedy"
    assert pol.policy_label == "greedy"
    ok, reason = set_parameter(client_node, ros.executor, "/policy_node", "policy", "pd")
    assert ok, reason
    ros.spin_until(lambda: any(c.policy == "pd" for c in rec.commands), what="the first pd decision")
    ros.spin_until(lambda: len([c for c in rec.commands if c.policy == "pd"]) >= 20, what="pd decisions")
    labels = [c.policy for c in rec.commands]
    first_pd = labels.index("pd")
    assert set(labels[:first_pd]) == {"greedy"} and set(labels[first_pd:]) == {"pd"}
    # one command per step, none lost or doubled across the swap
    assert sim.counters["commands_rejected"] == 0
    assert sim.counters["commands_accepted"] == sim.counters["steps"]
    assert sim.counters["states_republished"] == 0
    keys = [(c.episode, c.step) for c in rec.commands]
    assert len(set(keys)) == len(keys)
    assert pol.counters["swaps"] == 1 and pol.counters["swaps_rejected"] == 6   # rclpy refused the last 3


def test_lock_spec_runs_in_the_node_and_labels_its_commands(ros):
    rec = Recorder(ros)
    make_policy(ros, n=3, policy="lock:pretrained")
    sim = make_sim(ros, n=3, episodes=3, seed=0)
    ros.spin_until(lambda: sim.done and len(rec.episodes) == 3, timeout=30, what="3 episodes")
    assert {c.policy for c in rec.commands} == {"lock:pretrained"}
    assert all(e.outcome == Outcome.GOAL_REACHED for e in rec.episodes)


def test_non_finite_state_is_held_not_decided(ros):
    pol = make_policy(ros, n=3, policy="greedy")
    node = ros.node("state_injector")
    cmds = []
    node.create_subscription(ClutchCommand, "/clutch_command", cmds.append, 10)
    pub = node.create_publisher(ActuatorState, "/actuator_state", 10)
    state = ActuatorState(episode=4, step=2, angle=float("nan"), velocity=0.0, goal=0.2,
                          spring_displacement=[0.0] * 3, spring_force=[0.0] * 3,
                          clutches=[True, True, False])
    ros.spin_until(lambda: pub.get_subscription_count() > 0, what="policy_node to listen")

    def publish_until():
        if not cmds:
            pub.publish(state)
        return bool(cmds)

    ros.spin_until(publish_until, what="an answer to the NaN state")
    assert cmds[0].policy == "hold" and cmds[0].action == 0b011
    assert (cmds[0].episode, cmds[0].step) == (4, 2)
    assert pol.counters["held_invalid_state"] >= 1


def test_a_late_controller_does_not_deadlock_lockstep(ros):
    rec = Recorder(ros)
    sim = make_sim(ros, n=3, episodes=2, seed=0, republish_period=0.05)
    ros.spin_for(0.3)
    assert sim.counters["steps"] == 0
    make_policy(ros, n=3)
    ros.spin_until(lambda: sim.done and len(rec.episodes) == 2,
                   what="the loop to finish after a late controller")
    assert sim.counters["states_republished"] >= 1


def test_realtime_holds_the_last_command_when_the_controller_goes_quiet(ros):
    rec = Recorder(ros)
    pol = make_policy(ros, n=3, policy="greedy")
    sim = make_sim(ros, n=3, mode="realtime", control_rate=50.0, command_timeout=0.1,
                   seed=0, max_episode_steps=100000)
    ros.spin_until(lambda: sim.counters["commands_accepted"] >= 5, what="realtime commands")
    ros.remove(pol)
    steps_at_quiet = sim.counters["steps"]
    ros.spin_until(lambda: sim.counters["commands_held"] >= 5, timeout=10, what="held commands")
    assert sim.counters["steps"] > steps_at_quiet  # the arm keeps being simulated
    ros.spin_for(0.2)
    for t in rec.transitions[-3:]:  # all decided by the hold: the clutches it had
        assert t.action == action_of_bools(np.asarray(t.observation)[observation_layout(3).slices["clutches"]] > 0.5)
    # a controller that comes back takes over again
    accepted = sim.counters["commands_accepted"]
    make_policy(ros, n=3, policy="greedy")
    ros.spin_until(lambda: sim.counters["commands_accepted"] > accepted + 3, what="resumed control")


def test_sim_node_takes_its_rate_and_episode_length_from_the_actuator_yaml(ros, tmp_path):
    """No node default shadows the YAML: a file with a 10 Hz control rate and
    50-step episodes gives a sim_node with exactly those, unless overridden."""
    import yaml
    from era_sim.params import default_params_path
    from rclpy.parameter import Parameter as P

    doc = yaml.safe_load(open(default_params_path()))
    doc["integration"]["control_rate_hz"] = 10.0
    doc["integration"]["max_episode_steps"] = 50
    f = tmp_path / "slow.yaml"
    f.write_text(yaml.safe_dump(doc))
    sim = ros.add(SimNode(context=ros.context, parameter_overrides=[P("n", value=3),
                                                                     P("params_file", value=str(f))]))
    assert sim.control_rate == 10.0 and sim.get_parameter("control_rate").value == 10.0
    assert sim.get_parameter("max_episode_steps").value == 50 and sim.session.max_episode_steps == 50
    ros.remove(sim)
    sim = ros.add(SimNode(context=ros.context, parameter_overrides=[P("n", value=3)]))
    assert sim.control_rate == 20.0 and sim.session.max_episode_steps == 100  # the packaged YAML's


def test_a_get_without_an_answer_is_sent_again_and_the_clients_are_destroyed(ros):
    """A request or its reply can be lost while the server has not yet matched a
    new client (era param set waited out 30 s on one in a stress run): the get
    is sent again after ATTEMPT_S and answered, and no request stays pending; a
    late answer to an earlier request counts too; set_parameter and
    get_parameter leave no client behind; a node that is not there is one
    clear error after the timeout."""
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import GetParameters
    from rclpy.task import Future

    make_policy(ros, n=3, policy="greedy")
    client_node = ros.node("param_client")
    before = len(list(client_node.clients))
    with ParameterClient(client_node, ros.executor, "/policy_node") as client:
        client.ATTEMPT_S = 0.3
        send, calls = client._get.call_async, []

        def first_lost(request):                  # the first request never reaches the server
            calls.append(request)
            return Future() if len(calls) == 1 else send(request)

        client._get.call_async = first_lost
        assert client.get("policy", timeout=10.0) == "greedy"
        assert client.attempts >= 2 and len(calls) == client.attempts
        assert not client._get._pending_requests        # answered or given up: none waited for
        # only the first request is answered, late (after three more were sent and lost)
        late, calls[:] = Future(), []
        answer = GetParameters.Response(values=[ParameterValue(type=ParameterType.PARAMETER_STRING,
                                                               string_value="late")])
        timer = client_node.create_timer(0.35, lambda: late.done() or late.set_result(answer))

        def only_the_first_answered(request):
            calls.append(request)
            return late if len(calls) == 1 else Future()

        client.ATTEMPT_S = 0.1
        client._get.call_async = only_the_first_answered
        assert client.get("policy", timeout=10.0) == "late" and client.attempts >= 2
        client_node.destroy_timer(timer)
        client._get.call_async, client.ATTEMPT_S = send, 30.0
        assert client.get("policy", timeout=10.0) == "greedy" and client.attempts == 1
    for _ in range(3):
        assert set_parameter(client_node, ros.executor, "/policy_node", "policy", "greedy")[0]
        assert get_parameter(client_node, ros.executor, "/policy_node", "policy") == "greedy"
    assert len(list(client_node.clients)) == before
    with pytest.raises(TimeoutError, match=r"parameter services of /nobody_here not available after 0.3 s"):
        get_parameter(client_node, ros.executor, "/nobody_here", "policy", timeout=0.3)
    assert len(list(client_node.clients)) == before


def test_after_a_checkpoint_swap_the_policy_parameter_reads_checkpoint(ros):
    from era_controller.artifacts import pretrained_path

    path = pretrained_path(3)
    pol = make_policy(ros, n=3, policy="greedy", load_wait=10.0)
    client_node = ros.node("param_client")
    ok, reason = set_parameter(client_node, ros.executor, "/policy_node", "checkpoint", path)
    assert ok, reason
    ros.spin_until(lambda: pol.get_parameter("policy").value == "checkpoint", what="policy to read checkpoint")
    assert get_parameter(client_node, ros.executor, "/policy_node", "policy") == "checkpoint"
    assert pol.counters["swaps_rejected"] == 0
    # and the policy parameter's own change back still swaps
    ok, reason = set_parameter(client_node, ros.executor, "/policy_node", "policy", "greedy")
    assert ok, reason
    ros.spin_for(0.2)
    assert pol.get_parameter("policy").value == "greedy"


def test_joint_states_is_volatile_and_reaches_a_default_and_a_sensor_data_subscriber(ros):
    """joint_states as robot_state_publisher and RViz expect it: not latched
    (a late subscriber gets no old state), and a reliable and a best-effort
    (sensor-data QoS) subscriber both hear it."""
    from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    make_policy(ros, n=3)
    sim = make_sim(ros, n=3, episodes=0, seed=0)
    info = sim.get_publishers_info_by_topic("/joint_states")
    assert len(info) == 1 and info[0].qos_profile.durability == DurabilityPolicy.VOLATILE
    node = ros.node("joint_listeners")
    default, sensor = [], []
    node.create_subscription(JointState, "/joint_states", default.append, 10)
    node.create_subscription(JointState, "/joint_states", sensor.append, qos_profile_sensor_data)
    ros.spin_until(lambda: len(default) >= 5 and len(sensor) >= 5, what="joint_states on both QoS")
    assert default[-1].name == ["era_joint"]


def test_sim_node_has_no_per_spin_qos_handlers_and_reports_a_mismatched_listener(ros):
    """sim_node's publishers and subscription carry no QoS-event Waitable
    (rosutil.GraphQosEvents: the SingleThreadedExecutor tests each one on
    every spin); an actuator_state subscriber whose QoS cannot match (it asks
    for a deadline the publisher does not offer) is counted on /diagnostics
    (``qos_mismatches``) instead, from the graph."""
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile

    from diagnostic_msgs.msg import DiagnosticArray

    sim = ros.add(SimNode(context=ros.context, message_info=True,
                          parameter_overrides=[P("n", 3), P("episodes", 0), P("seed", 0)]))
    assert sim.binding and list(sim.waitables) == []
    node = ros.node("mismatched_listener")
    diags = []
    node.create_subscription(DiagnosticArray, "/diagnostics",
                             lambda m: diags.extend({kv.key: kv.value for kv in st.values}
                                                    for st in m.status if st.name == "/sim_node"), 10)
    ros.spin_until(lambda: diags, what="sim_node's diagnostics")
    assert diags[-1]["qos_mismatches"] == "0"
    node.create_subscription(ActuatorState, "/actuator_state", lambda m: None,
                             QoSProfile(depth=1, deadline=Duration(seconds=1)))
    ros.spin_until(lambda: diags[-1]["qos_mismatches"] == "1", timeout=15, what="the mismatch on /diagnostics")
    assert any("mismatched_listener on '/actuator_state'" in line and "deadline" in line
               for line in sim.qos_mismatches), sim.qos_mismatches
    # the graph query failing (as during a shutdown): one error logged, the diagnostics and the node go on

    def broken(topic):
        raise RuntimeError("graph gone")
    sim.get_subscriptions_info_by_topic = sim.get_publishers_info_by_topic = broken
    seen = len(diags)
    ros.spin_until(lambda: len(diags) >= seen + 2, timeout=15, what="diagnostics with the graph failing")
    assert diags[-1]["qos_mismatches"] == "1"


def test_two_namespaced_lockstep_arms_publish_their_own_clocks(ros):
    from rosgraph_msgs.msg import Clock

    from era_sim.rosutil import CLOCK_QOS

    for ns in ("arm_a", "arm_b"):
        make_policy(ros, ns, n=3)
    sims = [make_sim(ros, ns, n=3, episodes=0, seed=0) for ns in ("arm_a", "arm_b")]
    node = ros.node("clock_listener")
    got = {"/arm_a/clock": [], "/arm_b/clock": [], "/clock": []}
    for topic, box in got.items():
        node.create_subscription(Clock, topic, box.append, CLOCK_QOS)
    ros.spin_until(lambda: len(got["/arm_a/clock"]) >= 3 and len(got["/arm_b/clock"]) >= 3,
                   what="each arm's clock")
    ros.spin_for(0.3)
    assert got["/clock"] == []
    assert sorted(s.pub_clock.topic_name for s in sims) == ["/arm_a/clock", "/arm_b/clock"]


def test_string_parameters_show_their_allowed_values_to_ros2_param_describe(ros, tmp_path):
    from era_controller.policies import known_specs
    from era_sim.bag.common import STORAGES
    from era_sim.record_node import RecordNode
    from era_sim.session import STARTS
    from era_sim.sim_node import MODES

    sim = make_sim(ros, n=3, episodes=1, seed=0)
    pol = make_policy(ros, n=3)
    rec = ros.add(RecordNode(context=ros.context, parameter_overrides=[P("output", str(tmp_path / "bag"))]))
    try:
        for node, name, choices in [(sim, "mode", MODES), (sim, "starts", STARTS),
                                    (rec, "storage", STORAGES), (pol, "policy", known_specs()),
                                    (pol, "fallback", known_specs())]:
            constraints = node.describe_parameter(name).additional_constraints
            assert constraints.startswith("one of: ") and all(c in constraints for c in choices), (name, constraints)
    finally:
        rec.close_bag()


def test_markers_draw_the_arm_for_rviz_only_while_someone_listens(ros, monkeypatch):
    """sim_node's MarkerArray: the arm, goal, limits, one bar per spring coloured
    by its clutch and a label, in frame era_base; built only while subscribed."""
    from visualization_msgs.msg import Marker, MarkerArray
    from era_sim import markers
    from era_sim.render import ENGAGED_RGB, LOCKED_RGB

    # the core's type numbers are the message's
    assert (markers.CUBE, markers.SPHERE, markers.LINE_STRIP, markers.LINE_LIST, markers.TEXT_VIEW_FACING) == (
        Marker.CUBE, Marker.SPHERE, Marker.LINE_STRIP, Marker.LINE_LIST, Marker.TEXT_VIEW_FACING)
    built = []
    real = SimNode._marker_array
    monkeypatch.setattr(SimNode, "_marker_array", lambda self, snap: built.append(1) or real(self, snap))
    make_policy(ros, n=3)
    sim = make_sim(ros, n=3, episodes=0, seed=0)
    ros.spin_until(lambda: sim.session.state.step >= 5, what="steps without a marker listener")
    assert built == []
    got = []
    ros.node("rviz").create_subscription(MarkerArray, "/markers", got.append, 10)
    ros.spin_until(lambda: len(got) >= 3, what="markers")
    msg = got[-1]
    by = {(m.ns, m.id): m for m in msg.markers}
    assert {m.header.frame_id for m in msg.markers} == {markers.FRAME}
    assert sorted(k for k in by if k[0] == "springs") == [("springs", i) for i in range(3)]
    assert {("arm", 0), ("arm", 1), ("goal", 0), ("limits", 0), ("label", 0)} <= set(by)
    arm = by[("arm", 0)]
    assert len(arm.points) == 2 and arm.points[0].x == 0.0
    # the tip lies on the link's circle, and the label says which episode and step
    tip = arm.points[1]
    assert abs(math.hypot(tip.x, tip.z) - sim.session.params.length) < 1e-9
    assert "episode" in by[("label", 0)].text and "step" in by[("label", 0)].text
    for i in range(3):
        rgb = tuple(round(c * 255) for c in (by[("springs", i)].color.r, by[("springs", i)].color.g,
                                              by[("springs", i)].color.b))
        assert rgb in (ENGAGED_RGB, LOCKED_RGB)


def test_actuator_state_keeps_a_deep_latched_history(ros):
    """Depth 1,000 (the issue: depth 10 lost 6% of the states to a slow Python
    subscriber), still reliable and transient local."""
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    sim = make_sim(ros, n=3, episodes=0, seed=0)
    (info,) = sim.get_publishers_info_by_topic("/actuator_state")
    q = info.qos_profile
    assert (q.reliability, q.durability) == (ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)
    assert sim.pub_state.qos_profile.depth >= 1000


def test_the_tracking_task_runs_over_ros_with_motor_torque_and_energy_on_the_messages(ros):
    """sim_node task:=track and policy_node task:=track (greedy): the episode
    over ROS equals the same session without ROS (return, energy), and the
    messages carry the reference, its look-ahead, the motor torque and the energy."""
    from era_sim.params import load_params
    from era_sim.session import ArmSession
    from era_controller.tracking import load_tracking_controller

    n = 3
    rec = Recorder(ros)
    make_policy(ros, n=n, policy="greedy", task="track")
    sim = make_sim(ros, n=n, episodes=1, seed=5, task="track", max_episode_steps=40)
    ros.spin_until(lambda: sim.done and rec.episode(0) is not None, timeout=60, what="a tracking episode")
    ep = rec.episode(0)
    # the same episode without ROS
    s = ArmSession(n=n, seed=5, task="track", max_episode_steps=40, episodes=1)
    ctl = load_tracking_controller("greedy", n=n)
    st, total = s.start(), 0.0
    while True:
        a, m = ctl.act(st.observation)
        r = s.apply(a, "greedy", m * s.params.plant.motor.torque_limit)
        total += r.transition.reward
        st = r.state
        if r.ended is not None:
            break
    assert ep.episode_return == pytest.approx(total, abs=1e-9) and ep.steps == r.ended.steps
    e = r.ended.energy
    assert ep.electrical_energy == pytest.approx(e["motor_electrical"] + e["clutch_electrical"])
    assert ep.rms_tracking_error == pytest.approx(r.ended.rms_tracking_error) and ep.rms_tracking_error > 0
    assert abs(ep.energy_residual) < 1e-4 and ep.dissipated_viscous > 0
    # every field of the summary, each from the episode's record (written out here, once)
    end = r.ended
    assert (ep.policy, ep.episode, ep.steps, ep.outcome) == (end.policy, end.episode, end.steps, end.outcome)
    want = dict(goal=end.goal,
                start_angle=end.start_angle, start_velocity=end.start_velocity, motor_energy=e["motor_electrical"],
                clutch_energy=e["clutch_electrical"], load_work=e["load_work"], stored_change=end.stored_change,
                energy_residual=e["residual"], **{f"dissipated_{k}": e[k] for k in (
                    "hysteresis", "viscous", "coulomb", "copper", "braking", "clutch")})
    assert {k: getattr(ep, k) for k in want} == pytest.approx(want, rel=1e-9, abs=1e-12)
    states = [x for x in rec.states if x.episode == 0]
    assert all(len(x.reference_ahead) == load_params(n).plant.tracking.lookahead for x in states)
    assert any(x.motor_torque != 0.0 for x in states) and states[-1].electrical_energy > 0
    assert any(c.motor_torque != 0.0 for c in rec.commands)
    assert sim.counters["commands_rejected"] == 0


def test_policy_node_swaps_to_the_learned_tracking_controller_at_runtime_and_refuses_a_bad_one(ros):
    """task:=track: the shipped learned controller (an era-hybrid artifact) takes
    over from greedy through the policy parameter, then the same with rollouts;
    a goal-task artifact, a missing path or a rollout of a planner is refused
    with its reason and the running controller goes on."""
    from era_controller.artifacts import pretrained_path

    n = 5
    pol = make_policy(ros, n=n, policy="greedy", task="track", load_wait=10.0)
    sim = make_sim(ros, n=n, episodes=0, seed=3, task="track")
    ros.spin_until(lambda: sim.session.step_index > 3, what="tracking under greedy")
    client = ros.node("param_client")

    def controls(what):
        accepted = sim.counters["commands_accepted"]
        ros.spin_until(lambda: sim.counters["commands_accepted"] > accepted + 5, what=what)

    def swap(spec, swaps, kind):
        ok, reason = set_parameter(client, ros.executor, "/policy_node", "policy", spec)
        assert ok, reason
        ros.spin_until(lambda: pol.counters["swaps"] == swaps, what=f"{spec} taking over")
        controls(f"control under {spec}")
        assert pol.policy_label == spec and type(pol.policy).__name__ == kind

    def refused(spec, why, rejected, label):
        ok, reason = set_parameter(client, ros.executor, "/policy_node", "policy", spec)
        assert not ok and why in reason, reason
        assert pol.policy_label == label and pol.counters["swaps_rejected"] == rejected

    swap("learned", 1, "TrackLearned")
    refused(pretrained_path(n), "not the track task", 1, "learned")
    refused("/no/such/artifact.json", "no era-hybrid artifact at '/no/such/artifact.json' (no such file)", 2,
            "learned")
    controls("control going on")
    swap("rollout:learned", 2, "TrackRollout")
    refused("rollout:beam", "rollout:beam", 3, "rollout:learned")
    assert sim.counters["commands_rejected"] == 0


def test_a_reference_trajectory_topic_replaces_the_reference_and_bad_ones_are_refused(ros):
    from trajectory_msgs.msg import JointTrajectory

    from era_controller.follow_client import trajectory_msg

    n = 3
    rec = Recorder(ros)
    make_policy(ros, n=n, policy="greedy", task="track")
    sim = make_sim(ros, n=n, episodes=0, seed=1, task="track")
    pub = rec.node.create_publisher(JointTrajectory, "/reference", 10)
    ros.spin_until(lambda: pub.get_subscription_count() > 0 and sim.session.step_index > 3, what="tracking")

    def traj(points, names=None):
        return trajectory_msg(points, joints=names)
    pub.publish(traj([(0.0, -0.3), (2.0, -0.3)]))
    ros.spin_until(lambda: sim.counters["references_accepted"] == 1, what="the reference accepted")
    ros.spin_until(lambda: any(abs(x.reference + 0.3) < 1e-12 for x in rec.states[-3:]), what="it tracked")
    for bad in (traj([(0.0, 5.0)]), traj([(1.0, 0.0), (0.5, 0.0)]), traj([(0.0, math.nan)]), traj([]),
                traj([(0.0, 0.0)], names=("a", "b"))):
        pub.publish(bad)
    ros.spin_until(lambda: sim.counters["references_rejected"] == 5, what="five refusals")
    step = sim.session.step_index
    ros.spin_until(lambda: sim.session.step_index > step + 3, what="the episode going on")
    assert sim.counters["references_accepted"] == 1


def test_a_policy_node_of_the_other_task_holds_the_clutches_and_counts_it(ros):
    """Found by a new user: a goal-task policy_node driving a track-task sim_node
    decided as if the reference were a goal, with no word (the reverse pairing
    held and said so). Both now hold the clutches, count it and log why."""
    pols, sims, recs = {}, {}, {}
    for ns, policy_task, sim_task in (("arm0", "goal", "track"), ("arm1", "track", "goal")):
        recs[ns] = Recorder(ros, ns)
        pols[ns] = make_policy(ros, ns=ns, n=3, policy="greedy", task=policy_task)
        sims[ns] = make_sim(ros, ns=ns, n=3, episodes=0, seed=1, task=sim_task)
    ros.spin_until(lambda: all(p.counters["held_invalid_state"] >= 3 for p in pols.values()),
                   what="both controllers holding")
    for ns, pol in pols.items():
        assert {c.policy for c in recs[ns].commands} == {"hold"}, ns
        assert all(c.motor_torque == 0.0 for c in recs[ns].commands)
        assert sims[ns].counters["commands_rejected"] == 0


def test_the_goal_task_refuses_a_motor_torque_and_the_tracking_task_one_past_its_limit(ros):
    from era_sim.session import ArmSession, CommandRejected

    for task, torque in (("goal", 0.5), ("track", 2.81)):
        s = ArmSession(n=3, seed=0, task=task)
        st = s.start()
        with pytest.raises(CommandRejected, match="motor"):
            s.check_command(st.episode, st.step, 0, [False] * 3, torque)
        for bad in (math.nan, math.inf, 1e308):
            with pytest.raises(CommandRejected):
                s.check_command(st.episode, st.step, 0, [False] * 3, bad)
    s.check_command(st.episode, st.step, 0, [False] * 3, -2.8)      # at the limit: fine
    goal = ArmSession(n=3, seed=0)
    goal.start()
    with pytest.raises(ValueError, match="tracking task"):
        goal.replace_reference([0.0])
    with pytest.raises(ValueError, match="starts=report"):
        ArmSession(n=3, task="track", starts="report")
    # over ROS: the refusal is counted and the state does not move
    sim = make_sim(ros, n=3, episodes=0, seed=0)
    rec = Recorder(ros)
    pub = rec.node.create_publisher(ClutchCommand, "/clutch_command", 10)
    ros.spin_until(lambda: pub.get_subscription_count() > 0, what="sim subscribed")
    st = sim.session.state
    pub.publish(ClutchCommand(episode=st.episode, step=st.step, action=0, clutches=[False] * 3, policy="test",
                              motor_torque=1.0))
    ros.spin_until(lambda: sim.counters["commands_rejected"] >= 1, what="the refusal")
    assert sim.session.state.step == st.step
    # the same command with the motor off steps: the refusal was the torque's
    pub.publish(ClutchCommand(episode=st.episode, step=st.step, action=0, clutches=[False] * 3, policy="test",
                              motor_torque=0.0))
    ros.spin_until(lambda: sim.session.step_index == st.step + 1 or sim.session.episode != st.episode,
                   what="the motor-off command applied")
    assert sim.counters["commands_rejected"] == 1


def test_a_stamped_trajectory_starts_at_its_stamp_sampled_at_its_own_time(ros):
    """A trajectory stamped 1.23 s of sim time ahead starts at the first control
    step at or after it, sampled at its own time there (not rounded to a step)."""
    from era_controller.follow_client import trajectory_msg
    sim = make_sim(ros, n=3, episodes=0, seed=2, task="track")
    rec = Recorder(ros)
    ros.spin_until(lambda: sim.session.running, what="an episode")
    sec, nanosec = sim._sim_time()
    stamp = sec + nanosec * 1e-9 + 1.23
    msg = trajectory_msg([(0.0, -0.4), (2.0, 0.0)], stamp)   # a ramp: its value tells the time it was sampled at
    angles, start = sim._sample_trajectory(msg)
    now = sim.session.step_index
    rate = sim.control_rate
    assert start == now + 25                     # 1.23 s at 20 Hz: step 24.6 -> the 25th
    offset = 25 / rate - 1.23                    # 0.02 s into the trajectory at that step
    assert angles[0] == pytest.approx(-0.4 + 0.2 * offset, abs=1e-9)
    assert angles[1] == pytest.approx(-0.4 + 0.2 * (offset + 1 / rate), abs=1e-9)
    # the reset service of the tracking task says what it takes instead of misreporting the options
    client = rec.node.create_client(ResetEpisode, "/reset_episode")
    resp = reset_to(ros, client, 0.0, 0.0, 0.0)
    assert not resp.success and "randomize" in resp.message


def test_the_packed_messages_and_rclpys_typed_ones_carry_the_same_loop(ros, monkeypatch):
    """The same seeded episodes through the hand-packed bytes (era_sim.cdr) and
    through rclpy's typed messages (ERA_FAST_CDR=0): every summary, transition,
    command and state alike, field for field."""
    def run(ns, fast):
        monkeypatch.setenv("ERA_FAST_CDR", "1" if fast else "0")
        rec = Recorder(ros, ns)
        pol = make_policy(ros, ns, n=3, policy="greedy")
        sim = make_sim(ros, ns, n=3, episodes=3, seed=4, starts="report")
        assert sim.packed_messages == pol.packed_messages == fast
        ros.spin_until(lambda: len(rec.episodes) == 3 and sim.done, what=f"three episodes ({ns})")
        ros.spin_until(lambda: len(rec.transitions) == sum(e.steps for e in rec.episodes), what="transitions")

        def plain(msgs):   # every field; the header as its stamp and frame
            out, seen = [], set()
            for m in msgs:
                key = (m.episode, getattr(m, "step", getattr(m, "steps", None)))
                if key in seen:    # a state republished on a busy machine, and its second answer
                    continue
                seen.add(key)
                out.append({k: ((v.stamp.sec, v.stamp.nanosec, v.frame_id) if k == "header" else
                                v if isinstance(v, (int, float, str, bool)) else list(v))
                            for k in m.get_fields_and_field_types() for v in [getattr(m, k)]})
            return out
        return [plain(x) for x in (rec.episodes, rec.transitions, rec.commands, rec.states)]

    fast, typed = run("fast", True), run("typed", False)
    assert len(fast[0]) == 3 and len(fast[1]) > 10
    for got, want in zip(fast, typed):
        assert got == want


def test_wait_for_recorders_holds_the_first_state_until_a_transitions_subscriber_listens(ros):
    """A recorder started first gets every step from step 0: with
    wait_for_recorders:=1 the sim sends nothing (and the controller has
    nothing to answer) until a transitions subscriber has matched; then
    episode 0 starts and each of its steps is recorded."""
    from era_msgs.msg import ActuatorState as State

    states = []
    ros.node("watcher").create_subscription(State, "/actuator_state", states.append, 100)
    make_policy(ros, n=3)
    sim = make_sim(ros, n=3, episodes=2, seed=0, wait_for_recorders=1)
    deadline = time.monotonic() + 0.5
    while time.monotonic() < deadline:        # half a second of a graph with no recorder
        ros.executor.spin_once(timeout_sec=0.02)
    assert sim.waiting_for_recorders and sim.session.episode == -1
    assert sim.counters["steps"] == 0 and states == []
    rec = Recorder(ros)
    ros.spin_until(lambda: sim.done and len(rec.episodes) == 2, what="two episodes once recorded")
    ros.spin_until(lambda: len(rec.transitions) == sum(e.steps for e in rec.episodes), what="every transition")
    first = [(t.episode, t.step) for t in rec.transitions if t.episode == 0]
    assert first == [(0, i) for i in range(rec.episode(0).steps)]
    assert sim.wait_for_recorders == 1


def test_wait_for_recorders_gives_way_to_a_reset_and_is_read_only(ros):
    """A reset_episode request starts at once (the wait then ends), and the
    parameter cannot change at runtime."""
    from era_msgs.srv import ResetEpisode

    sim = make_sim(ros, n=3, episodes=0, seed=0, wait_for_recorders=5)
    client = ros.node("resetter").create_client(ResetEpisode, "/reset_episode")
    ros.spin_until(lambda: client.service_is_ready(), what="the reset service")
    future = client.call_async(ResetEpisode.Request(randomize=True, seed=3))
    ros.spin_until(future.done, what="the reset answered")
    assert future.result().success and sim.session.episode == 0
    ros.spin_until(lambda: not sim.waiting_for_recorders, what="the wait given up")
    assert sim.session.episode == 0                 # the timer started no second episode
    (result,) = sim.set_parameters([P("wait_for_recorders", 0)])
    assert not result.successful and sim.wait_for_recorders == 5


@pytest.mark.parametrize("via", ["bytes", "identified"])
def test_commands_known_by_their_bytes_are_judged_as_decoding_them_would(ros, monkeypatch, via):
    """sim_node's short path (cdr.CommandMatcher: a command accepted before,
    answering the state just sent) against the long one (decode and judge
    every command): the same commands (valid ones, repeats, stale ones,
    disagreeing bits, a motor torque, junk, oversized, non-canonical but
    valid bytes, another frame_id; ``identified``: through the binding
    path, with a foreign publisher now and then) to two sims, one with the
    short path off: every answer, state, summary, counter and reject reason
    alike, and the short path taken."""
    from era_sim import cdr
    from era_sim.layout import bit_list

    monkeypatch.setenv("ERA_FAST_CDR", "1")
    # no graph queries (the fake publishers are in no graph): a foreign command is refused and never
    # rebinds, whenever either sim would have asked
    monkeypatch.setattr(SimNode, "_graph_due", lambda self: False)

    class Sent:
        def __init__(self):
            self.items = []

        def publish(self, data):
            self.items.append(data)

    sims = [ros.add(SimNode(namespace=ns, context=ros.context, message_info=via == "identified",
                            parameter_overrides=[P("n", 3), P("episodes", 0), P("seed", 2),
                                                 P("controller_timeout", 3600.0)]))     # no rebinding by time
            for ns in ("short", "long")]
    assert sims[0].packed_messages and sims[0]._matcher is not None
    assert sims[0].binding == (via == "identified")
    sims[1]._matcher = None
    ours, theirs = {"publisher_gid": {"data": list(range(16))}}, {"publisher_gid": {"data": [7] * 16}}
    outs = []
    for sim in sims:
        states, summaries = [], Sent()
        sim._send_state, sim.pub_episode = states.append, summaries
        outs.append((states, summaries.items))
    decoded = [0, 0]
    real_decode = cdr.decode_command

    def counting(data, _which=[0]):
        decoded[_which[0]] += 1
        return real_decode(data)
    monkeypatch.setattr(cdr, "decode_command", counting)
    # the first state was sent before the capture: send it again, as a republish would
    for sim in sims:
        sim._publish_state(sim.session.state)
    rng = np.random.default_rng(5)
    packer = cdr.CommandPacker(3)
    last = b""
    kinds = ["ok"] * 12 + ["again", "odd", "bits", "episode", "head", "trailing", "junk", "motor", "short",
                           "oversized", "frame", "edge"] + (["foreign"] if via == "identified" else [])
    # "edge": a command of nearly MAX_COMMAND_BYTES with an empty frame_id (accepted, learnt), then its
    # part after the sim's longer head: over the limit, refused by both paths
    edge_label = next("y" * k for k in range(cdr.MAX_COMMAND_BYTES, 0, -1)
                      if len(cdr.encode_command(0, 0, "", 0, 0, 0, [False] * 3, "y" * k)) <= cdr.MAX_COMMAND_BYTES)
    for i in range(600):
        a_sim = sims[0]
        head, ep, step = a_sim._state_head, a_sim.session.episode, a_sim.session.step_index
        action, label = int(rng.integers(0, 8)), ("random", "greedy")[int(rng.integers(0, 2))]
        kind = kinds[int(rng.integers(0, len(kinds)))]
        data = packer.pack(head, ep, step, action, label)
        if kind == "again":
            data = last or data
        elif kind == "odd":                      # a clutch byte of 2: true, as bools go, but not canonical
            raw = bytearray(data)
            raw[len(head) + 20] = 2 if raw[len(head) + 20] else 0
            data = bytes(raw)
        elif kind == "bits":
            data = cdr.encode_command(0, 0, "era_joint", ep, step, action, bit_list(action ^ 1, 3), label)
        elif kind == "episode":
            data = packer.pack(head, ep + 1, step, action, label)
        elif kind == "head":                     # another stamp: decoded, accepted
            data = cdr.encode_command(7, 8, "elsewhere", ep, step, action, bit_list(action, 3), label)
        elif kind == "trailing":
            data = data + b"\x00"
        elif kind == "junk":
            data = bytes(rng.integers(0, 256, size=int(rng.integers(0, 60)), dtype=np.uint8))
        elif kind == "motor":
            data = cdr.encode_command(0, 0, "era_joint", ep, step, action, bit_list(action, 3), label, 0.5)
        elif kind == "short":
            data = data[:len(head) + 14]
        elif kind == "oversized":            # valid but for its size: refused before it is read, both ways
            data = cdr.encode_command(0, 0, "", ep, step, action, bit_list(action, 3), "x" * cdr.MAX_COMMAND_BYTES)
        elif kind == "frame":                # another frame_id's length: decoded, accepted, learnt
            data = cdr.encode_command(1, 2, "a_much_longer_frame_id", ep, step, action, bit_list(action, 3), label)
        sends = [data]
        if kind == "edge":
            first = cdr.encode_command(0, 0, "", ep, step, action, bit_list(action, 3), edge_label)
            assert len(first) <= cdr.MAX_COMMAND_BYTES < len(first) + 8     # the sim's head is 8 bytes longer
            sends = [first, None]        # None: the same part after the head of the state that follows
        for data in sends:
            if data is None:
                h2, e2, s2 = a_sim._state_head, a_sim.session.episode, a_sim.session.step_index
                data = h2 + cdr.encode_command(0, 0, "", e2, s2, action, bit_list(action, 3),
                                               edge_label)[len(cdr.head(0, 0, "")):]
                assert len(data) > cdr.MAX_COMMAND_BYTES
            answers = []
            for which, sim in enumerate(sims):
                counting.__defaults__[0][0] = which
                if via == "identified":
                    before = sim.counters["commands_accepted"]
                    sim._on_identified_command(data, theirs if kind == "foreign" else ours)
                    answers.append(sim.counters["commands_accepted"] > before)
                else:
                    answers.append(sim._on_command_bytes(data))
            a, b = sims
            assert answers[0] == answers[1] and a._policy == b._policy, (i, kind)
            assert a.counters == b.counters and a.rejects == b.rejects and a._last_reject == b._last_reject, (i, kind)
            assert (a._bound is None) == (b._bound is None) and (a._bound is None or a._bound[0] == b._bound[0])
            last = data
    a, b = sims
    assert outs[0][0] == outs[1][0] and len(outs[0][0]) > 300          # every state, byte for byte
    assert outs[0][1] == outs[1][1] and len(outs[0][1]) >= 5           # every summary
    assert a.counters == b.counters and a.rejects == b.rejects and a._last_reject == b._last_reject
    assert a.session.state == b.session.state and a._policy == b._policy
    assert set(a.rejects) >= {"stale", "bits_disagree", "out_of_range", "malformed", "oversized"}
    assert (a._bound is not None and a._bound[0] == bytes(range(16))) if via == "identified" else a._bound is None
    assert a.rejects["foreign"] > 0 if via == "identified" else "foreign" not in a.rejects
    assert decoded[0] < decoded[1] / 2 and len(a._matcher) > 0       # the short path did most of the work



def test_a_strict_policy_node_whose_policy_does_not_load_raises(ros):
    """closed_loop's policy node (strict): a policy that does not load is an
    error for the run; not strict (policy_node alone), the fallback runs."""
    from era_controller.policy_node import PolicySpecError

    with pytest.raises(PolicySpecError, match="unknown policy spec 'bogus'"):
        PolicyNode(context=ros.context, strict=True, parameter_overrides=[Parameter("policy", value="bogus")])
    pol = ros.add(PolicyNode(context=ros.context, parameter_overrides=[Parameter("policy", value="bogus")]))
    assert pol.policy_label == "greedy"
