"""Subsampled simulator backups (model_target_actions) and the target-candidate cap (model_target_k)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from era_controller.learning.agent import WolpertingerAgent, WolpertingerConfig
from era_controller.learning.bench_updates import fill_replay


def _agent(n=3, k=4, **kw):
    torch.set_num_threads(1)
    a = WolpertingerAgent(WolpertingerConfig(n=n, k=k, actor_hidden=(32, 32), critic_hidden=(32, 32),
                                             batch_size=16, **kw))
    fill_replay(a, steps=400)
    return a


def _reference_loss(agent, s):
    """The all-action backup exactly as it was before model_target_actions existed."""
    c = agent.cfg
    raw = agent.replay.raw[agent.replay.last_index]
    m = agent.model
    _, x, th, om, g = m.split_observation(raw)
    core = m.all_actions_core(x, th, om, g)
    B, A = core["theta"].shape
    n = agent.n
    xn = x[:, None, :] - m.engaged_radius[None, :, :] * core["S"][:, :, None]
    nobs = np.concatenate([np.broadcast_to(m.action_bits[None], (B, A, n)), xn,
                           core["theta"][..., None], core["omega"][..., None],
                           np.broadcast_to(g[:, None, None], (B, A, 1))], axis=2).reshape(B * A, -1)
    s2 = torch.as_tensor(agent.scale_obs(nobs))
    term = torch.as_tensor((core["outcome"] != 0).reshape(-1).astype(np.float32))
    rew = torch.as_tensor(core["reward"].reshape(-1).astype(np.float32)) * c.reward_scale
    with torch.no_grad():
        z2 = agent.actor_t(s2)[:, 0]
        cand = agent.scheme(agent.scheme.denormalise(z2.numpy().astype(np.float64)))
        q2 = agent.q_candidates(agent.critic_t, s2, cand)
        y = (rew + c.gamma * (1.0 - term) * q2.max(dim=1).values).reshape(B, A)
    allc = agent.all_action_numbers.expand(B, A)
    return torch.mean((agent.critic.score_index(s, agent.features, allc) - y) ** 2)


@pytest.mark.parametrize("m", [0, 8])
def test_all_actions_gives_exactly_the_previous_loss(m):
    agent = _agent(n=3, k=4, model_target_actions=m)
    for _ in range(3):
        o, *_ = agent.replay.sample(agent.cfg.batch_size)
        s = torch.as_tensor(o)
        assert torch.equal(agent.model_critic_loss(s), _reference_loss(agent, s))
        agent.update()   # move the weights so the next comparison is on different nets


def test_subset_actions_are_distinct_and_include_the_taken_one():
    agent = _agent(n=5, k=3, model_target_actions=7)
    taken = agent.rng.integers(0, 32, size=50)
    a1 = agent.backup_actions(taken, 7)
    a2 = agent.backup_actions(taken, 7)
    assert a1.shape == (50, 7) and a1.dtype == np.int64
    assert np.array_equal(a1[:, 0], taken)
    assert all(len(set(row)) == 7 for row in a1)
    assert a1.min() >= 0 and a1.max() < 32
    assert not np.array_equal(a1, a2)          # fresh draw each update
    full = agent.backup_actions(taken, 32)
    assert all(sorted(row) == list(range(32)) for row in full)


def test_subset_loss_uses_m_actions_and_matches_all_action_targets():
    agent = _agent(n=5, k=3, model_target_actions=7)
    o, a, *_ = agent.replay.sample(agent.cfg.batch_size)
    raw = agent.replay.raw[agent.replay.last_index]
    acts = agent.backup_actions(a, 7)
    y_sub = agent.model_target_values(raw, acts)
    y_all = agent.model_target_values(raw)
    assert y_sub.shape == (agent.cfg.batch_size, 7) and y_all.shape == (agent.cfg.batch_size, 32)
    gathered = torch.gather(y_all, 1, torch.as_tensor(acts))
    assert torch.allclose(y_sub, gathered, atol=1e-5, rtol=0)
    # the loss is the mean over exactly these (state, action) pairs
    calls = []
    orig = agent.critic.score_index
    agent.critic.score_index = lambda s, f, cand: (calls.append(tuple(cand.shape)), orig(s, f, cand))[1]
    agent.model_critic_loss(torch.as_tensor(o))
    assert calls == [(agent.cfg.batch_size, 7)]


def test_update_with_subset_changes_the_critic():
    agent = _agent(n=5, k=3, model_target_actions=4, model_target_k=2)
    before = [p.detach().clone() for p in agent.critic.parameters()]
    info = agent.update()
    assert np.isfinite(info["critic_loss"])
    assert any(not torch.equal(b, p) for b, p in zip(before, agent.critic.parameters()))


def test_model_target_k_caps_the_target_candidates():
    agent = _agent(n=5, k=8)
    o, a, *_ = agent.replay.sample(agent.cfg.batch_size)
    raw = agent.replay.raw[agent.replay.last_index]
    y_k = agent.model_target_values(raw)
    agent.cfg.model_target_k = 8
    assert torch.equal(agent.model_target_values(raw), y_k)
    seen = []
    orig = agent.q_candidates
    agent.q_candidates = lambda critic, s, cand: (seen.append(cand.shape[1]), orig(critic, s, cand))[1]
    agent.cfg.model_target_k = 2
    y_2 = agent.model_target_values(raw)
    assert seen == [2]
    # integer neighbours: the 2 nearest are among the 8 nearest, so the max cannot grow
    assert bool(torch.all(y_2 <= y_k + 1e-6)) and not torch.equal(y_2, y_k)


@pytest.mark.parametrize("kw", [dict(model_target_actions=-1), dict(model_target_actions=9),
                                dict(model_target_actions=2.5), dict(model_target_actions=True),
                                dict(model_target_actions="4"), dict(model_target_k=5),
                                dict(model_target_k=-1)])
def test_config_rejects_bad_subset_sizes(kw):
    with pytest.raises(ValueError):
        WolpertingerConfig(n=3, k=4, **kw)


def test_config_accepts_and_round_trips_subset_sizes():
    for m in (0, 1, 8):
        c = WolpertingerConfig(n=3, k=4, model_target_actions=m, model_target_k=m % 5)
        assert WolpertingerConfig.from_dict(c.to_dict()) == c
    assert WolpertingerConfig(n=3, k=4, model_target_actions=np.int64(3)).model_target_actions == 3


def test_train_cli_flags():
    import argparse
    from era_controller.learning.train import add_train_parser, config_from_args
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers()
    add_train_parser(sub)
    args = ap.parse_args(["train", "--out", "x", "--n", "8", "--k", "25",
                          "--model-target-actions", "32", "--model-target-k", "16"])
    cfg = config_from_args(args)
    assert (cfg.model_target_actions, cfg.model_target_k) == (32, 16)
