"""What goes into the FMU: the linux64 binary (and the glibc it needs), a win64 binary cross-built
with mingw-w64, and the sources with buildDescription.xml, from which fmpy builds a binary that
runs bit for bit as the shipped one (issue 25, part 2)."""
import os
import platform
import re
import shutil
import subprocess
import zipfile
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from mapless.cli import main
from mapless.errors import UserError
from mapless.plant.fmu import (FMU_SOURCES, WIN64_CC, FmuPlant, available_platforms, build_fmu, parse_platforms,
                               sources_guid)
from mapless.plant.native import guid, library_path
from mapless.plant.scenario import load_scenario

linux_only = pytest.mark.skipif(platform.system() != "Linux", reason="the shipped binary here is linux64")
NOISY = {"sonar_noise_std": 0.2, "sonar_dropout": 0.05, "ins_pos_std": 0.5, "ins_psi_std": 0.01,
         "ins_vel_std": 0.02, "ins_r_std": 0.005, "seed": 42}


def fmi2_cosimulation_functions():
    """The functions fmi2Functions.h declares for a co-simulation FMU: the common ones and the
    co-simulation ones (a co-simulation-only FMU need not export Model Exchange's)."""
    import fmpy

    text = open(os.path.join(os.path.dirname(fmpy.__file__), "c-code", "fmi2Functions.h")).read()
    me_start = text.rindex("Functions for FMI2 for Model Exchange")  # the declarations, after the macros
    cs_start = text.rindex("Functions for FMI2 for Co-Simulation")
    declared = r"FMI2_Export\s+fmi2\w+TYPE\s+(fmi2\w+);"
    return sorted(set(re.findall(declared, text[:me_start])) | set(re.findall(declared, text[cs_start:])))


def test_the_sources_are_those_the_library_was_built_from():
    # CMakeLists.txt hashes the same files in the same order: a list that drifts fails here
    assert sources_guid() == guid()


def test_a_source_fmu_has_sources_and_a_valid_build_description(tmp_path):
    from lxml import etree
    import fmpy
    from fmpy.validation import validate_fmu

    path = build_fmu(str(tmp_path / "src.fmu"), platforms=("source",))
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
        bd = z.read("sources/buildDescription.xml")
        md = ET.fromstring(z.read("modelDescription.xml"))
    assert not any(n.startswith("binaries/") for n in names)
    assert {f"sources/{f}" for f in FMU_SOURCES} | {"sources/auv_guid.h", "sources/auv_variables.h"} <= names
    schema = etree.XMLSchema(file=os.path.join(os.path.dirname(fmpy.__file__), "schema", "fmi3", "fmi3BuildDescription.xsd"))
    root = etree.fromstring(bd)
    assert schema.validate(root), schema.error_log
    assert [f.get("name") for f in root.iter("SourceFile")] == list(FMU_SOURCES)
    assert [f.get("name") for f in md.iter("File")] == list(FMU_SOURCES)  # FMI 2.0's own SourceFiles list
    assert validate_fmu(path) == []


@linux_only
@pytest.mark.skipif(shutil.which("cmake") is None or shutil.which("gcc") is None, reason="needs cmake and gcc")
def test_the_source_fmu_builds_with_fmpy_and_runs_bit_identically(tmp_path):
    from fmpy.build import build_platform_binary

    scenario = load_scenario("multi-target")
    shipped = build_fmu(str(tmp_path / "bin.fmu"), scenario, start_values=NOISY)
    source = build_fmu(str(tmp_path / "src.fmu"), scenario, start_values=NOISY, platforms=("source",))
    unzipped = tmp_path / "unzipped"
    with zipfile.ZipFile(source) as z:
        z.extractall(unzipped)
    (tmp_path / "build").mkdir()
    build_platform_binary(unzipped, build_dir=tmp_path / "build")  # fmpy's CMake project for source FMUs
    built = unzipped / "binaries" / "linux64" / "mapless_auv.so"
    assert built.exists()
    rebuilt = tmp_path / "rebuilt.fmu"
    with zipfile.ZipFile(rebuilt, "w") as z:
        for f in sorted(unzipped.rglob("*")):
            if f.is_file():
                z.write(f, f.relative_to(unzipped).as_posix())
    rng = np.random.default_rng(7)
    cmds = np.column_stack([rng.uniform(-0.2, 1.0, 240), rng.uniform(-1, 1, 240)])
    runs = []
    for path in (shipped, str(rebuilt)):
        rows = []
        with FmuPlant(path) as f:
            for s, y in cmds:
                f.set_inputs(surge_cmd=s, yaw_cmd=y, current_north=-0.2, current_east=0.1)
                f.step()
                rows.append(list(f.outputs().values()))
        runs.append(np.array(rows))
    assert runs[0].shape == (240, 28)
    assert np.array_equal(runs[0], runs[1])  # bit for bit, sensor noise (Box-Muller's log) included


