"""Recurrent PPO (GRU, issue #7): the state is zeroed at episode starts, minibatches are whole
vehicles' sequences re-run from the states stored at the rollout's start, resume, and the ONNX
export with the state as input and output (onnxruntime == PyTorch over 100 steps, the controller
carries it), evaluation carrying one state per vehicle."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("gymnasium")
onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")

import torch  # noqa: E402

from mapless.controller import contract  # noqa: E402
from mapless.plant.scenario import parse_scenario  # noqa: E402
from mapless.training.evaluate import evaluate  # noqa: E402
from mapless.controller.policy import load_policy  # noqa: E402
from mapless.training.export import RecurrentDeterministicPolicy, export_onnx, load_agent, torch_policy  # noqa: E402
from mapless.training.ppo import Agent, PPOConfig, RecurrentAgent, Trainer, make_agent  # noqa: E402

DEFAULT_POLICY = Path(__file__).resolve().parents[1] / "controller" / "policies" / "default.onnx"


def far_target(max_steps: int = 5):
    """Open water, walls off, a target 49 m away: every episode is exactly `max_steps` steps (truncated)."""
    return parse_scenario({
        "format": 1, "name": "far-target", "world": {"north": 80.0, "east": 80.0, "walls": False},
        "start": {"north": 40.0, "east": 40.0, "heading_deg": 0.0},
        "targets": {"points": [[75.0, 75.0]], "radius": 3.0, "min_clearance": 0.0},
        "episode": {"max_steps_per_target": max_steps}, "obstacles": [],
    }, "far-target")


def _cfg(**kw):
    base = dict(scenario=far_target(), curriculum="model2", total_steps=10_000, seed=5, num_envs=4, num_steps=12,
                update_epochs=1, num_minibatches=2, hidden=16, layers=2, recurrent="gru", gru_hidden=8, progress=False)
    base.update(kw)
    return PPOConfig(**base)


def _trainer(**kw) -> Trainer:
    """A recurrent trainer whose actor output is scaled up, so that the memory visibly moves the actions."""
    t = Trainer(_cfg(**kw))
    with torch.no_grad():
        t.agent.actor[-1].weight.mul_(100.0)
    return t


def _logp(agent, mean, act):
    return torch.distributions.Normal(mean, agent.log_std.exp().expand_as(mean)).log_prob(act).sum(-1)


def _params(t: Trainer):
    return torch.cat([p.detach().flatten() for p in t.agent.parameters()])


# ----------------------------------------------------------------------- config ---
def test_config_defaults_stay_the_mlp_and_old_configs_load():
    assert PPOConfig().recurrent == "" and isinstance(make_agent(PPOConfig(hidden=8)), Agent)
    if DEFAULT_POLICY.exists():  # the shipped policy's training config (written before this option existed)
        meta = {p.key: p.value for p in onnx.load(str(DEFAULT_POLICY)).metadata_props}
        old = json.loads(meta["mapless.config"])
        assert "recurrent" not in old
        cfg = PPOConfig.from_dict(old)
        assert cfg.recurrent == "" and not cfg.prev_action and cfg.hidden == old["hidden"]
        cfg.check()
    with pytest.raises(ValueError):
        _cfg(num_envs=6, num_minibatches=4).check()  # a minibatch must be whole vehicles
    with pytest.raises(ValueError):
        PPOConfig(prev_action=True).check()
    with pytest.raises(ValueError):
        PPOConfig(recurrent="lstm").check()


# ---------------------------------------------------------------------- rollout ---
def test_rollout_zeroes_the_state_at_episode_starts():
    t = _trainer()
    T, N = t.cfg.num_steps, t.cfg.num_envs
    t.rollout()
    h_end = t.h.clone()
    batch, _, _ = t.rollout()  # steps 12..23: episodes of 5 steps begin at global steps 15 and 20
    starts = batch["starts"].reshape(T, N)
    expect = torch.zeros(T, N)
    expect[[3, 8]] = 1.0
    assert torch.equal(starts, expect)
    assert torch.equal(batch["h0"], h_end) and h_end.abs().max() > 0  # the state carried over from the last rollout
    agent = t.agent
    obs = batch["obs"].reshape(T, N, -1)
    act = batch["act"].reshape(T, N, -1)
    logp = batch["logp"].reshape(T, N)
    with torch.no_grad():
        # from an episode start on, the actions depend on that episode alone: any state before it is wiped
        garbage = torch.randn(N, agent.hidden_size) * 3
        for h in (torch.zeros(N, agent.hidden_size), garbage):
            feat, _ = agent.unroll(obs[8:], h, starts[8:])
            np.testing.assert_allclose(_logp(agent, agent.actor(feat), act[8:]), logp[8:], rtol=0, atol=1e-5)
        # ... while inside an episode they depend on the state carried in (the control: the memory matters)
        feat, _ = agent.unroll(obs[4:8], torch.zeros(N, agent.hidden_size), torch.zeros(4, N))
        assert (_logp(agent, agent.actor(feat), act[4:8]) - logp[4:8]).abs().max() > 1e-3
        # the value paid to the critic is computed along the same state
        feat, _ = agent.unroll(obs, batch["h0"], starts)
        np.testing.assert_allclose(agent.value(feat), batch["val"].reshape(T, N), rtol=0, atol=1e-5)


def test_prev_action_is_the_applied_action_and_zero_at_episode_starts():
    t = _trainer(prev_action=True)
    T, N = t.cfg.num_steps, t.cfg.num_envs
    batch, _, _ = t.rollout()
    prev = batch["prev_act"].reshape(T, N, 2)
    applied = torch.clamp(batch["act"].reshape(T, N, 2), torch.as_tensor(contract.ACTION_LOW),
                          torch.as_tensor(contract.ACTION_HIGH))
    starts = batch["starts"].reshape(T, N)
    assert torch.equal(starts[0], torch.ones(N)) and torch.equal(starts[5], torch.ones(N))  # steps 0 and 5 begin episodes
    for k in range(T):
        if starts[k].any():
            assert torch.equal(prev[k], torch.zeros(N, 2))
        else:
            assert torch.equal(prev[k], applied[k - 1])
    assert torch.equal(t.prev_act, applied[-1])  # carried into the next rollout (step 12 is inside an episode)


# ------------------------------------------------------------------ minibatches ---
@pytest.mark.parametrize("prev_action", [False, True])
def test_minibatches_are_whole_sequences_rerun_from_the_stored_states(prev_action):
    t = _trainer(num_envs=8, num_minibatches=4, prev_action=prev_action)
    T, N = t.cfg.num_steps, t.cfg.num_envs
    t.rollout()
    batch, _, _ = t.rollout()
    mbs = list(t.minibatches())
    assert len(mbs) == 4
    envs_seen = sorted(int(e) for _, envs in mbs for e in envs)
    assert envs_seen == list(range(N))  # every vehicle once per epoch
    for mb, envs in mbs:
        assert len(envs) == 2
        # all T steps of each of its vehicles, time-major: index k * B + j is step k of vehicle envs[j]
        assert mb.tolist() == [k * N + int(e) for k in range(T) for e in envs]
        with torch.no_grad():
            mean, value = t.forward(batch, mb, envs)
            np.testing.assert_allclose(_logp(t.agent, mean, batch["act"][mb]), batch["logp"][mb], rtol=0, atol=1e-5)
            np.testing.assert_allclose(value, batch["val"][mb], rtol=0, atol=1e-5)
            # the stored initial states are what makes them equal
            zeroed = dict(batch, h0=torch.zeros_like(batch["h0"]))
            mean0, _ = t.forward(zeroed, mb, envs)
            assert (_logp(t.agent, mean0, batch["act"][mb]) - batch["logp"][mb]).abs().max() > 1e-3
    other = [e.tolist() for _, e in t.minibatches()]
    assert other != [e.tolist() for _, e in mbs]  # vehicles are shuffled between epochs
    row = t.learn(batch)
    assert np.isfinite(row["policy_loss"]) and np.isfinite(row["value_loss"])


# ---------------------------------------------------------------------- resume ---
def test_resume_gives_the_same_next_update(tmp_path):
    cfg = _cfg(scenario="training", num_envs=4, num_steps=16, update_epochs=2, prev_action=True)
    straight = Trainer(cfg)
    for _ in range(3):
        straight.update()
    first = Trainer(cfg)
    first.update()
    first.update()
    first.save(tmp_path / "ckpt.pt")
    resumed = Trainer.from_checkpoint(tmp_path / "ckpt.pt")
    assert resumed.cfg.recurrent == "gru" and resumed.cfg.prev_action and resumed.cfg.gru_hidden == 8
    assert torch.equal(resumed.h, first.h) and torch.equal(resumed.prev_act, first.prev_act)
    resumed.update()
    assert torch.equal(_params(straight), _params(resumed))
    assert torch.equal(straight.h, resumed.h) and torch.equal(straight.starts, resumed.starts)


# ----------------------------------------------------------------------- export ---
@pytest.fixture(scope="module", params=[False, True], ids=["gru", "gru-prev-action"])
def recurrent_checkpoint(request, tmp_path_factory):
    """The suggested architecture (512 encoder, GRU 256, 2 x 512 heads), non-trivial normalisation,
    an actor reaching beyond the action ranges (the clipping inside the graph matters)."""
    cfg = PPOConfig(scenario="training", num_envs=2, num_steps=8, num_minibatches=2, progress=False, recurrent="gru",
                    prev_action=request.param)
    t = Trainer(cfg)
    rng = np.random.default_rng(1)
    t.agent.obs_rms.update(_observations(rng, 5000) * rng.uniform(0.5, 2.0, contract.OBS_DIM))
    with torch.no_grad():
        t.agent.actor[-1].weight.mul_(300.0)
        t.agent.actor[-1].bias.copy_(torch.tensor([0.4, -0.1]))
        t.agent.encoder[0].weight.mul_(5.0)  # features of a trained net's size (the init keeps them small)
        for p in t.agent.gru.parameters():
            p.mul_(1.5)
    path = tmp_path_factory.mktemp("ckpt") / "latest.pt"
    t.save(path)
    return path


def _observations(rng, n):
    obs = np.empty((n, contract.OBS_DIM), dtype=np.float32)
    obs[:, :10] = rng.uniform(0, 20, (n, 10))
    obs[:, 10:12] = rng.uniform(-60, 60, (n, 2))
    obs[:, 12] = rng.uniform(-0.5, 2.5, n)
    obs[:, 13] = rng.uniform(-1, 1, n)
    obs[:, 14] = rng.uniform(-1.5, 1.5, n)
    return obs


def test_export_interface_and_metadata(recurrent_checkpoint, tmp_path):
    out = export_onnx(recurrent_checkpoint, tmp_path / "policy.onnx")
    prev = torch_policy(recurrent_checkpoint).prev_action
    model = onnx.load(str(out))
    onnx.checker.check_model(model)
    meta = {p.key: p.value for p in model.metadata_props}
    for k, v in contract.ONNX_METADATA.items():
        assert meta[k] == v
    assert meta["mapless.recurrent"] == "gru" and meta["mapless.recurrent_hidden"] == "256"
    assert meta["mapless.prev_action"] == ("1" if prev else "0")
    assert json.loads(meta["mapless.config"])["recurrent"] == "gru"
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    ins = [(i.name, i.shape, i.type) for i in sess.get_inputs()]
    outs = [(o.name, o.shape, o.type) for o in sess.get_outputs()]
    want_in = [("observation", ["batch", 15]), ("h_in", ["batch", 256])]
    want_out = [("action", ["batch", 2]), ("h_out", ["batch", 256])]
    if prev:
        want_in.append(("prev_action_in", ["batch", 2]))
        want_out.append(("prev_action_out", ["batch", 2]))
    assert ins == [(n, s, "tensor(float)") for n, s in want_in]
    assert outs == [(n, s, "tensor(float)") for n, s in want_out]
    assert meta["mapless.recurrent_state"] == ",".join(f"{i}->{o}" for (i, _), (o, _) in zip(want_in[1:], want_out[1:]))


@pytest.mark.parametrize("batch", [1, 5])
def test_export_equals_pytorch_over_100_steps(recurrent_checkpoint, tmp_path, batch):
    out = export_onnx(recurrent_checkpoint, tmp_path / "policy.onnx")
    module = torch_policy(recurrent_checkpoint)
    assert isinstance(module, RecurrentDeterministicPolicy)
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    names = [i for i, _, _ in module.state_names()]
    rng = np.random.default_rng(batch)
    obs_seq = _observations(rng, 100 * batch).reshape(100, batch, -1)
    state = {i: np.zeros((batch, w), dtype=np.float32) for i, _, w in module.state_names()}
    tstate = [torch.zeros(batch, w) for _, _, w in module.state_names()]
    actions, h_seq = [], []
    for obs in obs_seq:
        res = sess.run(None, {"observation": obs, **state})
        with torch.no_grad():
            tres = module(torch.as_tensor(obs), *tstate)
        for a, b in zip(res, tres):
            np.testing.assert_allclose(a, b.numpy(), rtol=0, atol=1e-5)
        state = dict(zip(names, res[1:]))
        tstate = list(tres[1:])
        actions.append(res[0])
        h_seq.append(res[1])
    actions, h_seq = np.array(actions), np.array(h_seq)
    assert np.abs(h_seq[-1]).max() > 0.1 and np.abs(np.diff(h_seq, axis=0)).max() > 0.01  # the state moves
    assert actions.min(axis=(0, 1))[0] >= -0.2 and actions.max() <= 1.0 and np.abs(actions[..., 1]).max() <= 1.0
    assert (actions[..., 0] == 1.0).any() or (actions[..., 0] == np.float32(-0.2)).any()  # the clip was exercised

    # the exported step is the training network: the agent's own unroll over the sequence
    train_agent, _ = load_agent(recurrent_checkpoint)
    T = len(obs_seq)
    starts = torch.zeros(T, batch)
    prev = None
    if train_agent.prev_action:
        applied = torch.as_tensor(actions)
        prev = torch.cat([torch.zeros(1, batch, 2), applied[:-1]])
    with torch.no_grad():
        a_train, _ = train_agent.deterministic_action(torch.as_tensor(obs_seq), torch.zeros(batch, 256), starts, prev)
    np.testing.assert_allclose(a_train.numpy(), actions, rtol=0, atol=1e-5)


def test_controller_loads_the_export_and_carries_the_state(recurrent_checkpoint, tmp_path):
    from mapless.controller.policy import load_policy

    out = export_onnx(recurrent_checkpoint, tmp_path / "policy.onnx")
    policy = load_policy(out)
    module = torch_policy(recurrent_checkpoint)
    assert policy.recurrent and [(i, o) for i, o, _ in policy.state_pairs] == [(i, o) for i, o, _ in module.state_names()]
    obs_seq = _observations(np.random.default_rng(7), 30)
    tstate = [torch.zeros(1, w) for _, _, w in module.state_names()]
    first = None
    for k, obs in enumerate(obs_seq):
        a = policy.act(obs)
        with torch.no_grad():
            tres = module(torch.as_tensor(obs[None]), *tstate)
        tstate = list(tres[1:])
        np.testing.assert_allclose(a, tres[0][0].numpy(), rtol=0, atol=1e-5)
        first = a if k == 0 else first
    policy.reset_state()  # a mission start: the same first action again
    np.testing.assert_allclose(policy.act(obs_seq[0]), first, rtol=0, atol=1e-6)


# ------------------------------------------------------------------- evaluation ---
def test_evaluate_resets_each_vehicles_state_at_episode_start():
    class Recorder:
        def __init__(self):
            self.calls, self.steps = [], 0

        def __call__(self, obs):
            self.steps += 1
            return np.zeros((len(obs), 2), dtype=np.float32)

        def reset_state(self, index=None):
            self.calls.append((self.steps, None if index is None else list(index)))

    rec = Recorder()
    res = evaluate(rec, far_target(max_steps=5), episodes=6, num_envs=3, seed=1)
    assert res["episodes"] == 6
    assert rec.calls == [(0, None), (5, [0, 1, 2]), (10, [0, 1, 2])]


def test_onnx_policy_keeps_one_state_per_vehicle(recurrent_checkpoint, tmp_path):
    out = export_onnx(recurrent_checkpoint, tmp_path / "policy.onnx")
    policy = load_policy(out)
    assert policy.recurrent
    obs = _observations(np.random.default_rng(3), 3)
    fresh = policy(obs)
    again = policy(obs)
    assert np.abs(again - fresh).max() > 1e-4  # the state moved the actions
    policy.reset_state([1])
    assert np.all(policy.state["h_in"][1] == 0) and np.abs(policy.state["h_in"][[0, 2]]).max() > 0
    third = policy(obs)
    np.testing.assert_allclose(third[1], fresh[1], rtol=0, atol=1e-6)  # vehicle 1 starts afresh
    assert np.abs(third[[0, 2]] - fresh[[0, 2]]).max() > 1e-4
    res = evaluate(policy, far_target(max_steps=4), episodes=4, num_envs=2, seed=2)
    assert res["episodes"] == 4 and res["timeout"] == 1.0


# -------------------------------------------------------------------------- CLI ---
def test_train_export_resume_cli(tmp_path):
    import csv

    from mapless.cli import main

    out = tmp_path / "run"
    args = ["train", "--recurrent", "gru", "--gru-hidden", "8", "--prev-action", "--scenario", "training",
            "--steps", "256", "--seed", "4", "--out", str(out), "--envs", "4", "--rollout", "32", "--minibatches", "2",
            "--epochs", "1", "--no-progress"]
    assert main(args) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["recurrent"] == "gru" and cfg["gru_hidden"] == 8 and cfg["prev_action"] is True
    assert main(["export", str(out), "--out", str(tmp_path / "p.onnx")]) == 0
    sess = ort.InferenceSession(str(tmp_path / "p.onnx"), providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == ["observation", "h_in", "prev_action_in"]
    assert main(["train", "--resume", str(out / "checkpoints" / "final.pt"), "--steps", "384", "--out", str(out),
                 "--no-progress"]) == 0
    assert [r["global_step"] for r in csv.DictReader(open(out / "progress.csv"))] == ["128", "256", "384"]
    # refused with one line
    bad = ["train", "--scenario", "training", "--steps", "256", "--no-progress"]
    assert main([*bad, "--prev-action", "--out", str(tmp_path / "a")]) == 2
    assert main([*bad, "--gru-hidden", "8", "--out", str(tmp_path / "b")]) == 2
    assert main([*bad, "--recurrent", "gru", "--envs", "6", "--minibatches", "4", "--out", str(tmp_path / "c")]) == 2
    mlp = tmp_path / "mlp"
    assert main([*bad, "--envs", "4", "--rollout", "32", "--minibatches", "2", "--epochs", "1", "--out", str(mlp)]) == 0
    assert main([*bad, "--recurrent", "gru", "--envs", "4", "--rollout", "32", "--minibatches", "2",
                 "--init-from", str(mlp / "checkpoints" / "final.pt"), "--out", str(tmp_path / "d")]) == 2


def test_recurrent_agent_is_a_gru_with_heads():
    agent = make_agent(PPOConfig(recurrent="gru"))
    assert isinstance(agent, RecurrentAgent)
    assert agent.encoder[0].in_features == 15 and agent.encoder[0].out_features == 512
    assert agent.gru.input_size == 512 and agent.gru.hidden_size == 256
    widths = [m.out_features for m in agent.actor if isinstance(m, torch.nn.Linear)]
    assert widths == [512, 512, 2] and agent.actor[0].in_features == 256
    assert [m.out_features for m in agent.critic if isinstance(m, torch.nn.Linear)] == [512, 512, 1]
    assert make_agent(PPOConfig(recurrent="gru", prev_action=True)).encoder[0].in_features == 17


# --------------------------------------------------------------------- learning ---
class _StatefulTorch:
    """A trainer's recurrent agent as an `evaluate` policy: one state per vehicle, reset_state(index)."""

    def __init__(self, agent):
        self.agent, self.h = agent, None

    def reset_state(self, index=None):
        if index is None or self.h is None:
            self.h = None
        else:
            self.h[index] = 0.0

    def __call__(self, obs):
        obs = torch.as_tensor(obs)
        if self.h is None:
            self.h = self.agent.initial_state(len(obs))
        with torch.no_grad():
            a, self.h = self.agent.deterministic_action(obs[None], self.h, torch.zeros(1, len(obs)))
        return a[0].numpy()


