"""Recorder benchmark: record_node throughput at full lockstep speed, and drops.

    source env.sh && python benchmarks/bench_record.py [--episodes 200] [--quick]

Runs the one-process closed loop (greedy, n=5, lockstep, starts=train) with and
without a record_node in the same executor, for MCAP and sqlite3, and prints:
- loop steps/s without and with recording (the recorder's cost to the loop);
- recorder throughput: messages/s and MB/s of serialized payload written
  during the run (all five topics), and the bag size;
- the drop check: transitions published (sim_node steps) vs recorded, with the
  bag read back (every (episode, step) once, in order) and the episodes count;
- the writer alone (no ROS): messages/s and MB/s of era_sim.bag.BagWriter.
Figures, not assertions (except the drop check): the machine is shared and noisy.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from benchlib import record  # noqa: E402
from era_sim.dds import prepare_process  # noqa: E402

prepare_process()  # DDS on loopback, no shared memory (era_sim/dds.py)
os.environ.setdefault("ROS_DOMAIN_ID", str(60 + os.getpid() % 40))


def loop(n, episodes, record_dir=None, storage="mcap"):
    from era_controller.loop import record_nodes, run_loop

    extra, holder = (None, {}) if record_dir is None else record_nodes(str(record_dir), storage)
    res = run_loop(n=n, episodes=episodes, seed=0, starts="train", extra_nodes=extra, timeout=600)
    return res, holder.get("node")


def check_bag(path, steps, episodes, n):
    from era_sim import bag

    tr = bag.read_transitions(path, n=n)
    keys = list(zip(tr["episode"].tolist(), tr["step"].tolist()))
    in_order = all(b[0] > a[0] or (b[0] == a[0] and b[1] == a[1] + 1) for a, b in zip(keys, keys[1:]))
    n_eps = len(bag.episode_table(path))
    return {"recorded_transitions": len(keys), "published_transitions": steps,
            "unique": len(set(keys)) == len(keys), "in_order": in_order,
            "episodes_recorded": n_eps, "episodes_run": episodes,
            "dropped": steps - len(keys)}


def writer_alone(count=20000):
    import numpy as np

    from era_sim.bag import BagWriter, typestore

    store = typestore()
    T, H, Tm = (store.types[k] for k in ("era_msgs/msg/Transition", "std_msgs/msg/Header",
                                          "builtin_interfaces/msg/Time"))
    m = T(header=H(stamp=Tm(sec=1, nanosec=2), frame_id="era_joint"), episode=3, step=4,
          observation=np.arange(13.0), action=5, reward=-1.5, next_observation=np.arange(13.0),
          terminated=False, truncated=False)
    raw = bytes(store.serialize_cdr(m, "era_msgs/msg/Transition"))
    out = {}
    for storage in ("mcap", "sqlite3"):
        d = Path(tempfile.mkdtemp(prefix="era_bench_w_"))
        w = BagWriter(d / "w", storage=storage)
        w.add_topic("/transitions", "era_msgs/msg/Transition")
        t0 = time.perf_counter()
        last = t0
        for i in range(count):
            w.write("/transitions", raw)
            if i % 256 == 0 and time.perf_counter() - last > 0.5:  # the node's flush period
                w.flush()
                last = time.perf_counter()
        w.close()
        dt = time.perf_counter() - t0
        out[storage] = (count / dt, count * len(raw) / dt / 1e6, len(raw))
        shutil.rmtree(d)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--quick", action="store_true", help="40 episodes")
    args = ap.parse_args(argv)
    episodes = 40 if args.quick else args.episodes
    n = args.n
    tmp = Path(tempfile.mkdtemp(prefix="era_bench_record_"))
    ok = True
    recorder_rates = {}
    try:
        loop(n, 3)  # warm-up: imports, typestore, discovery
        base, _ = loop(n, episodes)
        b = base.summary()
        print(f"greedy n={n}, lockstep, one process, {episodes} episodes ({b['steps']} steps)")
        print(f"  no recorder:        {b['steps_per_s']:8.0f} steps/s  ({b['wall_s']:.2f} s)")
        for storage in ("mcap", "sqlite3"):
            path = tmp / f"bag_{storage}"
            res, rec = loop(n, episodes, path, storage)
            s = res.summary()
            w = rec.writer
            msgs, nbytes = w.message_count, w.counters_total_bytes()
            size = sum((path / f.path).stat().st_size for f in w.files)
            chk = check_bag(path, res.steps, episodes, n)
            lost = sum(rec.lost.values())
            print(f"  recording {storage:<8}: {s['steps_per_s']:8.0f} steps/s  ({s['wall_s']:.2f} s); "
                  f"recorder {msgs / s['wall_s']:8.0f} msgs/s, {nbytes / s['wall_s'] / 1e6:6.2f} MB/s "
                  f"payload; {msgs} msgs, {nbytes / 1e6:.2f} MB payload, bag {size / 1e6:.2f} MB")
            print(f"      drop check: transitions published {chk['published_transitions']}, "
                  f"recorded {chk['recorded_transitions']} (dropped {chk['dropped']}), "
                  f"unique {chk['unique']}, in order {chk['in_order']}, episodes "
                  f"{chk['episodes_recorded']}/{chk['episodes_run']}, middleware-lost {lost}")
            clean = (chk["dropped"] == 0 and chk["unique"] and chk["in_order"]
                     and chk["episodes_recorded"] == episodes and lost == 0)
            ok &= clean
            record(f"loop_recording_{storage}", f"lockstep loop recording {storage}, greedy, n = {n}, one process",
                   s["steps_per_s"], "steps/s", baseline=b["steps_per_s"], baseline_what="the loop without a recorder",
                   ratio=s["steps_per_s"] / b["steps_per_s"], ratio_what="of the loop's rate without a recorder")
            record(f"drops_{storage}", f"recorder drops at full lockstep speed ({storage}, n = {n})",
                   chk["dropped"], "transitions", baseline=chk["published_transitions"],
                   baseline_what="published", ratio=chk["recorded_transitions"] / max(1, chk["published_transitions"]),
                   ratio_what="of the published transitions recorded",
                   target="0 dropped, unique, in order, every episode, none lost", met=clean,
                   readme=storage == "mcap")
            recorder_rates[storage] = msgs / s["wall_s"]
        for storage, (mps, mbps, size) in writer_alone().items():
            print(f"  writer alone {storage:<8}: {mps:9.0f} msgs/s, {mbps:6.2f} MB/s "
                  f"({size} B Transition messages, n=5)")
            record(f"recorder_msgs_{storage}", f"recorder throughput at the loop's speed ({storage}, all five topics)",
                   recorder_rates[storage], "msgs/s", baseline=mps, baseline_what="the writer alone (no ROS)",
                   ratio=recorder_rates[storage] / mps, ratio_what="of the writer alone's rate")
            record(f"writer_alone_{storage}_mb", f"the writer alone ({storage}, {size} B Transition messages); "
                   "no same-run baseline", mbps, "MB/s")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print("no message dropped" if ok else "MESSAGES DROPPED")
    # a drop is a figure (recorded with its target not met), not a failed run: make bench
    # must still write it to the README's table
    return 0


if __name__ == "__main__":
    sys.exit(main())
