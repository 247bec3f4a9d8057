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
