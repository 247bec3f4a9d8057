"""rosbag2 bags of ERA runs, without ROS: writing (for record_node) and reading.

Writing uses rosbags' storage plugins (MCAP or sqlite3) and a rosbags
typestore (``Stores.ROS2_KILTED`` plus the installed era_msgs ``.msg`` files),
and writes metadata.yaml in rosbag2 format version 9 (``ros2 bag info`` reads
it). MCAP channels embed their schema as a ``ros2msg`` definition with the
dependencies concatenated the way rosbag2 does (``===...`` / ``MSG: pkg/Type``),
so the ``mcap`` library + ``mcap_ros2`` decoder (or Foxglove) decode era_msgs
without this workspace.

Layout (like ``ros2 bag record``): one bag folder ``NAME/`` with
``metadata.yaml`` and the storage files ``NAME_0.mcap``, ``NAME_1.mcap``, ...
(``.db3`` for sqlite3); a split (``max_bag_size`` bytes, ``max_episodes``
EpisodeSummary messages) closes the current file and opens the next one, and
metadata.yaml lists all of them.

Crash safety: :meth:`BagWriter.flush` (the recorder calls it every
``flush_period`` seconds, and at every split) closes the pending MCAP chunk
and writes it, followed by a complete summary section and footer, in one
``pwrite`` at the end of the data written so far; the next flush overwrites
that summary with the next chunk and a new summary. So between flushes the
file on disk is a complete, indexed MCAP of everything flushed. sqlite3
commits at every flush. metadata.yaml is rewritten atomically (tmp file +
``os.replace``) after every flush. A recorder killed with SIGKILL therefore
leaves a bag that every reader opens, holding a prefix of the messages (up
to the last flush). Should a kill land inside the one write of a flush,
:func:`reindex` (``era bag reindex``) recovers every complete chunk.

Reading: :func:`open_bags` / :func:`iter_messages` (deserialized with the
typestore), :func:`read_transitions` (numpy arrays for learners),
:func:`episode_table`, :func:`bag_info`. Everything that is not a usable ERA
bag is refused with :class:`BagError` (a ValueError) that says why.
"""

from __future__ import annotations

import datetime as _dt
import os
import struct
import time
from collections import defaultdict
from dataclasses import dataclass, field
from io import BytesIO, StringIO
from pathlib import Path
from typing import Dict, Iterable, Iterator, List, Optional, Sequence, Tuple, Union

import numpy as np

from .layout import observation_width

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
    return Path(__file__).resolve().parents[2] / "era_msgs" / "msg"


def typestore():
    """A rosbags typestore: ROS 2 Kilted's types plus era_msgs (cached)."""
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        store = get_typestore(Stores.ROS2_KILTED)
        types = {}
        for f in sorted(era_msgs_dir().glob("*.msg")):
            types.update(get_types_from_msg(f.read_text(), f"era_msgs/msg/{f.stem}"))
        if not types:
            raise BagError(f"no era_msgs .msg files found in {era_msgs_dir()}")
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


# --------------------------------------------------------------------------- storage files
class _OffsetBuffer(BytesIO):
    """A BytesIO whose ``tell()`` is a file offset (it holds file bytes from ``base``)."""

    def __init__(self, base: int) -> None:
        super().__init__()
        self.base = base

    def tell(self) -> int:  # noqa: D102
        return self.base + super().tell()

    def close(self) -> None:  # McapWriter.close() closes its bio: keep the bytes
        pass


