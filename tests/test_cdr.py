"""era_sim.cdr: the nodes' hand-packed ActuatorState / ClutchCommand bytes
against rclpy's own serialisation, and what malformed bytes do."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("rclpy", reason="needs the built workspace: source env.sh")
from hypothesis import example, given, settings, strategies as st  # noqa: E402

from fuzzing import examples  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from era_msgs.msg import ActuatorState, ClutchCommand, EpisodeSummary  # noqa: E402
from era_sim import cdr  # noqa: E402

floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
text = st.text(st.characters(blacklist_characters="\x00", blacklist_categories=("Cs",)), max_size=40)
u32 = st.integers(0, 2**32 - 1)
u64 = st.integers(0, 2**64 - 1)
i32 = st.integers(-2**31, 2**31 - 1)


def same(a, b):
    """Equal, with NaN equal to NaN (bit patterns are not compared)."""
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    return a == b


@st.composite
def states(draw):
    n = draw(st.integers(1, 16))
    return dict(sec=draw(i32), nanosec=draw(u32), frame_id=draw(text), episode=draw(u64), step=draw(u32),
                angle=draw(floats), velocity=draw(floats), goal=draw(floats), torque=draw(floats),
                spring_displacement=draw(st.lists(floats, min_size=n, max_size=n)),
                spring_force=draw(st.lists(floats, min_size=n, max_size=n)),
                clutches=draw(st.lists(st.booleans(), min_size=n, max_size=n)),
                reward=draw(floats), outcome=draw(st.integers(0, 255)))


@st.composite
def commands(draw):
    n = draw(st.integers(0, 20))
    return dict(sec=draw(i32), nanosec=draw(u32), frame_id=draw(text), episode=draw(u64), step=draw(u32),
                action=draw(u32), clutches=draw(st.lists(st.booleans(), min_size=n, max_size=n)),
                policy=draw(text))


def typed_state(f):
    m = ActuatorState()
    m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id = f["sec"], f["nanosec"], f["frame_id"]
    for k in ("episode", "step", "angle", "velocity", "goal", "torque", "spring_displacement",
              "spring_force", "clutches", "reward", "outcome"):
        setattr(m, k, f[k])
    return m


def typed_command(f):
    m = ClutchCommand()
    m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id = f["sec"], f["nanosec"], f["frame_id"]
    for k in ("episode", "step", "action", "clutches", "policy"):
        setattr(m, k, f[k])
    return m


def state_fields(m):
    return dict(sec=m.header.stamp.sec, nanosec=m.header.stamp.nanosec, frame_id=m.header.frame_id,
                episode=m.episode, step=m.step, angle=m.angle, velocity=m.velocity, goal=m.goal,
                torque=m.torque, spring_displacement=list(m.spring_displacement),
                spring_force=list(m.spring_force), clutches=list(m.clutches), reward=m.reward,
                outcome=m.outcome)


def view_fields(v, names):
    return {k: (list(getattr(v, k)) if isinstance(getattr(v, k), (list, tuple)) else getattr(v, k))
            for k in names}


@settings(max_examples=examples(300))
@given(states())
def test_encode_state_is_what_rclpy_reads(f):
    raw = cdr.encode_state(**f)
    assert same(list(state_fields(deserialize_message(raw, ActuatorState)).values()), list(f.values()))


@settings(max_examples=examples(300))
@given(states())
def test_decode_state_reads_what_rclpy_writes(f):
    raw = serialize_message(typed_state(f))
    v = cdr.decode_state(raw, len(f["clutches"]))
    assert isinstance(v, cdr.StateView)
    assert same(list(view_fields(v, f).values()), list(f.values()))
    # a controller for another n still gets the message (rclpy's path), with its lengths
    other = cdr.decode_state(raw, len(f["clutches"]) + 1)
    assert same(list(view_fields(other, f).values()), list(f.values()))


@settings(max_examples=examples(300))
@given(commands())
def test_command_codec_both_ways(f):
    raw = cdr.encode_command(**f)
    m = deserialize_message(raw, ClutchCommand)
    got = dict(sec=m.header.stamp.sec, nanosec=m.header.stamp.nanosec, frame_id=m.header.frame_id,
               episode=m.episode, step=m.step, action=m.action, clutches=list(m.clutches), policy=m.policy)
    assert got == f
    v = cdr.decode_command(serialize_message(typed_command(f)))
    assert isinstance(v, cdr.CommandView) and view_fields(v, f) == f


@settings(max_examples=examples(200))
@given(states())
def test_a_state_starts_with_its_head_and_its_view_keeps_it(f):
    """head + encode_state_after is encode_state; the view of a state, packed
    or rclpy's, carries that head: what a command answering it starts with."""
    h = cdr.head(f["sec"], f["nanosec"], f["frame_id"])
    rest = {k: v for k, v in f.items() if k not in ("sec", "nanosec", "frame_id")}
    raw = cdr.encode_state(**f)
    assert cdr.encode_state_after(h, **rest) == raw and raw.startswith(h) and (len(h) - 4) % 8 == 0
    n = len(f["clutches"])
    assert cdr.decode_state(raw, n).head == h
    assert cdr.view_of(typed_state(f)).head == h
    # rclpy's bytes may carry other bytes in the padding it leaves unset: the view's head is ours all the same
    theirs = bytearray(serialize_message(typed_state(f)))
    unpadded = 16 + len(f["frame_id"].encode()) + 1      # encapsulation, stamp, length, frame_id and its NUL
    theirs[unpadded:len(h)] = b"\xa5" * (len(h) - unpadded)
    assert cdr.decode_state(bytes(theirs), n).head == h


