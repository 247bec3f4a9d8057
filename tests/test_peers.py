"""Peer RL baselines (era_controller.peers): smoke training, checkpoints, hand checks."""
from __future__ import annotations

import json
import math
import os
import shutil

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("safetensors")

from era_controller.peers import CheckpointError, load_peer_policy  # noqa: E402
from era_sim.layout import action_to_bits, bits_to_action, observation_width  # noqa: E402
from era_controller.peers.common import PeerPolicy, observation_scaling_np  # noqa: E402
from era_controller.peers.runner import PeerConfig  # noqa: E402
from era_controller.policies import load_policy  # noqa: E402
from era_sim.params import load_params  # noqa: E402

N = 3
W = observation_width(N)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One tiny training run per method (a few thousand env steps each)."""
    from era_controller.peers import train
    root = tmp_path_factory.mktemp("peers")
    out = {}
    for method in ("dqn", "bdq", "ppo"):
        cfg = PeerConfig(method=method, n=N, steps=4096, seed=0, num_envs=16, hidden=[32, 32],
                         learning_starts=512, buffer_size=10_000, batch_size=64, branch_hidden=16,
                         value_hidden=16, rollout=64, minibatch=256, epochs=2, eval_every=2048,
                         eval_episodes=20, max_wall_s=20.0)
        d = str(root / method)
        summary = train(cfg, d, log=lambda *a: None)
        out[method] = (d, summary)
    return out


@pytest.mark.parametrize("method", ["dqn", "bdq", "ppo"])
def test_smoke_checkpoint_loads_and_acts(trained, method):
    d, summary = trained[method]
    assert summary["env_steps"] >= 4096 and summary["wall_s"] < 20.0
    for name in ("best", "last"):
        assert os.path.isfile(os.path.join(d, name + ".safetensors"))
        assert os.path.isfile(os.path.join(d, name + ".json"))
    pol = load_peer_policy(os.path.join(d, "best"), n=N)
    assert pol.method == method and pol.n == N
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(50, W))
    a = pol.act_batch(obs)
    assert a.shape == (50,) and a.dtype == np.int64 and np.all((a >= 0) & (a < 2 ** N))
    assert 0 <= pol.act(obs[0]) < 2 ** N
    # the recorded evaluation is the report protocol's and reproducible
    from era_controller.evaluate import evaluate_policy
    meta = json.load(open(os.path.join(d, "best.json")))
    r = evaluate_policy(pol, episodes=20, seed=0)
    assert r.mean_return == pytest.approx(meta["evaluation"]["mean_return"], rel=1e-4, abs=1e-3)
    # spec resolver: peer:<method>:<path> and peer:<path>
    assert load_policy(f"peer:{method}:{d}/best", n=N).act(obs[0]) == pol.act(obs[0])
    assert load_policy(f"peer:{d}/best.json", n=N).method == method
    assert load_policy(f"{d}/best", n=N).method == method      # a plain artifact path too
    # one directory convention for every artifact: a directory means its policy.*
    with pytest.raises(CheckpointError, match=r"policy\.json' does not exist"):
        load_policy(f"peer:{d}", n=N)
    other = {"dqn": "ppo", "bdq": "dqn", "ppo": "bdq"}[method]
    with pytest.raises(CheckpointError, match="policy"):
        load_policy(f"peer:{other}:{d}/best", n=N)


@pytest.mark.parametrize("method", ["dqn", "bdq", "ppo"])
def test_refuses_wrong_n_and_tampering(trained, method, tmp_path):
    d, _ = trained[method]
    src = os.path.join(d, "best")
    with pytest.raises(CheckpointError, match="n=3"):
        load_peer_policy(src, n=5)
    # tampered weights: one flipped byte at the end of the tensor data
    p = str(tmp_path / "t")
    shutil.copy(src + ".json", p + ".json")
    shutil.copy(src + ".safetensors", p + ".safetensors")
    raw = bytearray(open(p + ".safetensors", "rb").read())
    raw[-3] ^= 0x40
    open(p + ".safetensors", "wb").write(bytes(raw))
    with pytest.raises(CheckpointError):
        load_peer_policy(p)
    # metadata claiming another n (shapes no longer fit)
    shutil.copy(src + ".safetensors", p + ".safetensors")
    meta = json.load(open(src + ".json"))
    meta["n"] = 4
    meta["actuator"]["fields"]["n"] = 4
    json.dump(meta, open(p + ".json", "w"))
    with pytest.raises(CheckpointError):
        load_peer_policy(p)
    # metadata with an unknown method / extra tensor sizes
    meta = json.load(open(src + ".json"))
    meta["method"] = "pickle"
    json.dump(meta, open(p + ".json", "w"))
    with pytest.raises(CheckpointError, match="method"):
        load_peer_policy(p)
    # pickle-looking paths are refused before opening
    with pytest.raises(CheckpointError, match="pickle"):
        load_peer_policy(str(tmp_path / "x.pt"))
    # a torch.save file renamed to .safetensors is refused without unpickling
    shutil.copy(src + ".json", p + ".json")
    torch.save({"a": torch.zeros(2)}, p + ".safetensors")
    with pytest.raises(CheckpointError):
        load_peer_policy(p)


def test_action_composition_by_hand():
    bits = np.array([[1, 0, 1, 1], [0, 0, 0, 0], [1, 1, 1, 1], [0, 1, 0, 0]])
    assert bits_to_action(bits).tolist() == [1 + 4 + 8, 0, 15, 2]
    assert action_to_bits(np.array([13, 0, 15, 2]), 4).tolist() == bits.tolist()
    from era_sim.layout import action_bits
    a = np.arange(32)
    assert np.array_equal(action_to_bits(a, 5), action_bits(5).astype(np.int64))


def _bdq_policy_with_bias(n, out_bias):
    p = load_params(n)
    sizes = {"torso": [observation_width(n), 4], "value": [4, 3, 1], "branch_hidden": 2}
    off, sc = observation_scaling_np(p)
    rng = np.random.default_rng(1)
    T = {"torso.layers.0.weight": rng.normal(size=(4, observation_width(n))), "torso.layers.0.bias": np.zeros(4),
         "value.layers.0.weight": rng.normal(size=(3, 4)), "value.layers.0.bias": np.zeros(3),
         "value.layers.1.weight": rng.normal(size=(1, 3)), "value.layers.1.bias": np.array([0.7]),
         "branch.hidden.weight": np.zeros((n, 2, 4)), "branch.hidden.bias": np.zeros((n, 2)),
         "branch.out.weight": np.zeros((n, 2, 2)), "branch.out.bias": np.asarray(out_bias, float)}
    return PeerPolicy(p, "bdq", sizes, T, off, sc)


def test_bdq_greedy_action_is_per_branch_argmax_composed():
    n = 3
    # branch 0 prefers 1, branch 1 prefers 0, branch 2 prefers 1  ->  bits (1,0,1) -> 1 + 4 = 5
    pol = _bdq_policy_with_bias(n, [[0.0, 2.0], [1.0, -1.0], [-0.5, 0.5]])
    obs = np.random.default_rng(0).normal(size=(7, observation_width(n)))
    assert pol.act_batch(obs).tolist() == [5] * 7
    q = pol.scores(obs)                                     # (B, n, 2)
    # dueling identity: mean_a Q_i(s, a) = V(s), the same for every branch
    m = q.mean(axis=2)
    assert np.allclose(m, m[:, :1])
    # Q_i = V + A_i - mean(A_i) by hand for branch 0: A = (0, 2) -> (-1, +1)
    assert np.allclose(q[:, 0, 1] - q[:, 0, 0], 2.0) and np.allclose(q[:, 1, 0] - q[:, 1, 1], 2.0)


def test_bdq_torch_and_numpy_agree_and_target_by_hand():
    from era_controller.peers.value import BranchingQ, bdq_targets
    n = 4
    torch.manual_seed(0)
    net = BranchingQ(observation_width(n), n, [16, 16], 8, 8)
    p = load_params(n)
    off, sc = observation_scaling_np(p)
    sizes = {"torso": [observation_width(n), 16, 16], "value": [16, 8, 1], "branch_hidden": 8}
    pol = PeerPolicy(p, "bdq", sizes, net.tensors(), off, sc)
    obs = np.random.default_rng(2).normal(size=(5, observation_width(n)))
    z = torch.from_numpy(((obs - off) / sc).astype(np.float32))
    with torch.no_grad():
        qt = net(z).numpy()
    assert np.allclose(qt, pol.scores(obs), atol=1e-4)
    assert pol.act_batch(obs).tolist() == bits_to_action(qt.argmax(axis=2)).tolist()
    # target: online picks argmax per branch, target net evaluates it, mean over branches
    q_on = torch.tensor([[[1.0, 2.0], [3.0, 0.0]]])           # argmax: branch0 -> 1, branch1 -> 0
    q_tg = torch.tensor([[[10.0, 20.0], [30.0, 40.0]]])       # evaluated: 20, 30 -> mean 25
    y = bdq_targets(q_on, q_tg, torch.tensor([1.0]), torch.tensor([0.0]), 0.5)
    assert float(y) == pytest.approx(1.0 + 0.5 * 25.0)
    y = bdq_targets(q_on, q_tg, torch.tensor([1.0]), torch.tensor([1.0]), 0.5)
    assert float(y) == pytest.approx(1.0)


def test_ppo_multibinary_log_prob_by_hand():
    from era_controller.peers.ppo import bernoulli_entropy, bernoulli_log_prob
    logits = [0.3, -1.2, 2.0]
    bits = [1, 0, 1]
    sig = lambda v: 1.0 / (1.0 + math.exp(-v))  # noqa: E731
    hand = math.log(sig(0.3)) + math.log(1.0 - sig(-1.2)) + math.log(sig(2.0))
    lp = bernoulli_log_prob(torch.tensor([logits], dtype=torch.float64), torch.tensor([bits]))
    assert float(lp) == pytest.approx(hand, rel=1e-12)
    # over all 2^n actions the probabilities sum to one, and the entropy matches
    L = torch.tensor([logits], dtype=torch.float64).expand(8, 3)
    allbits = torch.from_numpy(action_to_bits(np.arange(8), 3))
    probs = torch.exp(bernoulli_log_prob(L, allbits))
    assert float(probs.sum()) == pytest.approx(1.0, rel=1e-12)
    ent_hand = -sum(float(pr) * math.log(float(pr)) for pr in probs)
    assert float(bernoulli_entropy(L[:1])) == pytest.approx(ent_hand, rel=1e-9)
    # action number of bits (1, 0, 1) is 5; the greedy (mode) action of these logits too
    assert bits_to_action(np.array([bits])).tolist() == [5]
    assert bits_to_action(np.array([logits]) > 0).tolist() == [5]


def test_cli_registered():
    from era_controller.cli import SUBCOMMANDS, build_parser
    assert SUBCOMMANDS["peers"] == "era_controller.peers.cli"
    args = build_parser("peers").parse_args(["peers", "train", "--method", "bdq", "--n", "3",
                                             "--steps", "10", "--out", "/tmp/x"])
    assert args.method == ["bdq"] and args.seed == [0] and args.n == 3     # lists: one run per method and seed
    args = build_parser("peers").parse_args(["peers", "train", "--method", "bdq", "dqn", "--seed", "1", "2",
                                             "--out", "/tmp/x"])
    assert args.method == ["bdq", "dqn"] and args.seed == [1, 2] and args.ray is None


def test_peers_train_quiet_prints_only_the_summary(tmp_path, capsys):
    """Found by a new user: --quiet ("no progress bar") still printed a progress line per evaluation."""
    from era_controller.cli import main

    base = ["peers", "train", "--method", "dqn", "--n", "3", "--steps", "256", "--set", "num_envs=8",
            "hidden=16,16", "learning_starts=128", "eval_every=64", "eval_episodes=2"]
    assert main(base + ["--out", str(tmp_path / "a")]) == 0
    loud = capsys.readouterr().out.splitlines()
    assert any(line.startswith("[dqn n=3] steps=") for line in loud)
    assert main(base + ["--out", str(tmp_path / "b"), "--quiet"]) == 0
    (line,) = capsys.readouterr().out.splitlines()
    assert json.loads(line)["method"] == "dqn"


@pytest.mark.parametrize("kv, words", [
    # found by a new user: "could not convert string to float: 'abc'" named no key
    ("lr=abc", "--set lr: must be a finite number within [0, 1e+12]"),
    ("lr=nan", "--set lr: must be a finite number"), ("lr=-1", "--set lr: "), ("lr=5e-324", "not subnormal"),
    ("num_envs=nan", "--set num_envs: must be a whole number within [1, "), ("num_envs=1e308", "--set num_envs"),
    ("num_envs=0", "--set num_envs"), ("num_envs=" + "9" * 400, "--set num_envs"),
    ("batch_size=2.5", "--set batch_size"), ("gamma=1.5", "--set gamma: must be a finite number within [0, 1]"),
    # a bool took any word as false
    ("huber=maybe", "--set huber: must be true or false, got 'maybe'"), ("huber=", "--set huber"),
    ("hidden=,", "--set hidden: must be whole numbers separated by commas"), ("hidden=64,abc", "--set hidden"),
    ("hidden=64,0", "--set hidden"), ("nosuch=1", "unknown or reserved key 'nosuch'"), ("n=3", "reserved key 'n'"),
    ("lr", "--set expects key=value"),
])
def test_peers_set_refuses_a_bad_value_naming_its_key(kv, words, capsys):
    from era_controller.cli import main

    assert main(["peers", "train", "--method", "dqn", "--n", "3", "--steps", "64", "--out", "/nonexistent/x",
                 "--set", kv]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and words in err[0], err


def test_peers_set_takes_good_values_as_their_fields_types():
    import argparse

    from era_controller.peers.cli import peer_config

    cfg = peer_config(argparse.Namespace(n=3, steps=64, set=["lr=1e-3", "huber=off", "hidden=64, 32", "gamma=1",
                                                         "num_envs=8"]), "dqn", 0)
    assert (cfg.lr, cfg.huber, cfg.hidden, cfg.gamma, cfg.num_envs) == (1e-3, False, [64, 32], 1.0, 8)
