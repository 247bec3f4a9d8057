"""``era artifact``: look at and upgrade learned-policy artifacts.

    era artifact info runs/n5/best          # format, n, sizes, actuator, score
    era artifact upgrade runs/n5/best       # version-1 metadata -> current
"""
from __future__ import annotations

import json

from .artifacts import CheckpointError, read_artifact, upgrade_artifact


def _info(args) -> int:
    meta, tensors = read_artifact(args.path)
    keep = {k: v for k, v in meta.items() if k not in ("obs_offset", "obs_scale", "training_config", "versions")}
    keep["tensors"] = {name: list(t.shape) for name, t in sorted(tensors.items())}
    print(json.dumps(keep, indent=2))
    return 0


def _upgrade(args) -> int:
    for path in args.paths:
        prefix = upgrade_artifact(path, args.params_file)
        read_artifact(prefix)   # loads in the current version
        print(f"{prefix}: current")
    return 0


def add_parser(subparsers):
    ap = subparsers.add_parser("artifact", help="look at or upgrade learned-policy artifacts")
    sub = ap.add_subparsers(dest="artifact_cmd", required=True)
    i = sub.add_parser("info", help="print an artifact's metadata and tensor shapes (it is validated first)")
    i.add_argument("path")
    i.set_defaults(func=_info)
    u = sub.add_parser("upgrade", help="re-save version-1 metadata in the current version (weights untouched)")
    u.add_argument("paths", nargs="+")
    u.add_argument("--params-file", default=None, help="the actuator YAML they were made for (default: packaged)")
    u.set_defaults(func=_upgrade)
    return ap


__all__ = ["add_parser", "CheckpointError"]
