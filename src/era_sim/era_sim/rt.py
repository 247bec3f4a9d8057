"""Real-time practice for a Python control loop, without ROS.

What a node may ask of its process (sim_node's and policy_node's ``rt_gc``,
``cpu_affinity``, ``sched_fifo`` and ``blas_threads`` parameters,
era_sim.rosutil.RtParameters):

- **garbage collection** (:data:`GC_MODES`): ``default`` (CPython's automatic
  collector); ``freeze`` (collect once, then ``gc.freeze()`` everything
  alive: the modules, the policy, the node; later collections walk only what
  is newer); ``manual`` (``freeze``, then the automatic collector off and
  :meth:`GcControl.after_work` collecting at a point the node chooses, right
  after a tick's work, by CPython's own thresholds);
- **CPU affinity** (:func:`parse_cpu_list`, :func:`set_affinity`): every
  thread of the process on the given cores;
- **SCHED_FIFO** (:func:`set_fifo`): every thread of the process at that
  real-time priority (0: back to SCHED_OTHER); refused without CAP_SYS_NICE,
  which the caller reports and carries on from.

- **BLAS threads** (:func:`parse_blas_threads`, :func:`set_blas_threads`):
  the threads numpy's OpenBLAS uses for a matrix product (the networks'
  layers); :data:`BLAS_THREADS_DEFAULT`, 1, is the nodes' default, and 0
  gives back the count the library had before this process first changed it
  (:func:`blas_threads_library`: one per core unless ``OPENBLAS_NUM_THREADS``
  said otherwise). Its workers spin waiting for work, so beside other busy
  processes they wait for a core: docs/performance.md has the figures
  (``rollout:learned``'s decision p99 at n = 12 about x0.1 with one thread
  there, the same on an idle machine), and ``python
  benchmarks/bench_decide.py`` prints its own run's.

All four are process-wide (a gc mode, an affinity, a policy and a thread pool
belong to the process, not to one node in it).

And the instruments of the 1 kHz benchmark (benchmarks/bench_realtime.py):
:class:`TickTrace` (each timer tick's start, end, scheduled time, thread CPU
time and run-queue wait, in preallocated arrays), :class:`IntervalLog` (gc
collections through ``gc.callbacks``; other callbacks), and :func:`attribute`,
which names what overlapped each missed deadline.
"""

from __future__ import annotations

import contextlib
import gc
import os
import time
from typing import Optional, Sequence

import numpy as np

from .params import is_whole

GC_MODES = ("default", "freeze", "manual")
#: a timer period longer than this many nominal periods is a missed deadline
MISSED_FACTOR = 1.5
FIFO_MAX = 99


def parse_gc_mode(value) -> str:
    if not isinstance(value, str) or value not in GC_MODES:
        raise ValueError(f"rt_gc must be one of {', '.join(GC_MODES)}, got {value!r}")
    return value


def available_cpus() -> frozenset:
    """The cores this process may run on."""
    return frozenset(os.sched_getaffinity(0))


def parse_cpu_list(value, available: Optional[frozenset] = None) -> Optional[tuple]:
    """'' -> None (leave the affinity alone); '0', '0,1', '0-1' (or an int: one
    core, as ``-p cpu_affinity:=1`` gives it) -> the sorted cores, each one
    this process may run on; ValueError otherwise."""
    if isinstance(value, int) and not isinstance(value, bool):
        value = str(value)
    if not isinstance(value, str):
        raise ValueError(f"cpu_affinity must be a string of cores such as '0' or '0,1' or '0-1', got {value!r}")
    text = value.strip()
    if not text:
        return None
    available = available_cpus() if available is None else available
    cores = set()
    for part in text.split(","):
        lo, sep, hi = part.strip().partition("-")
        try:
            a = int(lo)
            b = int(hi) if sep else a
        except ValueError:
            raise ValueError(f"cpu_affinity {value!r}: {part.strip()!r} is not a core number or a range "
                             "such as 0-1") from None
        if a < 0 or b < a:
            raise ValueError(f"cpu_affinity {value!r}: {part.strip()!r} is not a core number or a range a-b "
                             "with 0 <= a <= b")
        if b - a > 4096:
            raise ValueError(f"cpu_affinity {value!r}: range {part.strip()!r} is too long")
        cores.update(range(a, b + 1))
    missing = sorted(cores - set(available))
    if missing:
        raise ValueError(f"cpu_affinity {value!r}: core(s) {missing[:8]} not available to this process "
                         f"(available: {','.join(map(str, sorted(available)))})")
    return tuple(sorted(cores))


