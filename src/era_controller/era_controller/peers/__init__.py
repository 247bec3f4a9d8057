"""Peer RL baselines for the ERA (DQN, PPO with a MultiBinary policy, BDQ).

Their policies are ``era-peer`` artifacts (:mod:`.common`), loaded like any
other (``peer:[<method>:]<path>`` or a plain artifact path, through the entry
points in ``setup.py``). Training entry points (torch) live in :mod:`.value`
(``train_dqn``, ``train_bdq``) and :mod:`.ppo` (``train_ppo``); the ``era
peers`` command in :mod:`.cli`.
"""
from __future__ import annotations

from .common import CheckpointError, PeerPolicy, load_peer_policy, read_peer, resolve_peer_spec, save_peer

__all__ = ["PeerPolicy", "load_peer_policy", "read_peer", "save_peer", "resolve_peer_spec",
           "CheckpointError", "train", "train_files"]


def train(cfg, out_dir: str, log=print) -> dict:
    """Dispatch on ``cfg.method`` to the method's training entry point."""
    if cfg.method == "ppo":
        from .ppo import train_ppo
        return train_ppo(cfg, out_dir, log)
    from .value import train_bdq, train_dqn
    if cfg.method == "dqn":
        return train_dqn(cfg, out_dir, log)
    if cfg.method == "bdq":
        return train_bdq(cfg, out_dir, log)
    raise ValueError(f"unknown method {cfg.method!r} (dqn, ppo, bdq)")


def train_files(cfg, log=print) -> tuple:
    """:func:`train` into a temporary directory: ``(summary, {file name: bytes})``,
    for a run whose files are written elsewhere (``era peers train --ray``:
    the worker may be another machine)."""
    import os
    import tempfile

    with tempfile.TemporaryDirectory(prefix="era-peers-") as d:
        summary = train(cfg, d, log)
        files = {}
        for name in sorted(os.listdir(d)):
            path = os.path.join(d, name)
            if os.path.isfile(path) and not os.path.islink(path):
                with open(path, "rb") as fh:
                    files[name] = fh.read()
    return summary, files
