"""Value-based peers: double DQN over the 2^n actions, and BDQ (branching dueling Q).

DQN: ``Q(s) in R^{2^n}`` from an MLP; double-DQN target
``y = r + gamma (1 - term) Q_targ(s', argmax_a Q(s', a))``; Huber loss;
polyak target; uniform replay; linear epsilon decay over the full action set.

BDQ (Tavakoli et al., 2018): shared torso ``h(s)``, state value ``V(s)``, one
2-way advantage head per spring, ``Q_i(s, a_i) = V(s) + A_i(s, a_i) -
mean_a A_i(s, a)``.  TD target shared by all branches (the paper's "mean
operator"): ``y = r + gamma (1 - term) (1/n) sum_i Q_targ_i(s', argmax_a
Q_i(s', a))`` (double-Q per branch); loss = mean over branches of
``Huber(y - Q_i(s, a_i))``.  Greedy action = per-branch argmax composed as
``sum_i bit_i << i``.  Exploration: epsilon-greedy on the whole action
(random action = n fair bits).
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from era_sim.layout import action_to_bits, bits_to_action, observation_width
from era_sim.rollout import BatchedArms
from .runner import MLP, PeerConfig, Replay, Tracker, linear, tensors_np

__all__ = ["train_dqn", "train_bdq", "BranchingQ", "bdq_targets"]


class BranchingQ(nn.Module):
    def __init__(self, obs_dim: int, n: int, torso, value_hidden: int, branch_hidden: int):
        super().__init__()
        self.n = n
        self.torso = MLP([obs_dim, *torso], relu_last=True)
        self.value = MLP([torso[-1], value_hidden, 1])
        h = torso[-1]
        self.bh_w = nn.Parameter(torch.empty(n, branch_hidden, h))
        self.bh_b = nn.Parameter(torch.zeros(n, branch_hidden))
        self.bo_w = nn.Parameter(torch.empty(n, 2, branch_hidden))
        self.bo_b = nn.Parameter(torch.zeros(n, 2))
        for i in range(n):
            nn.init.kaiming_uniform_(self.bh_w.data[i], a=5 ** 0.5)
            nn.init.kaiming_uniform_(self.bo_w.data[i], a=5 ** 0.5)

    def forward(self, z):
        """(B, obs) -> per-branch Q (B, n, 2)."""
        h = self.torso(z)
        v = self.value(h)                                                     # (B, 1)
        n, k, H = self.bh_w.shape
        hb = torch.relu((h @ self.bh_w.reshape(n * k, H).T).reshape(-1, n, k) + self.bh_b)  # (B, n, k)
        adv = torch.bmm(hb.transpose(0, 1), self.bo_w.transpose(1, 2)).transpose(0, 1) + self.bo_b  # (B, n, 2)
        return v[:, :, None] + adv - adv.mean(dim=2, keepdim=True)

    def tensors(self):
        out = tensors_np(self.torso, "torso")
        out.update(tensors_np(self.value, "value"))
        for k, p in (("branch.hidden.weight", self.bh_w), ("branch.hidden.bias", self.bh_b),
                     ("branch.out.weight", self.bo_w), ("branch.out.bias", self.bo_b)):
            out[k] = p.detach().cpu().numpy().astype(np.float32)
        return out


def bdq_targets(q_online_next, q_target_next, r, term, gamma):
    """BDQ mean-operator double-Q target (B,) from (B, n, 2) next-state Q values."""
    a_star = q_online_next.argmax(dim=2, keepdim=True)                        # (B, n, 1)
    q_next = q_target_next.gather(2, a_star).squeeze(2).mean(dim=1)           # (B,)
    return r + gamma * (1.0 - term) * q_next


def _train_value(cfg: PeerConfig, out_dir: str, log=print) -> dict:
    torch.set_num_threads(int(cfg.threads))
    torch.manual_seed(cfg.seed)
    n = cfg.n
    obs_dim = observation_width(n)
    if cfg.method == "dqn":
        sizes = {"q": [obs_dim, *cfg.hidden, 1 << n]}
        net, tgt = MLP(sizes["q"]), MLP(sizes["q"])
        tensors_fn = lambda: tensors_np(net, "q")  # noqa: E731
    else:
        sizes = {"torso": [obs_dim, *cfg.hidden], "value": [cfg.hidden[-1], cfg.value_hidden, 1],
                 "branch_hidden": cfg.branch_hidden}
        net = BranchingQ(obs_dim, n, cfg.hidden, cfg.value_hidden, cfg.branch_hidden)
        tgt = BranchingQ(obs_dim, n, cfg.hidden, cfg.value_hidden, cfg.branch_hidden)
        tensors_fn = net.tensors
    tgt.load_state_dict(net.state_dict())
    for p in tgt.parameters():
        p.requires_grad_(False)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    tr = Tracker(cfg, out_dir, sizes, log=log)
    rng = np.random.default_rng(cfg.seed + 1)
    arms = BatchedArms(tr.params, cfg.num_envs, seed=cfg.seed, restart=True)
    buf = Replay(cfg.buffer_size, obs_dim, 1 if cfg.method == "dqn" else n, rng)
    A = 1 << n
    obs = arms.observation()
    env_steps, updates = 0, 0
    loss_fn = (lambda a, b: F.smooth_l1_loss(a, b, reduction="none")) if cfg.huber else \
        (lambda a, b: (a - b) ** 2)
    while env_steps < cfg.steps and not tr.out_of_time():
        z = tr.scale_obs(obs)
        eps = linear(cfg.eps_start, cfg.eps_end, env_steps / max(1.0, cfg.eps_fraction * cfg.steps))
        with torch.no_grad():
            q = net(torch.from_numpy(z))
        if cfg.method == "dqn":
            a = q.argmax(dim=1).numpy()
        else:
            a = bits_to_action(q.argmax(dim=2).numpy())
        rnd = rng.random(cfg.num_envs) < eps
        if rnd.any():
            a = a.copy()
            a[rnd] = rng.integers(0, A, size=int(rnd.sum()))
        st = arms.step(a, next_observation=True)
        nxt, rew, term, obs = st.next_observation, st.result.reward, st.terminated, arms.observation()
        store_a = a if cfg.method == "dqn" else action_to_bits(a, n)
        buf.add(z, store_a, (rew * cfg.reward_scale).astype(np.float32), tr.scale_obs(nxt),
                term.astype(np.float32))
        env_steps += cfg.num_envs
        if env_steps >= cfg.learning_starts:
            for _ in range(cfg.updates_per_vector_step):
                o, ab, r, o2, d = buf.sample(cfg.batch_size)
                with torch.no_grad():
                    qn_on, qn_tg = net(o2), tgt(o2)
                    if cfg.method == "dqn":
                        a2 = qn_on.argmax(dim=1, keepdim=True)
                        y = r + cfg.gamma * (1.0 - d) * qn_tg.gather(1, a2).squeeze(1)
                    else:
                        y = bdq_targets(qn_on, qn_tg, r, d, cfg.gamma)
                qs = net(o)
                if cfg.method == "dqn":
                    loss = loss_fn(qs.gather(1, ab).squeeze(1), y).mean()
                else:
                    qa = qs.gather(2, ab[:, :, None]).squeeze(2)                     # (B, n)
                    loss = loss_fn(qa, y[:, None].expand_as(qa)).mean()
                opt.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.grad_clip:
                    nn.utils.clip_grad_norm_(net.parameters(), cfg.grad_clip)
                opt.step()
                updates += 1
                with torch.no_grad():
                    for pt, po in zip(tgt.parameters(), net.parameters()):
                        pt.mul_(1.0 - cfg.tau).add_(po, alpha=cfg.tau)
        tr.maybe_eval(env_steps, tensors_fn, arms.finished_returns, extra=f"eps={eps:.3f}")
    return tr.finish(env_steps, tensors_fn, arms.finished_returns, updates)


def train_dqn(cfg: PeerConfig, out_dir: str, log=print) -> dict:
    cfg.method = "dqn"
    return _train_value(cfg, out_dir, log)


def train_bdq(cfg: PeerConfig, out_dir: str, log=print) -> dict:
    cfg.method = "bdq"
    return _train_value(cfg, out_dir, log)
