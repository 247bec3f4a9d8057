"""Soak: the lockstep loop across three processes with recording on.

    source env.sh && python benchmarks/soak.py                 # ~10 min, >= 100,000 steps
    python benchmarks/soak.py --seconds 60 --min-steps 0       # shorter

Starts ``policy_node`` (greedy), ``record_node`` and ``sim_node`` (lockstep,
training starts, runs until stopped) as separate processes talking over DDS
on loopback, samples every process's resident memory, then stops them in
order (sim, controller, recorder: SIGINT, so the bag is finished cleanly)
and checks the bag: every step the simulator took is a Transition in it,
with contiguous episode and step numbers. Prints its figures; exit status 1
if data was lost, numbering has a gap, or a node's memory grew by more than
``--max-growth`` (5%) after warm-up.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from era_sim.dds import prepare_process  # noqa: E402

prepare_process()  # DDS on loopback, no shared memory (era_sim/dds.py)
os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))


def rss_kib(pid: int) -> int:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


def _exe(name: str) -> str:
    path = shutil.which(name)
    if not path:
        raise SystemExit(f"soak: {name} not on PATH (source env.sh)")
    return path


def check_bag(bag: Path, n: int) -> dict:
    """Transitions in the bag: count, and whether episode/step numbers are contiguous."""
    from era_sim.bag import read_transitions

    t = read_transitions([bag], n=n)
    ep, st = t["episode"], t["step"]
    gaps = 0
    expected_ep, expected_step = int(ep[0]) if len(ep) else 0, 0
    for e, s in zip(ep.tolist(), st.tolist()):
        if e == expected_ep and s == expected_step:
            expected_step += 1
        elif e == expected_ep + 1 and s == 0:
            expected_ep, expected_step = e, 1
        else:
            gaps += 1
            expected_ep, expected_step = e, s + 1
    ended = t["terminated"] | t["truncated"]
    return {"transitions": int(len(ep)), "episodes": int(ended.sum()), "gaps": gaps,
            "first_episode": int(ep[0]) if len(ep) else -1}


def _steps_taken(work: Path):
    """The steps sim_node took, from its shutdown summary (None before it exited)."""
    for line in (work / "sim.log").read_text().splitlines():
        if "sim_node counters: steps=" in line:
            return int(line.split("steps=")[1].split(",")[0])
    return None


def _drain(bag: Path, n: int, taken, recorder, limit: float = 60.0):
    """Seconds until the recorder's bag (complete at every flush) holds every
    step the sim took, waited for at most ``limit``: on a busy machine the
    recorder can be more than a second behind the sim when the sim stops,
    and stopping it earlier would cut a tail it was still receiving."""
    t0 = time.monotonic()
    while taken is not None and recorder.poll() is None and time.monotonic() - t0 < limit:
        try:
            if check_bag(bag, n)["transitions"] >= taken:
                break
        except Exception:  # noqa: BLE001 - a bag between two flushes, or not written yet
            pass
        time.sleep(0.5)
    return time.monotonic() - t0


def soak(seconds: float = 600.0, min_steps: int = 100_000, n: int = 5, warmup: float = 60.0,
         sample_every: float = 2.0, workdir: str | None = None, quiet: bool = False) -> dict:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray

    work = Path(workdir or tempfile.mkdtemp(prefix="era-soak-"))
    bag = work / "soak_bag"
    logs = {name: open(work / f"{name}.log", "w") for name in ("policy", "record", "sim")}
    procs = {
        "policy": subprocess.Popen([_exe("policy_node"), "--ros-args", "-p", f"n:={n}"],
                                   stdout=logs["policy"], stderr=subprocess.STDOUT),
        "record": subprocess.Popen([_exe("record_node"), "--ros-args", "-p", f"output:={bag}"],
                                   stdout=logs["record"], stderr=subprocess.STDOUT),
    }
    time.sleep(2.0)  # controller and recorder up before the first state
    # the recorder was there first: the sim waits for it before its first state
    procs["sim"] = subprocess.Popen([_exe("sim_node"), "--ros-args", "-p", f"n:={n}", "-p", "seed:=0",
                                     "-p", "starts:=train", "-p", "episodes:=0", "-p", "wait_for_recorders:=1"],
                                    stdout=logs["sim"], stderr=subprocess.STDOUT)
    rclpy.init()
    node = rclpy.create_node("soak_watch")
    sim_steps = {"steps": 0}

    def on_diag(msg):
        for status in msg.status:
            if status.name.endswith("sim_node"):
                for kv in status.values:
                    if kv.key == "steps":
                        sim_steps["steps"] = int(kv.value)

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    samples = {name: [] for name in procs}
    t0 = time.monotonic()
    next_sample = t0
    try:
        while True:
            rclpy.spin_once(node, timeout_sec=0.2)
            now = time.monotonic()
            for name, proc in procs.items():
                if proc.poll() is not None:
                    raise RuntimeError(f"soak: {name} exited early with {proc.returncode} (log in {work})")
            if now >= next_sample:
                for name, proc in procs.items():
                    samples[name].append((now - t0, rss_kib(proc.pid)))
                next_sample = now + sample_every
                if not quiet and len(samples["sim"]) % 15 == 1:
                    print(f"  t={now - t0:6.0f} s  steps={sim_steps['steps']:8d}  rss MiB: "
                          + "  ".join(f"{k} {v[-1][1] / 1024:.1f}" for k, v in samples.items()), flush=True)
            if now - t0 >= seconds and sim_steps["steps"] >= min_steps:
                break
            if now - t0 >= 3 * seconds:
                break
    finally:
        wall = time.monotonic() - t0
        drain_s = None
        for name in ("sim", "policy", "record"):  # the recorder last: it must hear the tail
            proc = procs[name]
            if proc.poll() is None:
                if name == "record":
                    drain_s = _drain(bag, n, _steps_taken(work), proc)
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    proc.kill()
        node.destroy_node()
        rclpy.shutdown()
        for fh in logs.values():
            fh.close()
    taken = _steps_taken(work)
    bag_check = check_bag(bag, n)
    growth = {}
    for name, series in samples.items():
        after = [r for t, r in series if t >= warmup] or [series[-1][1]]
        base = after[0]
        growth[name] = {"rss_warm_mib": base / 1024, "rss_end_mib": after[-1] / 1024,
                        "rss_max_mib": max(after) / 1024, "growth_pct": 100.0 * (max(after) - base) / base}
    return {"wall_s": wall, "sim_steps": taken, "bag": str(bag), "rss": growth, "drain_s": drain_s,
            "lost": None if taken is None else taken - bag_check["transitions"], **bag_check}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--min-steps", type=int, default=100_000)
    ap.add_argument("--warmup", type=float, default=None, help="s before the memory baseline (default 10%%)")
    ap.add_argument("--n", type=int, default=5)
    ap.add_argument("--max-growth", type=float, default=5.0, help="%% RSS growth allowed after warm-up")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    warmup = args.warmup if args.warmup is not None else 0.1 * args.seconds
    r = soak(args.seconds, args.min_steps, args.n, warmup)
    if args.json:
        print(json.dumps(r, indent=2))
    print(f"soak: {r['wall_s']:.0f} s, sim steps {r['sim_steps']}, transitions in bag {r['transitions']} "
          f"(lost {r['lost']}), episodes {r['episodes']}, numbering gaps {r['gaps']}; the recorder drained "
          f"the tail in {r['drain_s'] or 0.0:.1f} s")
    for name, g in r["rss"].items():
        print(f"  {name:7s} rss after warm-up {g['rss_warm_mib']:.1f} MiB, max {g['rss_max_mib']:.1f} MiB, "
              f"end {g['rss_end_mib']:.1f} MiB: growth {g['growth_pct']:+.2f}%")
    ok = r["lost"] == 0 and r["gaps"] == 0 and all(g["growth_pct"] <= args.max_growth for g in r["rss"].values())
    print("soak: ok" if ok else "soak: FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
