"""The FMU: validation, simulation, independence of instances, refusals, state, and equality
with the batch path."""
import os
import subprocess
import sys
import zipfile
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from mapless.plant.batch import INPUT_NAMES, BatchPlant
from mapless.plant.fmu import FmuPlant, PlantStepError, build_fmu, fmu_guid
from mapless.plant.native import variables

WORLD = {"walls": True, "world_north": 180.0, "world_east": 360.0,
         "obstacles": "box 90 200 4 40 30; circle 40 150 6; polygon 120 100 130 120 110 125",
         "initial_north": 90.0, "initial_east": 120.0, "initial_psi": 0.2}
NOISY = {"sonar_noise_std": 0.2, "sonar_dropout": 0.05, "ins_pos_std": 0.5, "ins_psi_std": 0.01,
         "ins_vel_std": 0.02, "ins_r_std": 0.005, "seed": 42}


def commands(n_steps, seed=0):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-0.2, 1.0, n_steps), rng.uniform(-1, 1, n_steps)])


def test_fmpy_validate_finds_no_problem(fmu_path):
    from fmpy.validation import validate_fmu

    assert validate_fmu(fmu_path) == []
    fmpy_cli = os.path.join(os.path.dirname(sys.executable), "fmpy")
    r = subprocess.run([fmpy_cli, "validate", fmu_path], capture_output=True, text=True)
    assert r.returncode == 0 and "No problems found" in r.stdout, r.stdout + r.stderr


def test_fmpy_simulate_runs_the_fmu(fmu_path):
    from fmpy import simulate_fmu

    res = simulate_fmu(fmu_path, stop_time=20.0, output_interval=0.5, start_values={"surge_cmd": 1.0},
                       output=["north", "u", "collided"])
    assert res["north"][-1] > 25.0  # accelerating north towards 2 m/s
    assert res["u"][-1] == pytest.approx(2.0, abs=0.1)


def z_start_text(fmu_path):
    with zipfile.ZipFile(fmu_path) as z:
        return z.read("resources/start_values.txt").decode()


def test_model_description_follows_the_variable_table(fmu_path):
    with zipfile.ZipFile(fmu_path) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
        assert any(n.startswith("binaries/linux64/mapless_auv") for n in z.namelist())
    start_text = z_start_text(fmu_path)
    assert root.get("guid") == fmu_guid(start_text)
    described = {sv.get("name"): sv for sv in root.iter("ScalarVariable")}
    table = variables()
    assert len(described) == len(table)
    for v in table:
        sv = described[v.name]
        assert int(sv.get("valueReference")) == v.vr
        assert sv.get("causality") == v.causality
        assert sv.find(v.type) is not None
    names = set(described)
    for required in ["surge_cmd", "yaw_cmd", "current_north", "current_east", "target_north", "target_east",
                     "target_radius", "north", "east", "psi", "u", "v", "r", "ins_north", "ins_east", "ins_psi",
                     "ins_u", "ins_v", "ins_r", "collided", "target_reached", "thrust_port", "thrust_starboard",
                     "min_clearance", "initial_north", "initial_east", "initial_psi", "world_north", "world_east",
                     "walls", "obstacles"] + [f"sonar_range[{i}]" for i in range(1, 11)]:
        assert required in names, required


def run_fmu(fmu_path, params, cmds, current=(0.0, 0.0), target=(150.0, 300.0, 3.0)):
    rows = []
    with FmuPlant(fmu_path, params) as f:
        for s, y in cmds:
            f.set_inputs(surge_cmd=s, yaw_cmd=y, current_north=current[0], current_east=current[1],
                         target_north=target[0], target_east=target[1], target_radius=target[2])
            f.step(0.5)
            rows.append(f.outputs())
    return rows


def test_fmu_and_batch_give_the_same_trajectory(fmu_path):
    params = {**WORLD, **NOISY}
    cmds = commands(120)
    fmu_rows = run_fmu(fmu_path, params, cmds, current=(-0.25, 0.05))
    plant = BatchPlant(1, params)
    plant.init()
    x = np.zeros((1, len(INPUT_NAMES)))
    x[0, 2:7] = (-0.25, 0.05, 150.0, 300.0, 3.0)
    for k, (s, y) in enumerate(cmds):
        x[0, 0:2] = (s, y)
        out = plant.step(x, 25)[0]
        for name, j in plant.index.items():
            assert out[j] == pytest.approx(fmu_rows[k][name], abs=1e-9), (k, name)


