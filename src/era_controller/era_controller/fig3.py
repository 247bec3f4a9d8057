"""``era fig3``: write the report's Fig. 3 (torque range against action number) as a PNG."""
from __future__ import annotations

import argparse

from .argtypes import output_file

__all__ = ["add_parser"]


def _run(args: argparse.Namespace) -> int:
    from era_sim.figures import write_fig3
    out = args.out or f"fig3_n{args.n}.png"
    write_fig3(out, n=args.n, params_file=args.params_file)
    print(out)
    return 0


def add_parser(subparsers) -> argparse.ArgumentParser:
    ap = subparsers.add_parser("fig3", help="plot torque range against action number (report Fig. 3)")
    ap.add_argument("--n", type=int, default=5)
    ap.add_argument("--out", type=output_file, default=None, help="PNG path (default fig3_n<N>.png)")
    ap.add_argument("--params-file", default=None)
    ap.set_defaults(func=_run)
    return ap
