"""Evaluation: metrics with known answers, Wilson intervals, seeded determinism, the runner on
maps with known outcomes, an ONNX policy, and refusals of bad arguments (mapless eval)."""
import json
import math

import numpy as np
import pytest

from mapless.controller import contract
from mapless.evaluation.metrics import EpisodeResult, path_length, summarize, wilson_interval
from mapless.evaluation.planners import Controller, make_planner
from mapless.evaluation.runner import EvalSpec, episode_setups, evaluate, run_block
from mapless.plant.scenario import parse_scenario


def _scenario(obstacles=(), start=(50.0, 20.0, 90.0), targets=((50.0, 80.0),), max_steps=300, **extra):
    data = {
        "format": 1,
        "name": "test",
        "world": {"north": 100.0, "east": 120.0, "walls": True},
        "start": {"north": start[0], "east": start[1], "heading_deg": start[2]},
        "targets": {"radius": 3.0, "points": [list(t) for t in targets]},
        "episode": {"max_steps_per_target": max_steps},
        **extra,
    }
    if obstacles:
        data["obstacles"] = list(obstacles)
    return parse_scenario(data, "test.toml")


class Constant(Controller):
    name = "constant"

    def __init__(self, surge, yaw):
        self.a = np.array([surge, yaw], dtype=np.float32)

    def act(self, obs):
        return np.tile(self.a, (len(obs), 1))


class Pursuit(Controller):
    """Full surge, yaw proportional to the target bearing (obstacle-blind)."""

    name = "pursuit"

    def act(self, obs):
        bearing = np.arctan2(obs[:, 11], obs[:, 10])
        return np.stack([np.ones(len(obs)), np.clip(2.0 * bearing - 2.0 * obs[:, 14], -1, 1)], 1).astype(np.float32)


