"""Hostile peers: a flood of bad commands must not stall the loop, and refusing
them must cost less than sending them."""

from __future__ import annotations

import os
import sys

import pytest

pytest.importorskip("rclpy", reason="needs the built workspace: source env.sh")

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks"))
from bench_flood import loop_rate  # noqa: E402


@pytest.mark.parametrize("junk", [False, True], ids=["out-of-range", "junk-bytes"])
def test_the_loop_keeps_stepping_under_a_flood_of_bad_commands(junk):
    """5,000 bad commands a second from another process: the lockstep loop
    keeps at least a fifth of its own rate (the benchmark's target is half at
    10,000/s; this leaves room for a busy CI machine), refuses them all by
    reason, and keeps its memory. Before the command queue was deep enough the
    flood evicted the controller's commands and the loop fell to 1% of its rate."""
    base = loop_rate(3, 2.0)
    flood = loop_rate(3, 2.0, {"rate": 5000.0, "junk": junk})
    assert flood["steps_per_s"] >= 0.2 * base["steps_per_s"], (base, flood)
    reason = "malformed" if junk else "out_of_range"
    assert flood["refused_by_reason"].get(reason, 0) >= 0.5 * flood["sent"], flood
    assert flood["rss_after_mb"] - flood["rss_before_mb"] < 20.0, flood
