"""Fast CDR codecs for the two messages of every control step.

A lockstep step moves one ``era_msgs/ActuatorState`` (sim -> controller) and
one ``era_msgs/ClutchCommand`` (controller -> sim). Through rclpy's typed
path each costs a Python message object on both sides: deserialising an
ActuatorState alone takes ~20 us here (a Header, a Time, two array.arrays, a
list and a dozen property setters), about as much as the whole DDS round
trip of a small message. The nodes therefore publish these two messages as
bytes they pack themselves (``Publisher.publish(bytes)``) and take them with
``raw=True`` subscriptions, decoding only the fields they use. Two shortcuts
on top, for the goal task (the matcher: in lockstep only), where the same
few commands come back state after state:

* :class:`CommandPacker` (the controller): a command is the state's
  :func:`head` (its stamp and frame_id, copied), the episode and step, and
  a part from the action on that is packed once per (action, label);
* :class:`CommandMatcher` (the simulator): a command whose bytes are the
  head of the state just sent, 12 bytes of episode and step, and a part
  learnt from a command decoded and accepted before, is exactly that
  command's canonical packing for its episode and step, so it is taken as
  that command without decoding it (the episode and step are then judged,
  the rest was judged when it was learnt).

The wire format is plain little-endian CDR (XCDR1, encapsulation
``00 01 00 00``), what rmw_fastrtps and rmw_cyclonedds write for these
types: each primitive aligned to its size relative to the start of the
payload, sequences as a uint32 count then the elements, strings as a uint32
length (with the NUL) then the bytes and a NUL. Nothing else is assumed:

* :func:`decode_state` / :func:`decode_command` parse only what they can
  check (the encapsulation, every length against the buffer, the expected
  number of springs); anything else (another encapsulation, other lengths)
  goes through ``rclpy.serialization.deserialize_message``, which either
  gives the message or raises. Malformed bytes raise :class:`CdrError`.
* :func:`self_check` packs sample messages both ways and compares them with
  rclpy's own serialisation; the nodes run it once at start and fall back
  to rclpy's typed path if it fails (a changed ``.msg``, another rmw).

``tests/test_cdr.py`` checks both codecs against rclpy on random messages.
"""

from __future__ import annotations

import os
import struct
from typing import List, Optional, Sequence

from .layout import action_of_bools, bit_list

#: the largest ClutchCommand any ERA controller sends (n <= 16 clutches,
#: frame_id and policy label a few dozen bytes each), with room to spare: a
#: bigger message is refused before it is decoded
MAX_COMMAND_BYTES = 4096

__all__ = ["MAX_COMMAND_BYTES", "SUMMARY_FLOATS", "CdrError", "StateView", "CommandView", "CommandMatcher",
           "CommandPacker", "head", "encode_state", "encode_state_after", "decode_state", "encode_command",
           "decode_command", "encode_summary", "view_of", "problem", "self_check"]

_ENCAPSULATION = b"\x00\x01\x00\x00"
_HEAD = struct.Struct("<iII")        # stamp.sec, stamp.nanosec, len(frame_id) with NUL
_U32 = struct.Struct("<I")
_NO_ELEMENTS = _U32.pack(0)          # an empty sequence
_PAD = (b"", b"\x00", b"\x00" * 2, b"\x00" * 3, b"\x00" * 4, b"\x00" * 5, b"\x00" * 6, b"\x00" * 7)


class CdrError(ValueError):
    """Bytes that are not a valid message of the expected type."""


