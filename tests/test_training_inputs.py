"""The contract's optional inputs (controller/contract.py OPTIONAL_INPUTS): their layout, the
training environment supplying them, the ONNX export recording them, and the controller
refusing at start a policy whose inputs it cannot supply."""
from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("onnx")

import torch  # noqa: E402

from mapless.controller import contract  # noqa: E402
from mapless.controller.current_estimate import CurrentEstimator  # noqa: E402
from mapless.controller.policy import PolicyError, load_policy  # noqa: E402
from mapless.plant.scenario import parse_scenario  # noqa: E402
from mapless.training.env import VectorAUVEnv  # noqa: E402
from mapless.training.export import export_onnx  # noqa: E402
from mapless.training.ppo import PPOConfig, Trainer  # noqa: E402
from mapless.training.randomisation import Randomisation  # noqa: E402

BOTH = "current_estimate,prev_action"


def test_contract_layout_of_the_optional_inputs():
    assert contract.observation_names() == contract.OBSERVATION_NAMES and contract.observation_dim() == 15
    names = contract.observation_names("prev_action, current_estimate")  # the contract's order, whatever given
    assert names[15:] == ("current_x_body", "current_y_body", "prev_surge_cmd", "prev_yaw_cmd")
    assert contract.observation_dim(["prev_action"]) == 17
    with pytest.raises(ValueError, match="optional input 'wind'"):
        contract.check_inputs("wind")
    with pytest.raises(ValueError, match="named twice"):
        contract.check_inputs(["prev_action", "prev_action"])
    # a current from the north seen heading east (psi = 90 deg) comes from port: (0, -c) in the body
    x, y = contract.current_in_body(0.5, 0.0, math.pi / 2)
    assert x == pytest.approx(0.0, abs=1e-12) and y == pytest.approx(-0.5)
    obs = np.zeros((3, 15), dtype=np.float32)
    full = contract.append_inputs(obs, ("current_estimate", "prev_action"), [[0.1, -0.2]] * 3, [[2.0, -3.0]] * 3)
    assert full.shape == (3, 19) and full.dtype == np.float32
    np.testing.assert_array_equal(full[0, 15:], np.float32([0.1, -0.2, 1.0, -1.0]))  # the action clipped to its range
    with pytest.raises(ValueError, match="'prev_action' is taken but not given"):
        contract.append_inputs(obs, ("prev_action",))
    assert contract.policy_inputs({}) == () and contract.policy_inputs({"mapless.inputs": ""}) == ()
    assert contract.unsupplied_inputs(("current_estimate", "prev_action"), ("prev_action",)) == ["current_estimate"]


def _open_water():
    return parse_scenario({
        "format": 1, "name": "open-water", "world": {"north": 600.0, "east": 600.0, "walls": False},
        "start": {"north": 300.0, "east": 300.0, "heading_deg": 0.0},
        "targets": {"radius": 3.0, "points": [[590.0, 590.0]], "min_clearance": 0.0},
        "episode": {"max_steps_per_target": 1000}, "obstacles": [],
    }, "open-water")


