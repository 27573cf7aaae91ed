"""The AUV in OSP's libcosim (`mapless cosim`): the system folder, a run through libcosimpy
against fmpy driving the same two FMUs with the same fixed-step (Jacobi) master, libcosim's CSV
output, the tidal-current source's equations, and refusals of bad input."""
import math
import platform
import re
import shutil
import subprocess
import zipfile
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from mapless.cli import main
from mapless.cosim.current import FMU_NAME
from mapless.cosim.run import run_system
from mapless.cosim.system import (AUV, AUV_FMU, CONNECTIONS, LOGGED, OSP_NAMESPACE, TIDE, Commands, Tide,
                                  build_system)
from mapless.plant.fmu import WIN64_CC, FmuPlant
from mapless.plant.scenario import load_scenario

STEP = 0.5
DURATION = 60.0
# a tide that turns through a quarter ellipse in the run, so the AUV sees a changing current
TIDE_UNDER_TEST = Tide(semi_major=0.3, semi_minor=0.1, inclination_deg=30.0, phase_deg=20.0, period=240.0)
COMMANDS = Commands(surge=0.6, yaw=0.05)


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("multi-target")


@pytest.fixture(scope="module")
def system(tmp_path_factory, scenario):
    return build_system(tmp_path_factory.mktemp("cosim") / "sys", scenario, step=STEP,
                        tide=TIDE_UNDER_TEST, commands=COMMANDS)


@pytest.fixture(scope="module")
def cosim(system):
    return run_system(system, DURATION)


def fmpy_jacobi(system, scenario, steps):
    """The same two FMUs through fmpy (the project's FmuPlant), stepped as libcosim's fixed-step
    algorithm does: both FMUs step from t_k with the inputs they hold, then the tide's outputs at
    t_k+1 are copied to the AUV's inputs. Initial values are set in initialisation mode."""
    tide = FmuPlant(str(system / FMU_NAME), parameters=TIDE_UNDER_TEST.parameters(scenario), instance_name=TIDE)
    connected = {inp: tide.get(out) for out, inp in CONNECTIONS}
    auv = FmuPlant(str(system / AUV_FMU), parameters={**COMMANDS.inputs(scenario), **connected}, instance_name=AUV)
    try:
        rows_auv, rows_tide = [auv.outputs()], [tide.outputs()]
        for _ in range(steps):
            auv.step(STEP)
            tide.step(STEP)
            out = tide.outputs()
            auv.set_inputs(**{inp: out[o] for o, inp in CONNECTIONS})
            rows_auv.append(auv.outputs())
            rows_tide.append(out)
    finally:
        auv.close()
        tide.close()
    as_arrays = lambda rows: {k: np.array([r[k] for r in rows]) for k in rows[0]}  # noqa: E731
    return as_arrays(rows_auv), as_arrays(rows_tide)


def test_the_folder_is_what_cosim_run_reads(system, scenario):
    names = sorted(p.name for p in system.iterdir())
    assert names == sorted(["OspSystemStructure.xml", "LogConfig.xml", AUV_FMU, FMU_NAME])
    ns = {"osp": OSP_NAMESPACE}
    root = ET.parse(system / "OspSystemStructure.xml").getroot()
    initial = {(sim.get("name"), v.get("variable")): float(v.find("osp:Real", ns).get("value"))
               for sim in root.iterfind("osp:Simulators/osp:Simulator", ns)
               for v in sim.iterfind("osp:InitialValues/osp:InitialValue", ns)}
    target_n, target_e = scenario.target_points[0]
    assert initial == {
        (AUV, "surge_cmd"): 0.6, (AUV, "yaw_cmd"): 0.05, (AUV, "target_north"): target_n,
        (AUV, "target_east"): target_e, (AUV, "target_radius"): scenario.target_radius,
        (TIDE, "mean_north"): scenario.current_north, (TIDE, "mean_east"): scenario.current_east,
        (TIDE, "semi_major"): 0.3, (TIDE, "semi_minor"): 0.1, (TIDE, "inclination_deg"): 30.0,
        (TIDE, "phase_deg"): 20.0, (TIDE, "period"): 240.0}
    connections = [tuple((v.get("simulator"), v.get("name")) for v in c.iterfind("osp:Variable", ns))
                   for c in root.iterfind("osp:Connections/osp:VariableConnection", ns)]
    assert connections == [((TIDE, "current_north"), (AUV, "current_north")),
                           ((TIDE, "current_east"), (AUV, "current_east"))]
    assert float(root.find("osp:BaseStepSize", ns).text) == STEP


