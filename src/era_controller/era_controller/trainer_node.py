"""trainer_node: learns from live transitions and recorded bags, and hands the loop better policies.

    ros2 run era_controller trainer_node --ros-args -p n:=5 -p namespaces:="['arm0','arm1']"

Subscribes ``<ns>/transitions`` for every namespace in ``namespaces`` (''
is the node's own namespace), reads the bags in ``bags`` at start, and
trains a Wolpertinger agent in the background
(:class:`era_controller.learning.online.ProcessTrainer`: a learner process
rather than a thread, since a thread beside a busy executor is starved of
the GIL): the executor only checks and queues messages, so it is never
blocked by learning. Every
``save_every`` updates it writes a checkpoint directory
``<checkpoint_dir>/update_<N>/`` (temp files, then rename), evaluates it on
fixed report starts, and when it beats the best so far points the
``<checkpoint_dir>/best`` symlink at it (one atomic rename) and sets
``target_node``'s ``checkpoint`` parameter to it (through its parameter service), so a running
policy_node swaps to it between two decisions.

Parameters: ``n`` (5), ``k`` (3), ``neighbours`` (integer), ``batch_size``
(64), ``warmup`` (1000 transitions), ``save_every`` (2000 updates),
``updates_per_transition`` (1.0), ``eval_episodes`` (100), ``seed`` (0),
``checkpoint_dir`` (``trainer_checkpoints``), ``target_node``
(``/policy_node``; '' for none), ``bags`` ([]), ``namespaces`` ([''])
-- all read-only except ``target_node``. A transition of the wrong width,
non-finite, or with an action out of range is counted and dropped; a bag
that cannot be read is refused at start with the reason (logged) and the
node learns from the rest.
"""

from __future__ import annotations

import queue
from typing import Optional

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node

from era_msgs.msg import Transition
from era_sim.params import check_spring_count
from era_sim.rosutil import STREAM_QOS, diagnostic_array, spin_node_main

from .learning.agent import WolpertingerConfig
from .learning.online import ProcessTrainer, TransitionError, transitions_from_bags
from .policy_node import BACKGROUND_LOAD


def _ro(description: str) -> ParameterDescriptor:
    return ParameterDescriptor(description=description, read_only=True)


