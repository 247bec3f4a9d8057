"""Writing a bag: :class:`BagWriter` (what record_node drives) and the bag's name.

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
:func:`~era_sim.bag.recovery.reindex` (``era bag reindex``) recovers every
complete chunk.
"""

from __future__ import annotations

import datetime as _dt
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence

from .common import (EPISODE_TYPE, STORAGES, VERSION, BagError, FileStats, PathLike, TopicStats,
                     dump_yaml, normalize_type, qos_yaml, rosbag2_metadata, typestore, write_atomic)
from .storage import make_connection, mcap_file_class, sqlite_file_class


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
class TopicCounter:
    """Messages and payload bytes written to one topic."""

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
        self._cls = mcap_file_class() if storage == "mcap" else sqlite_file_class()
        self.topics: Dict[str, _Conn] = {}  # topic -> connection
        self.counters: Dict[str, TopicCounter] = defaultdict(TopicCounter)
        self.files: List[FileStats] = []
        self._file = None
        self._file_episodes = 0
        self._last_ts = 0
        self.closed = False
        self.failure: Optional[str] = None   # why the bag was aborted (a full disk), if it was
        self._open_file()

    # -- files
    def _open_file(self) -> None:
        name = f"{self.path.name}_{len(self.files)}{STORAGES[self.storage]}"
        self._file = self._cls(self.path / name, None)
        self.files.append(FileStats(name))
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
        msgtype = normalize_type(msgtype)
        if self.closed:
            raise BagError(f"bag {self.path} is closed" + (f" ({self.failure})" if self.failure else ""))
        if topic in self.topics:
            raise BagError(f"topic {topic} is already in the bag")
        if msgtype not in self.store.fielddefs:
            raise BagError(f"unknown message type {msgtype} (not in the typestore)")
        conn = make_connection(self.store, len(self.topics) + 1, topic, msgtype, list(offered_qos), owner=self)
        c = _Conn(topic, msgtype, conn, qos_yaml(offered_qos))
        self.topics[topic] = c
        self.counters[topic]  # noqa: B018 - listed in the counters even with no message
        self._guarded(self._register, c)

    # -- messages
    def write(self, topic: str, data: bytes, timestamp: Optional[int] = None) -> None:
        """Write one serialized (CDR) message. Timestamps (receive time, ns) are made
        strictly increasing, so every reader's time order is the arrival order."""
        if self.closed:
            raise BagError(f"bag {self.path} is closed" + (f" ({self.failure})" if self.failure else ""))
        c = self.topics.get(topic)
        if c is None:
            raise BagError(f"topic {topic} was not added to the bag")
        ts = time.time_ns() if timestamp is None else int(timestamp)
        ts = max(ts, self._last_ts + 1)
        self._last_ts = ts
        self._guarded(self._file.write, c.conn, ts, data)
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
            self._guarded(self.split)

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

    @property
    def storage_file(self):
        """The open storage file (None once closed): for fault-injection tests."""
        return self._file

    def _guarded(self, fn, *args):
        """``fn(*args)`` on the storage; a failure (a full disk: ``OSError``,
        sqlite3's ``database or disk is full``) aborts the bag and is raised as
        one :class:`BagError` naming the cause."""
        try:
            return fn(*args)
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 - OSError, sqlite3.Error: the cause is named
            if not self.closed:
                self.abort(exc)
            raise BagError(f"bag {self.path}: {self.failure}; recording stopped, the bag holds "
                           "everything up to the last flush") from exc

    def flush(self) -> None:
        """Make everything written so far durable and readable (see the module doc).

        A flush that fails (a full disk: ``OSError`` ``ENOSPC``; sqlite3's
        ``database or disk is full``) aborts the bag: it is closed without
        another write, so its files and metadata stay those of the last flush
        that completed, and :attr:`failure` says why. Raises
        :class:`BagError` naming the cause."""
        if self.closed:
            return
        self._guarded(self._file.flush, self.metadata_text())
        self._guarded(self.write_metadata)

    def abort(self, cause: BaseException) -> None:
        """Stop writing at once: close the file without writing to it again."""
        import errno
        import sqlite3

        full = (isinstance(cause, OSError) and cause.errno in (errno.ENOSPC, errno.EDQUOT)) or (
            isinstance(cause, sqlite3.OperationalError) and "full" in str(cause))
        self.failure = ("disk full" if full else "write failed") + f" ({type(cause).__name__}: {cause})"
        self.closed = True
        try:
            self._file.abort()
        except Exception:  # noqa: BLE001 - already failing; the bag on disk is what counts
            pass
        self._file = None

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
        """The bag's metadata.yaml content (an empty file left by a split is not listed)."""
        files = [f for f in self.files if f.count or len(self.files) == 1]
        topics = [TopicStats(c.topic, c.msgtype, c.conn.ext.offered_qos_profiles, c.conn.digest,
                             self.counters[c.topic].messages) for c in self.topics.values()]
        return rosbag2_metadata(self.storage, files, topics, {"recorder": "era_sim.record_node"})

    def metadata_text(self) -> str:
        return dump_yaml(self.metadata()["rosbag2_bagfile_information"])

    def write_metadata(self) -> None:
        write_atomic(self.path / "metadata.yaml", dump_yaml(self.metadata()))

    def summary_line(self) -> str:
        per = ", ".join(f"{t}={c.messages} msgs/{c.bytes} B" for t, c in self.counters.items())
        return (f"{self.message_count} messages in {len(self.files)} file(s) of {self.path}: "
                f"{per}")
