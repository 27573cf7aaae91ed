"""Onboard benchmark: the controller's start time, memory and install size (the onboard goals).

    mapless bench onboard [--python /opt/mapless/bin/python] [--repeats 7] [--json OUT.json]

* start: `mapless controller` started as on the vehicle (its own process, a UDP link with no
  vehicle behind it); wall seconds from the start of the process to its "waiting for the
  vehicle" line, the process's CPU seconds by then, and its peak resident memory (VmHWM) then.
  Measured with the route planner (the default) and with --no-route: the difference is what the
  planner's scipy costs. Each figure is the median of --repeats runs, the two variants
  interleaved (this machine is shared and noisy).
* check-policy: wall seconds of `mapless check-policy` (the shipped policy), median.
* flying (only where the plant is installed, i.e. the full install runs the bench): the peak
  resident memory of the controller flying `--sitl-scenario` in lockstep SITL for --sitl-max-time
  simulated seconds, from its --json summary; the plant-server runs in this environment, the
  controller in --python's.
* install_mb: the size on disk of --python's environment (its sys.prefix: the virtual
  environment of an onboard install).

--python measures another environment's controller (the onboard venv) from the full install;
on the vehicle leave it out. Goals (issue 25): start <= 0.5 s, RSS <= 100 MB, install <= 300 MB.
"""
from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

GOALS = {"start_s": 0.5, "rss_mb": 100.0, "install_mb": 300.0}
WAITING = "waiting for the vehicle"
# `python -m` and `-c` put the working directory first on sys.path: started in a checkout, another
# install's interpreter would import the checkout's mapless instead of its own
NEUTRAL_CWD = "/"


def add_arguments(p) -> None:
    p.add_argument("--python", default=sys.executable, metavar="PYTHON",
                   help="the interpreter of the install to measure (default: this one)")
    p.add_argument("--repeats", type=int, default=7, help="runs of each start figure (median)")
    p.add_argument("--sitl-scenario", default="multi-target")
    p.add_argument("--sitl-max-time", type=float, default=300.0, help="simulated seconds of the flying run")
    p.add_argument("--sitl-repeats", type=int, default=3)
    p.add_argument("--no-sitl", action="store_true", help="start figures only")
    p.add_argument("--json")


def _proc_status(pid: int) -> dict:
    """VmHWM / VmRSS (MB) and CPU seconds (utime + stime) of a running process (Linux /proc)."""
    out = {}
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            key, _, value = line.partition(":")
            if key in ("VmHWM", "VmRSS"):
                out[key] = int(value.split()[0]) / 1024.0
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    out["cpu_s"] = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return out


def _start_once(python: str, extra: list[str]) -> dict:
    """One controller start: wall and CPU seconds to its "waiting for the vehicle" line, and its RSS then."""
    from mapless.mavlink.link import free_udp_port

    cmd = [python, "-m", "mapless.cli", "controller", "--connect", f"udpin:127.0.0.1:{free_udp_port()}",
           "--tlog", "none", "--heartbeat-wait", "10", *extra]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=NEUTRAL_CWD,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        lines = []
        for line in proc.stdout:
            lines.append(line)
            if WAITING in line:
                wall = time.perf_counter() - t0
                status = _proc_status(proc.pid)
                return {"start_s": wall, "start_cpu_s": status["cpu_s"], "rss_mb": status["VmHWM"]}
        raise RuntimeError(f"the controller ended before '{WAITING}': {''.join(lines)[-1000:]}")
    finally:
        proc.kill()
        proc.wait()
        proc.stdout.close()


def _check_policy_once(python: str) -> float:
    t0 = time.perf_counter()
    r = subprocess.run([python, "-m", "mapless.cli", "check-policy"], capture_output=True, text=True, cwd=NEUTRAL_CWD)
    if r.returncode != 0:
        raise RuntimeError(f"check-policy failed: {r.stderr.strip()}")
    return time.perf_counter() - t0


def _prefix_size_mb(python: str) -> tuple[str, float]:
    # the child Python answers on its stdout, read here: print there, not the log
    prefix = subprocess.run([python, "-c", "import sys; print(sys.prefix)"], capture_output=True, text=True,
                            check=True, cwd=NEUTRAL_CWD).stdout.strip()
    total = 0
    for root, _, files in os.walk(prefix):
        for name in files:
            path = os.path.join(root, name)
            if not os.path.islink(path):
                total += os.lstat(path).st_blocks * 512  # on disk, as du counts it
    return prefix, total / 2 ** 20  # MiB, as the RSS figures


def _imported(python: str) -> list[str]:
    """Top-level non-stdlib modules the controller has loaded by "waiting for the vehicle"."""
    # the child prints its module list on its stdout, read here: print there, not the log
    code = ("import sys; from mapless.cli import main; "
            "main(['controller', '--connect', 'udpin:127.0.0.1:0', '--tlog', 'none', '--heartbeat-wait', '0.2', "
            "'--quiet']); "
            "print(' '.join(sorted({m.split('.')[0] for m in sys.modules} - set(sys.stdlib_module_names))))")
    r = subprocess.run([python, "-c", code], capture_output=True, text=True, cwd=NEUTRAL_CWD)
    return [m for m in r.stdout.split() if not m.startswith("_")] if r.returncode == 0 else []


