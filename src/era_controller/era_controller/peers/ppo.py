"""PPO with a factorised Bernoulli (MultiBinary) policy over the n clutch bits.

``pi(u | s) = prod_i sigmoid(l_i)^{u_i} (1 - sigmoid(l_i))^{1 - u_i}`` with
logits ``l = actor(s)`` (n outputs), so ``log pi = -sum_i BCEWithLogits(l_i,
u_i)``; the action number is ``sum_i u_i << i``.  Separate value MLP; GAE(lambda)
on ``num_envs`` arms x ``rollout`` steps, episodes cut at terminations
(no bootstrap) and at the 100-step limit (bootstrapped from V of the terminal
observation); clipped surrogate, value loss, entropy bonus, Adam with linear
LR decay, advantage normalisation per minibatch.  Greedy action = mode
(bit i = 1 iff l_i > 0).
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from era_sim.layout import bits_to_action, observation_width
from era_sim.rollout import BatchedArms
from .runner import MLP, PeerConfig, Tracker, tensors_np

__all__ = ["train_ppo", "bernoulli_log_prob", "bernoulli_entropy"]


def bernoulli_log_prob(logits: torch.Tensor, bits: torch.Tensor) -> torch.Tensor:
    """log pi(bits | logits) of a factorised Bernoulli: (B, n), (B, n) -> (B,)."""
    return -F.binary_cross_entropy_with_logits(logits, bits.to(logits.dtype), reduction="none").sum(-1)


def bernoulli_entropy(logits: torch.Tensor) -> torch.Tensor:
    p = torch.sigmoid(logits)
    return (F.binary_cross_entropy_with_logits(logits, p, reduction="none")).sum(-1)


def train_ppo(cfg: PeerConfig, out_dir: str, log=print) -> dict:
    cfg.method = "ppo"
    torch.set_num_threads(int(cfg.threads))
    torch.manual_seed(cfg.seed)
    n = cfg.n
    obs_dim = observation_width(n)
    sizes = {"actor": [obs_dim, *cfg.hidden, n], "critic": [obs_dim, *cfg.hidden, 1]}
    actor = MLP(sizes["actor"], final_std=0.01)
    critic = MLP(sizes["critic"], final_std=1.0 / np.sqrt(cfg.hidden[-1]))
    params = list(actor.parameters()) + list(critic.parameters())
    opt = torch.optim.Adam(params, lr=cfg.lr, eps=1e-5)
    tr = Tracker(cfg, out_dir, sizes, log=log)

    def tensors_fn():
        t = tensors_np(actor, "actor")
        t.update(tensors_np(critic, "critic"))
        return t

    B, T = cfg.num_envs, cfg.rollout
    arms = BatchedArms(tr.params, B, seed=cfg.seed, restart=True)
    obs = tr.scale_obs(arms.observation())
    env_steps, updates = 0, 0
    n_iters = max(1, cfg.steps // (B * T))
    it = 0
    while env_steps < cfg.steps and not tr.out_of_time():
        if cfg.lr_decay:
            for g in opt.param_groups:
                g["lr"] = cfg.lr * max(0.05, 1.0 - it / n_iters)
        OBS = np.zeros((T, B, obs_dim), np.float32)
        U = np.zeros((T, B, n), np.float32)
        LP = np.zeros((T, B), np.float32)
        V = np.zeros((T, B), np.float32)
        R = np.zeros((T, B), np.float32)
        D = np.zeros((T, B), np.float32)     # episode ended after this step (term or trunc)
        for t in range(T):
            with torch.no_grad():
                ot = torch.from_numpy(obs)
                logits = actor(ot)
                v = critic(ot).squeeze(1)
                u = torch.bernoulli(torch.sigmoid(logits))
                lp = bernoulli_log_prob(logits, u)
            a = bits_to_action(u.numpy())
            st = arms.step(a, next_observation=True)
            nxt, rew, term, trunc, after = (st.next_observation, st.result.reward, st.terminated, st.truncated,
                                            arms.observation())
            r = (rew * cfg.reward_scale).astype(np.float32)
            if trunc.any():   # bootstrap the time limit from V(terminal observation)
                with torch.no_grad():
                    vt = critic(torch.from_numpy(tr.scale_obs(nxt[trunc]))).squeeze(1).numpy()
                r[trunc] += cfg.gamma * vt
            OBS[t], U[t], LP[t], V[t], R[t], D[t] = obs, u.numpy(), lp.numpy(), v.numpy(), r, term | trunc
            obs = tr.scale_obs(after)
            env_steps += B
        with torch.no_grad():
            v_last = critic(torch.from_numpy(obs)).squeeze(1).numpy()
        adv = np.zeros((T, B), np.float32)
        last = np.zeros(B, np.float32)
        for t in reversed(range(T)):
            v_next = v_last if t == T - 1 else V[t + 1]
            nonterm = 1.0 - D[t]
            delta = R[t] + cfg.gamma * v_next * nonterm - V[t]
            last = delta + cfg.gamma * cfg.gae_lambda * nonterm * last
            adv[t] = last
        ret = adv + V
        fo = torch.from_numpy(OBS.reshape(T * B, obs_dim))
        fu = torch.from_numpy(U.reshape(T * B, n))
        flp = torch.from_numpy(LP.reshape(-1))
        fadv = torch.from_numpy(adv.reshape(-1))
        fret = torch.from_numpy(ret.reshape(-1))
        N = T * B
        clipfracs = []
        for _ in range(cfg.epochs):
            perm = torch.randperm(N)
            for s in range(0, N, cfg.minibatch):
                j = perm[s:s + cfg.minibatch]
                logits = actor(fo[j])
                lp = bernoulli_log_prob(logits, fu[j])
                ratio = torch.exp(lp - flp[j])
                a_mb = fadv[j]
                a_mb = (a_mb - a_mb.mean()) / (a_mb.std() + 1e-8)
                pg = -torch.min(ratio * a_mb, torch.clamp(ratio, 1 - cfg.clip, 1 + cfg.clip) * a_mb).mean()
                vl = 0.5 * ((critic(fo[j]).squeeze(1) - fret[j]) ** 2).mean()
                ent = bernoulli_entropy(logits).mean()
                loss = pg + cfg.vf_coef * vl - cfg.ent_coef * ent
                opt.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
                opt.step()
                updates += 1
                clipfracs.append(float(((ratio - 1).abs() > cfg.clip).float().mean()))
        it += 1
        tr.maybe_eval(env_steps, tensors_fn, arms.finished_returns,
                      extra=f"ent={float(ent.detach()):.3f} clipfrac={np.mean(clipfracs):.3f}")
    return tr.finish(env_steps, tensors_fn, arms.finished_returns, updates)
