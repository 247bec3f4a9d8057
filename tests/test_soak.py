"""A short version of benchmarks/soak.py: three processes, recording on, nothing lost."""

import importlib.util
from pathlib import Path

import pytest

pytest.importorskip("rclpy", reason="needs the built workspace: source env.sh")


def _soak_module():
    path = Path(__file__).resolve().parent.parent / "benchmarks" / "soak.py"
    spec = importlib.util.spec_from_file_location("era_soak", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_short_soak_loses_nothing_and_memory_stays_flat(tmp_path):
    from era_sim.dds import in_loopback_setup

    assert in_loopback_setup()
    r = _soak_module().soak(seconds=25.0, min_steps=2000, n=5, warmup=10.0, sample_every=1.0,
                            workdir=str(tmp_path), quiet=True)
    assert r["sim_steps"] and r["sim_steps"] >= 2000
    print(f"soak: {r['sim_steps']} steps, recorder drained its tail in {r['drain_s']:.1f} s")
    assert r["lost"] == 0, r                      # every step the sim took is in the bag
    assert r["gaps"] == 0, r                      # contiguous episode and step numbers
    assert r["episodes"] > 50
    for name, g in r["rss"].items():              # the 10-minute soak holds 5%; a short run 10%
        assert g["growth_pct"] <= 10.0, (name, g)