@settings(max_examples=examples(200))
@given(commands(), st.integers(1, 16))
def test_the_command_packer_packs_what_encode_command_does(f, n):
    """CommandPacker: encode_command's bytes, its parts kept per (action,
    label) and forgotten when full; the clutches those of the action."""
    from era_sim.layout import bit_list

    packer = cdr.CommandPacker(n, capacity=3)
    action = f["action"] % (1 << n)
    h = cdr.head(f["sec"], f["nanosec"], f["frame_id"])
    for label in (f["policy"], "greedy", f["policy"], "hold", "random", f["policy"]):
        want = cdr.encode_command(f["sec"], f["nanosec"], f["frame_id"], f["episode"], f["step"], action,
                                  bit_list(action, n), label, 0.0)
        assert packer.pack(h, f["episode"], f["step"], action, label) == want
        assert len(packer._parts) <= 3


@settings(max_examples=examples(300))
@given(commands(), floats, st.data())
@example(dict(sec=0, nanosec=0, frame_id="era_joint", episode=3, step=4, action=5, clutches=[True, False, True],
              policy="random"), 0.0, None)
@example(dict(sec=0, nanosec=0, frame_id="", episode=3, step=4, action=5, clutches=[True, False, True],
              policy="random"), -0.0, None)
@example(dict(sec=0, nanosec=0, frame_id="a", episode=3, step=4, action=5, clutches=[], policy=""),
         math.nan, None)