class StateView:
    """The fields of an ActuatorState that controllers read (decoded bytes)."""

    __slots__ = ("sec", "nanosec", "frame_id", "episode", "step", "angle", "velocity", "goal",
                 "torque", "spring_displacement", "spring_force", "clutches", "reward", "outcome",
                 "reference", "motor_torque", "electrical_energy", "dissipated_energy", "energy_residual",
                 "reference_ahead", "head")

    # every field assigned one by one: 3x as fast as a loop of setattr over
    # __slots__, and one is built for every state a controller reads (the
    # decoder passes them by position, in this order)
    def __init__(self, sec, nanosec, frame_id, episode, step, angle, velocity, goal, torque,
                 spring_displacement, spring_force, clutches, reward, outcome, reference, motor_torque,
                 electrical_energy, dissipated_energy, energy_residual, reference_ahead, head):
        self.sec, self.nanosec, self.frame_id, self.episode, self.step = sec, nanosec, frame_id, episode, step
        self.angle, self.velocity, self.goal, self.torque = angle, velocity, goal, torque
        self.spring_displacement, self.spring_force, self.clutches = spring_displacement, spring_force, clutches
        self.reward, self.outcome, self.reference, self.motor_torque = reward, outcome, reference, motor_torque
        self.electrical_energy, self.dissipated_energy = electrical_energy, dissipated_energy
        self.energy_residual, self.reference_ahead = energy_residual, reference_ahead
        self.head = head     # bytes: what a command answering this state starts with (cdr.head)


class CommandView:
    """The fields of a ClutchCommand (decoded bytes)."""

    __slots__ = ("sec", "nanosec", "frame_id", "episode", "step", "action", "clutches", "policy",
                 "motor_torque")

    def __init__(self, sec, nanosec, frame_id, episode, step, action, clutches, policy, motor_torque):
        self.sec, self.nanosec, self.frame_id, self.episode, self.step = sec, nanosec, frame_id, episode, step
        self.action, self.clutches, self.policy, self.motor_torque = action, clutches, policy, motor_torque


def _header(sec: int, nanosec: int, frame_id: str) -> bytes:
    fb = frame_id.encode("utf-8") + b"\x00"
    head = _HEAD.pack(sec, nanosec, len(fb)) + fb
    return head + _PAD[-len(head) % 8]      # the next field (uint64 episode) is 8-aligned


_STAMP = struct.Struct("<iI")
_frames: dict = {}      # frame_id -> its bytes in a Header after the stamp (length, text, NUL, padding)


def head(sec: int, nanosec: int, frame_id: str) -> bytes:
    """The bytes every message of ours starts with: the encapsulation and
    the Header (its stamp and frame_id), padded to the 8-aligned field after
    it (:func:`_header`'s bytes). :func:`encode_state_after` takes it; a
    controller that answers a state copies its stamp and frame_id, so its
    command starts the same."""
    frame = _frames.get(frame_id)
    if frame is None:
        frame = _header(0, 0, frame_id)[8:]
        if len(_frames) < 64:          # a node has one or two; anything else is packed each time
            _frames[frame_id] = frame
    return _ENCAPSULATION + _STAMP.pack(sec, nanosec) + frame


def _text(data, start: int, length: int, what: str) -> str:
    """A CDR string's text (``length`` bytes from ``start``, the NUL last) as
    rclpy reads it: up to its first NUL (a writer may declare more bytes than
    its text and a NUL), in UTF-8; else :class:`CdrError` naming ``what``."""
    raw = bytes(data[start:start + length - 1])
    nul = raw.find(b"\x00")
    try:
        return (raw if nul < 0 else raw[:nul]).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CdrError(f"{what} is not UTF-8: {exc}") from None


def _skip_header(data, size: int) -> int:
    """Payload offset just after the Header, 8-aligned; validates the string."""
    if size < 4 + 12:
        raise CdrError(f"{size} bytes: too short for a Header")
    (slen,) = _U32.unpack_from(data, 4 + 8)
    end = 12 + slen
    if slen < 1 or 4 + end > size:
        raise CdrError(f"frame_id length {slen} does not fit in {size} bytes")
    if data[4 + end - 1] != 0:
        raise CdrError("frame_id is not NUL-terminated")
    return end + (-end % 8)


# ---------------------------------------------------------------- ActuatorState
# After the header (offset 8-aligned): Q episode, I step, pad4, 4d (angle,
# velocity, goal, torque), I count, pad4, n d, I count, pad4, n d, I count,
# n bool, pad to 8, d reward, B outcome, pad to 8, 5d (reference, motor_torque,
# electrical_energy, dissipated_energy, energy_residual), I count, pad4, H d
# (reference_ahead).
_state_formats: dict = {}


