"""Training through the onboard route planner (`mapless train --route`): the policy sees what the
controller would show it (the planner's goal and ranges), each planner ticks once per control
step, and a resumed run rebuilds the planners' memory exactly."""
import numpy as np
import pytest

from mapless.controller import contract
from mapless.controller.policy import DEFAULT_POLICY, load_policy
from mapless.training.env import VectorAUVEnv
from mapless.worlds import generate_world

N = 4


@pytest.fixture(scope="module")
def slalom():
    # long walls from alternate sides: the straight line to the target runs into one
    return generate_world("slalom", 700_123, 1)


@pytest.fixture(scope="module")
def policy():
    return load_policy(DEFAULT_POLICY)


def _true_target_obs(env):
    """The observation with the episode's real target (what the policy sees without the planner)."""
    out = env._out
    n, e, psi, u, v, r = (out[:, c] for c in env._c_ins)
    tgt = np.array([ep.targets[ep.target_index] for ep in env.episodes])
    obs = contract.build_observation(out[:, env._sonar], n, e, psi, u, v, r, tgt[:, 0], tgt[:, 1])
    return obs


def _fly(env, policy, steps):
    obs, _ = env.reset()
    routed = 0
    for _ in range(steps):
        truth = _true_target_obs(env)
        # the target's body-frame position (observation entries 10, 11)
        routed += int(np.sum(np.abs(obs[:, 10:12] - truth[:, 10:12]) > 1e-3))
        obs, *_ = env.step(policy.act_batch(obs))
    return routed


def test_route_shows_the_policy_subgoals_and_none_without_it(slalom, policy):
    plain = VectorAUVEnv(slalom, N, seed=1, r_c=0.0)
    assert _fly(plain, policy, 60) == 0  # the paper's setup: always the target itself
    env = VectorAUVEnv(slalom, N, seed=1, r_c=0.0, route={})
    assert _fly(env, policy, 60) > 0  # a wall across the line: the planner's subgoals
    assert sum(r.route_ticks for r in env.routers) > 0
    # one planner tick per control step and vehicle (plus the episode's first look)
    assert all(r.tick == ep.steps + 1 for r, ep in zip(env.routers, env.episodes))


def test_route_ticks_once_per_step_across_resets(policy):
    env = VectorAUVEnv("training", 8, seed=2, r_c=0.0, route={})
    obs, _ = env.reset()
    ended = 0
    for _ in range(120):
        obs, _, term, trunc, info = env.step(_half_straight(policy, obs))
        ended += int(info["done"].sum())
        assert all(r.tick == ep.steps + 1 for r, ep in zip(env.routers, env.episodes))
    assert ended > 0  # some vehicles started new episodes (the straight-ahead ones hit a wall)


def _half_straight(policy, obs):
    """The policy's actions for even vehicles, full ahead for odd ones (they hit a wall and restart)."""
    return np.where(np.arange(len(obs))[:, None] % 2, [[1.0, 0.0]], policy.act_batch(obs)).astype(np.float32)


def test_route_resume_rebuilds_the_planners():
    # a small world with 3 targets in order: the policy's vehicles reach their first target within
    # 110 steps and the straight-ahead ones restart, so the replay passes changing targets and
    # episodes that began at different steps
    world = generate_world("rocks", 700_130, 3, extent=(60.0, 90.0))
    policy = load_policy(DEFAULT_POLICY)
    a = VectorAUVEnv(world, 6, seed=3, r_c=0.0, route={})
    obs, _ = a.reset()
    ended = 0
    for _ in range(110):
        obs, *_, info = a.step(_half_straight(policy, obs))
        ended += int(info["done"].sum())
    assert ended > 0 and len({len(ep.inputs) for ep in a.episodes}) > 1
    assert any(ep.target_index > 0 for ep in a.episodes)
    b = VectorAUVEnv(world, 6, seed=99, r_c=0.0, route={})
    np.testing.assert_array_equal(b.load_state_dict(a.state_dict()), obs)
    for ra, rb in zip(a.routers, b.routers):  # the replay fed every planner what the sonars saw
        assert rb.tick == ra.tick and rb.replans == ra.replans
        np.testing.assert_array_equal(rb.occ, ra.occ)
        np.testing.assert_array_equal(rb.free, ra.free)
    for _ in range(30):
        act = _half_straight(policy, obs)
        ra, rb = a.step(act), b.step(act)
        for x, y in zip(ra[:4], rb[:4]):
            np.testing.assert_array_equal(x, y)
        obs = ra[0]