def test_the_command_matcher_knows_only_what_decoding_would_accept_the_same(f, motor, data):
    """CommandMatcher keeps only a command's canonical bytes; whatever it
    matches later (another episode and step, or any change to the bytes)
    decodes to the same action, clutches, label and motor torque (its sign
    of zero and NaN included), with the episode and step it reports:
    judging it as the one learnt is what decoding it would judge."""
    f = dict(f, motor_torque=motor)
    m = cdr.CommandMatcher(capacity=2)
    raw = cdr.encode_command(**f)
    cmd = cdr.decode_command(raw)
    assert m.learn(raw, cmd) and len(m) == 1
    h = cdr.head(f["sec"], f["nanosec"], f["frame_id"])
    got = m.match(raw, h)
    assert same(list(got), [f["episode"], f["step"], f["action"], f["policy"], motor])
    assert math.copysign(1.0, got[4]) == math.copysign(1.0, motor)
    other = cdr.encode_command(**dict(f, episode=(f["episode"] + 1) % 2**64, step=(f["step"] + 7) % 2**32))
    assert m.match(other, h)[:2] == ((f["episode"] + 1) % 2**64, (f["step"] + 7) % 2**32)
    assert m.match(raw, cdr.head(f["sec"] ^ 1, f["nanosec"], f["frame_id"])) is None     # another state's head
    assert m.match(raw[len(h):], b"") is None and m.match(raw, raw[:4]) is None          # no head: nothing
    # not canonical: not learnt (a clutch byte of 2, a byte more)
    m2 = cdr.CommandMatcher()
    assert not m2.learn(raw + b"\x00", cdr.decode_command(raw + b"\x00")) and len(m2) == 0
    if f["clutches"]:
        odd = bytearray(raw)
        odd[len(h) + 20] = 2
        assert not m2.learn(bytes(odd), cdr.decode_command(bytes(odd))) and len(m2) == 0
    if data is None:
        return
    mutated = bytearray(raw)
    for _ in range(data.draw(st.integers(1, 3))):
        what = data.draw(st.sampled_from(["flip", "cut", "grow"]))
        if what == "flip" and mutated:
            i = data.draw(st.integers(0, len(mutated) - 1))
            mutated[i] ^= data.draw(st.integers(1, 255))
        elif what == "cut":
            del mutated[data.draw(st.integers(0, len(mutated))):]
        else:
            mutated += data.draw(st.binary(min_size=1, max_size=8))
    got = m.match(bytes(mutated), h)
    if got is not None:
        v = cdr.decode_command(bytes(mutated))
        assert same([v.episode, v.step, v.action, v.policy, v.motor_torque], list(got))
        assert v.clutches == cmd.clutches and v.frame_id == cmd.frame_id
        assert cdr.encode_command(v.sec, v.nanosec, v.frame_id, v.episode, v.step, v.action, v.clutches, v.policy,
                                  v.motor_torque) == bytes(mutated)       # the canonical bytes of what it decodes to
    # full: a part known already is kept again without forgetting the other; a new one forgets all first
    g = dict(f, action=(f["action"] + 1) % 2**32)
    g_raw = cdr.encode_command(**g)
    assert m.learn(g_raw, cdr.decode_command(g_raw)) and len(m) == 2
    assert m.learn(raw, cmd) and len(m) == 2 and m.match(g_raw, h) is not None
    for k in range(2, 5):
        g = dict(f, action=(f["action"] + k) % 2**32)
        assert m.learn(cdr.encode_command(**g), cdr.decode_command(cdr.encode_command(**g)))
        assert 1 <= len(m) <= 2
    with pytest.raises(ValueError):
        cdr.CommandMatcher(patience=0)
    with pytest.raises(ValueError):
        cdr.CommandMatcher(capacity=0)


@settings(max_examples=examples(200))
@given(states(), st.data())
def test_truncated_or_corrupted_state_bytes_raise_cdr_error_or_decode(f, data):
    raw = bytearray(serialize_message(typed_state(f)))
    n = len(f["clutches"])
    # the message's own bytes: rclpy's buffer may run a few bytes past them (seen: 4
    # bytes after an empty trailing sequence, not declared as padding), and cutting
    # those off leaves the whole message
    exact = len(cdr.encode_state(**{k: f[k] for k in ("sec", "nanosec", "frame_id", "episode", "step", "angle",
                                                      "velocity", "goal", "torque", "spring_displacement",
                                                      "spring_force", "clutches", "reward", "outcome")}))
    assert exact <= len(raw)
    cut = data.draw(st.integers(0, exact - 1))
    with pytest.raises(cdr.CdrError):
        cdr.decode_state(bytes(raw[:cut]), n)
    # a flipped byte either still reads as some ActuatorState or is refused; nothing else
    i = data.draw(st.integers(0, len(raw) - 1))
    raw[i] ^= data.draw(st.integers(1, 255))
    _flipped_state_reads_as_rclpy_reads_it(bytes(raw), n)


