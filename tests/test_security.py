"""Nothing listens beyond DDS, and DDS's listening ports are on loopback."""

from __future__ import annotations

import os
import shutil
import socket
import struct
import subprocess
import time

import pytest

pytest.importorskip("rclpy", reason="needs the built workspace: source env.sh")


def _sockets(pid: int):
    """(protocol, local address, local port, state) of every inet socket of pid."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = []
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        with open(f"/proc/{pid}/net/{proto}") as fh:
            for line in fh.read().splitlines()[1:]:
                f = line.split()
                if f[9] not in inodes:
                    continue
                ip_hex, port_hex = f[1].split(":")
                if len(ip_hex) == 8:
                    ip = socket.inet_ntoa(struct.pack("<I", int(ip_hex, 16)))
                else:
                    ip = "v6:" + ip_hex
                out.append((proto, ip, int(port_hex, 16), f[3]))
    return out


def _python_child(pid: int) -> int:
    """The wheels' bootstrapper re-execs Python: follow to the process that runs the node."""
    for _ in range(50):
        try:
            children = open(f"/proc/{pid}/task/{pid}/children").read().split()
        except OSError:
            children = []
        if not children:
            return pid
        pid = int(children[0])
    return pid


@pytest.mark.parametrize("exe", ["sim_node", "policy_node"])
def test_a_node_binds_every_socket_to_loopback_and_uses_no_shared_memory(exe):
    path = shutil.which(exe)
    assert path, f"{exe} not on PATH: source env.sh"
    from era_sim.dds import in_loopback_setup

    assert in_loopback_setup()
    proc = subprocess.Popen([path, "--ros-args", "-p", "n:=3"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 20
        socks = []
        while time.monotonic() < deadline and not any(p.startswith("udp") for p, *_ in socks):
            time.sleep(0.5)
            socks = _sockets(_python_child(proc.pid))
        time.sleep(1.0)  # discovery under way: every transport it will use is open
        socks = _sockets(_python_child(proc.pid))
        shm = _participant_files([_python_child(proc.pid)])
    finally:
        proc.kill()
        proc.wait(timeout=30)
    assert socks, "the node opened no DDS socket at all"
    # every socket on loopback, or discovery's multicast group (joined on the
    # loopback interface only, by the profile's interface list): none on
    # 0.0.0.0 or on the machine's other addresses, as under LOCALHOST
    assert all(ip in ("127.0.0.1", "239.255.0.1") for _, ip, _, _ in socks), socks
    # no shared-memory transport: nothing a SIGKILL could leave in /dev/shm
    assert not shm, shm
    # no TCP at all: nothing but DDS over UDP is served
    assert not [s for s in socks if s[0].startswith("tcp")], socks
    # DDS's well-known ports for this domain (discovery and user unicast:
    # 7400 + 250 * domain + {0, 1, 10, 11, ...}) are bound to loopback
    domain = int(os.environ["ROS_DOMAIN_ID"])
    base = 7400 + 250 * domain
    well_known = [s for s in socks if base <= s[2] < base + 250]
    assert well_known, socks
    assert [ip for _, ip, _, _ in well_known].count("127.0.0.1") >= 2, well_known  # discovery + user unicast



#: RTPS 2.x: the participant's builtin-endpoint set (PID_BUILTIN_ENDPOINT_SET) and, in it, the four
#: XTypes TypeLookup service endpoints (request/reply, writer/reader: bits 12 to 15)
_PID_BUILTIN_ENDPOINT_SET, _PID_SENTINEL, _TYPE_LOOKUP_BITS = 0x0058, 0x0001, 0xF000
_SPDP_WRITER = b"\x00\x01\x00\xc2"            # ENTITYID_SPDP_BUILTIN_RTPSParticipant_WRITER
_DATA, _PAD, _INFO_TS = 0x15, 0x01, 0x09


def _parameters(buf: bytes, k: int, order: str):
    """(pid, value) of a parameter list from ``buf[k:]`` to its sentinel or the end, and where it ended."""
    out = []
    while k + 4 <= len(buf):
        pid, plen = struct.unpack(order + "HH", buf[k:k + 4])
        if pid == _PID_SENTINEL:
            return out, k + 4
        out.append((pid, buf[k + 4:k + 4 + plen]))
        k += 4 + plen
    return out, k


def _spdp_endpoint_sets(data: bytes):
    """(participant GUID prefix, builtin-endpoint set) of each participant
    announcement (a DATA of the SPDP writer) in one RTPS datagram; anything
    else, and anything cut short, is skipped."""
    out = []
    if len(data) < 20 or data[:4] != b"RTPS":
        return out
    prefix, i = data[8:20], 20                      # the RTPS header
    while i + 4 <= len(data):
        sid, flags = data[i], data[i + 1]
        order = "<" if flags & 1 else ">"
        length = struct.unpack(order + "H", data[i + 2:i + 4])[0]
        last = length == 0 and sid not in (_PAD, _INFO_TS)   # 0: to the end of the message
        body = data[i + 4:] if last else data[i + 4:i + 4 + length]
        if sid == _DATA and flags & 0x04 and len(body) >= 20 and body[8:12] == _SPDP_WRITER:
            k = 4 + struct.unpack(order + "H", body[2:4])[0]
            if flags & 0x02:                               # inline QoS first
                _, k = _parameters(body, k, order)
            payload = body[k:]
            plist = "<" if payload[:2] in (b"\x00\x03", b"\x00\x01") else ">"
            for pid, value in _parameters(payload, 4, plist)[0]:   # after the encapsulation header
                if pid == _PID_BUILTIN_ENDPOINT_SET and len(value) >= 4:
                    out.append((prefix, struct.unpack(plist + "I", value[:4])[0]))
        if last:
            break
        i += 4 + length
    return out


def _announcements(sock, seconds: float, until=lambda got: False):
    got = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and not until(got):
        try:
            data, _ = sock.recvfrom(65536)
        except socket.timeout:
            continue
        got += _spdp_endpoint_sets(data)
    return got


def test_a_node_announces_no_type_lookup_service():
    """The loopback profile turns Fast DDS's XTypes type propagation off
    (``fastdds.type_propagation``: disabled), so a participant announces no
    TypeLookup endpoints and no peer can send it a type request: Fast DDS 3.2.3
    answered one while a sim_node that refused ``n:=99`` was deleting its
    participant and died of a segmentation fault (docs/reliability.md). Read
    from the node's own discovery announcements (SPDP, on the domain's
    multicast port, loopback: a participant not heard before it started):
    sim_node's set is 0xfc3f without the setting (the bits there), 0xc3f with it."""
    path = shutil.which("sim_node")
    assert path, "sim_node not on PATH: source env.sh"
    port = 7400 + 250 * int(os.environ["ROS_DOMAIN_ID"])
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        sock.bind(("239.255.0.1", port))
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                        socket.inet_aton("239.255.0.1") + socket.inet_aton("127.0.0.1"))
        sock.settimeout(0.2)
        before = {p for p, _ in _announcements(sock, 1.0)}    # whoever is on the domain already
        proc = subprocess.Popen([path, "--ros-args", "-p", "n:=3"], stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        try:
            sets = _announcements(sock, 20.0, until=lambda got: sum(p not in before for p, _ in got) >= 2)
            assert proc.poll() is None, f"sim_node exited ({proc.returncode}) while it was heard"
        finally:
            proc.kill()
            proc.wait(timeout=30)
    finally:
        sock.close()
    node = [m for p, m in sets if p not in before]
    assert node, f"no announcement from the new participant (heard {[(p.hex(), hex(m)) for p, m in sets]})"
    assert all(m & 0x3 for m in node), [hex(m) for m in node]       # a participant's (the SPDP bits)
    assert not [hex(m) for m in node if m & _TYPE_LOOKUP_BITS], [hex(m) for m in node]
    # and every other participant of the suite's domain runs the profile too
    assert not [hex(m) for _, m in sets if m & _TYPE_LOOKUP_BITS], [hex(m) for _, m in sets]


def _fastdds_files(shm_dir="/dev/shm"):
    try:
        return {f for f in os.listdir(shm_dir) if "fastdds_" in f}
    except FileNotFoundError:
        return set()



def _flocks():
    """{pid: {inode, ...}} of the flock()s held now (from /proc/locks; waiters skipped)."""
    held: dict = {}
    with open("/proc/locks") as fh:
        for line in fh:
            parts = line.split()
            if "->" in parts or len(parts) < 6 or parts[1] != "FLOCK":
                continue
            held.setdefault(int(parts[4]), set()).add(int(parts[5].split(":")[-1]))
    return held


def _participant_files(pids, shm_dir="/dev/shm"):
    """The Fast DDS files of the participants of ``pids``: every lock file one
    of them holds, with its segment or port and the port's mutex."""
    inodes = set().union(*(_flocks().get(pid, set()) for pid in pids))
    out = set()
    for f in _fastdds_files(shm_dir):
        try:
            if os.stat(os.path.join(shm_dir, f)).st_ino not in inodes:
                continue
        except OSError:
            continue
        base = f.rsplit("_", 1)[0]
        out |= {f, base, f"sem.{base}_mutex"}
    return out & _fastdds_files(shm_dir)


@pytest.mark.fault
def test_stale_shared_memory_of_a_killed_node_is_cleaned_and_live_files_are_kept(tmp_path):
    """What a SIGKILLed node leaves in /dev/shm goes (see
    era_sim.dds.clean_stale_fastdds_shm); what living participants hold,
    and what a starting one has only just created, stays. The participants are
    told apart by the flocks they hold (/proc/locks), so another DDS process on
    the machine (a second test run) neither confuses the test nor is harmed by
    it: every clean-up here keeps files under 2 s old, as the nodes' own does."""
    from era_sim.dds import RANGE_VAR, clean_stale_fastdds_shm

    # The ERA setup uses no shared memory; a user's LOCALHOST range brings
    # rmw_fastrtps's shared-memory transport back, which is what is cleaned.
    shm_env = dict(os.environ, **{RANGE_VAR: "LOCALHOST"})

    def start():
        return subprocess.Popen([shutil.which("policy_node"), "--ros-args", "-p", "n:=3"], env=shm_env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    alive = start()  # a living participant: its files are locked
    proc = None
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not any(
                f.endswith("_el") for f in _participant_files([_python_child(alive.pid)])):
            time.sleep(0.2)
        mine = _participant_files([_python_child(alive.pid)])
        assert any(f.endswith("_el") for f in mine), "no Fast DDS lock files: is the SHM transport on?"
        clean_stale_fastdds_shm()  # zombies of earlier runs on this machine
        proc = start()
        _check_killed_node_cleaned(proc, mine, tmp_path)
    finally:
        for p in (proc, alive):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(timeout=30)


def _check_killed_node_cleaned(proc, mine, tmp_path):
    from era_sim.dds import clean_stale_fastdds_shm

    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not any(
                f.endswith("_el") for f in _participant_files([_python_child(proc.pid)])):
            time.sleep(0.2)
        time.sleep(2.5)   # its files older than the clean-up's 2 s guard
        theirs = _participant_files([_python_child(proc.pid)])
        assert any(f.endswith("_el") for f in theirs), "the policy_node process made no Fast DDS lock file"
        living = _participant_files(list(_flocks()))
        removed = {os.path.basename(p) for p in clean_stale_fastdds_shm()}
        assert not removed & living, "removed files of living participants"
        assert mine | theirs <= living
    finally:
        proc.kill()
        proc.wait(timeout=30)
    # killed: its files go (segment, port, lock, port mutex), ours and every living one's stay
    living = _participant_files(list(_flocks()))
    removed = {os.path.basename(p) for p in clean_stale_fastdds_shm()}
    assert theirs <= removed, (theirs, removed)
    assert any(f.startswith("fastdds_port") for f in removed)  # its ports too: what #6501 opens
    assert not removed & living, removed & living
    assert mine <= _fastdds_files()
    # a lock file nobody holds but created just now (a participant starting): kept
    fresh = tmp_path / "fastdds_port4242_el"
    fresh.write_bytes(b"")
    (tmp_path / "fastdds_port4242").write_bytes(b"x")
    assert clean_stale_fastdds_shm(str(tmp_path)) == []
    assert sorted(clean_stale_fastdds_shm(str(tmp_path), min_age_s=0.0)) == \
        [str(tmp_path / "fastdds_port4242"), str(fresh)]
    os.environ["ERA_SHM_CLEAN"] = "0"
    try:
        fresh.write_bytes(b"")
        assert clean_stale_fastdds_shm(str(tmp_path), min_age_s=0.0) == []
    finally:
        del os.environ["ERA_SHM_CLEAN"]


def test_python_warnings_of_a_node_go_to_its_logger_not_stderr():
    """numpy's overflow warnings and the like reach /rosout through the
    node's logger (era_sim.rosutil.route_warnings_to, used by every node's main)."""
    import warnings

    import numpy as np

    from era_sim.rosutil import route_warnings_to

    class Logger:
        def __init__(self):
            self.lines = []

        def warning(self, text):
            self.lines.append(text)

    log = Logger()
    restore = route_warnings_to(log)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always")
            np.float64(1e308) * np.float64(10.0)
    finally:
        restore()
    assert len(log.lines) == 1 and log.lines[0].startswith("RuntimeWarning: overflow"), log.lines