def test_instances_are_independent(fmu_path):
    cmds = commands(40, seed=3)
    alone_a = run_fmu(fmu_path, {**WORLD, "seed": 1, "ins_pos_std": 0.3}, cmds)
    alone_b = run_fmu(fmu_path, {**WORLD, "initial_east": 60.0, "seed": 2, "ins_pos_std": 0.3}, cmds[::-1])
    a = FmuPlant(fmu_path, {**WORLD, "seed": 1, "ins_pos_std": 0.3}, instance_name="a")
    b = FmuPlant(fmu_path, {**WORLD, "initial_east": 60.0, "seed": 2, "ins_pos_std": 0.3}, instance_name="b")
    try:
        for k in range(len(cmds)):
            for f, c in ((a, cmds[k]), (b, cmds[::-1][k])):
                f.set_inputs(surge_cmd=c[0], yaw_cmd=c[1], target_north=150.0, target_east=300.0, target_radius=3.0)
                f.step(0.5)
            assert a.outputs() == alone_a[k]
            assert b.outputs() == alone_b[k]
    finally:
        a.close()
        b.close()


def test_a_step_that_is_not_a_multiple_of_the_internal_step_is_refused(fmu_path):
    with FmuPlant(fmu_path) as f:
        with pytest.raises(PlantStepError, match="not a whole multiple of the internal step"):
            f.step(0.03)
        f.step(0.04)  # a multiple is fine, and the instance is still usable
        assert f.time == pytest.approx(0.04)


def test_nan_input_is_refused_with_its_name(fmu_path):
    with FmuPlant(fmu_path) as f:
        with pytest.raises(PlantStepError, match="surge_cmd is not a finite number"):
            f.set_inputs(surge_cmd=float("nan"))
        with pytest.raises(PlantStepError, match="target_radius"):
            f.set_inputs(target_radius=-1.0)


def test_bad_obstacle_parameter_is_refused_at_initialisation(fmu_path):
    with pytest.raises(Exception):
        FmuPlant(fmu_path, {"obstacles": "box 1 2 3"})


def test_wrong_guid_is_refused(fmu_path):
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(fmu_path)
    slave = FMU2Slave(guid="{00000000-0000-0000-0000-000000000000}", unzipDirectory=extract(fmu_path),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="x")
    with pytest.raises(Exception, match="[Ff]ailed to instantiate"):
        slave.instantiate()


def test_state_save_restore_and_serialisation(fmu_path):
    with FmuPlant(fmu_path, {**WORLD, **NOISY}) as f:
        f.set_inputs(surge_cmd=1.0, yaw_cmd=0.3)
        for _ in range(10):
            f.step()
        state = f.fmu.getFMUstate()
        blob = f.fmu.serializeFMUstate(state)
        t0 = f.time
        for _ in range(10):
            f.step()
        first = f.outputs()
        f.fmu.setFMUstate(state)
        f.time = t0
        for _ in range(10):
            f.step()
        assert f.outputs() == first
        restored = f.fmu.deSerializeFMUstate(blob)
        f.fmu.setFMUstate(restored)
        f.time = t0
        for _ in range(10):
            f.step()
        assert f.outputs() == first
        f.fmu.freeFMUstate(state)
        f.fmu.freeFMUstate(restored)


def test_scenario_start_values_become_the_fmu_defaults(tmp_path):
    path = build_fmu(str(tmp_path / "w.fmu"), start_values={"initial_north": 12.5, "obstacles": "circle 50 50 3"})
    with zipfile.ZipFile(path) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    starts = {sv.get("name"): sv[0].get("start") for sv in root.iter("ScalarVariable")}
    assert starts["initial_north"] == "12.5"
    assert starts["obstacles"] == "circle 50 50 3"
    with FmuPlant(path) as f:  # no parameters given: the FMU's own start values hold
        assert f.get("initial_north") == 12.5
        assert f.get("obstacles") == b"circle 50 50 3"
        assert f.outputs()["north"] == 12.5
