"""Keep idle CPUs from halting while a lockstep loop runs (opt-in).

    ERA_KEEP_AWAKE=1 ros2 run era_sim sim_node ...
    ERA_KEEP_AWAKE=1 era run --n 5 ...

A lockstep loop across two processes is a ping-pong: each side sleeps until
the other's message arrives. On a virtual machine a sleeping vCPU halts, and
waking it is expensive: here (a Firecracker guest, ``cpuidle_haltpoll``
with ``guest_halt_poll_ns=0``) a ``publish()`` to a reader in another
process costs about 5 us when that reader's CPU is awake and 50-100 us when
it has gone idle, and the reader's thread wakes as late again
(``benchmarks/bench_loop.py --keep-awake`` prints the figures).

:class:`KeepAwake` starts one spinner process per CPU this process may run
on, pinned to that CPU, under the ``SCHED_IDLE`` policy: the kernel runs it
only when nothing else wants that CPU, and any woken task preempts it at
once, so it takes no time from real work; it only keeps the vCPU from
halting. The price is power (and, on a shared host, cycles the host could
have given elsewhere): leave it off unless throughput across processes
matters more. The spinners die with the process that started them (parent
death signal, and a parent-pid check as a backup) and are stopped when the
context exits.

The kernel's own remedy is guest halt polling
(``/sys/module/haltpoll/parameters/guest_halt_poll_ns``), a machine setting
this project does not touch.
"""

from __future__ import annotations

import os
import subprocess
import sys
from typing import Iterable, List, Mapping, Optional

ENV = "ERA_KEEP_AWAKE"

# Run with ``python -c`` (no package import, so it starts in milliseconds).
_SPINNER = r"""
import ctypes, os, signal, sys
cpu, parent = int(sys.argv[1]), int(sys.argv[2])
try:
    ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
except Exception:
    pass
if os.getppid() != parent:
    sys.exit(0)
os.sched_setaffinity(0, {cpu})
os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
print("ready", flush=True)
i = 0
while True:
    i += 1
    if not i & 0x3FFFF and os.getppid() != parent:
        break
"""


class KeepAwake:
    """One ``SCHED_IDLE`` spinner per CPU (a context manager); see the module doc."""

    def __init__(self, cpus: Optional[Iterable[int]] = None) -> None:
        if not (hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_IDLE")
                and hasattr(os, "sched_getaffinity")):
            raise OSError("KeepAwake needs Linux (SCHED_IDLE and CPU affinity)")
        allowed = os.sched_getaffinity(0)
        self.cpus: List[int] = sorted(allowed if cpus is None else set(cpus))
        bad = [c for c in self.cpus if c not in allowed]
        if bad or not self.cpus:
            raise ValueError(f"KeepAwake cpus must be a non-empty subset of {sorted(allowed)}, got {self.cpus}")
        self._procs: List[subprocess.Popen] = []

    @property
    def pids(self) -> List[int]:
        return [p.pid for p in self._procs]

    def start(self) -> "KeepAwake":
        if self._procs:
            return self
        try:
            for cpu in self.cpus:
                self._procs.append(subprocess.Popen(
                    [sys.executable, "-c", _SPINNER, str(cpu), str(os.getpid())],
                    stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                    start_new_session=True))  # no Ctrl-C from the terminal: we stop them
            for p in self._procs:
                line = p.stdout.readline()
                if line.strip() != b"ready":
                    err = p.stderr.read().decode(errors="replace").strip()
                    raise OSError(f"keep-awake spinner failed to start: {err or 'no output'}")
        except BaseException:
            self.stop()
            raise
        return self

    def stop(self) -> None:
        for p in self._procs:
            if p.poll() is None:
                p.kill()
        for p in self._procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:  # pragma: no cover - a kill that did not land
                pass
            for f in (p.stdout, p.stderr):
                if f is not None:
                    f.close()
        self._procs = []

    def __enter__(self) -> "KeepAwake":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def from_env(environ: Mapping[str, str] = os.environ) -> Optional[KeepAwake]:
    """``ERA_KEEP_AWAKE``: unset, empty or ``0``: None; ``1``: a KeepAwake
    (not started); anything else is refused with a clear error."""
    value = environ.get(ENV, "").strip()
    if value in ("", "0"):
        return None
    if value == "1":
        return KeepAwake()
    raise ValueError(f"{ENV} must be 0 or 1, got {value!r}")
