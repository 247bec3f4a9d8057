"""What every part of :mod:`era_sim.bag` shares: the errors, the constants, the
typestore, QoS profiles, and the one builder of rosbag2's ``metadata.yaml``.

The typestore is rosbags' ``Stores.ROS2_KILTED`` plus the installed era_msgs
``.msg`` files. :func:`rosbag2_metadata` gives metadata.yaml in rosbag2 format
version 9 (``ros2 bag info`` reads it), for the writer
(:class:`~era_sim.bag.writer.BagWriter`) and for the recovery
(:func:`~era_sim.bag.recovery.reindex`) alike.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from io import StringIO
from pathlib import Path
from typing import Optional, Iterable, NamedTuple, Sequence, Union

STORAGES = {"mcap": ".mcap", "sqlite3": ".db3"}
ERA_TYPES = ("ActuatorState", "ClutchCommand", "EpisodeSummary", "Transition")
TRANSITION_TYPE = "era_msgs/msg/Transition"
EPISODE_TYPE = "era_msgs/msg/EpisodeSummary"
OUTCOME_NAMES = {0: "RUNNING", 1: "GOAL_REACHED", 2: "ANGLE_OUT_OF_RANGE",
                 3: "SPRING_OUT_OF_RANGE", 4: "TIMEOUT", 5: "ABORTED"}
ROS_DISTRO = "kilted"
VERSION = 9

PathLike = Union[str, os.PathLike]


class BagError(ValueError):
    """A bag that cannot be written or read as asked (with the reason)."""


# --------------------------------------------------------------------------- typestore
_TYPESTORE = None


def era_msgs_dir() -> Path:
    """The installed era_msgs ``msg`` folder (ament index), or the source tree's."""
    try:
        from ament_index_python.packages import get_package_share_directory

        d = Path(get_package_share_directory("era_msgs")) / "msg"
        if d.is_dir():
            return d
    except Exception:  # noqa: BLE001 - not installed / no ament index: the source tree
        pass
    return Path(__file__).resolve().parents[3] / "era_msgs" / "msg"


#: era_msgs as they were before the energy fields (bags recorded until
#: December 2026): a message the current definition cannot read is read with
#: these, registered as ``era_msgs_v1/msg/<Name>`` (:func:`legacy_type`)
LEGACY_V1 = {
    "ActuatorState": """std_msgs/Header header
uint64 episode
uint32 step
float64 angle
float64 velocity
float64 goal
float64 torque
float64[] spring_displacement
float64[] spring_force
bool[] clutches
float64 reward
uint8 outcome
""",
    "ClutchCommand": """std_msgs/Header header
uint64 episode
uint32 step
uint32 action
bool[] clutches
string policy
""",
    "EpisodeSummary": """std_msgs/Header header
uint64 episode
uint32 steps
float64 episode_return
uint8 outcome
string policy
float64 goal
float64 start_angle
float64 start_velocity
""",
}


def legacy_type(msgtype: str) -> Optional[str]:
    """The registered v1 name of an era_msgs type that changed, else None."""
    pkg, _, name = msgtype.partition("/msg/")
    return f"era_msgs_v1/msg/{name}" if pkg == "era_msgs" and name in LEGACY_V1 else None


def typestore():
    """A rosbags typestore: ROS 2 Kilted's types plus era_msgs (cached), and
    era_msgs' v1 definitions (:data:`LEGACY_V1`) for bags recorded before."""
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        store = get_typestore(Stores.ROS2_KILTED)
        types = {}
        for f in sorted(era_msgs_dir().glob("*.msg")):
            types.update(get_types_from_msg(f.read_text(), f"era_msgs/msg/{f.stem}"))
        if not types:
            raise BagError(f"no era_msgs .msg files found in {era_msgs_dir()}")
        for name, text in LEGACY_V1.items():
            types.update(get_types_from_msg(text, f"era_msgs_v1/msg/{name}"))
        store.register(types)
        _TYPESTORE = store
    return _TYPESTORE