@pytest.mark.skipif(shutil.which(WIN64_CC) is None, reason=f"needs the mingw-w64 cross compiler {WIN64_CC} "
                    "(Debian: apt-get install gcc-mingw-w64-x86-64; .ci/run installs it where it can)")
def test_the_win64_binary_exports_every_fmi2_function(tmp_path):
    path = build_fmu(str(tmp_path / "w.fmu"), platforms=("win64",))
    with zipfile.ZipFile(path) as z:
        assert "binaries/win64/mapless_auv.dll" in z.namelist()
        z.extract("binaries/win64/mapless_auv.dll", tmp_path)
    dll = tmp_path / "binaries" / "win64" / "mapless_auv.dll"
    objdump = shutil.which("x86_64-w64-mingw32-objdump")
    assert objdump, "mingw-w64's binutils come with its compiler"
    dump = subprocess.run([objdump, "-p", str(dll)], capture_output=True, text=True, check=True).stdout
    assert "pei-x86-64" in dump
    exported = set(re.findall(r"\]\s+(fmi2\w+)\s*$", dump, flags=re.M))
    wanted = set(fmi2_cosimulation_functions())
    assert len(wanted) == 34 and wanted <= exported, wanted - exported
    if platform.system() == "Linux":  # the same fmi2 functions as the linux64 binary
        linux = subprocess.run(["objdump", "-T", library_path()], capture_output=True, text=True).stdout
        assert exported == set(re.findall(r"\s(fmi2\w+)\s*$", linux, flags=re.M))
    # it needs nothing beyond Windows' own C runtime and kernel
    dlls = {d.lower() for d in re.findall(r"DLL Name: (\S+)", dump)}
    assert dlls <= {"kernel32.dll", "msvcrt.dll"} or all(d.startswith("api-ms-win-crt") or d in
                                                          ("kernel32.dll", "msvcrt.dll") for d in dlls), dlls


@linux_only
@pytest.mark.skipif(shutil.which("objdump") is None, reason="needs binutils' objdump")
def test_the_linux64_binary_needs_no_glibc_newer_than_manylinux2014():
    dump = subprocess.run(["objdump", "-T", library_path()], capture_output=True, text=True, check=True).stdout
    versions = {tuple(int(p) for p in v.split(".")) for v in re.findall(r"GLIBC_([0-9.]+)", dump)}
    assert max(versions) <= (2, 17), sorted(versions)  # log@GLIBC_2.29 made it 2.29
    assert not re.search(r"\blog\b.*2\.29|2\.29.*\blog\b", dump)


def test_platforms_are_checked(monkeypatch, tmp_path):
    assert parse_platforms("source") == ("source",)
    with pytest.raises(UserError, match="unknown platform 'win32'"):
        parse_platforms("linux64,win32")
    with pytest.raises(UserError, match="no platform given"):
        parse_platforms(" , ")
    monkeypatch.setenv("PATH", str(tmp_path))  # no cross compiler on PATH
    if platform.system() != "Windows":
        with pytest.raises(UserError, match=f"--platforms win64: the cross compiler {WIN64_CC} is not on PATH"):
            parse_platforms("win64")
        assert "win64" not in available_platforms()


def test_mapless_fmu_platforms_flag(tmp_path, capsys):
    out = tmp_path / "s.fmu"
    assert main(["fmu", "--out", str(out), "--platforms", "source"]) == 0
    with zipfile.ZipFile(out) as z:
        assert not any(n.startswith("binaries/") for n in z.namelist())
    assert main(["fmu", "--out", str(tmp_path / "x.fmu"), "--platforms", "linux64,beos"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--platforms" in err[0] and "beos" in err[0]
    assert not (tmp_path / "x.fmu").exists()


def test_the_default_is_every_platform_this_machine_builds(tmp_path, capsys):
    out = tmp_path / "all.fmu"
    assert main(["fmu", "--out", str(out)]) == 0
    with zipfile.ZipFile(out) as z:
        names = z.namelist()
    expect = available_platforms()
    assert ("binaries/win64/mapless_auv.dll" in names) == ("win64" in expect)
    assert "sources/buildDescription.xml" in names
    if platform.system() == "Linux":
        assert "binaries/linux64/mapless_auv.so" in names
