"""Bad input on every command line gets one line naming the flag or file and a non-zero exit.

Flags are refused while parsing, by the shared types of mapless/cli_types.py; checkpoints
before torch reads them (training/checkpoint.py); scenario files by the loader; policies by
`check-policy` (controller/policy.py).
"""
from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from mapless import cli_types
from mapless.cli import build_parser, main
from mapless.controller.policy import DEFAULT_POLICY, load_policy, probe_situations

sys.path.insert(0, os.path.dirname(__file__))
from controller_support import save, steer_model  # noqa: E402

CONNECT = ["--connect", "udpin:127.0.0.1:9"]


def _refused(argv, capsys) -> str:
    """The one stderr line of a command refused while parsing (exit status 2)."""
    with pytest.raises(SystemExit) as stop:
        main(argv)
    err = capsys.readouterr().err
    assert stop.value.code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _fails(argv, capsys) -> str:
    """The one stderr line of a command that starts and refuses its input (UserError: status 2)."""
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# ----------------------------------------------------------------------------- flags ---
FLAG_CASES = [
    (["train", "--out", "x", "--seed", "-1"], "--seed"),
    (["train", "--out", "x", "--lr", "-1"], "--lr"),
    (["train", "--out", "x", "--lr", "nan"], "--lr"),
    (["train", "--out", "x", "--gamma", "2"], "--gamma"),
    (["train", "--out", "x", "--gamma", "0"], "--gamma"),
    (["train", "--out", "x", "--steps", "1.5"], "--steps"),
    (["plant-server", "--scenario", "training", "--current=abc"], "--current"),
    (["plant-server", "--scenario", "training", "--current=nan,0"], "--current"),
    (["plant-server", "--scenario", "training", "--current=5,0"], "--current"),
    (["plant-server", "--scenario", "training", "--ins-pos-std", "-1"], "--ins-pos-std"),
    (["plant-server", "--scenario", "training", "--pilot-timeout", "-1"], "--pilot-timeout"),
    (["plant-server", "--scenario", "training", "--pilot-timeout", "inf"], "--pilot-timeout"),
    (["plant-server", "--scenario", "training", "--sysid", "300"], "--sysid"),
    (["plant-server", "--scenario", "training", "--gcs-sysid", "0"], "--gcs-sysid"),
    (["plant-server", "--scenario", "training", "--seed", "-1"], "--seed"),
    (["plant-server", "--scenario", "training", "--step", "0"], "--step"),
    (["controller", *CONNECT, "--sensor-timeout", "0"], "--sensor-timeout"),
    (["controller", *CONNECT, "--link-timeout", "-1"], "--link-timeout"),
    (["controller", *CONNECT, "--heartbeat-wait", "-1"], "--heartbeat-wait"),
    (["controller", *CONNECT, "--max-time", "-5"], "--max-time"),
    (["controller", *CONNECT, "--max-steps-per-target", "0"], "--max-steps-per-target"),
    (["controller", *CONNECT, "--sonar-id-base", "-1"], "--sonar-id-base"),
    (["controller", *CONNECT, "--sonar-id-base", "250"], "--sonar-id-base"),  # sonar 10 would be id 259
    (["controller", *CONNECT, "--sysid", "300"], "--sysid"),
    (["controller", *CONNECT, "--compid", "0"], "--compid"),
    (["controller", *CONNECT, "--target-system", "256"], "--target-system"),
    (["controller", *CONNECT, "--rate", "0"], "--rate"),
    (["controller", *CONNECT, "--baud", "-9600"], "--baud"),
    (["controller-health", "--sysid", "300"], "--sysid"),
    (["hil", "--seed", "-1"], "--seed"),
    (["eval", "--scenario", "training", "--seed", "-1"], "--seed"),
    (["hil", "--duration", "-1"], "--duration"),
]


