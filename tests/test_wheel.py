"""The built wheel (not only the editable install) carries what the commands read at run time,
and the commands that read files beside the code work from it.

Built with --no-build-isolation from the dev install's scikit-build-core and fmpy (the FMI
headers), into a build folder of its own; installed without dependencies into a fresh venv whose
only other path is this environment's site-packages, so `mapless` is the wheel's copy.
"""
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

pytest.importorskip("scikit_build_core")

from mapless.cosim.current import TIDE_FILES  # noqa: E402
from mapless.plant.fmu import FMU_HEADERS, FMU_SOURCES, WIN64_CC  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow  # about 15 s: a CMake build of the C core


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out),
                        f"--config-settings=build-dir={out / 'build'}", str(REPO)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    (found,) = out.glob("mapless-*.whl")
    return found


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory) -> Path:
    """bin/ of a venv holding the wheel, with this environment's packages behind it."""
    venv = tmp_path_factory.mktemp("venv")
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    r = subprocess.run([sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"), "install", "-q",
                        "--no-deps", str(wheel)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    (site,) = (venv / "lib").glob("python3*/site-packages")
    # a plain path line: the dependencies, without the editable install's .pth hooks
    (site / "zz_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return venv / "bin"


def test_the_wheel_holds_the_run_time_files(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
    native = [n for n in names if n.startswith("mapless/plant/_") and n.endswith(".so")]
    assert {n.split(".")[0] for n in native} == {"mapless/plant/_auvcore", "mapless/plant/_tidalcurrent"}
    needed = ["mapless/view/static/index.html", "mapless/controller/policies/default.onnx",
              *[f"mapless/plant/csrc/{f}" for f in (*FMU_SOURCES, *FMU_HEADERS)],
              *[f"mapless/plant/envsrc/{f}" for f in TIDE_FILES],
              *[f"mapless/plant/scenarios/{s}.toml" for s in ("training", "single-target", "multi-target")]]
    assert [n for n in needed if n not in names] == []


def test_the_installed_wheel_builds_fmus_and_a_cosim_system(installed, tmp_path):
    mapless = str(installed / "mapless")
    where = subprocess.run([str(installed / "python"), "-c", "import mapless; print(mapless.__file__)"],
                           capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert where.stdout.startswith(str(installed.parent)), where.stdout + where.stderr
    platforms = "linux64,source" + (",win64" if shutil.which(WIN64_CC) else "")
    r = subprocess.run([mapless, "fmu", "--scenario", "multi-target", "--platforms", platforms,
                        "--out", str(tmp_path / "auv.fmu")], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    with zipfile.ZipFile(tmp_path / "auv.fmu") as z:
        assert {f"sources/{f}" for f in (*FMU_SOURCES, "buildDescription.xml")} <= set(z.namelist())
    r = subprocess.run([mapless, "cosim", "build", "--scenario", "multi-target", "--platforms",
                        platforms.replace(",source", ""), "--out", str(tmp_path / "sys")],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    with zipfile.ZipFile(tmp_path / "sys" / "TidalCurrent.fmu") as z:
        assert len([n for n in z.namelist() if n.startswith("binaries/")]) == platforms.count(",")


def test_the_installed_wheel_serves_the_view_page(installed, tmp_path):
    code = "from mapless.view.server import STATIC; print(len((STATIC / 'index.html').read_bytes()), STATIC)"
    r = subprocess.run([str(installed / "python"), "-c", code], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    size, folder = r.stdout.split()
    assert int(size) > 1000 and folder.startswith(str(installed.parent))
