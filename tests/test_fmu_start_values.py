"""An FMU holds its declared start values (FMI 2.0 section 2.2.7) in every importer, and the rest of
issue 25's first list: a GUID per set of start values, values before initialisation, min/max,
the longest step, checked state bytes, the logger's format, psi wrapped, the file's mode and
`--out` naming a directory."""
import ctypes
import math
import os
import time
import zipfile
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from mapless.cli import main
from mapless.errors import UserError
from mapless.plant.batch import BatchPlant
from mapless.plant.fmu import FmuPlant, PlantStepError, build_fmu
from mapless.plant.scenario import load_scenario


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("multi-target")


@pytest.fixture(scope="module")
def scenario_fmu(tmp_path_factory, scenario):
    return build_fmu(str(tmp_path_factory.mktemp("scn") / "multi.fmu"), scenario)


def batch_start(params):
    """The batch path's outputs at initialisation: the truth the FMU must start from."""
    plant = BatchPlant(1, params)
    plant.init()
    out = plant.step(np.zeros((1, 7)), 0)[0]
    return {name: out[j] for name, j in plant.index.items()}


def described(fmu_path):
    with zipfile.ZipFile(fmu_path) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    return root, {sv.get("name"): sv for sv in root.iter("ScalarVariable")}


# ---------------------------------------------------------------- fmpy, three ways ----
@pytest.mark.parametrize("apply_defaults", [False, True])
def test_fmpy_simulate_flies_the_scenario_from_its_start(scenario_fmu, scenario, apply_defaults):
    from fmpy import simulate_fmu

    expect = batch_start(scenario.plant_parameters())
    res = simulate_fmu(scenario_fmu, stop_time=40.0, output_interval=0.5, apply_default_start_values=apply_defaults,
                       start_values={"surge_cmd": 1.0},
                       output=["north", "east", "clearance", "collided", "sonar_range[5]", "sonar_range[6]"])
    assert res["east"][0] == scenario.start_east == 15.0
    assert res["north"][0] == scenario.start_north
    assert res["clearance"][0] == expect["clearance"]
    # flying east it sees and strikes the scenario's first box (north 62..98 at east 58..62)
    assert res["sonar_range[5]"].min() < 20.0
    assert res["collided"][-1] and 40.0 < res["east"][-1] < 100.0


def test_fmu_plant_without_parameters_holds_the_scenario(scenario_fmu, scenario):
    with FmuPlant(scenario_fmu) as f:
        assert f.get("initial_east") == 15.0
        assert f.get("obstacles").decode() == scenario.obstacles_string()
        assert f.outputs()["east"] == 15.0


# ------------------------------------------------------- a plain ctypes importer ----
LOGGER = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p)


class Callbacks(ctypes.Structure):
    _fields_ = [("logger", LOGGER), ("allocateMemory", ctypes.c_void_p), ("freeMemory", ctypes.c_void_p),
                ("stepFinished", ctypes.c_void_p), ("componentEnvironment", ctypes.c_void_p)]