def test_libcosim_matches_fmpy_bit_for_bit(system, scenario, cosim):
    steps = int(DURATION / STEP)
    assert len(cosim.time) == steps + 1
    np.testing.assert_array_equal(cosim.time, np.arange(steps + 1) * STEP)
    ref_auv, ref_tide = fmpy_jacobi(system, scenario, steps)
    for sim, ref in ((AUV, ref_auv), (TIDE, ref_tide)):
        for name, values in cosim.outputs[sim].items():
            np.testing.assert_array_equal(values, ref[name], err_msg=f"{sim}.{name}")
    # the comparison has something to compare: a turning current and a moving, turning AUV
    turned = np.degrees(np.unwrap(np.radians(cosim.outputs[TIDE]["current_direction_deg"])))
    assert np.ptp(turned) > 30.0
    auv = cosim.outputs[AUV]
    assert math.hypot(auv["north"][-1] - auv["north"][0], auv["east"][-1] - auv["east"][0]) > 30.0
    assert np.ptp(auv["psi"]) > 1.0
    assert cosim.final_flags[AUV] == {"collided": bool(ref_auv["collided"][-1]),
                                      "target_reached": bool(ref_auv["target_reached"][-1])}


def test_the_auv_drifts_with_the_tide(system, cosim):
    """The connection carries the current: with the same commands in still water the AUV ends
    elsewhere, displaced by the sum of the current held over each step. The plant integrates
    the velocity relative to the water and adds the current to the ground velocity only
    (docs/plant.md, the paper's Eq. 15), so this holds to rounding (2e-13 m measured)."""
    still = build_system(system.parent / "still", load_scenario("multi-target"), step=STEP,
                         tide=Tide(semi_major=0.0), commands=COMMANDS)
    calm = run_system(still, DURATION).outputs[AUV]
    tide = cosim.outputs[TIDE]
    drift_n = np.sum(tide["current_north"][:-1]) * STEP  # the current held over each step
    drift_e = np.sum(tide["current_east"][:-1]) * STEP
    moved_n = cosim.outputs[AUV]["north"][-1] - calm["north"][-1]
    moved_e = cosim.outputs[AUV]["east"][-1] - calm["east"][-1]
    assert math.hypot(drift_n, drift_e) > 5.0
    assert moved_n == pytest.approx(drift_n, abs=1e-9)
    assert moved_e == pytest.approx(drift_e, abs=1e-9)


def test_csv_holds_libcosims_values(system, cosim):
    """libcosim's own file observer, as LogConfig.xml configures it (20 fixed decimals: 17
    significant digits from 1e-3 up, so those read back bit for bit; smaller ones to 5e-21)."""
    for sim in (AUV, TIDE):
        table = np.genfromtxt(system / "results" / f"{sim}.csv", delimiter=",", names=True, deletechars="")
        assert len(table) == len(cosim.time)
        np.testing.assert_array_equal(table["Time"], cosim.time)
        for name in LOGGED[sim]:
            if name not in cosim.outputs[sim]:
                continue  # an input or a Boolean
            column, values = table[name], cosim.outputs[sim][name]
            big = np.abs(values) >= 1e-3
            np.testing.assert_array_equal(column[big], values[big], err_msg=f"{sim}.{name}")
            np.testing.assert_allclose(column[~big], values[~big], rtol=0, atol=5e-21, err_msg=f"{sim}.{name}")
    auv = np.genfromtxt(system / "results" / f"{AUV}.csv", delimiter=",", names=True, deletechars="")
    tide = np.genfromtxt(system / "results" / f"{TIDE}.csv", delimiter=",", names=True, deletechars="")
    assert bool(auv["collided"][-1]) == cosim.final_flags[AUV]["collided"]
    np.testing.assert_array_equal(auv["surge_cmd"], COMMANDS.surge)
    # the AUV's current input: the tide's output at initialisation, then after each step the
    # value it held through that step, the tide's output at the step's start (Jacobi coupling)
    for out, inp in CONNECTIONS:
        assert auv[inp][0] == tide[out][0]
        np.testing.assert_array_equal(auv[inp][1:], tide[out][:-1])


