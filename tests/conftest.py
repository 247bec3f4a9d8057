"""Shared fixtures. Core tests need nothing from here; ROS tests use ``ros``."""

from __future__ import annotations

import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))

import fuzzing  # noqa: E402,F401 - registers and loads the hypothesis profile
from rosharness import RosHarness, configure_ros_environment  # noqa: E402

ROS_DOMAIN = configure_ros_environment()

# A crash report that survives pytest's output capture (set ERA_CRASH_LOG;
# `make test` does, and prints the file when pytest dies of a signal).
# rclpy's EventsExecutor calls faulthandler.enable() with sys.stderr, which
# under pytest is a capture file lost with the process; every such call is
# pointed at ERA_CRASH_LOG instead, with all threads, so a segmentation fault
# in a node says where it happened.
if os.environ.get("ERA_CRASH_LOG"):
    import faulthandler

    _CRASH_LOG = open(os.environ["ERA_CRASH_LOG"], "w", buffering=1)
    faulthandler.enable(file=_CRASH_LOG, all_threads=True)

    class _FaulthandlerToCrashLog:
        def __getattr__(self, name):
            return getattr(faulthandler, name)

        def enable(self, *args, **kwargs):
            faulthandler.enable(file=_CRASH_LOG, all_threads=True)

    try:
        import rclpy.experimental.events_executor as _events_executor

        _events_executor.faulthandler = _FaulthandlerToCrashLog()
    except ImportError:  # core tests without the ROS workspace
        pass


def pytest_report_header(config):
    return (
        f"ROS_DOMAIN_ID={ROS_DOMAIN} ROS_AUTOMATIC_DISCOVERY_RANGE="
        f"{os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']} hypothesis profile {fuzzing.PROFILE}"
        f" (x{fuzzing.FACTOR} examples)"
    )


@pytest.fixture
def ros():
    """A private rclpy context and in-process executor, torn down after the test."""
    harness = RosHarness()
    try:
        yield harness
    finally:
        harness.close()


@pytest.fixture(autouse=True, scope="session")
def _sb3_logs_in_pytest_tmp(tmp_path_factory):
    """Stable-Baselines3's ``learn`` makes a log folder even when it logs
    nothing: ``$SB3_LOGDIR``, or else a new ``/tmp/SB3-<date>`` each call,
    left behind. The suite's go under pytest's own temporary folder."""
    if "SB3_LOGDIR" in os.environ:
        yield
        return
    os.environ["SB3_LOGDIR"] = str(tmp_path_factory.mktemp("sb3_logs"))
    try:
        yield
    finally:
        del os.environ["SB3_LOGDIR"]
