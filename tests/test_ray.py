"""``--ray``: the same results on a Ray cluster as in one process, nothing lost
when a worker dies, nothing listening beyond loopback, and no Ray without it.

One two-node cluster on loopback (``ray.cluster_utils.Cluster``, one CPU a
node) serves the module; the commands connect to it by its address as a user
would to a head node. Sizes are tiny (n = 3 and 5, a few episodes): what is
checked is that the numbers are the same bit for bit, not what they are.
"""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

# before Ray is imported: this test's cluster stays on 127.0.0.1 and reports nothing
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

import ray  # noqa: E402
from ray.cluster_utils import Cluster  # noqa: E402

from era_controller.cli import main as era  # noqa: E402
from era_controller.distributed import Pool, progress  # noqa: E402
from era_controller.learning.distill import distill, labelled_rollout  # noqa: E402
from era_controller.policies.planner import BeamPlanner  # noqa: E402

import psutil  # noqa: E402  (Ray's own copy, on sys.path once ray is imported)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# this module is not importable on the workers: its functions travel by value
ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])


@pytest.fixture(scope="module")
def cluster():
    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    c.add_node(num_cpus=1)
    c.wait_for_nodes()
    try:
        yield c
    finally:
        if ray.is_initialized():
            ray.shutdown()
        c.shutdown()


def _square_after(x):
    """Slower for earlier items, so that they finish out of order."""
    time.sleep(0.2 * (3 - x % 4))
    return x * x, os.getpid()


def test_map_returns_task_order_from_two_workers_each_result_once(cluster):
    finished = []
    with Pool(cluster.address, workers=2) as pool:
        out = pool.map(_square_after, range(8))
        finished = [i for i, _ in pool.imap(_square_after, range(8))]
    assert [v for v, _ in out] == [x * x for x in range(8)]
    pids = {pid for _, pid in out}
    assert len(pids) >= 2 and os.getpid() not in pids           # worker processes, not this one
    assert sorted(finished) == list(range(8)) and finished != list(range(8))   # streamed as they finished


def test_distill_labels_and_scores_bit_identical_plain_one_and_two_workers(cluster, tmp_path):
    kw = dict(iterations=2, episodes=3, label_steps=4, epochs=2, eval_episodes=5, planner_width=8,
              planner_horizon=6, log=lambda *_: None)
    runs = {}
    for name, pool in (("plain", None), ("ray1", Pool(cluster.address, workers=1)),
                       ("ray2", Pool(cluster.address, workers=2))):
        if pool is None:
            runs[name] = distill(5, str(tmp_path / name), **kw)
        else:
            with pool:
                runs[name] = distill(5, str(tmp_path / name), pool=pool, **kw)
    ref = np.load(tmp_path / "plain" / "labels.npz")
    assert len(ref["labels"]) > 12 and len(set(ref["labels"].tolist())) > 1
    for name in ("ray1", "ray2"):
        z = np.load(tmp_path / name / "labels.npz")
        np.testing.assert_array_equal(z["obs"], ref["obs"])
        np.testing.assert_array_equal(z["labels"], ref["labels"])
        assert [r["eval"] for r in runs[name]["iterations"]] == [r["eval"] for r in runs["plain"]["iterations"]]
        assert runs[name]["best_score"] == runs["plain"]["best_score"]
        assert (tmp_path / name / "best.safetensors").read_bytes() == \
            (tmp_path / "plain" / "best.safetensors").read_bytes()


def test_eval_and_energy_through_the_cli_are_the_same_on_ray(cluster, capsys):
    def run(*argv):
        assert era(list(argv)) == 0
        return json.loads(capsys.readouterr().out)

    ev = ["eval", "--policy", "greedy", "pd", "--n", "3", "5", "--episodes", "5", "--seed", "3", "--json"]
    plain = run(*ev)
    assert len(plain) == 4 and plain == run(*ev, "--ray", cluster.address, "--workers", "2", "--quiet")
    en = ["energy", "--n", "3", "--controller", "greedy", "motor-ideal", "--tasks", "steps", "sine",
          "--episodes", "2", "--json"]
    strip = lambda rows: [{k: v for k, v in r.items() if not k.startswith("decision_ms")} for r in rows]  # noqa: E731
    plain = strip(run(*en))                   # decision times are timings, the rest is simulated
    assert len(plain) == 4 and plain == strip(run(*en, "--ray", cluster.address, "--quiet"))


