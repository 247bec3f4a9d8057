"""make bench's machinery: benchlib.record's lines, run_all's tables and README rewrite.

No real benchmark runs here: run_all is pointed at tiny scripts written to
tmp_path and at a README copy there.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

BENCH = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks")
sys.path.insert(0, BENCH)
import benchlib  # noqa: E402
import run_all  # noqa: E402
from benchlib import record  # noqa: E402


def _lines(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


@pytest.mark.parametrize("value", [None, ""], ids=["unset", "empty"])
def test_record_writes_nothing_without_the_variable(tmp_path, monkeypatch, value):
    if value is None:
        monkeypatch.delenv(benchlib.ENV, raising=False)
    else:
        monkeypatch.setenv(benchlib.ENV, value)
    monkeypatch.chdir(tmp_path)

    def no_file(*a, **k):
        raise AssertionError(f"record opened {a}")
    monkeypatch.setattr(benchlib, "open", no_file, raising=False)
    record("k", "a figure", 1.0, "s", baseline=2.0, ratio=0.5, readme=True)
    assert list(tmp_path.iterdir()) == []


def test_record_appends_one_parseable_line_a_call(tmp_path, monkeypatch):
    out = tmp_path / "r.jsonl"
    monkeypatch.setenv(benchlib.ENV, str(out))
    record("a", "batched steps", np.float64(3.5), "M steps/s", baseline=0.035, baseline_what="per-arm loop",
           ratio=100.0, ratio_what="the per-arm loop", target=">= 50", met=np.float64(100.0) >= 50, readme=True)
    record("b", "drops", 0, "transitions")
    rows = _lines(out)
    assert len(rows) == 2
    a = rows[0]
    assert {k: a[k] for k in ("key", "what", "figure", "unit", "baseline", "baseline_what", "ratio",
                              "ratio_what", "target", "met", "readme", "notes")} == {
        "key": "a", "what": "batched steps", "figure": 3.5, "unit": "M steps/s", "baseline": 0.035,
        "baseline_what": "per-arm loop", "ratio": 100.0, "ratio_what": "the per-arm loop", "target": ">= 50",
        "met": True, "readme": True, "notes": []}
    assert a["met"] is True and a["script"] == os.path.basename(sys.argv[0])
    assert a["command"].startswith("python ")
    assert rows[1]["baseline"] is None and rows[1]["ratio"] is None and rows[1]["readme"] is False
    assert set(rows[0]) == set(run_all.FIELDS) and a["baseline_unit"] == "M steps/s"     # the figure's by default


def test_a_baseline_in_another_unit_is_recorded_and_printed_in_it(tmp_path, monkeypatch):
    """A lockstep rate (steps/s) beside its ping-pong ceiling (round trips/s):
    each number in its own unit in the line and in the docs' table."""
    out = tmp_path / "r.jsonl"
    monkeypatch.setenv(benchlib.ENV, str(out))
    record("loop", "lockstep loop", 20831.0, "steps/s", baseline=43382.0, baseline_unit="round trips/s",
           baseline_what="UInt64 ping-pong", ratio=0.480, ratio_what="the ping-pong")
    (row,) = _lines(out)
    assert row["unit"] == "steps/s" and row["baseline_unit"] == "round trips/s"
    assert run_all._baseline(row) == "UInt64 ping-pong: 43,382 round trips/s"
    with pytest.raises(TypeError, match="baseline_unit"):
        record("k", "w", 1.0, "s", baseline_unit=3)


def test_record_turns_nan_and_inf_into_null_with_a_note(tmp_path, monkeypatch):
    out = tmp_path / "r.jsonl"
    monkeypatch.setenv(benchlib.ENV, str(out))
    record("k", "ratio of an empty window", float("nan"), "steps/s", baseline=0.0, ratio=math.inf)
    text = out.read_text()
    assert "NaN" not in text and "Infinity" not in text     # strict JSON
    (row,) = _lines(out)
    assert row["figure"] is None and row["ratio"] is None and row["baseline"] == 0.0
    assert row["notes"] == ["figure was nan", "ratio was inf"]