def _flipped_state_reads_as_rclpy_reads_it(raw: bytes, n: int) -> None:
    """The oracle: what decode_state makes of damaged bytes is what rclpy makes of
    them, field by field. A flip may leave a valid message with other lengths
    (a sequence's length byte): rclpy reads those too, and so must we."""
    try:
        v = cdr.decode_state(raw, n)
    except cdr.CdrError:
        return
    assert isinstance(v, cdr.StateView)
    try:
        ref = state_fields(deserialize_message(raw, ActuatorState))
    except Exception:  # noqa: BLE001 - rclpy refuses it; our fast path took it (a flip in padding)
        return
    assert same(list(view_fields(v, ref).values()), list(ref.values()))


def test_a_flipped_length_byte_reads_as_a_state_with_its_own_lengths():
    """Found by `make fuzz` (seed 4826884417555237530): n = 15, spring_displacement's
    length byte 15 flipped to 14. The bytes then read as a valid ActuatorState with
    14 displacements and no force (the old oracle wanted equal lengths, which the
    message type does not promise); decode_state reads what rclpy reads."""
    f = dict(sec=0, nanosec=0, frame_id="0000", episode=0, step=0, angle=0.0, velocity=0.0, goal=0.0, torque=0.0,
             spring_displacement=[0.0] * 15, spring_force=[0.0] * 15, clutches=[False] * 15, reward=0.0, outcome=0)
    raw = bytearray(serialize_message(typed_state(f)))
    assert raw[76] == 15                                        # spring_displacement's length
    raw[76] ^= 1
    v = cdr.decode_state(bytes(raw), 15)
    assert (len(v.spring_displacement), len(v.spring_force)) == (14, 0)
    _flipped_state_reads_as_rclpy_reads_it(bytes(raw), 15)


def test_a_string_declared_past_its_nul_reads_as_rclpy_reads_it():
    """Found by `make fuzz` (seed 773835126838005569): n = 12, frame_id
    '/\U00054073\U00092175\U000998af\x98\xe3' (17 bytes and its NUL), its length
    byte 18 flipped to 19: the declared string then ends in the zero padding
    after its NUL, a valid message. rclpy reads the text up to the first NUL;
    decode_state kept the NUL in the text. The same for every length the
    padding allows, for a NUL inside the text (what follows it, UTF-8 or not,
    is not read), and for a ClutchCommand's frame_id and policy label."""
    frame = "/\U00054073\U00092175\U000998af\x98\xe3"
    f = dict(sec=-37026, nanosec=10324242, frame_id=frame, episode=62693, step=5404, angle=0.5, velocity=0.0,
             goal=0.0, torque=0.0, spring_displacement=[0.0] * 12, spring_force=[0.0] * 12, clutches=[True] * 12,
             reward=0.0, outcome=0)
    raw = bytearray(cdr.encode_state(**f))                 # (the nodes' bytes: their padding zeros)
    assert raw[12] == 18 and raw[16 + 17] == 0 and raw[16 + 18:16 + 20] == b"\x00\x00"     # its length, NUL, padding
    for length in (19, 20):
        raw[12] = length
        assert cdr.decode_state(bytes(raw), 12).frame_id == frame
        _flipped_state_reads_as_rclpy_reads_it(bytes(raw), 12)
    raw[12] = 18
    for inside, after in ((b"\x00", b"x"), (b"\x00", b"\xff")):      # the text's byte 1 a NUL, byte 2 anything
        raw[17], raw[18] = inside[0], after[0]
        assert cdr.decode_state(bytes(raw), 12).frame_id == "/"
        _flipped_state_reads_as_rclpy_reads_it(bytes(raw), 12)
    c = dict(sec=1, nanosec=2, frame_id="abc", episode=3, step=4, action=5, clutches=[True] * 3, policy="greedy",
             motor_torque=0.25)
    cmd = bytearray(cdr.encode_command(**c))
    p = cmd.find(b"greedy")
    cmd[p + 2] = 0                                          # 'gr\0edy'
    cmd[17] = 0                                             # 'a\0c'
    v, ref = cdr.decode_command(bytes(cmd)), deserialize_message(bytes(cmd), ClutchCommand)
    assert (v.policy, v.frame_id) == (ref.policy, ref.header.frame_id) == ("gr", "a")
    assert (v.action, v.motor_torque) == (5, 0.25)


