"""sim_node's follow_trajectory action (task:=track): a trajectory sent the
usual ROS way, with feedback and a result, and every way a goal ends."""

from __future__ import annotations

import math

import pytest

from era_sim.follow import ENDINGS, FollowProgress
from era_sim.session import ArmSession

rclpy = pytest.importorskip("rclpy", reason="needs the built workspace: source env.sh")
from rclpy.action import ActionClient  # noqa: E402
from action_msgs.msg import GoalStatus  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402
from era_msgs.action import FollowTrajectory  # noqa: E402
from era_controller.follow_client import trajectory_msg  # noqa: E402

from test_nodes import Recorder, make_policy, make_sim  # noqa: E402


def test_progress_counts_only_the_trajectory_steps_of_its_episode_and_energy_from_its_first():
    s = ArmSession(n=3, seed=4, task="track", max_episode_steps=30)
    st = s.start()
    prog = FollowProgress(episode=st.episode, first_step=3, last_step=6)
    from era_controller.tracking import load_tracking_controller
    ctl, limit = load_tracking_controller("greedy", n=3), s.params.plant.motor.torque_limit
    states = [st]
    for _ in range(10):
        a, m = ctl.act(states[-1].observation)
        states.append(s.apply(a, "greedy", m * limit).state)
    counted = [prog.count(x) for x in states]
    assert counted == [False] * 3 + [True] * 4 + [False] * 4 and prog.complete
    errs = [x.reference - x.angle for x in states[3:7]]
    assert prog.rms_error == pytest.approx(math.sqrt(sum(e * e for e in errs) / 4), rel=1e-12)
    assert prog.electrical == pytest.approx(states[6].electrical_energy - states[3].electrical_energy, rel=1e-12)
    assert prog.electrical > 0 and prog.last_error == errs[-1]
    other = FollowProgress(episode=st.episode + 1, first_step=0, last_step=20)
    assert not any(other.count(x) for x in states) and other.rms_error == 0.0 and not other.complete
    with pytest.raises(ValueError):
        FollowProgress(episode=0, first_step=5, last_step=4)


def trajectory(points, names=None, stamp=0.0):
    return trajectory_msg(points, stamp, names)


class Follower:
    """An ActionClient on the recorder's node, with the feedback it got."""

    def __init__(self, ros, rec):
        self.ros = ros
        self.client = ActionClient(rec.node, FollowTrajectory, "/follow_trajectory")
        ros.spin_until(self.client.server_is_ready, what="the follow_trajectory server")

    def send(self, traj):
        feedback = []
        fut = self.client.send_goal_async(FollowTrajectory.Goal(trajectory=traj),
                                          feedback_callback=lambda m: feedback.append(m.feedback))
        self.ros.spin_until(fut.done, what="the goal answered")
        handle = fut.result()
        assert handle.accepted
        return handle, handle.get_result_async(), feedback

    def wait(self, result_future, timeout=60.0):
        self.ros.spin_until(result_future.done, timeout=timeout, what="the goal's result")
        res = result_future.result()
        assert res.result.message.split(":")[0] in ENDINGS, res.result.message
        return res


def _tracking(ros, seed):
    """greedy tracking n = 3 under way: (recorder, sim_node, follower, the arm's angle rounded)."""
    rec = Recorder(ros)
    make_policy(ros, n=3, policy="greedy", task="track")
    sim = make_sim(ros, n=3, episodes=0, seed=seed, task="track", max_episode_steps=200)
    f = Follower(ros, rec)
    ros.spin_until(lambda: sim.session.step_index > 2, what="tracking")
    return rec, sim, f, round(sim.session.state.angle, 3)


def test_a_goal_is_followed_with_feedback_each_step_and_a_result_that_matches_the_states(ros):
    rec, sim, f, q0 = _tracking(ros, seed=3)
    # a 2 s ramp from where the arm is: 41 samples at 20 Hz, the last held
    handle, result_future, feedback = f.send(trajectory([(0.0, q0), (2.0, q0 + 0.4)]))
    res = f.wait(result_future)
    assert res.status == GoalStatus.STATUS_SUCCEEDED, res.result.message
    r = res.result
    assert r.message.startswith("succeeded") and r.steps == 41 and r.outcome == 0
    assert [fb.step for fb in feedback] == list(range(feedback[0].step, feedback[0].step + 41))
    first, last = feedback[0].step, feedback[-1].step
    episode = sim.session.episode
    ros.spin_until(lambda: any(x.step == last and x.episode == episode for x in rec.states), what="the states")
    by_step = {x.step: x for x in rec.states if x.episode == episode}
    states = [by_step[k] for k in range(first, last + 1)]
    assert [s.reference for s in states] == pytest.approx([q0 + 0.4 * i / 40 for i in range(41)], abs=1e-12)
    errs = [s.reference - s.angle for s in states]
    assert r.rms_error == pytest.approx(math.sqrt(sum(e * e for e in errs) / 41), rel=1e-9)
    assert r.electrical_energy == pytest.approx(states[-1].electrical_energy - states[0].electrical_energy,
                                                rel=1e-9, abs=1e-12)
    assert r.dissipated_energy > 0 and r.rms_error < math.radians(5)
    assert feedback[-1].rms_error == pytest.approx(r.rms_error) and feedback[-1].tracking_error == errs[-1]
    assert sim.counters["goals_succeeded"] == 1


