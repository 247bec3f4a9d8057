"""In-process ROS 2 test harness: one context and one executor per test.

DDS discovery is kept on loopback and every test session gets its own
``ROS_DOMAIN_ID`` (see ``claim_domain_id``), so concurrent runs on one machine
cannot hear each other and nothing leaves the machine.
"""

from __future__ import annotations

import fcntl
import os
import time
from typing import Callable

_DOMAIN_LOCK = None  # the open lock file that reserves this session's domain id


def claim_domain_id(first: int = 1, last: int = 100) -> int:
    """Reserve a DDS domain id for this process's lifetime and return it.

    Ids are claimed with an exclusive ``flock`` on ``/tmp/era-ros-domain-<id>.lock``
    so two pytest sessions on one machine never share a domain. An id given in
    ``ERA_TEST_DOMAIN_ID`` is taken as is.
    """
    global _DOMAIN_LOCK
    forced = os.environ.get("ERA_TEST_DOMAIN_ID")
    if forced:
        return int(forced)
    span = last - first + 1
    start = os.getpid() % span
    for i in range(span):
        domain = first + (start + i) % span
        fh = open(f"/tmp/era-ros-domain-{domain}.lock", "w")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        _DOMAIN_LOCK = fh
        return domain
    raise RuntimeError(f"no free ROS_DOMAIN_ID in [{first}, {last}]")


def configure_ros_environment() -> int:
    """Loopback-only discovery and a private domain; call before rclpy.init."""
    from era_sim.dds import LOOPBACK_PROFILE, PROFILE_VAR, RANGE_VAR, configure_loopback

    # the nodes' own loopback setup, whatever the caller's environment says
    # (UDP on 127.0.0.1 only, no shared memory: era_sim/dds.py)
    os.environ.pop("ROS_STATIC_PEERS", None)
    os.environ[PROFILE_VAR] = LOOPBACK_PROFILE
    os.environ.pop(RANGE_VAR, None)
    configure_loopback()
    os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    domain = claim_domain_id()
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    return domain


class RosHarness:
    """A private rclpy context with one in-process executor: the nodes' own
    choice (:func:`era_sim.rosutil.make_executor`: the EventsExecutor unless
    ``ERA_EXECUTOR=single`` asks for rclpy's SingleThreadedExecutor).
    """

    def __init__(self) -> None:
        import rclpy

        from era_sim.dds import clean_stale_fastdds_shm
        from era_sim.rosutil import make_executor

        # Tests SIGKILL node processes; what those leave in /dev/shm must not
        # be opened by the next participant (see clean_stale_fastdds_shm).
        clean_stale_fastdds_shm()
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = make_executor(self.context)
        self.nodes: list = []

    def node(self, name: str, **kwargs):
        """A plain rclpy Node in this harness's context, spun by its executor."""
        from rclpy.node import Node

        return self.add(Node(name, context=self.context, **kwargs))

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def remove(self, node) -> None:
        self.executor.remove_node(node)
        if node in self.nodes:
            self.nodes.remove(node)
        node.destroy_node()

    def spin_until(self, predicate: Callable[[], bool], timeout: float = 10.0, what: str = "condition"):
        """Spin until ``predicate()`` is true; raise TimeoutError naming ``what``."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out after {timeout:.1f} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.01)

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def call(self, client, request, timeout: float = 10.0):
        """Call a service through ``client`` and return the response."""
        self.spin_until(lambda: client.service_is_ready(), timeout, f"service {client.srv_name}")
        future = client.call_async(request)
        self.spin_until(future.done, timeout, f"response from {client.srv_name}")
        return future.result()

    def close(self) -> None:
        import rclpy

        from era_sim.rosutil import close_node

        # all nodes off the executor and the executor down before any node's
        # entities go, as the nodes' own main does
        nodes, self.nodes = list(self.nodes), []
        try:
            close_node(self.executor, *nodes)
        except Exception:  # noqa: BLE001 - teardown must not mask the test's own error
            pass
        if self.context.ok():
            rclpy.shutdown(context=self.context)