def test_record_refuses_a_wrong_call_even_unrecorded(monkeypatch):
    monkeypatch.delenv(benchlib.ENV, raising=False)
    with pytest.raises(TypeError, match="figure"):
        record("k", "w", "3.5", "s")
    with pytest.raises(TypeError, match="key"):
        record("", "w", 1.0, "s")
    with pytest.raises(TypeError, match="met"):
        record("k", "w", 1.0, "s", met="yes")


def _row(key, what, figure, unit, **kw):
    r = {"key": key, "what": what, "figure": figure, "unit": unit, "baseline": None, "baseline_unit": unit,
         "baseline_what": "",
         "ratio": None, "ratio_what": "", "target": "", "met": None, "readme": False, "notes": [],
         "script": "bench_x.py", "command": "python benchmarks/bench_x.py --quick"}
    r.update(kw)
    return r


META = {"commit": "abc1234", "date": "2025-01-02 03:04 UTC", "day": "2025-01-02", "machine": "CPU X, 2 cores",
        "cores": 2, "command": "make bench BENCH_ARGS=--quick"}
SECTIONS = [
    {"bench": "bench_x.py", "command": "python benchmarks/bench_x.py --quick", "seconds": 12.3,
     "load_before": (0.5, 0.4, 0.3), "load_after": (1.0, 0.6, 0.35), "records": [
         _row("steps", "batched steps, n = 10", 3.456, "M steps/s", baseline=0.0364, baseline_what="per-arm loop",
              ratio=94.95, ratio_what="the per-arm loop", readme=True),
         _row("p99", "lock p99 | n = 10", 0.8214, "ms", baseline=0.31, baseline_what="greedy's p99",
              ratio=2.65, ratio_what="greedy's p99", target="<= 1 ms", met=True, readme=True),
         _row("env", "single env step", 12.5, "us"),
         _row("bad", "an empty window", None, "steps/s", notes=["figure was nan"])]},
    {"bench": "bench_y.py", "command": "python benchmarks/bench_y.py", "seconds": 1.0,
     "load_before": (1.0, 0.6, 0.35), "load_after": (1.1, 0.7, 0.4), "records": [
         _row("drops", "recorder drops", 0, "transitions", baseline=4144, baseline_what="sent",
              ratio=1.0, ratio_what="of them recorded", target="0 dropped", met=False, readme=True)]},
]


def test_the_readme_table_from_fixed_records():
    assert run_all.readme_table(META, SECTIONS) == textwrap.dedent("""\
        | what | ratio (the same-run baseline) | on the day measured |
        |---|---|---|
        | batched steps, n = 10 | x95.0 the per-arm loop | 3.46 M steps/s; per-arm loop: 0.0364 M steps/s |
        | lock p99 \\| n = 10 | x2.65 greedy's p99 | 0.821 ms; greedy's p99: 0.310 ms; target <= 1 ms: met |
        | recorder drops | x1.00 of them recorded | 0 transitions; sent: 4,144 transitions; target 0 dropped: not met |

        From one `make bench BENCH_ARGS=--quick` run at commit abc1234 on 2025-01-02 (2 cores); every figure: """) + \
        "[docs/benchmarks.md](docs/benchmarks.md)."


def test_the_docs_page_from_fixed_records():
    text = run_all.docs_markdown(META, SECTIONS)
    assert text.startswith("# Benchmarks")
    assert ("Commit abc1234, 2025-01-02 03:04 UTC, CPU X, 2 cores; load average (1 / 5 / 15 min) "
            "0.50/0.40/0.30 before the first benchmark and 1.10/0.70/0.40 after the last.") in text
    assert "## bench_x.py\n\n`python benchmarks/bench_x.py --quick`: 12 s, load average 0.50/0.40/0.30 before" in text
    assert "| what | figure | same-run baseline | ratio | target (met?) | command |" in text
    assert ("| single env step | 12.5 us | none in this run | n/a |  | "
            "`python benchmarks/bench_x.py --quick` |") in text
    assert "| an empty window | n/a steps/s (figure was nan) | none in this run | n/a |" in text
    assert "| lock p99 \\| n = 10 | 0.821 ms | greedy's p99: 0.310 ms | x2.65 greedy's p99 | <= 1 ms: met |" in text
    assert text.index("## bench_x.py") < text.index("## bench_y.py")
    assert sum(line.startswith("| ") for line in text.splitlines()) == 2 + 5   # two headers, five rows


