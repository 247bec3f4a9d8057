"""Work split into deterministic tasks, run here or on a Ray cluster (``--ray``).

The one module that imports Ray, and only when a command is given ``--ray``:

    era distill --n 8 --out runs/d8 --ray auto             # the cluster this machine belongs to
    era eval --policy greedy pd --n 3 5 --ray 10.0.0.5:6379   # a head node's address
    era energy --ray local --workers 2                     # start a Ray instance here, 2 CPUs

A command describes its work as a list of tasks and one function of a task;
:meth:`Pool.map` runs them and returns the results in task order, whatever
order they finish in. Each task is deterministic given its inputs (its seed
among them), so the results are the same with one worker, many, or none
(the plain path, which runs the tasks one after another in this process and
never imports Ray). On Ray, the tasks are submitted with ``max_retries``: a
task whose worker process or node dies is run again, and as each result is
kept by its task's index, none is lost or counted twice.

``local`` starts a private instance that stays on this machine: its node
address is 127.0.0.1 (every Ray server of it listens on loopback only), no
dashboard, and Ray's usage statistics off (``RAY_USAGE_STATS_ENABLED=0``
before Ray is imported, unless the user set it). A cluster address is the
user's choice of network; the workers there need this project installed
(the same versions) and any file a task names (an artifact path) readable.

Progress bars (tqdm, on stderr) show tasks or labels per second and the ETA;
they are off with ``--quiet`` and whenever stderr is not a terminal.
"""
from __future__ import annotations

import os
import socket
import sys
import threading
from typing import Any, Callable, Iterator, List, Optional, Sequence, Tuple

__all__ = ["Pool", "add_arguments", "pool_of", "progress", "CONNECT_TIMEOUT_S", "MAX_RETRIES"]

#: seconds to reach a cluster's address (the TCP probe, then Ray's handshake)
CONNECT_TIMEOUT_S = float(os.environ.get("ERA_RAY_CONNECT_TIMEOUT", "30"))
#: times Ray runs a task again whose worker or node died
MAX_RETRIES = 4


def add_arguments(parser, unit: str = "task") -> None:
    """``--ray ADDRESS``, ``--workers N`` and ``--quiet`` on a command's parser."""
    parser.add_argument("--ray", metavar="ADDRESS", default=None,
                        help="run the tasks on Ray: 'auto' (the cluster this machine is in), a head node "
                             "HOST:PORT or ray://HOST:PORT, or 'local' (start one here, on 127.0.0.1); "
                             "without it everything runs in this process and Ray is not imported")
    parser.add_argument("--workers", type=int, default=None,
                        help=f"with --ray: the most {unit}s running at once (default: as many as the "
                             "cluster's CPUs take); with --ray local, also the CPUs it starts with")
    parser.add_argument("--quiet", action="store_true",
                        help="no progress bar (stderr), and with --ray only Ray's errors")


def pool_of(args) -> "Pool":
    """The :class:`Pool` of a command's ``--ray``, ``--workers`` and ``--quiet``."""
    return Pool(getattr(args, "ray", None), workers=getattr(args, "workers", None),
                quiet=getattr(args, "quiet", False))


def progress(total: Optional[int], desc: str, unit: str, quiet: bool = False):
    """A tqdm bar on stderr (rate and ETA), disabled with ``quiet`` or when
    stderr is not a terminal."""
    from tqdm import tqdm
    disable = quiet or not (hasattr(sys.stderr, "isatty") and sys.stderr.isatty())
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, disable=disable, dynamic_ncols=True,
                smoothing=0.1)


def _run_chunk(fn: Callable[[Any], Any], items: Sequence[Any]) -> List[Any]:
    """What a Ray task runs: ``fn`` over its share of the items."""
    return [fn(x) for x in items]


