"""sim_node: the simulated ERA arm on a ROS 2 graph.

    ros2 run era_sim sim_node --ros-args -p n:=5 -p mode:=lockstep

A thin adapter over :class:`era_sim.session.ArmSession`.

Topics (all relative, so a namespace gives one arm per namespace):

=================  ===============================  =====================================
name               type                             when
=================  ===============================  =====================================
``joint_states``   sensor_msgs/JointState           every state, while subscribed (position,
                                                    velocity, effort = net torque)
``actuator_state`` era_msgs/ActuatorState           every state; latched (transient local)
``transitions``    era_msgs/Transition              after every step, once a subscriber has
                                                    matched (none lost after that)
``episodes``       era_msgs/EpisodeSummary          at every episode end
``clock``          rosgraph_msgs/Clock              lockstep: simulated time, every step, while
                                                    subscribed (/clock in the root namespace)
``markers``        visualization_msgs/MarkerArray   every state, while subscribed: the arm,
                                                    goal, springs (era_sim.markers; RViz
                                                    fixed frame ``era_base``)
``/diagnostics``   diagnostic_msgs/DiagnosticArray  1 Hz: counters; ``qos_mismatches``: the
                                                    endpoints on its topics whose QoS or type
                                                    cannot match (each warned of once)
``clutch_command`` era_msgs/ClutchCommand           subscribed (``motor_torque``: the tracking task)
``reference``      trajectory_msgs/JointTrajectory  subscribed, task:=track: positions of joint
                                                    ``era_joint`` (or the only joint) replace the
                                                    running reference from the trajectory's start
                                                    (header stamp, sim time; 0: now), sampled at
                                                    the control rate (linear between points)
``reset_episode``  era_msgs/srv/ResetEpisode        served
=================  ===============================  =====================================

Action ``follow_trajectory`` (era_msgs/action/FollowTrajectory), task:=track:
the goal's trajectory replaces the reference as one on ``reference`` does;
feedback after every step (the error, the RMS error and energy so far), the
result once its last step is reached (RMS error, energy, steps). One goal at a
time: a newer goal, a ``reference`` message or a reset ends the running one
(aborted: ``replaced``, ``episode_ended``); a goal the topic would refuse, or
one ending past the episode, is aborted at once with the reason (``refused:
...``), the episode untouched; a canceled goal holds the reference where it
stood (era_sim.follow keeps the books; docs/energy.md).

Parameters: ``n`` (5), ``params_file`` (''), ``mode`` (``lockstep`` |
``realtime``), ``control_rate`` (the YAML's, 20.0 Hz), ``seed`` (-1: none), ``episodes``
(0: forever), ``max_episode_steps`` (the YAML's, 100), ``command_timeout`` (0.5 s),
``starts`` (``train`` | ``report``), ``republish_period`` (1.0 s),
``exit_when_done`` (true), ``controller`` (''), ``wait_for_recorders`` (0; lockstep:
the first state waits for that many ``transitions`` subscribers, so a
recorder started first records from step 0), ``rt_trace`` (0: off; realtime:
record that many ticks for :meth:`SimNode.tick_trace`), and the real-time
options of era_sim.rosutil.RtParameters: ``rt_gc`` (``default``), ``cpu_affinity``
(''), ``sched_fifo`` (0), ``blas_threads`` (1; 0: the library's own
count), process-wide (docs/performance.md has what each does at 1 kHz).
``n``, ``params_file``, ``mode``, ``seed``, ``starts``,
``max_episode_steps``, ``controller``, ``wait_for_recorders`` and ``rt_trace`` are read-only once running.

Only the controller steers. Each command comes with its publisher's GID (the
subscription's MessageInfo), and ``controller`` says whose are obeyed: ''
(the default) the first publisher whose command is accepted, for as long
as it keeps commanding (a binding silent for longer than
``controller_timeout``, 1 s, or whose publisher has left the graph, is
released, so a restarted controller takes over);
a node name (``policy_node`` or ``/ns/policy_node``) only that node's
publishers; ``any`` anyone (no identity check: the fastest path). Commands of
any other publisher are counted (``commands_foreign``, ``refused_foreign`` on
``/diagnostics``, with the bound node as ``controller``) and ignored. This
tells well-behaved peers apart; it is not security against a hostile DDS
participant, which could forge a GID: that needs DDS Security (SROS2),
which the PyPI Fast DDS build does not have (docs/reliability.md).
Only rclpy's SingleThreadedExecutor delivers the MessageInfo, so the
``sim_node`` executable spins on it unless ``controller`` is ``any``; a SimNode
made in-process (``closed_loop``, tests) binds only when created with
``message_info=True`` and spun by that executor, and otherwise obeys anyone
and says so (``controller`` reads ``any (no message info)`` on ``/diagnostics``).

lockstep: exactly one control step per command that answers the current
(episode, step); others are dropped and counted. The pending state is
republished every ``republish_period`` while no command answers it, so a
late controller or a lost message cannot deadlock the loop.

realtime: a timer at ``control_rate`` applies the newest valid command of the
running episode; with none newer than ``command_timeout`` it holds the
current clutches, counts it, and warns at the first hold of an episode, at
most once a second (a log line costs several hundred microseconds: at 1 kHz
with 15-step episodes a warning per episode made ticks miss their deadline).
"""

from __future__ import annotations

import functools
import itertools
import math
import time
from collections import Counter, deque
from typing import Optional

import numpy as np

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.action import ActionServer, CancelResponse
from rclpy.logging import LoggingSeverity
from rclpy.node import Node
from rclpy.task import Future

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Point
from era_msgs.msg import ActuatorState, ClutchCommand, EpisodeSummary, Transition
from era_msgs.action import FollowTrajectory
from era_msgs.srv import ResetEpisode
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import Marker, MarkerArray

from . import cdr, markers, rt
from .follow import CANCELED, EPISODE_ENDED, MAX_TRAJECTORY_S, REFUSED, REPLACED, SUCCEEDED, FollowProgress
from .layout import action_of_bools
from .model import Outcome
from .params import LIMITS, load_params
from .rosutil import (CLOCK_QOS, COMMAND_QOS, JOINT_QOS, STATE_QOS, STREAM_QOS, GraphQosEvents, QosWatch,
                      RtParameters, choice_descriptor, diagnostic_array, handle_calls, spin_node_main)