def test_libcosim_starts_from_the_scenarios_pose(scenario, cosim):
    """The AUV FMU's declared start values (the scenario's start pose) are what libcosim flies
    from: FMI 2.0 has the FMU hold them, and the system structure does not repeat them."""
    auv = cosim.outputs[AUV]
    assert (auv["north"][0], auv["east"][0]) == (scenario.start_north, scenario.start_east)
    assert auv["psi"][0] == pytest.approx(math.radians(scenario.start_heading_deg), abs=1e-12)


def test_tide_follows_the_ellipse(tmp_path):
    """Eq. (C1)-(C3) at two phases, worked by hand: at theta = 0 the stream is the semi-major
    axis along the inclination; a quarter period later it is the semi-minor axis, 90 degrees
    counter-clockwise; the mean flow adds to both."""
    from mapless.cosim.current import build_current_fmu

    params = {"mean_north": 0.1, "mean_east": -0.05, "semi_major": 0.3, "semi_minor": 0.1,
              "inclination_deg": 30.0, "phase_deg": 0.0, "period": 120.0}
    with FmuPlant(build_current_fmu(str(tmp_path / FMU_NAME)), parameters=params) as tide:
        at0 = tide.outputs()
        tide.step(30.0)
        at_quarter = tide.outputs()
    assert at0["current_north"] == pytest.approx(0.1 + 0.3 * math.sqrt(3) / 2, abs=1e-15)
    assert at0["current_east"] == pytest.approx(-0.05 + 0.3 * 0.5, abs=1e-15)
    assert at_quarter["current_north"] == pytest.approx(0.1 + 0.1 * 0.5, abs=1e-15)
    assert at_quarter["current_east"] == pytest.approx(-0.05 - 0.1 * math.sqrt(3) / 2, abs=1e-15)
    assert at0["current_speed"] == pytest.approx(math.hypot(0.1 + 0.15 * math.sqrt(3), 0.1), abs=1e-15)
    assert at_quarter["current_direction_deg"] == pytest.approx(
        math.degrees(math.atan2(-0.05 - 0.05 * math.sqrt(3), 0.15)) + 360.0, abs=1e-12)


def test_tide_fmu_passes_fmpy_validation(system):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(system / FMU_NAME)) == []


@pytest.mark.skipif(platform.system() != "Linux", reason="the tide FMU carries a linux64 binary only")
def test_the_tide_binary_needs_no_glibc_newer_than_manylinux2014():
    from mapless.cosim.current import library_path

    dump = subprocess.run(["objdump", "-T", library_path()], capture_output=True, text=True, check=True).stdout
    versions = {tuple(int(p) for p in v.split(".")) for v in re.findall(r"GLIBC_([0-9.]+)", dump)}
    assert max(versions) <= (2, 17), sorted(versions)  # hypot@GLIBC_2.35 made it 2.35


@pytest.mark.skipif(shutil.which(WIN64_CC) is None, reason=f"needs the mingw-w64 cross compiler {WIN64_CC} "
                    "(Debian: apt-get install gcc-mingw-w64-x86-64; .ci/run installs it where it can)")