class Pool:
    """Runs ``fn`` over tasks: in this process (``address`` None) or on Ray.

    A context manager: entering connects (or starts ``local``), leaving
    disconnects what it connected. Errors a user can cause (an address that
    is garbage, unreachable or not a Ray cluster; ``--workers`` without
    ``--ray``) are one ValueError."""

    def __init__(self, address: Optional[str] = None, workers: Optional[int] = None, quiet: bool = False,
                 max_retries: int = MAX_RETRIES):
        if address is not None and not str(address).strip():
            raise ValueError("--ray: empty address (auto, local, HOST:PORT or ray://HOST:PORT)")
        if address is None and workers is not None:
            raise ValueError("--workers needs --ray (without it the tasks run one after another here)")
        if workers is not None and int(workers) < 1:
            raise ValueError(f"--workers must be >= 1, got {workers}")
        self.address = None if address is None else str(address).strip()
        self.workers = None if workers is None else int(workers)
        self.quiet = bool(quiet)
        self.max_retries = int(max_retries)
        self._ray = None
        self._remote = None
        self._connected_here = False

    @property
    def on_ray(self) -> bool:
        return self.address is not None

    def __enter__(self) -> "Pool":
        if self.on_ray:
            self._connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._ray is not None and self._connected_here:
            self._ray.shutdown()
        self._ray, self._remote, self._connected_here = None, None, False

    # --- Ray ----------------------------------------------------------------
    def _connect(self) -> None:
        address = self.address
        local = address == "local"
        # a Ray started here reports nothing and binds to loopback whatever the
        # environment says; a cluster the user names keeps its own settings
        set_env = os.environ.__setitem__ if local else os.environ.setdefault
        set_env("RAY_USAGE_STATS_ENABLED", "0")
        if not local and address != "auto":
            host, _ = _probe(address)
        if local or (address != "auto" and _is_loopback(host)):
            # Ray's own switch for a node that is no cluster member: its node
            # address is then the loopback one and its servers bind to it (read
            # when Ray is imported); without it Ray swaps 127.0.0.1 for this
            # machine's network address
            set_env("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
        import ray
        self._ray = ray
        if ray.is_initialized():        # a driver already connected (a test, a notebook): use it
            self._connected_here = False
        else:
            kwargs = dict(include_dashboard=False, log_to_driver=True,
                          logging_level="ERROR" if self.quiet else "INFO")
            if local:
                kwargs.update(address="local", _node_ip_address="127.0.0.1", num_cpus=self.workers)
            else:
                kwargs.update(address=address)
            _init_with_timeout(ray, kwargs, address)
            self._connected_here = True
        self._remote = ray.remote(max_retries=self.max_retries, retry_exceptions=False)(_run_chunk)

    def _slots(self) -> int:
        if self.workers is not None:
            return self.workers
        return max(1, int(self._ray.cluster_resources().get("CPU", 1)))

    # --- the map --------------------------------------------------------------
    def imap(self, fn: Callable[[Any], Any], items: Sequence[Any], bar=None,
             chunk: int = 1) -> Iterator[Tuple[int, Any]]:
        """``(index, fn(items[index]))`` as each finishes (in task order here,
        in finishing order on Ray); ``chunk`` items a Ray task."""
        items = list(items)
        if bar is not None and bar.total is not None:
            bar.total += len(items)
            bar.refresh()
        if not self.on_ray:
            for i, x in enumerate(items):
                r = fn(x)
                if bar is not None:
                    bar.update(1)
                yield i, r
            return
        yield from self._imap_ray(fn, items, bar, max(1, int(chunk)))

    def _imap_ray(self, fn, items, bar, chunk):
        ray = self._ray
        starts = list(range(0, len(items), chunk))
        fn_ref = ray.put(fn)                 # shipped once, not once a task
        limit = self._slots()
        pending, nxt = {}, 0
        while nxt < len(starts) or pending:
            while nxt < len(starts) and len(pending) < limit:
                s = starts[nxt]
                pending[self._remote.remote(fn_ref, items[s:s + chunk])] = s
                nxt += 1
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                s = pending.pop(ref)
                try:
                    results = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:   # the task's own error, as raised there
                    cause = getattr(exc, "cause", None)
                    raise (cause if isinstance(cause, BaseException) else exc) from None
                if bar is not None:
                    bar.update(len(results))
                for j, r in enumerate(results):
                    yield s + j, r

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any], bar=None, chunk: int = 1) -> List[Any]:
        """``[fn(x) for x in items]``, run as tasks; in task order, each exactly once."""
        items = list(items)
        out: List[Any] = [None] * len(items)
        seen = [False] * len(items)
        for i, r in self.imap(fn, items, bar=bar, chunk=chunk):
            if seen[i]:
                raise RuntimeError(f"task {i} returned twice")
            out[i], seen[i] = r, True
        if not all(seen):
            raise RuntimeError(f"{seen.count(False)} task(s) returned no result")
        return out

    def progress(self, total: Optional[int], desc: str, unit: str):
        """A bar for this pool's maps (off with ``quiet`` or no terminal)."""
        return progress(total, desc, unit, quiet=self.quiet)


def _split_address(address: str) -> Tuple[str, int]:
    rest = address.split("://", 1)[1] if "://" in address else address
    host, sep, port = rest.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--ray {address!r}: expected auto, local, HOST:PORT or ray://HOST:PORT")
    return host, int(port)


def _probe(address: str) -> Tuple[str, int]:
    """One TCP connection to the address, so that an unreachable one is an
    error in seconds (Ray itself retries for minutes). Returns (host, port)."""
    host, port = _split_address(address)
    try:
        socket.create_connection((host, port), timeout=min(CONNECT_TIMEOUT_S, 10.0)).close()
    except OSError as exc:
        raise ValueError(f"--ray {address!r}: cannot reach {host}:{port} ({exc.strerror or exc})") from None
    return host, port


def _is_loopback(host: str) -> bool:
    import ipaddress
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class _Deadline(BaseException):
    """The connection's deadline passed."""


def _init_with_timeout(ray, kwargs: dict, address: str) -> None:
    """``ray.init`` with a deadline (SIGALRM, in the main thread: Ray must be
    initialised on the thread that uses it): something that answers TCP but
    is not a Ray head would otherwise be waited for without end."""
    import signal

    def expire(signum, frame):
        raise _Deadline()       # not an Exception: Ray's own retry loops catch those

    armed = threading.current_thread() is threading.main_thread()
    if armed:
        old = signal.signal(signal.SIGALRM, expire)
        signal.setitimer(signal.ITIMER_REAL, CONNECT_TIMEOUT_S)
    try:
        ray.init(**kwargs)
    except _Deadline:
        try:
            ray.shutdown()
        except Exception:       # half-connected: nothing more to undo
            pass
        raise ValueError(f"--ray {address!r}: no Ray cluster answered within {CONNECT_TIMEOUT_S:.0f} s") \
            from None
    except ConnectionError as exc:
        if address == "auto":
            raise ValueError("--ray 'auto': no running Ray cluster found on this machine (start one with "
                             "`ray start --head`, set RAY_ADDRESS, or use --ray local)") from None
        text = str(exc).strip().splitlines()
        raise ValueError(f"--ray {address!r}: {text[0] if text else type(exc).__name__}") from None
    except (ValueError, TimeoutError, RuntimeError) as exc:
        text = str(exc).strip().splitlines()
        raise ValueError(f"--ray {address!r}: {text[0] if text else type(exc).__name__}") from None
    finally:
        if armed:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)
