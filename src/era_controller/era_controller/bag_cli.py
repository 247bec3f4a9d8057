"""``era bag``: look into ERA bags without ros2cli (era_sim.bag underneath).

    era bag info BAG                 storage, files, duration, topics and counts
    era bag episodes BAG [BAG...]    the episode table and totals (folders of bags too)
    era bag reindex BAG              rebuild metadata.yaml (and recover MCAP chunks)
                                     of a bag whose recorder was killed
"""

from __future__ import annotations

import datetime as _dt
import math
import sys


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("bag", help="ERA rosbag2 bags: info, episodes, reindex")
    sub = p.add_subparsers(dest="bag_command", metavar="BAGCOMMAND")
    sub.required = True
    info = sub.add_parser("info", help="storage, files, duration, topics and message counts")
    info.add_argument("bag", help="bag folder")
    info.set_defaults(func=info_command)
    eps = sub.add_parser("episodes", help="the episode table (from the episodes topic) and totals")
    eps.add_argument("bags", nargs="+", help="bag folders, or folders of bags")
    eps.add_argument("--topic", default=None, help="only this EpisodeSummary topic (e.g. /arm0/episodes)")
    eps.set_defaults(func=episodes_command)
    rx = sub.add_parser("reindex", help="rebuild metadata.yaml of a killed recorder's bag")
    rx.add_argument("bag", help="bag folder")
    rx.set_defaults(func=reindex_command)


def _fail(args, exc) -> int:
    print(f"era bag {args.bag_command}: error: {exc}", file=sys.stderr)
    return 2


def _size(n) -> str:
    if n is None:
        return "?"
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{n} B"
        n /= 1024
    return str(n)


def info_command(args) -> int:
    from era_sim.bag import BagError, bag_info

    try:
        info = bag_info(args.bag)
    except BagError as exc:
        return _fail(args, exc)
    start = (_dt.datetime.fromtimestamp(info["start_ns"] / 1e9).isoformat(sep=" ", timespec="milliseconds")
             if info["message_count"] else "-")
    total = sum(f["size"] or 0 for f in info["files"])
    print(f"Files:             {', '.join(f['path'] for f in info['files'])}")
    print(f"Bag size:          {_size(total)}")
    print(f"Storage id:        {info['storage']} (rosbag2 metadata version {info['version']})")
    print(f"Duration:          {info['duration_s']:.3f} s")
    print(f"Start:             {start}")
    print(f"Messages:          {info['message_count']}")
    if info["metadata_message_count"] != info["message_count"]:
        print(f"                   (metadata.yaml says {info['metadata_message_count']}: "
              f"run `era bag reindex {args.bag}`)")
    width = max((len(t["name"]) for t in info["topics"]), default=0)
    for i, t in enumerate(info["topics"]):
        head = "Topic information: " if i == 0 else " " * 19
        print(f"{head}Topic: {t['name']:<{width}} | Type: {t['type']} | Count: {t['count']} | "
              f"Serialization Format: {t['serialization_format']}")
    return 0


def episodes_command(args) -> int:
    from era_sim.bag import BagError, episode_table

    try:
        rows = episode_table(args.bags, topic=args.topic)
    except BagError as exc:
        return _fail(args, exc)
    multi = len({r["topic"] for r in rows}) > 1
    head = f"{'topic':<18}" if multi else ""
    print(f"{head}{'episode':>7} {'steps':>5} {'return':>10}  {'outcome':<20} policy")
    for r in rows:
        pre = f"{r['topic']:<18}" if multi else ""
        print(f"{pre}{r['episode']:>7} {r['steps']:>5} {r['return']:>10.3f}  {r['outcome']:<20} {r['policy']}")
    n = len(rows)
    if n == 0:
        print("no episodes")
        return 0
    ret = [r["return"] for r in rows]
    mean = sum(ret) / n
    se = math.sqrt(sum((x - mean) ** 2 for x in ret) / (n - 1) / n) if n > 1 else float("nan")
    goal = sum(r["outcome"] == "GOAL_REACHED" for r in rows)
    steps = sum(r["steps"] for r in rows)
    outcomes = {}
    for r in rows:
        outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
    print(f"total: {n} episodes, {steps} steps, mean return {mean:.3f} (+- {se:.3f} s.e.), "
          f"success {100 * goal / n:.1f}%  ({', '.join(f'{k} {v}' for k, v in sorted(outcomes.items()))})")
    return 0


def reindex_command(args) -> int:
    from era_sim.bag import BagError, reindex

    try:
        res = reindex(args.bag)
    except BagError as exc:
        return _fail(args, exc)
    rec = f"; recovered {', '.join(res['recovered'])} (originals kept as .orig)" if res["recovered"] else ""
    print(f"reindexed {args.bag}: {res['storage']}, {len(res['files'])} file(s), "
          f"{res['message_count']} messages{rec}")
    return 0
