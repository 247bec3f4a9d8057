"""policy_node: decides the clutches of one ERA arm.

    ros2 run era_controller policy_node --ros-args -p policy:=greedy
    ros2 param set /policy_node checkpoint runs/n5/best      # swap while running

Subscribes ``actuator_state`` (era_msgs/ActuatorState), publishes
``clutch_command`` (era_msgs/ClutchCommand: action, bits, policy name, and
the episode and step it answers), and ``/diagnostics`` at 1 Hz with the
decision latency (p50, p99, max, in microseconds), logged again at shutdown.

Parameters
----------
``policy``     ``greedy`` | ``pd`` | ``random`` | ``pretrained`` | ``checkpoint``
               (use the ``checkpoint`` parameter) | a checkpoint path
``checkpoint`` a checkpoint path; setting it swaps to that checkpoint
               (and ``policy`` reads ``checkpoint``); '' with ``policy`` a name
``k``          Wolpertinger neighbours for learned policies (0: the checkpoint's)
``fallback``   used when the policy raises at decision time (``greedy``)
``load_wait``  seconds the set-parameters answer waits for a load (0.05)
``load_timeout`` seconds a background load may take before it is abandoned (30)
``n``, ``params_file``  the actuator (read-only)
``rt_gc``, ``cpu_affinity``, ``sched_fifo``, ``blas_threads``  real-time options of the
               process (era_sim.rosutil.RtParameters; ``default``, '', 0, 1: one BLAS thread,
               as a decision beside other busy processes needs; 0: the library's own count)

Every change is validated by building the new policy (on a thread of its
own, below): one that fails to load, or was made for another n, is rejected
with the reason and the running policy keeps running. The swap takes effect
at the next decision. Loading never blocks the node for long: the load runs
on a thread of its own (it touches no ROS entity: a second thread publishing
beside the EventsExecutor deadlocks), and the set-parameters callback waits
for it at most ``load_wait``. A policy that loads within that is accepted at
once; one that takes longer is refused with "loading ... in the background",
keeps loading while the running policy goes on deciding and GetParameters is
answered, and when it has loaded and been checked the node sets the
parameters itself (they then read the new policy; a parameter never reads a
policy that is not running or about to run). A failed load is logged and
counted; one past ``load_timeout`` is abandoned; a change while a load is in
progress is refused as "in progress". Each with the reason.

A state that is not finite, or of the wrong length for n, gets no decision
from the policy: the node answers by holding the state's clutches (policy
``hold``) and says so in the log, so a lockstep loop is not stalled by it.
"""

from __future__ import annotations

import threading
import time
from math import isfinite
from collections import deque
from typing import Optional

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from era_msgs.msg import ActuatorState, ClutchCommand
from era_sim import cdr
from era_sim.layout import action_of_bools, bit_list, observation_layout
from era_sim.model import Outcome
from era_sim.params import check_spring_count
from era_sim.rosutil import (COMMAND_QOS, STATE_LISTENER_QOS, RtParameters, choice_descriptor, diagnostic_array,
                             handle_calls, spin_node_main)

from .policies import POLICY_REGISTRY, known_specs, load_policy


class PolicySpecError(ValueError):
    """A policy / checkpoint / k combination that cannot be used."""


# the start of the reason a set gets when its policy goes on loading in the
# background (trainer_node reads it as "pending", not "refused")
BACKGROUND_LOAD = "loading in the background"

_RUNNING = int(Outcome.RUNNING)     # read for every state: a plain int


