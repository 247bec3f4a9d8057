"""Small pieces the ERA nodes share: QoS profiles, diagnostics, a main loop.

Imports rclpy: only nodes use this module, never the core.
"""

from __future__ import annotations

import functools
import os
import re
import signal
import sys
import time
from typing import Callable, Mapping, Optional

import rclpy
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSCompatibility, QoSProfile, ReliabilityPolicy,
                       qos_check_compatible)

# The latest arm state: reliable, and latched (transient local) so a
# controller or recorder that joins late still gets the state it must answer.
# Depth 1,000 (a second of full lockstep speed): a Python subscriber on a
# busy machine lost 6% of the states at depth 10, which the writer had
# already overwritten. A late recorder (transient local too) therefore gets up
# to the last 1,000 states; a controller (volatile) none.
STATE_DEPTH = 1000
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STATE_DEPTH,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
# joint_states as robot_state_publisher, RViz and Foxglove expect it: the
# default QoS (reliable, volatile, depth 10), not latched; a best-effort
# subscriber (sensor-data QoS) is compatible with it too.
JOINT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
# A controller only ever wants the newest state. Volatile, so that any
# publisher (a bag being played, a test, `ros2 topic pub`) is compatible;
# a late controller still gets the pending state, which sim_node republishes.
STATE_LISTENER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                                reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.VOLATILE)
# Data streams that learners and recorders must not lose (transitions,
# episodes): reliable with a deep queue. The depth is how far a listener
# (a recorder starved of CPU) may fall behind before the oldest samples are
# overwritten: a 10-minute soak beside other jobs lost 436 transitions at
# depth 1,000 (benchmarks/soak.py); 100,000 is a minute or more of full
# lockstep speed.
STREAM_DEPTH = 100_000
STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STREAM_DEPTH,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
# Commands: a deep queue, because every publisher on the topic shares it. At
# depth 10 a flood of bad commands (10,000/s from another process) evicted the
# controller's before sim_node read them, and the lockstep loop fell to 1% of
# its rate waiting for its republish; at 1,000 it keeps its rate
# (benchmarks/bench_flood.py).
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)


def choice_descriptor(description: str, choices, read_only: bool = True):
    """A string parameter's descriptor whose allowed values ``ros2 param
    describe`` shows (as its constraints)."""
    from rcl_interfaces.msg import ParameterDescriptor

    return ParameterDescriptor(description=description, read_only=read_only,
                               additional_constraints="one of: " + ", ".join(choices))


