"""Cost of the two per-step messages: rclpy's typed path against era_sim.cdr.

    source env.sh && python benchmarks/bench_msgs.py [--n 5]

Microseconds to serialise and to deserialise one ``ActuatorState`` and one
``ClutchCommand`` (what a lockstep step moves) with
``rclpy.serialization`` and with the nodes' hand-packed bytes. Figures, not
assertions.
"""
from __future__ import annotations

import argparse
import sys
import timeit

from benchlib import record


def _us(fn, number=20000) -> float:
    return min(timeit.repeat(fn, number=number, repeat=3)) / number * 1e6


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=5)
    n = ap.parse_args().n
    from rclpy.serialization import deserialize_message, serialize_message

    from era_msgs.msg import ActuatorState, ClutchCommand
    from era_sim import cdr
    from era_sim.layout import action_of_bools

    xs, fs, cl = [0.01 * i for i in range(n)], [-1.5 * i for i in range(n)], [bool(i % 2) for i in range(n)]
    state = dict(sec=1, nanosec=2, frame_id="era_joint", episode=3, step=4, angle=0.1, velocity=0.2, goal=0.3,
                 torque=0.4, spring_displacement=xs, spring_force=fs, clutches=cl, reward=-0.5, outcome=0)
    typed = ActuatorState()
    typed.header.frame_id = "era_joint"
    typed.spring_displacement, typed.spring_force, typed.clutches = xs, fs, cl
    cmd = ClutchCommand(action=action_of_bools(cl), clutches=cl, policy="greedy")
    cmd.header.frame_id = "era_joint"
    raw_s, raw_c = serialize_message(typed), serialize_message(cmd)
    rows = [
        ("ActuatorState", "serialise", lambda: serialize_message(typed), lambda: cdr.encode_state(**state)),
        ("ActuatorState", "deserialise", lambda: deserialize_message(raw_s, ActuatorState),
         lambda: cdr.decode_state(raw_s, n)),
        ("ClutchCommand", "serialise", lambda: serialize_message(cmd),
         lambda: cdr.encode_command(1, 2, "era_joint", 3, 4, cmd.action, cl, "greedy")),
        ("ClutchCommand", "deserialise", lambda: deserialize_message(raw_c, ClutchCommand),
         lambda: cdr.decode_command(raw_c)),
    ]
    print(f"n={n}: microseconds per message, rclpy typed vs era_sim.cdr")
    for typ, what, slow, fast in rows:
        a, b = _us(slow), _us(fast)
        print(f"  {typ:14s} {what:12s} {a:6.1f} us  {b:6.1f} us  (x{a / b:.1f})")
        record(f"{typ}_{what}_n{n}", f"{typ} {what}, era_sim.cdr, n = {n}", b, "us", baseline=a,
               baseline_what="rclpy's typed path", ratio=a / b, ratio_what="the speed of rclpy's typed path")
    return 0


if __name__ == "__main__":
    sys.exit(main())
