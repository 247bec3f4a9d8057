"""Shipped checkpoints reproduce, exactly, the score their metadata records."""
from __future__ import annotations

import pytest

from era_controller.evaluate import evaluate_policy
from era_controller.artifacts import pretrained_path, shipped_pretrained
from era_controller.learning.checkpoint import load_checkpoint_policy, read_checkpoint
from era_controller.policies import load_policy


def test_pretrained_spec_resolver():
    from era_controller.artifacts import resolve_spec
    pol = resolve_spec("pretrained", n=3)
    assert pol.n == 3 and pol.name == "pretrained"
    assert resolve_spec("greedy", n=3) is None


def test_some_checkpoints_are_shipped():
    assert {3, 5} <= set(shipped_pretrained())


@pytest.mark.parametrize("n", sorted(shipped_pretrained()))
def test_pretrained_reproduces_recorded_score(n):
    path = pretrained_path(n)
    meta, _ = read_checkpoint(path)
    ev = meta["evaluation"]
    assert ev["episodes"] == 100 and ev["seed"] == 0 and ev["k"] == meta["k"]
    pol = load_checkpoint_policy(path, n=n)
    r = evaluate_policy(pol, episodes=ev["episodes"], seed=ev["seed"])
    assert r.mean_return == ev["mean_return"]
    assert r.success_rate == ev["success_rate"]
    # the shipped controller as `make demo` runs it: the network with the goal lock
    locked = evaluate_policy(load_policy(f"lock:{path}", n=n), episodes=ev["episodes"], seed=ev["seed"])
    assert locked.success_rate >= 0.99 and locked.mean_return >= r.mean_return