def parse_fifo_priority(value) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= FIFO_MAX:
        raise ValueError(f"sched_fifo must be an integer priority 1..{FIFO_MAX}, or 0 for off, got {value!r}")
    return value


#: OpenBLAS threads of a node's process unless its ``blas_threads`` says otherwise (module docstring)
BLAS_THREADS_DEFAULT = 1
BLAS_THREADS_MAX = 256
_blas_libs: list = []          # threadpoolctl's controllers of the BLAS libraries, found once
_blas_original: dict = {}      # each one's own thread count (by file), read before the first change


def parse_blas_threads(value) -> int:
    """1..256 threads, or 0 for the library's own count (:func:`blas_threads_library`)."""
    if not is_whole(value, 0, BLAS_THREADS_MAX):
        raise ValueError(f"blas_threads must be an integer 1..{BLAS_THREADS_MAX}, or 0 for the library's "
                         f"default, got {value!r}")
    return value


def _blas():
    """threadpoolctl's controllers of the BLAS libraries loaded at the first call (numpy's, at its
    import), each one's own count noted then. Found once: a search of the loaded libraries costs
    0.6 to 0.9 ms here, and a node's status (its /diagnostics, once a second at 1 kHz too) reads the
    count; ``num_threads`` asks the library each time."""
    if not _blas_libs:
        from threadpoolctl import ThreadpoolController

        _blas_libs.extend(ThreadpoolController().select(user_api="blas").lib_controllers)
        for lib in _blas_libs:
            _blas_original.setdefault(lib.filepath, lib.num_threads)
    return _blas_libs


def blas_threads_now() -> int:
    """The BLAS threads in effect (the most of any library loaded; 0: none loaded)."""
    return max([lib.num_threads for lib in _blas()] or [0])


def blas_threads_library() -> int:
    """The count the BLAS libraries had before this process first changed it (0: none loaded)."""
    _blas()
    return max(_blas_original.values() or [0])


def set_blas_threads(threads: int) -> int:
    """The BLAS libraries numpy has loaded (threadpoolctl) at ``threads``
    threads each (0: each at its own count from before this process first
    changed it). Returns the count now in effect (0 where none is loaded),
    which the caller compares with what it asked for: threadpoolctl lets only
    the thread that first changed an OpenBLAS count change it again (its
    ``clear_controlling_thread`` is called first, so this thread may)."""
    parse_blas_threads(threads)
    for lib in _blas():
        _set_lib_threads(lib, int(threads) or _blas_original[lib.filepath])
    return blas_threads_now()


def _set_lib_threads(lib, threads: int) -> None:
    clear = getattr(type(lib), "clear_controlling_thread", None)
    if clear is not None:
        clear(force=True)
    lib.set_num_threads(threads)


@contextlib.contextmanager
def blas_threads(threads: int = BLAS_THREADS_DEFAULT):
    """The BLAS libraries at ``threads`` threads inside the block (as a node
    makes its decisions, :data:`BLAS_THREADS_DEFAULT`), at their count from
    before it after (:func:`set_blas_threads`)."""
    before = [(lib, lib.num_threads) for lib in _blas()]
    set_blas_threads(threads)
    try:
        yield
    finally:
        for lib, count in before:          # each library its own count again
            _set_lib_threads(lib, count)


def _threads() -> list:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def set_affinity(cores: Sequence[int]) -> Optional[str]:
    """Every thread of this process (and those they start later) on ``cores``.
    None when done, else why it was refused (every thread back where it was)."""
    done = []
    for tid in _threads():
        try:
            old = os.sched_getaffinity(tid)
            os.sched_setaffinity(tid, cores)
            done.append((tid, old))
        except ProcessLookupError:  # a thread that ended meanwhile
            pass
        except OSError as exc:
            for t, prev in done:  # all or nothing
                try:
                    os.sched_setaffinity(t, prev)
                except OSError:
                    pass
            return f"cpu_affinity {list(cores)} refused ({exc.strerror or exc}); left as it was"
    return None