from .plant import DISSIPATION_KEYS
from .session import STARTS, TASKS, ArmSession, CommandRejected

MODES = ("lockstep", "realtime")
ANYONE = "any"  # controller: obey every publisher
JOINT_NAME = "era_joint"


def _ro(description: str) -> ParameterDescriptor:
    return ParameterDescriptor(description=description, read_only=True)


class SimNode(GraphQosEvents, Node):
    """The ERA arm simulator node (see the module docstring). Endpoints whose
    QoS or type cannot match its own are warned of from the graph, two of its
    topics a second (rosutil.GraphQosEvents: rclpy's per-entity event handlers
    cost its executor's every spin)."""

    def __init__(self, node_name: str = "sim_node", message_info: bool = False, **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        p = self.declare_parameter
        p("n", 5, _ro("number of springs (a preset of params_file)"))
        p("params_file", "", _ro("actuator YAML; empty: the packaged era_params.yaml"))
        # the actuator first: its YAML gives the defaults of the rate and the episode length
        params = load_params(self.get_parameter("n").value, self.get_parameter("params_file").value or None)
        p("mode", "lockstep", choice_descriptor("lockstep: one step per command; realtime: a timer", MODES))
        p("control_rate", float(params.control_rate_hz), ParameterDescriptor(
            description="realtime control rate (Hz); lockstep: simulated time per step "
                        "(default: the actuator YAML's integration.control_rate_hz)",
            floating_point_range=[FloatingPointRange(from_value=LIMITS["control_rate_hz"][0],
                                                     to_value=LIMITS["control_rate_hz"][1])]))
        p("seed", -1, _ro("seed of the start draws; -1: none"))
        p("episodes", 0, ParameterDescriptor(
            description="episodes to run; 0: forever",
            integer_range=[IntegerRange(from_value=0, to_value=2**62, step=1)]))
        p("task", "goal", choice_descriptor(
            "goal: the report's goal task (lossless model); track: follow a reference with the plant's "
            "losses, motor and load (era_sim.track_env); read-only", TASKS))
        task = self.get_parameter("task").value
        track_steps = params.plant.tracking.episode_steps if params.plant.tracking is not None else 0
        p("max_episode_steps", int(track_steps if task == "track" and track_steps else params.max_episode_steps),
          _ro("control steps before an episode times out (default: the actuator YAML's, for the task)"))
        p("command_timeout", 0.5, ParameterDescriptor(
            description="realtime: hold the clutches when no command is newer than this (s)",
            floating_point_range=[FloatingPointRange(from_value=0.001, to_value=3600.0)]))
        p("starts", "train", choice_descriptor("train: the training distribution; report: the report's test starts",
                                               STARTS))
        p("republish_period", 1.0, ParameterDescriptor(
            description="lockstep: republish an unanswered state after this long (s)",
            floating_point_range=[FloatingPointRange(from_value=0.01, to_value=3600.0)]))
        p("exit_when_done", True, ParameterDescriptor(
            description="console script: exit once `episodes` have run"))
        p("controller_timeout", 1.0, ParameterDescriptor(
            description="controller '': release the binding after this long without a command from it (s)",
            floating_point_range=[FloatingPointRange(from_value=0.01, to_value=3600.0)]))
        p("controller", "", choice_descriptor(
            "whose clutch_command is obeyed: '' the first publisher to command, for as long as it keeps "
            "commanding; a node name; any: anyone", ["''", "a node name", ANYONE]))

        p("wait_for_recorders", 0, ParameterDescriptor(
            description="lockstep: send the first state only once this many subscribers listen on "
                        "`transitions` (a recorder or trainer started first then gets every step from step 0; "
                        "a reset_episode request starts at once); 0: start at once", read_only=True,
            integer_range=[IntegerRange(from_value=0, to_value=1000, step=1)]))
        p("rt_trace", 0, ParameterDescriptor(
            description="realtime: record this many of the newest ticks (start, end, scheduled time, CPU, "
                        "run-queue wait, command age), gc collections and other callbacks for tick_trace() "
                        "(benchmarks/bench_realtime.py); 0: off", read_only=True,
            integer_range=[IntegerRange(from_value=0, to_value=1_000_000, step=1)]))

        gp = self.get_parameter
        self.mode = gp("mode").value
        if self.mode not in MODES:
            raise ValueError(f"parameter mode must be one of {MODES}, got {self.mode!r}")
        starts = gp("starts").value
        if starts not in STARTS:
            raise ValueError(f"parameter starts must be one of {STARTS}, got {starts!r}")
        seed = gp("seed").value
        self.task = gp("task").value
        if self.task not in TASKS:
            raise ValueError(f"parameter task must be one of {TASKS}, got {self.task!r}")
        mes = gp("max_episode_steps").value
        self.session = ArmSession(
            params=params,   # the one read above: the YAML is parsed once
            seed=None if seed < 0 else seed, max_episode_steps=mes,
            starts=starts, episodes=gp("episodes").value, task=self.task)
        self.n = self.session.n
        self.control_rate = float(gp("control_rate").value)
        self.command_timeout = float(gp("command_timeout").value)
        self.republish_period = float(gp("republish_period").value)
        self.controller_timeout = float(gp("controller_timeout").value)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self.counters = {"steps": 0, "episodes": 0, "commands_accepted": 0, "commands_stale": 0,
                         "commands_rejected": 0, "commands_malformed": 0, "commands_foreign": 0,
                         "references_accepted": 0, "references_rejected": 0,
                         "goals_succeeded": 0, "goals_aborted": 0, "goals_canceled": 0, "goals_refused": 0,
                         "commands_held": 0, "states_republished": 0}
        self.controller = str(gp("controller").value).strip()
        self._bound: Optional[list] = None  # controller '': [gid, monotonic time of its last accepted command]
        self._allowed: frozenset = frozenset()  # controller a name: the GIDs of its publishers
        self._allowed_checked = -math.inf
        self.rejects: Counter = Counter()        # refused commands by reason (CommandRejected.REASONS, ...)
        self._rejects_logged: dict = {}
        self._last_reject = ("", "")
        # The per-step messages as bytes packed by era_sim.cdr (a third of
        # rclpy's typed cost), unless its check against rclpy fails.
        problem = cdr.problem(self.n)
        self._fast = problem is None
        # lockstep, the goal task: the commands already accepted once, known again by their bytes
        # (cdr.CommandMatcher; the tracking task's motor torques would rarely repeat)
        self._matcher = (cdr.CommandMatcher() if self._fast and self.mode == "lockstep" and self.task == "goal"
                         else None)
        self._state_head = b""        # the head of the last state sent (cdr.head), what a command repeats
        if problem is not None:
            self.get_logger().warning(f"fast CDR codec disabled ({problem}); using rclpy messages")
        self._policy = ""
        self._last_state_time = time.monotonic()
        # realtime: (received monotonic, action, policy, motor torque, step it answers)
        self._latest: Optional[tuple] = None
        self._warned_hold_episode = -1
        self._warned_hold_time = -math.inf
        self._warned_hold_count = 0
        self._sim_steps_total = 0
        self._last_tick: Optional[float] = None
        self._tick_intervals: deque = deque(maxlen=100_000)  # realtime timer periods (s)
        self._diag_ticks = 0  # steps at the last /diagnostics
        self._rt_next_due = None   # rt_trace: when the next realtime tick is due (monotonic ns)
        trace = int(gp("rt_trace").value)
        self._trace: Optional[rt.TickTrace] = rt.TickTrace(trace) if trace and self.mode == "realtime" else None

        self.pub_joint = self.create_publisher(JointState, "joint_states", JOINT_QOS)
        self.pub_state = self.create_publisher(ActuatorState, "actuator_state", STATE_QOS)
        self.pub_transition = self.create_publisher(Transition, "transitions", STREAM_QOS)
        self.pub_episode = self.create_publisher(EpisodeSummary, "episodes", STREAM_QOS)
        # relative like every other name: the root namespace's is /clock (what
        # use_sim_time nodes read); two namespaced arms publish /arm0/clock and
        # /arm1/clock, not two conflicting /clocks (remap `clock:=/clock` for one)
        self.pub_clock = self.create_publisher(Clock, "clock", CLOCK_QOS) if self.mode == "lockstep" else None
        self.pub_markers = self.create_publisher(MarkerArray, "markers", JOINT_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        # the per-step calls, on the publishers' handles (rosutil.handle_calls)
        self._send_state = handle_calls(self.pub_state)[0]
        self._joint_listeners = handle_calls(self.pub_joint)[1]
        self._marker_listeners = handle_calls(self.pub_markers)[1]
        self._transition_listeners = handle_calls(self.pub_transition)[1]
        self._clock_listeners = handle_calls(self.pub_clock)[1] if self.pub_clock is not None else None
        # binding needs each command's MessageInfo: only a SingleThreadedExecutor gives it
        self.binding = self.controller != ANYONE and message_info
        self.executor_kind = "single" if self.binding else None  # what spin_node_main spins it with
        if self.binding:
            self.create_subscription(ClutchCommand, "clutch_command", self._timed(self._on_identified_command, 2),
                                     COMMAND_QOS, raw=True)
        else:
            if self.controller != ANYONE:
                self.get_logger().info(f"controller {self.controller!r} not enforced: this SimNode gets no "
                                       "MessageInfo (message_info=False); commands of any publisher steer")
            self._subscribe_anyone()
        self.create_service(ResetEpisode, "reset_episode", self._on_reset)
        # follow_trajectory's running goal: [goal handle, FollowProgress, Future of (ending, detail)]
        self._goal: Optional[list] = None
        self._open_goals = 0                    # execute callbacks not yet returned (their results unsent)
        if self.task == "track":
            self.create_subscription(JointTrajectory, "reference", self._on_reference, 10)
            self._action = ActionServer(self, FollowTrajectory, "follow_trajectory",
                                        execute_callback=self._execute_follow,
                                        cancel_callback=self._on_cancel_follow)
        self._qos_watch = QosWatch(self, topics_per_check=2)    # each topic every ceil(topics / 2) s
        self.create_timer(1.0, self._timed(self._publish_diagnostics, 0))
        self._rt_timer = None
        if self.mode == "lockstep":
            self.create_timer(min(self.republish_period, 0.25), self._republish_if_waiting)
        else:
            self._rt_timer = self.create_timer(1.0 / self.control_rate, self._realtime_tick)

        self._wait_timer = None
        self.wait_for_recorders = int(gp("wait_for_recorders").value) if self.mode == "lockstep" else 0
        if self.wait_for_recorders:
            self.get_logger().info(f"waiting for {self.wait_for_recorders} transitions subscriber(s) before "
                                   "the first state")
            self._wait_timer = self.create_timer(0.01, self._start_once_recorded)
        else:
            self._start_episode(None, None)
        # last: `freeze` should freeze what the node has built
        self.rt = RtParameters(self)
        if self._trace is not None:
            self._trace.gc.watch_gc()
        self._constructed = True  # destroy_node's summary needs all of the above
        self.get_logger().info(
            f"ERA arm n={self.n} mode={self.mode} starts={starts} seed={seed} "
            f"episodes={self.session.episodes or 'forever'}")

    # ------------------------------------------------------------------ helpers
    def _timed(self, callback, arity: int):
        """``callback`` as is, or (rt_trace on) one that logs its time as an
        "other callback" of the tick trace; ``arity``: its argument count
        (rclpy reads a subscription's from its signature)."""
        trace = self._trace
        if trace is None:
            return callback
        log, clock = trace.other, time.monotonic_ns
        if arity == 0:
            def timed():
                t = clock()
                callback()
                log.add(t, clock(), 0)
        elif arity == 1:
            def timed(data):
                t = clock()
                callback(data)
                log.add(t, clock(), 1)
        else:
            def timed(data, info):
                t = clock()
                callback(data, info)
                log.add(t, clock(), 1)
        return timed

    @property
    def waiting_for_recorders(self) -> bool:
        """wait_for_recorders: the first state is still held for them."""
        return self._wait_timer is not None

    @property
    def packed_messages(self) -> bool:
        """Whether actuator_state, clutch_command and episodes go as era_sim.cdr's
        bytes (else rclpy's typed messages: ERA_FAST_CDR=0, or its self-check failed)."""
        return self._fast

    @property
    def done(self) -> bool:
        """Every episode has run and every follow_trajectory goal has its answer."""
        return self.session.done and self._open_goals == 0

    def _sim_time(self):
        """lockstep: simulated time (steps / control_rate); realtime: the node clock."""
        if self.mode == "lockstep":
            t = self._sim_steps_total / self.control_rate
            sec = int(t)
            return sec, int(round((t - sec) * 1e9))
        msg = self.get_clock().now().to_msg()
        return msg.sec, msg.nanosec

    def _stamp(self, header) -> None:
        header.stamp.sec, header.stamp.nanosec = self._sim_time()
        header.frame_id = JOINT_NAME

    def _publish_state(self, snap) -> None:
        # Always published (latched): a controller that joins later needs it.
        if self._fast:
            sec, nanosec = self._sim_time()
            self._state_head = head = cdr.head(sec, nanosec, JOINT_NAME)
            self._send_state(cdr.encode_state_after(
                head, snap.episode, snap.step, snap.angle, snap.velocity, snap.goal,
                snap.torque, snap.spring_displacement, snap.spring_force,
                snap.clutches, snap.reward, snap.outcome, snap.reference, snap.motor_torque,
                snap.electrical_energy, snap.dissipated_energy, snap.energy_residual, snap.reference_ahead))
        else:
            self.pub_state.publish(self._state_msg(snap))
        # The other streams are built only when someone listens.
        if self._joint_listeners():
            js = JointState()
            self._stamp(js.header)
            js.name = [JOINT_NAME]
            js.position = [snap.angle]
            js.velocity = [snap.velocity]
            js.effort = [snap.torque]
            self.pub_joint.publish(js)
        if self._marker_listeners():
            self.pub_markers.publish(self._marker_array(snap))
        self._last_state_time = time.monotonic()

    def _marker_array(self, snap) -> MarkerArray:
        sec, nanosec = self._sim_time()
        out = MarkerArray()
        specs = markers.arm_markers(self.session.params, action_of_bools(snap.clutches),
                                    snap.spring_displacement, snap.angle, snap.goal, snap.episode, snap.step,
                                    reference=snap.reference if self.task == "track" else None)
        for spec in specs:
            m = Marker()
            m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
            m.header.frame_id = markers.FRAME
            m.ns, m.id, m.type, m.action = spec.ns, spec.id, spec.type, Marker.ADD
            m.pose.position.x, m.pose.position.y, m.pose.position.z = spec.position
            m.pose.orientation.w = 1.0
            m.scale.x, m.scale.y, m.scale.z = spec.scale
            m.color.r, m.color.g, m.color.b, m.color.a = spec.rgba
            m.points = [Point(x=x, y=y, z=z) for x, y, z in spec.points]
            m.text = spec.text
            m.frame_locked = True
            out.markers.append(m)
        return out

    def _publish_clock(self) -> None:
        if self._clock_listeners is not None and self._clock_listeners():
            c = Clock()
            c.clock.sec, c.clock.nanosec = self._sim_time()
            self.pub_clock.publish(c)

    @staticmethod
    def _summary_floats(rec) -> list:
        """The float64 fields of the EpisodeSummary of ``rec``, by name, in ``cdr.SUMMARY_FLOATS`` order."""
        e = rec.energy
        motor, clutch = e.get("motor_electrical", 0.0), e.get("clutch_electrical", 0.0)
        fields = {"goal": rec.goal, "start_angle": rec.start_angle, "start_velocity": rec.start_velocity,
                  "rms_tracking_error": rec.rms_tracking_error, "electrical_energy": motor + clutch,
                  "motor_energy": motor, "clutch_energy": clutch, "load_work": e.get("load_work", 0.0),
                  "stored_change": rec.stored_change, "energy_residual": e.get("residual", 0.0),
                  **{f"dissipated_{k}": e.get(k, 0.0) for k in DISSIPATION_KEYS}}
        return [fields[k] for k in cdr.SUMMARY_FLOATS]

    def _publish_summary(self, rec) -> None:
        self.counters["episodes"] += 1
        sec, nanosec = self._sim_time()
        floats = self._summary_floats(rec)
        if self._fast:
            self.pub_episode.publish(cdr.encode_summary(sec, nanosec, JOINT_NAME, rec.episode, rec.steps,
                                                        rec.episode_return, rec.outcome, rec.policy, floats))
        else:
            msg = EpisodeSummary(episode=rec.episode, steps=rec.steps, episode_return=rec.episode_return,
                                 outcome=rec.outcome, policy=rec.policy,
                                 **dict(zip(cdr.SUMMARY_FLOATS, floats)))
            msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
            msg.header.frame_id = JOINT_NAME
            self.pub_episode.publish(msg)
        logger = self.get_logger()
        if logger.is_enabled_for(LoggingSeverity.DEBUG):    # the f-string costs more than the check
            logger.debug(f"episode {rec.episode}: {Outcome(rec.outcome).name} "
                         f"after {rec.steps} steps, return {rec.episode_return:.3f}")

    def _start_once_recorded(self) -> None:
        """wait_for_recorders: the first episode, once enough listen on transitions
        (or nothing, if a reset_episode request has started one already)."""
        if self.session.episode < 0 and self._transition_listeners() < self.wait_for_recorders:
            return
        self.destroy_timer(self._wait_timer)
        self._wait_timer = None
        if self.session.episode < 0:
            self._start_episode(None, None)

    def _start_episode(self, options, seed):
        """Start the next episode (unless all have run) and publish its state."""
        if self.session.done:
            return None
        snap = self.session.start(options, seed)
        self._latest = None
        self._publish_state(snap)
        return snap

    # ------------------------------------------------------------------ stepping
    def _apply(self, action: int, policy: str, motor_torque: float = 0.0) -> None:
        rec = self.session.apply(action, policy, motor_torque)
        self._sim_steps_total += 1
        self.counters["steps"] += 1
        self._publish_clock()
        t = rec.transition
        if self._transition_listeners():
            msg = Transition()
            self._stamp(msg.header)
            msg.episode = t.episode
            msg.step = t.step
            msg.observation = t.observation
            msg.action = t.action
            msg.reward = t.reward
            msg.next_observation = t.next_observation
            msg.terminated = t.terminated
            msg.truncated = t.truncated
            self.pub_transition.publish(msg)
        self._publish_state(rec.state)
        if self._goal is not None:
            self._follow_step(rec.state, rec.ended)
        if rec.ended is not None:
            self._publish_summary(rec.ended)
            self._start_episode(None, None)

    def _subscribe_anyone(self) -> None:
        """controller '*': the plain subscription, on the node's executor."""
        if self._fast:
            self.create_subscription(ClutchCommand, "clutch_command", self._timed(self._on_command_bytes, 1),
                                     COMMAND_QOS, raw=True)
        else:
            self.create_subscription(ClutchCommand, "clutch_command",
                                     lambda m: self._on_command(cdr.view_of(m)), COMMAND_QOS)

    def _command_publishers(self) -> list:
        """(fully qualified node name, GID bytes) of every clutch_command publisher."""
        topic = self.resolve_topic_name("clutch_command")
        return [(e.node_namespace.rstrip("/") + "/" + e.node_name, bytes(e.endpoint_gid))
                for e in self.get_publishers_info_by_topic(topic)]

    def _graph_due(self) -> bool:
        """True at most twice a second: when the graph may be asked again."""
        now = time.monotonic()
        if now - self._allowed_checked < 0.5:
            return False
        self._allowed_checked = now
        return True

    def _obeys(self, gid: Optional[bytes]) -> bool:
        """Whether a command from the publisher ``gid`` may steer (``controller``)."""
        if gid is None:   # no identity: never the bound controller
            return False
        if self.controller == "":
            bound = self._bound
            if bound is None or bound[0] == gid or time.monotonic() - bound[1] > self.controller_timeout:
                return True
            if self._graph_due() and all(g != bound[0] for _, g in self._command_publishers()):
                self._bound = None   # the bound publisher has left the graph: the next commander binds
                return True
            return False
        if gid in self._allowed:
            return True
        if not self._graph_due():
            return False
        name = self.controller
        self._allowed = frozenset(g for fq, g in self._command_publishers()
                                  if name == fq or name == fq.rsplit("/", 1)[-1])
        return gid in self._allowed

    @property
    def qos_mismatches(self) -> list:
        """The endpoints on this node's topics whose QoS or type cannot match
        its own, one line each, as its QosWatch found them last."""
        return self._qos_watch.mismatched

    def bound_controller(self) -> str:
        """The node whose commands steer now ('' if none yet; ``any`` for anyone)."""
        if not self.binding:
            return ANYONE if self.controller == ANYONE else "any (no message info)"
        if self.controller:
            return self.controller
        if self._bound is None:
            return ""
        return next((fq for fq, g in self._command_publishers() if g == self._bound[0]), "?")

    def _on_identified_command(self, data: bytes, info) -> None:
        pub = info.get("publisher_gid") if isinstance(info, dict) else None
        gid = bytes(pub["data"]) if isinstance(pub, dict) and pub.get("data") is not None else None
        if not self._obeys(gid):
            self.counters["commands_foreign"] += 1
            self.rejects["foreign"] += 1
            self._last_reject = ("?", "from a publisher that is not the bound controller")
            return
        if self._fast:
            accepted = self._on_command_bytes(data)
        elif not self._refuse_oversized(data):   # the typed path: junk is counted, not raised
            from rclpy.serialization import deserialize_message

            try:
                msg = deserialize_message(data, ClutchCommand)
            except Exception as exc:  # noqa: BLE001 - whatever rclpy raises for junk bytes
                self.counters["commands_malformed"] += 1
                self.rejects["malformed"] += 1
                self._last_reject = ("?", f"malformed: {exc}")
                return
            accepted = self._on_command(cdr.view_of(msg))
        else:
            accepted = False
        if accepted and self.controller == "":
            self._bound = [gid, time.monotonic()]

    def _refuse_oversized(self, data: bytes) -> bool:
        """Count and refuse a message too big to be a command, before a byte of it is decoded."""
        if len(data) <= cdr.MAX_COMMAND_BYTES:
            return False
        self.counters["commands_malformed"] += 1
        self.rejects["oversized"] += 1
        self._last_reject = ("?", f"oversized: {len(data)} bytes (at most {cdr.MAX_COMMAND_BYTES})")
        return True

    def _on_command_bytes(self, data: bytes) -> bool:
        if self._refuse_oversized(data):
            return False
        matcher = self._matcher
        if matcher is not None:
            # a command accepted before, for the state just sent (its head): its action, clutches and
            # motor torque were judged then (ArmSession.check_static), its episode and step are judged now
            known = matcher.match(data, self._state_head)
            if known is not None and self.session.expects(known[0], known[1]):
                self._accept(known[2], known[3], known[4], known[1])
                return True
        try:
            msg = cdr.decode_command(data)
        except cdr.CdrError as exc:
            self.counters["commands_malformed"] += 1
            self.rejects["malformed"] += 1
            self._last_reject = ("?", f"malformed: {exc}")
            return False
        accepted = self._on_command(msg)
        if accepted and matcher is not None:
            matcher.learn(data, msg)
        return accepted

    def _on_command(self, msg: cdr.CommandView) -> bool:
        """Judge one command and apply it if valid; whether it was accepted."""
        s = self.session
        try:
            if self.mode == "lockstep":
                s.check_command(msg.episode, msg.step, msg.action, msg.clutches, msg.motor_torque)
            else:
                # realtime: any command of the running episode that is not from the future
                s.check_command(s.episode, s.step_index, msg.action, msg.clutches, msg.motor_torque)
                if msg.episode != s.episode or msg.step > s.step_index:
                    raise CommandRejected("stale", f"stale command for episode {msg.episode} step {msg.step}; "
                                                   f"current is episode {s.episode} step {s.step_index}")
        except CommandRejected as exc:
            # counted, never logged one by one (a log call costs more than the
            # attack: see _log_rejects, once a second)
            if exc.reason in ("stale", "not_running"):
                self.counters["commands_stale"] += 1
            else:
                self.counters["commands_rejected"] += 1
                self._last_reject = (msg.policy, str(exc))
            self.rejects[exc.reason] += 1
            return False
        self._accept(msg.action, msg.policy, msg.motor_torque, msg.step)
        return True

    def _accept(self, action: int, policy: str, motor_torque: float, step: int) -> None:
        """A command judged valid: lockstep steps with it, realtime keeps it for the next tick."""
        self.counters["commands_accepted"] += 1
        self._policy = policy
        if self.mode == "lockstep":
            self._apply(action, policy, motor_torque)
        else:
            self._latest = (time.monotonic(), int(action), policy, float(motor_torque), int(step))

    def _realtime_tick(self) -> None:
        trace = self._trace
        if trace is not None:
            t0 = time.monotonic_ns()
            until = self._rt_timer.time_until_next_call()
            # this tick was due when the last one said the next would be; past a
            # missed period rcl skips ahead, so next_call - period would read too late
            due = self._rt_next_due if self._rt_next_due is not None else (
                t0 + (until or 0) - self._rt_timer.timer_period_ns)
            self._rt_next_due = t0 + (until or 0)
            c0 = time.thread_time_ns()
            rd = trace.run_delay.read()
        now = time.monotonic()
        if self._last_tick is not None:
            self._tick_intervals.append(now - self._last_tick)
        self._last_tick = now
        s = self.session
        if not s.running:
            return
        latest = self._latest
        if latest is not None and now - latest[0] <= self.command_timeout:
            _, action, policy, motor, step = latest
            held = 0
        else:
            action, policy, motor = s.clutch_mask, "hold", 0.0
            held = 1
            self.counters["commands_held"] += 1
            if self._warned_hold_episode != s.episode and now - self._warned_hold_time >= 1.0:
                self._warned_hold_episode = s.episode
                self._warned_hold_time = now
                held_since = self.counters["commands_held"] - self._warned_hold_count
                self._warned_hold_count = self.counters["commands_held"]
                self.get_logger().warning(
                    f"no clutch_command newer than {self.command_timeout:.3f} s: holding clutches "
                    f"{action:#x}, motor off (episode {s.episode}, step {s.step_index}; "
                    f"{held_since} held tick(s) since the last such warning)")
        if trace is not None:
            age = int((now - latest[0]) * 1e9) if latest is not None else -1
            lag = s.step_index - step if not held else -1
            episodes = self.counters["episodes"]
        self._apply(action, policy, motor)
        if trace is not None:
            trace.record(t0, time.monotonic_ns(), due,
                         time.thread_time_ns() - c0, rd, age, lag, held, int(self.counters["episodes"] != episodes))
        self.rt.gc.after_work()

    def _republish_if_waiting(self) -> None:
        if self.session.running and time.monotonic() - self._last_state_time >= self.republish_period:
            self.counters["states_republished"] += 1
            self._publish_state(self.session.state)

    # ------------------------------------------------------------------ service
    def _on_reset(self, request: ResetEpisode.Request, response: ResetEpisode.Response):
        s = self.session
        options = None
        if not request.randomize and self.task == "track":
            response.success = False
            response.message = ("rejected: task track draws its reference (randomize: true, seed); "
                                "send a trajectory on `reference` to set one")
            if s.running:
                response.state = self._state_msg(s.state)
            return response
        if not request.randomize:
            options = {"goal": request.goal, "angle": request.angle, "velocity": request.velocity,
                       "clutches": int(request.clutches)}
        seed = None if request.seed < 0 else int(request.seed)
        try:
            s.check_options(options)
        except ValueError as exc:
            response.success = False
            response.message = f"rejected: {exc}"
            self.get_logger().warning(f"reset_episode {response.message}")
            if s.running:
                response.state = self._state_msg(s.state)
            return response
        aborted = s.abort(self._policy)
        if aborted is not None:
            self._end_goal(EPISODE_ENDED, f"episode {aborted.episode} reset by reset_episode")
            self._publish_summary(aborted)
        if s.done:
            # The episode budget counts aborted episodes too; a reset asks for one more.
            s.episodes += 1
        snap = self._start_episode(options, seed)
        response.success = True
        response.message = (f"episode {snap.episode} started at angle={snap.angle:.6g} "
                            f"velocity={snap.velocity:.6g} goal={snap.goal:.6g}")
        response.state = self._state_msg(snap)
        return response

    def _state_msg(self, snap) -> ActuatorState:
        msg = ActuatorState()
        self._stamp(msg.header)
        msg.episode, msg.step = snap.episode, snap.step
        msg.angle, msg.velocity, msg.goal, msg.torque = snap.angle, snap.velocity, snap.goal, snap.torque
        msg.spring_displacement = snap.spring_displacement
        msg.spring_force = snap.spring_force
        msg.clutches = list(snap.clutches)
        msg.reward, msg.outcome = snap.reward, snap.outcome
        msg.reference, msg.motor_torque = snap.reference, snap.motor_torque
        msg.electrical_energy, msg.dissipated_energy = snap.electrical_energy, snap.dissipated_energy
        msg.energy_residual = snap.energy_residual
        msg.reference_ahead = list(snap.reference_ahead)
        return msg

    def _on_reference(self, msg: JointTrajectory) -> None:
        """A new reference trajectory (task:=track): sampled at the control rate from
        its start (header stamp in sim time, 0: now), it replaces the running one
        there. Refused with the reason logged and counted; the episode goes on."""
        try:
            angles, start = self._sample_trajectory(msg)
            first = self.session.replace_reference(angles, start)
        except ValueError as exc:
            self.counters["references_rejected"] += 1
            self._last_reject = ("reference", str(exc))
            self.get_logger().warning(f"reference refused: {exc}")
            return
        self.counters["references_accepted"] += 1
        self._end_goal(REPLACED, "a trajectory on the reference topic replaced it")
        self.get_logger().info(f"reference of {len(angles)} steps from step {first} (episode {self.session.episode})")
        if self.mode == "lockstep":
            self._publish_state(self.session.state)      # its look-ahead changed

    def _sample_trajectory(self, msg: JointTrajectory):
        names = list(msg.joint_names)
        if len(names) == 1:
            j = 0
        elif JOINT_NAME in names:
            j = names.index(JOINT_NAME)
        else:
            raise ValueError(f"joint_names {names[:8]} name neither one joint nor {JOINT_NAME!r}")
        if not msg.points or len(msg.points) > 100_000:
            raise ValueError(f"expected 1 to 100000 points, got {len(msg.points)}")
        t, q = [], []
        for i, pt in enumerate(msg.points):
            if len(pt.positions) != len(names):
                raise ValueError(f"point {i}: {len(pt.positions)} positions for {len(names)} joints")
            t.append(pt.time_from_start.sec + pt.time_from_start.nanosec * 1e-9)
            q.append(pt.positions[j])
        t, q = np.asarray(t), np.asarray(q, dtype=np.float64)
        if np.any(np.diff(t) <= 0) or t[0] < 0:
            raise ValueError("time_from_start must start at >= 0 and increase from point to point")
        if t[-1] > MAX_TRAJECTORY_S:
            raise ValueError(f"the trajectory lasts {t[-1]:.0f} s; at most {MAX_TRAJECTORY_S:g} s")
        rate = self.control_rate
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        now_step = self.session.step_index
        if stamp == 0:
            offset, start = 0.0, now_step
        else:
            sec, nanosec = self._sim_time()         # lockstep: simulated time; realtime: the clock
            now = sec + nanosec * 1e-9
            # the first control step at or after the stamp (never before now), and the
            # trajectory's own time there: step start + j samples it at offset + j / rate
            start = now_step + max(0, int(math.ceil((stamp - now) * rate - 1e-6)))
            offset = (now + (start - now_step) / rate) - stamp
        grid = np.arange(offset, t[-1] + 0.5 / rate, 1.0 / rate)
        if grid.size == 0:
            raise ValueError("the trajectory ended before now")
        return np.interp(grid, t, q), start

    # ------------------------------------------------------------------ action
    async def _execute_follow(self, goal_handle):
        """follow_trajectory: the goal's trajectory replaces the reference (as on
        the ``reference`` topic); answered once its last step's state is out,
        or when something ends it sooner (:meth:`_end_goal`)."""
        s = self.session
        try:
            if not s.running:
                raise ValueError("no episode is running (every episode has run)")
            angles, start = self._sample_trajectory(goal_handle.request.trajectory)
            last = start + len(angles) - 1
            if last > s.max_episode_steps:
                raise ValueError(f"the trajectory ends at step {last}, past the episode's last step "
                                 f"{s.max_episode_steps} (max_episode_steps): send a shorter one")
            first = s.replace_reference(angles, start)
        except ValueError as exc:
            self.counters["goals_refused"] += 1
            self._last_reject = ("follow_trajectory", str(exc))
            self.get_logger().warning(f"follow_trajectory refused: {exc}")
            goal_handle.abort()
            return self._follow_result(None, f"{REFUSED}: {exc}",
                                       s.state.outcome if s.running else int(Outcome.ABORTED))
        self._end_goal(REPLACED, "a newer follow_trajectory goal replaced it")
        prog = FollowProgress(episode=s.episode, first_step=first, last_step=first + len(angles) - 1)
        done = Future()
        self._goal = [goal_handle, prog, done]
        self._open_goals += 1
        try:
            self.get_logger().info(f"follow_trajectory: steps {prog.first_step}..{prog.last_step} "
                                   f"of episode {prog.episode}")
            self._follow_step(s.state, None)       # a trajectory starting now counts the state it starts at
            if self.mode == "lockstep":
                self._publish_state(s.state)       # its look-ahead changed
            ending, detail, outcome = await done
            if ending == SUCCEEDED:
                goal_handle.succeed()
                self.counters["goals_succeeded"] += 1
            elif ending == CANCELED:
                goal_handle.canceled()
                self.counters["goals_canceled"] += 1
            else:
                goal_handle.abort()
                self.counters["goals_aborted"] += 1
            return self._follow_result(prog, f"{ending}: {detail}", outcome)
        finally:
            self._open_goals -= 1

    @staticmethod
    def _follow_result(prog: Optional[FollowProgress], message: str, outcome: int):
        r = FollowTrajectory.Result(message=message, outcome=int(outcome))
        if prog is not None:
            r.rms_error, r.electrical_energy, r.dissipated_energy = prog.rms_error, prog.electrical, prog.dissipated
            r.steps = prog.steps
        return r

    def _follow_step(self, snap, ended) -> None:
        """A new state: the running goal's feedback, and its end once its last
        step is counted or its episode ended first."""
        goal_handle, prog, _ = self._goal
        if prog.count(snap):
            goal_handle.publish_feedback(FollowTrajectory.Feedback(
                step=snap.step, tracking_error=prog.last_error, rms_error=prog.rms_error,
                electrical_energy=prog.electrical, dissipated_energy=prog.dissipated))
            if prog.complete:
                self._end_goal(SUCCEEDED, f"{prog.steps} samples followed", snap.outcome)
                return
        if ended is not None:
            self._end_goal(EPISODE_ENDED, f"episode {ended.episode} ended ({Outcome(ended.outcome).name}) "
                           f"at step {ended.steps}, before the trajectory's last step {prog.last_step}",
                           ended.outcome)

    def _end_goal(self, ending: str, detail: str, outcome: Optional[int] = None) -> None:
        """End the running follow_trajectory goal (if any): its execute
        callback resumes and answers (``ending``: era_sim.follow.ENDINGS)."""
        if self._goal is None:
            return
        _, _, done = self._goal
        self._goal = None
        if outcome is None:
            outcome = self.session.state.outcome if self.session.running else int(Outcome.ABORTED)
        done.set_result((ending, detail, int(outcome)))

    def _on_cancel_follow(self, goal_handle) -> CancelResponse:
        """Cancel the running goal: the reference holds where it stands now."""
        if self._goal is None or self._goal[0] is not goal_handle:
            return CancelResponse.REJECT
        s = self.session
        if s.running:
            s.replace_reference([s.state.reference])
            if self.mode == "lockstep":
                self._publish_state(s.state)
        self._end_goal(CANCELED, f"canceled at step {s.step_index}; the reference holds there")
        return CancelResponse.ACCEPT

    def reset_tick_stats(self) -> None:
        """Forget the realtime timer periods measured so far (a new rate, a
        benchmark's warm-up)."""
        self._tick_intervals.clear()
        self._last_tick = None
        if self._trace is not None:
            self._trace.clear()

    def tick_trace(self) -> Optional[dict]:
        """rt_trace on: the recorded ticks, gc collections and other callbacks
        (era_sim.rt.TickTrace.arrays); else None."""
        return None if self._trace is None else self._trace.arrays()

    # ------------------------------------------------------------------ parameters
    def _on_set_parameters(self, params) -> SetParametersResult:
        reason = self.rt.check(params) if hasattr(self, "rt") else None
        if reason is not None:
            return SetParametersResult(successful=False, reason=reason)
        for prm in params:
            if prm.name == "control_rate":
                if not (isinstance(prm.value, float) and math.isfinite(prm.value) and prm.value > 0):
                    return SetParametersResult(successful=False,
                                               reason=f"control_rate must be a positive number, got {prm.value!r}")
            elif prm.name in ("command_timeout", "republish_period", "controller_timeout"):
                if not (isinstance(prm.value, float) and math.isfinite(prm.value) and prm.value > 0):
                    return SetParametersResult(successful=False,
                                               reason=f"{prm.name} must be a positive number, got {prm.value!r}")
            elif prm.name == "episodes":
                if not (isinstance(prm.value, int) and prm.value >= 0):
                    return SetParametersResult(successful=False,
                                               reason=f"episodes must be an integer >= 0, got {prm.value!r}")
        for prm in params:
            if prm.name == "control_rate":
                self.control_rate = float(prm.value)
                self.reset_tick_stats()
                if self._rt_timer is not None:
                    self._rt_timer.cancel()
                    self.destroy_timer(self._rt_timer)
                    self._rt_timer = self.create_timer(1.0 / self.control_rate, self._realtime_tick)
                    self._rt_next_due = None
            elif prm.name == "command_timeout":
                self.command_timeout = float(prm.value)
            elif prm.name == "republish_period":
                self.republish_period = float(prm.value)
            elif prm.name == "controller_timeout":
                self.controller_timeout = float(prm.value)
            elif prm.name == "episodes":
                self.session.episodes = int(prm.value)
                if not self.session.running and not self.session.done and self._wait_timer is None:
                    self._start_episode(None, None)
        if hasattr(self, "rt"):
            self.rt.apply(params)
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ diagnostics
    def period_stats(self, last: Optional[int] = None) -> dict:
        """realtime: timer period jitter |period - 1/rate| (p50, p99, max, in us)
        and missed deadlines (periods longer than ``rt.MISSED_FACTOR`` nominal), over the last
        100k ticks, or the ``last`` ones."""
        if not self._tick_intervals or last == 0:
            return {"ticks": 0}
        if last is None or last >= len(self._tick_intervals):
            iv = np.fromiter(self._tick_intervals, dtype=np.float64)
        else:
            iv = np.fromiter(itertools.islice(reversed(self._tick_intervals), last), dtype=np.float64)
        return rt.interval_stats(iv, 1.0 / self.control_rate)

    def _log_rejects(self) -> None:
        """One log line a second for the commands refused since the last one."""
        new = {k: v - self._rejects_logged.get(k, 0) for k, v in self.rejects.items()
               if v != self._rejects_logged.get(k, 0) and k not in ("stale", "not_running")}
        if new:
            who, text = self._last_reject
            self.get_logger().warning(
                f"refused {sum(new.values())} clutch_command(s) in the last second ("
                + ", ".join(f"{k} {v}" for k, v in sorted(new.items())) + f"); the last from {who or '?'}: {text}")
        self._rejects_logged = dict(self.rejects)

    def _publish_diagnostics(self) -> None:
        self._log_rejects()
        try:
            self._qos_watch.check()
        except Exception as exc:  # noqa: BLE001 - a warning's graph query must never stop the simulator
            self.get_logger().error(f"QoS check of the graph failed: {exc}", throttle_duration_sec=60.0)
        values = dict(self.counters)
        values.update({f"refused_{k}": v for k, v in sorted(self.rejects.items())})
        if self.mode == "realtime":
            # the ticks since the last report: all 100k took 1 to 3 ms here, a missed
            # deadline every second at 1 kHz (benchmarks/bench_realtime.py)
            ticks = self.counters["steps"]
            values.update(self.period_stats(last=ticks - self._diag_ticks))
            self._diag_ticks = ticks
        values.update(mode=self.mode, episode=self.session.episode, step=self.session.step_index,
                      waiting_for_recorders=self.waiting_for_recorders,
                      controller=self.bound_controller(), qos_mismatches=len(self.qos_mismatches),
                      **self.rt.status())
        self.pub_diag.publish(diagnostic_array(self, self.get_fully_qualified_name(), values))

    def wind_down(self) -> bool:
        """Before the node is closed (``spin_node_main``): end a running
        follow_trajectory goal (aborted, ``episode_ended``); True while a
        result is still to be sent (the caller spins until it is)."""
        if not getattr(self, "_constructed", False):
            return False
        self._end_goal(EPISODE_ENDED, "sim_node is shutting down")
        return self._open_goals > 0

    def destroy_node(self):
        if not getattr(self, "_constructed", False):  # __init__ refused its parameters
            return super().destroy_node()
        self.get_logger().info("sim_node counters: " + ", ".join(f"{k}={v}" for k, v in self.counters.items()))
        self.rt.release()
        if self._trace is not None:
            self._trace.gc.unwatch_gc()
            self._trace.run_delay.close()
        return super().destroy_node()


def main(args=None) -> int:
    # the executable binds its controller (a SingleThreadedExecutor: see the module docstring)
    return spin_node_main(functools.partial(SimNode, message_info=True), args,
                          until=lambda node: node.done and node.get_parameter("exit_when_done").value)


if __name__ == "__main__":
    raise SystemExit(main())
