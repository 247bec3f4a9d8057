"""Every benchmark in one run, then docs/benchmarks.md and the README's table from that run.

    python benchmarks/run_all.py [--quick] [--only NAME ...] [--no-write]
    make bench [BENCH_ARGS="--quick"]

Runs each script of :data:`BENCHMARKS` in turn (a subprocess, its output
straight to this terminal) with ``ERA_BENCH_RECORD`` naming a file where its
:func:`benchlib.record` calls append the figures it prints, each beside its
same-run baseline. Notes the commit (``-dirty`` when tracked files other than
the two this script writes differ from it), the date (UTC), the machine and the
load average before and after each benchmark. Then, if every benchmark exited
0, writes docs/benchmarks.md (every figure) and replaces the README's table
between ``<!-- bench-table:begin -->`` and ``<!-- bench-table:end -->`` with
the rows recorded with ``readme=True``. A benchmark that fails stops the run:
nothing is written.

``--quick`` passes each benchmark's quick flag where it has one; ``--only``
runs the named benchmarks (``bench_sim``, ``sim`` or ``bench_sim.py``) and,
being a part of a run, writes nothing; ``--no-write`` prints both tables
instead of writing them.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
README = ROOT / "README.md"
DOCS = ROOT / "docs" / "benchmarks.md"
BEGIN, END = "<!-- bench-table:begin -->", "<!-- bench-table:end -->"


@dataclass(frozen=True)
class Bench:
    """One benchmark script of the run: its file in ``benchmarks/``, its
    arguments, and what ``--quick`` adds (None: it has no quick flag)."""
    script: str
    args: tuple[str, ...] = ()
    quick: tuple[str, ...] | None = ("--quick",)

    @property
    def name(self) -> str:
        return self.script.removesuffix(".py")

    def argv(self, quick: bool) -> list[str]:
        return [*self.args, *(self.quick if quick and self.quick is not None else ())]


#: every benchmark, in the order they run (the README's rows follow it)
BENCHMARKS = (
    Bench("bench_sim.py", quick=None),
    Bench("bench_decide.py"),
    Bench("bench_agent.py"),
    Bench("bench_planner.py", quick=None),
    Bench("bench_msgs.py", quick=None),
    Bench("bench_loop.py"),
    # 1 kHz, 60 s a run: the same-run bare timers, the default, the EventsExecutor and SCHED_FIFO
    Bench("bench_realtime.py", ("--variants", "default,events,fifo"), quick=("--seconds", "10")),
    Bench("bench_record.py"),
    Bench("bench_trainer.py", quick=None),
    Bench("bench_swap.py", quick=None),
    Bench("bench_flood.py", quick=None),
    Bench("bench_ray.py"),
)
#: the files in benchmarks/ named like a benchmark that are not one
NOT_BENCHMARKS = ("soak.py",)
#: the fields of a record line (benchlib.record writes them all)
FIELDS = ("key", "what", "figure", "unit", "baseline", "baseline_unit", "baseline_what", "ratio", "ratio_what",
          "target", "met", "readme", "notes", "script", "command")


class ReportError(Exception):
    """A run whose figures cannot be written: the message says why."""


def unlisted(bench_dir: Path, benchmarks) -> list[str]:
    """The ``bench_*.py`` files of ``bench_dir`` that the run would leave out."""
    listed = {b.script for b in benchmarks}
    return sorted(p.name for p in bench_dir.glob("bench_*.py") if p.name not in listed | set(NOT_BENCHMARKS))


def select(benchmarks, names) -> list[Bench]:
    """The benchmarks named in ``names`` (``bench_sim``, ``sim`` or ``bench_sim.py``), in run order."""
    by = {}
    for b in benchmarks:
        for alias in (b.script, b.name, b.name.removeprefix("bench_")):
            by[alias] = b
    unknown = [n for n in names if n not in by]
    if unknown:
        raise ReportError(f"unknown benchmark {', '.join(unknown)}; the benchmarks: "
                          f"{', '.join(b.name for b in benchmarks)}")
    chosen = {by[n].script for n in names}
    return [b for b in benchmarks if b.script in chosen]


def commit(root: Path = ROOT, written=(README, DOCS)) -> str:
    """``git rev-parse --short HEAD``, with ``-dirty`` when a tracked file other
    than the ones this script writes differs from it; "unknown" outside git."""
    def git(*args):
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, check=True).stdout

    try:
        head = git("rev-parse", "--short", "HEAD").strip()
        skip = [f":(exclude){os.path.relpath(p, root)}" for p in written]
        dirty = git("status", "--porcelain", "--untracked-files=no", "--", ".", *skip).strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("-dirty" if dirty else "")


def machine() -> str:
    """The CPU's model name and the core count."""
    model = platform.machine() or "unknown CPU"
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores"