def set_fifo(priority: int) -> Optional[str]:
    """Every thread of this process at SCHED_FIFO ``priority`` (0: SCHED_OTHER).
    None when done, else why it was refused (nothing changed then)."""
    if priority:
        policy, param = os.SCHED_FIFO, os.sched_param(priority)
    else:
        policy, param = os.SCHED_OTHER, os.sched_param(0)
    done = []
    for tid in _threads():
        try:
            old = (os.sched_getscheduler(tid), os.sched_getparam(tid))
            os.sched_setscheduler(tid, policy, param)
            done.append((tid, old))
        except ProcessLookupError:
            pass
        except OSError as exc:     # PermissionError (no CAP_SYS_NICE) and any other refusal
            for t, (p, prm) in done:  # all or nothing
                try:
                    os.sched_setscheduler(t, p, prm)
                except OSError:
                    pass
            return (f"SCHED_FIFO priority {priority} refused ({exc.strerror}: needs CAP_SYS_NICE or an "
                    "RLIMIT_RTPRIO that allows it); running at the normal policy")
    return None


class GcControl:
    """One process's garbage-collection mode (see the module docstring)."""

    def __init__(self) -> None:
        self.mode = "default"
        self.collections = [0, 0, 0]  # manual: collections it ran, by generation

    def apply(self, mode: str) -> None:
        mode = parse_gc_mode(mode)
        if mode == "default":
            gc.unfreeze()
            gc.enable()
        else:
            gc.collect()
            gc.freeze()
            if mode == "manual":
                gc.disable()
            else:
                gc.enable()
        self.mode = mode

    def after_work(self) -> None:
        """manual: collect what CPython's thresholds say is due, now (the caller
        has just finished its tick's work)."""
        if self.mode != "manual":
            return
        c0, c1, c2 = gc.get_count()
        t0, t1, t2 = gc.get_threshold()
        if c0 < t0:
            return
        gen = 2 if c1 >= t1 and c2 >= t2 else 1 if c1 >= t1 else 0
        gc.collect(gen)
        self.collections[gen] += 1


class RunDelay:
    """This thread's time runnable but waiting for a CPU (ns, cumulative), from
    /proc/thread-self/schedstat; 0 where the kernel has none."""

    def __init__(self) -> None:
        try:
            self._fd = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
        except OSError:
            self._fd = None

    def read(self) -> int:
        if self._fd is None:
            return 0
        try:
            return int(os.pread(self._fd, 64, 0).split()[1])
        except (OSError, IndexError, ValueError):
            return 0

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


