"""``era import-sb3``: a Stable-Baselines3 DQN/PPO model zip to the artifact format.

    era import-sb3 ppo_era.zip --out runs/ppo_era
    era eval --policy runs/ppo_era --n 3

The zip is unpickled (SB3's own format): the conversion is the one trusted
step, run it on models you trust. The artifact it writes (safetensors +
JSON, format ``era-sb3``) is read with numpy and never unpickled, by
``era eval``, policy_node and the peers table alike.
"""
from __future__ import annotations


def _import(args) -> int:
    from .sb3 import import_sb3   # imports stable-baselines3: only this command does

    prefix = import_sb3(args.model, args.out, params_file=args.params_file)
    print(f"{prefix}: era-sb3 artifact written (the zip was unpickled: trusted input only)")
    return 0


def add_parser(subparsers):
    ap = subparsers.add_parser("import-sb3", help="convert a Stable-Baselines3 DQN/PPO zip to an artifact "
                                                  "(unpickles the zip: trusted models only)")
    ap.add_argument("model", help="the .zip that model.save() wrote")
    ap.add_argument("--out", required=True, help="artifact folder to write (DIR/policy.{json,safetensors})")
    ap.add_argument("--params-file", default=None, help="the actuator YAML it was trained on (default: packaged)")
    ap.set_defaults(func=_import)
    return ap
