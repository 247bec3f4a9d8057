"""era table1: a tiny-budget run writes the train outputs, the table row and the Fig. 4 PNG."""
from __future__ import annotations

import csv
import json
import os

import numpy as np
import pytest

from era_controller import cli
from era_controller.learning import table1


def test_grid_is_the_reports():
    from era_sim.params import load_params
    for n, ks in table1.GRID.items():
        assert sorted(load_params(n).published[n]["trained"]) == ks


def test_scale_overrides():
    assert table1.scale_overrides(3, 4) == {} and table1.scale_overrides(5, 32) == {}
    o = table1.scale_overrides(10, 1024)
    assert 0 < o["model_target_actions"] < 1024 and 0 < o["model_target_k"] < 1024
    assert table1.scale_overrides(8, 1)["model_target_k"] == 1
    cfg = table1.run_config(10, 1024, 5.0)
    assert cfg.max_wall_s == 5.0 and cfg.neighbours == "integer" and cfg.seed == 0


def test_budget_flag():
    assert table1.parse_budgets(["7"]) == {n: 7.0 for n in table1.GRID}
    b = table1.parse_budgets(["3=10", "5=20"])
    assert b[3] == 10 and b[5] == 20 and b[8] == table1.DEFAULT_BUDGET_S[8]
    with pytest.raises(ValueError):
        table1.parse_budgets(["3=0"])


@pytest.mark.slow
def test_tiny_table1_run(tmp_path, capsys):
    out = str(tmp_path / "t1")
    rc = cli.main(["table1", "--n", "3", "--k", "4", "--budget-s", "3=3", "--out", out])
    assert rc == 0
    d = os.path.join(out, "n3_k4")
    for f in ("config.json", "episodes.csv", "best.json", "best.safetensors", "last.json", "summary.json"):
        assert os.path.isfile(os.path.join(d, f)), f
    for f in ("table1.md", "table1.json", "fig4_n3.png"):
        assert os.path.getsize(os.path.join(out, f)) > 0, f
    conf = json.load(open(os.path.join(d, "config.json")))["config"]
    assert conf["max_wall_s"] == 3.0 and conf["n"] == 3 and conf["k"] == 4
    rows = list(csv.DictReader(open(os.path.join(d, "episodes.csv"))))
    rets = [float(r["return"]) for r in rows]
    best = json.load(open(os.path.join(d, "best.json")))
    summ = json.load(open(os.path.join(d, "summary.json")))

    capsys.readouterr()
    assert cli.main(["table1", "--summarise", out]) == 0
    printed = capsys.readouterr().out
    line = [ln for ln in printed.splitlines() if ln.startswith("| 3 | 4 |")]
    assert len(line) == 1
    cells = [c.strip() for c in line[0].strip("|").split("|")]
    assert float(cells[3]) == pytest.approx(np.mean(rets[-64:]), abs=0.006)        # final avg64
    avgs = [float(r["avg64"]) for r in rows]
    full = [a for r, a in zip(rows, avgs) if int(r["episode"]) >= 64] or avgs
    assert float(cells[4]) == pytest.approx(max(full), abs=0.006)                   # best avg64
    mean, se = (float(v) for v in cells[5].split("+-"))
    assert mean == pytest.approx(best["evaluation"]["mean_return"], abs=0.006)
    assert se == pytest.approx(best["evaluation"]["stderr"], abs=0.006)
    assert float(cells[8]) == 99.15                                                # published n=3 k=4
    assert int(cells[12]) == summ["episodes"] == len(rows)
    js = json.load(open(os.path.join(out, "table1.json")))
    assert js[0]["n"] == 3 and js[0]["k"] == 4 and js[0]["greedy"]["mean"] == pytest.approx(11.13, abs=0.01)
