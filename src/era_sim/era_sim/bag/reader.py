"""Reading ERA bags, without ROS.

:func:`open_bags` / :func:`iter_messages` (deserialized with the typestore),
:func:`read_transitions` (numpy arrays for learners), :func:`episode_table`,
:func:`bag_info`. Everything that is not a usable ERA bag is refused with
:class:`~era_sim.bag.common.BagError` (a ValueError) that says why.
"""

from __future__ import annotations

import os
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, Iterable, Iterator, List, Optional, Sequence, Union

import numpy as np

from ..layout import observation_width
from .common import (EPISODE_TYPE, OUTCOME_NAMES, TRANSITION_TYPE, BagError, PathLike, legacy_type,
                     normalize_type, typestore)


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
                    if any(path.glob("*.mcap")) else
                    # rosbags opens a .db3 immutable, ignoring its write-ahead log: a kill inside a flush's
                    # checkpoint leaves the .db3 torn, and the log holds what recovers it
                    " (a recorder killed inside a flush's checkpoint? `era bag reindex` replays its "
                    "write-ahead log)" if any(path.glob("*.db3-wal")) else "")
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
                        msg = _legacy(store, data, conn.msgtype)
                        if msg is None:
                            raise BagError(f"{bag.path}: a {conn.msgtype} message on {conn.topic} "
                                           f"does not deserialize: {exc}") from exc
                    yield BagMessage(conn.topic, conn.msgtype, ts, msg, bytes(data) if raw else b"")
            except BagError:
                raise
            except Exception as exc:  # noqa: BLE001 - corrupt storage
                raise BagError(f"{bag.path}: corrupt bag: {exc}") from exc
        finally:
            bag.close()


def _legacy(store, data, msgtype: str):
    """A message of a bag recorded before the energy fields, read with its v1
    definition (the fields added since are absent), or None."""
    old = legacy_type(msgtype)
    if old is None:
        return None
    try:
        return store.deserialize_cdr(data, old)
    except Exception:  # noqa: BLE001 - not that either: the caller reports the current error
        return None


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


#: the largest episode number the transition arrays (int64) hold
_INT64_MAX = int(np.iinfo(np.int64).max)


def read_transitions(paths, n: Optional[int] = None, topic: Optional[str] = None) -> Dict[str, np.ndarray]:
    """Every era_msgs/Transition of the bags as arrays: ``obs`` (N, width), ``action``,
    ``reward``, ``next_obs``, ``terminated``, ``truncated``, ``episode``, ``step``
    (and ``topic``, the topic index into ``topics`` for multi-arm bags).

    ``n``: the arm's springs, checked against the observation width (:mod:`era_sim.layout`).
    Bags without transitions, with observations of another width, with an
    action out of range or a non-finite number (a corrupt bag) are refused.
    """
    _require_topic(paths, TRANSITION_TYPE, "transitions")
    cols = {k: [] for k in ("obs", "action", "reward", "next_obs", "terminated", "truncated",
                            "episode", "step", "topic")}
    topics: List[str] = []
    width = None if n is None else observation_width(int(n))
    actions = None      # 2^n, once n is known (given, or from the first observation's width)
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
        if actions is None:
            springs = n if n is not None else next((k for k in range(1, 17) if observation_width(k) == width), None)
            actions = 1 << springs if springs else None
        if (actions is not None and not 0 <= int(t.action) < actions) or not (
                np.all(np.isfinite(t.observation)) and np.all(np.isfinite(t.next_observation))
                and np.isfinite(t.reward)):
            raise BagError(f"transition episode {t.episode} step {t.step} on {m.topic}: action {t.action} "
                           f"out of range [0, {actions}) or a non-finite value: a corrupt or foreign bag")
        if not 0 <= int(t.episode) <= _INT64_MAX:      # uint64 on the wire; the arrays are int64
            raise BagError(f"transition episode {t.episode} step {t.step} on {m.topic}: episode number past "
                           f"2^63 - 1: a corrupt or foreign bag")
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