def test_env_supplies_the_controllers_current_estimate_and_the_previous_action():
    """The current estimate is the controller's CurrentEstimator fed as onboard: within a minute of
    flying (straight, then turning) it holds the drawn current, in the body frame; the previous
    action is the clipped applied one, zero at a start."""
    env = VectorAUVEnv(_open_water(), 6, seed=3, randomisation=Randomisation(random_current=0.75), inputs=BOTH)
    obs, _ = env.reset()
    assert obs.shape == (6, 19) and env.single_observation_space.shape == (19,)
    assert all(isinstance(e, CurrentEstimator) for e in env.estimators)
    np.testing.assert_array_equal(obs[:, 17:], 0.0)  # no previous action at a start
    ix = env.plant.index
    # at rest, the first sample already tells the estimator much of the current (ground velocity = current)
    cur = np.array([ep.current for ep in env.episodes])
    x, y = contract.current_in_body(cur[:, 0], cur[:, 1], env._out[:, ix["ins_psi"]])
    assert (np.hypot(obs[:, 15] - x, obs[:, 16] - y) < 0.5 * np.hypot(x, y) + 1e-3).all()
    rng = np.random.default_rng(0)
    for k in range(120):
        a = np.column_stack([rng.uniform(0.2, 1.5, 6), rng.uniform(-0.3, 0.3, 6) * (k > 60)]).astype(np.float32)
        obs, *_, info = env.step(a)
        assert not info["done"].any()
        np.testing.assert_allclose(obs[:, 17:], contract.clip_action(a), atol=1e-7)
    cur = np.array([ep.current for ep in env.episodes])
    x, y = contract.current_in_body(cur[:, 0], cur[:, 1], env._out[:, ix["ins_psi"]])
    assert np.hypot(cur[:, 0], cur[:, 1]).max() > 0.3  # some strong currents among the six
    np.testing.assert_allclose(obs[:, 15], x, atol=0.1)
    np.testing.assert_allclose(obs[:, 16], y, atol=0.1)
    # exactly the estimator's own number, turned by the measured heading
    n, e = env.estimators[0].current()
    bx, by = contract.current_in_body(n, e, env._out[0, ix["ins_psi"]])
    np.testing.assert_allclose(obs[0, 15:17], np.float32([bx, by]), rtol=0, atol=1e-6)
    # a checkpoint's replay rebuilds every estimator exactly
    b = VectorAUVEnv(_open_water(), 6, seed=3, randomisation=Randomisation(random_current=0.75), inputs=BOTH)
    np.testing.assert_array_equal(b.load_state_dict(env.state_dict()), obs)
    assert [e.current() for e in b.estimators] == [e.current() for e in env.estimators]


def _tiny(**kw):
    base = dict(scenario="training", curriculum="model2", total_steps=2 * 8 * 32, seed=7, num_envs=8, num_steps=32,
                update_epochs=1, num_minibatches=4, hidden=32, layers=2, progress=False)
    base.update(kw)
    return PPOConfig(**base)


def test_the_envs_batched_estimator_is_each_vehicles_own_filter():
    """Each vehicle's lane of the env's BatchCurrentEstimator holds, bit for bit, what the
    controller's CurrentEstimator holds when restarted at each of its episode starts and fed, after
    every step, the applied command and the INS sample: across automatic resets and through a
    checkpoint's replay, and the observation carries it."""
    n = 8
    make = dict(randomisation=Randomisation(random_current=0.75, random_ins_noise=1.0), inputs="current_estimate")
    env = VectorAUVEnv("training", n, seed=11, **make)
    env.reset()
    ix = [env.plant.index[c] for c in ("ins_north", "ins_east", "ins_psi", "ins_u", "ins_v", "ins_r")]
    own = [CurrentEstimator() for _ in range(n)]
    for i in range(n):
        own[i].update(0.0, env._out[i, ix])
    rng, ended = np.random.default_rng(0), 0
    for _ in range(250):
        obs, *_, info = env.step(rng.uniform(-1, 1, (n, 2)).astype(np.float32))
        for i in range(n):
            if info["done"][i]:  # a new episode: a new filter, its first sample at the reset
                own[i] = CurrentEstimator()
                own[i].update(0.0, env._out[i, ix])
            else:
                own[i].command(*env.inputs[i, 0:2])
                own[i].update(env.episodes[i].steps * contract.CONTROL_PERIOD_S, env._out[i, ix])
        ended += int(info["done"].sum())
        np.testing.assert_array_equal(env.estimators.x, [e.x for e in own])
        np.testing.assert_array_equal(env.estimators.P, [e.P for e in own])
    assert ended >= 2
    psi = env._out[:, env.plant.index["ins_psi"]]
    cur = np.array([e.current() for e in own])
    body = np.stack(contract.current_in_body(cur[:, 0], cur[:, 1], psi), -1).astype(np.float32)
    np.testing.assert_array_equal(obs[:, 15:17], body)
    b = VectorAUVEnv("training", n, seed=11, **make)
    np.testing.assert_array_equal(b.load_state_dict(env.state_dict()), obs)
    np.testing.assert_array_equal(b.estimators.x, env.estimators.x)
    np.testing.assert_array_equal(b.estimators.P, env.estimators.P)