def _mcap_file_class():
    from rosbags.rosbag2.storage_mcap import McapWriter, write_record, write_string

    class McapFile(McapWriter):
        """rosbags' McapWriter on a named file, kept indexed at every flush.

        Between flushes, records go to an in-memory buffer (rosbags already
        closes a chunk every 1 MiB); :meth:`flush` closes the pending chunk
        and writes buffer + summary + footer with one pwrite at the end of the
        flushed data, overwriting the previous summary.
        """

        def __init__(self, path: Path, compression) -> None:  # noqa: D107 - see class
            from importlib.metadata import version

            from rosbags.rosbag2.enums import CompressionMode
            from rosbags.rosbag2.storage_mcap import PendingChunk

            self.path = path
            self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            head = BytesIO()
            head.write(b"\x89MCAP\x30\r\n")
            rec = BytesIO()
            write_string(rec, "ros2")
            write_string(rec, f"rosbags-{version('rosbags')}")
            write_record(head, 0x01, rec)
            os.pwrite(self.fd, head.getvalue(), 0)
            self.data_end = len(head.getvalue())  # file offset where unflushed data starts
            self.bio = _OffsetBuffer(self.data_end)
            self.schemas, self.channels, self.chunks = [], [], []
            self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))
            if compression == CompressionMode.STORAGE:
                raise BagError("storage compression is not supported by the ERA recorder")
            self.compression = ""
            self.compressor = lambda x: x
            self.message_start_time = 2**63 - 1
            self.message_end_time = 0
            self.channel_stats = {}
            self.size = self.data_end

        def pending_bytes(self) -> int:
            return self.bio.tell() - self.data_end + self.chunk.bio.tell()

        def flush(self, metadata: str) -> None:
            if self.chunk.msgs:
                self.close_chunk()
            if not self.chunks:
                return  # nothing to index yet (schemas wait in the pending chunk)
            data_end = self.bio.tell()
            super().close(VERSION, metadata)  # summary + footer into the buffer
            buf = self.bio.getvalue()
            written = os.pwrite(self.fd, buf, self.bio.base)
            if written != len(buf):
                raise OSError(f"short write to {self.path}: {written} of {len(buf)} bytes")
            os.ftruncate(self.fd, self.bio.base + len(buf))
            self.size = self.bio.base + len(buf)
            self.data_end = data_end
            # the next flush overwrites this summary: keep the data written since data_end
            self.bio = _OffsetBuffer(data_end)

        def close(self, version: int, metadata: str) -> None:  # noqa: ARG002
            if not self.chunks and not self.chunk.msgs:
                # no message at all: schemas and channels go to the summary only
                from rosbags.rosbag2.storage_mcap import PendingChunk

                self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))
                super().close(VERSION, metadata)
                buf = self.bio.getvalue()
                os.pwrite(self.fd, buf, self.bio.base)
                os.ftruncate(self.fd, self.bio.base + len(buf))
            else:
                self.flush(metadata)
            os.close(self.fd)

        def abort(self) -> None:
            os.close(self.fd)

    return McapFile


def _sqlite_file_class():
    import sqlite3

    from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer

    class Sqlite3File(Sqlite3Writer):
        """rosbags' Sqlite3Writer on a named file, committing at every flush."""

        def __init__(self, path: Path, compression) -> None:  # noqa: D107, ARG002
            self.path = path
            if path.exists():
                raise BagError(f"{path} exists already, not overwriting")
            self.conn = sqlite3.connect(f"file:{path}", uri=True)
            # WAL: uncommitted rows never reach the .db3 file; every flush commits and
            # checkpoints, so the .db3 alone always holds exactly what was flushed
            # (rosbags reads it with immutable=1, ignoring any -wal a kill leaves)
            self.conn.execute("PRAGMA journal_mode=WAL")
            self.conn.executescript(self.SQLITE_SCHEMA)
            self.cursor = self.conn.cursor()
            self.flush("")

        def pending_bytes(self) -> int:
            return 0

        @property
        def size(self) -> int:
            wal = self.path.with_name(self.path.name + "-wal")
            return self.path.stat().st_size + (wal.stat().st_size if wal.exists() else 0)

        def flush(self, metadata: str) -> None:  # noqa: ARG002
            self.conn.commit()
            self.conn.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchall()

        def close(self, version: int, metadata: str) -> None:
            self.cursor.execute("INSERT INTO metadata(metadata_version, metadata) VALUES(?, ?)",
                                (version, metadata))
            self.conn.commit()
            self.conn.execute("PRAGMA journal_mode=DELETE").fetchall()  # one plain file again
            self.conn.close()

    return Sqlite3File


# --------------------------------------------------------------------------- writer
def default_bag_name(now: Optional[_dt.datetime] = None) -> str:
    """``rosbag2_YYYY_MM_DD-HH_MM_SS``, as ``ros2 bag record`` names a bag."""
    return (now or _dt.datetime.now()).strftime("rosbag2_%Y_%m_%d-%H_%M_%S")


def new_bag_path(output: PathLike = "", parent: PathLike = ".") -> Path:
    """The folder to record into: ``output`` if it does not exist (else BagError);
    with no ``output``, a new timestamped folder under ``parent`` (``_1``, ``_2``,
    ... appended if that second's name is taken)."""
    if output:
        path = Path(output)
        if path.exists():
            raise BagError(f"{path} exists already: refusing to overwrite a bag "
                           f"(choose another output, or remove it)")
        return path
    base = Path(parent) / default_bag_name()
    path, i = base, 0
    while path.exists():
        i += 1
        path = base.with_name(f"{base.name}_{i}")
    return path