def diagnostic_array(node, name: str, values: Mapping[str, object], message: str = "ok",
                     level: int = 0):
    """A diagnostic_msgs/DiagnosticArray with one status of key/value pairs."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    status = DiagnosticStatus(level=bytes([level]), name=name, message=message,
                              hardware_id=node.get_fully_qualified_name())
    status.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
    arr = DiagnosticArray(status=[status])
    arr.header.stamp = node.get_clock().now().to_msg()
    return arr


def handle_calls(publisher) -> tuple:
    """``(publish_raw, subscription_count)``: the two per-step calls of
    ``publisher``, bound to its rclpy handle (``Publisher.handle``), for a
    node's own per-step path (bytes it packs itself, the count it checks
    before building a stream nobody reads).

    ``Publisher.publish`` and ``Publisher.get_subscription_count`` wrap the
    same calls in a type dispatch and a ``with handle`` use count that
    defers a destruction from another thread; here that is 0.8 us of a
    2.45 us publish and 0.54 us of a 0.67 us count (a one-off timing). The
    ERA nodes call them only from their executor's thread and destroy their
    publishers only after it stops spinning; on a destroyed publisher both
    raise rcl's ``RCLError`` (tests/test_rosutil.py), where the wrappers
    raise ``InvalidHandle``: an error either way, never a crash.
    """
    h = publisher.handle
    return h.publish_raw, h.get_subscription_count


def type_name(msg_type) -> str:
    """``pkg/msg/Name`` (or ``pkg/srv/...``) of a generated message class, as the ROS graph names it."""
    pkg, kind = msg_type.__module__.split(".")[:2]
    return f"{pkg}/{kind}/{msg_type.__name__}"


class GraphQosEvents:
    """A Node mixin: its publishers and subscriptions are made without rclpy's
    default QoS-event handlers (an incompatible QoS or type on the other end
    logged as it is discovered), and :class:`QosWatch` reports the same
    mismatches from the ROS graph instead, when its owner asks (sim_node: two
    of its topics each second, with /diagnostics).

    Why: each default handler is a Python Waitable that rclpy's
    SingleThreadedExecutor (the one that gives a subscription its MessageInfo:
    sim_node binding its controller) adds to and tests in a new wait set on
    every spin. With 8 publishers and 1 subscription that was 18 handlers: a
    ``spin_once`` with nothing ready took 212 to 221 us with them and 132 to
    134 us without (``python benchmarks/bench_loop.py`` prints both), once per
    lockstep step. An explicit ``event_callbacks`` is kept as given. The
    trade-off: a mismatch is reported when the watch next looks at its topic,
    not the moment DDS discovers it.
    """

    def create_publisher(self, msg_type, topic, qos_profile, *, event_callbacks=None, **kwargs):
        if event_callbacks is None:
            event_callbacks = PublisherEventCallbacks(use_default_callbacks=False)
        return super().create_publisher(msg_type, topic, qos_profile, event_callbacks=event_callbacks, **kwargs)

    def create_subscription(self, msg_type, topic, callback, qos_profile, *, event_callbacks=None, **kwargs):
        if event_callbacks is None:
            event_callbacks = SubscriptionEventCallbacks(use_default_callbacks=False)
        return super().create_subscription(msg_type, topic, callback, qos_profile, event_callbacks=event_callbacks,
                                           **kwargs)


#: rmw's name for an endpoint whose node the graph does not know (yet, or a DDS participant outside ROS)
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"


class QosWatch:
    """What rclpy's default QoS-event handlers say, from the ROS graph: each
    endpoint on one of ``node``'s topics that cannot talk to it (a QoS that
    ``rclpy.qos.qos_check_compatible`` calls incompatible, or another message
    type), warned of once, at the first :meth:`check` that looks at its topic
    (and once more when the graph learns the name of a node it could not
    name then).

    Each check looks at ``topics_per_check`` of the node's topics in turn (all
    when None): a topic's two graph queries cost 20 to 60 us here, and a
    1 kHz node cannot spend a millisecond on them at once. Each other end is
    judged against the node's first end of the same role on the topic (the
    ERA nodes have one).
    """

    def __init__(self, node, topics_per_check: Optional[int] = None) -> None:
        if topics_per_check is not None and (type(topics_per_check) is not int or topics_per_check < 1):
            raise ValueError(f"QosWatch: topics_per_check must be a positive int or None, not {topics_per_check!r}")
        self._node = node
        self._per_check = topics_per_check
        self._next = 0
        # (role, topic) -> its last look: ({endpoint GID: whether the graph named its node}, mismatch lines)
        self._looks: dict = {}

    @property
    def mismatched(self) -> list:
        """Every mismatch found at each topic's last look, one line each."""
        return [line for _, lines in self._looks.values() for line in lines]

    def _ends(self) -> list:
        """(role of the other end, topic, message type) of each of the node's topics, in a fixed order."""
        node = self._node
        return sorted({("subscription", e.topic_name, type_name(e.msg_type)) for e in list(node.publishers)}
                      | {("publisher", e.topic_name, type_name(e.msg_type)) for e in list(node.subscriptions)})

    def check(self) -> list:
        """Look at the next topics in the graph; warn of each mismatch not seen before, and return those warnings."""
        ends = self._ends()
        for gone in set(self._looks) - {(role, topic) for role, topic, _ in ends}:
            del self._looks[gone]           # an end of the node's destroyed: forgotten
        if not ends:
            return []
        count = len(ends) if self._per_check is None else min(self._per_check, len(ends))
        first, self._next = self._next % len(ends), (self._next + count) % len(ends)
        new = []
        for role, topic, kind in (ends + ends)[first:first + count]:
            new += self._look(role, topic, kind)
        return new

    def _look(self, role: str, topic: str, kind: str) -> list:
        node = self._node
        pubs, subs = node.get_publishers_info_by_topic, node.get_subscriptions_info_by_topic
        mine, others = (pubs, subs) if role == "subscription" else (subs, pubs)
        # this node's own end as the graph has it: each QoS policy read the
        # same way as the other end's (a profile as created reads "no
        # deadline" another way, which the check takes for a deadline)
        own = [i for i in mine(topic) if i.node_name == node.get_name() and i.node_namespace == node.get_namespace()]
        if not own:            # not in the graph yet: its next look
            self._looks.pop((role, topic), None)
            return []
        before = self._looks.get((role, topic), ({}, []))[0]
        seen, found, new = {}, [], []
        for info in others(topic):
            gid, named = bytes(info.endpoint_gid), info.node_name != UNKNOWN_NODE
            seen[gid] = named
            who = (f"{info.node_namespace.rstrip('/')}/{info.node_name}" if named
                   else "of a node the graph does not name (yet)")
            if info.topic_type != kind:
                line = (f"{role} {who} on '{topic}' has type {info.topic_type}, this node's {kind}: "
                        "no messages pass between them")
            else:
                pub_qos, sub_qos = ((own[0].qos_profile, info.qos_profile) if role == "subscription"
                                    else (info.qos_profile, own[0].qos_profile))
                compatible, reason = qos_check_compatible(pub_qos, sub_qos)
                if compatible != QoSCompatibility.ERROR:
                    continue
                line = (f"{role} {who} on '{topic}' has a QoS incompatible with this node's "
                        f"({reason.strip().rstrip(';')}): no messages pass between them")
            found.append(line)
            if gid not in before or (named and not before[gid]):
                new.append(line)
                node.get_logger().warning(line)
        self._looks[(role, topic)] = (seen, found)
        return new


