"""``era peers``: train and compare the peer RL baselines.

    era peers train --method dqn|ppo|bdq --n N --steps S --seed 0 --out DIR [--set key=value ...]
    era peers train --method dqn ppo bdq --seed 0 1 2 --out ROOT [--ray ADDRESS]   # ROOT/<method>_s<seed>
    era peers table DIR [DIR ...] [--baselines greedy pd pretrained] [--json]
    era peers bench --n 5 --num-envs 64

``train`` writes DIR/{config.json, evals.csv, best.*, last.*, summary.json}.
``table`` loads DIR/best of every run, evaluates it on the report protocol
(100 starts ``report_test_starts(100, 0)``, clutches zero) and measures the
single-observation ``act()`` latency (median of 300 calls) *now*; the
training env-steps and wall time are the ones the train command measured
(summary.json).  ``test_avg`` is the best checkpoint, chosen by the same
protocol during training (so it is selected on these starts: optimistic);
``last_avg`` is the final weights on the same starts.  ``--baselines`` adds rows for other policy specs, evaluated
and timed the same way.  A DIR that is an artifact rather than a run (e.g. what
``era import-sb3`` wrote) is a row of its own, named by its format and algorithm
(``era-sb3:ppo``), with the training steps its metadata records.
"""
from __future__ import annotations

import argparse
import dataclasses
import glob
import json
import os
import sys

__all__ = ["add_parser", "main"]


def _coerce(field, value: str):
    """``--set KEY=VALUE``'s value as the PeerConfig field's type, checked as
    the CLI's own numbers are (:func:`era_controller.argtypes.checker_for`:
    range by name, no NaN, inf or subnormal); one ValueError naming the key."""
    from ..argtypes import checked_bool, checker_for

    default = field.default if field.default is not dataclasses.MISSING else field.default_factory()
    try:
        if isinstance(default, bool):
            return checked_bool(value)
        if isinstance(default, (int, float)):
            return checker_for(field.name, type(default))(value)
        if isinstance(default, list):
            items = [checker_for(field.name, int)(v) for v in value.split(",") if v.strip()]
            if not items:
                raise argparse.ArgumentTypeError(f"must be whole numbers separated by commas, got {value!r}")
            return items
    except argparse.ArgumentTypeError as exc:
        raise ValueError(f"--set {field.name}: {exc}") from None
    return value


def peer_config(args, method: str, seed: int):
    """The PeerConfig of one ``era peers train`` run: ``args.n``, ``args.steps``
    and ``args.set``'s ``KEY=VALUE`` overrides (each checked; ValueError names it)."""
    from .runner import PeerConfig
    cfg = PeerConfig(method=method, n=args.n, steps=args.steps, seed=seed)
    fields = {f.name: f for f in dataclasses.fields(PeerConfig)}
    for kv in args.set or []:
        if "=" not in kv:
            raise ValueError(f"--set expects key=value, got {kv!r}")
        k, v = kv.split("=", 1)
        k = k.replace("-", "_")
        if k not in fields or k in ("method", "n", "steps", "seed"):
            raise ValueError(f"--set: unknown or reserved key {k!r}")
        setattr(cfg, k, _coerce(fields[k], v))
    return cfg


SUMMARY_KEYS = ("method", "n", "seed", "env_steps", "budget_steps", "hit_wall_limit", "updates", "wall_s",
                "best_mean_return", "best_env_steps")


def _silent(*_args, **_kwargs) -> None:
    """The runs' log with ``--quiet``: their progress lines left out (a module name, so Ray can send it)."""


def _train(args) -> int:
    import functools

    from . import train, train_files
    from ..distributed import pool_of
    log = _silent if getattr(args, "quiet", False) else print
    runs = [(m, s) for m in dict.fromkeys(args.method) for s in dict.fromkeys(args.seed)]
    cfgs = [peer_config(args, m, s) for m, s in runs]
    # one run: --out is its directory (as it always was); several: OUT/<method>_s<seed>
    outs = [args.out] if len(runs) == 1 else [os.path.join(args.out, f"{m}_s{s}") for m, s in runs]
    with pool_of(args) as pool:
        if not pool.on_ray:
            for cfg, out in zip(cfgs, outs):
                print(json.dumps({k: train(cfg, out, log)[k] for k in SUMMARY_KEYS}))
            return 0
        # on Ray a worker may be another machine: it trains in a temporary
        # directory and sends the run's files back, written here
        with pool.progress(0, "peers train", "run") as bar:
            for i, (summary, files) in pool.imap(functools.partial(train_files, log=log), cfgs, bar=bar):
                os.makedirs(outs[i], exist_ok=True)
                for name, data in files.items():
                    with open(os.path.join(outs[i], name), "wb") as fh:
                        fh.write(data)
                print(json.dumps({k: summary[k] for k in SUMMARY_KEYS}), flush=True)
    return 0


def _row_for_policy(pol, label, n, steps=None, wall=None, ckpt=""):
    from .common import evaluate_numpy_policy, latency_p50
    ev = evaluate_numpy_policy(pol, 100, 0)
    lat = latency_p50(pol)
    return {"method": label, "n": n, "mean_return": ev["mean_return"], "stderr": ev["stderr"],
            "success_rate": ev["success_rate"], "train_env_steps": steps, "train_wall_s": wall,
            "latency_p50_us": lat * 1e6, "outcomes": ev["outcomes"], "checkpoint": ckpt}


