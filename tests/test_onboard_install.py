"""The onboard install (onboard/): a pure-Python wheel of the controller from the one source tree,
whose dependencies are exactly what the controller imports, all of them with aarch64 wheels, and
whose controller, installed on its own, flies against the full install's plant.

Building the wheel and resolving for aarch64 use PyPI (the build backend, hatchling, and the
dependencies' metadata)."""
from __future__ import annotations

import importlib.metadata as metadata
import json
import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import numpy as np
import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

REPO = Path(__file__).resolve().parent.parent

# Never in the onboard process: the plant's and the workstation's packages.
FORBIDDEN = {"torch", "fmpy", "matplotlib", "tqdm", "psutil", "filterpy", "onnx", "gymnasium", "tensorboard",
             "lxml", "cmake", "nbformat"}

# What an aarch64 companion computer with glibc 2.28 accepts (manylinux_2_17 .. manylinux_2_28;
# manylinux2014 is manylinux_2_17). `--platform manylinux2014_aarch64` alone cannot resolve:
# onnxruntime's aarch64 wheels are manylinux_2_28 from 1.17 on (1.16.3, the last manylinux2014 one,
# was built against numpy 1), and numpy's and scipy's newest are manylinux_2_27/2_28. pip takes
# each --platform as one tag and does not widen a manylinux_2_x tag to the older ones, hence the list.
AARCH64_PLATFORMS = ["manylinux2014_aarch64"] + [f"manylinux_2_{minor}_aarch64" for minor in range(17, 29)]


def _requirements(deps) -> dict[str, Requirement]:
    reqs = [Requirement(d) for d in deps]
    return {canonicalize_name(r.name): r for r in reqs}


def _pyproject(path: Path) -> dict:
    return tomllib.loads(path.read_text())


ONBOARD = _requirements(_pyproject(REPO / "onboard" / "pyproject.toml")["project"]["dependencies"])


# -- the filter that replaced filterpy -------------------------------------------------------------
def test_nav_filter_is_filterpys_kalman_filter():
    """NavFilter's covariance prediction and measurement update give filterpy's KalmanFilter
    numbers (filterpy stays in the dev extra for this comparison only)."""
    from filterpy.kalman import KalmanFilter

    from mapless.controller.filter import NavFilter, wrap_pi

    rng = np.random.default_rng(3)
    f = NavFilter()
    kf = KalmanFilter(dim_x=6, dim_z=6)
    kf.H, kf.R = np.eye(6), f.R.copy()
    t, z = 0.0, np.array([10.0, -5.0, 0.3, 1.0, 0.05, 0.02])
    f.update(t, z)
    worst_x = worst_p = 0.0
    for _ in range(300):
        t += rng.uniform(0.05, 0.6)
        z = z + rng.normal(0.0, [0.6, 0.6, 0.1, 0.05, 0.02, 0.01])
        z[2] = wrap_pi(z[2])
        kf.x, kf.P = f.x.copy(), f.P.copy()
        F, Q = f._F(t - f.t), f._Q(t - f.t)
        kf.predict(F=F, Q=Q)
        f.predict(t)
        np.testing.assert_array_equal(f.P, kf.P)  # P = F P F' + Q, the same operations
        kf.x = f.x.copy()  # the state moves by the nonlinear model in both (filter.py's predict)
        zz = z.copy()
        zz[2] = f.x[2, 0] + wrap_pi(zz[2] - f.x[2, 0])
        kf.update(zz.reshape(6, 1))
        f.update(t, z)
        kf.x[2, 0] = wrap_pi(kf.x[2, 0])
        worst_x = max(worst_x, float(np.max(np.abs(f.x - kf.x))))
        worst_p = max(worst_p, float(np.max(np.abs(f.P - kf.P))))
    assert worst_x == 0.0 and worst_p == 0.0, (worst_x, worst_p)  # the same operations, so the same bits
    assert f.updates == 301 and np.all(f.std() > 0)


# -- the dependency lists ----------------------------------------------------------------------------
def test_onboard_dependencies_have_the_full_installs_bounds():
    """One list of bounds: each onboard dependency is the full install's, word for word."""
    full = _requirements(_pyproject(REPO / "pyproject.toml")["project"]["dependencies"])
    for name, req in ONBOARD.items():
        assert name in full, f"onboard/pyproject.toml: {name} is not a dependency of the full install"
        assert req.specifier == full[name].specifier, (
            f"onboard/pyproject.toml: {name}{req.specifier} but pyproject.toml has {name}{full[name].specifier}")
    assert not set(ONBOARD) & FORBIDDEN


# Imported where installed, never required: numpy.f2py (loaded by scipy's array-API layer) reads
# files with charset_normalizer if it is there; the onboard venv test runs without it.
OPTIONAL = {"charset-normalizer"}