@pytest.mark.slow
def test_recurrent_ppo_learns_obstacle_free_reach():
    """A small GRU policy learns to reach random targets in open water (20-40 s on a loaded 2-core
    machine; seeds 3-7 all reached >= 0.97 success)."""
    scn = parse_scenario({
        "format": 1, "name": "open-water", "world": {"north": 80.0, "east": 80.0, "walls": False},
        "start": {"north": 40.0, "east": 40.0, "heading_deg": 0.0},
        "targets": {"random": 1, "radius": 3.0, "min_clearance": 0.0},
        "episode": {"max_steps_per_target": 120}, "obstacles": [],
    }, "open-water")
    cfg = PPOConfig(scenario=scn, curriculum="model2", total_steps=100_000, seed=3, num_envs=32, num_steps=64,
                    update_epochs=4, num_minibatches=8, hidden=64, layers=2, learning_rate=1e-3, progress=False,
                    recurrent="gru", gru_hidden=32)
    t = Trainer(cfg)
    before = evaluate(_StatefulTorch(t.agent), scn, episodes=64, num_envs=32, seed=11)
    returns = []
    while t.update_index < cfg.num_updates:
        returns.append(t.update()["episode_return"])
    after = evaluate(_StatefulTorch(t.agent), scn, episodes=64, num_envs=32, seed=11)
    assert before["success"] < 0.3
    assert after["success"] >= 0.7, after
    early, late = np.nanmean(returns[:8]), np.nanmean(returns[-8:])
    assert late > early + 0.3
