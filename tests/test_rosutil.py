"""era_sim.rosutil's handle calls: the per-step publish and subscriber count
on a publisher's rclpy handle, as the wrappers do them."""

from __future__ import annotations

import pytest

pytest.importorskip("rclpy", reason="needs the built workspace: source env.sh")
from rclpy.serialization import serialize_message  # noqa: E402
from std_msgs.msg import UInt64  # noqa: E402

from rclpy.node import Node  # noqa: E402

from era_sim.rosutil import GraphQosEvents, handle_calls  # noqa: E402


class Quiet(GraphQosEvents, Node):
    """A node made as sim_node makes its entities (without rclpy's default QoS-event handlers)."""


def test_handle_calls_publish_and_count_as_the_publisher_does_and_fail_cleanly_once_destroyed(ros):
    node = ros.node("handle_calls")
    pub = node.create_publisher(UInt64, "/handle_calls", 10)
    publish_raw, listeners = handle_calls(pub)
    assert listeners() == pub.get_subscription_count() == 0
    got = []
    ros.node("handle_listener").create_subscription(UInt64, "/handle_calls", got.append, 10)
    ros.spin_until(lambda: listeners() == 1, what="the subscriber to match")
    assert pub.get_subscription_count() == 1
    publish_raw(serialize_message(UInt64(data=41)))
    ros.spin_until(lambda: got, what="the message")
    assert [m.data for m in got] == [41]
    node.destroy_publisher(pub)
    # a destroyed publisher: an error, as its wrappers give, never a crash
    for call in (lambda: publish_raw(serialize_message(UInt64(data=42))), listeners):
        with pytest.raises(Exception) as err:
            call()
        assert err.type.__name__ == "RCLError"     # rcl's error (the wrappers raise InvalidHandle)


def test_a_node_whose_init_raises_is_destroyed_before_the_error_goes_on(ros):
    """build_node (spin_node_main's): a Node class, or a partial of one, whose
    __init__ raises after creating entities has them destroyed with the node
    (Node.destroy_node, not the subclass's, which may read what __init__ never
    set) before the error reaches the caller; anything else is just called."""
    import functools

    from era_sim.rosutil import build_node

    class HalfBuilt(Node):
        built = []

        def __init__(self, fail: bool, **kwargs) -> None:
            super().__init__("half_built", **kwargs)
            HalfBuilt.built.append(self)
            self.pub = self.create_publisher(UInt64, "/half_built", 10)
            self.own_destroys = 0
            if fail:
                raise ValueError("n: refused")

        def destroy_node(self):
            self.own_destroys += 1
            return super().destroy_node()

    with pytest.raises(ValueError, match="n: refused"):
        build_node(functools.partial(HalfBuilt, True, context=ros.context))
    half = HalfBuilt.built[-1]
    with pytest.raises(Exception) as err:          # its publisher went with the node
        half.pub.get_subscription_count()
    assert err.type.__name__ in ("InvalidHandle", "RCLError") and half.own_destroys == 0
    # built without build_node, the same failure leaves the node's publisher alive
    with pytest.raises(ValueError):
        HalfBuilt(True, context=ros.context)
    left = HalfBuilt.built[-1]
    assert left.pub.get_subscription_count() == 0
    Node.destroy_node(left)
    ok = build_node(functools.partial(HalfBuilt, False, context=ros.context))
    assert ok.pub.get_subscription_count() == 0 and ok.own_destroys == 0
    ok.destroy_node()
    assert build_node(lambda: "not a node") == "not a node"


def _other_context():
    """A second rclpy context: another DDS participant, as another process is
    (one participant refuses a second message type on a topic)."""
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    return ctx


def test_graph_qos_events_nodes_have_no_default_event_handlers_but_keep_explicit_ones(ros):
    """GraphQosEvents: rclpy's default QoS-event handlers (one Python Waitable
    each, tested on every spin of the SingleThreadedExecutor) are not made;
    explicit event_callbacks are kept as given."""
    from rclpy.event_handler import PublisherEventCallbacks

    from era_msgs.msg import ClutchCommand
    from era_sim.rosutil import COMMAND_QOS

    plain = ros.node("plain_events")
    plain.create_publisher(UInt64, "/events_a", 10)
    plain_count = len(list(plain.waitables))
    assert plain_count >= 2          # rclpy's defaults: what the mixin leaves out (else this test proves nothing)
    quiet = ros.add(Quiet("quiet_events", context=ros.context))
    quiet.create_publisher(UInt64, "/events_a", 10)
    quiet.create_subscription(ClutchCommand, "/events_b", lambda m: None, COMMAND_QOS)
    assert list(quiet.waitables) == []   # not even /parameter_events' publisher (made in Node.__init__)
    quiet.create_publisher(UInt64, "/events_c", 10, event_callbacks=PublisherEventCallbacks())
    assert len(list(quiet.waitables)) >= 1


