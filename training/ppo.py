"""PPO for the mapless AUV, CleanRL style: one file, read top to bottom.

The paper (Section 3.1, 4.1): actor and critic, each three hidden layers of 512 with Swish
(SiLU) and a linear output, 15 inputs; a Gaussian policy on the 2 actions; PPO's clipped
objective; 10^7 steps at learning rate 1e-5. We keep the networks and the algorithm and change
the defaults that decide the wall time (see PPOConfig): lr 3e-4 with linear annealing,
128 vehicles x 64 steps per update, 6 epochs of 32 minibatches (256 samples), one torch thread.

Additions that the paper does not describe but every PPO implementation needs: generalised
advantage estimation (GAE), per-minibatch advantage normalisation, running observation
normalisation (carried into the exported ONNX graph), bootstrapping from the critic at time-outs
(a truncated episode is not a terminal state), gradient-norm clipping. Steps on which the
navigation flew the vehicle in the policy's place (the stack's RECOVER) are left out of the
policy-gradient terms and kept in the critic's (ppo_loss; docs/training.md).

A policy with memory (``recurrent="gru"``, issue #7): observation normalisation -> an encoder
layer -> a GRU -> the actor's and the critic's heads (encoder and GRU shared by both). The hidden
state is zeroed at each episode start, the rollout stores the state each vehicle had when it
began, and the update re-runs whole vehicles' sequences from those states (a minibatch is a set
of vehicles, never shuffled single steps), as CleanRL's ppo_atari_lstm.py does. Optionally
(``prev_action``) the previously applied action is a second network input (a recurrent state of
the exported graph, not part of the observation contract).

Entry point: ``train(config, out_dir)``; the command ``mapless train`` (training/cli.py) builds
the config from its options.
"""
from __future__ import annotations

import csv
import json
import os
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn

from mapless.controller import contract
from mapless.errors import UserError
from mapless.training.env import VectorAUVEnv
from mapless.training.randomisation import Randomisation
from mapless.training.reward import Curriculum, RewardScale


def world_pool(mixture: str, size: int, seed: int) -> list:
    """`size` generated worlds from a family mixture, deterministic for the seed (none if empty).

    Drawn with mapless.worlds' sampler, whose world seeds are never those of evaluation."""
    if not mixture:
        return []
    from mapless.worlds.generator import WorldSampler

    sampler = WorldSampler(mixture, seed=seed, n_targets=1)
    return [sampler.draw(k).scenario for k in range(size)]