def _table(args) -> int:
    from .common import evaluate_numpy_policy, load_peer_policy
    from ..policies import load_policy
    from ..artifacts import load_artifact_policy, looks_like_artifact, read_artifact
    runs, artifacts = [], []
    for d in args.runs:
        if os.path.isfile(os.path.join(d, "summary.json")):
            runs.append(d)
            continue
        found = sorted(os.path.dirname(p) for p in glob.glob(os.path.join(d, "**", "summary.json"),
                                                             recursive=True))
        if not found and looks_like_artifact(d):
            artifacts.append(d)       # an imported model (era import-sb3) or any other artifact
        elif not found:
            raise ValueError(f"{d}: neither a peers run (no summary.json under it) nor an artifact")
        runs.extend(found)
    rows = []
    for d in artifacts:
        meta, _ = read_artifact(d)
        pol = load_artifact_policy(d)
        label = meta["format"] + (f":{meta['algo']}" if meta.get("algo") else "")
        steps = (meta.get("training_config") or {}).get("num_timesteps")
        rows.append(_row_for_policy(pol, label, pol.n, steps if isinstance(steps, int) else None, None, d))
    for d in runs:
        with open(os.path.join(d, "summary.json"), encoding="utf-8") as fh:
            s = json.load(fh)
        pol = load_peer_policy(os.path.join(d, "best"))
        row = _row_for_policy(pol, s["method"], pol.n, s["env_steps"], s["wall_s"], os.path.join(d, "best"))
        if os.path.isfile(os.path.join(d, "last.json")):
            row["last_mean_return"] = evaluate_numpy_policy(load_peer_policy(os.path.join(d, "last")),
                                                            100, 0)["mean_return"]
        rows.append(row)
    ns = sorted({r["n"] for r in rows}) or [int(v) for v in (args.n or [5])]
    for spec in args.baselines or []:
        for n in ns:
            try:
                pol = load_policy(spec, n=n)
            except ValueError as exc:
                print(f"# baseline {spec} n={n}: {exc}", file=sys.stderr)
                continue
            rows.append(_row_for_policy(pol, spec, n))
    rows.sort(key=lambda r: (r["n"], r["method"]))
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    w = max([11] + [len(r["method"]) for r in rows])
    print(f"{'method':<{w}} {'n':>3} {'test_avg':>9} {'stderr':>7} {'success':>8} {'env_steps':>10} "
          f"{'wall_s':>7} {'lat_p50_us':>10} {'last_avg':>9}  outcomes")
    for r in rows:
        st = f"{r['train_env_steps']:>10d}" if r["train_env_steps"] is not None else f"{'-':>10}"
        wl = f"{r['train_wall_s']:>7.0f}" if r["train_wall_s"] is not None else f"{'-':>7}"
        oc = " ".join(f"{k}={v}" for k, v in r["outcomes"].items())
        la = f"{r['last_mean_return']:>9.2f}" if r.get("last_mean_return") is not None else f"{'-':>9}"
        print(f"{r['method']:<{w}} {r['n']:>3} {r['mean_return']:>9.2f} {r['stderr']:>7.2f} "
              f"{r['success_rate']:>8.2f} {st} {wl} {r['latency_p50_us']:>10.1f} {la}  {oc}")
    return 0


def _bench(args) -> int:
    from .common import bench_envs
    for n in args.n:
        print(json.dumps(bench_envs(n=n, num_envs=args.num_envs, steps=args.steps)))
    return 0


def add_parser(subparsers) -> argparse.ArgumentParser:
    from ..distributed import add_arguments
    ap = subparsers.add_parser("peers", help="peer RL baselines (DQN, PPO, BDQ): train / table / bench",
                               description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="peers_command", metavar="SUBCOMMAND")
    sub.required = True
    t = sub.add_parser("train", help="train peer methods (one run per method and seed)")
    t.add_argument("--method", required=True, nargs="+", choices=["dqn", "ppo", "bdq"])
    t.add_argument("--n", type=int, default=5)
    t.add_argument("--steps", type=int, default=300_000, help="environment control steps")
    t.add_argument("--seed", type=int, nargs="+", default=[0])
    t.add_argument("--out", required=True,
                   help="the run's directory; with several methods or seeds, the root of OUT/<method>_s<seed>")
    t.add_argument("--set", nargs="*", metavar="KEY=VALUE", help="override PeerConfig fields")
    add_arguments(t, unit="run")
    t.set_defaults(func=_train)
    tb = sub.add_parser("table", help="evaluate trained runs (and baselines) into one table")
    tb.add_argument("runs", nargs="*", help="run directories (or roots searched for summary.json)")
    tb.add_argument("--baselines", nargs="*", default=[], help="extra policy specs (greedy pd pretrained ...)")
    tb.add_argument("--n", nargs="*", type=int, help="spring counts for baselines when no runs are given")
    tb.add_argument("--json", action="store_true")
    tb.set_defaults(func=_table)
    b = sub.add_parser("bench", help="env-steps/s: batched ERAModel arms vs ERAVectorEnv")
    b.add_argument("--n", nargs="+", type=int, default=[3, 5, 8, 10])
    b.add_argument("--num-envs", type=int, default=64)
    b.add_argument("--steps", type=int, default=300)
    b.set_defaults(func=_bench)
    return ap


def main(argv=None) -> int:
    from ..cli import main as cli_main
    return cli_main(["peers"] + list(sys.argv[1:] if argv is None else argv))
