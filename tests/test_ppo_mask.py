"""PPO leaves out of its policy-gradient loss the steps the navigation flew in the policy's place
(the stack's RECOVER pursuit, training/env.py info["flown"]): their sampled actions carry no
credit, while their rewards and states still train the critic (training/ppo.py ppo_loss)."""
from __future__ import annotations

import copy
import csv

import numpy as np
import pytest

pytest.importorskip("torch")

import torch  # noqa: E402

from mapless.training.ppo import MB_KEYS, PPOConfig, Trainer, make_agent, ppo_loss  # noqa: E402


def _cfg(**kw) -> PPOConfig:
    base = dict(scenario="training", total_steps=2 * 8 * 32, seed=3, num_envs=8, num_steps=32, update_epochs=2,
                num_minibatches=4, hidden=16, layers=2, progress=False, ent_coef=0.01)
    base.update(kw)
    return PPOConfig(**base)


def _batch(agent, n: int = 64, seed: int = 0) -> dict:
    """A minibatch as a rollout stores it: observations, sampled actions and their log-probabilities
    under an older policy (so the ratios are not all 1), advantages, returns and values."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, 15, generator=g)
    with torch.no_grad():
        old = agent.dist(obs)
        act = old.mean + 0.3 + old.stddev * torch.randn(n, 2, generator=g)
        logp = old.log_prob(act).sum(-1) + 0.2 * torch.randn(n, generator=g)
    return {"obs": obs, "act": act, "logp": logp, "adv": torch.randn(n, generator=g), "ret": torch.randn(n, generator=g),
            "val": torch.randn(n, generator=g), "policy": torch.ones(n, dtype=torch.bool)}


def _loss(cfg, agent, mb):
    agent.zero_grad()
    loss, stats = ppo_loss(cfg, agent.actor(mb["obs"]), agent.log_std, agent.value(mb["obs"]), mb)
    loss.backward()
    return loss.detach(), stats, [torch.zeros_like(p) if p.grad is None else p.grad.clone() for p in agent.parameters()]


@pytest.mark.parametrize("clip_vloss", [False, True])
def test_masked_steps_leave_the_loss_as_without_them(clip_vloss):
    cfg = _cfg(clip_vloss=clip_vloss)
    with torch.random.fork_rng():
        torch.manual_seed(0)
        agent = make_agent(cfg)
    mb = _batch(agent)
    flown = torch.zeros(64, dtype=torch.bool)
    flown[torch.randperm(64, generator=torch.Generator().manual_seed(1))[:20]] = True
    mb["policy"] = ~flown
    garbage = dict(mb, act=mb["act"].clone(), logp=mb["logp"].clone(), adv=mb["adv"].clone())
    garbage["act"][flown] = 1e3 * torch.randn(20, 2)
    garbage["logp"][flown] = -1e6
    garbage["adv"][flown] = 1e4  # would dominate the advantage normalisation
    loss, stats, grads = _loss(cfg, agent, garbage)

    # the policy-gradient terms of the kept steps alone, the value loss of every step
    kept = {k: v[~flown] for k, v in mb.items()}
    _, pg_stats, _ = _loss(cfg, agent, kept)
    _, v_stats, _ = _loss(cfg, agent, dict(mb, policy=torch.ones(64, dtype=torch.bool)))
    assert stats["policy_steps"] == 44
    for k in ("pg_loss", "entropy", "approx_kl"):
        assert torch.equal(stats[k], pg_stats[k]), k
    assert stats["clipfrac"] == pg_stats["clipfrac"]
    assert torch.equal(stats["v_loss"], v_stats["v_loss"])
    want = pg_stats["pg_loss"] - cfg.ent_coef * pg_stats["entropy"] + cfg.vf_coef * v_stats["v_loss"]
    torch.testing.assert_close(loss, want.detach(), rtol=0, atol=0)
    assert stats["approx_kl"] > 0 and 0 < stats["clipfrac"] < 1  # the surrogate was really clipped somewhere

    # other garbage in the flown steps: bit for bit the same loss and gradients
    other = dict(garbage, act=garbage["act"].clone(), logp=garbage["logp"].clone(), adv=garbage["adv"].clone())
    other["act"][flown], other["logp"][flown], other["adv"][flown] = -7.0, 3.0, -2.0
    loss2, _, grads2 = _loss(cfg, agent, other)
    assert torch.equal(loss, loss2) and all(torch.equal(a, b) for a, b in zip(grads, grads2))

    # without the mask the garbage is in the loss
    unmasked, _, _ = _loss(cfg, agent, dict(garbage, policy=torch.ones(64, dtype=torch.bool)))
    assert not torch.isclose(unmasked, loss)


def test_a_minibatch_the_navigation_flew_entirely_trains_only_the_critic():
    cfg = _cfg()
    agent = make_agent(cfg)
    mb = dict(_batch(agent, 16), policy=torch.zeros(16, dtype=torch.bool))
    loss, stats, grads = _loss(cfg, agent, mb)
    assert stats["policy_steps"] == 0 and float(stats["pg_loss"]) == 0.0 and np.isnan(stats["clipfrac"])
    named = dict(zip([n for n, _ in agent.named_parameters()], grads))
    assert all(not g.any() for n, g in named.items() if n.startswith("actor") or n == "log_std")  # no gradient at all
    assert any(g.any() for n, g in named.items() if n.startswith("critic"))
    torch.testing.assert_close(loss, cfg.vf_coef * stats["v_loss"].detach())


def test_learn_ignores_the_sampled_actions_of_the_steps_the_stack_flew():
    """A real rollout through the navigation stack: the env flags the steps RECOVER flew, and
    an update is the same whatever actions those steps hold."""
    t = Trainer(_cfg(route={"behaviour.stall_s": 2.0}, navigation="stack", random_current=0.5))
    batch, _, _ = t.rollout()
    flown = ~batch["policy"]
    assert 0 < int(flown.sum()) < len(flown)
    assert set(MB_KEYS) <= set(batch)
    start = (copy.deepcopy(t.agent.state_dict()), copy.deepcopy(t.optimizer.state_dict()), t.np_rng.bit_generator.state)

    def learn(acts) -> tuple[dict, dict]:
        t.agent.load_state_dict(start[0])
        t.optimizer.load_state_dict(start[1])
        t.np_rng.bit_generator.state = start[2]
        b = dict(batch, act=batch["act"].clone())
        b["act"][flown] = acts
        row = t.learn(b)
        return copy.deepcopy(t.agent.state_dict()), row

    a, row_a = learn(torch.full((int(flown.sum()), 2), 50.0))
    b, row_b = learn(torch.full((int(flown.sum()), 2), -50.0))
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert row_a == row_b
    assert row_a["masked_share"] == pytest.approx(float(flown.float().mean()))
    # the same garbage on steps the policy flew changes the update: the comparison can fail
    b_kept = dict(batch, act=batch["act"].clone())
    b_kept["act"][~flown] = 50.0
    t.agent.load_state_dict(start[0])
    t.optimizer.load_state_dict(start[1])
    t.np_rng.bit_generator.state = start[2]
    t.learn(b_kept)
    assert not all(torch.equal(a[k], t.agent.state_dict()[k]) for k in a)


def test_a_nav_stack_run_logs_the_share_of_masked_steps(tmp_path):
    from mapless.cli import main

    out = tmp_path / "run"
    assert main(["train", "--nav", "stack", "--scenario", "training", "--steps", "512", "--seed", "3", "--envs", "8",
                 "--rollout", "32", "--minibatches", "4", "--epochs", "1", "--random-current", "0.5",
                 "--no-progress", "--out", str(out)]) == 0
    rows = list(csv.DictReader(open(out / "progress.csv")))
    shares = [float(r["masked_share"]) for r in rows]
    assert len(shares) == 2 and all(0.0 <= s < 1.0 for s in shares)
    # the stack's RECOVER takes over after stall_s = 20 s without progress: from the second
    # update (16 s of flight each) on, some steps of a fresh policy are the stack's
    assert shares[1] > 0.0, shares