# ------------------------------------------------------------------------------ config ---
@dataclass
class PPOConfig:
    """Every hyperparameter of a training run (saved with each checkpoint and in config.json)."""

    scenario: str = "training"
    curriculum: str = "model3"  # model1..model4, Table 1
    total_steps: int = 10_000_000  # environment steps (one vehicle, one 0.5 s control step)
    seed: int = 1
    # domain randomisation, each drawn per episode (training/randomisation.py; 0: off)
    random_current: float = 0.0  # > 0: a current per episode, any direction, speed U(0, this) m/s
    current_variation: float = 0.0  # the current's speed varies by this share through an episode (sinusoid)
    random_sonar_noise: float = 0.0  # sonar range noise, 1 sigma ~ U(0, this) m per episode (instead of sonar_noise)
    random_sonar_dropout: float = 0.0  # sonar dropout probability ~ U(0, this) per episode (no echo: full range)
    random_ins_noise: float = 0.0  # INS noise ~ U(0, this) x the onboard filter's NavFilterConfig sigmas
    wall_starts: float = 0.0  # share of episodes starting beside a wall (randomisation.WALL_START_BAND_M)
    worlds: str = ""  # family mixture of generated worlds mixed into training, e.g. "bars:2,rocks,mixed"
    world_pool: int = 48  # how many such worlds are generated (seeds >= mapless.worlds HELD_OUT_SEEDS)
    near_wall_targets: float = 0.0  # share of random targets drawn close to a wall (training/env.py, NEAR_WALL_BAND_M)
    sonar_noise: float = 0.0  # sonar range noise, 1 sigma [m] (the plant's sonar_noise_std; `mapless eval` uses 0.1)
    route: dict | None = None  # train through the onboard route planner (controller/routing.py) with these of its
    # parameters changed ({}: its defaults), as `mapless controller` flies; None: the paper's setup
    navigation: str = "routing"  # with route: the layer, "routing" (controller/routing.py) or "stack"
    # (controller/navigation/; route then holds the stack's overrides)
    inputs: str = ""  # the contract's optional inputs beyond the paper's 15, e.g. "current_estimate,prev_action"
    init_from: str | None = None  # warm start: a checkpoint whose networks, observation normalisation and
    # curriculum state this run starts from (a new run otherwise: fresh optimiser, step count and streams)
    # rollout
    num_envs: int = 128  # vehicles stepped together (one C call per control step)
    num_steps: int = 64  # steps per vehicle per update: batch = num_envs * num_steps
    # optimisation
    learning_rate: float = 3e-4  # the paper: 1e-5
    anneal_lr: bool = True  # linearly to 0 over total_steps
    update_epochs: int = 6
    num_minibatches: int = 32  # minibatch 256: many small gradient steps learn far faster per
    # second than few large ones at the same cost (measured: 4 x 2048 learns nothing in 3e5 steps)
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_coef: float = 0.2
    clip_vloss: bool = False
    vf_coef: float = 0.5
    ent_coef: float = 0.0
    max_grad_norm: float = 0.5
    norm_adv: bool = True
    target_kl: float | None = None  # stop an update's epochs early above this KL (None: never)
    adam_eps: float = 1e-5
    bf16: bool = False  # gradient steps under bfloat16 autocast (AMX/AVX-512 CPUs: ~2-3x at minibatch >= 1024);
    # the rollout, the log-probabilities, the ratio and the losses stay float32. Off by default: not yet
    # validated on a full run.
    # networks (Section 3.1)
    hidden: int = 512
    layers: int = 3
    init_log_std: float = -0.5  # initial std 0.61 of the Gaussian policy (state-independent)
    init_surge: float = 0.5  # initial mean surge command (bias of the actor's output): explore moving
    obs_clip: float = 10.0  # normalised observations are clipped to +-this
    # a policy with memory: "" = the paper's MLPs (above); "gru" = normalisation -> 1 x `hidden` Swish encoder ->
    # GRU(gru_hidden) -> (layers - 1) x `hidden` Swish -> mean, and a critic head of the same shape on the same
    # GRU output (encoder and GRU shared). Needs num_envs divisible by num_minibatches (a minibatch = whole vehicles).
    recurrent: str = ""
    gru_hidden: int = 256
    prev_action: bool = False  # recurrent only: the previously applied action (0 at episode start) as extra input
    # reward (Eq. 14) and curriculum (Table 1); see reward.py
    r_a: float = 1.0
    r_b: float = -1.0
    k_c: float = 0.001
    r_d: float = -0.0005
    r_pe_window: int = 100  # R_pe: mean return of the last this-many episodes
    model3_ratchet: bool = True
    model4_decay_steps: float = 2e6
    bootstrap_truncated: bool = True
    # bookkeeping
    threads: int = 1  # torch.set_num_threads: 1 measured best on a shared 2-core machine (2 threads collapse under load)
    checkpoint_every: int = 50  # updates; the last update is always saved
    progress: bool = True  # tqdm bar

    def check(self) -> None:
        """ValueError for a combination of options that cannot train."""
        Randomisation.from_config(self)  # each law's range
        inputs = contract.check_inputs(self.inputs)
        if self.random_sonar_noise > 0 and self.sonar_noise > 0:
            raise ValueError("sonar_noise and random_sonar_noise: one sonar noise (fixed, or drawn per episode)")
        if self.navigation not in ("routing", "stack"):
            raise ValueError(f"navigation must be 'routing' or 'stack', got {self.navigation!r}")
        if self.navigation == "stack" and self.route is None:
            raise ValueError("navigation 'stack' needs route (the stack's overrides, {} for its defaults)")
        if self.prev_action and "prev_action" in inputs:
            raise ValueError("prev_action twice: the recurrent graph's state and the contract's optional input")
        if self.recurrent not in ("", "gru"):
            raise ValueError(f"recurrent must be '' (MLP) or 'gru', got {self.recurrent!r}")
        if self.prev_action and not self.recurrent:
            raise ValueError("prev_action needs a recurrent policy (recurrent='gru')")
        if self.recurrent and (self.num_envs % self.num_minibatches or self.layers < 2 or self.gru_hidden < 1):
            raise ValueError(f"a recurrent policy needs num_envs ({self.num_envs}) divisible by num_minibatches "
                             f"({self.num_minibatches}), layers >= 2 ({self.layers}) and gru_hidden >= 1 ({self.gru_hidden})")

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.num_steps

    @property
    def minibatch_size(self) -> int:
        return self.batch_size // self.num_minibatches

    @property
    def num_updates(self) -> int:
        return max(1, self.total_steps // self.batch_size)

    def reward_scale(self) -> RewardScale:
        return RewardScale(r_a=self.r_a, r_b=self.r_b, k_c=self.k_c, r_d=self.r_d)

    @classmethod
    def from_dict(cls, d: dict) -> "PPOConfig":
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


# ---------------------------------------------------------------------------- networks ---
class RunningMeanStd(nn.Module):
    """Running mean and variance of the observations (parallel Welford, float64 buffers)."""

    def __init__(self, dim: int, clip: float):
        super().__init__()
        self.clip = clip
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: np.ndarray) -> None:
        x = torch.as_tensor(x, dtype=torch.float64).reshape(-1, self.mean.numel())
        b_mean, b_var, b_n = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        delta = b_mean - self.mean
        tot = self.count + b_n
        self.mean += delta * b_n / tot
        m2 = self.var * self.count + b_var * b_n + delta**2 * self.count * b_n / tot
        self.var.copy_(m2 / tot)
        self.count.copy_(tot)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        std = torch.sqrt(self.var + 1e-8).to(obs.dtype)
        return torch.clamp((obs - self.mean.to(obs.dtype)) / std, -self.clip, self.clip)