@dataclass
class _Conn:
    topic: str
    msgtype: str
    conn: object  # rosbags Connection
    qos_yaml: object


@dataclass
class _FileStats:
    path: str
    start: int = 2**63 - 1
    end: int = 0
    count: int = 0


@dataclass
class TopicCounter:
    messages: int = 0
    bytes: int = 0


class BagWriter:
    """Write one rosbag2 bag (see the module docstring): ``add_topic``, ``write``,
    ``flush`` (regularly), ``close``. Splits when ``max_bag_size`` bytes (0: never)
    or ``max_episodes`` EpisodeSummary messages (0: never) are in the current file."""

    def __init__(self, path: PathLike, storage: str = "mcap", max_bag_size: int = 0,
                 max_episodes: int = 0) -> None:
        if storage not in STORAGES:
            raise BagError(f"storage must be one of {sorted(STORAGES)}, got {storage!r}")
        if max_bag_size < 0 or max_episodes < 0:
            raise BagError("max_bag_size and max_episodes must be >= 0")
        self.path = Path(path)
        self.storage = storage
        self.max_bag_size = int(max_bag_size)
        self.max_episodes = int(max_episodes)
        self.store = typestore()
        try:
            self.path.mkdir(parents=True, exist_ok=False)
        except FileExistsError:
            raise BagError(f"{self.path} exists already: refusing to overwrite a bag") from None
        self._cls = _mcap_file_class() if storage == "mcap" else _sqlite_file_class()
        self.topics: Dict[str, _Conn] = {}  # topic -> connection
        self.counters: Dict[str, TopicCounter] = defaultdict(TopicCounter)
        self.files: List[_FileStats] = []
        self._file = None
        self._file_episodes = 0
        self._last_ts = 0
        self.closed = False
        self._open_file()

    # -- files
    def _open_file(self) -> None:
        name = f"{self.path.name}_{len(self.files)}{STORAGES[self.storage]}"
        self._file = self._cls(self.path / name, None)
        self.files.append(_FileStats(name))
        self._file_types: set = set()
        self._file_episodes = 0
        for c in self.topics.values():  # re-announce every topic in the new file
            self._register(c)

    def _register(self, c: _Conn) -> None:
        if c.msgtype not in self._file_types:  # one schema per type and file
            self._file.add_msgtype(c.conn)
            self._file_types.add(c.msgtype)
        self._file.add_connection(c.conn, c.qos_yaml)

    def add_topic(self, topic: str, msgtype: str, offered_qos: Sequence = ()) -> None:
        """Register ``topic`` of ``msgtype`` (``pkg/msg/Type``) with the publishers'
        offered QoS profiles (rosbags Qos, see :func:`make_qos`)."""
        from rosbags.interfaces import (Connection, ConnectionExtRosbag2, MessageDefinition,
                                        MessageDefinitionFormat)
        from rosbags.rosbag2.metadata import dump_qos_v9
        from ruamel.yaml import YAML

        msgtype = normalize_type(msgtype)
        if topic in self.topics:
            raise BagError(f"topic {topic} is already in the bag")
        if msgtype not in self.store.fielddefs:
            raise BagError(f"unknown message type {msgtype} (not in the typestore)")
        msgdef, _ = self.store.generate_msgdef(msgtype, ros_version=2)
        conn = Connection(id=len(self.topics) + 1, topic=topic, msgtype=msgtype,
                          msgdef=MessageDefinition(MessageDefinitionFormat.MSG, msgdef),
                          digest=self.store.hash_rihs01(msgtype), msgcount=0,
                          ext=ConnectionExtRosbag2("cdr", list(offered_qos)), owner=self)
        stream = StringIO()
        yaml = YAML(typ="safe")
        yaml.default_flow_style = False
        yaml.dump(dump_qos_v9(list(offered_qos)), stream)
        c = _Conn(topic, msgtype, conn, stream.getvalue().strip())
        self.topics[topic] = c
        self.counters[topic]  # noqa: B018 - listed in the counters even with no message
        self._register(c)

    # -- messages
    def write(self, topic: str, data: bytes, timestamp: Optional[int] = None) -> None:
        """Write one serialized (CDR) message. Timestamps (receive time, ns) are made
        strictly increasing, so every reader's time order is the arrival order."""
        if self.closed:
            raise BagError(f"bag {self.path} is closed")
        c = self.topics.get(topic)
        if c is None:
            raise BagError(f"topic {topic} was not added to the bag")
        ts = time.time_ns() if timestamp is None else int(timestamp)
        ts = max(ts, self._last_ts + 1)
        self._last_ts = ts
        self._file.write(c.conn, ts, data)
        fs = self.files[-1]
        fs.start, fs.end, fs.count = min(fs.start, ts), max(fs.end, ts), fs.count + 1
        cnt = self.counters[topic]
        cnt.messages += 1
        cnt.bytes += len(data)
        split = False
        if c.msgtype == EPISODE_TYPE:
            self._file_episodes += 1
            split = self.max_episodes > 0 and self._file_episodes >= self.max_episodes
        if self.max_bag_size > 0 and self.file_size() >= self.max_bag_size:
            split = True
        if split:
            self.split()

    def file_size(self) -> int:
        """Bytes of the current file, written and pending."""
        return self._file.size + self._file.pending_bytes()

    def split(self) -> None:
        """Close the current file (if it holds messages) and continue in a new one."""
        if self.files[-1].count == 0:
            return
        self._file.close(VERSION, self.metadata_text())
        self._file = None
        self._open_file()
        self.write_metadata()

    def flush(self) -> None:
        """Make everything written so far durable and readable (see the module doc)."""
        if self.closed:
            return
        self._file.flush(self.metadata_text())
        self.write_metadata()

    def close(self) -> None:
        if self.closed:
            return
        self._file.close(VERSION, self.metadata_text())
        self._file = None
        if self.files[-1].count == 0 and len(self.files) > 1:
            (self.path / self.files[-1].path).unlink()  # an empty file after a split
            self.files.pop()
        self.closed = True
        self.write_metadata()

    # -- metadata
    @property
    def message_count(self) -> int:
        return sum(c.messages for c in self.counters.values())

    def counters_total_bytes(self) -> int:
        return sum(c.bytes for c in self.counters.values())

    def metadata(self) -> dict:
        from rosbags.rosbag2.metadata import dump_qos_v9

        files = [f for f in self.files if f.count or len(self.files) == 1]
        start = min((f.start for f in files if f.count), default=0)
        end = max((f.end for f in files if f.count), default=0)
        return {"rosbag2_bagfile_information": {
            "version": VERSION,
            "storage_identifier": self.storage,
            "relative_file_paths": [f.path for f in files],
            "duration": {"nanoseconds": max(0, end - start)},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self.message_count,
            "topics_with_message_count": [
                {"topic_metadata": {"name": c.topic, "type": c.msgtype,
                                    "serialization_format": "cdr",
                                    "offered_qos_profiles": dump_qos_v9(c.conn.ext.offered_qos_profiles),
                                    "type_description_hash": c.conn.digest},
                 "message_count": self.counters[c.topic].messages}
                for c in self.topics.values()],
            "compression_format": "",
            "compression_mode": "",
            "files": [{"path": f.path,
                       "starting_time": {"nanoseconds_since_epoch": f.start if f.count else 0},
                       "duration": {"nanoseconds": max(0, f.end - f.start) if f.count else 0},
                       "message_count": f.count} for f in files],
            "custom_data": {"recorder": "era_sim.record_node"},
            "ros_distro": ROS_DISTRO,
        }}

    def metadata_text(self) -> str:
        return _dump_yaml(self.metadata()["rosbag2_bagfile_information"])

    def write_metadata(self) -> None:
        _write_atomic(self.path / "metadata.yaml", _dump_yaml(self.metadata()))

    def summary_line(self) -> str:
        per = ", ".join(f"{t}={c.messages} msgs/{c.bytes} B" for t, c in self.counters.items())
        return (f"{self.message_count} messages in {len(self.files)} file(s) of {self.path}: "
                f"{per}")