def test_qos_watch_warns_once_of_each_endpoint_that_cannot_match_and_forgets_those_gone(ros):
    import time

    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from era_msgs.msg import ClutchCommand, Transition
    from era_sim.rosutil import COMMAND_QOS, STREAM_QOS, UNKNOWN_NODE, QosWatch

    node = ros.add(Quiet("watched", context=ros.context))
    node.create_publisher(Transition, "/qw_stream", STREAM_QOS)
    node.create_subscription(ClutchCommand, "/qw_command", lambda m: None, COMMAND_QOS)
    watch = QosWatch(node)
    ctx, ctx_typed = _other_context(), _other_context()
    try:
        other = rclpy.create_node("other_end", context=ctx)
        latched = other.create_subscription(Transition, "/qw_stream", lambda m: None,
                                            QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        other.create_subscription(Transition, "/qw_stream", lambda m: None, STREAM_QOS)     # matches
        typed = rclpy.create_node("other_type", context=ctx_typed)   # a participant of its own (its own type)
        typed.create_subscription(String, "/qw_stream", lambda m: None, 10)
        other.create_publisher(ClutchCommand, "/qw_command",
                               QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        other.create_publisher(ClutchCommand, "/qw_command", COMMAND_QOS)                    # matches
        def named(infos, count):           # the graph knows an endpoint before it knows its node's name
            return len(infos) == count and all(i.node_name != UNKNOWN_NODE for i in infos)
        ros.spin_until(lambda: named(node.get_subscriptions_info_by_topic("/qw_stream"), 3)
                       and named(node.get_publishers_info_by_topic("/qw_command"), 2)
                       and node.get_publishers_info_by_topic("/qw_stream")          # and its own ends
                       and node.get_subscriptions_info_by_topic("/qw_command"), what="the other ends")
        said = sorted(watch.check())
        assert len(said) == 3, said
        assert "publisher /other_end on '/qw_command'" in said[0] and "Best effort publisher" in said[0]
        assert "subscription /other_end on '/qw_stream' has a QoS incompatible" in said[1]
        assert "transient local subscription" in said[1]
        assert "subscription /other_type on '/qw_stream' has type std_msgs/msg/String, this node's " \
               "era_msgs/msg/Transition" in said[2]
        assert watch.check() == [] and sorted(watch.mismatched) == said      # once each, still counted
        other.destroy_subscription(latched)
        deadline = time.monotonic() + 10
        while len(watch.mismatched) != 2 and time.monotonic() < deadline:
            ros.spin_for(0.05)
            watch.check()
        assert len(watch.mismatched) == 2 and not any("transient local" in line for line in watch.mismatched)
        other.destroy_node()
        typed.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
        rclpy.shutdown(context=ctx_typed)


def test_qos_watch_looks_at_its_topics_in_turn_and_refuses_a_bad_share(ros):
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile

    from era_sim.rosutil import QosWatch

    for bad in (0, -1, True, 1.5, "2", None.__class__, 10 ** 100 * -1):
        with pytest.raises(ValueError, match="topics_per_check"):
            QosWatch(None, topics_per_check=bad)

    node = ros.add(Quiet("in_turn", context=ros.context))
    node.create_publisher(UInt64, "/turn_a", 10)
    node.create_publisher(UInt64, "/turn_b", 10)
    ctx = _other_context()
    try:
        other = rclpy.create_node("turn_other", context=ctx)
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        for topic in ("/turn_a", "/turn_b"):
            other.create_subscription(UInt64, topic, lambda m: None, latched)
        ros.spin_until(lambda: all(node.get_subscriptions_info_by_topic(t) and node.get_publishers_info_by_topic(t)
                                   for t in ("/turn_a", "/turn_b")), what="the subscribers and its own ends")
        # 3 topics (/parameter_events too, first in their order), one a check, then round again
        watch = QosWatch(node, topics_per_check=1)
        said = [watch.check() for _ in range(4)]
        assert ["/turn_a" in "".join(s) for s in said] == [False, True, False, False]
        assert ["/turn_b" in "".join(s) for s in said] == [False, False, True, False]
        assert len(watch.mismatched) == 2
        other.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


def test_qos_watch_names_an_endpoint_the_graph_cannot_name_and_waits_for_its_own_end():
    """A fake graph: an endpoint of a participant outside ROS (the graph has
    no node name for it) is still warned of, and once more, named, when the
    graph learns its node's name; a topic whose own end the graph does not
    show yet is looked at again later, not judged; a topic the node no longer
    has is forgotten."""
    from types import SimpleNamespace as NS

    from rclpy.qos import DurabilityPolicy, QoSProfile

    from era_msgs.msg import Transition
    from era_sim.rosutil import STREAM_QOS, UNKNOWN_NODE, QosWatch

    warned = []
    own_end = NS(node_name="me", node_namespace="/", qos_profile=STREAM_QOS, topic_type="era_msgs/msg/Transition")
    stranger = NS(node_name=UNKNOWN_NODE, node_namespace=UNKNOWN_NODE, endpoint_gid=[7] * 16,
                  topic_type="era_msgs/msg/Transition",
                  qos_profile=QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    graph = {"own": []}
    node = NS(publishers=[NS(topic_name="/t", msg_type=Transition)], subscriptions=[],
              get_name=lambda: "me", get_namespace=lambda: "/",
              get_publishers_info_by_topic=lambda topic: graph["own"],
              get_subscriptions_info_by_topic=lambda topic: [stranger],
              get_logger=lambda: NS(warning=warned.append))
    watch = QosWatch(node)
    assert watch.check() == [] and watch.mismatched == []      # its own end not in the graph yet
    graph["own"] = [own_end]
    said = watch.check()
    assert said == warned and len(said) == 1
    assert said[0].startswith("subscription of a node the graph does not name (yet) on '/t' has a QoS incompatible")
    assert watch.check() == []                                # once
    stranger.node_name, stranger.node_namespace = "late", "/"  # the graph learns its node's name
    said = watch.check()
    assert len(said) == 1 and said[0].startswith("subscription /late on '/t'") and len(warned) == 2
    assert watch.check() == [] and watch.mismatched == said
    node.publishers.clear()                                   # its own end destroyed: nothing left to count
    assert watch.check() == [] and watch.mismatched == []


@pytest.mark.parametrize("argv, status, words", [
    (["sim_node"], None, None),
    (["sim_node", "--ros-args", "-p", "n:=3", "-r", "__ns:=/arm0"], None, None),
    # found by a new user: --help started the node; a malformed override gave rcl's traceback
    (["trainer_node", "--help"], 0, "trainer_node: learns from live transitions"),
    (["trainer_node", "--ros-args", "-p", "n:=3", "--", "-h"], 0, "Parameters: ``n`` (5)"),
    (["trainer_node", "--ros-args", "-p", "target_node:="], 2,
     "bad --ros-args: Couldn't parse parameter override rule: '-p target_node:='"),
    (["trainer_node", "--ros-args", "-p"], 2,
     "bad --ros-args: Couldn't parse trailing -p flag. No parameter override rule found."),
    (["trainer_node", "--n", "5"], 2, "unexpected argument '--n': settings are parameters, after --ros-args"),
    # found by a review: rcl's own "unknown ROS argument" was still a traceback, --help inside --ros-args too
    (["trainer_node", "--ros-args", "-p", "n:=3", "--help"], 0, "trainer_node: learns from live transitions"),
    (["trainer_node", "--ros-args", "--log_level", "debug"], 2,
     "bad --ros-args: unknown ROS argument(s) '--log_level', 'debug' (-p name:=value sets a parameter"),
    (["trainer_node", "--ros-args", "--params-file", "/nonexistent/p.yaml"], 2,
     "bad --ros-args: Couldn't parse params file: '--params-file /nonexistent/p.yaml'. Error: Error opening YAML"),
    (["trainer_node", ""], 2, "unexpected argument ''"),
])
def test_a_node_command_line_is_judged_before_anything_starts(argv, status, words):
    from era_controller.trainer_node import TrainerNode
    from era_sim.rosutil import command_line_verdict

    verdict = command_line_verdict(argv, TrainerNode)
    if status is None:
        assert verdict is None
        return
    assert verdict[0] == status and words in verdict[1], verdict
    assert "arguments.c" not in verdict[1] and "error not set" not in verdict[1] and "\n" not in verdict[1] \
        or status == 0


def test_a_malformed_params_file_keeps_the_parser_s_reason_on_one_line(tmp_path):
    from era_controller.trainer_node import TrainerNode
    from era_sim.rosutil import command_line_verdict

    bad = tmp_path / "p.yaml"
    bad.write_text("a: [unclosed\n")
    status, text = command_line_verdict(["trainer_node", "--ros-args", "--params-file", str(bad)], TrainerNode)
    assert status == 2 and text.startswith(f"bad --ros-args: Couldn't parse params file: '--params-file {bad}'")
    assert "Error: " in text and "parse.c" not in text and "\n" not in text, text


def test_node_help_reads_the_module_docstring_through_a_partial():
    import functools

    from era_sim.rosutil import node_help
    from era_sim.sim_node import SimNode

    text = node_help(functools.partial(SimNode, message_info=True))
    assert text.startswith("sim_node: the simulated ERA arm") and "mode" in text