def _distribution_closure(names) -> set[str]:
    """The names and everything they require (installed metadata, markers of this machine)."""
    seen, todo = set(), list(names)
    while todo:
        name = canonicalize_name(todo.pop())
        if name in seen:
            continue
        seen.add(name)
        for spec in metadata.requires(name) or []:
            r = Requirement(spec)
            if r.marker is None or r.marker.evaluate({"extra": ""}):
                todo.append(r.name)
    return seen


def _controller_modules(python: str, connect: str) -> set[str]:
    """Every module loaded by `mapless check-policy` and by `mapless controller` up to giving up
    on a vehicle that never answers, in one process of `python`."""
    code = ("import json, sys; start = set(sys.modules); from mapless.cli import main; "
            "assert main(['check-policy']) == 0; "
            f"main(['controller', '--connect', {connect!r}, '--tlog', 'none', '--heartbeat-wait', '0.3']); "
            "print(json.dumps(sorted(set(sys.modules) - start)))")  # less site's (.pth hooks)
    # cwd "/": python -c puts the working directory on sys.path, and the checkout's must not be
    r = subprocess.run([python, "-c", code], capture_output=True, text=True, timeout=120, cwd="/")
    assert r.returncode == 0, r.stderr
    assert "waiting for the vehicle" in r.stdout and "no HEARTBEAT" in r.stderr
    return set(json.loads(r.stdout.splitlines()[-1]))


@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs a pseudo-terminal for the serial link")
def test_onboard_dependencies_are_what_the_controller_imports():
    """The import audit: the controller on a serial link (a pseudo-terminal, as a companion
    computer's UART to the autopilot) with the route planner, and check-policy, load the onboard
    dependencies (each one) and what those require, and nothing of the plant or the workstation."""
    master, slave = os.openpty()
    try:
        modules = _controller_modules(sys.executable, f"{os.ttyname(slave)}:115200")
    finally:
        os.close(master)
        os.close(slave)
    top = {m.split(".")[0] for m in modules} - set(sys.stdlib_module_names)
    assert not top & FORBIDDEN, f"the controller imported {sorted(top & FORBIDDEN)}"
    assert "scipy.stats" not in modules  # filterpy's import of it cost 0.8 s and 80 MB
    owners = metadata.packages_distributions()
    used = {canonicalize_name(d) for m in top for d in owners.get(m, ())} - {"mapless"}
    assert set(ONBOARD) <= used, f"onboard dependencies never imported: {sorted(set(ONBOARD) - used)}"
    unlisted = used - _distribution_closure(ONBOARD) - OPTIONAL
    assert not unlisted, f"imported but not in onboard/pyproject.toml: {sorted(unlisted)}"


# -- the wheel -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def onboard_wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("onboard-wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(REPO / "onboard")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    (wheel,) = out.glob("mapless_onboard-*.whl")
    return wheel


def test_onboard_wheel_is_pure_python_with_the_controller(onboard_wheel):
    assert onboard_wheel.name.endswith("-py3-none-any.whl")
    with zipfile.ZipFile(onboard_wheel) as z:
        names = set(z.namelist())
        info = next(n for n in names if n.endswith(".dist-info/WHEEL"))
        wheel_meta = z.read(info).decode()
        entry_points = z.read(next(n for n in names if n.endswith("entry_points.txt"))).decode()
    assert "Root-Is-Purelib: true" in wheel_meta and "Tag: py3-none-any" in wheel_meta
    assert not [n for n in names if n.endswith((".so", ".pyd", ".dll", ".c", ".h", ".fmu"))]
    for needed in ("mapless/cli.py", "mapless/errors.py", "mapless/controller/runtime.py",
                   "mapless/controller/filter.py", "mapless/controller/routing.py", "mapless/controller/contract.py",
                   "mapless/controller/onboard_bench.py", "mapless/controller/policies/default.onnx",
                   "mapless/mavlink/link.py"):
        assert needed in names, needed
    for absent in ("mapless/plant/", "mapless/training/", "mapless/hil/", "mapless/worlds/", "mapless/evaluation/",
                   "mapless/cosim/", "mapless/mavlink/plant_server.py", "mapless/mavlink/sitl.py",
                   "mapless/controller/policies/curricula/"):
        assert not [n for n in names if n.startswith(absent)], absent
    assert "mapless = mapless.cli:main" in entry_points