def _dump_yaml(obj) -> str:
    from ruamel.yaml import YAML

    yaml = YAML(typ="safe")
    yaml.default_flow_style = False
    s = StringIO()
    yaml.dump(obj, s)
    return s.getvalue()


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf8") as fh:
        fh.write(text)
    os.replace(tmp, path)


# --------------------------------------------------------------------------- reading
def find_bags(paths: Union[PathLike, Iterable[PathLike]]) -> List[Path]:
    """Bag folders named by ``paths``: a bag folder (metadata.yaml), or a folder
    whose sub-folders are bags. Anything else is a BagError."""
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    out: List[Path] = []
    for p in paths:
        p = Path(p)
        if not p.exists():
            raise BagError(f"{p}: no such bag")
        if p.is_file():
            if p.name == "metadata.yaml":
                out.append(p.parent)
                continue
            raise BagError(f"{p}: not a bag folder (give the folder holding metadata.yaml)")
        if (p / "metadata.yaml").is_file():
            out.append(p)
            continue
        subs = sorted(d for d in p.iterdir() if (d / "metadata.yaml").is_file())
        if not subs:
            hint = " (a killed recorder's bag? try `era bag reindex`)" if any(
                p.glob("*.mcap")) or any(p.glob("*.db3")) else ""
            raise BagError(f"{p}: not a rosbag2 bag: no metadata.yaml in it or its sub-folders{hint}")
        out += subs
    if not out:
        raise BagError("no bags given")
    return out


