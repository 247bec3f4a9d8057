"""The lockstep loop under a flood of bad clutch commands, against itself without one.

    source env.sh && python benchmarks/bench_flood.py [--rate 10000] [--seconds 10] [--n 5]

sim_node and policy_node run in this process (lockstep, greedy); a second
process publishes out-of-range ClutchCommands (action 2^n, right length, as
raw CDR bytes) on ``clutch_command`` at ``--rate`` per second, or junk bytes
with ``--junk``. Prints the loop's steps/s without the flood and with it, in
the same run, their ratio (the target: at least 0.5 at 10,000 bad commands
a second), how many commands the flooder sent and sim_node refused, and
sim_node's resident memory before and after.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

from benchlib import record  # noqa: E402
from era_sim.dds import prepare_process  # noqa: E402

prepare_process()  # DDS on loopback, no shared memory (era_sim/dds.py)
os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))

FLOODER = r"""
import sys, time, rclpy
from rclpy.node import Node
from era_msgs.msg import ClutchCommand
from era_sim import cdr
from era_sim.rosutil import COMMAND_QOS
n, rate, seconds, junk = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3]), sys.argv[4] == "1"
rclpy.init()
node = Node("flooder")
pub = node.create_publisher(ClutchCommand, "clutch_command", COMMAND_QOS)
bad = b"\x00\x01\x00\x00" + b"\xff" * 60 if junk else cdr.encode_command(
    0, 0, "era_joint", 0, 0, 1 << n, [True] * n, "flooder")
deadline = time.monotonic() + 3.0
while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
    time.sleep(0.01)
print("ready", flush=True)
sent, t0 = 0, time.monotonic()
while time.monotonic() - t0 < seconds:
    due = int((time.monotonic() - t0) * rate)
    while sent < due:
        pub.publish(bad)
        sent += 1
    time.sleep(0.0005)
print("sent", sent, flush=True)
node.destroy_node()
rclpy.shutdown()
"""


def _rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def loop_rate(n: int, seconds: float, flood=None) -> dict:
    """Steps/s of the lockstep loop over ``seconds`` (one process), with an
    optional flooder process started once the loop runs."""
    import rclpy

    from era_controller.policy_node import PolicyNode
    from era_sim.rosutil import close_node, make_executor
    from era_sim.sim_node import SimNode

    rclpy.init()
    ex = make_executor()
    pol = PolicyNode(parameter_overrides=[rclpy.parameter.Parameter("n", value=n)])
    sim = SimNode(parameter_overrides=[rclpy.parameter.Parameter("n", value=n),
                                       rclpy.parameter.Parameter("seed", value=0)])
    ex.add_node(pol)
    ex.add_node(sim)
    proc = None
    try:
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:  # warm-up
            ex.spin_once(timeout_sec=0.01)
        if flood is not None:
            proc = subprocess.Popen([sys.executable, "-c", FLOODER, str(n), str(flood["rate"]),
                                     str(seconds + 2.0), "1" if flood["junk"] else "0"],
                                    stdout=subprocess.PIPE, text=True)
            assert proc.stdout.readline().strip() == "ready"
            t_end = time.monotonic() + 0.5
            while time.monotonic() < t_end:
                ex.spin_once(timeout_sec=0.01)
        rss0 = _rss_mb()
        s0, r0 = sim.counters["steps"], sim.counters["commands_rejected"] + sim.counters["commands_malformed"]
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            ex.spin_once(timeout_sec=0.01)
        wall = time.monotonic() - t0
        out = {"steps_per_s": (sim.counters["steps"] - s0) / wall, "rss_before_mb": rss0,
               "refused_per_s": (sim.counters["commands_rejected"] + sim.counters["commands_malformed"] - r0) / wall}
        if proc is not None:
            line = proc.stdout.readline().split()
            out["sent"] = int(line[1]) if len(line) == 2 else None
            proc.wait(timeout=30)
            t_end = time.monotonic() + 2.0   # drain, then the memory after the flood
            while time.monotonic() < t_end:
                ex.spin_once(timeout_sec=0.01)
        out["rss_after_mb"] = _rss_mb()
        out["refused_by_reason"] = dict(sim.rejects)
        return out
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
        close_node(ex, sim, pol)
        rclpy.shutdown()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=5)
    ap.add_argument("--rate", type=float, default=10000.0, help="bad commands per second")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--junk", action="store_true", help="junk bytes instead of out-of-range commands")
    a = ap.parse_args(argv)
    base = loop_rate(a.n, a.seconds)
    flood = loop_rate(a.n, a.seconds, {"rate": a.rate, "junk": a.junk})
    kind = "junk bytes" if a.junk else "out-of-range commands"
    print(f"lockstep loop, greedy, n={a.n}, one process, {a.seconds:.0f} s each:")
    print(f"  without a flood   {base['steps_per_s']:9.1f} steps/s")
    print(f"  under {a.rate:,.0f}/s {kind}: {flood['steps_per_s']:9.1f} steps/s  "
          f"(ratio {flood['steps_per_s'] / max(base['steps_per_s'], 1e-9):.2f}; target >= 0.50)")
    print(f"  flooder sent {flood.get('sent')}, sim_node refused {flood['refused_per_s']:,.0f}/s "
          f"({flood['refused_by_reason']})")
    print(f"  resident memory of this process: {flood['rss_before_mb']:.1f} MB before the flood, "
          f"{flood['rss_after_mb']:.1f} MB after it")
    ratio = flood["steps_per_s"] / max(base["steps_per_s"], 1e-9)
    record("loop_under_flood", f"lockstep loop under {a.rate:,.0f}/s {kind}, greedy, n = {a.n}, one process",
           flood["steps_per_s"], "steps/s", baseline=base["steps_per_s"], baseline_what="the loop without a flood",
           ratio=ratio, ratio_what="of the loop's rate without a flood", target="ratio >= 0.50", met=ratio >= 0.5)
    record("refused", f"bad commands sim_node refused under the flood (the flooder sent {flood.get('sent')}); "
           "no same-run baseline", flood["refused_per_s"], "commands/s")
    record("rss_after_flood", "resident memory of the loop's process after the flood", flood["rss_after_mb"], "MB",
           baseline=flood["rss_before_mb"], baseline_what="before the flood")
    return 0


if __name__ == "__main__":
    sys.exit(main())
