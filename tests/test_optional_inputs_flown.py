"""A policy trained with both optional inputs (`mapless train --inputs current_estimate,prev_action`)
flies: the controller builds them as the training environment does (one contract builder,
contract.add_optional_inputs), check-policy probes it, lockstep SITL flies it, and an input the
controller truly cannot supply (one its contract does not know) is still refused at start."""
from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("onnx")

from mapless.cli import main  # noqa: E402
from mapless.controller import contract  # noqa: E402
from mapless.controller.policy import load_policy  # noqa: E402
from mapless.controller.contract import CONTROLLER_INPUTS  # noqa: E402
from mapless.controller.runtime import Controller, ControllerConfig  # noqa: E402
from mapless.mavlink import wire  # noqa: E402
from mapless.training.env import VectorAUVEnv  # noqa: E402
from mapless.training.randomisation import Randomisation  # noqa: E402

BOTH = "current_estimate,prev_action"


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """One PPO update through the project's own commands, then `mapless export`."""
    out = tmp_path_factory.mktemp("inputs")
    assert main(["train", "--inputs", BOTH, "--scenario", "training", "--steps", "256", "--seed", "4", "--envs", "8",
                 "--rollout", "32", "--minibatches", "4", "--epochs", "1", "--random-current", "0.5",
                 "--no-progress", "--out", str(out / "run")]) == 0
    assert main(["export", str(out / "run"), "--out", str(out / "p.onnx")]) == 0
    return out / "p.onnx"


def test_the_controller_supplies_both_and_check_policy_probes_them(trained, caplog):
    assert set(CONTROLLER_INPUTS) == set(contract.OPTIONAL_INPUTS)
    policy = load_policy(trained, supplies=CONTROLLER_INPUTS)
    assert policy.inputs == ("current_estimate", "prev_action") and policy.obs_dim == 19
    ctrl = Controller(ControllerConfig(policy=str(trained)))  # refused here if it could not feed it
    assert ctrl.policy.inputs == policy.inputs
    caplog.set_level("INFO")
    assert main(["check-policy", str(trained)]) == 0
    assert "open water, target 50 m ahead" in caplog.text and "surge" in caplog.text


def test_the_controllers_observation_is_the_environments(trained):
    """The same state (sonar, INS sample, target, current estimator, the command applied over
    the last step) gives the controller's tick and the training environment the same 19 inputs."""
    env = VectorAUVEnv("training", 3, seed=5, randomisation=Randomisation(random_current=0.75), inputs=BOTH)
    obs, _ = env.reset()
    ctrl = Controller(ControllerConfig(policy=str(trained), route=False))  # the env here flies without a planner
    ix = env.plant.index
    rng = np.random.default_rng(2)
    for k in range(12):
        # commands on MANUAL_CONTROL's per-mille grid, as the controller sends them
        a = np.round(np.column_stack([rng.uniform(-0.2, 1.0, 3), rng.uniform(-1.0, 1.0, 3)]), 3).astype(np.float32)
        obs, *_ = env.step(a)
    assert np.abs(obs[:, 15:17]).max() > 0.05  # a current is being estimated
    for i in range(3):
        out = env._out[i]
        ins = [out[ix[c]] for c in ("ins_north", "ins_east", "ins_psi", "ins_u", "ins_v", "ins_r")]
        sonar = out[env.plant.sonar_columns]
        target = tuple(env.episodes[i].targets[env.episodes[i].target_index])
        ctrl.current_estimate = copy.deepcopy(env.estimators[i])  # fed as onboard, here by the env
        ctrl.last_cmd = (wire.stick(env.inputs[i, 0]), wire.stick(env.inputs[i, 1]))
        mine = ctrl.policy_observation(ctrl.autonomy.observe_one(sonar, *ins, target), ins[2])
        assert mine.shape == (19,) and mine.dtype == np.float32
        np.testing.assert_array_equal(mine, obs[i])
        assert contract.observation_problems(mine, ctrl.policy.inputs) == []
    # and the policy's action on it is the one it gives the env's row
    np.testing.assert_array_equal(ctrl.policy.act(mine), load_policy(trained, supplies=CONTROLLER_INPUTS).run(obs)[2])


def test_lockstep_sitl_flies_it(trained, tmp_path):
    from mapless.mavlink.sitl import run_sitl
    from mapless.plant.scenario import load_scenario

    s = run_sitl(load_scenario("single-target"), str(trained), out_dir=str(tmp_path / "sitl"), show_progress=False,
                 png=False, controller_extra=["--max-time", "6"])
    ctrl = json.loads((tmp_path / "sitl" / "controller.json").read_text())
    assert ctrl["failsafe_engaged"] == 0, ctrl["failsafe_history"]
    assert not any("observation" in e["text"] or "refused" in e["text"] for e in ctrl["events"])
    assert s["ticks"] >= 10 and s["distance_m"] > 1.0, s  # the policy's thrust moved the vehicle
    assert ctrl["current_estimate"]["updates"] > 0


def test_an_input_the_controller_does_not_know_is_refused_at_start(trained, tmp_path, capsys):
    """A policy from a newer contract, taking an input this controller cannot build."""
    import onnx

    model = onnx.load(str(trained))
    for p in model.metadata_props:
        if p.key == contract.ONNX_INPUTS_KEY:
            p.value = BOTH + ",water_depth"
    path = tmp_path / "newer.onnx"
    onnx.save(model, str(path))
    for argv in (["controller", "--connect", "udpin:127.0.0.1:1", "--policy", str(path)], ["check-policy", str(path)]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "mapless.inputs" in err[0] and "'water_depth'" in err[0], err


_SHORT = """format = 1
name = "short-leg"
description = "Open water, one target 30 m ahead: a short episode."
[world]
north = 200.0
east = 200.0
walls = true
[start]
north = 60.0
east = 100.0
heading_deg = 0.0
random = false
[targets]
radius = 3.0
points = [[90.0, 100.0]]
[episode]
max_steps_per_target = 40
"""


@pytest.mark.parametrize("extra", [[], ["--mavlink"], ["--nav", "stack"]], ids=["plant", "mavlink", "stack"])
def test_mapless_eval_flies_it(trained, tmp_path, extra):
    """`mapless eval` feeds each lane its own current estimator's estimate and its last applied
    command (a missing input would fail the policy's width check, not pass silently)."""
    scn = tmp_path / "short.toml"
    scn.write_text(_SHORT)
    out = tmp_path / "eval.json"
    assert main(["eval", "--scenario", str(scn), "--policy", str(trained), "--episodes", "1", "--workers", "1",
                 "--current", "0.3,-0.2", "--no-optimum", "--no-progress", "--json", str(out), *extra]) == 0
    res = json.loads(out.read_text())
    [ep] = res["episode_results"]
    assert ep["outcome"] in ("success", "timeout", "collision") and ep["steps"] > 0, ep