def test_the_win64_tide_exports_what_the_linux64_one_does(tmp_path):
    """The win64 DLL (for OSP's cosim on Windows): the same 34 fmi2 functions as the linux64
    binary that libcosim and fmpy run above, and nothing beyond Windows' own C runtime."""
    from mapless.cosim.current import MODEL_IDENTIFIER, build_current_fmu, library_path

    path = build_current_fmu(str(tmp_path / FMU_NAME), ("win64",))
    member = f"binaries/win64/{MODEL_IDENTIFIER}.dll"
    with zipfile.ZipFile(path) as z:
        assert [n for n in z.namelist() if n.startswith("binaries/")] == [member]
        z.extract(member, tmp_path)
    dump = subprocess.run(["x86_64-w64-mingw32-objdump", "-p", str(tmp_path / member)],
                          capture_output=True, text=True, check=True).stdout
    exported = set(re.findall(r"\]\s+(fmi2\w+)\s*$", dump, flags=re.M))
    linux = subprocess.run(["objdump", "-T", library_path()], capture_output=True, text=True, check=True).stdout
    assert len(exported) == 34 and exported == set(re.findall(r"\s(fmi2\w+)\s*$", linux, flags=re.M))
    assert {d.lower() for d in re.findall(r"DLL Name: (\S+)", dump)} <= {"kernel32.dll", "msvcrt.dll"}


def test_cli_builds_and_runs(tmp_path, capsys):
    out = tmp_path / "sys"
    assert main(["cosim", "build", "--scenario", "multi-target", "--out", str(out), "--run", "5"]) == 0
    text = capsys.readouterr().out
    assert "auv: t = 5 s" in text and "libcosim: 10 steps" in text
    assert (out / "results" / "auv.csv").exists() and (out / "results" / "tide.csv").exists()
    assert main(["cosim", "run", str(out), "-d", "2", "--output-dir", str(tmp_path / "again")]) == 0
    assert len((tmp_path / "again" / "auv.csv").read_text().splitlines()) == 1 + 5


@pytest.mark.parametrize("argv, names", [
    (["build", "--scenario", "multi-target", "--step", "0.03"], "--step 0.03"),
    (["build", "--scenario", "multi-target", "--surge", "1.5"], "--surge 1.5"),
    (["build", "--scenario", "multi-target", "--tide-semi-minor", "0.5"], "--tide-semi-minor"),
    (["build", "--scenario", "multi-target", "--tide-period", "nan"], "--tide-period"),
    (["build", "--scenario", "multi-target", "--run", "-5"], "--run -5"),
    (["build", "--scenario", "multi-target", "--platforms", "source"], "--platforms source"),
    (["build", "--scenario", "nowhere", "--run", "5"], "nowhere"),
    (["run", "{tmp}", "-d", "1"], "no OspSystemStructure.xml"),
])
def test_bad_input_is_one_line(tmp_path, capsys, argv, names):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    if argv[0] == "build":
        argv += ["--out", str(tmp_path / "sys")]
    assert main(["cosim", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and names in err, err


def test_run_refuses_a_duration_off_the_step(system, tmp_path, capsys):
    assert main(["cosim", "run", str(system), "-d", "0.3", "--output-dir", str(tmp_path)]) == 2
    assert "--duration 0.3" in capsys.readouterr().err


def test_without_libcosimpy_one_line_names_the_cosim_extra(system):
    """`pip install mapless` has no libcosimpy: `mapless cosim run` says which extra brings it."""
    import sys
    import tomllib
    from pathlib import Path

    extras = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert any(d.startswith("libcosimpy") for d in extras["cosim"])
    code = "import sys; sys.modules['libcosimpy'] = None; from mapless.cli import main; sys.exit(main(sys.argv[1:]))"
    r = subprocess.run([sys.executable, "-c", code, "cosim", "run", str(system), "-d", "1"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install 'mapless[cosim]'" in lines[0], r.stderr