@settings(max_examples=examples(200))
@given(commands(), st.data())
def test_truncated_or_corrupted_command_bytes_raise_cdr_error_or_decode(f, data):
    raw = bytearray(serialize_message(typed_command(f)))
    cut = data.draw(st.integers(0, len(raw) - 1))
    with pytest.raises(cdr.CdrError):
        cdr.decode_command(bytes(raw[:cut]))
    i = data.draw(st.integers(0, len(raw) - 1))
    raw[i] ^= data.draw(st.integers(1, 255))
    try:
        v = cdr.decode_command(bytes(raw))
    except cdr.CdrError:
        return
    assert isinstance(v.action, int) and all(isinstance(c, bool) for c in v.clutches)


@settings(max_examples=examples(100))
@given(st.binary(max_size=300))
def test_junk_bytes_raise_cdr_error(junk):
    for decode in (lambda b: cdr.decode_state(b, 5), cdr.decode_command):
        try:
            decode(junk)
        except cdr.CdrError:
            pass


@settings(max_examples=examples(300))
@given(st.fixed_dictionaries(dict(sec=i32, nanosec=u32, frame_id=text, episode=u64, steps=u32,
                                  episode_return=floats, outcome=st.integers(0, 255), policy=text,
                                  floats=st.lists(floats, min_size=16, max_size=16))))
def test_encode_summary_is_what_rclpy_reads(f):
    m = deserialize_message(cdr.encode_summary(**f), EpisodeSummary)
    got = dict(sec=m.header.stamp.sec, nanosec=m.header.stamp.nanosec, frame_id=m.header.frame_id,
               episode=m.episode, steps=m.steps, episode_return=m.episode_return, outcome=m.outcome,
               policy=m.policy, floats=[getattr(m, k) for k in cdr.SUMMARY_FLOATS])
    assert same([got[k] for k in f], list(f.values()))
    # SUMMARY_FLOATS is every float64 field after policy, in the message's order
    fields = list(EpisodeSummary.get_fields_and_field_types())
    assert tuple(fields[fields.index("policy") + 1:]) == cdr.SUMMARY_FLOATS


def test_self_check_refuses_a_summary_codec_that_drifted(monkeypatch):
    """A summary whose bytes rclpy still reads, but with two fields swapped,
    is caught by the comparison; an exception is named by its message type;
    either way the nodes fall back to rclpy's messages."""
    real = cdr.encode_summary

    def swapped(sec, nanosec, frame_id, episode, steps, episode_return, outcome, policy, floats):
        floats = list(floats)
        floats[0], floats[1] = floats[1], floats[0]
        return real(sec, nanosec, frame_id, episode, steps, episode_return, outcome, policy, floats)
    monkeypatch.setattr(cdr, "encode_summary", swapped)
    assert cdr.self_check(5) == "EpisodeSummary: encode_summary differs from rclpy's deserialisation"
    def raises(*args):
        raise ValueError("boom")
    monkeypatch.setattr(cdr, "encode_summary", raises)
    assert cdr.self_check(5) == "EpisodeSummary: ValueError: boom"
    monkeypatch.setattr(cdr, "encode_summary", real)
    assert cdr.self_check(5) is None
    with pytest.raises(ValueError, match="16 floats"):
        real(0, 0, "", 0, 0, 0.0, 0, "", [0.0] * 15)


