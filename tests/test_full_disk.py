"""A full disk never costs a bag: the last complete, indexed file stays readable,
the writer says "disk full", and record_node keeps running without recording."""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import uuid

import pytest

pytest.importorskip("rclpy", reason="needs the built workspace (era_msgs types): source env.sh")

from rclpy.serialization import serialize_message  # noqa: E402

from era_msgs.msg import Transition  # noqa: E402
from era_sim import bag  # noqa: E402
from era_sim.bag import BagError, BagWriter  # noqa: E402
from era_sim.layout import observation_width  # noqa: E402

N = 3
TOPIC = "/transitions"


def _transition(step: int) -> bytes:
    w = observation_width(N)
    return serialize_message(Transition(episode=0, step=step, observation=[0.0] * w, action=1, reward=-0.5,
                                        next_observation=[0.0] * w))


def _writer(path, storage):
    w = BagWriter(path, storage=storage)
    w.add_topic(TOPIC, "era_msgs/msg/Transition", [])
    return w


def _steps(path):
    return bag.read_transitions(path, n=N)["step"].tolist()


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_flush_that_runs_out_of_space_leaves_the_last_complete_bag(tmp_path, monkeypatch, storage):
    path = tmp_path / "b"
    w = _writer(path, storage)
    for i in range(50):
        w.write(TOPIC, _transition(i))
    w.flush()
    assert _steps(path) == list(range(50))
    for i in range(50, 120):
        w.write(TOPIC, _transition(i))
    # the disk is full now: the mcap reservation fails, sqlite's commit fails
    import sqlite3

    from era_sim.bag import storage as storage_mod

    def full(*a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(storage_mod.os, "posix_fallocate", full)
    if storage == "sqlite3":
        class FullConn:
            def __init__(self, conn):
                self._conn = conn

            def commit(self):
                raise sqlite3.OperationalError("database or disk is full")

            def __getattr__(self, name):
                return getattr(self._conn, name)
        w.storage_file.conn = FullConn(w.storage_file.conn)
    with pytest.raises(BagError, match="disk full.*recording stopped, the bag holds everything up to the last flush"):
        w.flush()
    assert w.closed and w.failure.startswith("disk full")
    w.flush()   # a closed bag: nothing more happens
    w.close()
    monkeypatch.undo()
    assert _steps(path) == list(range(50))            # exactly the last flush, indexed and readable
    info = bag.bag_info(path)
    assert info["message_count"] == 50, info


def _tmpfs(path, size="300k"):
    """Mount a small tmpfs at ``path``; None where mounting is not allowed."""
    path.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", f"era-full-{uuid.uuid4().hex[:8]}",
                        str(path)], capture_output=True, text=True)
    return path if r.returncode == 0 else None


def test_a_real_full_tmpfs_stops_the_bag_at_its_last_complete_flush(tmp_path):
    mnt = _tmpfs(tmp_path / "small")
    if mnt is None:
        pytest.skip("mounting a tmpfs is not allowed here (needs root and mount rights); "
                    "the simulated short write above covers the same path")
    try:
        w = _writer(mnt / "b", "mcap")
        flushed, i = 0, 0
        with pytest.raises(BagError, match="disk full"):
            while i < 1_000_000:
                for _ in range(200):
                    w.write(TOPIC, _transition(i))
                    i += 1
                w.flush()
                flushed = i
        assert flushed > 0
        assert _steps(mnt / "b") == list(range(flushed))
        assert bag.bag_info(mnt / "b")["message_count"] == flushed
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)
        shutil.rmtree(mnt, ignore_errors=True)


def test_record_node_says_disk_full_and_the_loop_runs_on(ros, tmp_path, monkeypatch):
    from rclpy.parameter import Parameter as P

    from era_controller.policy_node import PolicyNode
    from era_sim.bag import storage as storage_mod
    from era_sim.record_node import RecordNode
    from era_sim.sim_node import SimNode

    path = tmp_path / "rec"
    rec = ros.add(RecordNode(context=ros.context, parameter_overrides=[
        P("output", value=str(path)), P("flush_period", value=0.05)]))
    sim = ros.add(SimNode(context=ros.context, parameter_overrides=[P("n", value=N), P("seed", value=0)]))
    ros.spin_until(lambda: sim.pub_transition.get_subscription_count() >= 1, what="the recorder to listen")
    ros.add(PolicyNode(context=ros.context, parameter_overrides=[P("n", value=N)]))
    ros.spin_until(lambda: rec.message_count > 200, timeout=30, what="some recording")
    ros.spin_for(0.2)

    def full(*a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(storage_mod.os, "posix_fallocate", full)
    ros.spin_until(lambda: not rec.recording, timeout=10, what="the recorder to stop")
    assert rec.writer.failure.startswith("disk full")
    steps = sim.counters["steps"]
    ros.spin_until(lambda: sim.counters["steps"] > steps + 100, timeout=30, what="the loop to run on")
    monkeypatch.undo()
    kept = _steps(path)    # the bag of the last complete flush reads, indexed
    assert len(kept) > 0 and bag.bag_info(path)["message_count"] >= len(kept)


def test_a_write_that_hits_a_full_disk_aborts_the_bag_and_everything_after_is_one_bag_error(tmp_path):
    """sqlite3 can hit the full disk at an INSERT (its cache spilling), not only
    at a commit; and a topic whose first message comes after that must not
    reach the closed storage (an AttributeError there brought record_node down)."""
    import sqlite3

    path = tmp_path / "b"
    w = _writer(path, "sqlite3")
    for i in range(20):
        w.write(TOPIC, _transition(i))
    w.flush()

    class FullCursor:
        def __init__(self, cur):
            self._cur = cur

        def execute(self, *a, **k):
            raise sqlite3.OperationalError("database or disk is full")

        def __getattr__(self, name):
            return getattr(self._cur, name)
    w.storage_file.cursor = FullCursor(w.storage_file.cursor)
    with pytest.raises(BagError, match="disk full"):
        w.write(TOPIC, _transition(20))
    assert w.closed
    with pytest.raises(BagError, match="is closed .*disk full"):
        w.add_topic("/episodes", "era_msgs/msg/EpisodeSummary", [])
    with pytest.raises(BagError, match="is closed"):
        w.write(TOPIC, _transition(21))
    assert _steps(path) == list(range(20))