def read_records(path: Path, bench: Bench) -> list[dict]:
    """The lines a benchmark recorded, checked: every field, no key twice."""
    rows, keys = [], set()
    if not path.exists():
        return rows
    for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        try:
            row = json.loads(line)
        except json.JSONDecodeError as e:
            raise ReportError(f"{bench.script}: record line {i} is not JSON ({e})") from None
        missing = [f for f in FIELDS if f not in row] if isinstance(row, dict) else list(FIELDS)
        if missing:
            raise ReportError(f"{bench.script}: record line {i} lacks {', '.join(missing)}")
        if row["key"] in keys:
            raise ReportError(f"{bench.script}: key {row['key']!r} recorded twice")
        keys.add(row["key"])
        rows.append(row)
    return rows


def run(benchmarks, bench_dir: Path, quick: bool) -> list[dict] | None:
    """Each benchmark in turn, its output straight to the terminal; None when one fails."""
    sections = []
    with tempfile.TemporaryDirectory(prefix="era-bench-") as tmp:
        for b in benchmarks:
            out = Path(tmp) / f"{b.name}.jsonl"
            argv = b.argv(quick)
            env = dict(os.environ, ERA_BENCH_RECORD=str(out), PYTHONUNBUFFERED="1",
                       PYTHONPATH=os.pathsep.join(filter(None, (str(HERE), os.environ.get("PYTHONPATH")))))
            load0 = os.getloadavg()
            print(f"== {shlex.join(['python', 'benchmarks/' + b.script, *argv])}  "
                  f"(load average {load0[0]:.2f})", flush=True)
            t0 = time.monotonic()
            rc = subprocess.run([sys.executable, str(bench_dir / b.script), *argv], cwd=ROOT, env=env).returncode
            seconds, load1 = time.monotonic() - t0, os.getloadavg()
            if rc != 0:
                print(f"run_all: {b.script} failed (exit {rc}) after {seconds:.0f} s; nothing written",
                      file=sys.stderr, flush=True)
                return None
            sections.append({"bench": b.script, "command": shlex.join(["python", "benchmarks/" + b.script, *argv]),
                             "seconds": seconds, "load_before": load0, "load_after": load1,
                             "records": read_records(out, b)})
    return sections


# ---------------------------------------------------------------------------
# the tables


def fmt(x: float | None) -> str:
    """A figure as a person reads it: an int (a count) as it is, a float to three
    significant digits below 10, to one decimal below 100, thousands separated."""
    if x is None:
        return "n/a"
    if isinstance(x, int) or x == 0:
        return f"{int(x):,}"
    a = abs(x)
    if a >= 100:
        return f"{x:,.0f}"
    if a >= 10:
        return f"{x:.1f}"
    if a >= 0.001:
        return f"{x:#.3g}"
    return f"{x:.2e}"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _figure(r: dict) -> str:
    text = f"{fmt(r['figure'])} {r['unit']}".strip()
    return text + (f" ({'; '.join(r['notes'])})" if r["notes"] else "")


def _baseline(r: dict) -> str:
    if r["baseline"] is None:
        return r["baseline_what"] or "none in this run"
    return f"{r['baseline_what']}: {fmt(r['baseline'])} {r['baseline_unit']}".strip()


def _ratio(r: dict) -> str:
    return "n/a" if r["ratio"] is None else f"x{fmt(r['ratio'])} {r['ratio_what']}".strip()


def _target(r: dict) -> str:
    if not r["target"]:
        return ""
    return r["target"] + {True: ": met", False: ": not met", None: ""}[r["met"]]


def _load(la) -> str:
    return "/".join(f"{v:.2f}" for v in la)


def run_command(argv: list[str]) -> str:
    """The ``make bench`` line that gives the same run."""
    return "make bench" + (f" BENCH_ARGS={shlex.quote(' '.join(argv))}" if argv else "")


