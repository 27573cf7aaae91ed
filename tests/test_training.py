"""Training: Eq. (14), the Table 1 curricula, GAE, the environments, PPO (learning, seeds, resume)."""
from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("gymnasium")

import torch  # noqa: E402

from mapless.controller import contract  # noqa: E402
from mapless.plant.scenario import load_scenario, parse_scenario  # noqa: E402
from mapless.training.env import AUVEnv, VectorAUVEnv  # noqa: E402
from mapless.training.evaluate import evaluate  # noqa: E402
from mapless.training.ppo import PPOConfig, Trainer, compute_gae  # noqa: E402
from mapless.training.reward import Curriculum, RewardScale, cos_heading_to_target, step_reward  # noqa: E402

S = RewardScale()


def open_water(max_steps=120, targets=None, radius=3.0, world=80.0, heading=0.0, obstacles=()):
    t = {"radius": radius, "min_clearance": 0.0}
    if targets is None:
        t["random"] = 1
    else:
        t["points"] = [list(p) for p in targets]
    return parse_scenario({
        "format": 1, "name": "open-water", "world": {"north": world, "east": world, "walls": False},
        "start": {"north": world / 2, "east": world / 2, "heading_deg": heading}, "targets": t,
        "episode": {"max_steps_per_target": max_steps}, "obstacles": list(obstacles),
    }, "open-water")


# ------------------------------------------------------------------------- Eq. (14) ---
def test_reward_eq14_hand_made_steps():
    r = step_reward(S, r_c=1.0, u=np.array([2.0, 1.0, 1.0, 0.5, 1.0]), cos_phi=np.array([1.0, 0.0, -1.0, 1.0, 1.0]),
                    arrived=np.array([False, False, False, True, True]),
                    collided=np.array([False, False, False, False, True]))
    assert r[0] == pytest.approx(1.0 * 0.001 * 2.0 * 1.0 - 0.0005)  # r_c u cos(phi) + r_d, heading at the target
    assert r[1] == pytest.approx(-0.0005)  # broadside: only r_d
    assert r[2] == pytest.approx(-0.001 - 0.0005)  # heading away
    assert r[3] == 1.0  # arrival: r_a alone
    assert r[4] == -1.0  # collision wins over a simultaneous arrival
    assert step_reward(S, 0.0, 2.0, 1.0, False, False) == pytest.approx(-0.0005)  # model 1: no shaping
    assert step_reward(S, 0.5, 2.0, 1.0, False, False) == pytest.approx(0.5 * 0.002 - 0.0005)


def test_cos_phi_geometry():
    # psi clockwise from north: heading east (pi/2) with the target due east -> cos 1; due north -> 0
    assert cos_heading_to_target(0, 0, math.pi / 2, 0, 10) == pytest.approx(1.0)
    assert cos_heading_to_target(0, 0, math.pi / 2, 10, 0) == pytest.approx(0.0, abs=1e-12)
    assert cos_heading_to_target(0, 0, 0.0, -5, 0) == pytest.approx(-1.0)
    assert cos_heading_to_target(0, 0, 0.0, 3, 3) == pytest.approx(math.sqrt(0.5))


def test_scale_makes_table1_thresholds_meaningful():
    # shaping over a whole episode stays below the gap between the thresholds and r_a:
    # at most 500 steps at 2 m/s straight at the target
    assert 500 * S.k_c * 2.0 * 1.0 <= 1.0 and S.r_a == 1 and S.r_b == -1
    # a time-out without progress is below 0, an arrival after 150 steps above 0.6 even with r_c = 0
    assert 500 * S.r_d < 0 and S.r_a + 150 * S.r_d > 0.6


def test_env_pays_eq14_arrival_and_collision():
    # target 6 m dead ahead: arrival within a few steps, r_a on that step only
    env = VectorAUVEnv(open_water(targets=[(46.0, 40.0)]), 1, seed=0, autoreset=False)
    env.reset()
    rewards = []
    for _ in range(20):
        _, r, term, trunc, info = env.step(np.array([[1.0, 0.0]]))
        rewards.append(float(r[0]))
        if term[0]:
            break
    assert term[0] and info["success"][0] and not info["collision"][0]
    assert rewards[-1] == 1.0
    assert all(0 < x < 0.002 for x in rewards[1:-1])  # moving straight at the target: positive shaping
    # a wall of a box 5 m ahead: collision, r_b
    box = {"kind": "box", "center": [46.0, 40.0], "size": [2.0, 30.0]}
    env = VectorAUVEnv(open_water(targets=[(70.0, 10.0)], obstacles=[box]), 1, seed=0, autoreset=False)
    env.reset()
    for _ in range(20):
        _, r, term, trunc, info = env.step(np.array([[1.0, 0.0]]))
        if term[0]:
            break
    assert term[0] and info["collision"][0] and not info["success"][0] and r[0] == -1.0