class PlainImporter:
    """The FMI 2.0 C API through ctypes alone: the logger prints the message as given (it does not
    format), as many importers do."""

    def __init__(self, fmu_path, tmp_path):
        with zipfile.ZipFile(fmu_path) as z:
            z.extractall(tmp_path)
        self.root, sv = described(fmu_path)
        self.vr = {name: int(v.get("valueReference")) for name, v in sv.items()}
        self.resources = (tmp_path / "resources").as_uri()
        self.so = ctypes.CDLL(str(tmp_path / "binaries" / "linux64" / "mapless_auv.so"))
        self.so.fmi2Instantiate.restype = ctypes.c_void_p
        self.so.fmi2Instantiate.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                                            ctypes.POINTER(Callbacks), ctypes.c_int, ctypes.c_int]
        for fn in ("fmi2SetupExperiment", "fmi2EnterInitializationMode", "fmi2ExitInitializationMode",
                   "fmi2GetReal", "fmi2SetReal", "fmi2DoStep", "fmi2FreeInstance", "fmi2DeSerializeFMUstate"):
            getattr(self.so, fn).restype = ctypes.c_int
        self.so.fmi2FreeInstance.restype = None
        self.messages = []
        self._logger = LOGGER(lambda env, name, status, cat, msg: self.messages.append(msg.decode()))
        self.cb = Callbacks(self._logger, None, None, None, None)

    def instantiate(self, guid=None, resources=None):
        c = self.so.fmi2Instantiate(b"plain", 1, (guid or self.root.get("guid")).encode(),
                                    (self.resources if resources is None else resources).encode(),
                                    ctypes.byref(self.cb), 0, 0)
        return ctypes.c_void_p(c) if c else None

    def get(self, c, *names):
        vrs = (ctypes.c_uint * len(names))(*[self.vr[n] for n in names])
        out = (ctypes.c_double * len(names))()
        assert self.so.fmi2GetReal(c, vrs, len(names), out) == 0, self.messages
        return list(out)


def test_a_plain_ctypes_importer_gets_the_start_values(scenario_fmu, scenario, tmp_path):
    imp = PlainImporter(scenario_fmu, tmp_path)
    c = imp.instantiate()
    assert c, imp.messages
    try:
        # before initialisation: the parameters' start values, and the initial outputs computed from them
        assert imp.get(c, "initial_east", "initial_north") == [15.0, scenario.start_north]
        assert imp.so.fmi2SetupExperiment(c, 0, ctypes.c_double(0), ctypes.c_double(0), 0, ctypes.c_double(0)) == 0
        assert imp.so.fmi2EnterInitializationMode(c) == 0
        assert imp.get(c, "east", "north") == [15.0, scenario.start_north]
        assert imp.so.fmi2ExitInitializationMode(c) == 0
        cmd = (ctypes.c_uint * 1)(imp.vr["surge_cmd"])
        assert imp.so.fmi2SetReal(c, cmd, 1, (ctypes.c_double * 1)(1.0)) == 0
        sonar = []
        for k in range(80):
            assert imp.so.fmi2DoStep(c, ctypes.c_double(0.5 * k), ctypes.c_double(0.5), 1) == 0, imp.messages
            sonar.append(imp.get(c, "sonar_range[5]")[0])
        east, min_clearance = imp.get(c, "east", "min_clearance")
        assert 40.0 < east < 100.0 and min(sonar) < 20.0
        assert min_clearance < 0.5  # it struck the scenario's box: the obstacles are the FMU's
    finally:
        imp.so.fmi2FreeInstance(c)


def test_without_its_resources_the_fmu_refuses_to_instantiate(scenario_fmu, tmp_path):
    imp = PlainImporter(scenario_fmu, tmp_path)
    assert imp.instantiate(resources="") is None
    assert "fmuResourceLocation is empty" in imp.messages[-1]
    assert imp.instantiate(resources=(tmp_path / "nowhere").as_uri()) is None
    assert "cannot open" in imp.messages[-1] and "nowhere" in imp.messages[-1]


def test_the_guid_mismatch_message_is_formatted_text(scenario_fmu, tmp_path):
    imp = PlainImporter(scenario_fmu, tmp_path)
    wrong = "{%s%n%d-0000-0000-0000-000000000000}"
    assert imp.instantiate(guid=wrong) is None
    msg = imp.messages[-1]
    # a logger that prints the message as given reads the whole text, the '%' doubled as for printf
    assert "%%s%%n%%d" in msg and imp.root.get("guid") in msg and "different builds" in msg
    # and through fmpy's printf-style proxy the GUID comes out as it was given
    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave

    seen = []
    plant = FmuPlant.__new__(FmuPlant)
    cb = plant._callbacks(lambda env, name, status, cat, message: seen.append(message.decode()))
    slave = FMU2Slave(guid=wrong, unzipDirectory=extract(scenario_fmu), modelIdentifier="mapless_auv", instanceName="x")
    with pytest.raises(Exception, match="[Ff]ailed to instantiate"):
        slave.instantiate(callbacks=cb)
    assert any(wrong in m and "%%" not in m for m in seen), seen