def test_peers_train_several_seeds_on_ray_writes_the_same_runs(cluster, tmp_path, capsys):
    sets = ["num_envs=8", "hidden=16,16", "learning_starts=128", "buffer_size=2000", "batch_size=32",
            "eval_every=512", "eval_episodes=5"]
    base = ["peers", "train", "--method", "dqn", "--seed", "0", "1", "--n", "3", "--steps", "512", "--set", *sets]
    assert era(base + ["--out", str(tmp_path / "plain")]) == 0
    assert era(base + ["--out", str(tmp_path / "ray"), "--ray", cluster.address, "--quiet"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines() if x.startswith("{")]
    assert sorted((r["method"], r["seed"]) for r in lines) == [("dqn", 0), ("dqn", 0), ("dqn", 1), ("dqn", 1)]
    for run in ("dqn_s0", "dqn_s1"):
        for f in ("best.safetensors", "last.safetensors", "summary.json", "evals.csv"):
            assert (tmp_path / "ray" / run / f).is_file(), (run, f)
        for f in ("best.safetensors", "last.safetensors"):
            assert (tmp_path / "ray" / run / f).read_bytes() == (tmp_path / "plain" / run / f).read_bytes()
    assert (tmp_path / "plain" / "dqn_s0" / "best.safetensors").read_bytes() != \
        (tmp_path / "plain" / "dqn_s1" / "best.safetensors").read_bytes()     # the seeds differ


def _running_task_worker():
    """A worker process of this test's Ray processes that is running a task now."""
    for p in psutil.Process().children(recursive=True):
        try:
            if p.name().startswith("ray::_run_chunk") or " ".join(p.cmdline()).startswith("ray::_run_chunk"):
                return p
        except psutil.Error:
            continue
    return None


class _KillOnFirstResult:
    """A progress bar that kills a worker in the middle of a task at the first result."""
    total = None

    def __init__(self):
        self.killed = None

    def update(self, k):
        deadline = time.monotonic() + 5.0
        while self.killed is None and time.monotonic() < deadline:
            victim = _running_task_worker()
            if victim is not None:
                victim.kill()
                victim.wait(5)
                self.killed = victim.pid
            else:
                time.sleep(0.005)


def test_a_killed_worker_loses_no_label_and_duplicates_none(cluster):
    planner = BeamPlanner(n=5, width=8, horizon=6)
    obs, _ = labelled_rollout(planner.model, lambda o: np.zeros(len(o), np.int64), lambda o: 0,
                              np.random.default_rng(4), episodes=8, label_steps=6)
    want = [planner.act(o) for o in obs]
    bar = _KillOnFirstResult()
    with Pool(cluster.address, workers=2) as pool:
        got = pool.map(planner.act, obs, bar=bar)
    assert bar.killed is not None and not psutil.pid_exists(bar.killed)
    assert len(obs) >= 30 and got == want


def test_a_local_run_listens_on_loopback_only_and_imports_ray_only_when_asked():
    script = textwrap.dedent("""
        import json, os, sys
        from era_controller.distributed import Pool
        assert "ray" not in sys.modules
        with Pool("local", workers=1, quiet=True) as pool:
            assert pool.map(abs, [-1, -2]) == [1, 2]
            import psutil, ray
            socks = []
            for p in [psutil.Process()] + psutil.Process().children(recursive=True):
                for c in p.net_connections(kind="inet"):
                    if c.status == psutil.CONN_LISTEN or c.type == 2:   # TCP listeners, any UDP socket
                        socks.append([p.name(), c.laddr.ip, c.laddr.port])
            print(json.dumps({"gcs": ray.get_runtime_context().gcs_address, "socks": socks,
                              "stats": os.environ.get("RAY_USAGE_STATS_ENABLED")}))
    """)
    # an environment asking for the opposite: a local run overrides it
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env.update(RAY_USAGE_STATS_ENABLED="1", RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="1")
    r = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got["gcs"].startswith("127.0.0.1:") and got["stats"] == "0"
    names = {name for name, _, _ in got["socks"]}
    assert len(got["socks"]) >= 3 and {"gcs_server", "raylet"} <= names, got["socks"]
    beyond = [s for s in got["socks"] if s[1] not in ("127.0.0.1", "::ffff:127.0.0.1", "::1")]
    assert not beyond, beyond


def test_the_shared_cluster_listens_on_loopback_only(cluster):
    socks = []
    for p in psutil.Process().children(recursive=True):
        try:
            socks += [(p.name(), c.laddr.ip) for c in p.net_connections(kind="inet")
                      if c.status == psutil.CONN_LISTEN]
        except psutil.Error:
            continue
    assert len(socks) >= 3
    assert not [s for s in socks if s[1] not in ("127.0.0.1", "::ffff:127.0.0.1", "::1")], socks


def test_without_ray_no_command_imports_it(tmp_path):
    script = textwrap.dedent(f"""
        import sys
        from era_controller.cli import main
        out = {str(tmp_path)!r}
        assert main(["distill", "--n", "3", "--iterations", "1", "--episodes", "2", "--label-steps", "3",
                     "--epochs", "1", "--eval-episodes", "2", "--out", out + "/d"]) == 0
        assert main(["eval", "--n", "3", "--episodes", "2"]) == 0
        assert main(["energy", "--n", "3", "--controller", "greedy", "--tasks", "steps", "--episodes", "1"]) == 0
        assert main(["peers", "train", "--method", "dqn", "--n", "3", "--steps", "64", "--out", out + "/p",
                     "--set", "num_envs=8", "hidden=8", "learning_starts=32", "eval_every=64",
                     "eval_episodes=2"]) == 0
        import era_controller.policy_node, era_controller.trainer_node, era_sim.sim_node
        from era_controller.loop import main as demo           # what `make demo` runs
        assert demo(["--n", "3", "--policy", "greedy", "--episodes", "1", "--seed", "0"]) == 0
        assert "ray" not in sys.modules and "era_controller.distributed" in sys.modules
        print("NO-RAY")
    """)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0 and "NO-RAY" in r.stdout, r.stderr[-3000:]
    assert "labels" not in r.stderr       # no progress bar where stderr is no terminal


def _closed_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.mark.parametrize("address", ["garbage", "host:notaport", "127.0.0.1:{closed}", ""])
def test_a_bad_address_is_one_line_and_exit_2(address, tmp_path, capsys):
    address = address.format(closed=_closed_port())
    t0 = time.monotonic()
    rc = era(["distill", "--n", "3", "--iterations", "1", "--out", str(tmp_path), "--ray", address])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("era distill: error: --ray"), err
    assert time.monotonic() - t0 < 15
    assert not (tmp_path / "labels.npz").exists()


def test_a_tasks_own_error_on_ray_is_the_commands_one_line(cluster, capsys):
    rc = era(["eval", "--policy", "no-such-policy", "--n", "3", "--ray", cluster.address, "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err[-1].startswith("era eval: error:") and "no-such-policy" in err[-1], err


class _Tty:
    def __init__(self):
        self.text = []

    def isatty(self):
        return True

    def write(self, s):
        self.text.append(s)

    def flush(self):
        pass


def test_progress_shows_rate_on_a_terminal_and_nothing_otherwise(monkeypatch):
    tty = _Tty()
    monkeypatch.setattr(sys, "stderr", tty)
    with progress(0, "labels", "label") as bar:
        Pool().map(abs, range(-5, 0), bar=bar)
        assert bar.n == 5 and bar.total == 5
    shown = "".join(tty.text)
    assert "label/s" in shown and "5/5" in shown
    with progress(0, "labels", "label", quiet=True) as bar:
        assert bar.disable
    monkeypatch.setattr(sys, "stderr", open(os.devnull, "w"))
    with progress(0, "labels", "label") as bar:
        assert bar.disable