def _pip_download(wheel: Path, dest: Path) -> subprocess.CompletedProcess:
    platforms = [a for p in AARCH64_PLATFORMS for a in ("--platform", p)]
    return subprocess.run([sys.executable, "-m", "pip", "download", "--only-binary=:all:", *platforms,
                           "--python-version", "3.11", "--implementation", "cp", "-d", str(dest), str(wheel)],
                          capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_onboard_install_resolves_for_aarch64_without_a_compiler(onboard_wheel, tmp_path):
    """pip download --only-binary=:all: for CPython 3.11 on aarch64 Linux finds a wheel for every
    dependency (no sdist, so nothing to compile on the vehicle), and none of the plant's."""
    r = _pip_download(onboard_wheel, tmp_path)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    files = sorted(p.name for p in tmp_path.iterdir())
    assert all(f.endswith(".whl") for f in files), files
    dists = {}
    for f in files:
        name, _version, *_, abi_platform = f[:-4].split("-")
        dists[canonicalize_name(name)] = abi_platform
    assert set(ONBOARD) <= set(dists), f"not downloaded: {sorted(set(ONBOARD) - set(dists))}"
    native = {n: tag for n, tag in dists.items() if tag != "any"}
    assert "numpy" in native and "scipy" in native and "onnxruntime" in native
    assert all("aarch64" in tag for tag in native.values()), native
    assert not set(dists) & (FORBIDDEN - {"lxml"}), sorted(set(dists) & FORBIDDEN)  # lxml: pymavlink's


# -- the onboard install on its own ------------------------------------------------------------------
@pytest.fixture(scope="module")
def onboard_venv(onboard_wheel, tmp_path_factory) -> Path:
    venv = tmp_path_factory.mktemp("onboard-venv") / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    python = venv / "bin" / "python"
    r = subprocess.run([str(python), "-m", "pip", "install", "-q", "--only-binary=:all:", str(onboard_wheel)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return python


@pytest.mark.slow
def test_onboard_venv_has_only_the_onboard_commands_and_they_work(onboard_venv, onboard_wheel):
    python = str(onboard_venv)
    installed = subprocess.run([python, "-m", "pip", "list", "--format=json"], capture_output=True, text=True,
                               check=True).stdout
    names = {canonicalize_name(p["name"]) for p in json.loads(installed)}
    assert not names & (FORBIDDEN - {"lxml"}), sorted(names & FORBIDDEN)
    assert "mapless" not in names and "mapless-onboard" in names

    help_text = subprocess.run([python, "-m", "mapless.cli", "--help"], capture_output=True, text=True,
                               check=True, cwd="/").stdout
    # the commands are the first word of each line under COMMAND (option help may mention them too)
    listed = help_text.split("COMMAND\n", 1)[1].split("\n\n", 1)[0]
    commands = {line.split()[0] for line in listed.splitlines() if line.startswith("    ") and line[4] != " "}
    assert {"controller", "check-policy", "controller-health", "bench"} <= commands, commands
    assert not commands & {"sitl", "plant-server", "fmu", "train", "eval", "world"}, commands

    # every module of the wheel imports without the plant (none reaches for what is not there)
    with zipfile.ZipFile(onboard_wheel) as z:
        modules = [n[:-3].replace("/", ".").removesuffix(".__init__") for n in z.namelist() if n.endswith(".py")]
    r = subprocess.run([python, "-c", "import importlib, sys; [importlib.import_module(m) for m in sys.argv[1:]]",
                        *modules], capture_output=True, text=True, cwd="/", timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]

    r = subprocess.run([python, "-m", "mapless.cli", "check-policy"], capture_output=True, text=True, cwd="/",
                       timeout=120)
    assert r.returncode == 0 and r.stdout.startswith("ok: ") and "default.onnx" in r.stdout, r.stderr
    modules = _controller_modules(python, "udpin:127.0.0.1:0")
    assert not {m.split(".")[0] for m in modules} & FORBIDDEN


@pytest.mark.slow
def test_onboard_controller_flies_against_the_full_installs_plant(onboard_venv, tmp_path):
    """The onboard install's controller (its own interpreter and packages) flies multi-target in
    lockstep SITL against this install's plant-server, and reaches the first target."""
    from mapless.controller.onboard_bench import _fly_once
    from mapless.plant.scenario import load_scenario

    summary = _fly_once(str(onboard_venv), load_scenario("multi-target"), 120.0, tmp_path / "controller.json", [])
    assert summary["ticks"] >= 200 and summary["targets_reached_estimate"] >= 1, summary["events"][-5:]
    assert summary["overruns"] == 0 and summary["rss_mb"] > 0


def test_bench_onboard_reports_its_figures():
    """`mapless bench onboard` measures this install's controller (the figures themselves are
    machine-dependent and go in BENCHMARKS.md, never asserted)."""
    import argparse

    from mapless.controller.onboard_bench import add_arguments, bench_onboard

    p = argparse.ArgumentParser()
    add_arguments(p)
    result = bench_onboard(p.parse_args(["--repeats", "1", "--no-sitl"]))
    for key in ("start_s", "start_cpu_s", "rss_mb", "start_s_no_route", "rss_mb_no_route", "check_policy_s",
                "install_mb"):
        assert result[key] > 0, key
    assert result["install_prefix"] == sys.prefix
    assert {"numpy", "onnxruntime", "pymavlink", "scipy"} <= set(result["imported"])
    assert not set(result["imported"]) & FORBIDDEN