def test_train_cli_refuses_route_set_without_route(tmp_path, capsys):
    from mapless.cli import main

    assert main(["train", "--route-set", "inflate_m=3", "--out", str(tmp_path / "r")]) == 2
    assert "only with --route" in capsys.readouterr().err
    assert main(["train", "--route", "--route-set", "inflate_m=-3", "--out", str(tmp_path / "r")]) == 2
    assert "inflate_m" in capsys.readouterr().err


def test_route_fences_each_world_and_guards_reversing(slalom):
    from mapless.plant.scenario import scenario_fence

    pool = [slalom, generate_world("rocks", 700_125, 1, extent=(120.0, 240.0))]  # a fence of its own
    env = VectorAUVEnv("training", 8, seed=5, r_c=0.0, route={}, worlds=pool)
    env.reset()
    full_astern = np.tile(np.array([[contract.ACTION_LOW[0], 0.3]], dtype=np.float32), (8, 1))
    for k in range(40):
        *_, info = env.step(full_astern)
        for r, ep in zip(env.routers, env.episodes):  # each planner's fence is its episode's world
            assert r.fence == scenario_fence(env._world(ep.world))
        if k == 0:
            # the stern has never been seen clear: the planner's guard holds the reversing back
            # (the policy's yaw stays), as it does onboard
            applied = np.array([ep.inputs[-1][:2] for ep in env.episodes])
            np.testing.assert_array_equal(applied[:, 0], 0.0)
            np.testing.assert_allclose(applied[:, 1], 0.3, rtol=1e-6)
    assert {ep.world for ep in env.episodes} >= {0, 1}  # both worlds were flown
    plain = VectorAUVEnv("training", 8, seed=5, r_c=0.0, worlds=pool)
    plain.reset()
    plain.step(full_astern)
    np.testing.assert_allclose([ep.inputs[-1][0] for ep in plain.episodes], contract.ACTION_LOW[0])


def test_train_cli_route_runs_records_and_resumes(tmp_path):
    import json

    import torch

    from mapless.cli import main

    out = tmp_path / "run"
    args = ["train", "--route", "--route-set", "inflate_m=3", "--worlds", "slalom", "--world-pool", "2", "--steps", "256",
            "--seed", "4", "--out", str(out), "--envs", "4", "--rollout", "64", "--minibatches", "4", "--epochs", "1",
            "--no-progress"]
    assert main(args) == 0
    assert json.loads((out / "config.json").read_text())["route"] == {"inflate_m": 3.0}
    ckpt = torch.load(out / "checkpoints" / "final.pt", weights_only=False)
    assert ckpt["config"]["route"] == {"inflate_m": 3.0}  # a resumed run flies the same planner
    assert main(["train", "--resume", str(out / "checkpoints" / "final.pt"), "--route", "--out", str(out)]) == 2
    assert main(["train", "--resume", str(out / "checkpoints" / "final.pt"), "--steps", "512", "--out", str(out),
                 "--no-progress"]) == 0
    onnx_path = tmp_path / "p.onnx"
    assert main(["export", str(out), "--out", str(onnx_path)]) == 0
    meta = load_policy(onnx_path).metadata
    assert json.loads(meta["mapless.route"]) == {"inflate_m": 3.0}  # the card can say how it was trained
    assert meta["mapless.navigation"] == "routing"


def test_train_cli_nav_stack_flies_the_stack_and_records_it(tmp_path):
    import json

    from mapless.cli import main
    from mapless.controller.navigation.stack import NavigationBackend

    out = tmp_path / "run"
    assert main(["train", "--nav", "stack", "--steps", "128", "--seed", "4", "--out", str(out), "--envs", "4",
                 "--rollout", "32", "--minibatches", "4", "--epochs", "1", "--no-progress"]) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["navigation"] == "stack" and cfg["route"] == {}
    assert main(["train", "--resume", str(out / "checkpoints" / "final.pt"), "--nav", "stack", "--out", str(out)]) == 2
    assert main(["export", str(out), "--out", str(tmp_path / "p.onnx")]) == 0
    assert load_policy(tmp_path / "p.onnx").metadata["mapless.navigation"] == "stack"
    env = VectorAUVEnv("training", 2, route={}, navigation="stack")
    assert all(isinstance(n, NavigationBackend) for n in env.autonomy.navigators)
    assert env.estimators is not None  # its safety filter takes the controller's current estimate