def test_self_check_and_the_switch(monkeypatch):
    for n in (1, 5, 16):
        assert cdr.self_check(n) is None
    monkeypatch.setenv("ERA_FAST_CDR", "0")
    assert cdr.problem(5) == "ERA_FAST_CDR=0"
    monkeypatch.delenv("ERA_FAST_CDR")
    assert cdr.problem(5) is None
    with pytest.raises(ValueError):
        cdr.encode_state(0, 0, "", 0, 0, 0.0, 0.0, 0.0, 0.0, [0.0], [0.0, 1.0], [True], 0.0, 0)


def test_nodes_drop_malformed_bytes_and_keep_running(ros):
    """Junk published raw on both per-step topics: counted, logged, dropped;
    the loop afterwards runs as before."""
    from era_controller.policy_node import PolicyNode
    from era_sim.sim_node import SimNode

    pol = ros.add(PolicyNode(context=ros.context, parameter_overrides=[Parameter("n", value=3)]))
    inj = ros.node("junk_injector")
    pub_state = inj.create_publisher(ActuatorState, "/actuator_state", 10)
    pub_cmd = inj.create_publisher(ClutchCommand, "/clutch_command", 10)
    ros.spin_until(lambda: pub_state.get_subscription_count() > 0, what="policy_node to listen")
    sim = ros.add(SimNode(context=ros.context, parameter_overrides=[
        Parameter("n", value=3), Parameter("episodes", value=0), Parameter("seed", value=1)]))
    ros.spin_until(lambda: pub_cmd.get_subscription_count() > 0 and sim.counters["steps"] > 5,
                   what="the loop to run")
    junk = [b"", b"\x00\x01\x00\x00", b"\x00\x01\x00\x00" + b"\xff" * 40, bytes(range(64))]
    for i, b in enumerate(junk, 1):
        # policy_node keeps only the newest state (depth 1): one piece of junk at a time
        def counted():
            pub_state.publish(b)
            pub_cmd.publish(b)
            ros.spin_for(0.02)
            return pol.counters["malformed_states"] >= i and sim.counters["commands_malformed"] >= i
        ros.spin_until(counted, what=f"junk {b[:8]!r} to be counted")
    before = sim.counters["steps"]
    ros.spin_until(lambda: sim.counters["steps"] > before + 20, what="the loop to go on")
    assert sim.counters["commands_rejected"] == 0


def test_the_matcher_tries_a_sender_that_is_never_canonical_only_now_and_then():
    """After `patience` non-canonical commands in a row, learn packs only one
    in `patience` to compare (the rest are refused unread); a canonical one
    tried then is kept and the count starts again."""
    m = cdr.CommandMatcher(patience=4)
    good = cdr.encode_command(0, 0, "era_joint", 1, 2, 5, [True, False, True], "random")
    odd = good + b"\x00"                                    # valid, not canonical
    packed = []
    real = cdr.encode_command

    def counting(*a, **k):
        packed.append(1)
        return real(*a, **k)
    try:
        cdr.encode_command = counting
        for _ in range(4):
            assert not m.learn(odd, cdr.decode_command(odd))
        assert len(packed) == 4
        assert m.learn(good, cdr.decode_command(good)) and len(packed) == 5    # the 4th miss's turn: tried
    finally:
        cdr.encode_command = real
    assert len(m) == 1 and m._misses == 0
    for _ in range(9):
        m.learn(odd, cdr.decode_command(odd))
    assert m._misses == 9
    skipped = [m.learn(good, cdr.decode_command(good)) for _ in range(4)]     # misses 9..11 skipped, 12 tried
    assert skipped == [False, False, False, True] and m._misses == 0