@pytest.mark.parametrize("x, want", [(0, "0"), (0.0, "0"), (4144, "4,144"), (4144.0, "4,144"), (2.0, "2.00"),
                                     (123456.7, "123,457"), (94.95, "95.0"),
                                     (2.649, "2.65"), (0.31, "0.310"), (0.0364, "0.0364"), (0.00012, "1.20e-04"),
                                     (None, "n/a"), (-1.5, "-1.50")])
def test_fmt(x, want):
    assert run_all.fmt(x) == want


README_TEXT = """# Title

## Performance

Some words.

<!-- bench-table:begin -->
| what | figure |
|---|---|
| old | row |
<!-- bench-table:end -->

## Reliability

<!-- not a marker: bench-table -->
"""


def test_replace_table_replaces_only_between_the_markers_and_is_idempotent():
    once = run_all.replace_table(README_TEXT, "| new |")
    head, tail = README_TEXT.split("<!-- bench-table:begin -->")[0], README_TEXT.split("<!-- bench-table:end -->")[1]
    assert once == head + "<!-- bench-table:begin -->\n| new |\n<!-- bench-table:end -->" + tail
    assert "| old | row |" not in once
    assert run_all.replace_table(once, "| new |") == once


@pytest.mark.parametrize("text", [
    "no markers at all\n",
    "<!-- bench-table:begin -->\nonly the first\n",
    "<!-- bench-table:end -->\n<!-- bench-table:begin -->\nreversed\n",
    "<!-- bench-table:begin -->\n<!-- bench-table:end -->\n<!-- bench-table:begin -->\n<!-- bench-table:end -->\n",
])
def test_replace_table_refuses_missing_or_odd_markers(text):
    with pytest.raises(run_all.ReportError, match="bench-table:begin"):
        run_all.replace_table(text, "| new |")


GOOD = """\
from benchlib import record
print("fake figure 2.0 s against 4.0 s")
record("fast", "the fake figure", 2.0, "s", baseline=4.0, baseline_what="the fake baseline", ratio=2.0,
       ratio_what="faster", readme=True)
record("slow", "another figure", 1.0, "s")
"""
FAIL = 'print("about to fail")\nraise SystemExit(3)\n'


def _setup(tmp_path, scripts):
    for name, body in scripts.items():
        (tmp_path / name).write_text(body)
    readme, docs = tmp_path / "README.md", tmp_path / "docs" / "benchmarks.md"
    readme.write_text(README_TEXT)
    return [run_all.Bench(name, quick=None) for name in scripts], readme, docs


def test_run_all_writes_the_docs_and_the_readme_table_from_the_run(tmp_path, capfd):
    benches, readme, docs = _setup(tmp_path, {"bench_good.py": GOOD})
    assert run_all.main([], benchmarks=benches, bench_dir=tmp_path, readme=readme, docs=docs) == 0
    out = capfd.readouterr().out
    assert "fake figure 2.0 s against 4.0 s" in out            # the benchmark's own output reached the terminal
    text = readme.read_text()
    assert "| the fake figure | x2.00 faster | 2.00 s; the fake baseline: 4.00 s |" in text
    assert "another figure" not in text and "| old | row |" not in text
    assert text.startswith("# Title\n\n## Performance\n\nSome words.\n\n<!-- bench-table:begin -->\n")
    assert text.endswith("<!-- bench-table:end -->\n\n## Reliability\n\n<!-- not a marker: bench-table -->\n")
    assert "From one `make bench` run at commit " in text
    page = docs.read_text()
    assert "## bench_good.py" in page and "| another figure | 1.00 s | none in this run |" in page