def _fly_once(python: str, scenario, max_time: float, summary: Path, extra: list[str]) -> dict:
    """The controller (in `python`'s install) flying against this install's plant-server, lockstep;
    returns its --json summary."""
    from mapless.mavlink.link import free_udp_port
    from mapless.mavlink.sitl import controller_command, plant_server_command

    port = free_udp_port()
    ctrl = controller_command(f"udpin:127.0.0.1:{port}", None, lockstep=True, json_out=str(summary),
                              extra=["--max-time", repr(max_time), "--no-collision-abort", "--quiet", *extra])
    ctrl[0] = python
    # a slow interpreter (an emulated aarch64 one: about 20 s to start) is waited for, not given up on
    srv = plant_server_command(scenario, f"udpout:127.0.0.1:{port}", extra=["--quiet", "--idle-timeout", "120"])
    logs = [open(summary.with_suffix(f".{who}.log"), "w") for who in ("controller", "plant-server")]
    procs = [subprocess.Popen(c, stdout=log, stderr=subprocess.STDOUT, cwd=summary.parent)
             for c, log in zip((ctrl, srv), logs)]
    deadline = time.monotonic() + max(120.0, max_time)
    try:
        # as mapless sitl does: a vehicle gone (it ends on a collision) stops the controller, which
        # then writes its summary on SIGTERM
        while procs[0].poll() is None and time.monotonic() < deadline:
            if procs[1].poll() is not None:
                time.sleep(2.0)
                break
            time.sleep(0.05)
        if procs[0].poll() is None:
            procs[0].terminate()
            procs[0].wait(10)
    finally:
        for p, log in zip(procs, logs):
            if p.poll() is None:
                p.kill()
                p.wait()
            log.close()
    if not summary.exists():
        tail = Path(logs[0].name).read_text()[-2000:]
        raise RuntimeError(f"the controller ({' '.join(ctrl)}) wrote no summary (exit {procs[0].returncode}); "
                           f"its output ends:\n{tail}")
    return json.loads(summary.read_text())


def _flying(python: str, scenario_name: str, max_time: float, repeats: int) -> dict:
    from mapless.plant.scenario import load_scenario

    scenario = load_scenario(scenario_name)
    runs = {"": [], "_no_route": []}
    with tempfile.TemporaryDirectory(prefix="mapless-bench-onboard-") as tmp:
        for i in range(repeats):
            for suffix, extra in (("", []), ("_no_route", ["--no-route"])):
                runs[suffix].append(_fly_once(python, scenario, max_time, Path(tmp) / f"c{i}{suffix}.json", extra))
    result = {"flying_scenario": scenario.name, "flying_simulated_s": max_time}
    for suffix, cs in runs.items():
        result["flying_rss_mb" + suffix] = statistics.median(c["rss_mb"] for c in cs)
        result["flying_rss_mb" + suffix + "_all"] = [c["rss_mb"] for c in cs]
        result["flying_targets_reached" + suffix] = [c.get("targets_reached_estimate") for c in cs]
    return result


def bench_onboard(args) -> dict:
    python = getattr(args, "python", sys.executable)
    repeats = getattr(args, "repeats", 7)
    runs = {"route": [], "no_route": []}
    for _ in range(repeats):  # interleaved, so that the machine's load falls on both alike
        runs["route"].append(_start_once(python, []))
        runs["no_route"].append(_start_once(python, ["--no-route"]))
    result = {"benchmark": "onboard", "python": python, "repeats": repeats}
    for variant, rs in runs.items():
        suffix = "" if variant == "route" else "_no_route"
        for key in ("start_s", "start_cpu_s", "rss_mb"):
            result[key + suffix] = statistics.median(r[key] for r in rs)
            result[key + suffix + "_all"] = [round(r[key], 3) for r in rs]
    checks = [_check_policy_once(python) for _ in range(repeats)]
    result["check_policy_s"] = statistics.median(checks)
    result["check_policy_s_all"] = [round(c, 3) for c in checks]
    result["install_prefix"], result["install_mb"] = _prefix_size_mb(python)
    result["imported"] = _imported(python)
    if not getattr(args, "no_sitl", False):
        try:
            import mapless.plant.scenario  # noqa: F401  (the plant is in the full install only)
        except ModuleNotFoundError:
            result["flying_note"] = "no plant in this install: run the bench from the full install with --python"
        else:
            result.update(_flying(python, getattr(args, "sitl_scenario", "multi-target"),
                                  getattr(args, "sitl_max_time", 300.0), getattr(args, "sitl_repeats", 3)))
    result["goals"] = {"start_s": f"<= {GOALS['start_s']}", "rss_mb": f"<= {GOALS['rss_mb']:.0f}",
                       "install_mb": f"<= {GOALS['install_mb']:.0f}"}
    result["machine"] = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores"
    result["load_average"] = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    result["date"] = time.strftime("%Y-%m-%d")
    return result
