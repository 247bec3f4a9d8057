"""Realtime at 1 kHz (issue 19, item 4): sim_node and policy_node in two processes.

    source env.sh && python benchmarks/bench_realtime.py [--seconds 60] [--variants default,freeze,...]
    python benchmarks/bench_loop.py --realtime-khz [--seconds 60]        # the same

sim_node (mode realtime, control_rate 1000, n = 5, the executable's own
executor: a SingleThreadedExecutor, binding its controller) runs in one
process and policy_node (greedy, n = 5, its executable) in another; the
benchmark process only starts them and reads what sim_node recorded
(``rt_trace``). First the same-run ceiling, each in its own process for the
same seconds: a bare rclpy timer at 1 kHz doing nothing (same executor and
spin loop as sim_node) and a ``time.sleep`` loop to absolute deadlines. Then
each variant for the same seconds, one after the other:

- ``default``: the nodes as they ship;
- ``freeze`` / ``manual``: ``rt_gc`` on both nodes (era_sim.rt);
- ``affinity``: sim_node on core 0, policy_node on core 1 (``cpu_affinity``);
- ``fifo``: ``sched_fifo`` 20 on sim_node, 10 on policy_node;
- ``events``: sim_node with ``controller:=any`` (the EventsExecutor, no binding);
- ``fifo+events``: both.

For each: ticks, period jitter |period - 1 ms| p50/p99/max, missed deadlines
(periods over 1.5 ms, as SimNode.period_stats counts them), commands held (no
command newer than ``command_timeout``, 5 ms here), the applied command's age
since it arrived and its lag (states behind), and what overlapped each missed
deadline (era_sim.rt.attribute): gc, the tick callback, other callbacks, the
thread's run-queue wait, the executor's wake, unexplained. Figures, not
assertions: the machine is shared and noisy (check ``uptime`` first).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

from benchlib import record

from era_sim.dds import prepare_process  # noqa: E402

prepare_process()  # DDS on loopback, no shared memory (era_sim/dds.py)
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 50))

RATE = 1000.0
PERIOD_NS = 1e9 / RATE
N = 5
COMMAND_TIMEOUT = 0.005   # 5 periods: an older command counts as held
VARIANTS = {
    "default": ({}, {}),
    "freeze": ({"rt_gc": "freeze"}, {"rt_gc": "freeze"}),
    "manual": ({"rt_gc": "manual"}, {"rt_gc": "manual"}),
    "affinity": ({"cpu_affinity": "'0'"}, {"cpu_affinity": "'1'"}),
    "fifo": ({"sched_fifo": "20"}, {"sched_fifo": "10"}),
    "events": ({"controller": "any"}, {}),
    "fifo+events": ({"sched_fifo": "20", "controller": "any"}, {"sched_fifo": "10"}),
}


def _steal_s() -> float:
    """The machine's CPU steal time so far (s, all CPUs; /proc/stat)."""
    try:
        with open("/proc/stat") as fh:
            fields = fh.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


# ---------------------------------------------------------------- children
def _spin(executor, seconds: float, stop) -> None:
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end and stop["sig"] is None:
        executor.spin_once(timeout_sec=0.1)      # spin_node_main's loop


def _stop_flag() -> dict:
    stop = {"sig": None}
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda s, f: stop.__setitem__("sig", s))
    return stop


def child_sim(seconds: float, out: str, params: list) -> int:
    """sim_node as its executable runs it (SimNode(message_info=True), its
    executor kind, spin_once(0.1)), with rt_trace on; writes what it measured."""
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions

    from era_sim.rosutil import close_node, make_executor
    from era_sim.sim_node import SimNode

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = _stop_flag()
    overrides = [Parameter("n", value=N), Parameter("mode", value="realtime"),
                 Parameter("control_rate", value=RATE), Parameter("seed", value=0),
                 Parameter("command_timeout", value=COMMAND_TIMEOUT),
                 Parameter("rt_trace", value=int(RATE * (seconds + 5)))]
    for kv in params:
        k, v = kv.split(":=", 1)
        overrides.append(Parameter(k, value=int(v) if v.isdigit() else v.strip("'")))
    node = SimNode(message_info=True, parameter_overrides=overrides)
    ex = make_executor(kind=node.executor_kind)
    ex.add_node(node)
    try:
        t_end = time.monotonic() + 30
        while node.counters["commands_accepted"] == 0 and time.monotonic() < t_end and stop["sig"] is None:
            ex.spin_once(timeout_sec=0.05)      # the controller has found us
        _spin(ex, 1.0, stop)                     # warm-up
        node.reset_tick_stats()
        c0, held0, steal0 = time.process_time(), node.counters["commands_held"], _steal_s()
        open(out + ".go", "w").close()           # the parent reads policy_node's CPU time from here
        w0 = time.monotonic()
        _spin(ex, seconds, stop)
        wall, cpu = time.monotonic() - w0, time.process_time() - c0
        meta = {"stats": node.period_stats(), "held": node.counters["commands_held"] - held0,
                "accepted": node.counters["commands_accepted"], "rt": node.rt.status(),
                "wall_s": wall, "cpu_s": cpu, "steal_s": _steal_s() - steal0,
                "executor": type(ex).__name__, "manual_collections": node.rt.gc.collections}
        trace = node.tick_trace()
    finally:
        close_node(ex, node)
        rclpy.shutdown()
    np.savez(out, meta=json.dumps(meta), **trace)
    return 0


