"""ROS 2 smoke check: publish and receive each era_msgs type, call the service.

    python -m era_controller.smoke

Starts one node in this process, sends one message of every era_msgs type to
itself over DDS (loopback only) and one ResetEpisode request to itself, prints
what it received, and exits non-zero if anything did not arrive in time.
"""

from __future__ import annotations

import sys
import time


def main(argv=None) -> int:
    from era_sim.dds import prepare_process

    prepare_process()  # DDS on loopback, before our participant exists
    import rclpy
    from rclpy.node import Node

    from era_msgs.msg import ActuatorState, ClutchCommand, EpisodeSummary, Transition
    from era_msgs.srv import ResetEpisode

    rclpy.init(args=argv)
    node = Node("era_smoke")
    samples = {
        "clutch_command": ClutchCommand(episode=1, step=0, action=5, clutches=[True, False, True],
                                        policy="smoke"),
        "actuator_state": ActuatorState(episode=1, step=0, angle=0.1, velocity=0.0, goal=0.5,
                                        spring_displacement=[-0.005] * 3, clutches=[False] * 3),
        "transitions": Transition(episode=1, step=0, observation=[0.0] * 9, action=5,
                                  next_observation=[0.0] * 9),
        "episodes": EpisodeSummary(episode=1, steps=1, outcome=ActuatorState.TIMEOUT, policy="smoke"),
    }
    received: dict[str, object] = {}
    publishers = {}
    for topic, msg in samples.items():
        node.create_subscription(type(msg), "smoke/" + topic,
                                 lambda m, t=topic: received.setdefault(t, m), 10)
        publishers[topic] = node.create_publisher(type(msg), "smoke/" + topic, 10)

    def reset(request, response):
        response.success = True
        response.message = f"would start at angle={request.angle}, goal={request.goal}"
        return response

    node.create_service(ResetEpisode, "smoke/reset_episode", reset)
    client = node.create_client(ResetEpisode, "smoke/reset_episode")
    future = None
    deadline = time.monotonic() + 10.0
    try:
        while time.monotonic() < deadline:
            for topic, msg in samples.items():
                if topic not in received:
                    publishers[topic].publish(msg)
            if future is None and client.service_is_ready():
                future = client.call_async(ResetEpisode.Request(angle=0.1, goal=0.5))
            rclpy.spin_once(node, timeout_sec=0.05)
            if len(received) == len(samples) and future is not None and future.done():
                break
        for topic in samples:
            got = received.get(topic)
            print(f"{topic:16s} {'received' if got else 'MISSING '} {got!r}"[:200])
        ok = len(received) == len(samples) and future is not None and future.done()
        print(f"reset_episode    {'answered' if ok else 'MISSING '} "
              f"{future.result().message if future is not None and future.done() else ''}")
        print("smoke: ok" if ok else "smoke: FAILED")
        return 0 if ok else 1
    finally:
        node.destroy_node()
        rclpy.shutdown()


if __name__ == "__main__":
    sys.exit(main())