def build_policy(policy: str, checkpoint: str, k: int, n: int, params_file: Optional[str],
                 task: str = "goal"):
    """Resolve the node's parameters to a policy object; raise PolicySpecError.
    ``task="track"``: a tracking controller (:mod:`era_controller.tracking`)."""
    spec = policy.strip()
    if task == "track":
        from .tracking import is_tracking_spec, load_tracking_controller, tracking_spec_problem
        if spec == "checkpoint":
            spec = checkpoint.strip()
        if not is_tracking_spec(spec):   # the caller names the parameter (fallback: ...)
            raise PolicySpecError(f"task track: {spec!r}: {tracking_spec_problem(spec, for_node=True)}")
        try:
            ctl = load_tracking_controller(spec, n=n, params_file=params_file)
        except Exception as exc:  # noqa: BLE001 - a refusal with its reason
            raise PolicySpecError(f"cannot load tracking controller {spec!r}: {exc}") from exc
        if ctl.plant_params is not ctl.params:
            raise PolicySpecError(f"{spec!r} drives another plant (the motor_only baseline's motor), not this "
                                  "arm's: run it with era energy")
        return ctl
    if spec == "checkpoint":
        if not checkpoint:
            raise PolicySpecError("policy is 'checkpoint' but the checkpoint parameter is empty")
        spec = checkpoint
    if not spec:
        raise PolicySpecError("policy is empty")
    kwargs = {}
    if spec.lower() not in POLICY_REGISTRY and k > 0:
        kwargs["k"] = int(k)
    try:
        pol = load_policy(spec, n=n, params_file=params_file, **kwargs)
    except Exception as exc:  # any load failure becomes a refusal with its reason
        raise PolicySpecError(f"cannot load policy {spec!r}: {exc}") from exc
    if pol.n != n:
        raise PolicySpecError(f"policy {spec!r} is for n={pol.n}, this arm has n={n}")
    return pol


class LatencyStats:
    """Decision latencies (s) of the last ``window`` decisions."""

    def __init__(self, window: int = 10000) -> None:
        self.samples: deque = deque(maxlen=window)
        self.count = 0

    def add(self, seconds: float) -> None:
        self.samples.append(seconds)
        self.count += 1

    def summary_us(self) -> dict:
        if not self.samples:
            return {"decisions": self.count, "p50_us": float("nan"), "p99_us": float("nan"),
                    "max_us": float("nan")}
        a = np.fromiter(self.samples, dtype=np.float64) * 1e6
        return {"decisions": self.count, "p50_us": round(float(np.percentile(a, 50)), 1),
                "p99_us": round(float(np.percentile(a, 99)), 1), "max_us": round(float(a.max()), 1)}