# ---------------------------------------------------------------------------- metrics ---
def test_path_length_and_wilson_known_values():
    assert path_length([0, 3, 3], [0, 4, 10]) == pytest.approx(11.0)
    assert path_length([1.0], [2.0]) == 0.0
    lo, hi = wilson_interval(5, 10)
    assert (lo, hi) == pytest.approx((0.236593, 0.763407), abs=1e-6)
    lo, hi = wilson_interval(0, 1000)
    assert lo == 0.0 and hi == pytest.approx(3.8415 / (1000 + 3.8415), rel=1e-4)
    lo, hi = wilson_interval(1000, 1000)
    assert hi == 1.0 and lo == pytest.approx(1 - 3.8415 / (1000 + 3.8415), rel=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def _ep(i, outcome, dist, time, reached, legs=None):
    legs = legs or []
    return EpisodeResult(index=i, outcome=outcome, steps=int(time / 0.5), time_s=time, distance_m=dist,
                         targets_reached=reached, n_targets=2, min_clearance_m=1.0 + i,
                         leg_time_s=[leg[1] for leg in legs], leg_distance_m=[leg[0] for leg in legs],
                         targets=[(10.0, 10.0), (20.0, 20.0)])


def test_summary_on_synthetic_episodes():
    res = [
        _ep(0, "success", 100.0, 60.0, 2, [(40.0, 20.0), (60.0, 40.0)]),
        _ep(1, "success", 120.0, 80.0, 2, [(50.0, 30.0), (70.0, 50.0)]),
        _ep(2, "collision", 30.0, 15.0, 0),
        _ep(3, "timeout", 200.0, 250.0, 1, [(45.0, 25.0)]),
    ]
    s = summarize(res, optimum_m=80.0, max_speed_mps=2.0)
    assert s["episodes"] == 4
    assert (s["success_rate"], s["collision_rate"], s["timeout_rate"]) == (0.5, 0.25, 0.25)
    assert s["success_ci95"] == pytest.approx(list(wilson_interval(2, 4)))
    assert s["mean_distance_m"] == pytest.approx(110.0)  # over successful episodes only
    assert s["mean_time_s"] == pytest.approx(70.0)
    assert s["min_clearance_m"] == 1.0
    assert s["targets_reached_mean"] == pytest.approx(5 / 4)
    assert s["distance_ratio_to_optimum"] == pytest.approx((100 / 80 + 120 / 80) / 2)
    assert s["optimum_time_s"] == pytest.approx(40.0)
    t1, t2 = s["per_target"]
    assert t1["reached"] == 3 and t1["mean_leg_distance_m"] == pytest.approx(45.0) and t1["collisions_on_leg"] == 1
    assert t2["reached"] == 2 and t2["mean_leg_time_s"] == pytest.approx(45.0) and t2["timeouts_on_leg"] == 1
    assert t2["position"] == [20.0, 20.0]
    empty = summarize([])
    assert empty["episodes"] == 0 and empty["success_rate"] is None and empty["mean_distance_m"] is None


# ----------------------------------------------------------------------------- runner ---
def test_straight_run_known_distance_and_time():
    # open water, target 60 m dead ahead: reached when the hull touches the 3 m circle
    scn = _scenario()
    spec = EvalSpec(scn, controller=Pursuit(), episodes=3, seed=1, jitter_m=0.0, jitter_deg=0.0, sonar_noise_std=0.0)
    s, res = evaluate(spec)
    assert s["success_rate"] == 1.0
    reach = 60.0 - 3.0 - 1.46 / 2  # the bow touches the circle
    assert s["mean_distance_m"] == pytest.approx(reach, abs=1.2)  # within one control step at 2 m/s
    assert s["mean_time_s"] == pytest.approx(reach / 2.0 + 1.5, abs=1.5)  # ~1.5 s lost accelerating
    assert s["optimum_m"] == pytest.approx(60.0)
    assert s["min_clearance_m"] > 10.0


def test_collision_and_timeout_outcomes():
    wall = {"kind": "box", "center": [50.0, 50.0], "size": [80.0, 4.0]}
    s, res = evaluate(EvalSpec(_scenario([wall]), controller=Constant(1.0, 0.0), episodes=2, seed=0, jitter_m=0.0,
                               jitter_deg=0.0))
    assert s["collision_rate"] == 1.0 and s["mean_distance_m"] is None
    # the shell's tip (0.625 m of axis + 0.5 m shell ahead of the centre) meets the wall within the last step
    touch = 50 - 2 - 20 - (0.73 - 0.105) - 0.5
    assert all(touch <= r.distance_m <= touch + 1.05 for r in res)
    assert s["min_clearance_m"] < 0.5
    s, res = evaluate(EvalSpec(_scenario(max_steps=40), controller=Constant(0.0, 0.0), episodes=2, seed=0))
    assert s["timeout_rate"] == 1.0 and all(r.steps == 40 for r in res)


def test_seeded_determinism_and_block_independence():
    from mapless.plant.scenario import load_scenario

    scn = load_scenario("training")  # random targets: drawn from the seed
    spec = EvalSpec(scn, planner="vfh", episodes=4, seed=7, optimum=False)
    a = [r.to_dict() for r in evaluate(spec)[1]]
    b = [r.to_dict() for r in evaluate(spec)[1]]
    assert a == b
    setups = episode_setups(spec)
    assert setups == episode_setups(spec)
    assert episode_setups(EvalSpec(scn, planner="vfh", episodes=4, seed=8))[0] != setups[0]
    split = run_block(spec, setups[:1]) + run_block(spec, setups[1:])
    assert [r.to_dict() for r in split] == a  # lanes run independently
    # jitter stays within its bounds
    for st in episode_setups(EvalSpec(load_scenario("single-target"), episodes=20, seed=3)):
        assert math.hypot(st.pose[0] - 160.0, st.pose[1] - 340.0) <= 1.0 + 1e-9
        assert abs(st.pose[2] - 240.0) <= 5.0 + 1e-9


def test_vfh_avoids_a_wall_that_pursuit_hits():
    wall = {"kind": "box", "center": [50.0, 50.0], "size": [30.0, 4.0]}
    scn = _scenario([wall], max_steps=400)
    s_vfh, _ = evaluate(EvalSpec(scn, planner="vfh", episodes=2, seed=0))
    s_pur, _ = evaluate(EvalSpec(scn, controller=Pursuit(), episodes=2, seed=0))
    assert s_vfh["success_rate"] == 1.0 and s_pur["collision_rate"] == 1.0
    assert s_vfh["distance_ratio_to_optimum"] >= 0.9


def _write_onnx(path, meta=True):
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper

    w = np.zeros((15, 2), dtype=np.float32)
    w[11, 1] = 0.2  # yaw towards the target's starboard offset
    b = np.array([1.0, 0.0], dtype=np.float32)
    nodes = [
        helper.make_node("MatMul", ["observation", "W"], ["xw"]),
        helper.make_node("Add", ["xw", "B"], ["lin"]),
        helper.make_node("Max", ["lin", "LO"], ["lo"]),
        helper.make_node("Min", ["lo", "HI"], ["action"]),
    ]
    inits = [
        helper.make_tensor("W", TensorProto.FLOAT, w.shape, w.ravel()),
        helper.make_tensor("B", TensorProto.FLOAT, b.shape, b),
        helper.make_tensor("LO", TensorProto.FLOAT, [2], contract.ACTION_LOW),
        helper.make_tensor("HI", TensorProto.FLOAT, [2], contract.ACTION_HIGH),
    ]
    graph = helper.make_graph(
        nodes, "linear", [helper.make_tensor_value_info("observation", TensorProto.FLOAT, ["batch", 15])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", 2])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    if meta:
        for k, v in contract.ONNX_METADATA.items():
            e = model.metadata_props.add()
            e.key, e.value = k, v
    onnx.save(model, str(path))
    return path


def test_onnx_policy_runs_batched(tmp_path):
    policy = _write_onnx(tmp_path / "lin.onnx")
    scn = _scenario(targets=((60.0, 90.0),))
    s, _ = evaluate(EvalSpec(scn, policy=str(policy), episodes=3, seed=2))
    assert s["success_rate"] == 1.0 and s["controller"].startswith("policy:")


# ------------------------------------------------------------------------- the command ---
def _cli(argv, capsys):
    from mapless.cli import main

    rc = main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_eval_command_writes_json(tmp_path, capsys):
    out = tmp_path / "r.json"
    rc, stdout, err = _cli(["eval", "--scenario", "single-target", "--planner", "vfh", "--episodes", "2", "--seed", "1",
                            "--current", "-0.25,0", "--json", str(out), "--no-progress", "--workers", "1"], capsys)
    assert rc == 0, err
    d = json.loads(out.read_text())
    for key in ("episodes", "success_rate", "collision_rate", "timeout_rate", "mean_distance_m", "mean_time_s",
                "min_clearance_m", "targets_reached_mean", "success_ci95", "collision_ci95", "timeout_ci95",
                "optimum_m", "distance_ratio_to_optimum", "episode_results"):
        assert key in d
    assert d["episodes"] == 2 and d["current"] == [-0.25, 0.0] and len(d["episode_results"]) == 2
    assert "success" in stdout


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--scenario", "nowhere"], "no such scenario file"),
        (["--scenario", "training", "--planner", "astar"], "unknown planner"),
        (["--scenario", "training", "--policy", "missing.onnx"], "no such file"),
        (["--scenario", "training", "--planner", "vfh", "--current", "north"], "--current"),
        (["--scenario", "training", "--planner", "vfh", "--current", "3,0"], "faster than the vehicle"),
    ],
)
def test_eval_refuses_bad_arguments(argv, message, capsys):
    rc, _, err = _cli(["eval", *argv, "--episodes", "1", "--no-progress"], capsys)
    assert rc == 2 and message in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_eval_refuses_bad_scenario_file_and_bad_policy(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('format = 1\nname = "x"\n[world]\nnorth = 100.0\neast = 100.0\nwals = true\n'
                   '[start]\nnorth = 50.0\neast = 50.0\nheading_deg = 0.0\n[targets]\npoints = [[20.0, 20.0]]\n')
    rc, _, err = _cli(["eval", "--scenario", str(bad), "--planner", "vfh", "--no-progress"], capsys)
    assert rc == 2 and "world.wals" in err and len(err.strip().splitlines()) == 1
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    rc, _, err = _cli(["eval", "--scenario", "training", "--policy", str(junk), "--no-progress"], capsys)
    assert rc == 2 and "junk.onnx" in err
    nometa = _write_onnx(tmp_path / "nometa.onnx", meta=False)
    rc, _, err = _cli(["eval", "--scenario", "training", "--policy", str(nometa), "--no-progress"], capsys)
    assert rc == 2 and "metadata" in err
    with pytest.raises(SystemExit):
        _cli(["eval", "--scenario", "training", "--episodes", "0"], capsys)
    with pytest.raises(SystemExit):
        _cli(["eval", "--scenario", "training", "--planner", "vfh", "--policy", "x.onnx"], capsys)


def test_unknown_planner_object_refused():
    from mapless.errors import UserError

    with pytest.raises(UserError, match="unknown planner"):
        make_planner("bug2")


def test_report_with_one_policy_and_a_curve(tmp_path, capsys):
    pol = tmp_path / "policies"
    pol.mkdir()
    _write_onnx(pol / "model3.onnx")
    (pol / "model3.csv").write_text("update,global_step,episode_return\n" + "".join(
        f"{k},{k * 1000},{-1 + k / 10}\n" for k in range(1, 30)))
    out = tmp_path / "rep"
    rc, stdout, err = _cli(["report", "--out", str(out), "--episodes", "2", "--policies", str(pol), "--workers", "1",
                            "--worlds", "0", "--no-progress"], capsys)
    assert rc == 0, err
    md = (out / "report.md").read_text()
    for text in ("Table 2", "Table 3", "Table 4", "Table 5", "Model 3 |", "vfh (reactive baseline)", "97.43",
                 "1202.42", "Map-aware optimum", "our own layouts", "Model 2: no policy", "Model 1: no training curve",
                 "Shipped default policy |", "card: controller/policies/default.md"):
        assert text in md, text
    # the speed columns (issue 23): every table row has them, the optimum's own row scores 1 and 0.5
    header = next(line for line in md.splitlines() if line.startswith("| Controller | Distance"))
    assert "| Time / optimum | BARN score |" in header
    assert all(line.count("|") == header.count("|") for line in md.splitlines() if line.startswith("| Model 3 |") and "[" in line)
    assert "| 1.000 | 1.000 | 0.500 |" in md
    assert (out / "fig8_training_curves.png").is_file() and not (out / "fig7_training_curves.png").exists()
    assert (out / "fig10_multi-target_current.png").is_file() and (out / "fig9_single-target.png").is_file()
    rc, _, err = _cli(["report", "--out", str(out), "--policies", str(tmp_path / "none"), "--no-progress"], capsys)
    assert rc == 2 and "not a directory" in err


def test_eval_runs_without_torch():
    import subprocess
    import sys

    code = ("import sys; from mapless.cli import main; "
            "main(['eval', '--scenario', 'training', '--planner', 'vfh', '--episodes', '1', '--no-progress', "
            "'--workers', '1', '--no-optimum']); print('TORCH', 'torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "TORCH False" in out.stdout


def test_apf_reaches_an_open_target_and_planner_params_are_checked():
    s, _ = evaluate(EvalSpec(_scenario(targets=((80.0, 90.0),)), planner="apf", episodes=2, seed=0))
    assert s["success_rate"] == 1.0
    with pytest.raises(ValueError, match="unknown planner parameters"):
        make_planner("vfh", {"d_blok": 3.0})
