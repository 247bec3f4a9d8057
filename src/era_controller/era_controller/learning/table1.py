"""The report's Table 1 grid with this package's learner, and its summary (``era table1``).

    era table1 [--n 3 5 8 10] [--k K ...] [--budget-s 3=120 5=360 8=240 10=240] [--out runs/table1]
    era table1 --summarise runs/table1

One :func:`era_controller.learning.train.train` run per (n, k) of the
report's Table 1 (``GRID``: integer neighbours, seed 0), sequentially, each
stopped after its per-n wall budget (``max_wall_s``), writing the usual
``era train`` outputs into ``<out>/n{n}_k{k}/`` (config.json, episodes.csv,
best.*, last.*, summary.json).  The config is :class:`WolpertingerConfig`'s
default except what :func:`scale_overrides` sets for large action sets
(subsampled simulator backups and a cap on the candidates scored in the TD
target, see there), and the episode cap, which is raised so the wall budget
is what stops a run.

``--summarise DIR`` (also done after a grid run) prints a markdown table, one
row per run directory found in DIR:

===============  =============================================================
column           meaning
===============  =============================================================
final avg64      mean of the last 64 training episode returns (episodes.csv)
best avg64       max of the ``avg64`` column over rows with >= 64 episodes
                 (all rows if the run has fewer than 64)
test             the best checkpoint's evaluation on
                 ``report_test_starts(100, 0)``: mean +- s.e., success rate
greedy           the greedy policy on the same starts
published        the report's Table 1 test average (``published_table1`` of
                 the parameter file, read through :mod:`era_sim.params`)
to best          episode, env steps and wall seconds at the best evaluation
===============  =============================================================

and writes ``fig4_n{n}.png`` per n (avg64 of the training return vs episode,
one line per k; the report's Fig. 4) and ``table1.md`` into DIR.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import re
import sys
from typing import Dict, List, Optional, Sequence

__all__ = ["GRID", "DEFAULT_BUDGET_S", "scale_overrides", "run_config", "run_grid", "read_run",
           "summarise", "format_markdown", "plot_fig4", "add_parser"]

#: the report's Table 1: n -> k values
GRID: Dict[int, List[int]] = {3: [1, 4, 8], 5: [1, 3, 16, 32], 8: [1, 25, 128, 256],
                              10: [1, 102, 512, 1024]}
#: wall budget per run (seconds), per n
DEFAULT_BUDGET_S: Dict[int, float] = {3: 120.0, 5: 360.0, 8: 240.0, 10: 240.0}
#: simulator backups per sampled state and target candidates at large n
SCALE_BACKUP_ACTIONS = 32
SCALE_TARGET_K = 16


def scale_overrides(n: int, k: int) -> dict:
    """Config changes needed to make the default learner affordable at ``n``.

    n <= 5: none (exact all-action backups).  Larger n: back up
    ``SCALE_BACKUP_ACTIONS`` actions per sampled state (the replayed one plus
    random others) instead of all 2^n, and score at most ``SCALE_TARGET_K``
    neighbours of the target actor's proto-action in the TD target.
    """
    if (1 << n) <= 32:
        return {}
    return {"model_target_actions": min(SCALE_BACKUP_ACTIONS, 1 << n),
            "model_target_k": min(SCALE_TARGET_K, k)}


def run_config(n: int, k: int, budget_s: float, seed: int = 0, **kw):
    from .agent import WolpertingerConfig
    d = dict(n=n, k=k, neighbours="integer", seed=seed, episodes=1_000_000, max_wall_s=float(budget_s))
    d.update(scale_overrides(n, k))
    d.update(kw)
    return WolpertingerConfig(**d)


def run_dir(out: str, n: int, k: int) -> str:
    return os.path.join(out, f"n{n}_k{k}")


def run_grid(ns: Sequence[int], ks: Optional[Sequence[int]], budgets: Dict[int, float], out: str,
             seed: int = 0, threads: int = 1, progress: bool = False, log=print, **cfg_kw) -> List[dict]:
    from .train import train
    done = []
    for n in ns:
        for k in (ks if ks else GRID[n]):
            if not 1 <= k <= (1 << n):
                raise ValueError(f"k={k} out of range for n={n}")
            cfg = run_config(n, k, budgets[n], seed=seed, **cfg_kw)
            d = run_dir(out, n, k)
            log(f"[table1] n={n} k={k} budget {budgets[n]:.0f} s -> {d} "
                f"(model_target_actions={cfg.model_target_actions}, model_target_k={cfg.model_target_k})")
            s = train(cfg, d, progress=progress, threads=threads)
            log(f"[table1] n={n} k={k}: best {s['best_score']:.3f} at episode {s['best_episode']}, "
                f"{s['episodes']} episodes, {s['updates']} updates, {s['wall_s']:.0f} s")
            done.append(s)
    return done


# ----------------------------------------------------------------------
# summary
# ----------------------------------------------------------------------
def _read_csv(path: str):
    eps, rets, avgs = [], [], []
    with open(path, newline="", encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            eps.append(int(row["episode"]))
            rets.append(float(row["return"]))
            avgs.append(float(row["avg64"]))
    return eps, rets, avgs


def read_run(d: str) -> dict:
    """Numbers of one run directory (episodes.csv, summary.json, best.json, config.json)."""
    with open(os.path.join(d, "config.json"), encoding="utf-8") as fh:
        cfg = json.load(fh)["config"]
    eps, rets, avgs = _read_csv(os.path.join(d, "episodes.csv"))
    with open(os.path.join(d, "summary.json"), encoding="utf-8") as fh:
        summ = json.load(fh)
    with open(os.path.join(d, "best.json"), encoding="utf-8") as fh:
        best = json.load(fh)
    extra = best.get("extra") or {}
    ev = summ["best_eval"]
    full = [a for e, a in zip(eps, avgs) if e >= 64]
    tail = rets[-64:]
    return {
        "dir": d, "n": int(cfg["n"]), "k": int(cfg["k"]),
        "model_target_actions": cfg.get("model_target_actions", 0),
        "model_target_k": cfg.get("model_target_k", 0),
        "final_avg64": float(sum(tail) / len(tail)) if tail else float("nan"),
        "best_avg64": float(max(full or avgs)) if avgs else float("nan"),
        "test_mean": float(ev["mean_return"]), "test_se": float(ev["stderr"]),
        "test_success": float(ev["success_rate"]), "test_episodes": int(ev["episodes"]),
        "best_episode": extra.get("episode", summ.get("best_episode")),
        "best_env_steps": extra.get("env_steps"), "best_wall_s": extra.get("wall_s"),
        "episodes": int(summ["episodes"]), "env_steps": int(summ["env_steps"]),
        "updates": int(summ["updates"]), "wall_s": float(summ["wall_s"]),
        "stop_reason": summ.get("stop_reason"),
        "curve": (eps, avgs),
    }


def _greedy(n: int, episodes: int, seed: int) -> dict:
    from era_sim.params import load_params
    from ..evaluate import evaluate_policy
    from ..policies import load_policy
    r = evaluate_policy(load_policy("greedy", n=n), episodes, seed, load_params(n))
    return {"mean": r.mean_return, "se": r.stderr, "success": r.success_rate}


def _published(n: int, k: int) -> Optional[float]:
    from era_sim.params import load_params
    return load_params(n).published.get(n, {}).get("trained", {}).get(k)


def _published_greedy(n: int) -> Optional[float]:
    from era_sim.params import load_params
    return load_params(n).published.get(n, {}).get("greedy")


def summarise(out: str, seed: int = 0) -> List[dict]:
    """Rows (sorted by n, k) for every ``n*_k*`` run directory in ``out`` that has a summary."""
    rows = []
    for name in os.listdir(out):
        d = os.path.join(out, name)
        if re.fullmatch(r"n\d+_k\d+", name) and os.path.isfile(os.path.join(d, "summary.json")):
            rows.append(read_run(d))
    rows.sort(key=lambda r: (r["n"], r["k"]))
    greedy = {}
    for r in rows:
        key = (r["n"], r["test_episodes"])
        if key not in greedy:
            greedy[key] = _greedy(r["n"], r["test_episodes"], seed)
        r["greedy"] = greedy[key]
        r["published"] = _published(r["n"], r["k"])
        r["published_greedy"] = _published_greedy(r["n"])
    return rows


def _f(v, fmt=".2f"):
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


def format_markdown(rows: Sequence[dict]) -> str:
    head = ("| n | k | m / kt | final avg64 | best avg64 | test (best ckpt) | success | greedy | "
            "published | ep. to best | env steps to best | wall to best (s) | episodes | updates | wall (s) |")
    lines = [head, "|" + "|".join(["---"] * (head.count("|") - 1)) + "|"]
    for r in rows:
        mk = f"{r['model_target_actions'] or 2 ** r['n']} / {r['model_target_k'] or r['k']}"
        lines.append(
            f"| {r['n']} | {r['k']} | {mk} | {_f(r['final_avg64'])} | {_f(r['best_avg64'])} | "
            f"{_f(r['test_mean'])} +- {_f(r['test_se'])} | {_f(r['test_success'])} | "
            f"{_f(r['greedy']['mean'])} | {_f(r['published'])} | {_f(r['best_episode'], 'd')} | "
            f"{_f(r['best_env_steps'], 'd')} | {_f(r['best_wall_s'], '.0f')} | {r['episodes']} | "
            f"{r['updates']} | {_f(r['wall_s'], '.0f')} |")
    return "\n".join(lines)


def plot_fig4(rows: Sequence[dict], out: str) -> List[str]:
    """One PNG per n: avg64 of the training return vs episode, a line per k."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    paths = []
    for n in sorted({r["n"] for r in rows}):
        fig, ax = plt.subplots(figsize=(6.4, 4.0))
        for r in (r for r in rows if r["n"] == n):
            eps, avgs = r["curve"]
            ax.plot(eps, avgs, label=f"k={r['k']}", lw=1.2)
        ax.set_xlabel("episode")
        ax.set_ylabel("average return (last 64 episodes)")
        ax.set_title(f"n = {n}: training return (Fig. 4 style)")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        p = os.path.join(out, f"fig4_n{n}.png")
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