def _state_struct(n: int) -> struct.Struct:
    s = _state_formats.get(n)
    if s is None:
        tail = 68 + 16 * n + n                          # offset after the bools
        pad = -tail % 8
        s = struct.Struct(f"<QI4x4dI4x{n}dI4x{n}dI{n}?{pad}xdB7x5d")
        _state_formats[n] = s
    return s


def encode_state(sec: int, nanosec: int, frame_id: str, episode: int, step: int, angle: float,
                 velocity: float, goal: float, torque: float, spring_displacement: Sequence[float],
                 spring_force: Sequence[float], clutches: Sequence[bool], reward: float,
                 outcome: int, reference: Optional[float] = None, motor_torque: float = 0.0,
                 electrical_energy: float = 0.0, dissipated_energy: float = 0.0,
                 energy_residual: float = 0.0, reference_ahead: Sequence[float] = ()) -> bytes:
    """Serialised ``era_msgs/ActuatorState`` (the three sequences of one length n;
    ``reference`` defaults to the goal, as the goal task sends it)."""
    return encode_state_after(head(sec, nanosec, frame_id), episode, step, angle, velocity, goal, torque,
                              spring_displacement, spring_force, clutches, reward, outcome, reference,
                              motor_torque, electrical_energy, dissipated_energy, energy_residual, reference_ahead)


def encode_state_after(head_bytes: bytes, episode: int, step: int, angle: float, velocity: float, goal: float,
                       torque: float, spring_displacement: Sequence[float], spring_force: Sequence[float],
                       clutches: Sequence[bool], reward: float, outcome: int, reference: Optional[float] = None,
                       motor_torque: float = 0.0, electrical_energy: float = 0.0, dissipated_energy: float = 0.0,
                       energy_residual: float = 0.0, reference_ahead: Sequence[float] = ()) -> bytes:
    """:func:`encode_state` after a :func:`head` already packed (the caller keeps it)."""
    n = len(spring_displacement)
    if n < 1 or len(spring_force) != n or len(clutches) != n:
        raise ValueError("spring_displacement, spring_force and clutches must have one length >= 1")
    body = _state_struct(n).pack(episode, step, angle, velocity, goal, torque, n,
                                 *spring_displacement, n, *spring_force, n, *clutches, reward, outcome,
                                 goal if reference is None else reference, motor_torque, electrical_energy,
                                 dissipated_energy, energy_residual)
    h = len(reference_ahead)
    # an empty sequence is its count alone (no padding before elements it has not got)
    return head_bytes + body + (struct.pack(f"<I4x{h}d", h, *reference_ahead) if h else _NO_ELEMENTS)


def decode_state(data, n: Optional[int] = None):
    """``StateView`` of serialised ActuatorState bytes.

    ``n``: the expected number of springs (the fast path); a message with
    other lengths, or another encapsulation, is decoded by rclpy (a view of
    it, with its own lengths). Raises :class:`CdrError` if neither can read it.
    """
    size = len(data)
    if n is not None and n >= 1 and size >= 16 and data[:4] == _ENCAPSULATION:
        sec, nanosec, flen = _HEAD.unpack_from(data, 4)
        off = 4 + _skip_header(data, size)
        st = _state_struct(n)
        end = off + st.size
        if end + 4 <= size:
            v = st.unpack_from(data, off)
            (h,) = _U32.unpack_from(data, end)
            if v[6] == n and v[7 + n] == n and v[8 + 2 * n] == n and end + 4 + (4 + 8 * h if h else 0) <= size:
                ahead = struct.unpack_from(f"<{h}d", data, end + 8) if h else ()
                frame_id = _text(data, 16, flen, "frame_id")
                # by position (StateView's order): sec, nanosec, frame_id, episode, step,
                # angle, velocity, goal, torque, spring_displacement, spring_force, clutches,
                # reward, outcome, reference, motor_torque, the three energies, reference_ahead
                # the head: the state's own bytes up to its frame_id's NUL, then zeros (what
                # head() packs; another encoder may leave other bytes in the padding)
                return StateView(sec, nanosec, frame_id, v[0], v[1], v[2], v[3], v[4], v[5],
                                 v[7:7 + n], v[8 + n:8 + 2 * n], v[9 + 2 * n:9 + 3 * n], v[9 + 3 * n],
                                 v[10 + 3 * n], v[11 + 3 * n], v[12 + 3 * n], v[13 + 3 * n], v[14 + 3 * n],
                                 v[15 + 3 * n], ahead, bytes(data[:16 + flen]) + _PAD[off - 16 - flen])
    return _slow("ActuatorState", data)