def test_bad_goals_are_aborted_at_once_with_the_reason_and_the_episode_goes_on(ros):
    n = 3
    rec = Recorder(ros)
    # no controller yet: in lockstep the episode stands still, so "untouched" is exact
    sim = make_sim(ros, n=n, episodes=0, seed=1, task="track", max_episode_steps=200)
    f = Follower(ros, rec)
    bad = {
        "out of range": trajectory([(0.0, 5.0)]),
        "backwards": trajectory([(1.0, 0.0), (0.5, 0.0)]),
        "NaN": trajectory([(0.0, math.nan)]),
        "1e308": trajectory([(0.0, 1e308)]),
        "empty": trajectory([]),
        "two other joints": trajectory([(0.0, 0.0)], names=("a", "b")),
        "past the episode": trajectory([(0.0, 0.0), (60.0, 0.0)]),
        "past an hour": trajectory([(0.0, 0.0), (4000.0, 0.0)]),
    }
    before = sim.session.state
    for what, traj in bad.items():
        _, result_future, feedback = f.send(traj)
        res = f.wait(result_future)
        assert res.status == GoalStatus.STATUS_ABORTED, what
        assert res.result.message.startswith("refused: ") and len(res.result.message) > 12, what
        assert res.result.steps == 0 and not feedback, what
        now = sim.session.state
        assert (now.episode, now.step, now.reference, now.reference_ahead) == (
            before.episode, before.step, before.reference, before.reference_ahead), what
    assert "past the episode's last step" in res.result.message or "at most" in res.result.message
    assert sim.counters["goals_refused"] == len(bad) and sim.counters["goals_succeeded"] == 0
    # era follow's line for it: the reason alone (a new user read zeros first, the reason last)
    from era_controller.follow_client import result_dict, summary_line
    assert summary_line("aborted", result_dict("aborted", res.result), res.result.message) == \
        f"aborted: {res.result.message}"
    make_policy(ros, n=n, policy="greedy", task="track")
    ros.spin_until(lambda: sim.session.step_index > before.step + 3, what="the episode going on")


def test_a_goal_ends_with_its_episode_and_none_is_taken_once_every_episode_has_run(ros):
    from era_sim.model import Outcome

    n = 3
    rec = Recorder(ros)
    sim = make_sim(ros, n=n, episodes=2, seed=4, task="track", max_episode_steps=400)
    f = Follower(ros, rec)
    _, result_future, feedback = f.send(trajectory([(0.0, 0.0), (5.0, 0.0)]))
    ros.spin_until(lambda: sim._goal is not None, what="the goal running")
    make_policy(ros, n=n, policy="hold", task="track")      # now the arm, untended, leaves the range
    res = f.wait(result_future)
    assert res.status == GoalStatus.STATUS_ABORTED and res.result.message.startswith("episode_ended"), \
        res.result.message
    assert res.result.outcome in (Outcome.ANGLE_OUT_OF_RANGE, Outcome.SPRING_OUT_OF_RANGE)
    assert res.result.steps == len(feedback) > 0
    ros.spin_until(lambda: sim.done, what="both episodes")
    _, result_future, _ = f.send(trajectory([(0.0, 0.0)]))
    res = f.wait(result_future)
    assert res.status == GoalStatus.STATUS_ABORTED and "no episode is running" in res.result.message


def test_a_goal_running_when_sim_node_closes_gets_its_answer(ros):
    """spin_node_main winds the node down before closing it (rosutil.wind_down,
    called here as it would): a running goal is answered (episode_ended), not
    left to the client's timeout."""
    from era_sim.rosutil import wind_down

    rec = Recorder(ros)
    sim = make_sim(ros, n=3, episodes=0, seed=2, task="track", max_episode_steps=200)
    f = Follower(ros, rec)
    _, result_future, _ = f.send(trajectory([(0.0, 0.0), (3.0, 0.0)]))   # no controller: it never ends
    ros.spin_for(0.2)
    assert not result_future.done() and not sim.done
    wind_down(sim, ros.executor)
    res = f.wait(result_future, timeout=5.0)
    assert res.status == GoalStatus.STATUS_ABORTED and "shutting down" in res.result.message
    assert not sim.wind_down()                   # nothing owed any more


def test_the_action_definition_lists_the_endings_the_node_uses():
    import os

    from ament_index_python.packages import get_package_share_directory
    text = open(os.path.join(get_package_share_directory("era_msgs"), "action", "FollowTrajectory.action")).read()
    line = next(ln for ln in text.splitlines() if ln.startswith("string message"))
    assert [w.strip() for w in line.split(":", 1)[1].split(",")[0].split("|")] == list(ENDINGS)


