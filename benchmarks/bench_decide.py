"""Decision times of the shipped controllers, each beside a same-run greedy decision.

Goal task: ``lock:pretrained`` (the shipped network and the goal lock) on the
report's test starts, one observation a call, rolled out so the states are the
ones it meets, and where k = 2^n the same network deciding as written out
(``every_shortcut`` off: the actor's candidates, scored), with the same
decisions asserted; tracking task: ``learned``, ``rollout:learned``, ``rollout+greedy:learned``,
``rollout+brake:learned`` (and ``beam``
where it runs) on the test episodes of ``era energy`` (seed 1000, every task). Prints p50 / p99 /
max in ms and p50 / p99 as multiples of the greedy decision of the same task
and n timed in the same run (interleaved rounds, so a busy spell hits both).
Every decision runs as policy_node runs it: numpy's BLAS on
``era_sim.rt.BLAS_THREADS_DEFAULT`` (1) thread. Last, on a busy machine (one
CPU-bound process per core beside the benchmark): ``rollout:learned`` at
n = 12 and ``lock:pretrained`` at n = 10 with 1 BLAS thread against the
library's own count (one per core), interleaved.

    python benchmarks/bench_decide.py [--quick] [--goal-n 5 10 12 16] [--track-n 5 8 12]
        [--track-artifact N=PATH ...] [--no-busy]
"""
from __future__ import annotations

import argparse
import gc
import os
import subprocess
import sys
import time

import numpy as np
from benchlib import record

HERE = os.path.dirname(os.path.abspath(__file__))
for sub in ("era_sim", "era_controller"):
    p = os.path.join(HERE, "..", "src", sub)
    if p not in sys.path:
        sys.path.insert(0, p)

from era_controller.energy import TASKS  # noqa: E402
from era_controller.evaluate import observations_met  # noqa: E402
from era_controller.policies import load_policy  # noqa: E402
from era_controller.tracking import ROLLOUT, ROLLOUT_BRAKE, ROLLOUT_GREEDY, load_tracking_controller  # noqa: E402
from era_sim import rt  # noqa: E402
from era_sim.track_env import ERATrackVectorEnv  # noqa: E402


def goal_states(n: int, count: int) -> np.ndarray:
    """Observations that ``lock:pretrained`` meets on the report's starts."""
    return observations_met(load_policy("lock:pretrained", n=n), count)


#: the issues' p99 target (ms) for a decision at n = 12 and 16 (goal task) and n = 12 (tracking)
LARGE_N_MS = 5.0


