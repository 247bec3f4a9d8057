"""trainer_node: learns from live transitions and from bags, and the loop swaps to its checkpoint."""

from __future__ import annotations

import os

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="needs the built workspace: source env.sh")
pytest.importorskip("torch")
from rclpy.parameter import Parameter  # noqa: E402

from era_msgs.msg import Transition  # noqa: E402
from era_sim.sim_node import SimNode  # noqa: E402
from era_controller.learning.agent import WolpertingerConfig  # noqa: E402
from era_controller.learning.checkpoint import read_checkpoint  # noqa: E402
from era_controller.learning.online import OnlineTrainer, TransitionError  # noqa: E402
from era_controller.policies import load_policy  # noqa: E402
from era_controller.policy_node import PolicyNode  # noqa: E402
from era_controller.trainer_node import TrainerNode  # noqa: E402

FAST = dict(warmup=64, save_every=40, eval_episodes=5, batch_size=32, updates_per_transition=0.5)


def P(name, value):
    return Parameter(name, value=value)


def test_online_trainer_refuses_bad_transitions_and_saves_loadable_checkpoints(tmp_path):
    cfg = WolpertingerConfig(n=3, k=2, batch_size=16, eval_episodes=3, actor_hidden=(32, 32), critic_hidden=(32, 32))
    tr = OnlineTrainer(cfg, str(tmp_path), warmup=16, save_every=20, updates_per_transition=1.0)
    w = 2 * 3 + 3
    good = (np.zeros((40, w)), np.arange(40) % 8, np.full(40, -0.1), np.zeros((40, w)), np.zeros(40, bool))
    assert tr.add(*good) == 40
    for bad, words in [((np.zeros((2, w + 1)), [0, 1], [0.0, 0.0], np.zeros((2, w + 1)), [False, False]), "width"),
                       ((np.full((1, w), np.nan), [0], [0.0], np.zeros((1, w)), [False]), "non-finite"),
                       ((np.zeros((1, w)), [8], [0.0], np.zeros((1, w)), [False]), "out of range")]:
        with pytest.raises(TransitionError, match=words):
            tr.add(*bad)
    assert tr.rejected == 4 and tr.received == 40
    assert tr.step(max_updates=40) == 40
    assert tr.saves == 2 and tr.best_prefix is not None
    meta, _ = read_checkpoint(tr.best_prefix)
    assert meta["n"] == 3
    pol = load_policy(tr.best_prefix, n=3)
    assert 0 <= pol.act(np.zeros(w)) < 8


def test_trainer_learns_live_and_the_policy_node_swaps_to_its_checkpoint(ros, tmp_path):
    # load_wait: the set is answered once the checkpoint has loaded, even on a busy machine
    pol = ros.add(PolicyNode(context=ros.context, parameter_overrides=[P("n", 3), P("load_wait", 10.0)]))
    trainer = ros.add(TrainerNode(context=ros.context, parameter_overrides=[
        P("n", 3), P("k", 2), P("checkpoint_dir", str(tmp_path / "ckpt")), P("target_node", "/policy_node"),
        *[P(k, v) for k, v in FAST.items()]]))
    sim = ros.add(SimNode(context=ros.context, parameter_overrides=[
        P("n", 3), P("seed", 0), P("starts", "train")]))
    ros.spin_until(lambda: trainer.promoted, timeout=120, what="a first checkpoint handed to policy_node")
    prefix, score, accepted, reason = trainer.promoted[0]
    assert accepted, reason
    assert os.path.exists(os.path.join(prefix, "policy.safetensors"))
    assert os.path.realpath(tmp_path / "ckpt" / "best") == os.path.realpath(prefix)
    # the running loop swaps at a step boundary and keeps going
    ros.spin_until(lambda: pol.policy_label == prefix, timeout=30, what="policy_node to run the checkpoint")
    steps = sim.counters["steps"]
    ros.spin_until(lambda: sim.counters["steps"] > steps + 20, timeout=30, what="steps under the new policy")
    assert sim.counters["commands_rejected"] == 0
    assert trainer.trainer.received >= trainer.trainer.warmup
    ros.spin_until(lambda: trainer.trainer.updates >= 40, timeout=30, what="the learner's statistics")
    assert trainer.trainer.error is None


def test_trainer_learns_from_a_bag_and_refuses_a_bad_one(ros, tmp_path):
    from era_controller.loop import record_nodes, run_loop

    bag = tmp_path / "bag"
    factory, _ = record_nodes(str(bag))
    run_loop(n=3, episodes=8, seed=1, starts="train", extra_nodes=factory, context=ros.context, timeout=60)
    not_a_bag = tmp_path / "not_a_bag"
    not_a_bag.mkdir()
    (not_a_bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 9}\n")
    trainer = ros.add(TrainerNode(context=ros.context, parameter_overrides=[
        P("n", 3), P("k", 2), P("checkpoint_dir", str(tmp_path / "ckpt")), P("target_node", ""),
        P("bags", [str(bag), str(not_a_bag)]), *[P(k, v) for k, v in FAST.items()]]))
    assert len(trainer.bag_errors) == 1 and str(not_a_bag) in trainer.bag_errors[0]
    assert trainer.trainer.received > 0
    ros.spin_until(lambda: trainer.promoted, timeout=120, what="a checkpoint learned from the bag")
    assert trainer.promoted[0][2] is None  # no target node: nothing handed over


