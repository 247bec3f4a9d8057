"""Recovering a bag from its storage files: :func:`reindex` (``era bag reindex``).

A recorder killed with SIGKILL leaves a bag that every reader opens, holding
the messages up to its last flush (see :mod:`era_sim.bag.writer`). Should a
kill land inside the one write of a flush, :func:`reindex` recovers every
complete chunk: it scans the storage files, rewrites each torn MCAP file as a
complete one, and rebuilds metadata.yaml.
"""

from __future__ import annotations

import os
import struct
from collections import defaultdict
from io import BytesIO
from pathlib import Path
from typing import Dict, List, Tuple

from .common import (VERSION, BagError, FileStats, PathLike, TopicStats, dump_yaml, qos_yaml,
                     rosbag2_metadata, typestore, write_atomic)
from .storage import make_connection, mcap_file_class


def _scan_mcap(path: Path) -> Tuple[dict, dict, List[Tuple[int, int, bytes]], bool]:
    """Linear scan of an MCAP file, stopping at the first incomplete record.
    Returns schemas {id: (name, encoding, data)}, channels {id: (topic, schema_id,
    metadata)}, messages [(channel_id, log_time, data)], and whether it was complete:
    its footer read, its closing magic whole, and nothing after it.

    A kill can cut a flush's one write anywhere (the file is then the write's
    first part, the old summary's bytes beyond it, and zeros to the end of the
    blocks the flush reserved), or land after the reservation and before the
    write (the last complete file, then zeros). A chunk record read from such
    a file can hold the write's first part and then old bytes or zeros, which
    may still parse as messages. So a chunk's records count only once the
    message index records the writer puts after every chunk have followed it,
    one per channel with the chunk's timestamps, in any order (the write is a prefix, so the
    chunk before them is whole); or, for a writer that leaves them out, once
    the file has proved complete. A schema or channel seen again (the summary
    repeats them) never replaces the first."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Chunk, Footer, Message, MessageIndex, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    schemas, channels, msgs = {}, {}, []
    footer = False
    pending: list = []          # chunks read, not yet confirmed: (records, {channel: [log times]})
    seen: dict = {}             # the message index records after the last chunk
    with open(path, "rb") as fh:
        data = fh.read()
    bio = BytesIO(data)

    def take(records) -> None:
        for rec in records:
            if isinstance(rec, Schema):
                schemas.setdefault(rec.id, (rec.name, rec.encoding, rec.data))
            elif isinstance(rec, Channel):
                channels.setdefault(rec.id, (rec.topic, rec.schema_id, dict(rec.metadata)))
            elif isinstance(rec, Message) and rec.channel_id in channels:
                msgs.append((rec.channel_id, rec.log_time, bytes(rec.data)))

    try:
        for rec in StreamReader(bio, skip_magic=False, emit_chunks=True).records:
            if isinstance(rec, Chunk):
                inner = breakup_chunk(rec)
                times: Dict[int, list] = defaultdict(list)
                for r in inner:
                    if isinstance(r, Message):
                        times[r.channel_id].append(r.log_time)
                pending.append((inner, {c: sorted(t) for c, t in times.items()}))
                seen = {}
            elif isinstance(rec, MessageIndex) and pending:
                seen[rec.channel_id] = sorted(t for t, _ in rec.records)    # (an index may be in time order)
                if seen == pending[-1][1]:          # the last chunk's index, whole: every chunk so far is
                    for inner, _ in pending:
                        take(inner)
                    pending, seen = [], {}
            elif isinstance(rec, (Schema, Channel)):
                take([rec])
            elif isinstance(rec, Footer):
                footer = True
    except (McapError, struct.error, ValueError, EOFError, IndexError, KeyError):
        # the torn tail of a killed recorder's file: keep what came before
        return schemas, channels, msgs, False
    complete = footer and bio.tell() == len(data)
    if complete:                # a writer without message indexes: its chunks are whole if the file is
        for inner, _ in pending:
            take(inner)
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
                # a read-write open rolls back a killed writer's hot journal (the unflushed part) and
                # replays its write-ahead log (what a checkpoint torn by the kill had not copied)
                wal = f.with_name(f.name + "-wal")
                logged = wal.exists() and wal.stat().st_size > 0
                con = sqlite3.connect(f"file:{f}", uri=True)
                con.execute("SELECT count(*) FROM sqlite_master").fetchall()
                if logged:
                    # everything committed into the .db3 itself, one plain file again: rosbags reads
                    # it immutable, ignoring any log
                    con.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchall()
                    con.execute("PRAGMA journal_mode=DELETE").fetchall()
                    recovered.append(f.name)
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
    meta = _metadata_from_scan(storage, topics, per_file)
    write_atomic(path / "metadata.yaml", dump_yaml(meta))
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
    cls = mcap_file_class()
    tmp = f.with_name(f.name + ".reindex")
    if tmp.exists():
        tmp.unlink()
    out = cls(tmp, None)
    conns = {}
    for i, (topic, (msgtype, qos)) in enumerate(topics.items(), 1):
        if topic not in chan_topic.values():
            continue
        conn = make_connection(store, i, topic, msgtype, qos)
        out.add_msgtype(conn)
        out.add_connection(conn, qos_yaml(qos))
        conns[topic] = conn
    for cid, ts, data in msgs:
        out.write(conns[chan_topic[cid]], ts, data)
    out.close(VERSION, "")
    orig = f.with_name(f.name + ".orig")
    os.replace(f, orig)
    os.replace(tmp, f)


def _metadata_from_scan(storage: str, topics, per_file) -> dict:
    """metadata.yaml of the scanned files: ``topics`` {topic: (type, qos)},
    ``per_file`` [(file name, [(topic, timestamp, size)])]."""
    store = typestore()
    counts: Dict[str, int] = defaultdict(int)
    files = []
    for name, msgs in per_file:
        for topic, _, _ in msgs:
            counts[topic] += 1
        ts = [t for _, t, _ in msgs]
        files.append(FileStats(name, min(ts), max(ts), len(ts)) if ts else FileStats(name))
    return rosbag2_metadata(
        storage, files,
        [TopicStats(t, typ, qos, store.hash_rihs01(typ) if typ in store.fielddefs else "", counts.get(t, 0))
         for t, (typ, qos) in topics.items()],
        {"reindexed": "era bag reindex"})