class IntervalLog:
    """Intervals [start, end) in monotonic ns with a small integer tag, in
    preallocated arrays (the newest ``capacity``)."""

    def __init__(self, capacity: int) -> None:
        self.start = np.zeros(capacity, dtype=np.int64)
        self.end = np.zeros(capacity, dtype=np.int64)
        self.tag = np.zeros(capacity, dtype=np.int64)
        self.count = 0
        self._open = 0

    def add(self, start: int, end: int, tag: int = 0) -> None:
        i = self.count % self.start.size
        self.start[i], self.end[i], self.tag[i] = start, end, tag
        self.count += 1

    def arrays(self) -> dict:
        n = min(self.count, self.start.size)
        order = np.argsort(self.start[:n], kind="stable")
        return {"start": self.start[:n][order], "end": self.end[:n][order], "tag": self.tag[:n][order]}

    # gc.callbacks: a collection's start and stop, tagged with its generation
    def gc_callback(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._open = time.monotonic_ns()
        elif self._open:
            self.add(self._open, time.monotonic_ns(), info.get("generation", -1))
            self._open = 0

    def watch_gc(self) -> None:
        if self.gc_callback not in gc.callbacks:
            gc.callbacks.append(self.gc_callback)

    def unwatch_gc(self) -> None:
        if self.gc_callback in gc.callbacks:
            gc.callbacks.remove(self.gc_callback)


TICK_FIELDS = ("start", "end", "scheduled", "cpu", "run_delay", "age", "lag", "held", "ended")


class TickTrace:
    """Per-tick records of a periodic timer, preallocated (the newest ``capacity``):
    callback ``start`` and ``end`` (monotonic ns), the ``scheduled`` expiry
    (ns; from the timer's time until its next call), thread ``cpu`` ns spent
    in the callback, cumulative ``run_delay`` ns at its start
    (:class:`RunDelay`), and the command applied: its ``age`` since it
    arrived (ns), its ``lag`` (states it is behind), ``held`` (no fresh one);
    ``ended``: the tick ended an episode (and started the next)."""

    def __init__(self, capacity: int) -> None:
        self.capacity = int(capacity)
        self.data = {f: np.zeros(self.capacity, dtype=np.int64) for f in TICK_FIELDS}
        self.count = 0
        self.gc = IntervalLog(max(1024, self.capacity // 4))
        self.other = IntervalLog(max(1024, self.capacity * 2))  # the node's other callbacks
        self.run_delay = RunDelay()

    def clear(self) -> None:
        self.count = 0
        self.gc.count = 0
        self.other.count = 0

    def record(self, start: int, end: int, scheduled: int, cpu: int, run_delay: int, age: int, lag: int,
               held: int, ended: int = 0) -> None:
        i = self.count % self.capacity
        d = self.data
        d["start"][i], d["end"][i], d["scheduled"][i], d["cpu"][i] = start, end, scheduled, cpu
        d["run_delay"][i], d["age"][i], d["lag"][i], d["held"][i] = run_delay, age, lag, held
        d["ended"][i] = ended
        self.count += 1

    def arrays(self) -> dict:
        """The recorded ticks in time order, and the gc and other-callback intervals."""
        n = min(self.count, self.capacity)
        k = self.count % self.capacity if self.count > self.capacity else 0
        out = {f: np.roll(a[:n], -k) for f, a in self.data.items()}
        out.update({f"gc_{f}": v for f, v in self.gc.arrays().items()})
        out.update({f"other_{f}": v for f, v in self.other.arrays().items()})
        return out


class _Intervals:
    """Sorted, non-overlapping intervals [s, e) (ns), asked for their overlap with a window."""

    def __init__(self, s, e) -> None:
        s = np.asarray(s, dtype=np.int64)
        e = np.asarray(e, dtype=np.int64)
        order = np.argsort(s, kind="stable")
        self.s, self.e = s[order], e[order]
        self.ends = np.maximum.accumulate(self.e) if self.e.size else self.e

    def clip(self, a0: int, a1: int):
        """The parts of the intervals inside [a0, a1), as two arrays."""
        if a1 <= a0 or self.s.size == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        lo = int(np.searchsorted(self.ends, a0, side="right"))
        hi = int(np.searchsorted(self.s, a1, side="left"))
        s = np.maximum(self.s[lo:hi], a0)
        e = np.minimum(self.e[lo:hi], a1)
        keep = e > s
        return s[keep], e[keep]

    def overlap(self, a0: int, a1: int) -> float:
        s, e = self.clip(a0, a1)
        return float((e - s).sum())

    def overlap_within(self, other: "_Intervals", a0: int, a1: int) -> float:
        """Overlap of these intervals with ``other``'s, inside [a0, a1)."""
        s, e = other.clip(a0, a1)
        return sum(self.overlap(int(x), int(y)) for x, y in zip(s, e))


CAUSES = ("gc", "tick callback", "other callbacks", "scheduler (run queue)", "executor wake", "unexplained")


def attribute(trace: dict, period_ns: float, late_factor: Optional[float] = None, min_frac: float = 0.1) -> dict:
    """Name what overlapped each late tick: a period over ``late_factor`` x nominal
    (a missed deadline, as SimNode.period_stats counts them).

    For a late tick k, the window is (start[k-1], start[k]) and each cause's
    amount in it (ns):

    - ``gc``: gc collections overlapping the window;
    - ``tick callback``: tick k-1's own callback (physics + publish), less
      the gc inside it;
    - ``other callbacks``: the node's other callbacks overlapping the window
      (commands, diagnostics), less the gc inside them;
    - ``scheduler (run queue)``: the thread's run-queue wait in the window
      (runnable, no CPU: other processes, or the VM's);
    - ``executor wake``: from the later of the scheduled expiry and the end of
      tick k-1 to the start of tick k, less the gc, other callbacks and
      run-queue wait in it (the timer's and executor's own latency);
    - ``unexplained``: what of the lateness (period - nominal) none of these covers.

    A cause overlaps a late tick when its amount is at least ``min_frac`` of
    the period. Returns {"ticks", "late", "causes": {cause: {"ticks",
    "primary", "total_ms", "max_ms"}}} (``primary``: the late ticks where it
    is the largest amount)."""
    start = np.asarray(trace["start"], dtype=np.int64)
    out = {"ticks": int(start.size), "late": 0,
           "causes": {c: {"ticks": 0, "primary": 0, "total_ms": 0.0, "max_ms": 0.0} for c in CAUSES}}
    if start.size < 2:
        return out
    end = np.asarray(trace["end"], dtype=np.int64)
    sched = np.asarray(trace["scheduled"], dtype=np.int64)
    rdel = np.asarray(trace["run_delay"], dtype=np.int64)
    late_factor = MISSED_FACTOR if late_factor is None else late_factor
    late = np.nonzero(np.diff(start) > late_factor * period_ns)[0] + 1      # indices k of late ticks
    out["late"] = int(late.size)
    empty = np.zeros(0, dtype=np.int64)
    gcs = _Intervals(trace.get("gc_start", empty), trace.get("gc_end", empty))
    oth = _Intervals(trace.get("other_start", empty), trace.get("other_end", empty))
    amounts = np.zeros((len(CAUSES), late.size))
    for j, k in enumerate(late):
        w0, w1 = int(start[k - 1]), int(start[k])
        p0, p1 = w0, int(end[k - 1])
        g = gcs.overlap(w0, w1)
        tick = max(0.0, (p1 - p0) - gcs.overlap(p0, p1))
        other = max(0.0, oth.overlap(w0, w1) - gcs.overlap_within(oth, w0, w1))
        runq = float(max(0, rdel[k] - rdel[k - 1]))
        g0 = min(max(int(sched[k]), p1), w1)
        wake = max(0.0, (w1 - g0) - gcs.overlap(g0, w1) - oth.overlap(g0, w1) - runq)
        unexpl = max(0.0, (w1 - w0) - period_ns - (g + tick + other + runq + wake))
        amounts[:, j] = (g, tick, other, runq, wake, unexpl)
    primary = np.argmax(amounts, axis=0) if late.size else np.zeros(0, dtype=int)
    floor = min_frac * period_ns
    for i, c in enumerate(CAUSES):
        a = amounts[i]
        hit = a >= floor
        out["causes"][c] = {"ticks": int(hit.sum()), "primary": int(np.sum((primary == i) & hit)),
                            "total_ms": round(float(a[hit].sum()) / 1e6, 3),
                            "max_ms": round(float(a.max()) / 1e6, 3) if a.size else 0.0}
    return out


def jitter_stats(start_ns: np.ndarray, period_s: float) -> dict:
    """:func:`interval_stats` of tick start times (ns)."""
    return interval_stats(np.diff(np.asarray(start_ns, dtype=np.float64)) / 1e9, period_s)


def interval_stats(iv: np.ndarray, period_s: float) -> dict:
    """|period - nominal| p50 / p99 / max (us) and missed deadlines (periods
    over ``MISSED_FACTOR`` x nominal) of timer periods ``iv`` (s): the figures
    of SimNode.period_stats and of the benchmarks."""
    iv = np.asarray(iv, dtype=np.float64)
    if iv.size == 0:
        return {"ticks": 0}
    jitter = np.abs(iv - period_s) * 1e6
    return {"ticks": int(iv.size), "jitter_p50_us": round(float(np.percentile(jitter, 50)), 1),
            "jitter_p99_us": round(float(np.percentile(jitter, 99)), 1),
            "jitter_max_us": round(float(jitter.max()), 1),
            "missed_deadlines": int(np.count_nonzero(iv > MISSED_FACTOR * period_s))}
