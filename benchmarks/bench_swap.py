"""A policy swap that loads a real checkpoint, against the loop that runs meanwhile.

    source env.sh && python benchmarks/bench_swap.py [--n 12] [--repeats 5] [--load-wait S]

sim_node and policy_node (greedy) run lockstep in this process, with the
parameter client in a second process (as ``ros2 param set`` would be). Each
repeat sets ``policy`` to ``pretrained`` (the shipped network for n, read from
disk and built) and back to ``greedy``, and asks GetParameters every 20 ms
until ``policy`` reads the new value (a load longer than policy_node's
``load_wait`` is answered "loading in the background" and the node sets the
parameter itself once loaded). Prints, for the loads: how long the set took
to be answered and until the parameter read the new policy, the GetParameters
answer times meanwhile (p50, max), and the loop's steps/s during the loads
against its same-run rate with no load (the ratio is the figure: 1.0 means the
load cost the loop nothing).
Figures, not assertions: the machine is shared and noisy.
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

CLIENT = r"""
import json, sys, time, rclpy
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
repeats = int(sys.argv[1])
rclpy.init()
node = rclpy.create_node("bench_swap_client")
client = AsyncParameterClient(node, "/policy_node")
client.wait_for_services(timeout_sec=20.0)
def wait(f, dt=0.02):
    while not f.done():
        rclpy.spin_once(node, timeout_sec=dt)
    return f.result()
answers, running, gets = [], [], []
for _ in range(repeats):
    for spec in ("pretrained", "greedy"):
        print(json.dumps({"mark": "start", "spec": spec}), flush=True)
        t0 = time.perf_counter()
        answer = wait(client.set_parameters([Parameter("policy", value=spec)]), 0.001).results[0]
        t_answer = time.perf_counter() - t0
        while True:
            g0 = time.perf_counter()
            value = wait(client.get_parameters(["policy"]), 0.001).values[0].string_value
            gets.append(time.perf_counter() - g0)
            if value == spec or time.perf_counter() - t0 > 60:
                break
            rclpy.spin_once(node, timeout_sec=0.02)
        if spec == "pretrained":
            answers.append(t_answer)
            running.append(time.perf_counter() - t0)
        print(json.dumps({"mark": "end", "spec": spec, "ok": value == spec, "reason": answer.reason}), flush=True)
        time.sleep(0.3)
print(json.dumps({"answers": answers, "running": running, "gets": gets}), flush=True)
"""


def main(argv=None) -> int:
    import json
    import threading

    import numpy as np
    import rclpy
    from rclpy.parameter import Parameter

    from era_controller.policy_node import PolicyNode
    from era_sim.rosutil import close_node, make_executor
    from era_sim.sim_node import SimNode

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=12)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--load-wait", type=float, default=None, help="policy_node's load_wait (default: its own)")
    a = ap.parse_args(argv)
    rclpy.init()
    executor = make_executor()
    pol = PolicyNode(parameter_overrides=[Parameter("n", value=a.n)] + (
        [] if a.load_wait is None else [Parameter("load_wait", value=a.load_wait)]))
    sim = SimNode(parameter_overrides=[Parameter("n", value=a.n), Parameter("episodes", value=0),
                                       Parameter("seed", value=0), Parameter("starts", value="train")])
    pol_load_wait = pol.get_parameter("load_wait").value
    for node in (pol, sim):
        executor.add_node(node)
    windows = []  # (is_loading, seconds, steps)
    marks = []
    proc = subprocess.Popen([sys.executable, "-c", CLIENT, str(a.repeats)], stdout=subprocess.PIPE, text=True)

    def read():
        for line in proc.stdout:
            marks.append((time.perf_counter(), json.loads(line)))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        last_t, last_steps, seen = time.perf_counter(), sim.counters["steps"], 0
        loading = False
        while proc.poll() is None or seen < len(marks):
            executor.spin_once(timeout_sec=0.01)
            while seen < len(marks):
                _, m = marks[seen]
                seen += 1
                now, steps = time.perf_counter(), sim.counters["steps"]
                windows.append((loading, now - last_t, steps - last_steps))
                last_t, last_steps = now, steps
                loading = m.get("mark") == "start" and m.get("spec") == "pretrained"
        result = next(m for _, m in marks if "answers" in m)
    finally:
        proc.wait(timeout=30)
        close_node(executor, pol, sim)
        rclpy.shutdown()
    busy = [w for w in windows if w[0]]
    idle = [w for w in windows[1:] if not w[0]]
    rate_busy = sum(s for _, _, s in busy) / max(1e-9, sum(t for _, t, _ in busy))
    rate_idle = sum(s for _, _, s in idle) / max(1e-9, sum(t for _, t, _ in idle))
    answers, running = np.array(result["answers"]) * 1e3, np.array(result["running"]) * 1e3
    gets = np.array(result["gets"]) * 1e3
    print(f"load_wait {pol_load_wait:g} s")
    print(f"n={a.n}: {len(answers)} loads of the shipped network: the set answered after p50 "
          f"{np.median(answers):.0f} ms (max {answers.max():.0f}), the parameter read it after p50 "
          f"{np.median(running):.0f} ms (max {running.max():.0f})")
    print(f"  GetParameters meanwhile: {len(gets)} answers, p50 {np.median(gets):.1f} ms, max {gets.max():.1f} ms")
    print(f"  loop during the loads {rate_busy:.0f} steps/s, between them {rate_idle:.0f} steps/s: "
          f"ratio {rate_busy / max(rate_idle, 1e-9):.2f}")
    what = f"n = {a.n}, {len(answers)} loads of the shipped network (load_wait {pol_load_wait:g} s)"
    record("loop_during_loads", f"lockstep loop while policy_node swaps in the shipped n = {a.n} network",
           rate_busy, "steps/s", baseline=rate_idle, baseline_what="the loop between the loads",
           ratio=rate_busy / max(rate_idle, 1e-9), ratio_what="of the loop's rate between the loads", readme=True)
    for key, label, ms in (("set_answered", "the set answered", answers), ("param_reads", "the parameter read "
                           "the new policy", running), ("get_parameters", "GetParameters answered meanwhile", gets)):
        record(f"{key}_p50", f"{what}: {label}, p50; no same-run baseline", np.median(ms), "ms")
        record(f"{key}_max", f"{what}: {label}, max; no same-run baseline", ms.max(), "ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