class PolicyNode(Node):
    """The controller node (see the module docstring)."""

    # loads still running after their set was refused for taking too long;
    # past this many, no new load starts (each may hold memory or a file)
    MAX_ABANDONED_LOADS = 2

    def __init__(self, node_name: str = "policy_node", *, strict: bool = False, **kwargs) -> None:
        """``strict``: a ``policy`` that does not load at start raises
        :class:`PolicySpecError` (for a command a user ran for that policy:
        ``closed_loop``, ``era run``) instead of running the fallback."""
        super().__init__(node_name, **kwargs)
        self.declare_parameter("n", 5, ParameterDescriptor(description="number of springs", read_only=True))
        self.declare_parameter("params_file", "", ParameterDescriptor(
            description="actuator YAML; empty: the packaged one", read_only=True))
        self.declare_parameter("policy", "greedy", choice_descriptor(
            "the running policy", known_specs() + ["checkpoint (the `checkpoint` parameter)"], read_only=False))
        self.declare_parameter("checkpoint", "", ParameterDescriptor(
            description="an artifact path; setting it swaps to it"))
        self.declare_parameter("k", 0, ParameterDescriptor(
            description="Wolpertinger neighbours (0: the checkpoint's)",
            integer_range=[IntegerRange(from_value=0, to_value=1 << 16, step=1)]))
        self.declare_parameter("fallback", "greedy", choice_descriptor(
            "policy used when the main one fails at decision time", known_specs(), read_only=False))
        # 0.05 s: the loop kept 0.79 of its rate through loads of the n = 12
        # network, against 0.40 at 0.25 s (benchmarks/bench_swap.py)
        self.declare_parameter("load_wait", 0.05, ParameterDescriptor(
            description="seconds a parameter change waits for its policy to load before the load goes on "
                        "in the background",
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=10.0, step=0.0)]))
        self.declare_parameter("load_timeout", 30.0, ParameterDescriptor(
            description="seconds a background policy load may take before it is abandoned",
            floating_point_range=[FloatingPointRange(from_value=0.01, to_value=3600.0, step=0.0)]))
        from .tracking import tracking_specs_text
        self.declare_parameter("task", "goal", choice_descriptor(
            "goal: the report's goal task; track: the tracking task (policies: "
            f"{tracking_specs_text(for_node=True)}; the command carries a motor torque)",
            ["goal", "track"]))
        self.n = check_spring_count(self.get_parameter("n").value)   # refused as n, before any policy loads
        self.task = self.get_parameter("task").value
        if self.task not in ("goal", "track"):
            raise ValueError(f"parameter task must be one of ['goal', 'track'], got {self.task!r}")
        self._layout = observation_layout(self.n)
        self.params_file = self.get_parameter("params_file").value or None
        self._torque_limit = 0.0
        if self.task == "track":
            from era_sim.layout import tracking_layout
            from era_sim.params import load_params
            tp = load_params(self.n, self.params_file)
            if tp.plant.tracking is None:
                raise ValueError(f"task track: {tp.source} has no tracking section")
            self._track_layout = tracking_layout(self.n, tp.plant.tracking.lookahead)
            self._torque_limit = tp.plant.motor.torque_limit
        self._spec = {name: self.get_parameter(name).value for name in ("policy", "checkpoint", "k", "fallback")}

        try:
            self.fallback = build_policy(self._spec["fallback"], "", 0, self.n, self.params_file, self.task)
        except PolicySpecError as exc:
            raise PolicySpecError(f"fallback: {exc}") from exc
        try:
            self.policy = build_policy(self._spec["policy"], self._spec["checkpoint"], self._spec["k"],
                                       self.n, self.params_file, self.task)
            self.policy_label = self._label_for(self._spec, self.policy)
        except PolicySpecError as exc:
            if strict:
                self.destroy_node()              # half made (destroy_node knows): nothing left in the context
                raise
            self.get_logger().error(f"{exc}; running the fallback {self._spec['fallback']!r} instead")
            self.policy = self.fallback
            self.policy_label = self._spec["fallback"]
        self.pending_swap = None  # (policy, label): swapped in at the next decision
        self.latency = LatencyStats()
        self.counters = {"decisions": 0, "held_invalid_state": 0, "malformed_states": 0,
                         "fallback_decisions": 0, "swaps": 0, "swaps_rejected": 0, "loads_timed_out": 0}
        self._loading: Optional[dict] = None  # the load in progress (see _start_load)
        self._completing: Optional[tuple] = None  # (fallback, policy) a finished load hands to the callback
        self._syncing = False  # the timer is setting `policy` to what already runs
        self._policy_param_stale = False  # `policy` should read "checkpoint" (see _accept)
        self._abandoned: list = []  # threads of loads given up on
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.create_timer(0.05, self._check_background_load)
        # actuator_state and clutch_command as bytes (era_sim.cdr), unless the
        # codec's check against rclpy fails
        problem = cdr.problem(self.n)
        self._fast = problem is None
        if problem is not None:
            self.get_logger().warning(f"fast CDR codec disabled ({problem}); using rclpy messages")
        # the goal task's commands (no motor torque), their bytes after the episode and step packed once
        self._packer = cdr.CommandPacker(self.n) if self._fast and self.task == "goal" else None
        self.pub_command = self.create_publisher(ClutchCommand, "clutch_command", COMMAND_QOS)
        self._send_command = handle_calls(self.pub_command)[0]   # the per-step publish (rosutil.handle_calls)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        if self._fast:
            self.create_subscription(ActuatorState, "actuator_state", self._on_state_bytes,
                                     STATE_LISTENER_QOS, raw=True)
        else:
            self.create_subscription(ActuatorState, "actuator_state",
                                     lambda m: self._on_state(cdr.view_of(m)), STATE_LISTENER_QOS)
        self.create_timer(1.0, self._publish_diagnostics)
        # last: `freeze` should freeze the policy and the node
        self.rt = RtParameters(self)
        self._constructed = True  # destroy_node's summary needs all of the above
        self.get_logger().info(f"policy {self.policy_label} for n={self.n}")

    @property
    def packed_messages(self) -> bool:
        """Whether actuator_state and clutch_command go as era_sim.cdr's bytes
        (else rclpy's typed messages: ERA_FAST_CDR=0, or its self-check failed)."""
        return self._fast

    # ------------------------------------------------------------------ decisions
    def _on_state_bytes(self, data: bytes) -> None:
        t0 = time.perf_counter()
        try:
            msg = cdr.decode_state(data, self.n)
        except cdr.CdrError as exc:
            self.counters["malformed_states"] += 1
            self.get_logger().error(f"malformed actuator_state dropped: {exc}", throttle_duration_sec=1.0)
            return
        self._on_state(msg, t0)

    def _on_state(self, msg: cdr.StateView, t0: Optional[float] = None) -> None:
        if t0 is None:
            t0 = time.perf_counter()
        if msg.outcome != _RUNNING:
            return  # terminal states need no answer
        if self.pending_swap is not None:
            self.policy, self.policy_label = self.pending_swap
            self.pending_swap = None
            self.counters["swaps"] += 1
            self.get_logger().info(f"swapped to policy {self.policy_label} at episode {msg.episode} "
                                   f"step {msg.step}")
        n = self.n
        clutches = list(msg.clutches)
        if len(msg.spring_displacement) != n or len(clutches) != n:
            self.get_logger().error(
                f"actuator_state for n={len(msg.spring_displacement)} springs, this controller is for "
                f"n={n}: ignored", throttle_duration_sec=1.0)
            self.counters["held_invalid_state"] += 1
            return
        motor = 0.0
        if self.task == "track":
            self._decide_tracking(msg, clutches, t0)
            return
        if msg.reference_ahead:   # only a tracking sim_node sends a reference ahead (the reverse: _decide_tracking)
            self.counters["held_invalid_state"] += 1
            self.get_logger().error(
                "actuator_state carries a reference trajectory (a sim_node with task:=track), this controller "
                "is for the goal task: holding (run policy_node with -p task:=track)", throttle_duration_sec=1.0)
            self._send(msg, action_of_bools(clutches), "hold", motor, t0)
            return
        obs = np.array(self._layout.values(clutches, msg.spring_displacement, msg.angle, msg.velocity, msg.goal),
                       dtype=np.float64)
        label = self.policy_label
        # the observation's numbers, checked as Python floats (a third of np.isfinite's cost)
        if not (isfinite(msg.angle) and isfinite(msg.velocity) and isfinite(msg.goal)
                and all(map(isfinite, msg.spring_displacement))):
            action = action_of_bools(clutches)
            label = "hold"
            self.counters["held_invalid_state"] += 1
            self.get_logger().warning(
                f"non-finite actuator_state at episode {msg.episode} step {msg.step}: holding clutches "
                f"{action:#x} instead of asking {self.policy_label}", throttle_duration_sec=1.0)
        else:
            try:
                action = int(self.policy.act(obs))
            except Exception as exc:  # the loop must go on: decide with the fallback
                action = int(self.fallback.act(obs))
                label = f"{self._spec['fallback']} (fallback)"
                self.counters["fallback_decisions"] += 1
                self.get_logger().error(f"policy {self.policy_label} failed ({exc}); used fallback",
                                        throttle_duration_sec=1.0)
        self._send(msg, action, label, motor, t0)

    def _decide_tracking(self, msg: cdr.StateView, clutches, t0: float) -> None:
        """task track: the tracking observation from the state (its reference and
        look-ahead), the controller's clutches and motor torque."""
        lay = self._track_layout
        ahead = list(msg.reference_ahead)
        label = self.policy_label
        motor = 0.0
        action = action_of_bools(clutches)
        if len(ahead) != lay.lookahead:
            self.counters["held_invalid_state"] += 1
            self.get_logger().error(f"actuator_state carries {len(ahead)} reference points ahead, this tracking "
                                    f"controller needs {lay.lookahead}: holding", throttle_duration_sec=1.0)
            label = "hold"
        else:
            obs = lay.build([float(c) for c in clutches], list(msg.spring_displacement), msg.angle, msg.velocity,
                            [[msg.reference] + ahead])[0]
            if not np.all(np.isfinite(obs)):
                self.counters["held_invalid_state"] += 1
                label = "hold"
            else:
                try:
                    action, frac = self.policy.act(obs)
                except Exception as exc:  # noqa: BLE001 - the loop goes on with the fallback
                    action, frac = self.fallback.act(obs)
                    label = f"{self._spec['fallback']} (fallback)"
                    self.counters["fallback_decisions"] += 1
                    self.get_logger().error(f"policy {self.policy_label} failed ({exc}); used fallback",
                                            throttle_duration_sec=1.0)
                motor = float(np.clip(frac, -1.0, 1.0)) * self._torque_limit
        self._send(msg, int(action), label, motor, t0)

    def _send(self, msg, action: int, label: str, motor: float, t0: float) -> None:
        packer = self._packer
        if packer is not None:
            self._send_command(packer.pack(msg.head, msg.episode, msg.step, action, label))
        elif self._fast:
            self._send_command(cdr.encode_command(msg.sec, msg.nanosec, msg.frame_id, msg.episode, msg.step,
                                                  action, bit_list(action, self.n), label, motor))
        else:
            cmd = ClutchCommand()
            cmd.header.stamp.sec, cmd.header.stamp.nanosec = msg.sec, msg.nanosec
            cmd.header.frame_id = msg.frame_id
            cmd.episode, cmd.step, cmd.action = msg.episode, msg.step, action
            cmd.clutches = bit_list(action, self.n)
            cmd.policy = label
            cmd.motor_torque = motor
            self.pub_command.publish(cmd)
        self.counters["decisions"] += 1
        self.latency.add(time.perf_counter() - t0)
        self.rt.gc.after_work()

    # ------------------------------------------------------------------ parameters
    def _on_set_parameters(self, params) -> SetParametersResult:
        rt = getattr(self, "rt", None)   # None while __init__ declares them
        reason = rt.check(params) if rt is not None else None
        if reason is not None:
            return SetParametersResult(successful=False, reason=reason)
        new = dict(self._spec)
        for prm in params:
            if prm.name in new:
                new[prm.name] = prm.value
        names = {prm.name for prm in params}
        if not names & {"policy", "checkpoint", "k", "fallback"}:
            if rt is not None:
                rt.apply(params)
            return SetParametersResult(successful=True)
        # A checkpoint set on its own means "run this checkpoint".
        if "checkpoint" in names and "policy" not in names and new["checkpoint"]:
            new["policy"] = "checkpoint"
        if self._completing is not None:  # a background load finished: its own set
            (fallback, pol), self._completing = self._completing, None
            return self._accept(names, new, fallback, pol, params)
        if self._syncing:  # `policy` catching up with an accepted checkpoint: nothing to load
            return SetParametersResult(successful=True)
        try:
            if names & {"policy", "checkpoint", "k"}:
                if new["policy"] == "checkpoint" and not new["checkpoint"] and "checkpoint" in names:
                    raise PolicySpecError("checkpoint cleared while policy is 'checkpoint': set policy too")
            what = new["checkpoint"] if new["policy"] == "checkpoint" else new["policy"]
            load = self._start_load(what, params, lambda: (
                build_policy(new["fallback"], "", 0, self.n, self.params_file, self.task)
                if "fallback" in names else None,
                build_policy(new["policy"], new["checkpoint"], new["k"], self.n, self.params_file, self.task)
                if names & {"policy", "checkpoint", "k"} else None))
            load["worker"].join(float(self.get_parameter("load_wait").value))
            if load["worker"].is_alive():
                return SetParametersResult(successful=False, reason=(
                    f"{BACKGROUND_LOAD}: {what!r} is still loading; the node sets the parameters itself once it "
                    "has loaded and been checked (or logs why not), and the running policy decides meanwhile"))
            self._loading = None
            fallback, pol = self._result(load)
        except PolicySpecError as exc:
            self.counters["swaps_rejected"] += 1
            self.get_logger().warning(f"parameter change rejected: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        return self._accept(names, new, fallback, pol, params)

    def _accept(self, names, new, fallback, pol, params) -> SetParametersResult:
        if names & set(RtParameters.NAMES):
            self.rt.apply(params)
        if "fallback" in names:
            self.fallback = fallback
        # a checkpoint set on its own: `policy` is made to read "checkpoint" too
        # (from the timer: a callback cannot set parameters)
        self._policy_param_stale = new["policy"] == "checkpoint" and "policy" not in names
        self._spec = new
        if names & {"policy", "checkpoint", "k"}:
            self.pending_swap = (pol, self._label_for(new, pol))
            self.get_logger().info(f"policy {self.pending_swap[1]} loaded; takes over at the next decision")
        return SetParametersResult(successful=True)

    @property
    def loading(self) -> Optional[str]:
        """What is being loaded in the background now (a spec or checkpoint), or None."""
        busy = self._loading
        return None if busy is None else busy["what"]

    def _start_load(self, what: str, params, build) -> dict:
        """``build()`` on a thread of its own (pure Python and torch: no ROS
        call); PolicySpecError if another load is in progress."""
        self._abandoned = [t for t in self._abandoned if t.is_alive()]
        if len(self._abandoned) >= self.MAX_ABANDONED_LOADS:
            raise PolicySpecError(f"{len(self._abandoned)} earlier loads that timed out are still running; "
                                  "no new load until they end")
        if self._loading is not None:
            busy = self._loading
            raise PolicySpecError(f"a load is in progress ({busy['what']!r}, for "
                                  f"{time.monotonic() - busy['started']:.1f} s); try again when it is done")
        load = {"what": what, "params": list(params), "started": time.monotonic(), "box": {}}

        def run():
            try:
                load["box"]["result"] = build()
            except BaseException as exc:  # noqa: BLE001 - handed to the node
                load["box"]["error"] = exc

        load["worker"] = threading.Thread(target=run, name=f"load {what}"[:60], daemon=True)
        try:
            load["worker"].start()
        except RuntimeError as exc:   # no thread to be had: refused, nothing left marked as loading
            raise PolicySpecError(f"cannot start loading {what!r}: {exc}") from exc
        self._loading = load
        return load

    @staticmethod
    def _result(load):
        box = load["box"]
        if "error" in box:
            if isinstance(box["error"], PolicySpecError):
                raise box["error"]
            raise PolicySpecError(f"loading {load['what']!r} failed: {box['error']}") from box["error"]
        return box["result"]

    def _check_background_load(self) -> None:
        """20 Hz: finish a background load (set the parameters), or give up on
        it; and make `policy` read "checkpoint" after a checkpoint set alone."""
        if self._policy_param_stale:
            self._policy_param_stale, self._syncing = False, True
            try:
                self.set_parameters([Parameter("policy", value="checkpoint")])
            finally:
                self._syncing = False
        load = self._loading
        if load is None or load["worker"].is_alive() and \
                time.monotonic() - load["started"] <= float(self.get_parameter("load_timeout").value):
            return
        self._loading = None
        if load["worker"].is_alive():
            self._abandoned.append(load["worker"])
            self.counters["loads_timed_out"] += 1
            self.counters["swaps_rejected"] += 1
            self.get_logger().error(f"loading {load['what']!r} took longer than load_timeout = "
                                    f"{self.get_parameter('load_timeout').value:g} s: abandoned; the running "
                                    f"policy {self.policy_label} goes on")
            return
        try:
            self._completing = self._result(load)
        except PolicySpecError as exc:
            self.counters["swaps_rejected"] += 1
            self.get_logger().error(f"background load refused: {exc}; the running policy "
                                    f"{self.policy_label} goes on")
            return
        try:   # atomically: one callback for the whole change, as it was asked
            result = self.set_parameters_atomically(load["params"])
        finally:
            self._completing = None
        if not result.successful:
            self.get_logger().error(f"setting the loaded {load['what']!r} failed: {result.reason}")

    @staticmethod
    def _label_for(spec: dict, pol) -> str:
        name = spec["policy"]
        if name == "checkpoint":
            return spec["checkpoint"]
        return getattr(pol, "name", name) if name.lower() in POLICY_REGISTRY else name

    # ------------------------------------------------------------------ diagnostics
    def latency_summary(self) -> dict:
        return self.latency.summary_us()

    def _publish_diagnostics(self) -> None:
        values = {"policy": self.policy_label, **self.latency_summary(), **self.counters, **self.rt.status()}
        self.pub_diag.publish(diagnostic_array(self, self.get_fully_qualified_name(), values))

    def destroy_node(self):
        if not getattr(self, "_constructed", False):  # __init__ refused its parameters
            return super().destroy_node()
        s = self.latency_summary()
        timed = (f", latency p50 {s['p50_us']} us, p99 {s['p99_us']} us, max {s['max_us']} us"
                 if s["decisions"] else "")                  # no decision: no latency to give (not "nan us")
        self.get_logger().info(f"policy {self.policy_label}: {s['decisions']} decisions{timed}")
        self.rt.release()
        return super().destroy_node()


def main(args=None) -> int:
    return spin_node_main(PolicyNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