def child_bare(seconds: float, out: str, kind: str) -> int:
    """A bare rclpy timer at 1 kHz doing nothing but note its start time."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from era_sim.rosutil import close_node, make_executor

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = _stop_flag()
    node = rclpy.create_node("bench_bare_timer")
    starts = np.zeros(int(RATE * (seconds + 5)), dtype=np.int64)
    box = {"i": 0, "on": False}

    def tick():
        if box["on"] and box["i"] < starts.size:
            starts[box["i"]] = time.monotonic_ns()
            box["i"] += 1
    node.create_timer(1.0 / RATE, tick)
    ex = make_executor(kind=kind)
    ex.add_node(node)
    try:
        _spin(ex, 1.0, stop)
        box["on"] = True
        _spin(ex, seconds, stop)
    finally:
        close_node(ex, node)
        rclpy.shutdown()
    np.savez(out, meta=json.dumps({"executor": type(ex).__name__}), start=starts[:box["i"]])
    return 0


def child_sleep(seconds: float, out: str) -> int:
    """time.sleep to absolute deadlines 1 ms apart (the floor under any timer)."""
    starts = np.zeros(int(RATE * seconds) + 10, dtype=np.int64)
    period = int(PERIOD_NS)
    deadline = time.monotonic_ns() + period
    for i in range(starts.size - 10):
        delay = deadline - time.monotonic_ns()
        if delay > 0:
            time.sleep(delay / 1e9)
        starts[i] = time.monotonic_ns()
        deadline += period
    np.savez(out, meta=json.dumps({}), start=starts[:starts.size - 10])
    return 0


# ---------------------------------------------------------------- parent
def _load(path: str) -> tuple:
    with np.load(path) as z:
        return json.loads(str(z["meta"])), {k: z[k] for k in z.files if k != "meta"}


def _cpu_s(pid: int) -> float:
    """A process's CPU time so far (s; /proc/<pid>/stat utime + stime)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def _child(args: list, seconds: float) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, os.path.abspath(__file__), "--seconds", str(seconds)] + args)


def run_ceiling(seconds: float, tmp: str) -> dict:
    from era_sim import rt

    out = {}
    for label, args in (("bare rclpy timer (SingleThreadedExecutor)", ["--child", "bare", "--kind", "single"]),
                        ("bare rclpy timer (EventsExecutor)", ["--child", "bare", "--kind", "events"]),
                        ("time.sleep loop", ["--child", "sleep"])):
        path = os.path.join(tmp, f"ceiling{len(out)}.npz")
        p = _child(args + ["--out", path], seconds)
        p.wait(timeout=seconds + 60)
        _, tr = _load(path)
        out[label] = rt.jitter_stats(tr["start"], 1.0 / RATE)
    return out