def test_multi_target_sequence_and_truncation():
    env = VectorAUVEnv(open_water(targets=[(46.0, 40.0), (52.0, 40.0)]), 1, seed=0, autoreset=False)
    obs, _ = env.reset()
    first_target_obs = obs[0, 10]
    paid = []
    for _ in range(40):
        obs, r, term, trunc, info = env.step(np.array([[1.0, 0.0]]))
        paid.append(float(r[0]))
        if term[0]:
            break
    assert paid.count(1.0) == 2 and info["success"][0] and info["targets_reached"][0] == 2
    assert first_target_obs == pytest.approx(6.0, abs=1e-3)
    env = VectorAUVEnv(open_water(targets=[(10.0, 10.0)], max_steps=7), 1, seed=0, autoreset=False)
    env.reset()
    for k in range(7):
        _, _, term, trunc, _ = env.step(np.zeros((1, 2)))
    assert trunc[0] and not term[0]


# ---------------------------------------------------------------- the environments ---
def test_gymnasium_env_checker():
    from gymnasium.utils.env_checker import check_env

    env = AUVEnv("training")
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=5)
    assert obs.shape == (contract.OBS_DIM,) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    obs2, _ = env.reset(seed=5)
    np.testing.assert_array_equal(obs, obs2)


def test_observation_is_the_contract_from_ins():
    env = VectorAUVEnv("training", 3, seed=1)
    obs, _ = env.reset()
    obs, *_ = env.step(np.array([[1.0, 0.3]] * 3))
    out, ix = env._out, env.plant.index
    tgt = np.array([ep.targets[ep.target_index] for ep in env.episodes])
    expect = contract.build_observation(out[:, env.plant.sonar_columns], out[:, ix["ins_north"]], out[:, ix["ins_east"]],
                                        out[:, ix["ins_psi"]], out[:, ix["ins_u"]], out[:, ix["ins_v"]],
                                        out[:, ix["ins_r"]], tgt[:, 0], tgt[:, 1])
    np.testing.assert_allclose(obs, expect, rtol=0, atol=1e-6)


def test_random_current_option():
    env = VectorAUVEnv("training", 64, seed=2, random_current=0.5)
    env.reset()
    cur = np.array([ep.current for ep in env.episodes])
    speed = np.hypot(cur[:, 0], cur[:, 1])
    assert speed.max() <= 0.5 and speed.min() >= 0 and speed.std() > 0.05
    ang = np.arctan2(cur[:, 1], cur[:, 0])
    assert (ang > 0).any() and (ang < 0).any() and np.abs(ang).max() > 2.0  # all directions
    assert np.all(env.inputs[:, 2:4] == cur)  # the current reaches the plant
    env = VectorAUVEnv(load_scenario("training").with_current(-0.25, 0.0), 4, seed=2)
    env.reset()
    assert all(ep.current == (-0.25, 0.0) for ep in env.episodes)


def test_near_wall_targets_option():
    from mapless.plant.scenario import _plant_for
    from mapless.training.env import NEAR_WALL_BAND_M

    scn = load_scenario("training")
    plant = _plant_for(scn)
    lo = scn.target_min_clearance

    def clearances(env):
        env.reset()
        return np.array([plant.point_clearance(0, tuple(ep.targets[0])) for ep in env.episodes])

    near = clearances(VectorAUVEnv("training", 48, seed=5, near_wall_targets=1.0))
    assert near.min() >= lo and near.max() <= lo + NEAR_WALL_BAND_M
    uniform = clearances(VectorAUVEnv("training", 48, seed=5))
    assert uniform.min() >= lo and uniform.max() > lo + NEAR_WALL_BAND_M + 5.0
    half = clearances(VectorAUVEnv("training", 200, seed=6, near_wall_targets=0.5))
    share = np.mean(half <= lo + NEAR_WALL_BAND_M)
    assert 0.45 < share < 0.8  # half drawn near a wall, plus the uniform draws that land there
    with pytest.raises(ValueError, match="near_wall_targets"):
        VectorAUVEnv("training", 2, near_wall_targets=1.5)


def test_vector_env_state_replays_exactly():
    a = VectorAUVEnv("training", 6, seed=3)
    a.reset()
    rng = np.random.default_rng(0)
    for _ in range(60):
        a.step(rng.uniform(-1, 1, (6, 2)))
    state = a.state_dict()
    b = VectorAUVEnv("training", 6, seed=99)
    b.reset()
    obs_b = b.load_state_dict(state)
    np.testing.assert_array_equal(obs_b, a._observe(a._out))
    for _ in range(30):
        act = rng.uniform(-1, 1, (6, 2))
        ra = a.step(act)
        rb = b.step(act)
        for x, y in zip(ra[:4], rb[:4]):
            np.testing.assert_array_equal(x, y)


