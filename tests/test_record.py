"""record_node + era_sim.bag: lockstep runs recorded in-process and read back
with rosbags and with the independent ``mcap`` reader; splits, storage, crash
safety (SIGKILL / SIGINT of a recorder process) and refusals."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import math

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy", reason="needs the built workspace: source env.sh")
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from era_msgs.msg import Transition  # noqa: E402
from era_sim import bag  # noqa: E402
from era_sim.bag import BagError, BagWriter, make_qos  # noqa: E402
from era_sim.record_node import DEFAULT_TOPICS, KNOWN_TYPES, LATCHED, RecordNode, msg_class  # noqa: E402
from era_sim.sim_node import SimNode  # noqa: E402
from era_controller.policy_node import PolicyNode  # noqa: E402

from _era_helpers import stress_report  # noqa: E402

N = 3


def P(name, value):
    return Parameter(name, value=value)


class Collector:
    """A separate subscriber: every message of the recorded topics, serialized, in order,
    plus the deserialized transitions."""

    def __init__(self, ros, topics=DEFAULT_TOPICS):
        self.node = ros.node("collector")
        self.raw = {}
        for t in topics:
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if t in LATCHED
                             else DurabilityPolicy.VOLATILE)
            self.raw["/" + t] = []
            self.node.create_subscription(msg_class(KNOWN_TYPES[t]), "/" + t,
                                          self.raw["/" + t].append, qos, raw=True)
        self.transitions = []
        self.node.create_subscription(Transition, "/transitions", self.transitions.append,
                                      QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE))


def recorder(ros, path, **params):
    overrides = [P("output", str(path))] + [P(k, v) for k, v in params.items()]
    return ros.add(RecordNode(context=ros.context, parameter_overrides=overrides))


def run_loop(ros, episodes, seed=0):
    """A lockstep sim_node (n=3); it waits at step 0 until a policy_node is added
    (start_policy), so the listeners can be matched first and see the whole run."""
    sim = ros.add(SimNode(context=ros.context, parameter_overrides=[
        P("n", N), P("episodes", episodes), P("seed", seed), P("starts", "train")]))
    return sim


def start_policy(ros):
    return ros.add(PolicyNode(context=ros.context, parameter_overrides=[P("n", N)]))


def record_run(ros, path, episodes=3, **params):
    col = Collector(ros)
    rec = recorder(ros, path, flush_period=0.1, **params)
    sim = run_loop(ros, episodes)
    ros.spin_until(lambda: sim.pub_transition.get_subscription_count() >= 2
                   and sim.pub_episode.get_subscription_count() >= 2
                   and sim.pub_joint.get_subscription_count() >= 2, what="listeners")
    start_policy(ros)

    def caught_up():
        if not (sim.done and len(col.raw["/episodes"]) == episodes):
            return False
        counts = rec.writer.counters
        return all(counts[t].messages == len(v) for t, v in col.raw.items() if v) and \
            len(col.transitions) == len(col.raw["/transitions"])

    ros.spin_until(caught_up, timeout=30, what="the recorder to catch up")
    ros.spin_for(0.1)
    assert caught_up()
    ros.remove(rec)  # closes the bag
    return col, sim


def mcap_messages(files):
    """Every message of the MCAP files, decoded by mcap_ros2 (no workspace types)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = []
    for f in files:
        with open(f, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
                out.append((channel.topic, schema.name, schema.encoding, message, decoded))
    return out


def bag_files(path):
    meta = yaml.safe_load((Path(path) / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return meta, [Path(path) / f for f in meta["relative_file_paths"]]


def check_same_as_collected(path, col):
    """Every collected message is in the bag, in order, byte for byte (rosbags)
    and field for field (mcap + mcap_ros2 for MCAP)."""
    by_topic = {}
    for m in bag.iter_messages(path, raw=True):
        by_topic.setdefault(m.topic, []).append(m)
    for topic, msgs in col.raw.items():
        got = [m.raw for m in by_topic.get(topic, [])]
        assert len(got) == len(msgs), f"{topic}: {len(got)} in the bag, {len(msgs)} published"
        assert got == [bytes(x) for x in msgs], f"{topic}: content or order differs"
    tr = bag.read_transitions(path, n=N)
    exp = col.transitions
    assert len(tr["step"]) == len(exp) > 0
    assert tr["episode"].tolist() == [t.episode for t in exp]
    assert tr["step"].tolist() == [t.step for t in exp]
    assert tr["action"].tolist() == [t.action for t in exp]
    assert tr["reward"].tolist() == [t.reward for t in exp]
    assert np.array_equal(tr["obs"], np.array([t.observation for t in exp]))
    assert np.array_equal(tr["next_obs"], np.array([t.next_observation for t in exp]))
    assert tr["terminated"].tolist() == [t.terminated for t in exp]
    assert tr["truncated"].tolist() == [t.truncated for t in exp]
    return tr


def test_lockstep_run_is_recorded_completely_and_read_back_by_rosbags_and_mcap(ros, tmp_path):
    path = tmp_path / "run"
    col, sim = record_run(ros, path, episodes=3)
    tr = check_same_as_collected(path, col)
    assert sim.counters["steps"] == len(tr["step"])
    meta, files = bag_files(path)
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert [f.name for f in files] == ["run_0.mcap"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    assert counts == {t: len(v) for t, v in col.raw.items()}
    assert meta["message_count"] == sum(counts.values())
    tm = {t["topic_metadata"]["name"]: t["topic_metadata"] for t in meta["topics_with_message_count"]}
    assert tm["/transitions"]["type"] == "era_msgs/msg/Transition"
    assert tm["/transitions"]["type_description_hash"].startswith("RIHS01_")
    # offered QoS of the publisher, as rosutil defines it (DDS discovery carries no
    # history depth: rosbag2 records 0 there too)
    (q,) = tm["/transitions"]["offered_qos_profiles"]
    assert (q["reliability"], q["durability"]) == ("reliable", "volatile")
    (q,) = tm["/actuator_state"]["offered_qos_profiles"]
    assert (q["reliability"], q["durability"]) == ("reliable", "transient_local")
    # the independent reader: schemas embedded as ros2msg, era_msgs decoded without the workspace
    got = mcap_messages(files)
    trans = [d for topic, name, enc, _, d in got if topic == "/transitions"]
    assert {(name, enc) for topic, name, enc, _, _ in got if topic == "/transitions"} == \
        {("era_msgs/msg/Transition", "ros2msg")}
    assert [(d.episode, d.step, d.action, d.reward, list(d.observation)) for d in trans] == \
        [(t.episode, t.step, t.action, t.reward, list(t.observation)) for t in col.transitions]
    times = [m.log_time for _, _, _, m, _ in got]
    assert times == sorted(times) and len(set(times)) == len(times)
    eps = [d for topic, _, _, _, d in got if topic == "/episodes"]
    assert [e.episode for e in eps] == [0, 1, 2]
    # the episode table
    table = bag.episode_table(path)
    assert [(r["episode"], r["steps"], r["policy"]) for r in table] == \
        [(e.episode, e.steps, e.policy) for e in eps]
    assert all(r["outcome"] in bag.OUTCOME_NAMES.values() for r in table)
    assert [r["return"] for r in table] == [e.episode_return for e in eps]
    info = bag.bag_info(path)
    assert info["message_count"] == meta["message_count"] and info["storage"] == "mcap"


def test_sqlite3_storage(ros, tmp_path):
    path = tmp_path / "sq"
    col, _ = record_run(ros, path, episodes=2, storage="sqlite3")
    meta, files = bag_files(path)
    assert meta["storage_identifier"] == "sqlite3" and [f.name for f in files] == ["sq_0.db3"]
    check_same_as_collected(path, col)


def test_split_by_episodes_gives_files_of_one_bag_all_readable(ros, tmp_path):
    path = tmp_path / "split"
    col, _ = record_run(ros, path, episodes=4, max_episodes=1)
    meta, files = bag_files(path)
    assert [f.name for f in files] == [f"split_{i}.mcap" for i in range(4)]
    assert sorted(p.name for p in path.iterdir()) == sorted([f.name for f in files] + ["metadata.yaml"])
    check_same_as_collected(path, col)
    # each file holds one episode's summary, and each is a complete MCAP on its own
    for i, f in enumerate(files):
        eps = [d.episode for topic, _, _, _, d in mcap_messages([f]) if topic == "/episodes"]
        assert eps == [i]
        assert meta["files"][i]["message_count"] == len(mcap_messages([f]))


def test_never_overwrites(ros, tmp_path):
    path = tmp_path / "taken"
    path.mkdir()
    with pytest.raises(BagError, match="exists already"):
        RecordNode(context=ros.context, parameter_overrides=[P("output", str(path))])
    with pytest.raises(BagError, match="exists already"):
        BagWriter(path)
    # with no output given: a new timestamped name, never an existing one
    first = bag.new_bag_path("", tmp_path)
    first.mkdir()
    second = bag.new_bag_path("", tmp_path)
    assert second != first and not second.exists() and second.name.startswith(first.name)
    assert first.name.startswith("rosbag2_")


def test_split_by_size_and_truncated_file_refused(tmp_path):
    store = bag.typestore()
    T, H, Tm = (store.types[k] for k in ("era_msgs/msg/Transition", "std_msgs/msg/Header",
                                          "builtin_interfaces/msg/Time"))
    w = BagWriter(tmp_path / "sz", max_bag_size=20_000)
    w.add_topic("/transitions", "era_msgs/msg/Transition", [make_qos(depth=1000)])
    for i in range(300):
        m = T(header=H(stamp=Tm(sec=0, nanosec=0), frame_id="j"), episode=0, step=i,
              observation=np.full(9, float(i)), action=1, reward=0.5, next_observation=np.zeros(9),
              terminated=False, truncated=False)
        w.write("/transitions", bytes(store.serialize_cdr(m, "era_msgs/msg/Transition")))
        if i % 10 == 9:
            w.flush()  # as the recorder does every flush_period: one chunk each
    w.close()
    meta, files = bag_files(tmp_path / "sz")
    assert len(files) >= 3
    # the limit counts messages; the summary section (schemas, index, metadata) comes on top
    assert all(f.stat().st_size < 20_000 + 6_000 for f in files)
    assert bag.read_transitions(tmp_path / "sz")["step"].tolist() == list(range(300))
    # a file cut in the middle: refused with a clear error, and reindex recovers its chunks
    data = files[0].read_bytes()
    files[0].write_bytes(data[: len(data) // 2])
    with pytest.raises(BagError, match="cannot read the bag|corrupt"):
        bag.read_transitions(tmp_path / "sz")
    res = bag.reindex(tmp_path / "sz")
    assert res["recovered"] == [files[0].name]
    steps = bag.read_transitions(tmp_path / "sz")["step"].tolist()
    assert 0 < len(steps) < 300 and steps == sorted(steps)


def test_a_flush_cut_anywhere_is_recovered_by_reindex(tmp_path):
    """A SIGKILL can cut a flush's one pwrite short at any page boundary, after
    the flush reserved its blocks (posix_fallocate): the file is then the new
    chunk, summary and footer up to the cut, the old summary's bytes beyond it,
    and zeros to the reserved end; a kill before the write leaves the last
    complete file and then zeros. Every such file is read, or reindex gives back
    a prefix of the messages holding at least the first flush's, intact (every
    cut in the last 64 bytes, where the footer and closing magic lie, the cut
    before the write, and one in 97 between; seen in CI and in make stress: the
    footer whole but its closing magic cut, and the old file with zeros after)."""
    store = bag.typestore()
    T, H, Tm = (store.types[k] for k in ("era_msgs/msg/Transition", "std_msgs/msg/Header",
                                          "builtin_interfaces/msg/Time"))
    w = BagWriter(tmp_path / "b")
    w.add_topic("/transitions", "era_msgs/msg/Transition")
    snaps = []
    for i in range(40):
        m = T(header=H(stamp=Tm(sec=0, nanosec=0), frame_id="j"), episode=0, step=i,
              observation=np.full(9, float(i)), action=1, reward=0.5, next_observation=np.zeros(9),
              terminated=False, truncated=False)
        w.write("/transitions", bytes(store.serialize_cdr(m, "era_msgs/msg/Transition")), timestamp=i + 1)
        if i % 20 == 19:
            w.flush()
            snaps.append(next((tmp_path / "b").glob("*.mcap")).read_bytes())
    name = next((tmp_path / "b").glob("*.mcap")).name
    meta = (tmp_path / "b" / "metadata.yaml").read_bytes()
    w.close()
    old, new = snaps
    start = next(i for i, (a, b) in enumerate(zip(old, new)) if a != b)  # where the second flush wrote
    cuts = sorted(set(range(start, len(new) - 64, 97)) | set(range(len(new) - 64, len(new) + 1)) | {start})
    kinds = set()
    for cut in cuts:
        d = tmp_path / f"cut{cut}"
        d.mkdir()
        (d / "metadata.yaml").write_bytes(meta)
        torn = new[:cut] + old[cut:]
        (d / name).write_bytes(torn + bytes(len(new) - len(torn)))        # zeros to the reserved end
        try:
            steps = bag.read_transitions(d)["step"].tolist()
            kinds.add("read")
        except BagError as exc:
            assert "era bag reindex" in str(exc), exc
            bag.reindex(d)
            steps = bag.read_transitions(d)["step"].tolist()
            kinds.add("reindexed")
        assert len(steps) >= 20 and steps == list(range(len(steps))), (cut, steps)
    assert kinds == {"read", "reindexed"}


def write_bag(path, topics):
    store = bag.typestore()
    w = BagWriter(path)
    for topic, msgtype, msg in topics:
        w.add_topic(topic, msgtype)
        w.write(topic, bytes(store.serialize_cdr(msg, msgtype)))
    w.close()


def test_foreign_corrupt_and_non_bags_are_refused_clearly(tmp_path):
    store = bag.typestore()
    # not a bag
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match="not a rosbag2 bag"):
        bag.read_transitions(tmp_path / "empty")
    with pytest.raises(BagError, match="no such bag"):
        bag.episode_table(tmp_path / "nope")
    # a bag without the needed topics
    String = store.types["std_msgs/msg/String"]
    write_bag(tmp_path / "other", [("/chatter", "std_msgs/msg/String", String(data="hi"))])
    with pytest.raises(BagError, match="no era_msgs/msg/Transition topic"):
        bag.read_transitions(tmp_path / "other")
    with pytest.raises(BagError, match="no era_msgs/msg/EpisodeSummary topic"):
        bag.episode_table(tmp_path / "other")
    # a foreign bag: 'transitions' of another type
    write_bag(tmp_path / "foreign", [("/transitions", "std_msgs/msg/String", String(data="x"))])
    with pytest.raises(BagError, match="has type std_msgs/msg/String.*not an ERA bag"):
        bag.read_transitions(tmp_path / "foreign")
    # another arm size: observation width 2n+3 = 9 is not n=5's 13
    T, H, Tm = (store.types[k] for k in ("era_msgs/msg/Transition", "std_msgs/msg/Header",
                                          "builtin_interfaces/msg/Time"))
    t = T(header=H(stamp=Tm(sec=0, nanosec=0), frame_id=""), episode=0, step=0, observation=np.zeros(9),
          action=0, reward=0.0, next_observation=np.zeros(9), terminated=False, truncated=False)
    write_bag(tmp_path / "n3", [("/transitions", "era_msgs/msg/Transition", t)])
    assert bag.read_transitions(tmp_path / "n3", n=3)["obs"].shape == (1, 9)
    with pytest.raises(BagError, match="width 9.*n=5"):
        bag.read_transitions(tmp_path / "n3", n=5)
    # an episode number past int64 (a flipped bit of the uint64: found by make fuzz) is refused; the last
    # one int64 holds is read
    for episode, ok in ((2**63 - 1, True), (2**63, False), (2**64 - 1, False)):
        t.episode = episode
        write_bag(tmp_path / f"e{episode}", [("/transitions", "era_msgs/msg/Transition", t)])
        if ok:
            assert bag.read_transitions(tmp_path / f"e{episode}", n=3)["episode"].tolist() == [episode]
        else:
            with pytest.raises(BagError, match="episode number past 2\\^63 - 1"):
                bag.read_transitions(tmp_path / f"e{episode}", n=3)
    t.episode = 0
    # garbage where the MCAP was
    (tmp_path / "n3" / "n3_0.mcap").write_bytes(b"\x00not an mcap file at all" * 10)
    with pytest.raises(BagError, match="cannot read the bag"):
        bag.read_transitions(tmp_path / "n3")
    # a folder of bags: read together; one bad bag refuses the lot
    with pytest.raises(BagError):
        bag.read_transitions(tmp_path)


def _record_process(path, flush_period=0.1, storage="mcap"):
    env = dict(os.environ)
    from era_sim.dds import in_loopback_setup

    assert in_loopback_setup(env) and env.get("ROS_DOMAIN_ID")
    return subprocess.Popen([sys.executable, "-m", "era_sim.record_node", "--ros-args",
                             "-p", f"output:={path}", "-p", f"flush_period:={flush_period}",
                             "-p", f"storage:={storage}"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)


_LAST_PARSE = {}


def _flushed_count(path, topic="/transitions"):
    """Messages of ``topic`` in metadata.yaml; parsed at most every 50 ms, so a
    spin_until on it does not starve the loop it waits for."""
    key = (str(path), topic)
    last = _LAST_PARSE.get(key)
    if last is not None and time.monotonic() - last[0] < 0.05:
        return last[1]
    try:
        meta = yaml.load((path / "metadata.yaml").read_text(), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
        meta = meta["rosbag2_bagfile_information"]
    except (OSError, TypeError, KeyError):
        _LAST_PARSE[key] = (time.monotonic(), 0)
        return 0
    count = sum(t["message_count"] for t in meta["topics_with_message_count"]
                if t["topic_metadata"]["name"] == topic)
    _LAST_PARSE[key] = (time.monotonic(), count)
    return count


def _loop_with_process_recorder(ros, proc, episodes):
    col = Collector(ros)
    sim = run_loop(ros, episodes)
    # the run starts once the recorder process listens to everything we compare
    ros.spin_until(lambda: proc.poll() is None and sim.pub_transition.get_subscription_count() >= 2
                   and sim.pub_episode.get_subscription_count() >= 2
                   and sim.pub_state.get_subscription_count() >= 2, timeout=30,
                   what="the recorder process to subscribe")
    start_policy(ros)
    return col, sim


@pytest.mark.fault
@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_sigkilled_recorder_leaves_a_readable_prefix(ros, tmp_path, storage):
    path = tmp_path / "killed"
    proc = _record_process(path, storage=storage)
    try:
        col, sim = _loop_with_process_recorder(ros, proc, episodes=0)  # runs until we stop
        ros.spin_until(lambda: _flushed_count(path) >= 200, timeout=30, what="flushed transitions")
        ros.spin_for(0.05)
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=10) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
    try:
        tr = bag.read_transitions(path, n=N)
    except bag.BagError as exc:
        # the kill landed inside a flush's one write (MCAP, the module doc) or inside its
        # checkpoint (sqlite3: rosbags reads the .db3 ignoring its write-ahead log; seen once
        # in a fresh-clone make test): the error says so, and reindex recovers every complete
        # chunk, or replays the log (test_a_torn_sqlite_checkpoint_... below, deterministically)
        assert "era bag reindex" in str(exc), exc
        bag.reindex(path)
        tr = bag.read_transitions(path, n=N)
    k = len(tr["step"])
    same = sum(1 for t, e, st in zip(col.transitions, tr["episode"], tr["step"]) if (t.episode, t.step) == (e, st))
    stress_report(f"sigkilled_recorder_{storage}", published=k, received=same)  # the prefix, intact
    assert k >= 200 and k <= len(col.transitions)
    assert [(e, s) for e, s in zip(tr["episode"], tr["step"])] == \
        [(t.episode, t.step) for t in col.transitions[:k]]
    assert tr["reward"].tolist() == [t.reward for t in col.transitions[:k]]
    if storage == "sqlite3":
        return
    # the killed bag's MCAP is complete (indexed) for the independent reader too
    _, files = bag_files(path)
    trans = [d for topic, _, _, _, d in mcap_messages(files) if topic == "/transitions"]
    assert len(trans) >= k and [d.step for d in trans[:k]] == tr["step"].tolist()
    assert "bag " not in proc.stdout.read()  # no clean shutdown happened


def test_a_torn_sqlite_checkpoint_is_named_and_reindex_replays_the_log(tmp_path):
    """A recorder killed inside a flush's checkpoint leaves a .db3 whose pages are
    half copied from its write-ahead log; rosbags opens a .db3 immutable, ignoring
    the log, so the bag cannot be read. Made here on purpose: 50 messages flushed,
    70 more committed to the log, the process gone without a checkpoint, and every
    page the log holds overwritten with junk in the .db3 (a checkpoint torn at its
    worst). The error names `era bag reindex`, which replays the log: all 120."""
    import struct
    import textwrap

    path = tmp_path / "torn"
    db = path / "torn_0.db3"
    code = textwrap.dedent(f"""
        import os, sqlite3
        from rclpy.serialization import serialize_message
        from era_msgs.msg import Transition
        from era_sim.bag import BagWriter
        from era_sim.layout import observation_width
        w = observation_width({N})
        msg = lambda i: serialize_message(Transition(episode=0, step=i, observation=[0.0] * w, action=1,
                                                     reward=-0.5, next_observation=[0.0] * w))
        b = BagWriter({str(path)!r}, storage="sqlite3")
        b.add_topic("/transitions", "era_msgs/msg/Transition", [])
        for i in range(50):
            b.write("/transitions", msg(i), timestamp=i + 1)
        b.flush()
        con = sqlite3.connect({str(db)!r})          # a second writer of the same file
        (tid,), = con.execute("SELECT id FROM topics").fetchall()
        con.executemany("INSERT INTO messages(topic_id, timestamp, data) VALUES(?, ?, ?)",
                        [(tid, i + 1, msg(i)) for i in range(50, 120)])
        con.commit()
        os._exit(0)                                  # as a SIGKILL: no close, no checkpoint
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    log = (path / "torn_0.db3-wal").read_bytes()
    page = struct.unpack(">I", log[8:12])[0]
    pages = {struct.unpack(">I", log[o:o + 4])[0] for o in range(32, len(log) - 24 - page + 1, 24 + page)}
    assert 1 in pages and len(pages) > 3
    with open(db, "r+b") as fh:
        for pg in pages:
            fh.seek((pg - 1) * page)
            fh.write(b"\xa5" * page)
    with pytest.raises(bag.BagError, match=r"killed inside a flush's checkpoint\? `era bag reindex` replays"):
        bag.read_transitions(path, n=N)
    info = bag.reindex(path)
    assert info["message_count"] == 120 and info["recovered"] == ["torn_0.db3"]
    assert sorted(p.name for p in path.iterdir()) == ["metadata.yaml", "torn_0.db3"]     # one plain file
    assert bag.read_transitions(path, n=N)["step"].tolist() == list(range(120))


@pytest.mark.fault
def test_sigint_finishes_the_bag_cleanly(ros, tmp_path):
    path = tmp_path / "clean"
    proc = _record_process(path, flush_period=0.2)
    try:
        col, sim = _loop_with_process_recorder(ros, proc, episodes=2)
        ros.spin_until(lambda: sim.done and len(col.raw["/episodes"]) == 2, timeout=30, what="2 episodes")
        # give the recorder time to have received everything, then Ctrl-C
        ros.spin_until(lambda: _flushed_count(path, "/episodes") == 2, timeout=10, what="the flush")
        ros.spin_for(0.3)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    out = proc.stdout.read()
    assert f"bag {path}:" in out and "/transitions:" in out and "lost 0" in out, out
    meta, files = bag_files(path)
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    assert counts["/transitions"] == len(col.transitions) == sim.counters["steps"]
    assert counts["/episodes"] == 2
    assert meta["message_count"] == sum(counts.values()) == len(mcap_messages(files))
    tr = bag.read_transitions(path, n=N)
    stress_report("sigint_recorder", published=sim.counters["steps"], received=len(tr["step"]))
    assert tr["step"].tolist() == [t.step for t in col.transitions]


def test_closed_loop_record_flag_and_era_bag_commands(tmp_path, capfd):
    from era_controller import cli

    path = tmp_path / "demo"
    assert cli.main(["run", "--n", "3", "--episodes", "3", "--seed", "0", "--quiet",
                     "--record", str(path)]) == 0
    out = capfd.readouterr().out
    assert f"in {path} (mcap, 1 file(s))" in out
    steps = int(out.split("summary:")[1].split("control steps")[0].split()[-1])
    tr = bag.read_transitions(path, n=N)
    assert len(tr["step"]) == steps and sorted(set(tr["episode"].tolist())) == [0, 1, 2]
    # never overwrites: the same DIR again is refused before running
    assert cli.main(["run", "--n", "3", "--episodes", "1", "--record", str(path)]) == 2
    assert "refusing to overwrite" in capfd.readouterr().err
    # era bag episodes / info
    assert cli.main(["bag", "episodes", str(path)]) == 0
    out = capfd.readouterr().out
    rows = [ln for ln in out.splitlines() if ln.strip()[:1].isdigit()]
    table = bag.episode_table(path)
    assert len(rows) == 3 == len(table)
    assert rows[2].split()[:3] == [str(table[2]["episode"]), str(table[2]["steps"]), f"{table[2]['return']:.3f}"]
    assert f"total: 3 episodes, {steps} steps" in out
    assert cli.main(["bag", "info", str(path)]) == 0
    out = capfd.readouterr().out
    assert "Storage id:        mcap" in out
    assert f"Topic: /transitions    | Type: era_msgs/msg/Transition | Count: {steps} |" in out
    assert cli.main(["bag", "episodes", str(tmp_path / "missing")]) == 2
    assert "no such bag" in capfd.readouterr().err
    # era bag reindex: a bag without metadata.yaml (a recorder killed before its first
    # flush had written it) gets it back, with the same counts
    meta = (path / "metadata.yaml").read_text()
    (path / "metadata.yaml").unlink()
    with pytest.raises(BagError, match="era bag reindex"):
        bag.read_transitions(path)
    assert cli.main(["bag", "reindex", str(path)]) == 0
    assert f"{yaml.safe_load(meta)['rosbag2_bagfile_information']['message_count']} messages" in \
        capfd.readouterr().out
    assert bag.read_transitions(path)["step"].tolist() == tr["step"].tolist()


def test_a_bag_recorded_before_the_energy_fields_still_reads(tmp_path):
    """era_msgs grew energy fields (ActuatorState, EpisodeSummary, ClutchCommand);
    a bag written with the old definitions reads with them (the new fields absent)."""
    from era_controller.video_cli import bag_states

    store = bag.typestore()
    H, Tm = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    hdr = H(stamp=Tm(sec=1, nanosec=0), frame_id="era_joint")
    E1 = store.types["era_msgs_v1/msg/EpisodeSummary"]
    S1 = store.types["era_msgs_v1/msg/ActuatorState"]
    w = BagWriter(tmp_path / "old")
    w.add_topic("/episodes", "era_msgs/msg/EpisodeSummary")
    w.add_topic("/actuator_state", "era_msgs/msg/ActuatorState")
    w.write("/episodes", bytes(store.serialize_cdr(
        E1(header=hdr, episode=3, steps=7, episode_return=95.5, outcome=1, policy="greedy", goal=0.2,
           start_angle=-0.1, start_velocity=0.0), "era_msgs_v1/msg/EpisodeSummary")))
    for step in range(3):
        w.write("/actuator_state", bytes(store.serialize_cdr(
            S1(header=hdr, episode=3, step=step, angle=0.1 * step, velocity=0.0, goal=0.2, torque=0.0,
               spring_displacement=np.zeros(3), spring_force=np.zeros(3), clutches=np.zeros(3, dtype=bool),
               reward=-0.1, outcome=0), "era_msgs_v1/msg/ActuatorState")))
    w.close()
    C1 = store.types["era_msgs_v1/msg/ClutchCommand"]
    w2 = BagWriter(tmp_path / "oldcmd")
    w2.add_topic("/clutch_command", "era_msgs/msg/ClutchCommand")
    w2.write("/clutch_command", bytes(store.serialize_cdr(
        C1(header=hdr, episode=1, step=2, action=5, clutches=np.array([True, False, True]), policy="greedy"),
        "era_msgs_v1/msg/ClutchCommand")))
    w2.close()
    (c,) = list(bag.iter_messages(tmp_path / "oldcmd", topics=["clutch_command"]))
    assert (c.msg.action, c.msg.policy) == (5, "greedy") and not hasattr(c.msg, "motor_torque")
    (row,) = bag.episode_table(tmp_path / "old")
    assert (row["episode"], row["steps"], row["return"], row["outcome"], row["policy"]) == (
        3, 7, 95.5, "GOAL_REACHED", "greedy")
    assert [s.step for s in bag_states(tmp_path / "old")] == [0, 1, 2]
    # and the current definition: the same reader, the new fields there
    E = store.types["era_msgs/msg/EpisodeSummary"]
    fields = {f: 0.0 for f in ("rms_tracking_error", "electrical_energy", "motor_energy", "clutch_energy",
                               "load_work", "stored_change", "energy_residual", "dissipated_hysteresis",
                               "dissipated_viscous", "dissipated_coulomb", "dissipated_copper",
                               "dissipated_braking", "dissipated_clutch")}
    fields["electrical_energy"] = 1.25
    write_bag(tmp_path / "new", [("/episodes", "era_msgs/msg/EpisodeSummary",
                                  E(header=hdr, episode=4, steps=2, episode_return=1.0, outcome=4, policy="p",
                                    goal=0.0, start_angle=0.0, start_velocity=0.0, **fields))])
    (m,) = list(bag.iter_messages(tmp_path / "new", topics=["episodes"]))
    assert m.msg.electrical_energy == 1.25


def test_a_transition_with_an_impossible_action_or_a_nan_is_a_corrupt_bag(tmp_path):
    """Found by the corrupted-bag fuzz test: a flipped byte in an MCAP made a
    transition's action 256 for n = 3, which read_transitions passed on."""
    store = bag.typestore()
    T, H, Tm = (store.types[k] for k in ("era_msgs/msg/Transition", "std_msgs/msg/Header",
                                          "builtin_interfaces/msg/Time"))

    def t(action=0, reward=0.0):
        return T(header=H(stamp=Tm(sec=0, nanosec=0), frame_id=""), episode=0, step=0, observation=np.zeros(9),
                 action=action, reward=reward, next_observation=np.zeros(9), terminated=False, truncated=False)
    write_bag(tmp_path / "ok", [("/transitions", "era_msgs/msg/Transition", t(7))])
    assert bag.read_transitions(tmp_path / "ok")["action"].tolist() == [7]
    write_bag(tmp_path / "big", [("/transitions", "era_msgs/msg/Transition", t(256))])
    with pytest.raises(BagError, match="out of range"):
        bag.read_transitions(tmp_path / "big", n=3)
    with pytest.raises(BagError, match="out of range"):
        bag.read_transitions(tmp_path / "big")        # n from the width: 9 columns, n = 3
    write_bag(tmp_path / "nan", [("/transitions", "era_msgs/msg/Transition", t(1, math.nan))])
    with pytest.raises(BagError, match="non-finite"):
        bag.read_transitions(tmp_path / "nan", n=3)