def test_a_goal_ends_when_canceled_replaced_by_a_newer_goal_or_the_topic_or_reset(ros):
    from era_msgs.srv import ResetEpisode

    rec, sim, f, q0 = _tracking(ros, seed=2)
    long = trajectory([(0.0, q0), (6.0, q0 + 0.3)])         # a ramp: a held reference is visible

    # canceled: the reference holds where it stood
    handle, result_future, feedback = f.send(long)
    ros.spin_until(lambda: len(feedback) >= 3, what="feedback")
    cancel = handle.cancel_goal_async()
    ros.spin_until(cancel.done, what="the cancel answered")
    res = f.wait(result_future)
    assert res.status == GoalStatus.STATUS_CANCELED and res.result.message.startswith("canceled")
    assert res.result.steps >= 3
    held = sim.session.state.reference
    assert all(v == held for v in sim.session.state.reference_ahead)
    assert q0 < held < q0 + 0.3                             # where the ramp stood, not its end

    # replaced by a newer goal, then by the reference topic
    handle, first_future, feedback = f.send(long)
    ros.spin_until(lambda: len(feedback) >= 2, what="feedback")
    _, second_future, feedback2 = f.send(long)
    res = f.wait(first_future)
    assert res.status == GoalStatus.STATUS_ABORTED and res.result.message.startswith("replaced")
    ros.spin_until(lambda: len(feedback2) >= 2, what="the newer goal's feedback")
    pub = rec.node.create_publisher(JointTrajectory, "/reference", 10)
    ros.spin_until(lambda: pub.get_subscription_count() > 0, what="the topic")
    pub.publish(trajectory([(0.0, 0.0)]))
    res = f.wait(second_future)
    assert res.status == GoalStatus.STATUS_ABORTED and "reference topic" in res.result.message

    # a reset ends the episode, and the goal with it
    _, result_future, feedback = f.send(long)
    ros.spin_until(lambda: len(feedback) >= 2, what="feedback")
    cli = rec.node.create_client(ResetEpisode, "/reset_episode")
    ros.spin_until(cli.service_is_ready, what="reset_episode")
    reset = cli.call_async(ResetEpisode.Request(randomize=True, seed=-1))
    ros.spin_until(reset.done, what="the reset")
    res = f.wait(result_future)
    assert res.status == GoalStatus.STATUS_ABORTED and res.result.message.startswith("episode_ended")
    assert sim.counters["goals_canceled"] == 1 and sim.counters["goals_aborted"] == 3


def test_era_follow_parses_points_and_refuses_bad_ones_with_status_2(capsys):
    from era_controller.cli import main
    from era_controller.follow_client import parse_point

    assert parse_point("1.5:0.3") == (1.5, 0.3)
    assert parse_point("2:90", degrees=True) == (2.0, pytest.approx(math.pi / 2))
    assert parse_point("0:1e-310") == (0.0, 1e-310)
    for bad in ("", "1", "1:2:3", "a:b", "nan:0", "0:inf", "-1:0", "1e999:0", "0:" + "9" * 400):
        with pytest.raises(ValueError, match="point"):
            parse_point(bad)
    def status(argv):
        try:
            return main(argv)
        except SystemExit as exc:          # argparse's own refusals (era_controller.argtypes)
            return exc.code
    for argv in (["follow", "0:x"], ["follow", "0:0", "--timeout", "0"], ["follow", "0:0", "--at", "nan"],
                 ["follow"], ["follow", "0:0", "--at", "1e308"]):
        assert status(argv) == 2, argv
        assert "era follow:" in capsys.readouterr().err


def test_the_follow_client_gets_the_result_and_times_out_cleanly_without_a_server(ros):
    from era_controller.follow_client import follow, result_dict, summary_line, trajectory_msg

    node = ros.node("follower")
    with pytest.raises(TimeoutError, match="no /nobody/follow_trajectory action server"):
        follow(node, ros.executor, trajectory_msg([(0.0, 0.0)]), "/nobody/follow_trajectory", timeout=0.3)
    make_policy(ros, n=3, policy="greedy", task="track")
    sim = make_sim(ros, n=3, episodes=0, seed=6, task="track", max_episode_steps=200)
    ros.spin_until(lambda: sim.session.step_index > 1, what="tracking")
    q0 = round(sim.session.state.angle, 3)
    seen = []
    status, result = follow(node, ros.executor, trajectory_msg([(0.0, q0), (1.0, q0 - 0.2)]), timeout=30,
                            on_feedback=seen.append)
    d = result_dict(status, result)
    assert status == "succeeded" and d["steps"] == 21 == len(seen), d
    assert summary_line(status, d, result.message).startswith("succeeded: rms error ")
    assert d["rms_error_deg"] == pytest.approx(math.degrees(d["rms_error_rad"])) and d["electrical_energy_j"] >= 0
