"""The ``era`` command line (console script ``era = era_controller.cli:main``).

Subcommands come from modules listed in :data:`SUBCOMMAND_MODULES`; each
module defines ``add_parser(subparsers)`` that adds its subparser and sets
``func=callable(args) -> int``.  To add a subcommand (train, bag, ...), write
such a module and append its dotted name here.

    era eval --policy greedy pd --n 3 5 --episodes 100 --seed 0 [--json]
    era fig3 --n 5 --out fig3_n5.png
    era run --n 5 --policy greedy --episodes 10     (= closed_loop)
    era param set /policy_node policy pd
    era bag episodes rosbag2_2025_01_01-12_00_00

Also runnable as ``python -m era_controller.cli``.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from typing import Dict, List, Optional

from .argtypes import ArgumentParser

#: subcommand -> module defining it (imported only when that command runs,
#: so `era eval` does not pay for importing torch or rclpy)
SUBCOMMANDS: Dict[str, str] = {
    "eval": "era_controller.evaluate",
    "fig3": "era_controller.fig3",
    "train": "era_controller.learning.train",
    "train-bags": "era_controller.learning.online",
    "distill": "era_controller.learning.distill",  # era distill (DAgger imitation of the planner)
    "distill-track": "era_controller.learning.track_distill",  # the learned tracking controller (imitates beam)
    "table1": "era_controller.learning.table1",  # era table1 (report's Table 1 grid, summary)
    "optimum": "era_controller.optimum",     # era optimum (exact best return per start)
    "run": "era_controller.loop",            # the closed loop in one process
    "param": "era_controller.param_client",  # era param set/get
    "bag": "era_controller.bag_cli",         # era bag info/episodes/reindex
    "peers": "era_controller.peers.cli",     # era peers train/table/bench (DQN, PPO, BDQ)
    "artifact": "era_controller.artifact_cli",  # era artifact info/upgrade
    "import-sb3": "era_controller.sb3_cli",  # era import-sb3 (a Stable-Baselines3 zip to an artifact)
    "video": "era_controller.video_cli",     # era video (an episode or a bag to MP4/GIF)
    "fig-energy": "era_controller.fig_energy",  # era fig-energy (one tracking episode's energy, a figure)
    "energy": "era_controller.energy",       # era energy (tracking error and energy per task and controller)
    "frontier": "era_controller.frontier",   # era frontier (error against power, ERA vs motor only)
    "follow": "era_controller.follow_client",  # era follow (a trajectory to sim_node's follow_trajectory action)
}
SUBCOMMAND_MODULES: List[str] = list(dict.fromkeys(SUBCOMMANDS.values()))


def build_parser(only: Optional[str] = None) -> argparse.ArgumentParser:
    parser = ArgumentParser(prog="era", description="Energy-Recycling Actuator tools")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    modules = [SUBCOMMANDS[only]] if only in SUBCOMMANDS else SUBCOMMAND_MODULES
    for mod in modules:
        importlib.import_module(mod).add_parser(sub)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv[0] if argv else None)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ValueError as exc:  # bad user input (unknown policy, bad YAML, ...)
        print(f"era {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