def make_executor(context=None, kind: Optional[str] = None):
    """The EventsExecutor (about 7x the round trips of SingleThreadedExecutor
    here), or rclpy's SingleThreadedExecutor for ``kind="single"`` or
    ``ERA_EXECUTOR=single``. Only the SingleThreadedExecutor can call a
    subscription callback with its MessageInfo (rclpy 9.1.2's EventsExecutor
    raises ``SystemError: null argument to internal routine``), and neither
    may be driven from a second Python thread beside the EventsExecutor (a
    publish or ``create_task`` from one deadlocked here, a GIL lock inversion
    like ros2/rclpy#1722): so the ERA nodes are single-threaded."""
    if (kind or os.environ.get("ERA_EXECUTOR", "events")) == "single":
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor(context=context)
    from rclpy.experimental import EventsExecutor

    return EventsExecutor(context=context)


class StopSignals:
    """SIGINT and SIGTERM set ``requested`` instead of raising (a context manager).

    A Python exception raised by a signal handler lands in whatever Python
    code runs next; with the EventsExecutor that can be a callback called
    from C++, and an exception through the executor's C++ frames can leave
    the process spinning forever (seen here: SIGTERM into a timer callback
    during ``spin_until_future_complete``). So the handlers only set a flag
    and the spin loops, which return to Python at least every ``timeout``,
    check it. Outside the main thread (where handlers cannot be installed)
    it does nothing.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.requested: Optional[int] = None
        self._old: dict = {}

    def _handler(self, signum, frame) -> None:
        self.requested = signum

    def __enter__(self) -> "StopSignals":
        import threading

        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._old[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()


def close_node(executor, *nodes) -> None:
    """Tear nodes down in the order that leaves no callback behind: take every
    one off the executor and shut the executor down (no event can fire into
    them any more) before any entity is destroyed. Destroying publishers and
    subscriptions while the EventsExecutor may still deliver their events is a
    known crash (ros2/rclpy#1644, ros2/rclcpp#2437). ``executor`` and any node
    may be ``None``; every node is destroyed even if one raises (the first
    error is raised after)."""
    nodes = [n for n in nodes if n is not None]
    if executor is not None:
        for node in nodes:
            try:
                executor.remove_node(node)
            except Exception:  # noqa: BLE001 - never added, or already removed
                pass
        executor.shutdown()
    first = None
    for node in nodes:
        try:
            node.destroy_node()
        except Exception as exc:  # noqa: BLE001 - the others still go
            first = first or exc
    if first is not None:
        raise first


def route_warnings_to(logger) -> Callable[[], None]:
    """Python warnings (numpy's RuntimeWarnings among them) raised on this
    thread go to ``logger``'s ``warning`` instead of straight to stderr, so
    they reach /rosout and the node's log with the rest. Other threads (a
    policy load) keep the previous handler: nothing but the node's own thread
    touches ROS. Returns a function that undoes it."""
    import threading
    import warnings

    previous = warnings.showwarning
    owner = threading.get_ident()

    def show(message, category, filename, lineno, file=None, line=None):
        if threading.get_ident() != owner:
            return previous(message, category, filename, lineno, file, line)
        logger.warning(f"{category.__name__}: {message} ({os.path.basename(filename)}:{lineno})")

    warnings.showwarning = show

    def restore() -> None:
        warnings.showwarning = previous
    return restore


def wind_down(node, executor, timeout: float = 1.0) -> None:
    """Let ``node`` finish what it owes its clients before it is closed: while
    its ``wind_down()`` (if it has one) says so, spin, for at most ``timeout`` s
    (sim_node: the result of a running follow_trajectory goal)."""
    fn = getattr(node, "wind_down", None)
    if fn is None or executor is None:
        return
    deadline = time.monotonic() + timeout
    try:
        while fn() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        executor.spin_once(timeout_sec=0.05)       # the answer's bytes out
    except KeyboardInterrupt:                      # a second Ctrl-C: close now
        pass
    except Exception as exc:  # noqa: BLE001 - closing goes on regardless, but says why
        try:
            node.get_logger().warning(f"winding down: {type(exc).__name__}: {exc}")
        except Exception:  # noqa: BLE001 - the context may be gone
            pass


def build_node(node_factory: Callable[[], object]):
    """``node_factory()``; when it is a Node class (or a ``functools.partial``
    of one) whose ``__init__`` raises, the half-built node is destroyed
    (``Node.destroy_node``, its rcl entities) before the error goes on, so no
    node is left for the collector after the context shuts down: rclpy's
    order is every node destroyed before ``rclpy.shutdown()``, and a
    policy_node refusing ``n:=99`` hung at exit once in CI with its node left
    to the collector. The subclass's own ``destroy_node`` is not called: it
    may read what ``__init__`` never set."""
    from rclpy.node import Node

    cls, fargs, fkw = node_factory, (), {}
    if isinstance(node_factory, functools.partial):
        cls, fargs, fkw = node_factory.func, node_factory.args, node_factory.keywords
    if not (isinstance(cls, type) and issubclass(cls, Node)):
        return node_factory()
    node = cls.__new__(cls)
    try:
        node.__init__(*fargs, **fkw)
    except BaseException:
        try:
            Node.destroy_node(node)
        except Exception:  # noqa: BLE001 - Node.__init__ itself may not have finished
            pass
        raise
    return node


HELP_FLAGS = ("-h", "--help")


def command_line_verdict(argv, node_factory) -> Optional[tuple]:
    """What a node's command line decides before rclpy starts: None (go on),
    ``(0, help text)`` for ``-h`` / ``--help``, or ``(2, reason)`` for a
    ``--ros-args`` section rcl cannot parse or an argument outside it.
    ``argv[0]`` is the program. Starts nothing (no context, no DDS)."""
    from rclpy.impl.implementation_singleton import rclpy_implementation as _impl
    from rclpy.utilities import remove_ros_args

    try:
        own = remove_ros_args(argv)[1:]
    except _impl.UnknownROSArgsError as exc:           # its text: the list of them, "['--help']"
        unknown = re.findall(r"'((?:[^'\\]|\\.)*)'", str(exc)) or [str(exc)]
        if any(a in HELP_FLAGS for a in unknown):
            return 0, node_help(node_factory)
        return 2, (f"bad --ros-args: unknown ROS argument(s) {', '.join(repr(a) for a in unknown)} "
                   f"(-p name:=value sets a parameter; --help lists them)")
    except _impl.RCLError as exc:
        # rcl's message carries its own source positions (", at .../arguments.c:352") and, where it has
        # no more to say, ". Error: error not set"; what the parser said (a YAML error) is kept
        reason = re.sub(r",? at /\S+:\d+|\. Error: error not set", "", str(exc))
        reason = " ".join(reason.split()).removeprefix("Failed to parse ROS arguments: ")
        return 2, f"bad --ros-args: {reason}"
    if any(a in HELP_FLAGS for a in own):
        return 0, node_help(node_factory)
    if own:
        return 2, (f"unexpected argument {own[0]!r}: settings are parameters, after --ros-args "
                   f"(--ros-args -p name:=value); --help lists them")
    return None


def node_help(node_factory) -> str:
    """The node's module docstring (its usage and parameters), for ``--help``."""
    cls = node_factory.func if isinstance(node_factory, functools.partial) else node_factory
    doc = (sys.modules[cls.__module__].__doc__ if isinstance(cls, type) else None) or cls.__doc__ or ""
    return doc.strip() or f"{getattr(cls, '__name__', 'node')}: no description"


def spin_node_main(node_factory: Callable[[], object], args=None,
                   until: Optional[Callable[[object], bool]] = None, executor_kind: Optional[str] = None) -> int:
    """``main()`` of a console-script node: init, spin, clean shutdown.

    ``until(node)`` ends the spin when it returns true (e.g. a sim_node that
    has run its episodes). Ctrl-C exits cleanly with status 0. A node that
    refuses its startup parameters (a ValueError or an rclpy parameter error
    from its ``__init__``) gets one line on stderr naming the reason, and
    status 2, as a bad command-line option would. So does a ``--ros-args``
    section rcl cannot parse (``-p name:=`` without a value) and an argument
    outside it (the nodes take their settings as parameters only), before
    anything starts; ``-h`` / ``--help`` prints the node's module docstring
    (what it does, its parameters) and exits 0 without starting it.
    """
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    from era_sim.dds import prepare_process

    argv = list(args if args is not None else sys.argv)
    name = os.path.basename(argv[0]) if argv and argv[0] else "node"
    early = command_line_verdict(argv, node_factory)
    if early is not None:
        status, text = early
        print(text if status == 0 else f"{name}: {text}", file=sys.stdout if status == 0 else sys.stderr)
        return status
    prepare_process()  # DDS on loopback, before our participant exists
    # Our own Ctrl-C / SIGTERM handling (a flag, see StopSignals), so the
    # context is still valid while the node logs its summary and finishes
    # what it was writing.
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    node = executor = restore_warnings = None
    stop = StopSignals()
    try:
        with stop:
            try:
                node = build_node(node_factory)
            except (ValueError, ParameterException) as exc:
                print(f"{name}: {exc}", file=sys.stderr)
                return 2
            restore_warnings = route_warnings_to(node.get_logger())
            executor = make_executor(kind=executor_kind or getattr(node, "executor_kind", None))
            executor.add_node(node)
            while rclpy.ok() and stop.requested is None and not (until is not None and until(node)):
                executor.spin_once(timeout_sec=0.1)
        return 0
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        wind_down(node, executor)
        close_node(executor, node)
        if restore_warnings is not None:
            restore_warnings()
        if rclpy.ok():
            rclpy.shutdown()


class RtParameters:
    """The real-time parameters a node declares (era_sim.rt): ``rt_gc``
    (``default`` | ``freeze`` | ``manual``), ``cpu_affinity`` ('' leaves it
    alone; '0', '0,1', '0-1': every thread of the process on those cores),
    ``sched_fifo`` (0: off; 1..99: every thread at that SCHED_FIFO priority)
    and ``blas_threads`` (numpy's BLAS threads; 1 by default, 0: the
    library's own count: see era_sim.rt). A BLAS count the library does not
    take (``blas_refused`` says why) is logged once, as a refused SCHED_FIFO.
    Each is checked (:meth:`check`, from the node's set-parameters callback:
    a bad value is refused with its reason and nothing changes) and applied
    at once. A refused SCHED_FIFO (no CAP_SYS_NICE) logs one warning and the
    node carries on at the normal policy (``fifo_refused`` says why). All
    four act on the whole process."""

    NAMES = ("rt_gc", "cpu_affinity", "sched_fifo", "blas_threads")

    def __init__(self, node) -> None:
        from rcl_interfaces.msg import IntegerRange, ParameterDescriptor

        from . import rt

        self._node = node
        self.gc = rt.GcControl()
        self.fifo_refused = ""
        self._applied = {"rt_gc": "default", "cpu_affinity": "", "sched_fifo": 0}
        self._started_on = os.sched_getaffinity(0)   # where cpu_affinity '' puts the threads back
        self.affinity_refused = ""
        self.blas_refused = ""
        # dynamic typing: a value of the wrong type gets this class's reason, not rclpy's type codes
        gc_desc = choice_descriptor(
            "garbage collection: default (automatic); freeze (collect, then gc.freeze() what is alive); "
            "manual (freeze, automatic collection off, due collections run right after each tick's or "
            "decision's work); process-wide", rt.GC_MODES, read_only=False)
        gc_desc.dynamic_typing = True
        node.declare_parameter("rt_gc", "default", gc_desc)
        node.declare_parameter("cpu_affinity", "", ParameterDescriptor(
            description="cores for every thread of this process, e.g. '0', '0,1', '0-1' (an integer: one core); "
                        "'': leave as started", dynamic_typing=True))
        node.declare_parameter("sched_fifo", 0, ParameterDescriptor(
            description="SCHED_FIFO priority for every thread of this process (1..99); 0: the normal policy. "
                        "Refused without CAP_SYS_NICE: one warning, and the node carries on",
            integer_range=[IntegerRange(from_value=0, to_value=rt.FIFO_MAX, step=1)], dynamic_typing=True))
        node.declare_parameter("blas_threads", rt.BLAS_THREADS_DEFAULT, ParameterDescriptor(
            description="threads of numpy's BLAS (the networks' matrix products) in this process; 0: the "
                        "library's own count (one per core unless OPENBLAS_NUM_THREADS says otherwise), whose "
                        "spinning workers slow a decision beside other busy processes (era_sim.rt)",
            integer_range=[IntegerRange(from_value=0, to_value=rt.BLAS_THREADS_MAX, step=1)],
            dynamic_typing=True))
        start = {name: node.get_parameter(name).value for name in self.NAMES}
        reason = self.check_values(start)
        if reason is not None:
            raise ValueError(reason)
        self.apply_values(start)

    @staticmethod
    def check_values(values: Mapping[str, object]) -> Optional[str]:
        """None if every value in ``values`` (of :data:`NAMES`) is usable, else the reason."""
        from . import rt

        parse = {"rt_gc": rt.parse_gc_mode, "cpu_affinity": rt.parse_cpu_list,
                 "sched_fifo": rt.parse_fifo_priority, "blas_threads": rt.parse_blas_threads}
        for name, value in values.items():
            if name in parse:
                try:
                    parse[name](value)
                except ValueError as exc:
                    return str(exc)
        return None

    def check(self, params) -> Optional[str]:
        """For a set-parameters callback: None, or the reason to refuse."""
        return self.check_values({p.name: p.value for p in params})

    def apply(self, params) -> None:
        self.apply_values({p.name: p.value for p in params if p.name in self.NAMES})

    def apply_values(self, values: Mapping[str, object]) -> None:
        from . import rt

        log = self._node.get_logger()
        if "rt_gc" in values and (values["rt_gc"] != self._applied["rt_gc"] or values["rt_gc"] != "default"):
            self.gc.apply(values["rt_gc"])
            self._applied["rt_gc"] = values["rt_gc"]
        if "cpu_affinity" in values and str(values["cpu_affinity"]) != self._applied["cpu_affinity"]:
            cores = rt.parse_cpu_list(values["cpu_affinity"])
            why = rt.set_affinity(sorted(self._started_on) if cores is None else cores)
            if why is None:
                self.affinity_refused = ""
                self._applied["cpu_affinity"] = str(values["cpu_affinity"])
                log.info("cpu_affinity: as started" if cores is None else
                         f"cpu_affinity: every thread on core(s) {','.join(map(str, cores))}")
            else:
                self.affinity_refused = why
                log.warning(why)
        if "sched_fifo" in values and not values["sched_fifo"]:
            self.fifo_refused = ""                     # off: nothing refused any more
        if "sched_fifo" in values and (values["sched_fifo"] or self._applied["sched_fifo"]):
            why = rt.set_fifo(int(values["sched_fifo"]))
            if why is None:
                self.fifo_refused = ""
                self._applied["sched_fifo"] = int(values["sched_fifo"])
                log.info(f"sched_fifo: priority {values['sched_fifo']}" if values["sched_fifo"]
                         else "sched_fifo: off (SCHED_OTHER)")
            else:
                self.fifo_refused = why
                log.warning(why)
        if "blas_threads" in values:       # process-wide: applied again even if this node set it last
            want = int(values["blas_threads"]) or rt.blas_threads_library()
            now = rt.set_blas_threads(int(values["blas_threads"]))
            self.blas_refused = "" if now in (want, 0) else (
                f"blas_threads {values['blas_threads']}: the BLAS library runs {now} thread(s)")
            if self.blas_refused:
                log.warning(self.blas_refused)

    def status(self) -> dict:
        """For /diagnostics: what is in effect."""
        from . import rt

        return {"rt_gc": self.gc.mode, "cpu_affinity": self._applied["cpu_affinity"] or "as started",
                "sched_fifo": self._applied["sched_fifo"], "blas_threads": rt.blas_threads_now(),
                **({"blas_threads_refused": self.blas_refused} if self.blas_refused else {}),
                **({"sched_fifo_refused": self.fifo_refused} if self.fifo_refused else {}),
                **({"cpu_affinity_refused": self.affinity_refused} if self.affinity_refused else {})}

    def release(self) -> None:
        """At the node's end: garbage collection back to automatic (``manual``
        and ``freeze`` act on the whole process, which goes on without the
        node); affinity and scheduling stay, as a process setting."""
        if self.gc.mode != "default":
            self.gc.apply("default")
            self._applied["rt_gc"] = "default"