def test_trainer_drops_malformed_transition_messages(ros, tmp_path):
    trainer = ros.add(TrainerNode(context=ros.context, parameter_overrides=[
        P("n", 3), P("checkpoint_dir", str(tmp_path / "ckpt")), P("target_node", "")]))
    node = ros.node("injector")
    pub = node.create_publisher(Transition, "/transitions", 10)
    ros.spin_until(lambda: pub.get_subscription_count() > 0, what="trainer to listen")
    bad = [Transition(observation=[0.0] * 5, next_observation=[0.0] * 5),
           Transition(observation=[float("inf")] * 9, next_observation=[0.0] * 9),
           Transition(observation=[0.0] * 9, next_observation=[0.0] * 9, action=99)]
    for m in bad:
        pub.publish(m)
    pub.publish(Transition(observation=[0.0] * 9, next_observation=[0.0] * 9, action=3))
    ros.spin_until(lambda: trainer.rejected_messages + trainer.trainer.received == 4, what="all judged")
    assert trainer.rejected_messages == 3 and trainer.trainer.received == 1


_SAVER = """
import sys, numpy as np, torch
torch.set_num_threads(1)
from era_controller.learning.agent import WolpertingerConfig
from era_controller.learning.online import OnlineTrainer
cfg = WolpertingerConfig(n=3, k=2, batch_size=8, eval_episodes=2, actor_hidden=(64, 64), critic_hidden=(64, 64))
tr = OnlineTrainer(cfg, sys.argv[1], warmup=8, save_every=1, updates_per_transition=1.0)
tr.best_score = float("-inf")
w = 9
tr.add(np.zeros((8, w)), np.arange(8), np.zeros(8), np.zeros((8, w)), np.zeros(8, bool))
tr.step(max_updates=1)
print("first", flush=True)
while True:                      # save (and promote) as fast as it can until killed
    tr.best_score = float("-inf")
    tr.agent.update(); tr.updates += 1
    tr.checkpoint()
"""


@pytest.mark.fault
def test_a_trainer_killed_while_saving_leaves_best_loadable(tmp_path):
    import random
    import signal
    import subprocess
    import sys
    import time

    rng = random.Random(0)
    for trial in range(4):
        d = tmp_path / f"trial{trial}"
        proc = subprocess.Popen([sys.executable, "-c", _SAVER, str(d)], stdout=subprocess.PIPE, text=True)
        try:
            assert proc.stdout.readline().strip() == "first"
            time.sleep(rng.uniform(0.05, 0.6))    # somewhere inside a save, most likely
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=30)
        best = d / "best"
        assert best.is_symlink()
        pol = load_policy(str(best), n=3)          # the last complete checkpoint loads
        assert 0 <= pol.act(np.zeros(9)) < 8


def test_one_trainer_learns_from_two_arms_in_two_namespaces(ros, tmp_path):
    for ns in ("arm0", "arm1"):
        ros.add(PolicyNode(namespace=ns, context=ros.context, parameter_overrides=[P("n", 3)]))
        ros.add(SimNode(namespace=ns, context=ros.context, parameter_overrides=[
            P("n", 3), P("seed", 1 if ns == "arm0" else 2), P("starts", "train")]))
    trainer = ros.add(TrainerNode(context=ros.context, parameter_overrides=[
        P("n", 3), P("k", 2), P("checkpoint_dir", str(tmp_path / "ckpt")), P("target_node", ""),
        P("namespaces", ["/arm0", "/arm1"]), *[P(k, v) for k, v in FAST.items()]]))
    seen = {"arm0": 0, "arm1": 0}
    node = ros.node("count")
    for ns in seen:
        node.create_subscription(Transition, f"/{ns}/transitions",
                                 lambda m, ns=ns: seen.__setitem__(ns, seen[ns] + 1), 1000)
    ros.spin_until(lambda: min(seen.values()) >= 200 and trainer.trainer.received >= 400,
                   timeout=60, what="transitions from both arms")
    ros.spin_for(0.5)
    # everything both arms published reached the one trainer
    assert trainer.trainer.received >= 0.9 * (seen["arm0"] + seen["arm1"])
    ros.spin_until(lambda: trainer.promoted, timeout=120, what="a checkpoint learned from both arms")


_ORPHANED = r"""
import os, signal, sys, time
import numpy as np
from era_controller.learning.agent import WolpertingerConfig
from era_controller.learning.online import ProcessTrainer
cfg = WolpertingerConfig(n=3, k=2, batch_size=8, eval_episodes=2, actor_hidden=(16, 16), critic_hidden=(16, 16))
tr = ProcessTrainer(cfg, sys.argv[1], warmup=10**9, save_every=10**9)
time.sleep(1.0)
os.kill(tr.learner_pid, signal.SIGKILL)   # the learner dies without a word
time.sleep(1.0)
w = 9
for _ in range(40):   # far more than a pipe holds: the queue's feeder thread blocks for good
    tr.add(np.zeros((500, w)), np.zeros(500, np.int64), np.zeros(500), np.zeros((500, w)), np.zeros(500, bool))
    tr.poll()
print("exiting", flush=True)
"""


@pytest.mark.fault
def test_a_process_whose_learner_died_with_data_queued_still_exits(tmp_path):
    """What hung pytest after its summary: a Queue's feeder thread blocked on a
    pipe to a dead learner, joined by multiprocessing at interpreter exit."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", _ORPHANED, str(tmp_path / "ck")], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0 and "exiting" in proc.stdout, proc.stderr[-2000:]