# --------------------------------------------------------------------- libcosim ----
def test_libcosim_flies_the_scenario_from_its_start(scenario_fmu, scenario):
    libcosim = pytest.importorskip("libcosimpy.CosimExecution")
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    _, sv = described(scenario_fmu)
    execution = libcosim.CosimExecution.from_step_size(step_size=int(0.5e9))
    index = execution.add_local_slave(CosimLocalSlave(fmu_path=scenario_fmu, instance_name="auv"))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    assert execution.step(1)
    east, north = observer.last_real_values(index, [int(sv["east"].get("valueReference")),
                                                    int(sv["north"].get("valueReference"))])
    assert east == pytest.approx(15.0, abs=0.1) and north == pytest.approx(scenario.start_north, abs=0.1)


# ------------------------------------------------------------------------- GUID ----
def test_every_set_of_start_values_has_its_own_guid(tmp_path):
    a = build_fmu(str(tmp_path / "a.fmu"), load_scenario("multi-target"))
    b = build_fmu(str(tmp_path / "b.fmu"), load_scenario("single-target"))
    a2 = build_fmu(str(tmp_path / "a2.fmu"), load_scenario("multi-target"))
    moved = build_fmu(str(tmp_path / "m.fmu"), load_scenario("multi-target"), start_values={"initial_east": 16.0})
    guids = [described(p)[0].get("guid") for p in (a, b, a2, moved)]
    assert guids[0] == guids[2]  # the same start values, the same GUID
    assert len({guids[0], guids[1], guids[3]}) == 3


def test_an_edited_start_value_file_is_refused(scenario_fmu, tmp_path):
    imp = PlainImporter(scenario_fmu, tmp_path)
    text = (tmp_path / "resources" / "start_values.txt").read_text()
    (tmp_path / "resources" / "start_values.txt").write_text(text.replace("initial_east 15.0", "initial_east 180.0"))
    assert imp.instantiate() is None
    assert "does not match" in imp.messages[-1]


# ------------------------------------------------------------------------ min/max ----
def test_inputs_and_parameters_declare_min_and_max(fmu_path):
    _, sv = described(fmu_path)
    assert (sv["surge_cmd"][0].get("min"), sv["surge_cmd"][0].get("max")) == ("-0.2", "1.0")
    assert (sv["yaw_cmd"][0].get("min"), sv["yaw_cmd"][0].get("max")) == ("-1.0", "1.0")
    assert sv["target_radius"][0].get("min") == "0.0"
    assert sv["sonar_dropout"][0].get("max") == "1.0"


def test_a_surge_command_below_its_min_is_discarded_and_the_fmu_unchanged(fmu_path):
    with FmuPlant(fmu_path) as f:
        f.set_inputs(surge_cmd=-0.2)
        f.step()
        thrust = f.outputs()["thrust_port"] + f.outputs()["thrust_starboard"]
        assert thrust == pytest.approx(-0.4 * 98.0665)  # the paper's full reverse: -0.2 of 2 F
        with pytest.raises(PlantStepError, match=r"surge_cmd to -1: outside its range \[-0.2, 1\]"):
            f.set_inputs(yaw_cmd=0.5, surge_cmd=-1.0)
        assert f.get("surge_cmd") == -0.2 and f.get("yaw_cmd") == 0.0  # the whole call undone
        f.step()  # and the instance goes on
        assert f.outputs()["thrust_port"] + f.outputs()["thrust_starboard"] == pytest.approx(thrust)