class TrainerNode(Node):
    """The learner node (see the module docstring)."""

    def __init__(self, node_name: str = "trainer_node", **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        d = self.declare_parameter
        d("n", 5, _ro("number of springs"))
        d("k", 3, _ro("Wolpertinger neighbours"))
        d("neighbours", "integer", _ro("integer | hamming | torque"))
        d("batch_size", 64, _ro("gradient batch size"))
        d("warmup", 1000, _ro("transitions before the first update"))
        d("save_every", 2000, _ro("updates between checkpoints"))
        d("updates_per_transition", 1.0, _ro("gradient updates per received transition"))
        d("eval_episodes", 100, _ro("report starts each checkpoint is evaluated on"))
        d("seed", 0, _ro("seed of the networks and the replay sampling"))
        d("checkpoint_dir", "trainer_checkpoints", _ro("where checkpoints are written"))
        d("target_node", "/policy_node", ParameterDescriptor(
            description="policy node whose checkpoint parameter is set on improvement ('' none)"))
        d("bags", [""], _ro("bags (or folders of bags) to learn from at start"))
        d("namespaces", [""], _ro("arm namespaces whose transitions are consumed"))
        g = lambda name: self.get_parameter(name).value  # noqa: E731
        self.n = check_spring_count(g("n"))  # refused here, not by the learner process later
        config = WolpertingerConfig(n=self.n, k=int(g("k")), neighbours=g("neighbours"),
                                    batch_size=int(g("batch_size")), seed=int(g("seed")),
                                    eval_episodes=int(g("eval_episodes")),
                                    replay_size=max(100_000, int(g("warmup"))))
        self.target_node = g("target_node")
        self._promotions: "queue.Queue[tuple]" = queue.Queue()
        self.promoted: list = []          # (checkpoint, score, accepted, reason)
        self._retry: Optional[tuple] = None  # (checkpoint, score) refused as "in progress": the newest, retried
        self.trainer = ProcessTrainer(config, g("checkpoint_dir"), warmup=int(g("warmup")),
                                     save_every=int(g("save_every")),
                                     updates_per_transition=float(g("updates_per_transition")),
                                     on_better=lambda prefix, ev: self._promotions.put((prefix, ev)))
        self.rejected_messages = 0
        self.bag_errors: list = []
        for bag in [b for b in g("bags") if b]:
            try:
                t = transitions_from_bags([bag], self.n)
            except (ValueError, OSError) as exc:
                self.bag_errors.append(f"{bag}: {exc}")
                self.get_logger().error(f"bag refused: {bag}: {exc}")
                continue
            self.trainer.add(t["obs"], t["action"], t["reward"], t["next_obs"], t["terminated"])
            self.get_logger().info(f"loaded {len(t['action'])} transitions from {bag}")
        namespaces = list(g("namespaces")) or [""]
        for ns in namespaces:
            topic = f"{ns.rstrip('/')}/transitions" if ns else "transitions"
            self.create_subscription(Transition, topic, self._on_transition, STREAM_QOS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_timer(0.2, self._promote)
        self.create_timer(1.0, self._publish_diagnostics)
        self._param_client = None  # (target node name, AsyncParameterClient)
        self.get_logger().info(f"training n={self.n} k={config.k} on {', '.join(repr(t) for t in namespaces)} "
                               f"-> {self.trainer.dir}")

    # ------------------------------------------------------------------ input
    def _on_transition(self, msg: Transition) -> None:
        try:
            self.trainer.add(np.asarray(msg.observation)[None, :], np.array([msg.action]),
                             np.array([msg.reward]), np.asarray(msg.next_observation)[None, :],
                             np.array([msg.terminated]))
        except TransitionError as exc:
            self.rejected_messages += 1
            self.get_logger().warning(f"transition dropped: {exc}", throttle_duration_sec=2.0)

    # ------------------------------------------------------------------ promotion
    def _promote(self) -> None:
        self.trainer.poll()  # ship queued transitions to the learner, collect its news
        if self.trainer.error is not None:
            self.get_logger().error(f"training stopped: {self.trainer.error!r}", throttle_duration_sec=10.0)
        if self._retry is not None:   # refused while the target was loading: offer it again
            (prefix, score), self._retry = self._retry, None
            self._set_target_checkpoint(prefix, score)
        while True:
            try:
                prefix, ev = self._promotions.get_nowait()
            except queue.Empty:
                return
            self.get_logger().info(f"new best checkpoint {prefix}: {ev['mean_return']:.3f} on "
                                   f"{ev['episodes']} report starts")
            if not self.target_node:
                self.promoted.append((prefix, ev["mean_return"], None, "no target node"))
                continue
            self._set_target_checkpoint(prefix, ev["mean_return"])

    def _set_target_checkpoint(self, prefix: str, score: float) -> None:
        from rclpy.parameter import Parameter
        from rclpy.parameter_client import AsyncParameterClient

        if self._param_client is None or self._param_client[0] != self.target_node:
            self._param_client = (self.target_node, AsyncParameterClient(self, self.target_node))
        client = self._param_client[1]
        if not client.services_are_ready():
            self.promoted.append((prefix, score, False, f"{self.target_node} not available"))
            self.get_logger().warning(f"{self.target_node} is not available; checkpoint not handed over")
            return
        future = client.set_parameters([Parameter("checkpoint", value=prefix)])

        def done(fut):
            try:
                result = fut.result().results[0]
                ok, reason = bool(result.successful), result.reason
            except Exception as exc:  # noqa: BLE001 - report, never crash the node
                ok, reason = False, repr(exc)
            self.promoted.append((prefix, score, ok, reason))
            if ok:
                self.get_logger().info(f"{self.target_node} now runs {prefix}")
            elif reason.startswith(BACKGROUND_LOAD):
                self.get_logger().info(f"{self.target_node} is loading {prefix}; it takes over once loaded")
            elif "in progress" in reason:   # it is loading an older one: offer this again next tick
                self._retry = (prefix, score)
            else:
                self.get_logger().warning(f"{self.target_node} refused {prefix}: {reason}")
        future.add_done_callback(done)

    # ------------------------------------------------------------------ parameters
    def _on_set_parameters(self, params) -> SetParametersResult:
        for prm in params:
            if prm.name == "target_node":
                if not isinstance(prm.value, str):
                    return SetParametersResult(successful=False, reason="target_node must be a node name")
                self.target_node = prm.value
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ diagnostics
    def stats(self) -> dict:
        return {**self.trainer.stats(), "rejected_messages": self.rejected_messages,
                "bag_errors": len(self.bag_errors), "promoted": len(self.promoted)}

    def _publish_diagnostics(self) -> None:
        self.pub_diag.publish(diagnostic_array(self, self.get_fully_qualified_name(), self.stats()))

    def destroy_node(self):
        if not hasattr(self, "trainer"):  # __init__ refused its parameters
            return super().destroy_node()
        self.trainer.stop()
        self.get_logger().info("trainer_node: " + ", ".join(f"{k}={v}" for k, v in self.stats().items()))
        return super().destroy_node()


def main(args=None) -> int:
    return spin_node_main(TrainerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