# ---------------------------------------------------------------- ClutchCommand
# After the header: Q episode, I step, I action, I count, n bool, pad to 4,
# I len(policy) + NUL, bytes, pad to 8, d motor_torque.
_F64 = struct.Struct("<d")
_command_heads: dict = {}   # n -> (the fixed fields' Struct, the padding after the bools)


def encode_command(sec: int, nanosec: int, frame_id: str, episode: int, step: int, action: int,
                   clutches: Sequence[bool], policy: str, motor_torque: float = 0.0) -> bytes:
    """Serialised ``era_msgs/ClutchCommand``."""
    return (head(sec, nanosec, frame_id) + _EPISODE_STEP.pack(episode, step)
            + _command_part(action, clutches, policy, motor_torque))


_EPISODE_STEP = struct.Struct("<QI")


def _command_part(action: int, clutches: Sequence[bool], policy: str, motor_torque: float) -> bytes:
    """A ClutchCommand's bytes from ``action`` on (they follow the head, the
    episode and the step: 8-aligned + 12, so they do not depend on either)."""
    n = len(clutches)
    fmt = _command_heads.get(n)
    if fmt is None:
        fmt = _command_heads[n] = (struct.Struct(f"<II{n}?"), _PAD[-(20 + n) % 4])
    fixed, pad = fmt
    pb = policy.encode("utf-8") + b"\x00"
    body = fixed.pack(action, n, *clutches) + pad + _U32.pack(len(pb)) + pb
    return body + _PAD[-(len(body) + 4) % 8] + _F64.pack(motor_torque)


class CommandPacker:
    """:func:`encode_command`'s bytes for a controller without a motor torque
    (the goal task's, 0.0), its clutches those of ``action``, after a
    :func:`head` (a :class:`StateView`'s): the bytes from the action on are
    packed once per (action, policy label) and kept (at most ``capacity``;
    all are forgotten when it fills)."""

    __slots__ = ("n", "capacity", "_parts")

    def __init__(self, n: int, capacity: int = 4096) -> None:
        self.n = int(n)
        self.capacity = int(capacity)
        self._parts: dict = {}

    def pack(self, head_bytes: bytes, episode: int, step: int, action: int, policy: str) -> bytes:
        """The command answering the state whose :func:`head` is ``head_bytes``."""
        key = (action, policy)
        part = self._parts.get(key)
        if part is None:
            if len(self._parts) >= self.capacity:
                self._parts.clear()
            part = self._parts[key] = _command_part(action, bit_list(action, self.n), policy, 0.0)
        return head_bytes + _EPISODE_STEP.pack(episode, step) + part


_CMD_FIXED = struct.Struct("<QIII")


def decode_command(data):
    """``CommandView`` of serialised ClutchCommand bytes (rclpy for anything unusual).

    Raises :class:`CdrError` if the bytes are not a ClutchCommand.
    """
    size = len(data)
    if size >= 16 and data[:4] == _ENCAPSULATION:
        off = 4 + _skip_header(data, size)
        if off + 20 <= size:
            episode, step, action, n = _CMD_FIXED.unpack_from(data, off)
            p = off + 20 + n
            p += -(p - 4) % 4
            if n <= size and p + 4 <= size:
                (plen,) = _U32.unpack_from(data, p)
                q = p + 4 + plen
                q += -(q - 4) % 8
                if 1 <= plen and q + 8 <= size and data[p + 4 + plen - 1] == 0:
                    clutches = [b != 0 for b in data[off + 20:off + 20 + n]]
                    sec, nanosec, flen = _HEAD.unpack_from(data, 4)
                    policy = _text(data, p + 4, plen, "policy")
                    frame_id = _text(data, 16, flen, "frame_id")
                    (motor,) = _F64.unpack_from(data, q)
                    return CommandView(sec, nanosec, frame_id, episode, step, action, clutches, policy, motor)
    return _slow("ClutchCommand", data)


