import os

import pytest


@pytest.fixture(scope="session")
def fmu_path(tmp_path_factory):
    """The FMU as a user writes it (`mapless fmu`), in open water with walls off."""
    from mapless.plant.fmu import build_fmu

    path = tmp_path_factory.mktemp("fmu") / "AUV.fmu"
    return build_fmu(str(path), start_values={"walls": False, "obstacles": ""})


@pytest.fixture(autouse=True)
def _no_display(monkeypatch):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    yield


def pytest_configure(config):
    os.environ.setdefault("MPLBACKEND", "Agg")