def docs_markdown(meta: dict, sections: list[dict]) -> str:
    """docs/benchmarks.md: every recorded figure, grouped by benchmark."""
    first, last = sections[0]["load_before"], sections[-1]["load_after"]
    out = ["# Benchmarks: every figure of one run", "",
           f"Commit {meta['commit']}, {meta['date']}, {meta['machine']}; load average (1 / 5 / 15 min) "
           f"{_load(first)} before the first benchmark and {_load(last)} after the last.", "",
           f"Written by `{meta['command']}` (`benchmarks/run_all.py`) from that one run; do not edit it by "
           "hand. Each figure stands beside a baseline measured in the same run, and the ratio is the figure "
           "to read: this machine's speed moves by about 5x from day to day. The README's performance table "
           "is a few of these rows (those recorded with `readme=True`).", ""]
    for s in sections:
        out += [f"## {s['bench']}", "",
                f"`{s['command']}`: {s['seconds']:.0f} s, load average {_load(s['load_before'])} before, "
                f"{_load(s['load_after'])} after.", ""]
        if not s["records"]:
            out += ["No figure recorded.", ""]
            continue
        out += ["| what | figure | same-run baseline | ratio | target (met?) | command |",
                "|---|---|---|---|---|---|"]
        for r in s["records"]:
            out.append("| " + " | ".join(_cell(c) for c in (r["what"], _figure(r), _baseline(r), _ratio(r),
                                                              _target(r), f"`{r['command']}`")) + " |")
        out.append("")
    return "\n".join(out)


def readme_table(meta: dict, sections: list[dict]) -> str:
    """The README's table: the ``readme=True`` rows in run order, then the line naming the run."""
    out = ["| what | ratio (the same-run baseline) | on the day measured |", "|---|---|---|"]
    for s in sections:
        for r in s["records"]:
            if r["readme"]:
                day = _figure(r) + ("" if r["baseline"] is None else f"; {_baseline(r)}")
                day += f"; target {_target(r)}" if r["target"] else ""
                out.append("| " + " | ".join(_cell(c) for c in (r["what"], _ratio(r), day)) + " |")
    out += ["", f"From one `{meta['command']}` run at commit {meta['commit']} on {meta['day']} "
                f"({meta['cores']} cores); every figure: [docs/benchmarks.md](docs/benchmarks.md)."]
    return "\n".join(out)


def replace_table(text: str, table: str) -> str:
    """``text`` with what lies between the markers replaced by ``table``."""
    if text.count(BEGIN) != 1 or text.count(END) != 1 or text.index(BEGIN) > text.index(END):
        raise ReportError(f"the README needs one {BEGIN} line and after it one {END} line around the "
                          "performance table; nothing written")
    head, rest = text.split(BEGIN)
    _, tail = rest.split(END)
    return f"{head}{BEGIN}\n{table}\n{END}{tail}"


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def main(argv=None, *, benchmarks=BENCHMARKS, bench_dir: Path = HERE, readme: Path = README,
         docs: Path = DOCS) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="each benchmark's quick flag, where it has one")
    ap.add_argument("--only", nargs="+", metavar="NAME", help="only these benchmarks (writes nothing)")
    ap.add_argument("--no-write", action="store_true", help="print the tables, write no file")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(argv)
    write = not args.no_write and not args.only
    try:
        missing = unlisted(Path(bench_dir), benchmarks)
        if missing:
            raise ReportError(f"{', '.join(missing)} in {bench_dir} is not in run_all.py's BENCHMARKS "
                              "(add it there, with its arguments, or to NOT_BENCHMARKS)")
        chosen = select(benchmarks, args.only) if args.only else list(benchmarks)
        if write:
            replace_table(Path(readme).read_text(encoding="utf-8"), "")   # the markers, before a long run
        now = datetime.datetime.now(datetime.timezone.utc)
        meta = {"commit": commit(), "date": now.strftime("%Y-%m-%d %H:%M UTC"), "day": now.strftime("%Y-%m-%d"),
                "machine": machine(), "cores": os.cpu_count(), "command": run_command(argv)}
        t0 = time.monotonic()
        sections = run(chosen, Path(bench_dir), args.quick)
        if sections is None:
            return 1
        docs_text, table = docs_markdown(meta, sections), readme_table(meta, sections)
        if write:
            new_readme = replace_table(Path(readme).read_text(encoding="utf-8"), table)
    except (ReportError, OSError) as e:
        print(f"run_all: {e}", file=sys.stderr)
        return 2
    print(f"\nrun_all: {len(sections)} benchmarks, {sum(len(s['records']) for s in sections)} figures recorded "
          f"in {time.monotonic() - t0:.0f} s, commit {meta['commit']}")
    if not write:
        print("\n" + docs_text + "\n\nREADME table:\n\n" + table)
        return 0
    Path(docs).parent.mkdir(parents=True, exist_ok=True)
    _write(Path(docs), docs_text + "\n")
    _write(Path(readme), new_readme)
    print(f"run_all: wrote {docs} and the table in {readme}:\n\n{table}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