def linear(n_in: int, n_out: int, gain: float) -> nn.Linear:
    lin = nn.Linear(n_in, n_out)
    nn.init.orthogonal_(lin.weight, gain)
    nn.init.zeros_(lin.bias)
    return lin


def mlp(n_in: int, n_out: int, hidden: int, layers: int, out_gain: float) -> nn.Sequential:
    """`layers` hidden layers of `hidden` units with Swish (SiLU), linear output; orthogonal init."""
    mods, width = [], n_in
    for _ in range(layers):
        mods += [linear(width, hidden, np.sqrt(2)), nn.SiLU()]
        width = hidden
    return nn.Sequential(*mods, linear(width, n_out, out_gain))


class Agent(nn.Module):
    """Actor (mean of the Gaussian policy) and critic, separate networks as in Fig. 5."""

    def __init__(self, cfg: PPOConfig):
        super().__init__()
        self.inputs = contract.check_inputs(cfg.inputs)
        obs_dim = contract.observation_dim(self.inputs)
        self.obs_rms = RunningMeanStd(obs_dim, cfg.obs_clip)
        self.actor = mlp(obs_dim, contract.ACTION_DIM, cfg.hidden, cfg.layers, out_gain=0.01)
        self.critic = mlp(obs_dim, 1, cfg.hidden, cfg.layers, out_gain=1.0)
        self.log_std = nn.Parameter(torch.full((contract.ACTION_DIM,), float(cfg.init_log_std)))
        with torch.no_grad():
            self.actor[-1].bias[0] = float(cfg.init_surge)

    def value(self, nobs: torch.Tensor) -> torch.Tensor:
        return self.critic(nobs).squeeze(-1)

    def dist(self, nobs: torch.Tensor) -> torch.distributions.Normal:
        mean = self.actor(nobs)
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean))

    def deterministic_action(self, obs: torch.Tensor) -> torch.Tensor:
        """Raw observation -> clipped mean action (what the exported model computes)."""
        low = torch.as_tensor(contract.ACTION_LOW, dtype=obs.dtype)
        high = torch.as_tensor(contract.ACTION_HIGH, dtype=obs.dtype)
        return torch.clamp(self.actor(self.obs_rms(obs)), low, high)


class RecurrentAgent(nn.Module):
    """Normalised observation (+ previous action) -> Swish encoder -> GRU -> actor and critic heads.

    The hidden state h (B, gru_hidden) is the GRU's; `starts` flags (1.0) the steps at which an
    episode begins: the state is zeroed before such a step, so nothing crosses an episode end.
    """

    def __init__(self, cfg: PPOConfig):
        super().__init__()
        self.prev_action = bool(cfg.prev_action)
        self.hidden_size = int(cfg.gru_hidden)
        self.inputs = contract.check_inputs(cfg.inputs)
        obs_dim = contract.observation_dim(self.inputs)
        n_in = obs_dim + (contract.ACTION_DIM if self.prev_action else 0)
        self.obs_rms = RunningMeanStd(obs_dim, cfg.obs_clip)
        self.encoder = nn.Sequential(linear(n_in, cfg.hidden, np.sqrt(2)), nn.SiLU())
        self.gru = nn.GRU(cfg.hidden, self.hidden_size)
        for name, p in self.gru.named_parameters():
            if name.startswith("weight"):
                nn.init.orthogonal_(p, 1.0)
            else:
                nn.init.zeros_(p)
        self.actor = mlp(self.hidden_size, contract.ACTION_DIM, cfg.hidden, cfg.layers - 1, out_gain=0.01)
        self.critic = mlp(self.hidden_size, 1, cfg.hidden, cfg.layers - 1, out_gain=1.0)
        self.log_std = nn.Parameter(torch.full((contract.ACTION_DIM,), float(cfg.init_log_std)))
        with torch.no_grad():
            self.actor[-1].bias[0] = float(cfg.init_surge)

    def initial_state(self, n: int) -> torch.Tensor:
        return torch.zeros(n, self.hidden_size)

    def unroll(self, nobs, h, starts, prev_act=None):
        """Run sequences: nobs (T, B, 15) normalised, h (B, H) the state before step 0, starts (T, B),
        prev_act (T, B, 2) if the agent takes it. Returns the GRU outputs (T, B, H) and the last state.

        The GRU runs over the stretches between episode starts in one call each (the same as one step
        at a time with the state masked, but far fewer calls)."""
        x = nobs if prev_act is None else torch.cat([nobs, prev_act], -1)
        z = self.encoder(x)
        T = z.shape[0]
        cuts = [0, *(torch.nonzero(starts[1:].any(dim=1)).flatten() + 1).tolist(), T]
        outs = []
        for a, b in zip(cuts[:-1], cuts[1:]):
            h = h * (1.0 - starts[a]).unsqueeze(-1)
            y, h = self.gru(z[a:b], h.unsqueeze(0))
            outs.append(y)
            h = h[0]
        return torch.cat(outs), h

    def value(self, feat: torch.Tensor) -> torch.Tensor:
        return self.critic(feat).squeeze(-1)

    def dist(self, feat: torch.Tensor) -> torch.distributions.Normal:
        mean = self.actor(feat)
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean))

    def deterministic_action(self, obs, h, starts, prev_act=None):
        """Raw observations (T, B, 15) -> clipped mean actions (T, B, 2) and the last state (prev_act:
        the previous actions, already zero at episode starts)."""
        low = torch.as_tensor(contract.ACTION_LOW, dtype=obs.dtype)
        high = torch.as_tensor(contract.ACTION_HIGH, dtype=obs.dtype)
        feat, h = self.unroll(self.obs_rms(obs), h, starts, prev_act)
        return torch.clamp(self.actor(feat), low, high), h