def write_summary(out: str, seed: int = 0, log=print) -> List[dict]:
    rows = summarise(out, seed)
    md = format_markdown(rows)
    with open(os.path.join(out, "table1.md"), "w", encoding="utf-8") as fh:
        fh.write(md + "\n")
    with open(os.path.join(out, "table1.json"), "w", encoding="utf-8") as fh:
        json.dump([{k: v for k, v in r.items() if k != "curve"} for r in rows], fh, indent=2)
    figs = plot_fig4(rows, out) if rows else []
    log(md)
    for p in figs:
        log(f"figure: {p}")
    return rows


# ----------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------
def parse_budgets(specs: Optional[Sequence[str]]) -> Dict[int, float]:
    b = dict(DEFAULT_BUDGET_S)
    for s in specs or []:
        if "=" in s:
            n, v = s.split("=", 1)
            b[int(n)] = float(v)
        else:
            b = {n: float(s) for n in b}
    for n, v in b.items():
        if not v > 0:
            raise ValueError(f"budget for n={n} must be > 0, got {v}")
    return b


def _run(args) -> int:
    if args.summarise:
        write_summary(args.summarise, args.seed)
        return 0
    ns = args.n or sorted(GRID)
    for n in ns:
        if n not in GRID and not args.k:
            raise ValueError(f"n={n} is not in Table 1 ({sorted(GRID)}); give --k")
    budgets = parse_budgets(args.budget_s)
    os.makedirs(args.out, exist_ok=True)
    run_grid(ns, args.k, budgets, args.out, seed=args.seed, threads=args.threads,
             progress=args.progress, log=lambda m: print(m, flush=True))
    write_summary(args.out, args.seed)
    return 0


def add_parser(subparsers) -> argparse.ArgumentParser:
    ap = subparsers.add_parser("table1", help="run / summarise the report's Table 1 grid with our learner",
                               description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, nargs="+", default=None, help="spring counts (default 3 5 8 10)")
    ap.add_argument("--k", type=int, nargs="+", default=None,
                    help="k values for every selected n (default: the report's grid)")
    ap.add_argument("--budget-s", nargs="+", default=None, metavar="[N=]SECONDS",
                    help="wall budget per run: SECONDS for all n, or N=SECONDS per n "
                         f"(default {' '.join(f'{n}={v:.0f}' for n, v in DEFAULT_BUDGET_S.items())})")
    ap.add_argument("--out", default="runs/table1", help="output directory (default runs/table1)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    ap.add_argument("--progress", action="store_true", help="tqdm bar per run")
    ap.add_argument("--summarise", "--summarize", metavar="DIR", default=None,
                    help="only print the markdown table and write the figures for the runs in DIR")
    ap.set_defaults(func=_run)
    return ap


def main(argv=None) -> int:
    from ..cli import main as cli_main
    return cli_main(["table1"] + list(sys.argv[1:] if argv is None else argv))


if __name__ == "__main__":
    sys.exit(main())
