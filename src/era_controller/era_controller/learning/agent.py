"""DDPG + Wolpertinger agent (PyTorch, CPU).

Actor ``mu(s) -> z in [-1, 1]`` (tanh), the proto-action ``p = denormalise(z)``
in the neighbour scheme's proto space (``integer``/``hamming``: ``[0, 2^n-1]``,
``torque``: the torque embedding range).  ``k`` neighbours of ``p`` are scored
by the critic ``Q(s, enc(a))`` in one forward pass over the ``B*k`` pairs and
the best is taken.  Training: replay (numpy ring buffer), target networks with
soft updates, TD target ``r + gamma (1 - terminal) max_{a' in N_k(mu'(s'))}
Q'(s', a')`` (time-outs bootstrap, they are not terminal), actor trained by
the deterministic policy gradient ``dQ/dz`` at the (continuous) proto-action,
optionally through the report's gradient inverter.

The report's code (stevenpjg DDPG + Wolpertinger, TensorFlow) is available
as ``WolpertingerConfig.report()``; the defaults of :class:`WolpertingerConfig`
are what trained reliably here (see its docstring for what was changed and why).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import List, Optional, Tuple

import numpy as np
import torch
from torch import nn

from era_sim.layout import observation_width

from .neighbours import NeighbourScheme, make_neighbours
from .scaling import OMEGA_SCALE, observation_scaling  # noqa: F401 (re-exported)
from .policy import WolpertingerPolicy, action_feature_table

__all__ = ["WolpertingerConfig", "WolpertingerAgent", "ReplayBuffer", "MLP",
           "observation_scaling", "OMEGA_SCALE"]



@dataclass
class WolpertingerConfig:
    """All hyperparameters of agent and training (one place; saved in config.json).

    ``WolpertingerConfig.report()`` is the report's code (stevenpjg DDPG +
    Wolpertinger): 400-300 actor/critic, lr 1e-4/1e-3, tau 0.001, batch 64,
    replay 10 000, gamma 0.99, gradient inverter, OU noise, scalar action into
    the critic, one arm, one update per env step, sampled TD targets.  The
    defaults below differ where that did not train in the time budget (2-core
    machine, one torch thread, n=5 must reach >= 99.0 on the report's 100
    test starts within 15 minutes).  What was measured (n=5, seed 0; "eval" =
    greedy policy on ``report_test_starts(100, 0)``):

    * report's 400-300 nets at batch 64: 4.9 ms per update (155 updates/s,
      ~160 env steps/s with 1 arm); n=3 k=4 after 200 episodes (80 s): eval 38.2.
      -> ``hidden`` 256-256 (about 2x cheaper per update).
    * sampled TD targets (the report's scheme), k=8, critic on scalar+bits,
      8 arms, 0.5 updates/step, batch 128, tau 0.005, reward x0.01: evals
      -31.9, -53.7, -129.9, -12.6, -132.4 at episodes 100..500 (135 s).
      Same with k=32 (exhaustive), one-hot critic, epsilon 0.2: 1.5, 10.1, 4.5,
      13.0, -14.5, -56.8 at 100..600 (183 s).  Most episodes time out: the
      +100 lock needs |omega| < 0.05 rad/s after a 0.25 s step in which one
      action changes omega by up to ~1.4 rad/s, so the reward is a narrow
      spike in action space that sampled transitions rarely hit.
    * ``model_targets`` (every action of each sampled state backed up through
      the simulator, ERAModel's batched all-action step), k=8, one-hot
      critic, batch 32 states (x 32 actions): eval 89.7 at episode 500
      (116 s), 97.13 at episode 1800 (364 s), but oscillating between ~30 and
      97 from one evaluation to the next.  -> default on.
    * ``eval_target_networks`` (evaluate and ship the Polyak-averaged target
      actor/critic): same training run, smoother evaluation curve (see the
      train module docstring for the shipped runs).  -> default on.
    * ``model_target_actions`` / ``model_target_k`` (large n): the all-action
      backup costs ``B * 2^n`` next states and ``B * 2^n * k`` target-critic
      scores per update; ``python -m era_controller.learning.bench_updates``
      (one thread, shared 2-core machine): n=8 k=256 0.22 updates/s exact,
      2.3 with m=32, 16.5 with m=32 and kt=32; n=10 k=102 0.12 exact, 4.2
      with m=32, 17 with m=32 kt=16; n=10 k=1024 exact would need a 34 GB
      scoring tensor, 0.51/s with m=32, 13-19/s with kt=32/16.  Defaults stay
      0 (= exact); ``era table1`` uses m=32, kt=min(k, 16) for n >= 8.
    * evaluation every 20 episodes (100 batched episodes, ~0.1 s) and keep the
      best: the report's own suggestion (early stopping) for oscillating runs.

    =====================  ===========  ==========================================
    field                  report       default here
    =====================  ===========  ==========================================
    actor/critic_hidden    400-300      256-256
    lr_actor / lr_critic   1e-4 / 1e-3  same
    tau                    0.001        0.005 (targets follow 5x faster)
    gamma                  0.99         same
    batch_size             64           32 states (x 2^n actions, model_targets)
    replay_size            10 000       100 000
    grad_inverter          on           on
    critic_action          scalar       scalar+onehot (scalar kept: the actor's
                                        gradient flows through it)
    reward_scale           1            0.01 (Q in about [-2, 1])
    noise                  OU           Gaussian on z in [-1,1], 0.3 -> 0.02
    num_envs               1            8 arms per batched step
    updates_per_step       1            0.25 (2 updates per 8-arm step)
    model_targets          (no)         on
    model_target_actions   (no)         0 (all 2^n)
    model_target_k         (no)         0 (= k)
    eval_target_networks   (no)         on
    =====================  ===========  ==========================================

    The critic takes the action at its second hidden layer (as stevenpjg's
    code and the DDPG paper); it needs >= 2 hidden layers.
    """

    # --- problem -----------------------------------------------------------
    n: int = 5
    k: int = 8
    neighbours: str = "integer"          # integer | hamming | torque
    params_file: Optional[str] = None
    max_episode_steps: Optional[int] = None
    # --- networks ----------------------------------------------------------
    actor_hidden: Tuple[int, ...] = (256, 256)
    critic_hidden: Tuple[int, ...] = (256, 256)
    #: critic action input: "scalar" (report: the normalised proto value of the
    #: action), "scalar+bits" (+ the n clutch bits as +-1), "scalar+onehot"
    critic_action: str = "scalar+onehot"
    final_init: float = 3e-3             # uniform init of the output layers (DDPG paper)
    # --- optimisation ------------------------------------------------------
    lr_actor: float = 1e-4
    lr_critic: float = 1e-3
    tau: float = 0.005
    gamma: float = 0.99
    batch_size: int = 32
    replay_size: int = 100_000
    grad_inverter: bool = True
    reward_scale: float = 0.01            # rewards are multiplied by this for the critic
    twin_critics: bool = False           # TD3-style clipped double Q
    target_noise: float = 0.0            # TD3 target smoothing (std on z, clipped at 2x)
    policy_delay: int = 1                # actor/target update every N critic updates
    grad_clip: float = 0.0               # critic grad-norm clip (0: off)
    #: simulator ("all-action") backups: for each sampled state, every action's
    #: reward and next state come from ERAModel and the critic is regressed on
    #: all 2^n targets at once (the replay only supplies the state distribution)
    model_targets: bool = True
    #: ``model_targets`` on a subset: back up ``m`` distinct actions per sampled
    #: state (the replayed action first, then ``m - 1`` drawn uniformly without
    #: replacement from the others, fresh each update) instead of all 2^n;
    #: 0 = all 2^n (the exact all-action backup).  Cost of an update is about
    #: ``B * m`` next states instead of ``B * 2^n``.
    model_target_actions: int = 0
    #: candidates scored at each next state in the TD target: the
    #: ``model_target_k`` nearest neighbours of the target actor's proto-action
    #: (same scheme, nearest first) instead of ``k``; 0 = ``k``.  Caps the
    #: ``B * m * k`` target-critic evaluations at large ``k``.
    model_target_k: int = 0
    # --- exploration -------------------------------------------------------
    noise: str = "gaussian"              # gaussian | ou (on z in [-1, 1])
    noise_start: float = 0.3
    noise_end: float = 0.02
    noise_decay_episodes: int = 800     # linear decay start -> end
    random_action_prob: float = 0.0      # epsilon (uniform random action), decays like the noise
    # --- data collection ---------------------------------------------------
    num_envs: int = 8                    # parallel arms stepped together
    updates_per_step: float = 0.25        # gradient updates per env step (all arms)
    warmup_steps: int = 1000             # env steps of random actions before learning
    # --- training / evaluation --------------------------------------------
    episodes: int = 2000
    seed: int = 0
    eval_every: int = 20                # episodes
    eval_episodes: int = 100
    eval_seed: int = 0
    target_score: Optional[float] = None  # early stop when the eval reaches it
    patience: Optional[int] = None        # early stop after N evals without improvement
    max_wall_s: Optional[float] = None    # stop after this much wall time
    #: evaluate / checkpoint the target (Polyak-averaged) actor and critic
    #: instead of the online ones
    eval_target_networks: bool = True

    def __post_init__(self):
        self.actor_hidden = tuple(int(h) for h in self.actor_hidden)
        self.critic_hidden = tuple(int(h) for h in self.critic_hidden)
        if self.neighbours not in ("integer", "hamming", "torque"):
            raise ValueError(f"neighbours must be integer, hamming or torque, got {self.neighbours!r}")
        if self.noise not in ("gaussian", "ou"):
            raise ValueError(f"noise must be gaussian or ou, got {self.noise!r}")
        A = 1 << int(self.n)
        if not 1 <= int(self.k) <= A:
            raise ValueError(f"k must be in [1, 2^n = {A}], got {self.k}")
        for name, hi in (("model_target_actions", A), ("model_target_k", int(self.k))):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= int(v) <= hi:
                raise ValueError(f"{name} must be an int in [0, {hi}] (0 = all), got {v!r}")
            setattr(self, name, int(v))

    @classmethod
    def report(cls, **kw) -> "WolpertingerConfig":
        """The report's code settings (stevenpjg): batch 64, replay 10k, 1 arm, scalar critic."""
        base = dict(batch_size=64, replay_size=10_000, critic_action="scalar", reward_scale=1.0,
                    num_envs=1, updates_per_step=1.0, twin_critics=False, target_noise=0.0,
                    policy_delay=1, noise="ou", grad_inverter=True, lr_actor=1e-4,
                    lr_critic=1e-3, tau=0.001, actor_hidden=(400, 300), critic_hidden=(400, 300),
                    model_targets=False, eval_target_networks=False, eval_every=100,
                    noise_decay_episodes=1000)
        base.update(kw)
        return cls(**base)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["actor_hidden"] = list(self.actor_hidden)
        d["critic_hidden"] = list(self.critic_hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "WolpertingerConfig":
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown config keys {sorted(unknown)}")
        return cls(**d)


class MLP(nn.Module):
    """The torch ReLU MLP of every learner (Wolpertinger actor, peers' nets).

    ``layers`` is a ModuleList of Linear (names ``layers.{i}.weight/bias``).
    The output is linear, ``tanh``-squashed, or rectified (``relu_last``).
    The last layer starts as PyTorch's default, or ``U(-final_init,
    final_init)`` (weight and bias; DDPG), or ``N(0, final_std)`` with a zero
    bias (PPO).
    """

    def __init__(self, sizes: List[int], final_init: float = 0.0, tanh: bool = False, relu_last: bool = False,
                 final_std: Optional[float] = None):
        super().__init__()
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:]))
        if final_init:
            nn.init.uniform_(self.layers[-1].weight, -final_init, final_init)
            nn.init.uniform_(self.layers[-1].bias, -final_init, final_init)
        if final_std is not None:
            nn.init.normal_(self.layers[-1].weight, 0.0, final_std)
            nn.init.zeros_(self.layers[-1].bias)
        self.tanh = tanh
        self.relu_last = relu_last

    def forward(self, x):
        for j, lin in enumerate(self.layers):
            x = lin(x)
            if j < len(self.layers) - 1 or self.relu_last:
                x = torch.relu(x)
        return torch.tanh(x) if self.tanh else x

    def numpy_layers(self):
        return [(layer.weight.detach().cpu().numpy().astype(np.float64),
                 layer.bias.detach().cpu().numpy().astype(np.float64)) for layer in self.layers]


