"""The two-process supervisor (mavlink/processes.py) with stand-in children: small Python
programs that behave as the controller and the vehicle do at their ends (exit, crash, write a
summary on SIGTERM, ignore SIGTERM)."""
from __future__ import annotations

import logging
import sys
import time

import pytest

from mapless.errors import UserError
from mapless.mavlink.processes import PairTiming, controller_summary, run_pair

# a controller that runs until SIGTERM, then writes its summary (as `mapless controller` does)
CONTROLLER = """
import json, signal, sys, time
def done(*_):
    print("controller: stopping", flush=True)
    open(sys.argv[1], "w").write(json.dumps({"ticks": 7}))
    sys.exit(0)
signal.signal(signal.SIGTERM, done)
open(sys.argv[1] + ".up", "w").close()  # the handler is in place: the vehicle may go
print("controller: armed", flush=True)
while True:
    time.sleep(0.05)
"""
# a vehicle that crashes once the controller is up (on a loaded machine the controller's start can
# take longer than the supervisor's grace: a SIGTERM before its handler would end it with -15)
CRASHING_VEHICLE = """
import os, sys, time
end = time.monotonic() + 60
while not os.path.exists(sys.argv[1]) and time.monotonic() < end:
    time.sleep(0.01)
print('vehicle: step 1'); print('Traceback: the FMU is gone', flush=True); sys.exit(3)
"""
STEADY_VEHICLE = "import time; print('vehicle: up', flush=True); time.sleep(60)"
DEAF_CONTROLLER = "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); print('deaf', flush=True); time.sleep(60)"


def _py(code: str, *args: str) -> list[str]:
    return [sys.executable, "-c", code, *args]


def test_a_vehicle_that_dies_early_is_reported_with_its_log_and_the_controller_stopped(tmp_path, caplog):
    summary = tmp_path / "controller.json"
    with caplog.at_level(logging.WARNING, logger="mapless.mavlink.processes"):
        run = run_pair("test", _py(CONTROLLER, str(summary)), _py(CRASHING_VEHICLE, f"{summary}.up"), tmp_path,
                       PairTiming(timeout=30.0, vehicle_grace=0.2), show=False)
    assert run.vehicle_exited_first and not run.timed_out and run.stopped_by is None
    assert run.vehicle.returncode == 3 and run.controller.returncode == 0
    assert "ended early (exit 3)" in caplog.text and "the FMU is gone" in caplog.text
    assert controller_summary("test", run, summary, tmp_path) == {"ticks": 7}
    # every line is in the logs once the supervisor returns
    assert "controller: stopping" in (tmp_path / "controller.log").read_text()
    assert "vehicle: step 1" in (tmp_path / "plant-server.log").read_text()


def test_the_timeout_stops_both_and_a_deaf_controller_is_killed(tmp_path):
    t0 = time.monotonic()
    # 3 s: the deaf controller must have set SIG_IGN before the timeout's SIGTERM, which a Python
    # start on a loaded machine can take most of a second to do
    run = run_pair("test", _py(DEAF_CONTROLLER), _py(STEADY_VEHICLE), tmp_path,
                   PairTiming(timeout=3.0, controller_exit=0.5, vehicle_exit=0.5), show=False)
    assert run.timed_out and not run.vehicle_exited_first
    assert run.controller.returncode == -9  # SIGTERM ignored: SIGKILL after its grace
    assert run.vehicle.returncode == -15  # the vehicle ends on SIGTERM
    assert time.monotonic() - t0 < 20.0
    with pytest.raises(UserError, match=r"test: the controller ended without a summary \(exit -9\).*\n.*deaf"):
        controller_summary("test", run, tmp_path / "controller.json", tmp_path)


def test_a_controller_summary_that_is_not_json_is_no_summary(tmp_path):
    (tmp_path / "controller.json").write_text('{"ticks": ')  # cut off mid-write
    run = run_pair("test", _py("print('bye')"), _py(STEADY_VEHICLE), tmp_path,
                   PairTiming(timeout=30.0, vehicle_exit=0.5), show=False)
    assert run.controller.returncode == 0 and run.vehicle.returncode == -15
    with pytest.raises(UserError, match="without a summary"):
        controller_summary("test", run, tmp_path / "controller.json", tmp_path)
