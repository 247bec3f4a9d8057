"""A few hundred env steps of training write a checkpoint that loads and acts."""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from era_controller.learning.agent import WolpertingerConfig
from era_controller.learning.checkpoint import load_checkpoint_policy, read_checkpoint
from era_controller.learning.train import train
from era_controller.evaluate import evaluate_policy


@pytest.mark.slow
def test_train_smoke(tmp_path):
    cfg = WolpertingerConfig(n=3, k=2, episodes=12, num_envs=4, warmup_steps=100, batch_size=32,
                             actor_hidden=(32, 32), critic_hidden=(32, 32), eval_every=6,
                             eval_episodes=10, max_episode_steps=40, seed=1)
    t = time.time()
    summary = train(cfg, str(tmp_path), progress=False)
    assert time.time() - t < 60
    assert summary["episodes"] == 12
    assert summary["env_steps"] >= 100 and summary["updates"] > 0
    for f in ("config.json", "episodes.csv", "best.safetensors", "best.json", "last.safetensors",
              "last.json", "summary.json"):
        assert os.path.isfile(tmp_path / f), f
    rows = list(csv.DictReader(open(tmp_path / "episodes.csv")))
    assert [int(r["episode"]) for r in rows] == list(range(1, 13))
    assert sum(1 for r in rows if r["eval"]) == 2
    assert set(rows[0]) == {"episode", "return", "steps", "outcome", "avg64", "eval", "wall_s"}
    conf = json.load(open(tmp_path / "config.json"))
    assert conf["config"]["k"] == 2 and "torch" in conf["versions"]
    pol = load_checkpoint_policy(tmp_path / "best", n=3)
    meta, _ = read_checkpoint(tmp_path / "best")
    obs = np.zeros((5, 9))
    a = pol.act_batch(obs)
    assert a.shape == (5,) and a.dtype == np.int64 and np.all((a >= 0) & (a < 8))
    assert 0 <= pol.act(obs[0]) < 8
    # the recorded score is reproduced by the loaded checkpoint
    r = evaluate_policy(pol, episodes=10, seed=0, max_episode_steps=40)
    assert r.mean_return == meta["evaluation"]["mean_return"]


@pytest.mark.slow
def test_train_cli(tmp_path):
    env = dict(os.environ)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = os.pathsep.join([os.path.join(root, "src", "era_sim"),
                                         os.path.join(root, "src", "era_controller"),
                                         env.get("PYTHONPATH", "")])
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "era_controller.learning.train", "--n", "3", "--k", "3",
                        "--neighbours", "torque", "--episodes", "4", "--num-envs", "2",
                        "--warmup-steps", "50", "--batch-size", "16", "--hidden", "16", "16",
                        "--max-episode-steps", "30", "--eval-episodes", "5", "--no-progress",
                        "--out", str(out)], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "best eval" in r.stdout
    assert load_checkpoint_policy(out / "best").scheme.name == "torque"


@pytest.mark.slow
@pytest.mark.parametrize("extra", [dict(), dict(twin_critics=True, target_noise=0.1, policy_delay=2,
                                                critic_action="scalar+bits", neighbours="hamming")])
def test_report_preset_sampled_targets(tmp_path, extra):
    """The report's scheme (sampled TD targets, scalar critic, OU noise) still runs end to end."""
    cfg = WolpertingerConfig.report(n=3, k=3, episodes=4, warmup_steps=50, batch_size=16,
                                    actor_hidden=(16, 16), critic_hidden=(16, 16), eval_every=0,
                                    eval_episodes=5, max_episode_steps=30, **extra)
    assert cfg.model_targets is False and cfg.num_envs == 1
    s = train(cfg, str(tmp_path), progress=False)
    assert s["updates"] > 0
    pol = load_checkpoint_policy(tmp_path / "best")
    assert pol.scheme.name == cfg.neighbours
    assert 0 <= pol.act(np.zeros(9)) < 8