def make_agent(cfg: PPOConfig) -> nn.Module:
    return RecurrentAgent(cfg) if cfg.recurrent else Agent(cfg)


# --------------------------------------------------------------------------------- GAE ---
def compute_gae(rewards, values, ends, next_value, gamma: float, lam: float):
    """Generalised advantage estimation over a rollout of T steps (arrays (T, N)).

    ends[t] = 1 where the episode ended at step t (terminated or truncated; a truncated step's
    reward already contains gamma * V(final observation)); next_value = V(obs after step T-1).
        delta_t = r_t + gamma * V_{t+1} * (1 - end_t) - V_t
        A_t     = delta_t + gamma * lam * (1 - end_t) * A_{t+1}
    Returns (advantages, returns = advantages + values).
    """
    rewards, values, ends = (torch.as_tensor(x, dtype=torch.float32) for x in (rewards, values, ends))
    T = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    nv = torch.as_tensor(next_value, dtype=torch.float32)
    for t in reversed(range(T)):
        v_next = nv if t == T - 1 else values[t + 1]
        notdone = 1.0 - ends[t]
        delta = rewards[t] + gamma * v_next * notdone - values[t]
        last = delta + gamma * lam * notdone * last
        adv[t] = last
    return adv, adv + values


# ------------------------------------------------------------------------------- loss ---
MB_KEYS = ("act", "logp", "adv", "ret", "val", "policy")  # what ppo_loss takes of a minibatch


def ppo_loss(cfg: PPOConfig, mean: torch.Tensor, log_std: torch.Tensor, newv: torch.Tensor, mb: dict):
    """PPO's loss on one minibatch (the clipped surrogate, Schulman et al. 2017, Eq. 7; the value
    loss; the entropy bonus) and its statistics. `mean` (B, 2) and `newv` (B,) are the network's
    at the minibatch's observations; `mb` holds the rollout's MB_KEYS for them.

    The policy-gradient terms (the ratio, the advantage normalisation, the entropy, the KL and
    clip fraction) use only the steps whose applied action was the policy's sample (mb["policy"]):
    where the navigation flew the vehicle itself, the sampled action had no effect on what
    followed, so its log-probability carries no credit (docs/training.md, "Steps the navigation
    flies"). The value loss uses every step: those states, rewards and returns are real.
    Returns (loss, stats) with stats' pg_loss, v_loss, entropy, approx_kl as tensors, clipfrac as
    a float and policy_steps the count of steps the policy gradient used."""
    keep = mb["policy"]
    every = bool(keep.all())
    act, logp, adv = (mb[k] if every else mb[k][keep] for k in ("act", "logp", "adv"))
    mean = mean if every else mean[keep]
    n = int(act.shape[0])
    if n:
        dist = torch.distributions.Normal(mean, log_std.exp().expand_as(mean))
        logratio = dist.log_prob(act).sum(-1) - logp
        ratio = logratio.exp()
        with torch.no_grad():
            approx_kl = ((ratio - 1) - logratio).mean()
            clipfrac = ((ratio - 1.0).abs() > cfg.clip_coef).float().mean().item()
        if cfg.norm_adv:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        pg_loss = torch.max(-adv * ratio, -adv * torch.clamp(ratio, 1 - cfg.clip_coef, 1 + cfg.clip_coef)).mean()
        entropy = dist.entropy().sum(-1).mean()
    else:  # the navigation flew every step of this minibatch: nothing for the policy to learn from
        pg_loss = entropy = approx_kl = torch.zeros(())
        clipfrac = float("nan")
    if cfg.clip_vloss:
        v_clip = mb["val"] + torch.clamp(newv - mb["val"], -cfg.clip_coef, cfg.clip_coef)
        v_loss = 0.5 * torch.max((newv - mb["ret"]) ** 2, (v_clip - mb["ret"]) ** 2).mean()
    else:
        v_loss = 0.5 * ((newv - mb["ret"]) ** 2).mean()
    loss = pg_loss - cfg.ent_coef * entropy + cfg.vf_coef * v_loss
    return loss, {"pg_loss": pg_loss, "v_loss": v_loss, "entropy": entropy, "approx_kl": approx_kl,
                  "clipfrac": clipfrac, "policy_steps": n}


