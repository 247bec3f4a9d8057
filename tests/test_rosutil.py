"""era_sim.rosutil's handle calls: the per-step publish and subscriber count
on a publisher's rclpy handle, as the wrappers do them."""

from __future__ import annotations

import pytest

pytest.importorskip("rclpy", reason="needs the built workspace: source env.sh")
from rclpy.serialization import serialize_message  # noqa: E402
from std_msgs.msg import UInt64  # noqa: E402

from era_sim.rosutil import handle_calls  # noqa: E402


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

    from rclpy.node import Node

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
