"""Shared fixtures. Core tests need nothing from here; ROS tests use ``ros``."""

from __future__ import annotations

import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))

from rosharness import RosHarness, configure_ros_environment  # noqa: E402

ROS_DOMAIN = configure_ros_environment()


def pytest_report_header(config):
    return (
        f"ROS_DOMAIN_ID={ROS_DOMAIN} ROS_AUTOMATIC_DISCOVERY_RANGE="
        f"{os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']}"
    )


@pytest.fixture
def ros():
    """A private rclpy context and in-process executor, torn down after the test."""
    harness = RosHarness()
    try:
        yield harness
    finally:
        harness.close()