class CommandMatcher:
    """Knows again, by their bytes, commands a node has accepted before.

    A lockstep controller answers state after state with the same few
    commands: the state's own :func:`head` (its stamp and frame_id copied),
    then the episode and step, then the action, the clutches, the policy
    label and the motor torque, which repeat. :meth:`learn` keeps that last
    part (from the action on) of a command the node decoded and accepted,
    when its bytes are exactly what :func:`encode_command` packs for it;
    :meth:`match` then reads a command that starts with the given head and
    ends with a known part as that command again, for its episode and step,
    without decoding it. Anything else is left to :func:`decode_command`.
    At most ``capacity`` parts are kept (all are forgotten when it fills).
    A sender whose bytes are never canonical (another encoder's padding) is
    not packed again for each command: after ``patience`` such commands in
    a row, :meth:`learn` tries only one in ``patience``.
    """

    __slots__ = ("_parts", "capacity", "patience", "_misses")

    def __init__(self, capacity: int = 4096, patience: int = 16) -> None:
        if capacity < 1 or patience < 1:
            raise ValueError(f"capacity and patience must be >= 1, got {capacity} and {patience}")
        self._parts: dict = {}
        self.capacity = int(capacity)
        self.patience = int(patience)
        self._misses = 0       # non-canonical commands in a row

    def __len__(self) -> int:
        return len(self._parts)

    def learn(self, data, cmd: "CommandView") -> bool:
        """Keep ``cmd`` (what ``data`` decoded to, accepted) if ``data`` is its
        canonical packing; whether it was kept."""
        misses = self._misses
        if misses >= self.patience and misses % self.patience:
            self._misses = misses + 1            # a sender that is not canonical: tried now and then
            return False
        if encode_command(cmd.sec, cmd.nanosec, cmd.frame_id, cmd.episode, cmd.step, cmd.action, cmd.clutches,
                          cmd.policy, cmd.motor_torque) != data:
            self._misses = misses + 1
            return False
        self._misses = 0
        parts = self._parts
        key = bytes(data[len(head(cmd.sec, cmd.nanosec, cmd.frame_id)) + 12:])   # after the head, episode, step
        if key not in parts and len(parts) >= self.capacity:
            parts.clear()
        parts[key] = (cmd.action, cmd.policy, cmd.motor_torque)
        return True

    def match(self, data, head_bytes: bytes) -> Optional[tuple]:
        """``(episode, step, action, policy, motor_torque)`` if ``data`` is
        ``head_bytes`` (a :func:`head`: no shorter than an empty frame_id's,
        20 bytes) + an episode and step + a part learnt before: the canonical
        bytes of that command, whatever the 12 bytes of the episode and step
        are. Else None."""
        h = len(head_bytes)
        if h < 20 or data[:h] != head_bytes:
            return None
        known = self._parts.get(data[h + 12:])     # never empty: shorter bytes find nothing
        if known is None:
            return None
        episode, step = _EPISODE_STEP.unpack_from(data, h)
        return (episode, step) + known


# ---------------------------------------------------------------- EpisodeSummary
# After the header: Q episode, I steps, pad4, d episode_return, B outcome,
# pad to 4, I len(policy) + NUL, bytes, pad to 8, then the float64 fields of
# SUMMARY_FLOATS. Sent once an episode; packed here because rclpy's typed
# path (a message object and its serialisation: about 65 us a summary in a
# one-off timing) is a large part of an episode-ending tick at 1 kHz.
#: the float64 fields of ``era_msgs/EpisodeSummary`` after ``policy``, in the message's order
SUMMARY_FLOATS = ("goal", "start_angle", "start_velocity", "rms_tracking_error", "electrical_energy",
                  "motor_energy", "clutch_energy", "load_work", "stored_change", "energy_residual",
                  "dissipated_hysteresis", "dissipated_viscous", "dissipated_coulomb", "dissipated_copper",
                  "dissipated_braking", "dissipated_clutch")
