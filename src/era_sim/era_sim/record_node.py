"""record_node: record ERA topics into a rosbag2 bag (MCAP or sqlite3), no rosbag2 needed.

    ros2 run era_sim record_node --ros-args -p output:=runs/bag1 -p max_episodes:=50
    python -m era_sim.record_node --ros-args -r __ns:=/arm0      (one arm's topics)

A thin node over :class:`era_sim.bag.BagWriter`: it subscribes to each topic
of ``topics`` as serialized messages (``raw=True``; nothing is deserialized)
and writes them with their receive time.

Parameters
----------
``topics``        topics to record (relative names resolve in the node's namespace);
                  default actuator_state, clutch_command, transitions, episodes,
                  joint_states. The type of an ERA topic is known by its last name
                  (also /clock, /diagnostics, markers); ``name:pkg/msg/Type`` names any other,
                  else the type is taken from the graph once a publisher appears.
``output``        bag folder; '' (default): ``rosbag2_YYYY_MM_DD-HH_MM_SS`` in the
                  current directory. An existing folder is never overwritten.
``storage``       ``mcap`` (default) | ``sqlite3``
``max_bag_size``  split after this many bytes in a file (0: never)
``max_episodes``  split after this many EpisodeSummary messages in a file (0: never)
``flush_period``  seconds between flushes (default 0.5): what a SIGKILL can lose

Splits are files of the one bag folder (``NAME_0.mcap``, ``NAME_1.mcap``, ...,
all listed in metadata.yaml), as rosbag2 does. QoS: every subscription is
reliable with a 100000-deep queue (actuator_state also transient
local, as sim_node publishes it), so nothing is dropped at full lockstep speed;
lost messages reported by the middleware are counted. SIGINT / SIGTERM finish
the bag; the counters (messages, bytes, lost, per topic) go to the log.
"""

from __future__ import annotations

import time
from typing import Dict, Optional

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .bag import STORAGES, BagError, BagWriter, make_qos, new_bag_path, normalize_type
from .rosutil import choice_descriptor, spin_node_main

DEFAULT_TOPICS = ["actuator_state", "clutch_command", "transitions", "episodes", "joint_states"]
KNOWN_TYPES = {
    "actuator_state": "era_msgs/msg/ActuatorState",
    "clutch_command": "era_msgs/msg/ClutchCommand",
    "transitions": "era_msgs/msg/Transition",
    "episodes": "era_msgs/msg/EpisodeSummary",
    "joint_states": "sensor_msgs/msg/JointState",
    "clock": "rosgraph_msgs/msg/Clock",
    "diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "markers": "visualization_msgs/msg/MarkerArray",   # not default: add it to replay the arm in Foxglove
}
LATCHED = {"actuator_state"}
QUEUE_DEPTH = 100_000  # as deep as the streams it records (rosutil.STREAM_DEPTH)


def _ro(description: str) -> ParameterDescriptor:
    return ParameterDescriptor(description=description, read_only=True)


def msg_class(msgtype: str):
    import importlib

    pkg, _, name = normalize_type(msgtype).split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _offered_qos(node: Node, topic: str) -> list:
    """The publishers' offered QoS profiles (rosbags Qos), as rosbag2 records them."""
    out = []
    try:
        infos = node.get_publishers_info_by_topic(topic)
    except Exception:  # noqa: BLE001 - graph queries are best-effort
        return out
    for info in infos:
        q = info.qos_profile
        try:
            out.append(make_qos(
                history=q.history.name, depth=q.depth, reliability=q.reliability.name,
                durability=q.durability.name, liveliness=q.liveliness.name,
                deadline_ns=q.deadline.nanoseconds, lifespan_ns=q.lifespan.nanoseconds,
                lease_ns=q.liveliness_lease_duration.nanoseconds,
                avoid_ros_namespace_conventions=q.avoid_ros_namespace_conventions))
        except (KeyError, AttributeError):
            continue
    return out


