"""Send a trajectory to sim_node's ``follow_trajectory`` action, as
``ros2 action send_goal`` does.

    era follow 0:0.0 2:0.4 4:0.0               # (seconds:radians) points, from now
    era follow 0:0 1:20 2:0 --degrees --feedback
    era follow 0:0 3:0.3 --action /arm0/follow_trajectory --json

For machines without ros2cli; in a full ROS 2 install the same goal is
``ros2 action send_goal /follow_trajectory era_msgs/action/FollowTrajectory
"{trajectory: {joint_names: [era_joint], points: [...]}}" --feedback``.
Prints the result (RMS error, energy, steps, why it ended); exit status 0
when the goal succeeded, 1 when it did not (aborted, canceled, timed out),
2 for bad arguments. Ctrl-C cancels the goal and prints what it got.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from typing import Callable, Optional, Sequence, Tuple

from era_sim.follow import MAX_TRAJECTORY_S as MAX_SECONDS

#: header stamps are int32 seconds
MAX_STAMP = 2.0**31 - 1.0


def parse_point(text: str, degrees: bool = False) -> Tuple[float, float]:
    """``"T:Q"`` (seconds from the start, angle) as floats; ValueError otherwise."""
    parts = text.split(":")
    if len(parts) != 2:
        raise ValueError(f"point {text!r}: expected SECONDS:ANGLE, e.g. 1.5:0.3")
    try:
        t, q = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f"point {text!r}: SECONDS and ANGLE must be numbers") from None
    if not (math.isfinite(t) and math.isfinite(q)) or not 0 <= t <= MAX_SECONDS:
        raise ValueError(f"point {text!r}: needs a time within [0, {MAX_SECONDS:g}] s and a finite angle")
    return t, math.radians(q) if degrees else q


def trajectory_msg(points: Sequence[Tuple[float, float]], stamp: float = 0.0,
                   joints: Optional[Sequence[str]] = None):
    """A ``trajectory_msgs/JointTrajectory`` of ``(seconds, rad)`` points,
    stamped ``stamp`` seconds (0: start now); ``joints`` default: sim_node's
    one joint (with more, every joint gets the same position)."""
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from era_sim.sim_node import JOINT_NAME

    msg = JointTrajectory()
    msg.joint_names = list(joints) if joints is not None else [JOINT_NAME]
    msg.header.stamp.sec = int(stamp)
    msg.header.stamp.nanosec = int(round((stamp - int(stamp)) * 1e9))
    for t, q in points:
        pt = JointTrajectoryPoint()
        pt.positions = [float(q)] * len(msg.joint_names)
        sec = int(t)
        pt.time_from_start = Duration(sec=sec, nanosec=min(999_999_999, int(round((t - sec) * 1e9))))
        msg.points.append(pt)
    return msg


def follow(node, executor, trajectory, action: str = "/follow_trajectory", timeout: float = 60.0,
           on_feedback: Optional[Callable] = None):
    """Send ``trajectory`` as a FollowTrajectory goal through ``node`` (spun by
    ``executor``); return ``(status name, result)``. TimeoutError if the
    server or the result does not come within ``timeout`` s (the goal is
    canceled first); KeyboardInterrupt cancels it and returns what it got."""
    from action_msgs.msg import GoalStatus
    from rclpy.action import ActionClient

    from era_msgs.action import FollowTrajectory

    names = {getattr(GoalStatus, k): k[len("STATUS_"):].lower() for k in dir(GoalStatus) if k.startswith("STATUS_")}
    client = ActionClient(node, FollowTrajectory, action)
    try:
        deadline = time.monotonic() + timeout
        while not client.server_is_ready():
            if time.monotonic() > deadline:
                raise TimeoutError(f"no {action} action server after {timeout:.1f} s (sim_node task:=track?)")
            executor.spin_once(timeout_sec=0.05)
        sent = client.send_goal_async(FollowTrajectory.Goal(trajectory=trajectory),
                                      feedback_callback=(lambda m: on_feedback(m.feedback)) if on_feedback else None)
        try:
            _wait(executor, sent, deadline, "the goal's acceptance")
        except (KeyboardInterrupt, TimeoutError):
            # an answer on its way still gets its goal canceled, not left running
            _wait_quietly(executor, sent, 2.0)
            if sent.done() and sent.result().accepted:
                cancel = sent.result().cancel_goal_async()
                _wait_quietly(executor, cancel, 2.0)
            raise
        handle = sent.result()
        if not handle.accepted:
            return "rejected", FollowTrajectory.Result(message="rejected by the server")
        result = handle.get_result_async()
        try:
            _wait(executor, result, deadline, "the result")
        except (KeyboardInterrupt, TimeoutError) as exc:
            handle.cancel_goal_async()
            _wait_quietly(executor, result, 5.0)
            if isinstance(exc, TimeoutError) or not result.done():
                raise
        res = result.result()
        return names.get(res.status, str(res.status)), res.result
    finally:
        client.destroy()


def _wait_quietly(executor, future, seconds: float) -> None:
    try:
        _wait(executor, future, time.monotonic() + seconds, "")
    except (KeyboardInterrupt, TimeoutError):
        pass


def _wait(executor, future, deadline: float, what: str) -> None:
    while not future.done():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out waiting for {what}")
        executor.spin_once(timeout_sec=0.02)


def result_dict(status: str, result) -> dict:
    return {"status": status, "rms_error_rad": result.rms_error, "rms_error_deg": math.degrees(result.rms_error),
            "electrical_energy_j": result.electrical_energy, "dissipated_energy_j": result.dissipated_energy,
            "steps": result.steps, "outcome": result.outcome, "message": result.message}


def add_parser(subparsers) -> None:
    from .argtypes import checked_float
    p = subparsers.add_parser("follow", help="send a trajectory to sim_node's follow_trajectory action "
                                             "(like ros2 action send_goal)")
    p.add_argument("points", nargs="+", metavar="SECONDS:ANGLE",
                   help="trajectory points, time from the start (s) and angle (rad, or degrees with --degrees)")
    p.add_argument("--degrees", action="store_true", help="angles in degrees")
    p.add_argument("--at", type=checked_float(0.0, MAX_STAMP), default=0.0, metavar="SECONDS",
                   help="start at this sim time (the header stamp); 0: now")
    p.add_argument("--action", default="/follow_trajectory", help="the action's name (a namespaced arm's)")
    p.add_argument("--timeout", type=checked_float(0.01, 86_400.0), default=60.0,
                   help="give up (and cancel) after this long (s)")
    p.add_argument("--feedback", action="store_true", help="print every step's feedback")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run_follow)


def summary_line(status: str, d: dict, message: str) -> str:
    """``era follow``'s closing line for a :func:`result_dict` ``d``; a goal
    that ended before any step (refused, aborted at once) gives its reason
    alone, not a row of zeros before it."""
    if d["steps"] == 0 and status != "succeeded":
        return f"{status}: {message}"
    return (f"{status}: rms error {d['rms_error_deg']:.3f} deg over {d['steps']} steps, electrical "
            f"{d['electrical_energy_j']:.4f} J, dissipated {d['dissipated_energy_j']:.4f} J ({message})")


def run_follow(args) -> int:
    try:
        points = [parse_point(text, args.degrees) for text in args.points]
    except ValueError as exc:
        print(f"era follow: {exc}", file=sys.stderr)
        return 2
    from era_sim.dds import prepare_process

    prepare_process()  # DDS on loopback, before our participant exists
    import rclpy
    from rclpy.node import Node

    from era_sim.rosutil import close_node, make_executor

    rclpy.init()
    node = Node(f"era_follow_{os.getpid()}")
    executor = make_executor()
    executor.add_node(node)

    def show(fb) -> None:
        print(f"step {fb.step}: error {math.degrees(fb.tracking_error):+.3f} deg, rms {math.degrees(fb.rms_error):.3f}"
              f" deg, electrical {fb.electrical_energy:.4f} J", flush=True)
    try:
        status, result = follow(node, executor, trajectory_msg(points, args.at), args.action, args.timeout,
                                show if args.feedback else None)
    except TimeoutError as exc:
        print(f"era follow: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("era follow: interrupted (the goal, if accepted, was canceled)", file=sys.stderr)
        return 1
    finally:
        close_node(executor, node)
        rclpy.shutdown()
    d = result_dict(status, result)
    if args.json:
        print(json.dumps(d))
    else:
        print(summary_line(status, d, result.message))
    return 0 if status == "succeeded" else 1