_SUMMARY_HEAD = struct.Struct("<QI4xdB3xI")
_SUMMARY_TAIL = struct.Struct(f"<{len(SUMMARY_FLOATS)}d")


def encode_summary(sec: int, nanosec: int, frame_id: str, episode: int, steps: int, episode_return: float,
                   outcome: int, policy: str, floats: Sequence[float]) -> bytes:
    """Serialised ``era_msgs/EpisodeSummary``; ``floats``: the values of
    :data:`SUMMARY_FLOATS`, in that order."""
    if len(floats) != len(SUMMARY_FLOATS):
        raise ValueError(f"encode_summary: {len(SUMMARY_FLOATS)} floats ({', '.join(SUMMARY_FLOATS)}), "
                         f"got {len(floats)}")
    pb = policy.encode("utf-8") + b"\x00"
    body = _SUMMARY_HEAD.pack(episode, steps, episode_return, outcome, len(pb)) + pb
    body += _PAD[-len(body) % 8] + _SUMMARY_TAIL.pack(*floats)     # the header is 8-aligned
    return head(sec, nanosec, frame_id) + body


# ---------------------------------------------------------------- fallback, check
def _slow(name: str, data):
    """rclpy's deserialisation of bytes the fast path does not take, as a view."""
    from rclpy.serialization import deserialize_message

    import era_msgs.msg as m

    try:
        msg = deserialize_message(bytes(data), getattr(m, name))
    except Exception as exc:  # noqa: BLE001 - rclpy raises several types
        raise CdrError(f"not a valid era_msgs/{name} ({len(data)} bytes): {exc}") from None
    return view_of(msg)


def view_of(msg):
    """The view of a typed ActuatorState or ClutchCommand message."""
    h = msg.header
    common = dict(sec=h.stamp.sec, nanosec=h.stamp.nanosec, frame_id=h.frame_id, episode=msg.episode,
                  step=msg.step, clutches=list(msg.clutches))
    if hasattr(msg, "action"):
        return CommandView(action=msg.action, policy=msg.policy, motor_torque=msg.motor_torque, **common)
    return StateView(head=head(h.stamp.sec, h.stamp.nanosec, h.frame_id),
                     angle=msg.angle, velocity=msg.velocity, goal=msg.goal, torque=msg.torque,
                     spring_displacement=tuple(msg.spring_displacement),
                     spring_force=tuple(msg.spring_force), reward=msg.reward, outcome=msg.outcome,
                     reference=msg.reference, motor_torque=msg.motor_torque,
                     electrical_energy=msg.electrical_energy, dissipated_energy=msg.dissipated_energy,
                     energy_residual=msg.energy_residual, reference_ahead=tuple(msg.reference_ahead), **common)


def problem(n: int) -> Optional[str]:
    """Why the nodes must not use this codec for n springs (None: they may).

    ``ERA_FAST_CDR=0`` in the environment turns it off (rclpy's typed
    messages, e.g. to compare); otherwise :func:`self_check` decides, once
    per n and process.
    """
    if os.environ.get("ERA_FAST_CDR", "1") == "0":
        return "ERA_FAST_CDR=0"
    if n not in _checked:
        _checked[n] = self_check(n)
    return _checked[n]


_checked: dict = {}