class RecordNode(Node):
    """Records topics into a bag (see the module docstring)."""

    def __init__(self, node_name: str = "record_node", **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        p = self.declare_parameter
        p("topics", list(DEFAULT_TOPICS), _ro("topics to record (relative: in this namespace)"))
        p("output", "", _ro("bag folder; '' = rosbag2_YYYY_MM_DD-HH_MM_SS in the current directory"))
        p("storage", "mcap", choice_descriptor("bag storage", sorted(STORAGES)))
        p("max_bag_size", 0, _ro("split after this many bytes per file (0: never)"))
        p("max_episodes", 0, _ro("split after this many EpisodeSummary messages per file (0: never)"))
        p("flush_period", 0.5, _ro("seconds between flushes to disk"))
        gp = self.get_parameter
        storage = gp("storage").value
        if storage not in STORAGES:
            raise BagError(f"parameter storage must be one of {sorted(STORAGES)}, got {storage!r}")
        path = new_bag_path(gp("output").value)
        self.writer = BagWriter(path, storage=storage, max_bag_size=int(gp("max_bag_size").value),
                                max_episodes=int(gp("max_episodes").value))
        self.path = path
        self.lost: Dict[str, int] = {}
        self.pending_swap: Dict[str, Optional[str]] = {}  # topic -> type, awaiting its first message/type
        self._subs = {}
        self.recording = True   # False once the bag could not be written (a full disk)
        self._last_msg = time.monotonic()
        self.episodes_recorded = 0
        for spec in gp("topics").value:
            name, _, typ = spec.partition(":")
            topic = self.resolve_topic_name(name.strip())
            base = topic.rsplit("/", 1)[-1]
            msgtype = normalize_type(typ.strip()) if typ.strip() else KNOWN_TYPES.get(base)
            if topic in self.pending_swap or topic in self._subs:
                continue
            self.pending_swap[topic] = msgtype
            if msgtype is not None:
                self._subscribe(topic, msgtype)
        self._discover_timer = None
        if any(t is None for t in self.pending_swap.values()):
            self._discover_timer = self.create_timer(0.5, self._discover)
        period = float(gp("flush_period").value)
        self.create_timer(max(period, 0.01), self.flush)
        self.get_logger().info(f"recording {sorted(self.pending_swap)} to {path} ({storage})")

    # -- subscriptions
    def _subscribe(self, topic: str, msgtype: str) -> None:
        base = topic.rsplit("/", 1)[-1]
        if msgtype not in self.writer.store.fielddefs:
            self.get_logger().error(f"not recording {topic}: type {msgtype} is not in the typestore "
                                    f"(ROS 2 Kilted + era_msgs)")
            self.pending_swap.pop(topic, None)
            return
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=QUEUE_DEPTH,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if base in LATCHED
                         else DurabilityPolicy.VOLATILE)
        if base == "clock":
            qos.reliability = ReliabilityPolicy.BEST_EFFORT  # /clock is offered best effort
        self.lost[topic] = 0
        kwargs = {}
        try:
            from rclpy.event_handler import SubscriptionEventCallbacks

            kwargs["event_callbacks"] = SubscriptionEventCallbacks(
                message_lost=lambda info, t=topic: self._on_lost(t, info))
        except ImportError:
            pass
        cb = self._make_cb(topic, msgtype)
        try:
            sub = self.create_subscription(msg_class(msgtype), topic, cb, qos, raw=True, **kwargs)
        except Exception:  # noqa: BLE001 - an rmw without the message-lost event
            sub = self.create_subscription(msg_class(msgtype), topic, cb, qos, raw=True)
        self._subs[topic] = sub

    def _make_cb(self, topic: str, msgtype: str):
        writer = self.writer
        is_episode = msgtype == "era_msgs/msg/EpisodeSummary"

        def cb(data: bytes) -> None:
            if writer.closed:   # a bag that could not be written: nothing more goes in
                return
            try:
                if topic in self.pending_swap:  # first message: the publishers are known now
                    writer.add_topic(topic, msgtype, _offered_qos(self, topic))
                    del self.pending_swap[topic]
                writer.write(topic, data)
            except BagError as exc:   # a write or split that could not be completed
                self._stop_recording(str(exc))
                return
            self._last_msg = time.monotonic()
            if is_episode:
                self.episodes_recorded += 1
        return cb

    def _on_lost(self, topic: str, info) -> None:
        self.lost[topic] = int(getattr(info, "total_count", self.lost[topic] + 1))

    def _discover(self) -> None:
        waiting = [t for t, typ in self.pending_swap.items() if typ is None and t not in self._subs]
        if not waiting:
            self._discover_timer.cancel()
            return
        types = dict(self.get_topic_names_and_types())
        for t in waiting:
            if types.get(t):
                typ = normalize_type(types[t][0])
                self.pending_swap[t] = typ
                self._subscribe(t, typ)
                self.get_logger().info(f"recording {t} as {typ}")

    # -- writing
    @property
    def message_count(self) -> int:
        return self.writer.message_count

    def idle_for(self) -> float:
        return time.monotonic() - self._last_msg

    def caught_up(self, expected_episodes: int) -> bool:
        """True once ``expected_episodes`` summaries are in and nothing arrived for
        50 ms (run_loop drains a recorder with this before tearing the loop down)."""
        return self.episodes_recorded >= expected_episodes and self.idle_for() > 0.05

    def flush(self) -> None:
        if not self.writer.closed:
            try:
                self.writer.flush()
            except BagError as exc:
                self._stop_recording(str(exc))

    def _stop_recording(self, why: str) -> None:
        """A bag that cannot be written (a full disk): say so once and keep
        running, dropping what arrives (the loop does not depend on us). The
        subscriptions stay: destroying one from inside its own callback is an
        EventsExecutor crash (era_sim.rosutil.close_node)."""
        if self.recording:
            self.get_logger().error(why)
        self.recording = False

    def counters_line(self) -> str:
        parts = []
        for t, c in self.writer.counters.items():
            parts.append(f"{t}: {c.messages} msgs {c.bytes} B lost {self.lost.get(t, 0)}")
        for t in self.pending_swap:
            if t not in self.writer.counters:
                parts.append(f"{t}: 0 msgs")
        return "; ".join(parts)

    def close_bag(self) -> None:
        """Finish the bag: topics that never had a message are listed with count 0."""
        w = self.writer
        if w.closed:
            return
        for t, typ in list(self.pending_swap.items()):
            if typ is not None and t not in w.topics:
                try:
                    w.add_topic(t, typ, _offered_qos(self, t))
                except BagError:
                    pass
        w.close()
        size = sum((self.path / f.path).stat().st_size for f in w.files if (self.path / f.path).exists())
        self.get_logger().info(
            f"bag {self.path}: {w.message_count} messages, {len(w.files)} file(s), {size} B on disk "
            f"({w.storage}); {self.counters_line()}")

    def destroy_node(self):
        if not hasattr(self, "writer"):  # __init__ refused its parameters before any bag
            return super().destroy_node()
        try:
            self.close_bag()
        except Exception as exc:  # noqa: BLE001 - report, still tear the node down
            self.get_logger().error(f"closing bag {getattr(self, 'path', '?')}: {exc}")
        return super().destroy_node()


def main(args=None) -> int:
    import sys

    try:
        return spin_node_main(RecordNode, args)
    except BagError as exc:
        print(f"record_node: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