@pytest.mark.parametrize("argv,flag", FLAG_CASES, ids=[" ".join(a[:1] + a[-2:]) for a, _ in FLAG_CASES])
def test_a_bad_flag_is_one_line_naming_it(argv, flag, capsys):
    line = _refused(argv, capsys)
    assert line.startswith(f"mapless {argv[0]}: error: argument {flag}"), line
    assert repr(argv[-1].split("=")[-1]) in line or argv[-1].split("=")[-1] in line  # the value given


def test_sysid_300_is_refused_in_a_real_process():
    """Issue 24: `--sysid 300` ended the controller with a traceback."""
    r = subprocess.run([sys.executable, "-m", "mapless.cli", "controller", *CONNECT, "--sysid", "300"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.strip() == ("mapless controller: error: argument --sysid: must be a MAVLink id in 1..255, "
                                "got '300' (see mapless controller --help)")


def test_good_values_still_parse():
    p = build_parser()
    a = p.parse_args(["plant-server", "--scenario", "training", "--current", "-0.25,0", "--pilot-timeout", "3",
                      "--ins-pos-std", "0", "--seed", "0", "--sysid", "255"])
    assert a.current == (-0.25, 0.0) and a.pilot_timeout == 3.0 and a.ins_pos_std == 0.0 and a.seed == 0
    a = p.parse_args(["controller", *CONNECT, "--sonar-id-base", "0", "--max-steps-per-target", "1e3",
                      "--sysid", "1", "--compid", "255"])
    assert (a.sonar_id_base, a.max_steps_per_target, a.sysid, a.compid) == (0, 1000, 1, 255)
    a = p.parse_args(["train", "--out", "x", "--gamma", "1", "--lr", "1e-5", "--steps", "2e6"])
    assert (a.gamma, a.lr, a.steps) == (1.0, 1e-5, 2_000_000)


def test_the_types_on_their_own():
    with pytest.raises(argparse.ArgumentTypeError, match="not a number"):
        cli_types.positive_float("fast")
    with pytest.raises(argparse.ArgumentTypeError, match="finite"):
        cli_types.finite_float("-inf")
    assert cli_types.nonnegative_float("0") == 0.0
    with pytest.raises(argparse.ArgumentTypeError, match="whole number"):
        cli_types.positive_int("2.5")
    assert cli_types.seed(str(cli_types.SEED_MAX)) == cli_types.SEED_MAX
    with pytest.raises(argparse.ArgumentTypeError, match=r"0\.\.2147483647"):
        cli_types.seed(str(cli_types.SEED_MAX + 1))
    with pytest.raises(argparse.ArgumentTypeError, match="faster than the vehicle"):
        cli_types.current_pair("1.5,1.5")
    with pytest.raises(argparse.ArgumentTypeError, match="NORTH,EAST"):
        cli_types.current_pair("0.1")
    assert cli_types.float_in(0, 1, low_open=True)("1") == 1.0


# ---------------------------------------------------------------------- checkpoints ---
def _not_checkpoints(tmp_path) -> dict:
    files = {}
    files["random.pt"] = np.random.default_rng(0).bytes(4096)
    files["text.pt"] = b"hello\n"
    # a legacy pickle claiming an 2**62-byte string: torch.load answered it with a MemoryError
    files["huge.pt"] = b"\x80\x04\x8e" + (2**62).to_bytes(8, "little")
    files["policy.pt"] = DEFAULT_POLICY.read_bytes()
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    with zipfile.ZipFile(tmp_path / "plain.zip", "w") as z:
        z.writestr("a.txt", "not torch")
    return {name: tmp_path / name for name in [*files, "plain.zip"]}


@pytest.mark.parametrize("how", ["export", "--resume", "--init-from"])
def test_a_file_that_is_not_a_checkpoint_is_refused_by_name(how, tmp_path, capsys):
    pytest.importorskip("torch")
    for name, path in _not_checkpoints(tmp_path).items():
        if how == "export":
            argv = ["export", str(path), "--out", str(tmp_path / "x.onnx")]
            lead = f"mapless export: error: {path}: "
        else:
            argv = ["train", how, str(path), "--out", str(tmp_path / "run"), "--steps", "64"]
            lead = f"mapless train: error: {how} {path}: "
        line = _fails(argv, capsys)
        assert line.startswith(lead) and "not a training checkpoint" in line, (name, line)
    assert not (tmp_path / "x.onnx").exists() and not (tmp_path / "run" / "checkpoints").exists()


def test_a_pickle_that_would_run_code_is_refused_without_running_it(tmp_path, capsys):
    torch = pytest.importorskip("torch")
    marker = tmp_path / "ran"

    class Payload:
        def __reduce__(self):
            return (os.mkdir, (str(marker),))

    torch.save({"format": 1, "agent": Payload()}, tmp_path / "payload.pt")
    line = _fails(["export", str(tmp_path / "payload.pt"), "--out", str(tmp_path / "x.onnx")], capsys)
    assert "refused without running it" in line and "mkdir" in line
    assert not marker.exists()
    torch.save(torch.zeros(3), tmp_path / "tensor.pt")
    assert "holds a Tensor" in _fails(["export", str(tmp_path / "tensor.pt"), "--out", str(tmp_path / "x.onnx")], capsys)
    torch.save({"format": 1, "config": {}}, tmp_path / "dict.pt")
    assert "no agent" in _fails(["export", str(tmp_path / "dict.pt"), "--out", str(tmp_path / "x.onnx")], capsys)


def test_a_real_checkpoint_reads_with_weights_only(tmp_path):
    pytest.importorskip("torch")
    from mapless.training.checkpoint import CHECKPOINT_KEYS, read_checkpoint
    from mapless.training.ppo import PPOConfig, Trainer

    t = Trainer(PPOConfig(scenario="training", num_envs=2, num_steps=8, progress=False))
    t.save(tmp_path / "latest.pt")
    assert set(CHECKPOINT_KEYS) <= set(t.state_dict())
    state = read_checkpoint(tmp_path / "latest.pt")
    assert state["global_step"] == 0 and np.array_equal(state["next_obs"], t.next_obs)


# ------------------------------------------------------------------------- scenarios ---
HEAD = """format = 1
name = "probe"
[world]
north = 100.0
east = 100.0
{walls}
[start]
{start}
[targets]
points = {points}
"""
POSE = "north = 10.0\neast = 10.0\nheading_deg = 0.0"
# four boxes closing a square pocket around (50, 50)
RING = "".join(f"""
[[obstacles]]
kind = "box"
center = [{n}, {e}]
size = [{sn}, {se}]
""" for n, e, sn, se in ((40.0, 50.0, 2.0, 22.0), (60.0, 50.0, 2.0, 22.0), (50.0, 40.0, 22.0, 2.0), (50.0, 60.0, 22.0, 2.0)))


def _scenario(tmp_path, name, points="[[80.0, 80.0]]", obstacles="", walls="", start=POSE):
    path = tmp_path / f"{name}.toml"
    path.write_text(HEAD.format(points=points, walls=walls, start=start) + obstacles)
    return str(path)


def test_an_obstacle_outside_the_world_is_refused(tmp_path, capsys):
    circle = '\n[[obstacles]]\nkind = "circle"\ncenter = [500.0, 50.0]\nradius = 5.0\n'
    path = _scenario(tmp_path, "circle", obstacles=circle)
    assert _fails(["plot", "--scenario", path], capsys) == (
        f"mapless plot: error: {path}: obstacles[0].center: the circle lies entirely outside the world "
        "(north 0 to 100, east 0 to 100)")
    polygon = '\n[[obstacles]]\nkind = "polygon"\npoints = [[-30.0, 10.0], [-30.0, 30.0], [-10.0, 20.0]]\n'
    line = _fails(["plot", "--scenario", _scenario(tmp_path, "polygon", obstacles=polygon)], capsys)
    assert "obstacles[0].points: the polygon lies entirely outside" in line
    # a pier from beyond the shore into the world is an obstacle in it
    pier = '\n[[obstacles]]\nkind = "box"\ncenter = [95.0, 50.0]\nsize = [30.0, 4.0]\n'
    assert main(["plot", "--scenario", _scenario(tmp_path, "pier", obstacles=pier), "--out", str(tmp_path / "p.png")]) == 0


def test_a_target_sealed_inside_obstacles_is_refused(tmp_path, capsys):
    path = _scenario(tmp_path, "ring", points="[[80.0, 80.0], [50.0, 50.0]]", obstacles=RING)
    assert _fails(["plot", "--scenario", path], capsys) == (
        f"mapless plot: error: {path}: targets.points[1]: the target [50, 50] is sealed off: no way from the start "
        "reaches it without the safety shell (radius 0.5 m) touching an obstacle or the wall")
    # without walls the vehicle may pass outside the world, but not into the pocket
    line = _fails(["plot", "--scenario", _scenario(tmp_path, "open", points="[[50.0, 50.0]]", obstacles=RING,
                                                   walls="walls = false")], capsys)
    assert "targets.points[0]" in line and "sealed off" in line
    # a start drawn per episode: every target must be reachable from the first
    line = _fails(["plot", "--scenario", _scenario(tmp_path, "rnd", points="[[80.0, 80.0], [50.0, 50.0]]",
                                                   obstacles=RING, start="random = true")], capsys)
    assert "targets.points[1]" in line and "from targets.points[0]" in line


def test_a_target_behind_a_gap_the_vehicle_fits_through_loads(tmp_path):
    from mapless.plant.scenario import load_scenario

    # the pocket's east side with a 3 m gap (the shell is 1 m across); the target 3 m inside, near a wall
    gapped = RING.replace("center = [50.0, 60.0]\nsize = [22.0, 2.0]",
                          "center = [44.25, 60.0]\nsize = [10.5, 2.0]\n\n[[obstacles]]\nkind = \"box\"\n"
                          "center = [55.75, 60.0]\nsize = [10.5, 2.0]")
    s = load_scenario(_scenario(tmp_path, "gap", points="[[80.0, 80.0], [50.0, 57.0]]", obstacles=gapped))
    assert len(s.obstacles) == 5 and s.target_points[1] == (50.0, 57.0)


def test_the_bundled_scenarios_load():
    from mapless.plant.scenario import bundled_scenarios, load_scenario

    assert {"training", "single-target", "multi-target"} <= set(bundled_scenarios())
    for name in bundled_scenarios():
        load_scenario(name)


# --------------------------------------------------------------------- check-policy ---
def _check_policy(path, capsys) -> list[str]:
    assert main(["check-policy", str(path)]) == 0
    return capsys.readouterr().out.strip().splitlines()


def _rows(lines) -> dict:
    """situation -> (surge, yaw) from check-policy's table."""
    out = {}
    for line in lines:
        m = re.match(r"^  (.+?)\s+surge ([+-]\d\.\d\d)  yaw ([+-]\d\.\d\d)  ", line)
        if m:
            out[m.group(1)] = (float(m.group(2)), float(m.group(3)))
    return out


def test_check_policy_prints_the_action_in_named_situations(tmp_path, capsys):
    pytest.importorskip("onnx")
    # the stand-in: surge 0.7 always, yaw = clip(4 y / |target|)
    rows = _rows(_check_policy(save(steer_model(), tmp_path / "steer.onnx"), capsys))
    assert set(rows) == {name for name, _ in probe_situations()}
    assert rows["open water, target 50 m ahead"] == (0.7, 0.0)
    assert rows["open water, target 50 m to starboard"] == (0.7, 1.0)
    assert rows["open water, target 50 m to port"] == (0.7, -1.0)


def test_check_policy_on_the_shipped_policy_says_what_it_does(capsys):
    lines = _check_policy(DEFAULT_POLICY, capsys)
    assert lines[0].startswith(f"ok: {DEFAULT_POLICY}") and "probe actions" not in "\n".join(lines)
    rows = _rows(lines)
    assert rows["open water, target 50 m ahead"][0] > 0.5  # it drives at a target ahead in open water
    assert rows["open water, target 50 m to starboard"][1] > 0.1 and rows["open water, target 50 m to port"][1] < -0.1
    assert "full ahead" in next(line for line in lines if "target 50 m ahead" in line and "open water" in line)


def test_the_wall_situations_are_what_the_sonars_would_read():
    obs = dict(probe_situations())
    ahead = obs["wall 4 m ahead, target 50 m beyond it"][:10]
    assert ahead[4] == ahead[5] == pytest.approx(4.0)  # the two cones that cover the bow
    assert ahead[0] == ahead[9] == 20.0  # the beam sonars see past a wall square ahead
    port = obs["wall 3 m to port, target 50 m ahead"][:10]
    assert port[0] == pytest.approx(3.0) and port[9] == 20.0


def test_a_model_without_the_metadata_names_the_real_export_command(tmp_path, capsys):
    pytest.importorskip("onnx")
    line = _fails(["check-policy", save(steer_model(metadata={}), tmp_path / "bare.onnx")], capsys)
    assert "`mapless export RUN --out FILE.onnx`" in line and "train export" not in line


def _fixed_batch(tmp_path, batch: int):
    onnx = pytest.importorskip("onnx")
    m = onnx.load(str(DEFAULT_POLICY))
    for vi in (*m.graph.input, *m.graph.output):
        dim = vi.type.tensor_type.shape.dim[0]
        dim.ClearField("dim_param")
        dim.dim_value = batch
    path = tmp_path / f"batch{batch}.onnx"
    onnx.save(m, str(path))
    return path


def test_a_fixed_batch_of_one_is_accepted_and_acts_as_the_shipped_policy(tmp_path, capsys):
    path = _fixed_batch(tmp_path, 1)
    lines = _check_policy(path, capsys)
    assert "batch fixed at 1" in lines[1]
    one, shipped = load_policy(path), load_policy(DEFAULT_POLICY)
    assert one.batch_one and not shipped.batch_one
    for _, obs in probe_situations():
        assert np.array_equal(one.act(obs), shipped.act(obs))


def test_a_fixed_batch_of_eight_is_refused_with_the_whole_reason(tmp_path, capsys):
    line = _fails(["check-policy", str(_fixed_batch(tmp_path, 8))], capsys)
    assert line.endswith("input 'observation' has shape [8, 15], expected [batch, 15] (batch symbolic, or 1 as onboard)")


def test_the_controller_flies_a_fixed_batch_model(tmp_path):
    """The onboard loop runs one observation a tick: the batch-1 model flies the same path."""
    from mapless.mavlink.sitl import run_sitl
    from mapless.plant.scenario import load_scenario

    runs = [run_sitl(load_scenario("single-target"), str(p) if p else None, out_dir=str(tmp_path / str(k)), png=False,
                     show_progress=False, controller_extra=("--max-time", "20"))
            for k, p in enumerate((_fixed_batch(tmp_path, 1), None))]
    assert runs[0]["ticks"] == runs[1]["ticks"] > 30
    assert runs[0]["distance_m"] == runs[1]["distance_m"] > 10.0


def test_policy_errors_from_onnxruntime_keep_their_details():
    from mapless.controller.policy import _runtime_message

    exc = RuntimeError("[ONNXRuntimeError] : 2 : INVALID_ARGUMENT : Got invalid dimensions for input: observation "
                       "for the following indices\n index: 0 Got: 64 Expected: 1\n Please fix either the inputs/outputs "
                       "or the model.")
    assert _runtime_message(exc).endswith("index: 0 Got: 64 Expected: 1 Please fix either the inputs/outputs or the model.")