def self_check(n: int) -> Optional[str]:
    """Compare both codecs with rclpy's serialisation for n springs.

    Returns None when they agree, else the reason (the caller falls back to
    rclpy's typed path).
    """
    what = "rclpy"      # which message's check failed, for an exception's reason
    try:
        from rclpy.serialization import deserialize_message, serialize_message

        from era_msgs.msg import ActuatorState, ClutchCommand, EpisodeSummary

        what = "ActuatorState"
        bits: List[bool] = [bool(i % 2) for i in range(n)]
        xs = [0.001 * (i + 1) for i in range(n)]
        fs = [-1.5 * (i + 1) for i in range(n)]
        raw = encode_state(7, 123, "era_joint", 2**40 + 3, 17, 0.25, -1.5, 0.75, 3.25, xs, fs, bits,
                           -0.0625, 4, 0.5, -1.25, 2.5, 0.125, -1e-6, [0.5, 0.25, -0.125])
        m = deserialize_message(raw, ActuatorState)
        if (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id, m.episode, m.step, m.angle,
                m.velocity, m.goal, m.torque, list(m.spring_displacement), list(m.spring_force),
                list(m.clutches), m.reward, m.outcome, m.reference, m.motor_torque, m.electrical_energy,
                m.dissipated_energy, m.energy_residual, list(m.reference_ahead)) != (
                7, 123, "era_joint", 2**40 + 3, 17, 0.25, -1.5, 0.75, 3.25, xs, fs, bits, -0.0625, 4,
                0.5, -1.25, 2.5, 0.125, -1e-6, [0.5, 0.25, -0.125]):
            return "ActuatorState: encode_state differs from rclpy's deserialisation"
        ref = ActuatorState()
        ref.header.stamp.sec, ref.header.stamp.nanosec, ref.header.frame_id = 7, 123, "era_joint"
        ref.episode, ref.step, ref.angle, ref.velocity, ref.goal, ref.torque = 2**40 + 3, 17, 0.25, -1.5, 0.75, 3.25
        ref.spring_displacement, ref.spring_force, ref.clutches = xs, fs, bits
        ref.reward, ref.outcome = -0.0625, 4
        ref.reference, ref.motor_torque, ref.energy_residual = 0.5, -1.25, -1e-6
        ref.reference_ahead = [0.5, 0.25]
        v = decode_state(serialize_message(ref), n)
        if not isinstance(v, StateView) or (v.episode, v.step, list(v.spring_displacement),
                                            list(v.clutches), v.reward, v.outcome, v.reference,
                                            v.motor_torque, v.energy_residual, list(v.reference_ahead)) != (
                2**40 + 3, 17, xs, bits, -0.0625, 4, 0.5, -1.25, -1e-6, [0.5, 0.25]):
            return "ActuatorState: decode_state differs from rclpy's serialisation"
        what = "ClutchCommand"
        raw = encode_command(7, 123, "era_joint", 5, 9, action_of_bools(bits), bits,
                             "greedy", -0.75)
        c = deserialize_message(raw, ClutchCommand)
        if (c.episode, c.step, c.action, list(c.clutches), c.policy, c.header.frame_id, c.motor_torque) != (
                5, 9, action_of_bools(bits), bits, "greedy", "era_joint", -0.75):
            return "ClutchCommand: encode_command differs from rclpy's deserialisation"
        v = decode_command(serialize_message(c))
        if not isinstance(v, CommandView) or (v.episode, v.step, v.action, v.clutches, v.policy,
                                              v.motor_torque) != (c.episode, c.step, c.action, bits, "greedy",
                                                                  -0.75):
            return "ClutchCommand: decode_command differs from rclpy's serialisation"
        what = "EpisodeSummary"
        floats = [0.5 * (i + 1) * (-1) ** i for i in range(len(SUMMARY_FLOATS))]
        for policy in ("greedy", "lock:pretrained", ""):   # three lengths of padding before the floats
            e = deserialize_message(encode_summary(7, 123, "era_joint", 2**40 + 3, 99, -12.5, 3, policy, floats),
                                    EpisodeSummary)
            if ((e.header.stamp.sec, e.header.stamp.nanosec, e.header.frame_id, e.episode, e.steps,
                 e.episode_return, e.outcome, e.policy, [getattr(e, f) for f in SUMMARY_FLOATS])
                    != (7, 123, "era_joint", 2**40 + 3, 99, -12.5, 3, policy, floats)
                    or list(e.get_fields_and_field_types())[-len(SUMMARY_FLOATS) - 1:]
                    != ["policy", *SUMMARY_FLOATS]):
                return "EpisodeSummary: encode_summary differs from rclpy's deserialisation"
    except Exception as exc:  # noqa: BLE001 - any failure means: do not use the codec
        return f"{what}: {type(exc).__name__}: {exc}"
    return None