class _Bag:
    """One open bag (rosbags Reader), refusing what it cannot read with BagError."""

    def __init__(self, path: Path) -> None:
        from rosbags.rosbag2 import Reader

        self.path = path
        try:
            self.reader = Reader(path)
            self.reader.open()
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 - rosbags raises several kinds
            hint = (" (a recorder killed inside a flush? `era bag reindex` recovers every complete chunk)"
                    if any(path.glob("*.mcap")) else "")
            raise BagError(f"{path}: cannot read the bag: {exc}{hint}") from exc

    def close(self) -> None:
        self.reader.close()


def open_bags(paths) -> List[_Bag]:
    bags = []
    try:
        for p in find_bags(paths):
            bags.append(_Bag(p))
    except BaseException:
        for b in bags:
            b.close()
        raise
    return bags


@dataclass
class BagMessage:
    topic: str
    msgtype: str
    timestamp: int
    msg: object
    raw: bytes = field(repr=False, default=b"")


def iter_messages(paths, topics: Optional[Sequence[str]] = None,
                  msgtypes: Optional[Sequence[str]] = None, raw: bool = False) -> Iterator[BagMessage]:
    """Messages of the bags (in bag order, then time order), deserialized with the
    typestore. ``topics`` / ``msgtypes`` filter (a topic also matches its last
    name component, e.g. ``transitions`` matches ``/arm0/transitions``)."""
    store = typestore()
    want_types = {normalize_type(t) for t in msgtypes} if msgtypes else None
    for bag in open_bags(paths):
        try:
            conns = []
            for c in bag.reader.connections:
                if topics and not any(c.topic == t or c.topic.rsplit("/", 1)[-1] == t.strip("/")
                                      for t in topics):
                    continue
                if want_types and c.msgtype not in want_types:
                    continue
                if c.msgtype not in store.fielddefs:
                    raise BagError(f"{bag.path}: topic {c.topic} has type {c.msgtype}, "
                                   f"which this typestore does not know")
                conns.append(c)
            if not conns:
                continue
            try:
                for conn, ts, data in bag.reader.messages(connections=conns):
                    try:
                        msg = store.deserialize_cdr(data, conn.msgtype)
                    except Exception as exc:  # noqa: BLE001
                        raise BagError(f"{bag.path}: a {conn.msgtype} message on {conn.topic} "
                                       f"does not deserialize: {exc}") from exc
                    yield BagMessage(conn.topic, conn.msgtype, ts, msg, bytes(data) if raw else b"")
            except BagError:
                raise
            except Exception as exc:  # noqa: BLE001 - corrupt storage
                raise BagError(f"{bag.path}: corrupt bag: {exc}") from exc
        finally:
            bag.close()


def _require_topic(paths, msgtype: str, basename: str) -> None:
    bags = open_bags(paths)
    try:
        for b in bags:
            conns = b.reader.connections
            if not any(c.msgtype == msgtype for c in conns):
                same_name = [c for c in conns if c.topic.rsplit("/", 1)[-1] == basename]
                if same_name:
                    raise BagError(f"{b.path}: topic {same_name[0].topic} has type "
                                   f"{same_name[0].msgtype}, not {msgtype}: not an ERA bag")
                raise BagError(f"{b.path}: no {msgtype} topic ({basename}) in this bag; it has "
                               f"{sorted(c.topic for c in conns) or 'no topics'}")
    finally:
        for b in bags:
            b.close()