def normalize_type(msgtype: str) -> str:
    """``era_msgs/Transition`` or ``era_msgs.msg.Transition`` -> ``era_msgs/msg/Transition``."""
    parts = msgtype.replace(".", "/").split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    return "/".join(parts)


# --------------------------------------------------------------------------- QoS
def make_qos(history="keep_last", depth=10, reliability="reliable", durability="volatile",
             liveliness="automatic", deadline_ns=0, lifespan_ns=0, lease_ns=0,
             avoid_ros_namespace_conventions=False):
    """One offered QoS profile as rosbags' :class:`~rosbags.interfaces.Qos`
    (durations in ns; 0 is rmw's "default")."""
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)

    def t(ns):
        return QosTime(int(ns) // 10**9, int(ns) % 10**9)

    return Qos(QosHistory[history.upper()], int(depth), QosReliability[reliability.upper()],
               QosDurability[durability.upper()], t(deadline_ns), t(lifespan_ns),
               QosLiveliness[liveliness.upper()], t(lease_ns), bool(avoid_ros_namespace_conventions))


def qos_yaml(offered_qos: Sequence) -> str:
    """Offered QoS profiles as the YAML text rosbag2 stores with a channel / topic."""
    from rosbags.rosbag2.metadata import dump_qos_v9

    return dump_yaml(dump_qos_v9(list(offered_qos))).strip()


# --------------------------------------------------------------------------- metadata.yaml
@dataclass
class FileStats:
    """One storage file of a bag: its name in the bag folder, and the first and
    last timestamps (ns) and the count of its messages."""

    path: str
    start: int = 2**63 - 1
    end: int = 0
    count: int = 0


class TopicStats(NamedTuple):
    """One topic of a bag as metadata.yaml lists it."""

    name: str
    msgtype: str
    offered_qos: Sequence  # rosbags Qos profiles
    type_hash: str  # RIHS01 type description hash, "" for a type the typestore does not know
    message_count: int


def rosbag2_metadata(storage: str, files: Iterable[FileStats], topics: Iterable[TopicStats],
                     custom_data: dict) -> dict:
    """The content of a bag's metadata.yaml (rosbag2 format :data:`VERSION`):
    ``files`` in split order, ``topics`` in connection order; the bag's start and
    duration span the files that hold messages."""
    from rosbags.rosbag2.metadata import dump_qos_v9

    files, topics = list(files), list(topics)
    start = min((f.start for f in files if f.count), default=0)
    end = max((f.end for f in files if f.count), default=0)
    return {"rosbag2_bagfile_information": {
        "version": VERSION,
        "storage_identifier": storage,
        "relative_file_paths": [f.path for f in files],
        "duration": {"nanoseconds": max(0, end - start)},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(t.message_count for t in topics),
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.msgtype,
                                "serialization_format": "cdr",
                                "offered_qos_profiles": dump_qos_v9(t.offered_qos),
                                "type_description_hash": t.type_hash},
             "message_count": t.message_count}
            for t in topics],
        "compression_format": "",
        "compression_mode": "",
        "files": [{"path": f.path,
                   "starting_time": {"nanoseconds_since_epoch": f.start if f.count else 0},
                   "duration": {"nanoseconds": max(0, f.end - f.start) if f.count else 0},
                   "message_count": f.count} for f in files],
        "custom_data": custom_data,
        "ros_distro": ROS_DISTRO,
    }}


# --------------------------------------------------------------------------- files
def dump_yaml(obj) -> str:
    """``obj`` as block-style YAML text (ruamel, safe)."""
    from ruamel.yaml import YAML

    yaml = YAML(typ="safe")
    yaml.default_flow_style = False
    s = StringIO()
    yaml.dump(obj, s)
    return s.getvalue()


def write_atomic(path: Path, text: str) -> None:
    """Replace ``path`` with ``text`` atomically (a tmp file beside it + ``os.replace``)."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf8") as fh:
        fh.write(text)
    os.replace(tmp, path)
