"""trainer_node throughput while it consumes live transitions.

    source env.sh && python benchmarks/bench_trainer.py [--seconds 30]

Two arms (sim_node + policy_node, greedy, n=5, lockstep at full speed) in
namespaces arm0 and arm1 and one trainer_node in one process; the learner
runs in its own process. Prints transitions/s received and gradient
updates/s made, and the arms' steps/s with the trainer listening.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

from benchlib import record  # noqa: E402
from era_sim.dds import prepare_process  # noqa: E402

prepare_process()  # DDS on loopback, no shared memory (era_sim/dds.py)
os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=30.0)
    args = ap.parse_args()
    import rclpy
    from rclpy.parameter import Parameter as P

    from era_sim.rosutil import make_executor
    from era_sim.sim_node import SimNode
    from era_controller.policy_node import PolicyNode
    from era_controller.trainer_node import TrainerNode

    rclpy.init()
    ex = make_executor()
    sims = []
    nodes = []
    for i, ns in enumerate(("arm0", "arm1")):
        nodes.append(PolicyNode(namespace=ns, parameter_overrides=[P("n", value=5)]))
        sims.append(SimNode(namespace=ns, parameter_overrides=[P("n", value=5), P("seed", value=i),
                                                                 P("starts", value="train")]))
    trainer = TrainerNode(parameter_overrides=[
        P("n", value=5), P("checkpoint_dir", value=tempfile.mkdtemp(prefix="era-bench-trainer-")),
        P("target_node", value=""), P("namespaces", value=["/arm0", "/arm1"]),
        P("save_every", value=10**9)])
    for nd in nodes + sims + [trainer]:
        ex.add_node(nd)
    try:
        t_end = time.monotonic() + 5.0
        while time.monotonic() < t_end:   # warm-up: learner process start, replay warm-up
            ex.spin_once(timeout_sec=0.01)
        trainer.trainer.poll()
        r0, u0 = trainer.trainer.received, trainer.trainer.updates
        s0, t0 = sum(s.counters["steps"] for s in sims), time.monotonic()
        t_end = t0 + args.seconds
        while time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.01)
        trainer.trainer.poll()
        dt = time.monotonic() - t0
        r1, u1, s1 = trainer.trainer.received, trainer.trainer.updates, sum(s.counters["steps"] for s in sims)
    finally:
        for nd in nodes + sims + [trainer]:
            nd.destroy_node()
        ex.shutdown()
        rclpy.shutdown()
    print(f"two arms, n=5, greedy, lockstep, one process + learner process, {dt:.0f} s:")
    print(f"  arms: {(s1 - s0) / dt:8.0f} steps/s together")
    print(f"  trainer: {(r1 - r0) / dt:8.0f} transitions/s received, {(u1 - u0) / dt:6.1f} updates/s "
          f"(batch 32, 256-256 networks, all-action model backups)")
    steps, received = (s1 - s0) / dt, (r1 - r0) / dt
    record("arms_steps", "two arms with the trainer listening, n = 5, greedy, one process; no same-run baseline",
           steps, "steps/s")
    record("received", "trainer_node fed live by two arms (n = 5): transitions received", received, "transitions/s",
           baseline=steps, baseline_what="the transitions the arms made", ratio=received / max(steps, 1e-9),
           ratio_what="of the transitions the arms made", readme=True)
    record("updates", "trainer's gradient updates (batch 32, 256-256 networks); no same-run baseline",
           (u1 - u0) / dt, "updates/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