def track_states(ctl, count: int) -> np.ndarray:
    """Observations ``ctl`` meets on era energy's test episodes (seed 1000), every task."""
    out = []
    for ref, load in TASKS.values():
        env = ERATrackVectorEnv(1, params=ctl.plant_params, reference=ref, load=load, autoreset_mode="Disabled")
        obs, _ = env.reset(seed=1000)
        ctl.reset()
        for _ in range(count // len(TASKS)):
            out.append(obs[0])
            obs, _, term, trunc, _ = env.step(ctl.act_batch(obs))
            if term[0] or trunc[0]:
                break
    return np.asarray(out)


def timed(calls, states, rounds: int):
    """Per-call seconds of each callable in ``calls`` over ``states``, interleaved by round."""
    times = [[] for _ in calls]
    gc.collect()
    for _ in range(rounds):
        for j, f in enumerate(calls):
            for s in states:
                t0 = time.perf_counter()
                f(s)
                times[j].append(time.perf_counter() - t0)
    return [np.asarray(t) * 1e3 for t in times]


def line(name, ms, base, base_name="greedy"):
    p50, p99 = np.percentile(ms, 50), np.percentile(ms, 99)
    b50, b99 = np.percentile(base, 50), np.percentile(base, 99)
    return (f"  {name:<22} p50 {p50:8.3f}  p99 {p99:8.3f}  max {ms.max():8.3f} ms   "
            f"= x{p50 / b50:5.2f} / x{p99 / b99:5.2f} of {base_name} (p50 {b50:.3f}, p99 {b99:.3f} ms)")


def _record(key, what, ms, base, target_ms=None, readme=False):
    """p50, p99 (each against greedy's, as :func:`line` prints them) and max of one controller."""
    for q in (50, 99):
        fig, b = np.percentile(ms, q), np.percentile(base, q)
        target = "" if q != 99 or target_ms is None else f"p99 <= {target_ms:g} ms"
        record(f"{key}_p{q}", f"{what}, p{q}", fig, "ms", baseline=b, baseline_what=f"greedy's p{q}, same states",
               ratio=fig / b, ratio_what=f"greedy's p{q}", target=target,
               met=bool(fig <= target_ms) if target else None, readme=readme and q == 99)
    record(f"{key}_max", f"{what}, max; no same-run baseline", ms.max(), "ms")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--goal-n", type=int, nargs="*", default=[3, 5, 8, 10, 12, 16])
    ap.add_argument("--track-n", type=int, nargs="*", default=[5, 8, 12])
    ap.add_argument("--track-artifact", nargs="*", default=[], metavar="N=PATH",
                    help="an era-hybrid artifact to time too (e.g. a trained n = 12)")
    ap.add_argument("--no-busy", action="store_true", help="leave out the busy-machine comparison")
    args = ap.parse_args(argv)
    count, rounds = (40, 2) if args.quick else (200, 3)
    library = rt.set_blas_threads(0)
    threads = rt.set_blas_threads(rt.BLAS_THREADS_DEFAULT)
    print(f"decision times, one observation a call, {rounds} interleaved rounds of {count} states, "
          f"BLAS on {threads} thread(s) as in policy_node (the library's own: {library})")
    print("goal task (report starts):")
    for n in args.goal_n:
        states = goal_states(n, count)
        lock, greedy = load_policy("lock:pretrained", n=n), load_policy("greedy", n=n)
        # the same network deciding as written out (the actor's candidates, scored), where k = 2^n
        # lets it skip the actor: the same decisions (asserted), the shortcut's before and after
        written = load_policy("lock:pretrained", n=n)
        written.inner.every_shortcut = False
        every = written.inner.k == 2 ** n
        if every:
            assert all(lock.act(s) == written.act(s) for s in states), f"n = {n}: the shortcut decided otherwise"
        calls = [lock.act] + ([written.act] if every else []) + [greedy.act]
        out = timed(calls, states, rounds)
        ms_lock, ms_greedy = out[0], out[-1]
        print(f" n = {n}")
        print(line("lock:pretrained", ms_lock, ms_greedy))
        _record(f"goal_lock_n{n}", f"lock:pretrained decision, goal task, n = {n}", ms_lock, ms_greedy,
                target_ms=1.0 if n <= 10 else LARGE_N_MS if n in (12, 16) else None, readme=n in (10, 12, 16))
        if every:
            p99, p99w = np.percentile(ms_lock, 99), np.percentile(out[1], 99)
            print(line("  as written out", out[1], ms_greedy) + f"; the shortcut's p99 x{p99 / p99w:.2f} of it")
            record(f"goal_lock_n{n}_vs_written", f"lock:pretrained decision, goal task, n = {n}, p99, against the "
                   "same network deciding as written out (every_shortcut off)", p99, "ms", baseline=p99w,
                   baseline_what="as written out, p99, same states", ratio=p99 / p99w,
                   ratio_what="the decision as written out")
    print("tracking task (era energy's test episodes):")
    specs = [(n, "learned") for n in args.track_n]
    for item in args.track_artifact:
        n, _, path = item.partition("=")
        specs.append((int(n), path))
    # each again, rolled out, rolled out with the greedy root candidate, and with the braking check
    prefixes = (ROLLOUT, ROLLOUT_GREEDY, ROLLOUT_BRAKE)
    specs += [(n, prefix + spec) for prefix in prefixes for n, spec in list(specs)]
    for j, (n, spec) in enumerate(specs):
        ctl = load_tracking_controller(spec, n=n)
        greedy = load_tracking_controller("greedy", n=n)
        states = track_states(load_tracking_controller(spec, n=n), count)
        prefix = next((p for p in prefixes if spec.startswith(p)), "")
        name = spec if spec[len(prefix):] == "learned" else f"{prefix.rstrip(':') or 'learned'} (artifact)"
        calls, names = [ctl.act, greedy.act], [name]
        if n <= 8 and not prefix:
            calls.insert(1, load_tracking_controller("beam", n=n).act)
            names.append("beam")
        out = timed(calls, states, rounds)
        print(f" n = {n}")
        for name, ms in zip(names, out[:-1]):
            print(line(name, ms, out[-1]))
            key = name.split()[0].replace(":", "_")
            _record(f"track_{j}_{key}_n{n}", f"{name} decision, tracking task, n = {n}", ms, out[-1],
                    target_ms=LARGE_N_MS if n == 12 and name != "beam" else None,
                    readme=(name, n) in (("learned", 5), ("rollout:learned", 12), ("rollout+brake:learned", 12)))
    if not args.no_busy and library <= 1:
        print(f"on a busy machine: left out (the library's own BLAS count is {library}: nothing to compare)")
    elif not args.no_busy:
        busy(count, rounds, library)
    return 0


def busy(count: int, rounds: int, library: int) -> None:
    """The decisions beside one CPU-bound process per core, BLAS on 1 thread
    against the library's ``library`` threads, interleaved by round."""
    cores = len(os.sched_getaffinity(0))
    print(f"on a busy machine ({cores} CPU-bound process(es) beside, one per core): BLAS 1 thread "
          f"against the library's {library}")
    # the states met by a second instance (a rollout controller has state: its load estimate)
    cases = [("rollout:learned", 12, load_tracking_controller(ROLLOUT + "learned", n=12),
              track_states(load_tracking_controller(ROLLOUT + "learned", n=12), count)),
             ("lock:pretrained", 10, load_policy("lock:pretrained", n=10), goal_states(10, count))]
    # each ends by itself after 15 minutes, should this process be killed before its finally
    burn = "import time\nt = time.monotonic() + 900\nwhile time.monotonic() < t: pass"
    burners = []
    try:
        burners += [subprocess.Popen([sys.executable, "-c", burn]) for _ in range(cores)]
        time.sleep(0.5)
        for name, n, pol, states in cases:
            ms = {1: [], library: []}
            for _ in range(rounds):
                for threads in ms:
                    rt.set_blas_threads(threads)
                    ms[threads].append(timed([pol.act], states, 1)[0])
            one, lib = np.concatenate(ms[1]), np.concatenate(ms[library])
            print(f" {name}, n = {n}:")
            print(line("BLAS 1 thread", one, lib, f"BLAS {library} threads"))
            print(line(f"BLAS {library} threads", lib, lib, f"BLAS {library} threads"))
            for q in (50, 99):
                fig, b = np.percentile(one, q), np.percentile(lib, q)
                record(f"busy_{name.split(':')[0]}_n{n}_p{q}", f"{name} decision, n = {n}, p{q}, beside {cores} "
                       "CPU-bound process(es), BLAS on 1 thread", fig, "ms", baseline=b,
                       baseline_what=f"the same with the library's {library} BLAS threads, interleaved",
                       ratio=fig / b, ratio_what=f"the library's {library} BLAS threads")
    finally:
        for p in burners:
            p.kill()
        for p in burners:
            p.wait()
        rt.set_blas_threads(rt.BLAS_THREADS_DEFAULT)


if __name__ == "__main__":
    sys.exit(main())