def test_a_failing_benchmark_exits_nonzero_and_writes_nothing(tmp_path, capfd):
    benches, readme, docs = _setup(tmp_path, {"bench_good.py": GOOD, "bench_fail.py": FAIL})
    before = readme.read_text()
    rc = run_all.main([], benchmarks=benches, bench_dir=tmp_path, readme=readme, docs=docs)
    err = capfd.readouterr().err
    assert rc != 0
    assert "bench_fail.py failed (exit 3)" in err
    assert readme.read_text() == before and not docs.exists()


def test_missing_markers_stop_the_run_before_it_starts(tmp_path, capfd):
    benches, readme, docs = _setup(tmp_path, {"bench_good.py": GOOD})
    readme.write_text("# no table here\n")
    assert run_all.main([], benchmarks=benches, bench_dir=tmp_path, readme=readme, docs=docs) == 2
    cap = capfd.readouterr()
    assert "bench-table:begin" in cap.err and "fake figure" not in cap.out   # nothing was run
    assert readme.read_text() == "# no table here\n" and not docs.exists()


@pytest.mark.parametrize("argv", [["--no-write", "--only", "good"], ["--only", "bench_good"]])
def test_no_write_and_only_print_the_tables_and_write_nothing(tmp_path, capfd, argv):
    benches, readme, docs = _setup(tmp_path, {"bench_good.py": GOOD, "bench_fail.py": FAIL})
    assert run_all.main(argv, benchmarks=benches, bench_dir=tmp_path, readme=readme, docs=docs) == 0
    out = capfd.readouterr().out
    assert "about to fail" not in out                                   # --only ran the one named
    assert "| the fake figure | x2.00 faster |" in out and "## bench_good.py" in out
    assert readme.read_text() == README_TEXT and not docs.exists()
    assert run_all.main(["--only", "nope"], benchmarks=benches, bench_dir=tmp_path, readme=readme, docs=docs) == 2


def test_a_benchmark_left_out_of_the_list_stops_the_run(tmp_path, capfd):
    benches, readme, docs = _setup(tmp_path, {"bench_good.py": GOOD})
    (tmp_path / "bench_new.py").write_text("")
    assert run_all.main([], benchmarks=benches, bench_dir=tmp_path, readme=readme, docs=docs) == 2
    assert "bench_new.py" in capfd.readouterr().err and readme.read_text() == README_TEXT


def test_quick_reaches_only_the_benchmarks_with_a_quick_flag():
    assert run_all.Bench("bench_a.py", ("--n", "5")).argv(True) == ["--n", "5", "--quick"]
    assert run_all.Bench("bench_a.py", ("--n", "5")).argv(False) == ["--n", "5"]
    assert run_all.Bench("bench_b.py", quick=None).argv(True) == []


def test_the_repository_lists_every_benchmark_and_has_the_markers():
    assert run_all.unlisted(run_all.HERE, run_all.BENCHMARKS) == []
    assert all((run_all.HERE / b.script).exists() for b in run_all.BENCHMARKS)
    run_all.replace_table(run_all.README.read_text(), "")


def test_a_duplicate_key_is_refused(tmp_path):
    line = json.dumps(_row("k", "w", 1.0, "s"))
    (tmp_path / "r.jsonl").write_text(line + "\n" + line + "\n")
    with pytest.raises(run_all.ReportError, match="twice"):
        run_all.read_records(tmp_path / "r.jsonl", run_all.Bench("bench_x.py"))


def test_commit_names_head():
    head = subprocess.run(["git", "-C", str(run_all.ROOT), "rev-parse", "--short", "HEAD"],
                          capture_output=True, text=True).stdout.strip()
    got = run_all.commit()
    assert got.removesuffix("-dirty") == (head or "unknown")