def read_transitions(paths, n: Optional[int] = None, topic: Optional[str] = None) -> Dict[str, np.ndarray]:
    """Every era_msgs/Transition of the bags as arrays: ``obs`` (N, width), ``action``,
    ``reward``, ``next_obs``, ``terminated``, ``truncated``, ``episode``, ``step``
    (and ``topic``, the topic index into ``topics`` for multi-arm bags).

    ``n``: the arm's springs, checked against the observation width (:mod:`era_sim.layout`).
    Bags without transitions, or with observations of another width, are refused.
    """
    _require_topic(paths, TRANSITION_TYPE, "transitions")
    cols = {k: [] for k in ("obs", "action", "reward", "next_obs", "terminated", "truncated",
                            "episode", "step", "topic")}
    topics: List[str] = []
    width = None if n is None else observation_width(int(n))
    for m in iter_messages(paths, topics=[topic] if topic else None, msgtypes=[TRANSITION_TYPE]):
        t = m.msg
        w = len(t.observation)
        if width is None:
            width = w
        if w != width or len(t.next_observation) != width:
            expect = f"n={n} (width {width})" if n is not None else f"width {width} of the first"
            raise BagError(f"transition episode {t.episode} step {t.step} on {m.topic} has observation "
                           f"width {w}/{len(t.next_observation)}, expected {expect}: "
                           f"transitions of another arm size")
        if m.topic not in topics:
            topics.append(m.topic)
        cols["obs"].append(t.observation)
        cols["next_obs"].append(t.next_observation)
        cols["action"].append(t.action)
        cols["reward"].append(t.reward)
        cols["terminated"].append(t.terminated)
        cols["truncated"].append(t.truncated)
        cols["episode"].append(t.episode)
        cols["step"].append(t.step)
        cols["topic"].append(topics.index(m.topic))
    w = width or 0
    out = {
        "obs": np.asarray(cols["obs"], dtype=np.float64).reshape(-1, w),
        "action": np.asarray(cols["action"], dtype=np.int64),
        "reward": np.asarray(cols["reward"], dtype=np.float64),
        "next_obs": np.asarray(cols["next_obs"], dtype=np.float64).reshape(-1, w),
        "terminated": np.asarray(cols["terminated"], dtype=bool),
        "truncated": np.asarray(cols["truncated"], dtype=bool),
        "episode": np.asarray(cols["episode"], dtype=np.int64),
        "step": np.asarray(cols["step"], dtype=np.int64),
        "topic": np.asarray(cols["topic"], dtype=np.int64),
    }
    out["topics"] = np.asarray(topics, dtype=object)
    return out


def episode_table(paths, topic: Optional[str] = None) -> List[dict]:
    """One row per era_msgs/EpisodeSummary: topic, episode, steps, return, outcome
    (name), policy, goal, start_angle, start_velocity."""
    _require_topic(paths, EPISODE_TYPE, "episodes")
    rows = []
    for m in iter_messages(paths, topics=[topic] if topic else None, msgtypes=[EPISODE_TYPE]):
        e = m.msg
        rows.append({"topic": m.topic, "episode": int(e.episode), "steps": int(e.steps),
                     "return": float(e.episode_return),
                     "outcome": OUTCOME_NAMES.get(int(e.outcome), f"UNKNOWN({e.outcome})"),
                     "policy": e.policy, "goal": float(e.goal), "start_angle": float(e.start_angle),
                     "start_velocity": float(e.start_velocity)})
    return rows


def bag_info(path: PathLike) -> dict:
    """What ``ros2 bag info`` shows: storage, files, duration, start, per topic
    type and count (counted from the storage, not only metadata.yaml)."""
    (bag,) = open_bags([path]) if not isinstance(path, (list, tuple)) else open_bags(path)[:1]
    try:
        r = bag.reader
        counts: Dict[int, int] = defaultdict(int)
        try:
            for conn, _, _ in r.messages():
                counts[conn.id] += 1
        except Exception as exc:  # noqa: BLE001
            raise BagError(f"{bag.path}: corrupt bag: {exc}") from exc
        meta = _read_metadata(bag.path)
        return {
            "path": str(bag.path),
            "storage": meta.get("storage_identifier", "?"),
            "version": meta.get("version"),
            "files": [{"path": f["path"], "message_count": f.get("message_count"),
                       "size": (bag.path / f["path"]).stat().st_size
                       if (bag.path / f["path"]).exists() else None}
                      for f in meta.get("files", [])],
            "start_ns": r.start_time if r.message_count else 0,
            "duration_s": (r.duration / 1e9) if r.message_count else 0.0,
            "message_count": sum(counts.values()),
            "metadata_message_count": r.message_count,
            "topics": [{"name": c.topic, "type": c.msgtype, "count": counts.get(c.id, 0),
                        "serialization_format": c.ext.serialization_format}
                       for c in r.connections],
        }
    finally:
        bag.close()