# ------------------------------------------------------------------------ Table 1 ---
def test_curricula_table1_model1_model2():
    c1, c2 = Curriculum("model1", window=4), Curriculum("model2", window=4)
    for c in (c1, c2):
        c.record([0.9] * 4)
    assert c1.update(10) == 0.0 and c2.update(10) == 1.0
    with pytest.raises(ValueError):
        Curriculum("model5")


def test_curricula_table1_model3_classes():
    c = Curriculum("model3", window=4)
    assert c.update(0) == 1.0  # no episodes yet
    c.record([0.9, 0.9, 0.9])
    assert c.update(1) == 1.0  # window not full: R_pe not trusted
    c.record([-1.0])  # window: 0.9 0.9 0.9 -1 -> R_pe = 0.425
    assert c.r_pe == pytest.approx(0.425) and c.update(2) == 0.5 and c.klass == 2
    c.record([-1.0] * 4)  # R_pe = -1 <= 0; the class never moves back
    assert c.update(3) == 0.5
    c.record([0.6] * 4)  # R_pe = 0.6 is still class 2 (0 < R_pe <= 0.6)
    assert c.update(4) == 0.5
    c.record([0.61] * 4)
    assert c.update(5) == 0.0 and c.klass == 3
    m = Curriculum("model3", window=2, ratchet=False)
    m.record([0.0, 0.0])
    assert m.update(0) == 1.0  # R_pe = 0 is class 1 (R_pe <= 0)
    m.record([0.8, 0.8])
    assert m.update(1) == 0.0
    m.record([0.1, 0.1])
    assert m.update(2) == 0.5  # memoryless reading of the table


def test_curricula_table1_model4_linear():
    c = Curriculum("model4", window=2)
    c.record([-0.5, -0.5])
    assert c.update(100_000) == 1.0
    c.record([0.2, 0.2])  # R_pe > 0 at step 300k: decay starts here
    assert c.update(300_000) == 1.0
    assert c.update(300_000 + 500_000) == pytest.approx(0.75)
    assert c.update(300_000 + 1_000_000) == pytest.approx(0.5)
    c.record([-1, -1])  # a bad spell does not stop the decay
    assert c.update(300_000 + 1_500_000) == pytest.approx(0.25)
    assert c.update(300_000 + 2_000_000) == 0.0 and c.klass == 3
    assert c.update(300_000 + 9_000_000) == 0.0


def test_curriculum_state_round_trip():
    c = Curriculum("model4", window=3)
    c.record([0.5, 0.5, 0.5])
    c.update(10)
    d = Curriculum("model4", window=3)
    d.load_state_dict(c.state_dict())
    assert d.update(1_000_010) == c.update(1_000_010) == pytest.approx(0.5)


# ---------------------------------------------------------------------------- GAE ---
def test_gae_against_hand_computation():
    g, lam = 0.9, 0.5
    rewards = np.array([[1.0], [0.0], [2.0]])
    values = np.array([[0.5], [1.0], [0.2]])
    ends = np.array([[0.0], [1.0], [0.0]])  # the episode ends at step 1, a new one starts at 2
    next_value = np.array([3.0])
    adv, ret = compute_gae(rewards, values, ends, next_value, g, lam)
    d2 = 2.0 + g * 3.0 - 0.2  # 4.5
    d1 = 0.0 - 1.0  # terminal: no bootstrap
    d0 = 1.0 + g * 1.0 - 0.5  # 1.4
    a2 = d2
    a1 = d1  # does not see across the episode end
    a0 = d0 + g * lam * a1
    np.testing.assert_allclose(adv.numpy()[:, 0], [a0, a1, a2], rtol=1e-6)
    np.testing.assert_allclose(ret.numpy()[:, 0], [a0 + 0.5, a1 + 1.0, a2 + 0.2], rtol=1e-6)


# --------------------------------------------------------------------------- PPO ---
def _tiny(**kw):
    base = dict(scenario=open_water(), curriculum="model2", total_steps=2048, seed=7, num_envs=8, num_steps=32,
                update_epochs=2, num_minibatches=4, hidden=32, layers=2, progress=False)
    base.update(kw)
    return PPOConfig(**base)


def _params(t: Trainer):
    return torch.cat([p.detach().flatten() for p in t.agent.parameters()])


def test_fixed_seed_gives_the_same_run():
    a, b = Trainer(_tiny()), Trainer(_tiny())
    ra, rb = a.update(), b.update()
    assert torch.equal(_params(a), _params(b))
    assert ra["policy_loss"] == rb["policy_loss"]
    c = Trainer(_tiny(seed=8))
    c.update()
    assert not torch.equal(_params(a), _params(c))


