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
from typing import List, Optional

SUBCOMMAND_MODULES: List[str] = [
    "era_controller.evaluate",   # era eval
    "era_controller.fig3",       # era fig3
    "era_controller.loop",       # era run (the closed loop in one process)
    "era_controller.param_client",  # era param set/get
    "era_controller.bag_cli",    # era bag info/episodes/reindex
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="era", description="Energy-Recycling Actuator tools")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for mod in SUBCOMMAND_MODULES:
        importlib.import_module(mod).add_parser(sub)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ValueError as exc:  # bad user input (unknown policy, bad YAML, ...)
        print(f"era {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