def run_variant(name: str, seconds: float, tmp: str) -> dict:
    from era_sim import rt

    sim_p, pol_p = VARIANTS[name]
    path = os.path.join(tmp, f"{name}.npz")
    pol_args = [sys.executable, "-m", "era_controller.policy_node", "--ros-args", "-p", f"n:={N}",
                "-p", "policy:=greedy", "--log-level", "warn"]
    for k, v in pol_p.items():
        pol_args += ["-p", f"{k}:={v}"]
    pol = subprocess.Popen(pol_args)
    sim = _child(["--child", "sim", "--out", path] + [f"--param={k}:={v}" for k, v in sim_p.items()], seconds)
    pol_cpu = [float("nan"), float("nan")]
    try:
        t_end = time.monotonic() + 60
        while not os.path.exists(path + ".go") and sim.poll() is None and time.monotonic() < t_end:
            time.sleep(0.1)
        pol_cpu[0], w0 = _cpu_s(pol.pid), time.monotonic()
        sim.wait(timeout=seconds + 90)
        pol_cpu[1], w1 = _cpu_s(pol.pid), time.monotonic()
    finally:
        pol.send_signal(signal.SIGINT)
        try:
            pol.wait(timeout=20)
        except subprocess.TimeoutExpired:
            pol.kill()
            pol.wait()
        if sim.poll() is None:
            sim.kill()
            sim.wait()
    meta, tr = _load(path)
    r = dict(meta["stats"])
    r.update(held=meta["held"], rt=meta["rt"], executor=meta["executor"], steal_s=meta["steal_s"],
             cpu_frac=meta["cpu_s"] / meta["wall_s"], manual=meta["manual_collections"],
             policy_cpu_frac=(pol_cpu[1] - pol_cpu[0]) / (w1 - w0))
    fresh = tr["held"] == 0
    if fresh.any():
        age = tr["age"][fresh] / 1e3
        lag = tr["lag"][fresh]
        r.update(age_p50_us=round(float(np.percentile(age, 50)), 1), age_p99_us=round(float(np.percentile(age, 99)), 1),
                 age_max_us=round(float(age.max()), 1), lag_p50=float(np.percentile(lag, 50)),
                 lag_p99=float(np.percentile(lag, 99)), lag_max=int(lag.max()))
    cb = (tr["end"] - tr["start"]) / 1e3
    cpu = tr["cpu"] / 1e3
    r.update(tick_p50_us=round(float(np.percentile(cb, 50)), 1), tick_p99_us=round(float(np.percentile(cb, 99)), 1),
             tick_cpu_p50_us=round(float(np.percentile(cpu, 50)), 1),
             tick_cpu_p99_us=round(float(np.percentile(cpu, 99)), 1),
             gc_collections=int(tr["gc_start"].size),
             gc_ms_total=round(float((tr["gc_end"] - tr["gc_start"]).sum()) / 1e6, 2),
             gc_ms_max=round(float((tr["gc_end"] - tr["gc_start"]).max()) / 1e6, 3) if tr["gc_start"].size else 0.0)
    ended = tr["ended"] == 1
    late = np.nonzero(np.diff(tr["start"]) > rt.MISSED_FACTOR * PERIOD_NS)[0] + 1
    if ended.any() and (~ended).any():
        r.update(ended_ticks=int(ended.sum()), ended_cpu_us=np.percentile(cpu[ended], (50, 99)).round(1).tolist(),
                 other_cpu_us=np.percentile(cpu[~ended], (50, 99)).round(1).tolist(),
                 late_after_end=int(ended[late - 1].sum()), late=int(late.size))
    wake = (tr["start"] - tr["scheduled"]) / 1e3
    r.update(wake_p50_us=round(float(np.percentile(wake, 50)), 1), wake_p99_us=round(float(np.percentile(wake, 99)), 1))
    r["attribution"] = rt.attribute(tr, PERIOD_NS)
    return r


def _fmt_jitter(r: dict) -> str:
    return (f"{r['ticks']:6d} ticks  jitter p50 {r['jitter_p50_us']:7.1f} us  p99 {r['jitter_p99_us']:7.1f} us  "
            f"max {r['jitter_max_us']:8.1f} us  missed {r['missed_deadlines']}")


