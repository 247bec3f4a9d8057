"""Where DDS traffic may go: the one owner of the ERA's middleware environment.

Imports nothing of ROS, so that it can run before ``rclpy.init`` (and in
processes that never start ROS).

**The loopback setup.** Every ERA process (the nodes' ``main``, ``closed_loop``,
the ``era`` commands that start ROS, the benchmarks and the test harness)
calls :func:`configure_loopback` before it creates a participant, and
``env.sh`` exports the same two variables for other ROS tools:

- ``FASTDDS_DEFAULT_PROFILES_FILE`` = :data:`LOOPBACK_PROFILE`: Fast DDS with a
  single UDPv4 transport whose interface list is 127.0.0.1, and none of its
  builtin transports. Every socket is bound to 127.0.0.1 (discovery's
  multicast group is joined and sent to on the loopback interface only), and
  there is **no shared-memory transport**.
- ``ROS_AUTOMATIC_DISCOVERY_RANGE`` = ``SYSTEM_DEFAULT``: rmw_fastrtps leaves
  the transports to that profile. Under ``LOCALHOST`` it would add Fast
  DDS's shared-memory transport back to any profile (checked: 12 to 16 new
  files in ``/dev/shm`` per pair of participants) and open send sockets on
  0.0.0.0 and on the machine's other address.

The profile also turns Fast DDS's XTypes type propagation off
(``fastdds.type_propagation``: disabled): ROS matches endpoints on the type
name and its own type hash, and without it no participant offers the
TypeLookup service, so no peer can send it a type request. Fast DDS 3.2.3
answered such a request while a sim_node that refused ``n:=99`` was deleting
its participant, and died of a segmentation fault in ``WriterHistory`` (a
fresh-clone CI run; under load, 4 of 600 such starts without the setting and
0 of 400 with it: docs/reliability.md). tests/test_security.py reads the
announcements.

Why no shared memory: our fault tests SIGKILL node processes, which leaves
their Fast DDS segments and ports in ``/dev/shm``; a participant that later
opens such a port can crash inside Fast DDS (eProsima/Fast-DDS#6501), and the
in-process node serving a restarted, SIGKILLed sim_node died of a
segmentation fault in 1 of 40 stress runs even with the stale files removed
(:func:`clean_stale_fastdds_shm`). Over UDP on loopback a killed peer leaves
nothing behind. The loop benchmark gives the same two-process step rate
either way (docs/reliability.md).

A user's own choice wins: a profile already named (an empty value means "no
profile") is kept, and then, unless the user chose a range too, the range is
``LOCALHOST``, rmw's own way of keeping discovery on this machine.
"""

from __future__ import annotations

import os
import re
from typing import MutableMapping

LOOPBACK_PROFILE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "fastdds_loopback.xml")
PROFILE_VAR = "FASTDDS_DEFAULT_PROFILES_FILE"
RANGE_VAR = "ROS_AUTOMATIC_DISCOVERY_RANGE"


def configure_loopback(environ: MutableMapping[str, str] = os.environ) -> dict:
    """Set, where the user has not, the variables that keep DDS on loopback
    without shared memory (see the module docstring). Returns the two values
    in effect."""
    if os.path.isfile(LOOPBACK_PROFILE):
        environ.setdefault(PROFILE_VAR, LOOPBACK_PROFILE)
    # without the file Fast DDS would use every interface: then LOCALHOST
    environ.setdefault(RANGE_VAR, "SYSTEM_DEFAULT" if _is_packaged_profile(environ) else "LOCALHOST")
    return {PROFILE_VAR: environ.get(PROFILE_VAR, ""), RANGE_VAR: environ[RANGE_VAR]}


def _is_packaged_profile(environ: MutableMapping[str, str]) -> bool:
    """``environ`` names the packaged profile, and the file is there."""
    profile = environ.get(PROFILE_VAR, "")
    return bool(profile) and os.path.isfile(profile) and \
        os.path.realpath(profile) == os.path.realpath(LOOPBACK_PROFILE)


def in_loopback_setup(environ: MutableMapping[str, str] = os.environ) -> bool:
    """Whether participants made under ``environ`` get the loopback setup
    exactly: the packaged profile, and a range that leaves it as it is."""
    return _is_packaged_profile(environ) and environ.get(RANGE_VAR) == "SYSTEM_DEFAULT"


SHM_DIR = "/dev/shm"
_SHM_LOCK = re.compile(r"^fastdds_(port\d+|[0-9a-f]{16})_(el|sl)$")


def clean_stale_fastdds_shm(shm_dir: str = SHM_DIR, min_age_s: float = 2.0) -> list:
    """Remove the Fast DDS shared-memory files that no living process holds.

    The loopback setup uses no shared memory, so this matters where a user
    chose another profile or ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
    (rmw_fastrtps then adds Fast DDS's shared-memory transport). Each
    participant's segment and port in ``/dev/shm`` comes with a lock file
    (``*_el``, ``*_sl``) that its owner holds with ``flock`` while it lives.
    A process killed outright (SIGKILL, the OOM killer) leaves them behind,
    possibly half-written, and a participant that later opens such a
    port can crash inside Fast DDS (eProsima/Fast-DDS#6501). Every ERA node,
    and the test harness, calls this before it creates its participant.

    It does what eProsima's ``fastdds shm clean`` does (a file whose lock
    nobody holds is a zombie), with one more guard: lock files younger than
    ``min_age_s`` are left alone, so a participant that is starting right now
    (lock file created, not yet locked) is never touched. Files of other
    users cannot be removed and are skipped. Returns the paths removed.
    ``ERA_SHM_CLEAN=0`` turns it off. (A window remains: while this probes a
    zombie port's lock, for microseconds, a participant opening that very port
    would take it for a live one.)
    """
    if os.environ.get("ERA_SHM_CLEAN", "1") == "0":
        return []
    import fcntl
    import time

    try:
        names = os.listdir(shm_dir)
    except OSError:
        return []
    groups: dict = {}
    for name in names:
        m = _SHM_LOCK.match(name)
        if m:
            groups.setdefault(f"fastdds_{m.group(1)}", []).append(name)
    now = time.time()

    def in_use(lock: str) -> bool:
        """Young, unreadable, or flock-ed by a living owner (our probe lock
        is dropped again when the descriptor closes)."""
        path = os.path.join(shm_dir, lock)
        try:
            if now - os.stat(path).st_mtime < min_age_s:
                return True
            fd = os.open(path, os.O_RDONLY)
        except OSError:
            return True
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return False
        except OSError:
            return True
        finally:
            os.close(fd)

    removed = []
    for base, locks in groups.items():
        if any(in_use(lock) for lock in locks):
            continue
        for name in [base, f"sem.{base}_mutex"] + locks:
            path = os.path.join(shm_dir, name)
            try:
                os.remove(path)
                removed.append(path)
            except OSError:
                pass
    return removed


def prepare_process() -> dict:
    """What every ERA process does before its first participant: the
    loopback setup (:func:`configure_loopback`) and the stale shared-memory
    files of killed processes removed (:func:`clean_stale_fastdds_shm`, for a
    user's own profile that uses shared memory). Returns the variables in effect."""
    env = configure_loopback()
    clean_stale_fastdds_shm()
    return env


def main(argv=None) -> int:
    """``python -m era_sim.dds --exports``: the shell lines env.sh evaluates."""
    import shlex
    import sys

    args = sys.argv[1:] if argv is None else argv
    if args != ["--exports"]:
        print("usage: python -m era_sim.dds --exports", file=sys.stderr)
        return 2
    for name, value in configure_loopback().items():
        print(f"export {name}={shlex.quote(value)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
