"""era_msgs: every message and the service round-trip through a real rclpy graph."""

from __future__ import annotations

import os

import pytest

rclpy = pytest.importorskip("rclpy", reason="needs the built workspace: source env.sh")
from era_msgs.msg import ActuatorState, ClutchCommand, EpisodeSummary, Transition  # noqa: E402
from era_msgs.srv import ResetEpisode  # noqa: E402
from era_sim.layout import bit_list  # noqa: E402


def _clutch_command():
    m = ClutchCommand()
    m.episode = 2**40 + 3
    m.step = 17
    m.action = 0b10110
    m.clutches = bit_list(0b10110, 5)
    m.policy = "greedy"
    return m


def _actuator_state():
    m = ActuatorState()
    m.episode = 7
    m.step = 99
    m.angle, m.velocity, m.goal, m.torque = -0.25, 0.125, 0.5, -3.75
    m.spring_displacement = [0.01, -0.02, 0.03]
    m.spring_force = [100.5, 0.0, 301.25]
    m.clutches = [True, False, True]
    m.reward = -0.0625
    m.outcome = ActuatorState.SPRING_OUT_OF_RANGE
    return m


def _transition():
    m = Transition()
    m.episode, m.step = 1, 5
    m.observation = [1.0, 0.0, 0.01, 0.02, 0.1, 0.2, 0.3]
    m.action = 1
    m.reward = 100.0
    m.next_observation = [1.0, 0.0, 0.011, 0.021, 0.11, 0.0, 0.3]
    m.terminated, m.truncated = True, False
    return m


def _episode_summary():
    m = EpisodeSummary()
    m.episode, m.steps = 12, 43
    m.episode_return = 97.5
    m.outcome = ActuatorState.GOAL_REACHED
    m.policy = "wolpertinger:n5"
    m.goal, m.start_angle, m.start_velocity = 0.4, -0.3, 0.05
    return m


FIELDS = {
    ClutchCommand: ["episode", "step", "action", "clutches", "policy"],
    ActuatorState: ["episode", "step", "angle", "velocity", "goal", "torque",
                    "spring_displacement", "spring_force", "clutches", "reward", "outcome"],
    Transition: ["episode", "step", "observation", "action", "reward", "next_observation",
                 "terminated", "truncated"],
    EpisodeSummary: ["episode", "steps", "episode_return", "outcome", "policy", "goal",
                     "start_angle", "start_velocity"],
}


def _as_plain(value):
    return list(value) if hasattr(value, "__len__") and not isinstance(value, str) else value


def test_discovery_stays_on_loopback_with_a_private_domain():
    from era_sim.dds import in_loopback_setup

    assert in_loopback_setup()
    assert 0 <= int(os.environ["ROS_DOMAIN_ID"]) <= 101


def test_outcome_constants_are_distinct_and_ordered():
    names = ["RUNNING", "GOAL_REACHED", "ANGLE_OUT_OF_RANGE", "SPRING_OUT_OF_RANGE", "TIMEOUT", "ABORTED"]
    assert [getattr(ActuatorState, n) for n in names] == list(range(6))


@pytest.mark.parametrize("factory", [_clutch_command, _actuator_state, _transition, _episode_summary],
                         ids=lambda f: f.__name__.strip("_"))
def test_message_round_trip(ros, factory):
    sent = factory()
    msg_type = type(sent)
    node = ros.node("roundtrip_" + msg_type.__name__.lower())
    received = []
    node.create_subscription(msg_type, "roundtrip", received.append, 10)
    pub = node.create_publisher(msg_type, "roundtrip", 10)
    sent.header.stamp = node.get_clock().now().to_msg()
    sent.header.frame_id = "era"

    def publish_until_received():
        if not received:
            pub.publish(sent)
        return bool(received)

    ros.spin_until(publish_until_received, what=f"{msg_type.__name__} round trip")
    got = received[0]
    assert got.header.frame_id == "era"
    assert got.header.stamp == sent.header.stamp
    for field in FIELDS[msg_type]:
        assert _as_plain(getattr(got, field)) == pytest.approx(_as_plain(getattr(sent, field))), field


def test_reset_episode_service_round_trip(ros):
    server_node = ros.node("reset_server")
    seen = []

    def handle(request, response):
        seen.append(request)
        response.success = True
        response.message = f"started at {request.angle}"
        response.state = _actuator_state()
        response.state.angle = request.angle
        return response

    server_node.create_service(ResetEpisode, "reset_episode", handle)
    client = ros.node("reset_client").create_client(ResetEpisode, "reset_episode")
    request = ResetEpisode.Request(randomize=False, goal=0.5, angle=-0.2, velocity=0.01,
                                   clutches=0b101, seed=42)
    response = ros.call(client, request)
    assert response.success and response.message == "started at -0.2"
    assert response.state.angle == -0.2
    assert list(response.state.spring_force) == [100.5, 0.0, 301.25]
    assert (seen[0].goal, seen[0].clutches, seen[0].seed) == (0.5, 0b101, 42)


def test_reset_episode_seed_defaults_to_none():
    assert ResetEpisode.Request().seed == -1
