"""The storage files of a bag: rosbags' MCAP and sqlite3 writers on a named file,
kept readable at every flush.

MCAP channels embed their schema as a ``ros2msg`` definition with the
dependencies concatenated the way rosbag2 does (``===...`` / ``MSG: pkg/Type``),
so the ``mcap`` library + ``mcap_ros2`` decoder (or Foxglove) decode era_msgs
without this workspace.

An MCAP file's :meth:`flush` closes the pending chunk and writes it, followed
by a complete summary section and footer, in one ``pwrite`` at the end of the
data written so far; the next flush overwrites that summary with the next chunk
and a new summary. So between flushes the file on disk is a complete, indexed
MCAP of everything flushed. A sqlite3 file commits (and checkpoints its WAL) at
every flush.

A full disk never costs the bag: the space a flush needs is reserved
(``posix_fallocate``) before the previous summary is overwritten, so a flush
that cannot complete raises ``OSError`` (``ENOSPC``) with the file on disk
still the complete, indexed one of the previous flush (on filesystems that
overwrite in place: ext4, xfs without reflinks, tmpfs; a copy-on-write one
such as btrfs or ZFS may still need new blocks to overwrite allocated ones); sqlite3 rolls a
failed commit back by itself. Either way the file is then :meth:`abort`-ed
(closed without another write).
"""

from __future__ import annotations

import os
from collections import defaultdict
from io import BytesIO
from pathlib import Path

from .common import VERSION, BagError


class _OffsetBuffer(BytesIO):
    """A BytesIO whose ``tell()`` is a file offset (it holds file bytes from ``base``)."""

    def __init__(self, base: int) -> None:
        super().__init__()
        self.base = base

    def tell(self) -> int:  # noqa: D102
        return self.base + super().tell()

    def close(self) -> None:  # McapWriter.close() closes its bio: keep the bytes
        pass


def mcap_file_class():
    """The class of an MCAP storage file (rosbags imported on first use)."""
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
            # every block this write needs, before a byte of the good summary goes:
            # out of space here leaves the file as the previous flush made it
            os.posix_fallocate(self.fd, self.bio.base, len(buf))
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


def sqlite_file_class():
    """The class of a sqlite3 storage file (rosbags imported on first use)."""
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

        def abort(self) -> None:
            """Close without committing (a failed flush: sqlite rolls it back)."""
            try:
                self.conn.rollback()
            finally:
                self.conn.close()

        def close(self, version: int, metadata: str) -> None:
            self.cursor.execute("INSERT INTO metadata(metadata_version, metadata) VALUES(?, ?)",
                                (version, metadata))
            self.conn.commit()
            self.conn.execute("PRAGMA journal_mode=DELETE").fetchall()  # one plain file again
            self.conn.close()

    return Sqlite3File


def make_connection(store, cid: int, topic: str, msgtype: str, offered_qos: list, owner=None):
    """A rosbags Connection of ``topic`` for the storage files: its ``msgtype``'s
    ``ros2msg`` definition and RIHS01 hash from ``store`` (empty for a type
    ``store`` does not know), CDR, with the publishers' offered QoS profiles."""
    from rosbags.interfaces import (Connection, ConnectionExtRosbag2, MessageDefinition,
                                    MessageDefinitionFormat)

    known = msgtype in store.fielddefs
    msgdef, _ = store.generate_msgdef(msgtype, ros_version=2) if known else ("", None)
    return Connection(id=cid, topic=topic, msgtype=msgtype,
                      msgdef=MessageDefinition(MessageDefinitionFormat.MSG, msgdef),
                      digest=store.hash_rihs01(msgtype) if known else "",
                      msgcount=0, ext=ConnectionExtRosbag2("cdr", offered_qos), owner=owner)
