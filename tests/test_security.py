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
def test_a_node_opens_no_tcp_socket_and_binds_dds_ports_to_loopback(exe):
    path = shutil.which(exe)
    assert path, f"{exe} not on PATH: source env.sh"
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert os.environ["FASTDDS_DEFAULT_PROFILES_FILE"].endswith("fastdds_loopback.xml")
    proc = subprocess.Popen([path, "--ros-args", "-p", "n:=3"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 20
        socks = []
        while time.monotonic() < deadline and not any(p.startswith("udp") for p, *_ in socks):
            time.sleep(0.5)
            socks = _sockets(_python_child(proc.pid))
    finally:
        proc.kill()
        proc.wait(timeout=30)
    assert socks, "the node opened no DDS socket at all"
    # no TCP at all: nothing but DDS (UDP / shared memory) is served
    assert not [s for s in socks if s[0].startswith("tcp")], socks
    # DDS's well-known ports for this domain (discovery and user unicast:
    # 7400 + 250 * domain + {0, 1, 10, 11, ...}) are bound to loopback
    domain = int(os.environ["ROS_DOMAIN_ID"])
    base = 7400 + 250 * domain
    well_known = [s for s in socks if base <= s[2] < base + 250]
    assert well_known, socks
    assert all(ip == "127.0.0.1" for _, ip, _, _ in well_known), well_known