def test_resume_gives_the_same_next_update(tmp_path):
    cfg = _tiny(scenario="training", total_steps=3 * 8 * 32)
    straight = Trainer(cfg)
    for _ in range(3):
        straight.update()
    first = Trainer(cfg)
    first.update()
    first.update()
    first.save(tmp_path / "ckpt.pt")
    resumed = Trainer.from_checkpoint(tmp_path / "ckpt.pt")
    assert resumed.update_index == 2 and resumed.global_step == 2 * 8 * 32
    resumed.update()
    assert torch.equal(_params(straight), _params(resumed))
    assert torch.equal(straight.agent.obs_rms.mean, resumed.agent.obs_rms.mean)
    np.testing.assert_array_equal(straight.next_obs, resumed.next_obs)


def _deterministic(agent):
    def policy(obs):
        with torch.no_grad():
            return agent.deterministic_action(torch.as_tensor(obs)).numpy()
    return policy


def test_ppo_learns_obstacle_free_reach():
    """A small PPO learns to reach random targets in open water (~20 s on 2 cores)."""
    scn = open_water()
    cfg = PPOConfig(scenario=scn, curriculum="model2", total_steps=100_000, seed=3, num_envs=32, num_steps=64,
                    update_epochs=4, num_minibatches=8, hidden=64, layers=2, learning_rate=1e-3, progress=False)
    t = Trainer(cfg)
    before = evaluate(_deterministic(t.agent), scn, episodes=64, num_envs=32, seed=11)
    returns = []
    while t.update_index < cfg.num_updates:
        returns.append(t.update()["episode_return"])
    after = evaluate(_deterministic(t.agent), scn, episodes=64, num_envs=32, seed=11)
    assert before["success"] < 0.3
    assert after["success"] >= 0.7, after
    early, late = np.nanmean(returns[:8]), np.nanmean(returns[-8:])
    assert late > early + 0.3


# --------------------------------------------------------------------------- CLI ---
def test_train_cli_refuses_bad_input(tmp_path, capsys):
    from mapless.cli import main

    assert main(["train", "--scenario", "no-such-scenario", "--out", str(tmp_path / "r")]) == 2
    assert "no-such-scenario" in capsys.readouterr().err
    assert main(["train", "--resume", str(tmp_path / "missing.pt"), "--out", str(tmp_path / "r")]) == 2
    assert main(["train", "--random-current", "9", "--out", str(tmp_path / "r")]) == 2
    assert main(["train", "--init-from", str(tmp_path / "missing.pt"), "--out", str(tmp_path / "r")]) == 2


def test_train_cli_writes_logs_and_checkpoints(tmp_path):
    import csv

    from mapless.cli import main

    out = tmp_path / "run"
    args = ["train", "--curriculum", "model3", "--scenario", "training", "--steps", "512", "--seed", "4", "--out", str(out),
            "--envs", "4", "--rollout", "64", "--minibatches", "4", "--epochs", "1", "--no-progress"]
    assert main(args) == 0
    rows = list(csv.DictReader(open(out / "progress.csv")))
    assert len(rows) == 2 and rows[-1]["global_step"] == "512"
    for key in ("episode_return", "success", "collision", "r_c", "policy_loss", "value_loss", "steps_per_s"):
        assert key in rows[0]
    assert (out / "checkpoints" / "final.pt").is_file() and list((out / "tb").iterdir())
    assert main(args) == 2  # the run directory is taken
    assert main(["train", "--resume", str(out / "checkpoints" / "final.pt"), "--steps", "768", "--out", str(out),
                 "--no-progress"]) == 0
    rows = list(csv.DictReader(open(out / "progress.csv")))
    assert [r["global_step"] for r in rows] == ["256", "512", "768"]


def test_bench_train_reports_the_projection():
    import argparse

    from mapless.training.bench import bench_train

    r = bench_train(argparse.Namespace(scenario="training", envs=4, threads=1, updates=1, minibatches=4, epochs=1, bf16=False))
    assert r["projected_1e7_minutes"] > 0 and 0 < r["share_simulator"] < 1
    assert r["rollout_env_steps_per_s"] > 0 and r["update_samples_per_s"] > 0


def test_init_from_warm_starts_a_new_run(tmp_path):
    a = Trainer(_tiny(scenario="training"))
    a.update()
    a.save(tmp_path / "a.pt")
    b = Trainer(_tiny(scenario="training", init_from=str(tmp_path / "a.pt"), random_current=0.5, seed=9))
    assert torch.equal(_params(a), _params(b)) and torch.equal(a.agent.obs_rms.var, b.agent.obs_rms.var)
    assert b.global_step == 0 and b.update_index == 0
    assert b.curriculum.state_dict()["returns"] == a.curriculum.state_dict()["returns"]