def test_a_start_value_outside_its_range_is_refused_when_writing(tmp_path):
    with pytest.raises(UserError, match="sonar_dropout = 1.5: outside its range"):
        build_fmu(str(tmp_path / "x.fmu"), start_values={"sonar_dropout": 1.5})
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ longest step ----
def test_a_step_longer_than_max_communication_step_is_refused_at_once(fmu_path):
    with FmuPlant(fmu_path) as f:
        t0 = time.perf_counter()
        with pytest.raises(PlantStepError, match=r"longer than max_communication_step = 60 s"):
            f.step(1e4)
        assert time.perf_counter() - t0 < 5.0  # refused, not run (a 1e4 s step took minutes)
        f.time = 0.0
        f.step(60.0)  # the limit itself is fine
        assert f.outputs()["north"] == pytest.approx(90.0, abs=1e-9)
    with FmuPlant(fmu_path, {"max_communication_step": 120.0}) as f:
        f.step(100.0)  # a parameter: a user who wants longer steps raises it


# --------------------------------------------------------------- serialised state ----
def test_deserialised_state_is_checked(fmu_path):
    with FmuPlant(fmu_path, {"sonar_noise_std": 0.1, "seed": 3}) as f:
        f.set_inputs(surge_cmd=1.0, yaw_cmd=0.3)
        f.step()
        state = f.fmu.getFMUstate()
        blob = bytes(f.fmu.serializeFMUstate(state))
        rng = np.random.default_rng(0)
        for junk, reason in [(rng.bytes(384), "bytes, but this binary's states are"),
                             (rng.bytes(len(blob)), "not a mapless_auv state"),
                             (blob[:100] + bytes([blob[100] ^ 1]) + blob[101:], "checksum mismatch"),
                             (blob[:-1] + bytes([blob[-1] ^ 0x80]), "checksum mismatch")]:
            f.messages.clear()
            with pytest.raises(Exception):
                f.fmu.deSerializeFMUstate(junk)
            assert reason in f.messages[-1], (reason, f.messages)
        restored = f.fmu.deSerializeFMUstate(blob)  # the real bytes still restore
        f.fmu.setFMUstate(restored)
        f.fmu.freeFMUstate(state)
        f.fmu.freeFMUstate(restored)


# -------------------------------------------------------------------------- psi ----
def test_psi_is_wrapped_to_minus_pi_pi(fmu_path):
    with FmuPlant(fmu_path, {"initial_psi": 3.0, "ins_psi_std": 0.01, "seed": 1}) as f:
        f.set_inputs(surge_cmd=1.0, yaw_cmd=1.0)  # circles at 0.138 rad/s
        psi, ins_psi = [], []
        for _ in range(200):
            f.step()
            psi.append(f.outputs()["psi"])
            ins_psi.append(f.outputs()["ins_psi"])
    psi, ins_psi = np.array(psi), np.array(ins_psi)
    for a in (psi, ins_psi):
        assert np.all(a > -math.pi) and np.all(a <= math.pi)
    assert np.unwrap(psi)[-1] - 3.0 > 4 * math.pi  # it did turn twice round
    assert np.max(np.abs(np.diff(np.unwrap(psi)))) < 0.1  # and continuously


# --------------------------------------------------------------------- the file ----
@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600)])
def test_the_fmu_is_written_with_the_umask_mode(tmp_path, umask, mode):
    old = os.umask(umask)
    try:
        path = build_fmu(str(tmp_path / "m.fmu"))
    finally:
        os.umask(old)
    assert os.stat(path).st_mode & 0o777 == mode


def test_out_naming_a_directory_is_one_clear_error(tmp_path, capsys):
    target = tmp_path / "dir.fmu"
    target.mkdir()
    assert main(["fmu", "--out", str(target)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--out" in err and "is a directory" in err
    with pytest.raises(UserError, match="is a directory"):
        build_fmu(str(target))
    assert list(target.iterdir()) == [] and sorted(p.name for p in tmp_path.iterdir()) == ["dir.fmu"]