def _record_variant(name: str, r: dict, ceiling: dict) -> None:
    """A variant's jitter p99 and missed deadlines against the bare timer of
    the same executor in the same run (none with --no-ceiling)."""
    bare = next((c for label, c in ceiling.items() if ("Single" in label) == ("Single" in r["executor"])), None)
    p99, missed = r["jitter_p99_us"], r["missed_deadlines"]
    record(f"{name}_p99", f"1 kHz, greedy n = {N}, two processes, {name}: period jitter p99", p99, "us",
           baseline=None if bare is None else bare["jitter_p99_us"], baseline_what="the bare timer's p99",
           ratio=None if bare is None else p99 / bare["jitter_p99_us"], ratio_what="the bare timer's",
           target="< 1,000 us", met=bool(p99 < 1000.0), readme=name == "default")
    record(f"{name}_missed", f"1 kHz, {name}: missed deadlines (periods over 1.5 ms) in {r['ticks']} ticks",
           missed, "periods", baseline=None if bare is None else bare["missed_deadlines"],
           baseline_what="the bare timer's", ratio=None if not bare or not bare["missed_deadlines"]
           else missed / bare["missed_deadlines"], ratio_what="the bare timer's", target="0",
           met=missed == 0, readme=name == "default")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="each run's length (60)")
    ap.add_argument("--variants", default="default,freeze,manual,affinity,fifo,events,fifo+events",
                    help=f"comma-separated, in order, from {','.join(VARIANTS)}")
    ap.add_argument("--no-ceiling", action="store_true", help="skip the bare timer and sleep loop")
    ap.add_argument("--json", default="", help="also write the figures here")
    ap.add_argument("--keep", default="", help="keep each run's trace (.npz) in this folder")
    ap.add_argument("--child", choices=("sim", "bare", "sleep"), help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--kind", default="single", help=argparse.SUPPRESS)
    ap.add_argument("--param", action="append", default=[], help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child == "sim":
        return child_sim(args.seconds, args.out, args.param)
    if args.child == "bare":
        return child_bare(args.seconds, args.out, args.kind)
    if args.child == "sleep":
        return child_sleep(args.seconds, args.out)
    names = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown:
        ap.error(f"unknown variant(s) {unknown}; choose from {list(VARIANTS)}")
    print(f"realtime 1 kHz, n = {N}, greedy, two processes, {args.seconds:g} s a run; cores {os.cpu_count()}; "
          f"load average {os.getloadavg()[0]:.2f}; {time.strftime('%Y-%m-%d %H:%M')}")
    results = {"seconds": args.seconds, "ceiling": {}, "variants": {}}
    with tempfile.TemporaryDirectory(prefix="era_rt_") as tmp_dir:
        tmp = args.keep or tmp_dir
        os.makedirs(tmp, exist_ok=True)
        if not args.no_ceiling:
            print("== ceiling, same run (its own process, nothing else running)")
            results["ceiling"] = run_ceiling(args.seconds, tmp)
            for j, (label, r) in enumerate(results["ceiling"].items()):
                print(f"  {label:42s} {_fmt_jitter(r)}")
                record(f"ceiling{j}_p99", f"1 kHz {label}: period jitter p99 ({r['missed_deadlines']} missed "
                       f"in {r['ticks']} ticks)", r["jitter_p99_us"], "us")
        print("== sim_node + policy_node (greedy), two processes")
        for name in names:
            r = run_variant(name, args.seconds, tmp)
            results["variants"][name] = r
            refused = r["rt"].get("sched_fifo_refused")
            _record_variant(name, r, results["ceiling"])
            print(f"  {name:9s} {_fmt_jitter(r)}  held {r['held']}"
                  + (f"  [SCHED_FIFO refused: {refused}]" if refused else ""))
            if "age_p50_us" in r:
                print(f"            command age at apply p50 {r['age_p50_us']} us, p99 {r['age_p99_us']} us, "
                      f"max {r['age_max_us']} us; states behind p50 {r['lag_p50']:g}, p99 {r['lag_p99']:g}, "
                      f"max {r['lag_max']}")
            print(f"            tick callback p50 {r['tick_p50_us']} us, p99 {r['tick_p99_us']} us (its thread's CPU "
                  f"p50 {r['tick_cpu_p50_us']} us, p99 {r['tick_cpu_p99_us']} us); timer wake "
                  f"(start - scheduled) p50 {r['wake_p50_us']} us, p99 {r['wake_p99_us']} us; gc "
                  f"{r['gc_collections']} collections, {r['gc_ms_total']} ms in all, max {r['gc_ms_max']} ms; "
                  f"CPU sim {r['cpu_frac']:.2f}, policy {r['policy_cpu_frac']:.2f} of a core; "
                  f"VM steal {r['steal_s']:.2f} s; {r['executor']}")
            if "ended_ticks" in r:
                print(f"            ticks that end an episode (summary, next start, its state): {r['ended_ticks']}, "
                      f"CPU p50/p99 {r['ended_cpu_us'][0]}/{r['ended_cpu_us'][1]} us (other ticks "
                      f"{r['other_cpu_us'][0]}/{r['other_cpu_us'][1]} us); {r['late_after_end']} of the {r['late']} "
                      "missed deadlines come right after one")
            a = r["attribution"]
            if a["late"]:
                print(f"            {a['late']} missed deadlines; what overlapped them (>= 0.1 ms each):")
                print(f"            {'cause':24s} {'ticks':>6s} {'primary':>8s} {'total ms':>9s} {'max ms':>8s}")
                for cause, c in a["causes"].items():
                    print(f"            {cause:24s} {c['ticks']:6d} {c['primary']:8d} {c['total_ms']:9.2f} "
                          f"{c['max_ms']:8.2f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
