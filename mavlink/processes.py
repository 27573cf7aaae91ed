"""The supervisor of two-process runs: the plant-server and the controller as child processes.

`mapless sitl` (mavlink/sitl.py) and `mapless hil` (hil/run.py) both run

    start   the controller, then the plant-server (each one's output to its log, line by line,
            the lines with a progress word echoed to the console);
    watch   until the controller exits; the run's timeout stops it (SIGTERM); a plant-server that
            exits first leaves the controller `vehicle_grace_s` for its failsafe and exit, then
            stops it, and one that ended with an error is reported with the end of its log;
    stop    the controller first (SIGTERM: it zeroes the thrust, disarms and writes its summary),
            then the vehicle (it exits on the disarm, or on SIGTERM); SIGKILL for one that does not
            end within its grace; the log threads are joined, so every line is in the logs;
    collect the controller's summary (its --json): a run stopped by SIGTERM/SIGINT before the
            controller wrote one ends by that signal (mapless.signals.Stopped); a controller that
            ended without one is a UserError quoting the end of its log.

SIGTERM or SIGINT to the supervisor itself runs `stop` at once and is reported in
PairRun.stopped_by.
"""
from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from mapless.errors import UserError
from mapless.signals import Stopped, StopSignals

log = logging.getLogger(__name__)

PROGRESS_WORDS = ("target", "mission", "FAILSAFE", "failsafe", "armed", "COLLISION", "refused", "error", "Error")
TAIL_CHARS = 2000  # of a child's log, in a report of its early end


def cli() -> list[str]:
    """The `mapless` command as a child process runs it: this interpreter, the installed package."""
    return [sys.executable, "-m", "mapless.cli"]


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"  # every line reaches the log as it is written
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def _pipe(proc: subprocess.Popen, log_path: Path, show: bool, prefix: str) -> threading.Thread:
    def run():
        with open(log_path, "w") as f:
            for line in proc.stdout:
                f.write(line)
                f.flush()
                if show and any(w in line for w in PROGRESS_WORDS):
                    log.info(f"{prefix}{line.rstrip()}")

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def start_process(cmd: list[str], log_path, show: bool = False, prefix: str = "") -> subprocess.Popen:
    """Start `cmd` with stdout and stderr to `log_path` (echoing progress lines when `show`)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_env())
    proc._mapless_pipe = _pipe(proc, Path(log_path), show, prefix)
    proc._mapless_log = Path(log_path)
    return proc


def stop_process(proc: subprocess.Popen, timeout: float = 5.0) -> None:
    """SIGTERM, `timeout` seconds to end, then SIGKILL; then the rest of its output into its log."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    pipe = getattr(proc, "_mapless_pipe", None)
    if pipe is not None:
        pipe.join(timeout=2.0)


def log_tail(path: Path, chars: int = TAIL_CHARS) -> str:
    try:
        return Path(path).read_text()[-chars:]
    except OSError:
        return ""


@dataclass
class PairRun:
    """How a two-process run went (the children are ended when it is returned)."""

    controller: subprocess.Popen | None
    vehicle: subprocess.Popen | None
    wall_s: float
    timed_out: bool = False
    vehicle_exited_first: bool = False
    stopped_by: str | None = None  # "SIGTERM" / "SIGINT": the supervisor was stopped
    signum: int | None = None


@dataclass
class PairTiming:
    """The supervisor's patience, seconds: the run's limit, the controller's time to fail safe
    and exit after the vehicle is gone, each child's time to exit by itself once the run is over
    (the controller: thrust zero, disarm, summary; the vehicle: its exit on the disarm), and how
    often the children are looked at."""

    timeout: float
    vehicle_grace: float = 2.0
    controller_exit: float = 10.0
    vehicle_exit: float = 5.0
    poll: float = 0.05


def run_pair(label: str, controller_cmd: list[str], vehicle_cmd: list[str], out: Path, timing: PairTiming,
             show: bool = True) -> PairRun:
    """Start, watch and stop the controller and the vehicle (the module doc); their logs are
    out/controller.log and out/plant-server.log. `label` begins the supervisor's log lines."""
    t0 = time.monotonic()
    ctrl = srv = None
    timed_out = vehicle_first = False
    with StopSignals() as stop:  # SIGTERM / SIGINT: stop the controller (it disarms), then the vehicle
        try:
            ctrl = start_process(controller_cmd, out / "controller.log", show, "  ")
            srv = start_process(vehicle_cmd, out / "plant-server.log", False, "  ")
            while ctrl.poll() is None:
                if time.monotonic() - t0 > timing.timeout:
                    timed_out = True
                    if show:
                        log.info(f"{label}: timed out after {timing.timeout:.0f} s")
                    ctrl.terminate()
                    break
                if srv.poll() is not None:
                    vehicle_first = True
                    _report_early_end(label, "plant-server", srv)
                    time.sleep(timing.vehicle_grace)  # the vehicle is gone: the controller's failsafe, then its exit
                    if ctrl.poll() is None:
                        ctrl.terminate()
                    break
                time.sleep(timing.poll)
            try:
                ctrl.wait(timing.controller_exit)
            except subprocess.TimeoutExpired:
                ctrl.kill()
            try:
                srv.wait(timing.vehicle_exit)  # it exits on the controller's disarm
            except subprocess.TimeoutExpired:
                srv.terminate()
        except Stopped as exc:
            if show:
                log.info(f"{label}: {exc.name}: stopping the controller (thrust zero, disarm), then the vehicle")
        finally:
            stop_children(ctrl, srv)
    return PairRun(ctrl, srv, time.monotonic() - t0, timed_out, vehicle_first, stop.name, stop.signum)


def _report_early_end(label: str, name: str, proc: subprocess.Popen) -> None:
    """A child that ended with an error while the run went on: its exit status and log tail."""
    if proc.returncode == 0:
        return
    pipe = getattr(proc, "_mapless_pipe", None)
    if pipe is not None:
        pipe.join(timeout=2.0)  # its last lines, the error among them
    path = getattr(proc, "_mapless_log", None)
    log.warning(f"{label}: the {name} ended early (exit {proc.returncode}); its log {path} ends:\n"
                f"{log_tail(path) if path else ''}")


def stop_children(controller: subprocess.Popen | None, vehicle: subprocess.Popen | None) -> None:
    """The controller first (SIGTERM: it zeroes the thrust, disarms and writes its summary, 10 s),
    then the vehicle (it exits on the disarm, or on SIGTERM, 5 s); each SIGKILLed past its grace."""
    for proc, grace in ((controller, 10.0), (vehicle, 5.0)):
        if proc is not None:
            stop_process(proc, grace)


def read_json(path: Path) -> dict:
    """A child's JSON summary, or {} when it wrote none (or not all of it)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}


def controller_summary(label: str, run: PairRun, path: Path, out: Path) -> dict:
    """The controller's summary at `path`: Stopped when the run was stopped before it wrote one,
    a UserError quoting the end of its log when it ended without one."""
    summary = read_json(path)
    if summary:
        return summary
    if run.signum is not None:
        raise Stopped(run.signum)  # stopped before the controller was up: nothing to sum up
    code = run.controller.returncode if run.controller is not None else None
    log_path = out / "controller.log"
    raise UserError(f"{label}: the controller ended without a summary (exit {code}); "
                    f"its log {log_path} ends:\n{log_tail(log_path)}")
