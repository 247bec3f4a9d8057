#!/usr/bin/env python3
"""The fault tests, over and over (``make stress``): crashes, hangs, lost transitions.

Each run is a fresh pytest process over the tests marked ``fault`` (they
SIGKILL or signal policy_node, sim_node, record_node and trainer processes,
beside in-process nodes on the EventsExecutor). A run is

- a **crash** if pytest dies of a signal (its faulthandler dump is printed),
- a **hang** if it is not done after ``--timeout`` seconds (it gets SIGABRT,
  so faulthandler prints every thread's stack, then SIGKILL),
- **failed** if a test fails,

and its **lost transitions** are, over the fault tests that report them
(``tests/_era_helpers.stress_report``), the transitions published but not
received: by a watcher across a killed controller, by a recorder stopped with
Ctrl-C, and in the intact prefix of a SIGKILLed recorder's bag.

    make stress                   # 20 runs
    make stress STRESS_RUNS=5
    python scripts/stress.py --runs 3 --timeout 300 -- -k recorder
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


def one_run(root: str, timeout: float, extra) -> dict:
    with tempfile.TemporaryDirectory(prefix="era-stress-") as tmp:
        report = os.path.join(tmp, "report.jsonl")
        log = os.path.join(tmp, "pytest.log")
        crash_log = os.path.join(tmp, "crash.log")
        # faulthandler into a file pytest's capture cannot swallow (tests/conftest.py)
        env = dict(os.environ, ERA_STRESS_REPORT=report, PYTHONFAULTHANDLER="1", ERA_CRASH_LOG=crash_log)
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "fault", *extra]
        t0 = time.monotonic()
        with open(log, "w") as out:
            proc = subprocess.Popen(cmd, cwd=root, env=env, stdout=out, stderr=subprocess.STDOUT)
            hang = False
            try:
                rc = proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                hang = True
                proc.send_signal(signal.SIGABRT)   # faulthandler: every thread's stack
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
                rc = proc.returncode
        wall = time.monotonic() - t0
        text = open(log, errors="replace").read()
        if os.path.exists(crash_log) and os.path.getsize(crash_log):
            text += "\n--- faulthandler (every thread) ---\n" + open(crash_log, errors="replace").read()
        figures = []
        if os.path.exists(report):
            figures = [json.loads(line) for line in open(report) if line.strip()]
    summary = next((ln for ln in reversed(text.splitlines()) if " passed" in ln or " failed" in ln), "")
    crash = None if hang or rc >= 0 else signal.Signals(-rc).name
    lost = sum(max(0, f.get("published", 0) - f.get("received", 0)) for f in figures)
    return {"rc": rc, "wall_s": wall, "hang": hang, "crash": crash, "failed": rc not in (0,) and not hang
            and crash is None, "lost": lost, "reports": len(figures), "summary": summary.strip("= "),
            "log": text}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds before a run counts as a hang")
    ap.add_argument("pytest_args", nargs="*", help="more pytest arguments (after --)")
    a = ap.parse_args(argv)
    if not 1 <= a.runs <= 10_000 or not 10.0 <= a.timeout <= 86_400.0:
        ap.error("--runs must be within [1, 10000] and --timeout within [10, 86400] s")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    totals = {"crashes": 0, "hangs": 0, "failed": 0, "lost": 0}
    for i in range(1, a.runs + 1):
        r = one_run(root, a.timeout, a.pytest_args)
        totals["crashes"] += r["crash"] is not None
        totals["hangs"] += r["hang"]
        totals["failed"] += r["failed"]
        totals["lost"] += r["lost"]
        print(f"stress: run {i:3d}/{a.runs}  {r['wall_s']:6.1f} s  crash {r['crash'] or '-':8s} "
              f"hang {'yes' if r['hang'] else 'no ':3s}  lost transitions {r['lost']:4d} "
              f"(over {r['reports']} reports)  {r['summary']}", flush=True)
        if r["crash"] or r["hang"] or r["failed"]:
            print("stress: --- that run's output and crash report (tail) ---\n" + r["log"][-12000:], flush=True)
    print(f"stress: {a.runs} runs: {totals['crashes']} crashes, {totals['hangs']} hangs, "
          f"{totals['failed']} failed, {totals['lost']} lost transitions", flush=True)
    return 0 if not any(totals.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