def _read_metadata(path: Path) -> dict:
    from ruamel.yaml import YAML

    try:
        doc = YAML(typ="safe").load((path / "metadata.yaml").read_text())
        return doc["rosbag2_bagfile_information"]
    except Exception as exc:  # noqa: BLE001
        raise BagError(f"{path}: unreadable metadata.yaml: {exc}") from exc


# --------------------------------------------------------------------------- reindex
def _scan_mcap(path: Path) -> Tuple[dict, dict, List[Tuple[int, int, bytes]], bool]:
    """Linear scan of an MCAP file, stopping at the first incomplete record.
    Returns schemas {id: (name, encoding, data)}, channels {id: (topic, schema_id,
    metadata)}, messages [(channel_id, log_time, data)], and whether it was complete."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Footer, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas, channels, msgs = {}, {}, []
    complete = False
    with open(path, "rb") as fh:
        data = fh.read()
    try:
        for rec in StreamReader(BytesIO(data), skip_magic=False, emit_chunks=False).records:
            if isinstance(rec, Schema):
                schemas[rec.id] = (rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel):
                channels[rec.id] = (rec.topic, rec.schema_id, dict(rec.metadata))
            elif isinstance(rec, Message):
                msgs.append((rec.channel_id, rec.log_time, bytes(rec.data)))
            elif isinstance(rec, Footer):
                complete = True
    except (McapError, struct.error, ValueError, EOFError, IndexError):
        pass  # the torn tail of a killed recorder's file: keep what came before
    return schemas, channels, msgs, complete


def reindex(path: PathLike) -> dict:
    """Rebuild a bag's metadata.yaml (and recover its MCAP files) from its storage
    files, e.g. after a recorder was killed. MCAP files are rewritten keeping every
    complete chunk (the original is kept as ``<file>.orig`` when it changed).
    Returns {"files": [...], "message_count": N, "recovered": [files rewritten]}."""
    import sqlite3

    path = Path(path)
    if not path.is_dir():
        raise BagError(f"{path}: not a folder")
    mcaps = sorted(path.glob("*.mcap"), key=_split_index)
    dbs = sorted(path.glob("*.db3"), key=_split_index)
    if not mcaps and not dbs:
        raise BagError(f"{path}: no .mcap or .db3 files to reindex")
    if mcaps and dbs:
        raise BagError(f"{path}: both .mcap and .db3 files: not one bag")
    storage = "mcap" if mcaps else "sqlite3"
    topics: Dict[str, Tuple[str, list]] = {}
    per_file = []
    recovered = []
    for f in (mcaps or dbs):
        if storage == "mcap":
            schemas, channels, msgs, complete = _scan_mcap(f)
            if not channels and not msgs:
                with open(f, "rb") as fh:
                    if fh.read(8) != b"\x89MCAP0\r\n":
                        raise BagError(f"{f}: not an MCAP file (bad magic)")
                # an MCAP killed before its first chunk was flushed: keep an empty, valid file
                _rewrite_mcap(f, topics, {}, [])
                recovered.append(f.name)
                per_file.append((f.name, []))
                continue
            chan_topic = {}
            for cid, (topic, sid, meta) in channels.items():
                name = schemas.get(sid, ("?",))[0]
                topics.setdefault(topic, (name, _parse_qos_yaml(meta.get("offered_qos_profiles", ""))))
                chan_topic[cid] = topic
            if not complete:
                _rewrite_mcap(f, topics, chan_topic, msgs)
                recovered.append(f.name)
            per_file.append((f.name, [(chan_topic[c], ts, len(d)) for c, ts, d in msgs]))
        else:
            try:
                # a read-write open rolls back a killed writer's hot journal (the unflushed part)
                con = sqlite3.connect(f"file:{f}", uri=True)
                con.execute("SELECT count(*) FROM sqlite_master").fetchall()
                trows = con.execute("SELECT id, name, type, offered_qos_profiles FROM topics").fetchall()
                tmap = {}
                for tid, name, typ, qos in trows:
                    topics.setdefault(name, (typ, _parse_qos_yaml(qos)))
                    tmap[tid] = name
                rows = con.execute("SELECT topic_id, timestamp, length(data) FROM messages "
                                   "ORDER BY timestamp").fetchall()
                con.close()
            except sqlite3.DatabaseError as exc:
                raise BagError(f"{f}: not a readable rosbag2 sqlite3 file: {exc}") from exc
            per_file.append((f.name, [(tmap[t], ts, n) for t, ts, n in rows]))
    meta = _metadata_from_scan(path, storage, topics, per_file)
    _write_atomic(path / "metadata.yaml", _dump_yaml(meta))
    info = meta["rosbag2_bagfile_information"]
    return {"files": info["relative_file_paths"], "message_count": info["message_count"],
            "recovered": recovered, "storage": storage}


def _split_index(p: Path) -> Tuple[int, str]:
    stem = p.stem.rsplit("_", 1)
    return (int(stem[1]) if len(stem) == 2 and stem[1].isdigit() else 0, p.name)


def _parse_qos_yaml(text: str) -> list:
    from rosbags.rosbag2.metadata import parse_qos
    from ruamel.yaml import YAML

    if not text:
        return []
    try:
        return parse_qos(YAML(typ="safe").load(text))
    except Exception:  # noqa: BLE001 - QoS is informative only
        return []


def _rewrite_mcap(f: Path, topics, chan_topic, msgs) -> None:
    """Write the recovered messages of ``f`` as a complete MCAP (same name)."""
    store = typestore()
    cls = _mcap_file_class()
    from rosbags.interfaces import (Connection, ConnectionExtRosbag2, MessageDefinition,
                                    MessageDefinitionFormat)
    from rosbags.rosbag2.metadata import dump_qos_v9

    tmp = f.with_name(f.name + ".reindex")
    if tmp.exists():
        tmp.unlink()
    out = cls(tmp, None)
    conns = {}
    for i, (topic, (msgtype, qos)) in enumerate(topics.items(), 1):
        if topic not in chan_topic.values():
            continue
        msgdef, _ = store.generate_msgdef(msgtype, ros_version=2) if msgtype in store.fielddefs else ("", None)
        conn = Connection(id=i, topic=topic, msgtype=msgtype,
                          msgdef=MessageDefinition(MessageDefinitionFormat.MSG, msgdef),
                          digest=store.hash_rihs01(msgtype) if msgtype in store.fielddefs else "",
                          msgcount=0, ext=ConnectionExtRosbag2("cdr", qos), owner=None)
        out.add_msgtype(conn)
        out.add_connection(conn, _dump_yaml(dump_qos_v9(qos)).strip())
        conns[topic] = conn
    for cid, ts, data in msgs:
        out.write(conns[chan_topic[cid]], ts, data)
    out.close(VERSION, "")
    orig = f.with_name(f.name + ".orig")
    os.replace(f, orig)
    os.replace(tmp, f)


def _metadata_from_scan(path: Path, storage: str, topics, per_file) -> dict:
    from rosbags.rosbag2.metadata import dump_qos_v9

    store = typestore()
    counts: Dict[str, int] = defaultdict(int)
    files = []
    for name, msgs in per_file:
        for topic, _, _ in msgs:
            counts[topic] += 1
        ts = [t for _, t, _ in msgs]
        files.append({"path": name,
                      "starting_time": {"nanoseconds_since_epoch": min(ts) if ts else 0},
                      "duration": {"nanoseconds": (max(ts) - min(ts)) if ts else 0},
                      "message_count": len(msgs)})
    starts = [f["starting_time"]["nanoseconds_since_epoch"] for f in files if f["message_count"]]
    ends = [f["starting_time"]["nanoseconds_since_epoch"] + f["duration"]["nanoseconds"]
            for f in files if f["message_count"]]
    return {"rosbag2_bagfile_information": {
        "version": VERSION, "storage_identifier": storage,
        "relative_file_paths": [f["path"] for f in files],
        "duration": {"nanoseconds": (max(ends) - min(starts)) if starts else 0},
        "starting_time": {"nanoseconds_since_epoch": min(starts) if starts else 0},
        "message_count": sum(counts.values()),
        "topics_with_message_count": [
            {"topic_metadata": {"name": t, "type": typ, "serialization_format": "cdr",
                                "offered_qos_profiles": dump_qos_v9(qos),
                                "type_description_hash": store.hash_rihs01(typ) if typ in store.fielddefs else ""},
             "message_count": counts.get(t, 0)} for t, (typ, qos) in topics.items()],
        "compression_format": "", "compression_mode": "",
        "files": files, "custom_data": {"reindexed": "era bag reindex"}, "ros_distro": ROS_DISTRO,
    }}
