"""A run resumed from its checkpoint is bit-identical to the run done in one go: N updates
straight against N/2, a checkpoint, and N/2 more in a new process's worth of objects (networks,
optimiser, curriculum, the env's episodes and random streams, the logged rows)."""
from __future__ import annotations

import csv

import pytest

pytest.importorskip("torch")

import torch  # noqa: E402

from mapless.training.ppo import PPOConfig, train  # noqa: E402

# the columns that measure the machine, not the run
_CLOCKS = {"wall_s", "steps_per_s", "rollout_s", "update_s", "sim_s"}

RUNS = {
    # every randomisation on, the optional inputs, a world pool, model3's curriculum ratchet
    "randomised": dict(random_current=0.75, current_variation=0.3, random_sonar_noise=0.2, random_sonar_dropout=0.1,
                       random_ins_noise=1.0, wall_starts=0.5, inputs="current_estimate,prev_action", worlds="bars,rocks",
                       world_pool=3, curriculum="model3"),
    "recurrent": dict(recurrent="gru", gru_hidden=8, prev_action=True, random_current=0.5, curriculum="model4",
                      model4_decay_steps=1000),
    "route": dict(route={}, random_current=0.5, wall_starts=0.5),
    "stack": dict(route={}, navigation="stack", random_current=0.5),
}


def _cfg(**kw) -> PPOConfig:
    base = dict(scenario="training", total_steps=4 * 8 * 32, seed=3, num_envs=8, num_steps=32, update_epochs=2,
                num_minibatches=4, hidden=16, layers=2, progress=False, checkpoint_every=2)
    base.update(kw)
    return PPOConfig(**base)


def _rows(path) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in _CLOCKS} for r in csv.DictReader(open(path))]


@pytest.mark.parametrize("name", list(RUNS))
def test_resume_is_bit_identical_to_one_run(tmp_path, name):
    kw = RUNS[name]
    straight = train(_cfg(**kw), out_dir=tmp_path / "straight", log=lambda *a: None)
    half = train(_cfg(**kw, checkpoint_every=50), out_dir=tmp_path / "split", log=lambda *a: None, stop_at=2 * 8 * 32)
    assert half.update_index == 2 and not (tmp_path / "split" / "checkpoints" / "final.pt").exists()
    resumed = train(out_dir=tmp_path / "split", resume=tmp_path / "split" / "checkpoints" / "latest.pt",
                    log=lambda *a: None)
    assert resumed.update_index == straight.update_index == 4
    for (k, a), (_, b) in zip(straight.agent.state_dict().items(), resumed.agent.state_dict().items()):
        assert torch.equal(a, b), k  # weights, log-std and the observation normalisation
    sa, sb = straight.optimizer.state_dict()["state"], resumed.optimizer.state_dict()["state"]
    assert all(torch.equal(sa[i][k], sb[i][k]) for i in sa for k in sa[i])  # Adam's moments and step counts
    assert straight.curriculum.state_dict() == resumed.curriculum.state_dict()
    assert straight.torch_gen.get_state().equal(resumed.torch_gen.get_state())
    assert straight.np_rng.bit_generator.state == resumed.np_rng.bit_generator.state
    assert [g.bit_generator.state for g in straight.env.rngs] == [g.bit_generator.state for g in resumed.env.rngs]
    assert (straight.next_obs == resumed.next_obs).all()
    # the logged returns, successes, losses, r_c: every row alike, to the last digit
    rows_a, rows_b = _rows(tmp_path / "straight" / "progress.csv"), _rows(tmp_path / "split" / "progress.csv")
    assert len(rows_a) == 4 and rows_a == rows_b
    assert any(r["episodes"] != "0" for r in rows_a)  # episodes ended, so the returns were compared


def test_train_cli_stop_at_then_resume_is_the_uninterrupted_run(tmp_path):
    from mapless.cli import main

    common = ["--scenario", "training", "--steps", "512", "--seed", "5", "--envs", "4", "--rollout", "32",
              "--minibatches", "4", "--epochs", "1", "--random-current", "0.75", "--wall-starts", "0.5",
              "--random-sonar-dropout", "0.1", "--inputs", "prev_action", "--no-progress"]
    assert main(["train", *common, "--out", str(tmp_path / "a")]) == 0
    assert main(["train", *common, "--stop-at", "256", "--out", str(tmp_path / "b")]) == 0
    assert len(_rows(tmp_path / "b" / "progress.csv")) == 2
    assert main(["train", "--resume", str(tmp_path / "b" / "checkpoints" / "latest.pt"), "--out", str(tmp_path / "b"),
                 "--no-progress"]) == 0
    assert _rows(tmp_path / "a" / "progress.csv") == _rows(tmp_path / "b" / "progress.csv")
    a = torch.load(tmp_path / "a" / "checkpoints" / "final.pt", weights_only=False)["agent"]
    b = torch.load(tmp_path / "b" / "checkpoints" / "final.pt", weights_only=False)["agent"]
    assert all(torch.equal(a[k], b[k]) for k in a)