# ------------------------------------------------------------------------------ trainer ---
LOG_FIELDS = (
    "update", "global_step", "wall_s", "steps_per_s", "episodes", "episode_return", "episode_length",
    "success", "collision", "timeout", "r_c", "r_pe", "curriculum_class", "policy_loss", "value_loss",
    "entropy", "approx_kl", "clipfrac", "explained_variance", "masked_share", "learning_rate", "action_std",
    "rollout_s", "update_s",
)


class Trainer:
    """One training run: the env, the agent, the optimiser, the curriculum, and their state."""

    def __init__(self, cfg: PPOConfig):
        self.cfg = cfg
        cfg.check()
        torch.set_num_threads(cfg.threads)
        # this run's own random streams (another Trainer in the process does not disturb them)
        self.torch_gen = torch.Generator().manual_seed(cfg.seed)
        self.np_rng = np.random.default_rng(cfg.seed)
        self.env = VectorAUVEnv(cfg.scenario, cfg.num_envs, seed=cfg.seed, reward_scale=cfg.reward_scale(),
                                plant_parameters={"sonar_noise_std": cfg.sonar_noise} if cfg.sonar_noise else None,
                                worlds=world_pool(cfg.worlds, cfg.world_pool, cfg.seed),
                                near_wall_targets=cfg.near_wall_targets, route=cfg.route,
                                randomisation=Randomisation.from_config(cfg), navigation=cfg.navigation,
                                inputs=cfg.inputs)
        with torch.random.fork_rng():
            torch.manual_seed(cfg.seed)
            self.agent = make_agent(cfg)
        self.optimizer = torch.optim.Adam(self.agent.parameters(), lr=cfg.learning_rate, eps=cfg.adam_eps)
        self.curriculum = Curriculum(cfg.curriculum, window=cfg.r_pe_window, ratchet=cfg.model3_ratchet,
                                     model4_decay_steps=cfg.model4_decay_steps)
        if cfg.init_from:
            warm = load_checkpoint(cfg.init_from, f"--init-from {cfg.init_from}")
            arch = ("recurrent", "gru_hidden", "prev_action", "hidden", "layers", "inputs")
            theirs = PPOConfig.from_dict(warm["config"])
            if contract.check_inputs(theirs.inputs) != contract.check_inputs(cfg.inputs):
                raise UserError(f"--init-from {cfg.init_from}: its policy takes the optional inputs "
                                f"'{theirs.inputs}', this run '{cfg.inputs}'")
            if cfg.recurrent or warm["config"].get("recurrent"):
                if any(getattr(theirs, k) != getattr(cfg, k) for k in arch):
                    raise UserError(f"--init-from {cfg.init_from}: its network ({', '.join(f'{k}={getattr(theirs, k)!r}' for k in arch)}) "
                                    "is not this run's")
            self.agent.load_state_dict(warm["agent"])
            if warm["curriculum"]["name"] == cfg.curriculum:
                self.curriculum.load_state_dict(warm["curriculum"])
                if cfg.curriculum == "model4" and self.curriculum.model4_start is not None:
                    self.curriculum.model4_start -= int(warm["global_step"])  # keep the decay where it was
        self.env.r_c = self.curriculum.r_c
        self.update_index = 0  # updates done
        self.global_step = 0
        self.wall_s = 0.0  # training time accumulated over resumes
        self.next_obs, _ = self.env.reset()
        if not cfg.init_from:
            self.agent.obs_rms.update(self.next_obs)
        if cfg.recurrent:  # each vehicle's memory going into the next step; every episode starts now
            self.h = self.agent.initial_state(cfg.num_envs)
            self.starts = torch.ones(cfg.num_envs)  # 1: an episode begins at the next step (zero the state first)
            self.prev_act = torch.zeros(cfg.num_envs, contract.ACTION_DIM)  # applied action, 0 at episode start

    # -- one update ---------------------------------------------------------------------
    def _policy(self, nobs, step: bool = True):
        """The policy's distribution and the value at normalised observations (N, 15) of all vehicles.
        Recurrent: from each vehicle's state (zeroed where an episode starts); `step` advances it."""
        agent = self.agent
        if not self.cfg.recurrent:
            return agent.dist(nobs), agent.value(nobs)
        prev = self.prev_act[None] if agent.prev_action else None
        feat, h = agent.unroll(nobs[None], self.h, self.starts[None], prev)
        if step:
            self.h = h
        return agent.dist(feat[0]), agent.value(feat[0])

    def _final_value(self, fin, idx, applied):
        """V(final observation) of the vehicles `idx` whose episode was cut by the time limit."""
        agent = self.agent
        if not self.cfg.recurrent:
            return agent.value(fin)
        prev = applied[idx][None] if agent.prev_action else None
        feat, _ = agent.unroll(fin[None], self.h[idx], torch.zeros(1, len(idx)), prev)
        return agent.value(feat[0])

    def rollout(self):
        cfg, env, agent = self.cfg, self.env, self.agent
        T, N = cfg.num_steps, cfg.num_envs
        obs_b = torch.zeros((T, N, env.obs_dim))
        act_b = torch.zeros((T, N, contract.ACTION_DIM))
        logp_b = torch.zeros((T, N))
        rew_b = torch.zeros((T, N))
        end_b = torch.zeros((T, N))
        val_b = torch.zeros((T, N))
        flown_b = torch.zeros((T, N), dtype=torch.bool)  # the navigation flew, not the policy (env info "flown")
        if cfg.recurrent:  # what the update needs to re-run each vehicle's sequence
            h0 = self.h.clone()
            start_b = torch.zeros((T, N))
            prev_b = torch.zeros((T, N, contract.ACTION_DIM))
            low, high = torch.as_tensor(contract.ACTION_LOW), torch.as_tensor(contract.ACTION_HIGH)
        episodes = []
        sim_s = 0.0
        with torch.no_grad():
            nobs = agent.obs_rms(torch.as_tensor(self.next_obs))
            for t in range(T):
                obs_b[t] = nobs
                if cfg.recurrent:
                    start_b[t], prev_b[t] = self.starts, self.prev_act
                dist, value = self._policy(nobs)
                action = dist.mean + dist.stddev * torch.randn(dist.mean.shape, generator=self.torch_gen)
                act_b[t] = action
                logp_b[t] = dist.log_prob(action).sum(-1)
                val_b[t] = value
                t0 = time.perf_counter()
                obs, reward, terminated, truncated, info = env.step(action.numpy())
                sim_s += time.perf_counter() - t0
                reward = torch.as_tensor(reward)
                applied = torch.clamp(action, low, high) if cfg.recurrent else None  # what the vehicle did
                if cfg.bootstrap_truncated and truncated.any():
                    idx = np.flatnonzero(truncated)
                    fin = agent.obs_rms(torch.as_tensor(info["final_observation"][idx]))
                    reward[idx] += cfg.gamma * self._final_value(fin, idx, applied)
                rew_b[t] = reward
                end_b[t] = torch.as_tensor((terminated | truncated).astype(np.float32))
                flown_b[t] = torch.as_tensor(info["flown"])
                if cfg.recurrent:
                    self.starts = end_b[t].clone()
                    self.prev_act = applied * (1.0 - self.starts).unsqueeze(-1)
                for i in np.flatnonzero(info["done"]):
                    episodes.append((float(info["episode_return"][i]), int(info["episode_length"][i]),
                                     bool(info["success"][i]), bool(info["collision"][i])))
                agent.obs_rms.update(obs)
                self.next_obs = obs
                nobs = agent.obs_rms(torch.as_tensor(obs))
            next_value = self._policy(nobs, step=False)[1]
        self.global_step += T * N
        adv, ret = compute_gae(rew_b, val_b, end_b, next_value, cfg.gamma, cfg.gae_lambda)
        batch = {
            "obs": obs_b.reshape(-1, env.obs_dim), "act": act_b.reshape(-1, contract.ACTION_DIM),
            "logp": logp_b.reshape(-1), "adv": adv.reshape(-1), "ret": ret.reshape(-1), "val": val_b.reshape(-1),
            "policy": ~flown_b.reshape(-1),  # the steps whose applied action follows from the sampled one (ppo_loss)
        }
        if cfg.recurrent:  # flat index t * N + i: step t of vehicle i
            batch.update({"h0": h0, "starts": start_b.reshape(-1), "prev_act": prev_b.reshape(-1, contract.ACTION_DIM)})
        return batch, episodes, sim_s

    def minibatches(self):
        """One epoch's minibatches: (flat sample indices, vehicles). MLP: shuffled single steps
        (vehicles None). Recurrent: whole vehicles' rollouts, time-major (index t * B + j is step t
        of the minibatch's j-th vehicle), the vehicles shuffled."""
        cfg = self.cfg
        if not cfg.recurrent:
            perm = torch.as_tensor(self.np_rng.permutation(cfg.batch_size))
            for start in range(0, cfg.batch_size, cfg.minibatch_size):
                yield perm[start:start + cfg.minibatch_size], None
            return
        T, N = cfg.num_steps, cfg.num_envs
        per = N // cfg.num_minibatches
        flat = torch.arange(T * N).reshape(T, N)
        perm = torch.as_tensor(self.np_rng.permutation(N))
        for start in range(0, N, per):
            envs = perm[start:start + per]
            yield flat[:, envs].reshape(-1), envs

    def forward(self, batch, mb, envs):
        """The policy's mean and the value at the samples `mb` (as in the rollout, with the current weights).
        Recurrent: re-run the vehicles' sequences from the states they had at the rollout's start."""
        agent = self.agent
        if envs is None:
            return agent.actor(batch["obs"][mb]), agent.value(batch["obs"][mb])
        T, B = self.cfg.num_steps, len(envs)
        prev = batch["prev_act"][mb].reshape(T, B, -1) if agent.prev_action else None
        feat, _ = agent.unroll(batch["obs"][mb].reshape(T, B, -1), batch["h0"][envs], batch["starts"][mb].reshape(T, B), prev)
        feat = feat.reshape(T * B, -1)
        return agent.actor(feat), agent.value(feat)

    def learn(self, batch) -> dict:
        cfg, agent = self.cfg, self.agent
        clipfracs, approx_kl = [], torch.tensor(0.0)
        for _epoch in range(cfg.update_epochs):
            for mb, envs in self.minibatches():
                with torch.autocast("cpu", dtype=torch.bfloat16, enabled=cfg.bf16):
                    mean, newv = self.forward(batch, mb, envs)
                loss, stats = ppo_loss(cfg, mean.float(), agent.log_std, newv.float(), {k: batch[k][mb] for k in MB_KEYS})
                approx_kl = stats["approx_kl"]
                if stats["policy_steps"]:
                    clipfracs.append(stats["clipfrac"])
                self.optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), cfg.max_grad_norm)
                self.optimizer.step()
            if cfg.target_kl is not None and approx_kl > cfg.target_kl:
                break
        y, v = batch["ret"], batch["val"]
        var_y = torch.var(y)
        return {
            "policy_loss": stats["pg_loss"].item(), "value_loss": stats["v_loss"].item(), "entropy": stats["entropy"].item(),
            "approx_kl": approx_kl.item(), "clipfrac": float(np.mean(clipfracs)) if clipfracs else float("nan"),
            "explained_variance": float("nan") if var_y == 0 else float(1 - torch.var(y - v) / var_y),
            # the share of the update's steps left out of the policy-gradient loss (the navigation flew them)
            "masked_share": float(1.0 - batch["policy"].float().mean()),
        }

    def update(self) -> dict:
        """One PPO iteration: learning rate, rollout, curriculum, gradient steps. Returns its log row."""
        cfg = self.cfg
        t0 = time.perf_counter()
        if cfg.anneal_lr:
            frac = 1.0 - self.update_index / cfg.num_updates
            self.optimizer.param_groups[0]["lr"] = max(frac, 0.0) * cfg.learning_rate
        batch, episodes, sim_s = self.rollout()
        t1 = time.perf_counter()
        losses = self.learn(batch)
        t2 = time.perf_counter()
        # Table 1: R_pe from the episodes collected so far; r_c for the next rollout
        self.curriculum.record(e[0] for e in episodes)
        r_c_used = self.env.r_c
        self.env.r_c = self.curriculum.update(self.global_step)
        self.update_index += 1
        dt = t2 - t0
        self.wall_s += dt
        ep = np.array(episodes, dtype=np.float64).reshape(-1, 4)
        row = {
            "update": self.update_index, "global_step": self.global_step, "wall_s": round(self.wall_s, 3),
            "steps_per_s": cfg.batch_size / dt, "episodes": len(episodes),
            "episode_return": ep[:, 0].mean() if len(ep) else float("nan"),
            "episode_length": ep[:, 1].mean() if len(ep) else float("nan"),
            "success": ep[:, 2].mean() if len(ep) else float("nan"),
            "collision": ep[:, 3].mean() if len(ep) else float("nan"),
            "timeout": (1 - ep[:, 2] - ep[:, 3]).mean() if len(ep) else float("nan"),
            "r_c": r_c_used, "r_pe": self.curriculum.r_pe, "curriculum_class": self.curriculum.klass,
            **losses,
            "learning_rate": self.optimizer.param_groups[0]["lr"],
            "action_std": float(self.agent.log_std.detach().exp().mean()),
            "rollout_s": t1 - t0, "update_s": t2 - t1, "sim_s": sim_s,
        }
        return row

    # -- checkpoints ----------------------------------------------------------------------
    def state_dict(self) -> dict:
        state = {
            "format": 1,
            "config": asdict(self.cfg),
            "agent": self.agent.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "curriculum": self.curriculum.state_dict(),
            "env": self.env.state_dict(),
            "next_obs": self.next_obs,
            "torch_rng": self.torch_gen.get_state(),
            "np_rng": self.np_rng.bit_generator.state,
            "update_index": self.update_index,
            "global_step": self.global_step,
            "wall_s": self.wall_s,
        }
        if self.cfg.recurrent:
            state["recurrent_state"] = {"h": self.h.clone(), "starts": self.starts.clone(), "prev_act": self.prev_act.clone()}
        return state

    def load_state_dict(self, state: dict) -> None:
        self.agent.load_state_dict(state["agent"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.curriculum.load_state_dict(state["curriculum"])
        obs = self.env.load_state_dict(state["env"])
        self.next_obs = np.asarray(state["next_obs"], dtype=np.float32)
        if not np.array_equal(obs, self.next_obs):
            raise RuntimeError("checkpoint replay did not reproduce the vehicles' state (plant changed?)")
        self.torch_gen.set_state(state["torch_rng"])
        self.np_rng.bit_generator.state = state["np_rng"]
        self.update_index = int(state["update_index"])
        self.global_step = int(state["global_step"])
        self.wall_s = float(state["wall_s"])
        if self.cfg.recurrent:
            rs = state["recurrent_state"]
            self.h, self.starts, self.prev_act = rs["h"].clone(), rs["starts"].clone(), rs["prev_act"].clone()

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        torch.save(self.state_dict(), tmp)
        os.replace(tmp, path)

    @classmethod
    def from_checkpoint(cls, path, total_steps: int | None = None) -> "Trainer":
        state = load_checkpoint(path)
        cfg = PPOConfig.from_dict(state["config"])
        if total_steps is not None:
            cfg.total_steps = int(total_steps)
        trainer = cls(cfg)
        trainer.load_state_dict(state)
        return trainer


def load_checkpoint(path, name: str | None = None) -> dict:
    """A checkpoint's dict; CheckpointError (one line) for any file that is not one."""
    from mapless.training.checkpoint import read_checkpoint

    return read_checkpoint(path, name)


# ---------------------------------------------------------------------------- the run ---
def train(cfg: PPOConfig | None = None, out_dir=None, resume=None, total_steps: int | None = None,
          progress: bool | None = None, log=print, on_update=None, stop_at: int | None = None) -> Trainer:
    """Train (or resume) a run; writes config.json, progress.csv, TensorBoard events and
    checkpoints/{latest,final}.pt under out_dir. Returns the Trainer. `on_update(row)` is called
    after each update's row and checkpoint are written (a Ray Tune trial reports it: training/sweep.py).

    `stop_at` (environment steps): end this session once the run has reached it, with
    checkpoints/latest.pt written, the run's schedule unchanged (its learning rate still anneals
    over total_steps): resuming from it continues exactly as if the run had never stopped."""
    if resume is not None:
        trainer = Trainer.from_checkpoint(resume, total_steps=total_steps)
        cfg = trainer.cfg
    else:
        trainer = Trainer(cfg or PPOConfig())
        cfg = trainer.cfg
    if progress is not None:
        cfg.progress = progress
    out = Path(out_dir) if out_dir is not None else None
    writer = csv_file = csv_writer = None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(json.dumps(asdict(cfg), indent=2) + "\n")
        new = not (out / "progress.csv").exists() or resume is None
        csv_file = open(out / "progress.csv", "w" if new else "a", newline="")
        csv_writer = csv.DictWriter(csv_file, fieldnames=(*LOG_FIELDS, "sim_s"), extrasaction="ignore")
        if new:
            csv_writer.writeheader()
        try:
            from torch.utils.tensorboard import SummaryWriter

            writer = SummaryWriter(str(out / "tb"))
        except Exception as exc:  # tensorboard missing: CSV only
            log(f"tensorboard disabled: {exc}")
    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.num_updates * cfg.batch_size, initial=trainer.global_step, unit="step",
                   unit_scale=True, dynamic_ncols=True, mininterval=2.0)
    try:
        while trainer.update_index < cfg.num_updates and (stop_at is None or trainer.global_step < stop_at):
            row = trainer.update()
            if csv_writer:
                csv_writer.writerow(row)
                csv_file.flush()
            if writer:
                for k, v in row.items():
                    if k not in ("update", "global_step") and v == v:
                        writer.add_scalar(f"train/{k}", v, row["global_step"])
            if bar:
                bar.update(cfg.batch_size)
                bar.set_postfix(ret=f"{row['episode_return']:.2f}", succ=f"{row['success']:.2f}",
                                coll=f"{row['collision']:.3f}", r_c=row["r_c"], sps=f"{row['steps_per_s']:.0f}")
            last = trainer.update_index == cfg.num_updates
            pause = stop_at is not None and trainer.global_step >= stop_at
            if out is not None and (last or pause or trainer.update_index % cfg.checkpoint_every == 0):
                trainer.save(out / "checkpoints" / "latest.pt")
                if last:
                    trainer.save(out / "checkpoints" / "final.pt")
            if on_update is not None:
                on_update(row)
    finally:
        if bar:
            bar.close()
        if writer:
            writer.close()
        if csv_file:
            csv_file.close()
    return trainer