def test_no_estimator_runs_where_nothing_takes_it():
    """The paper's setup (the default `mapless train`), the route planner and the previous action
    alone take no current estimate: the env runs no filter for them."""
    assert Trainer(_tiny()).env.estimators is None
    assert VectorAUVEnv("training", 2, route={}).estimators is None
    assert VectorAUVEnv("training", 2, inputs="prev_action").estimators is None
    assert VectorAUVEnv("training", 2, inputs="current_estimate").estimators is not None


def test_export_records_the_inputs_and_the_controller_refuses_what_it_cannot_supply(tmp_path):
    t = Trainer(_tiny(inputs=BOTH, random_current=0.5))
    t.update()
    t.save(tmp_path / "c.pt")
    path = export_onnx(tmp_path / "c.pt", tmp_path / "p.onnx")
    import onnx

    model = onnx.load(str(path))
    meta = {p.key: p.value for p in model.metadata_props}
    assert meta["mapless.inputs"] == BOTH
    assert meta["mapless.observation"].split(",")[15:] == ["current_x_body", "current_y_body", "prev_surge_cmd",
                                                           "prev_yaw_cmd"]
    assert model.graph.input[0].type.tensor_type.shape.dim[1].dim_value == 19
    # a caller that supplies none of them refuses it, naming them, in one line
    with pytest.raises(PolicyError) as refused:
        load_policy(path)
    msg = str(refused.value)
    assert "\n" not in msg and str(path) in msg and "current_estimate, prev_action" in msg and "cannot supply" in msg
    with pytest.raises(PolicyError, match="current_estimate"):
        load_policy(path, supplies=("prev_action",))
    # a caller that supplies both runs it, with the trained network's actions
    policy = load_policy(path, supplies=("current_estimate", "prev_action"))
    with torch.no_grad():
        want = t.agent.deterministic_action(torch.as_tensor(t.next_obs)).numpy()
    np.testing.assert_allclose(policy.run(t.next_obs), want, atol=1e-5)


def test_a_caller_refuses_at_start_a_policy_it_cannot_feed(tmp_path):
    """The controller supplies both inputs (tests/test_optional_inputs_flown.py flies such a policy and
    has the controller refuse an input it does not know); a caller without the estimator refuses."""
    from mapless.controller.runtime import Controller, ControllerConfig

    t = Trainer(_tiny(inputs="current_estimate"))
    t.save(tmp_path / "c.pt")
    path = export_onnx(tmp_path / "c.pt", tmp_path / "p.onnx")
    with pytest.raises(PolicyError) as refused:
        load_policy(path, supplies=("prev_action",))
    msg = str(refused.value)
    assert "\n" not in msg and "optional input(s) current_estimate" in msg and "(it supplies prev_action)" in msg
    assert Controller(ControllerConfig(policy=str(path))).policy.inputs == ("current_estimate",)


def test_a_baseline_policy_declares_no_inputs_and_loads(tmp_path):
    t = Trainer(_tiny())
    t.save(tmp_path / "c.pt")
    path = export_onnx(tmp_path / "c.pt", tmp_path / "p.onnx")
    policy = load_policy(path)
    assert policy.metadata["mapless.inputs"] == "" and policy.obs_dim == 15


def test_run_options_are_checked(tmp_path, capsys):
    from mapless.cli import main

    out = str(tmp_path / "r")
    assert main(["train", "--inputs", "current_estimate,wind", "--out", out]) == 2
    assert "--inputs current_estimate,wind: optional input 'wind'" in capsys.readouterr().err
    assert main(["train", "--recurrent", "gru", "--prev-action", "--inputs", "prev_action", "--out", out]) == 2
    assert main(["train", "--current-variation", "0.3", "--out", out]) == 2
    assert "--current-variation: only with --random-current" in capsys.readouterr().err
    assert main(["train", "--nav", "stack", "--route", "--out", out]) == 2
    with pytest.raises(ValueError, match="prev_action twice"):
        _tiny(recurrent="gru", prev_action=True, inputs="prev_action").check()
    a = Trainer(_tiny(inputs="prev_action"))
    a.save(tmp_path / "a.pt")
    from mapless.errors import UserError

    with pytest.raises(UserError, match="optional inputs 'prev_action', this run ''"):
        Trainer(_tiny(init_from=str(tmp_path / "a.pt")))