class Critic(nn.Module):
    """Q(s, a) with the action entering at the second hidden layer (DDPG paper / stevenpjg).

    ``h1 = relu(L0 s)``; ``h2 = relu(L1 h1 + A a)``; further hidden layers; ``q = L_last h``.
    Tensors ``layers.{i}.weight/bias`` and ``action_in.weight`` (no bias).  Scoring
    ``k`` candidates computes the state layer once per state and only the
    action term per candidate (``score``), so large ``k`` is cheap.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden, final_init: float = 3e-3):
        super().__init__()
        hidden = list(hidden)
        if len(hidden) < 2:
            raise ValueError(f"critic needs >= 2 hidden layers (the action enters the second), got {hidden}")
        sizes = [obs_dim, *hidden, 1]
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:]))
        self.action_in = nn.Linear(act_dim, hidden[1], bias=False)
        if final_init:
            nn.init.uniform_(self.layers[-1].weight, -final_init, final_init)
            nn.init.uniform_(self.layers[-1].bias, -final_init, final_init)

    def _rest(self, h):
        for lin in self.layers[2:-1]:
            h = torch.relu(lin(h))
        return self.layers[-1](h)[..., 0]

    def forward(self, s, a):
        """(B, D), (B, d_a) -> (B,)."""
        h = torch.relu(self.layers[0](s))
        return self._rest(torch.relu(self.layers[1](h) + self.action_in(a)))

    def score(self, s, a):
        """(B, D), (B, k, d_a) -> (B, k)."""
        h = torch.relu(self.layers[0](s))
        return self._rest(torch.relu(self.layers[1](h)[:, None, :] + self.action_in(a)))

    def score_index(self, s, features, cand):
        """(B, D), action feature table (A, d_a), (B, k) int action indices -> (B, k).

        Same values as ``score(s, features[cand])``; the action term is
        computed once per action and gathered.
        """
        h = torch.relu(self.layers[0](s))
        table = self.action_in(features)                       # (A, H2)
        return self._rest(torch.relu(self.layers[1](h)[:, None, :] + table[cand]))

    def numpy_layers(self):
        return ([(layer.weight.detach().cpu().numpy().astype(np.float64),
                  layer.bias.detach().cpu().numpy().astype(np.float64)) for layer in self.layers],
                self.action_in.weight.detach().cpu().numpy().astype(np.float64))


class ReplayBuffer:
    """Numpy ring buffer of (scaled obs, action, reward, scaled next obs, terminal).

    Also keeps the raw float64 observation (``raw=``; needed by ``model_targets``);
    when ``add`` is not given it, it is recovered from the scaled one with
    ``obs_offset``/``obs_scale`` (float32 precision).
    """

    def __init__(self, capacity: int, obs_dim: int, seed: int = 0, obs_offset=None, obs_scale=None):
        self.capacity = int(capacity)
        self.obs_offset = None if obs_offset is None else np.asarray(obs_offset, np.float64)
        self.obs_scale = None if obs_scale is None else np.asarray(obs_scale, np.float64)
        self.obs = np.zeros((self.capacity, obs_dim), np.float32)
        self.raw = np.zeros((self.capacity, obs_dim), np.float64)
        self.next_obs = np.zeros((self.capacity, obs_dim), np.float32)
        self.action = np.zeros(self.capacity, np.int64)
        self.reward = np.zeros(self.capacity, np.float32)
        self.terminal = np.zeros(self.capacity, np.float32)
        self.pos = 0
        self.size = 0
        self.rng = np.random.default_rng(seed)

    def add(self, obs, action, reward, next_obs, terminal, raw=None) -> None:
        obs = np.atleast_2d(obs)
        m = obs.shape[0]
        idx = (self.pos + np.arange(m)) % self.capacity
        self.obs[idx] = obs
        if raw is not None:
            self.raw[idx] = raw
        elif self.obs_scale is not None:   # unscale (float32 precision) for model_targets
            self.raw[idx] = obs.astype(np.float64) * self.obs_scale + self.obs_offset
        self.next_obs[idx] = np.atleast_2d(next_obs)
        self.action[idx] = action
        self.reward[idx] = reward
        self.terminal[idx] = terminal
        self.pos = int((self.pos + m) % self.capacity)
        self.size = int(min(self.capacity, self.size + m))

    def sample(self, batch: int):
        i = self.rng.integers(0, self.size, size=int(batch))
        self.last_index = i
        return self.obs[i], self.action[i], self.reward[i], self.next_obs[i], self.terminal[i]

    def __len__(self) -> int:
        return self.size


class WolpertingerAgent:
    """Networks, optimisers, exploration and the update step."""

    def __init__(self, config: WolpertingerConfig, params=None):
        from era_sim.params import load_params
        self.cfg = c = config
        self.params = params if params is not None else load_params(c.n, c.params_file)
        if self.params.n != c.n:
            raise ValueError(f"params are for n={self.params.n}, config for n={c.n}")
        self.n = c.n
        self.num_actions = 1 << c.n
        self.obs_dim = observation_width(c.n)
        self.scheme: NeighbourScheme = make_neighbours(c.neighbours, c.n, c.k, params=self.params)
        self.obs_offset, self.obs_scale = observation_scaling(self.params)
        feats = action_feature_table(self.scheme, c.critic_action)
        self.features_np = feats
        self.features = torch.as_tensor(feats, dtype=torch.float32)
        self.act_dim = feats.shape[1]
        torch.manual_seed(c.seed)
        self.rng = np.random.default_rng(c.seed + 1)
        self.actor = MLP([self.obs_dim, *c.actor_hidden, 1], c.final_init, tanh=True)
        self.critic = Critic(self.obs_dim, self.act_dim, c.critic_hidden, c.final_init)
        self.actor_t = MLP([self.obs_dim, *c.actor_hidden, 1], c.final_init, tanh=True)
        self.critic_t = Critic(self.obs_dim, self.act_dim, c.critic_hidden, c.final_init)
        self.actor_t.load_state_dict(self.actor.state_dict())
        self.critic_t.load_state_dict(self.critic.state_dict())
        crit_params = list(self.critic.parameters())
        if c.twin_critics:
            self.critic2 = Critic(self.obs_dim, self.act_dim, c.critic_hidden, c.final_init)
            self.critic2_t = Critic(self.obs_dim, self.act_dim, c.critic_hidden, c.final_init)
            self.critic2_t.load_state_dict(self.critic2.state_dict())
            crit_params += list(self.critic2.parameters())
        for m in self._targets():
            for p in m.parameters():
                p.requires_grad_(False)
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), lr=c.lr_actor)
        self.opt_critic = torch.optim.Adam(crit_params, lr=c.lr_critic)
        self.replay = ReplayBuffer(c.replay_size, self.obs_dim, seed=c.seed + 2,
                                   obs_offset=self.obs_offset, obs_scale=self.obs_scale)
        from era_sim.model import ERAModel
        self.model = ERAModel(self.params)
        self.all_action_numbers = torch.arange(self.num_actions)[None, :]
        self._target_rng = np.random.default_rng(c.seed + 3)   # action subsets (model_target_actions)
        self.updates = 0
        self._ou = None

    def _targets(self):
        out = [self.actor_t, self.critic_t]
        if self.cfg.twin_critics:
            out.append(self.critic2_t)
        return out

    # ------------------------------------------------------------------
    def scale_obs(self, obs) -> np.ndarray:
        return ((np.asarray(obs, np.float64) - self.obs_offset) / self.obs_scale).astype(np.float32)

    def q_candidates(self, critic: "Critic", s: torch.Tensor, cand: np.ndarray) -> torch.Tensor:
        """Q of (B, k) candidate actions for states s (B, D): one pass over the B*k pairs."""
        return critic.score_index(s, self.features, torch.as_tensor(cand))

    @torch.no_grad()
    def act(self, obs, noise_sigma: float = 0.0) -> Tuple[np.ndarray, np.ndarray]:
        """(B, D) raw observations -> (actions (B,), normalised protos z (B,))."""
        s = torch.as_tensor(self.scale_obs(np.atleast_2d(obs)))
        z = self.actor(s)[:, 0].numpy().astype(np.float64)
        B = z.shape[0]
        if noise_sigma > 0:
            if self.cfg.noise == "ou":
                if self._ou is None or self._ou.shape != (B,):
                    self._ou = np.zeros(B)
                self._ou = self._ou + 0.15 * (0.0 - self._ou) + noise_sigma * self.rng.standard_normal(B)
                z = z + self._ou
            else:
                z = z + noise_sigma * self.rng.standard_normal(B)
            z = np.clip(z, -1.0, 1.0)
        cand = self.scheme(self.scheme.denormalise(z))
        if cand.shape[1] == 1:
            a = cand[:, 0]
        else:
            q = self.q_candidates(self.critic, s, cand).numpy()
            a = cand[np.arange(B), np.argmax(q, axis=1)]
        if self.cfg.random_action_prob > 0 and noise_sigma > 0:
            eps = self.cfg.random_action_prob * noise_sigma / max(self.cfg.noise_start, 1e-12)
            m = self.rng.random(B) < eps
            a = np.where(m, self.rng.integers(0, self.num_actions, B), a)
        return a.astype(np.int64), z

    def reset_noise(self, mask=None) -> None:
        if self._ou is not None:
            if mask is None:
                self._ou[:] = 0.0
            else:
                self._ou[np.asarray(mask, bool)] = 0.0

    # ------------------------------------------------------------------
    def backup_actions(self, taken: np.ndarray, m: int) -> np.ndarray:
        """(B,) replayed actions -> (B, m) distinct actions per row, ``taken`` first."""
        B, A = taken.shape[0], self.num_actions
        keys = self._target_rng.random((B, A))
        keys[np.arange(B), taken] = -1.0                      # always kept, sorts first
        if m < A:
            part = np.argpartition(keys, m - 1, axis=1)[:, :m]
        else:
            part = np.broadcast_to(np.arange(A), (B, A)).copy()
        order = np.argsort(np.take_along_axis(keys, part, axis=1), axis=1)
        return np.take_along_axis(part, order, axis=1).astype(np.int64)

    def model_target_values(self, raw: np.ndarray, acts: Optional[np.ndarray] = None) -> torch.Tensor:
        """TD targets of simulator backups from raw states (B, D): (B, A), or (B, m) for ``acts``."""
        c = self.cfg
        m = self.model
        _, x, th, om, g = m.split_observation(raw)
        n = self.n
        if acts is None:                                       # every action (subset sums)
            core = m.all_actions_core(x, th, om, g)               # (B, A) fields
            B, A = core["theta"].shape
            xn = x[:, None, :] - m.engaged_radius[None, :, :] * core["S"][:, :, None]       # (B, A, n)
            nobs = np.concatenate([np.broadcast_to(m.action_bits[None], (B, A, n)), xn,
                                   core["theta"][..., None], core["omega"][..., None],
                                   np.broadcast_to(g[:, None, None], (B, A, 1))], axis=2).reshape(B * A, -1)
            outcome, reward = core["outcome"], core["reward"]
        else:                                                  # m actions per state (tiled step)
            B, A = acts.shape
            a = acts.reshape(-1)
            rep = np.repeat(np.arange(B), A)
            res = m.step(x[rep], th[rep], om[rep], g[rep], a)
            nobs = m.observation(m.action_bits[a], res.x, res.theta, res.omega, g[rep])
            outcome, reward = res.outcome, res.reward
        s2 = torch.as_tensor(self.scale_obs(nobs))
        term = torch.as_tensor((np.asarray(outcome) != 0).reshape(-1).astype(np.float32))
        rew = torch.as_tensor(np.asarray(reward).reshape(-1).astype(np.float32)) * c.reward_scale
        with torch.no_grad():
            z2 = self.actor_t(s2)[:, 0]
            kt = c.model_target_k or None
            cand = self.scheme(self.scheme.denormalise(z2.numpy().astype(np.float64)), k=kt)
            q2 = self.q_candidates(self.critic_t, s2, cand)
            if c.twin_critics:
                q2 = torch.minimum(q2, self.q_candidates(self.critic2_t, s2, cand))
            return (rew + c.gamma * (1.0 - term) * q2.max(dim=1).values).reshape(B, A)

    def model_critic_loss(self, s: torch.Tensor) -> torch.Tensor:
        """Simulator backup: targets for all (or ``model_target_actions``) actions of the sampled states."""
        c = self.cfg
        idx = self.replay.last_index
        raw = self.replay.raw[idx]
        mt = c.model_target_actions
        if mt and mt < self.num_actions:
            acts = self.backup_actions(self.replay.action[idx], mt)
            y = self.model_target_values(raw, acts)
            allc = torch.as_tensor(acts)
        else:
            y = self.model_target_values(raw)
            allc = self.all_action_numbers.expand(*y.shape)
        loss = torch.mean((self.critic.score_index(s, self.features, allc) - y) ** 2)
        if c.twin_critics:
            loss = loss + torch.mean((self.critic2.score_index(s, self.features, allc) - y) ** 2)
        return loss

    def update(self) -> dict:
        c = self.cfg
        o, a, r, o2, term = self.replay.sample(c.batch_size)
        if c.model_targets:
            return self._finish_update(torch.as_tensor(o), self.model_critic_loss(torch.as_tensor(o)))
        s = torch.as_tensor(o)
        s2 = torch.as_tensor(o2)
        r_t = torch.as_tensor(r) * c.reward_scale
        nt = 1.0 - torch.as_tensor(term)
        with torch.no_grad():
            z2 = self.actor_t(s2)[:, 0]
            if c.target_noise > 0:
                eps = torch.randn_like(z2) * c.target_noise
                z2 = (z2 + eps.clamp(-2 * c.target_noise, 2 * c.target_noise)).clamp(-1, 1)
            cand = self.scheme(self.scheme.denormalise(z2.numpy().astype(np.float64)))
            q2 = self.q_candidates(self.critic_t, s2, cand)
            if c.twin_critics:
                q2 = torch.minimum(q2, self.q_candidates(self.critic2_t, s2, cand))
            y = r_t + c.gamma * nt * q2.max(dim=1).values
        fa = self.features[torch.as_tensor(a)]
        q = self.critic(s, fa)
        loss_c = torch.mean((q - y) ** 2)
        if c.twin_critics:
            loss_c = loss_c + torch.mean((self.critic2(s, fa) - y) ** 2)
        return self._finish_update(s, loss_c)

    def _finish_update(self, s: torch.Tensor, loss_c: torch.Tensor) -> dict:
        c = self.cfg
        self.opt_critic.zero_grad(set_to_none=True)
        loss_c.backward()
        if c.grad_clip > 0:
            nn.utils.clip_grad_norm_(self.opt_critic.param_groups[0]["params"], c.grad_clip)
        self.opt_critic.step()
        self.updates += 1
        info = {"critic_loss": float(loss_c.detach())}
        if self.updates % max(1, c.policy_delay) == 0:
            z = self.actor(s)                                      # (B, 1)
            if c.grad_inverter:
                z.register_hook(_invert_gradient(z.detach()))
            feats = [z]
            if self.act_dim > 1:
                near = self.scheme(self.scheme.denormalise(z.detach()[:, 0].numpy().astype(np.float64)), k=1)
                feats.append(self.features[torch.as_tensor(near[:, 0])][:, 1:])
            qa = self.critic(s, torch.cat(feats, dim=1))
            loss_a = -qa.mean()
            self.opt_actor.zero_grad(set_to_none=True)
            loss_a.backward()
            self.opt_actor.step()
            info["actor_loss"] = float(loss_a.detach())
            self.soft_update()
        return info

    @torch.no_grad()
    def soft_update(self) -> None:
        t = self.cfg.tau
        pairs = [(self.actor, self.actor_t), (self.critic, self.critic_t)]
        if self.cfg.twin_critics:
            pairs.append((self.critic2, self.critic2_t))
        for src, dst in pairs:
            for ps, pd in zip(src.parameters(), dst.parameters()):
                pd.mul_(1.0 - t).add_(ps, alpha=t)

    # ------------------------------------------------------------------
    def _acting_nets(self):
        if self.cfg.eval_target_networks:
            return self.actor_t, self.critic_t
        return self.actor, self.critic

    def tensors(self) -> dict:
        """Weights needed to act: ``actor.layers.{i}.{weight,bias}``, ``critic.layers...``.

        The online networks, or the target ones if ``eval_target_networks``.
        """
        out = {}
        actor, critic = self._acting_nets()
        for prefix, mod in (("actor", actor), ("critic", critic)):
            for key, v in mod.state_dict().items():
                out[f"{prefix}.{key}"] = v.detach().clone().contiguous().float()
        return out

    def greedy_policy(self, k: Optional[int] = None, name: str = "wolpertinger") -> WolpertingerPolicy:
        """Noise-free numpy policy on the current weights (what a checkpoint reproduces)."""
        actor, critic = self._acting_nets()
        clayers, caction = critic.numpy_layers()
        return WolpertingerPolicy(self.params, actor.numpy_layers(), clayers, caction,
                                  self.obs_offset, self.obs_scale, self.cfg.neighbours,
                                  self.cfg.k if k is None else k, self.cfg.critic_action, name=name)


def _invert_gradient(z: torch.Tensor):
    """Hausknecht & Stone gradient inverter on bounds [-1, 1] (loss gradient g = -dQ/dz)."""
    up = (1.0 - z) / 2.0      # room to increase
    down = (z + 1.0) / 2.0    # room to decrease

    def hook(g):
        return torch.where(g < 0, g * up, g * down)
    return hook
