"""Soak: an hour (or more) of simulated time in lockstep, watching both processes' memory and
file handles.

The plant-server and the controller run as in `mapless sitl` (lockstep over UDP loopback, the
controller writing its .tlog), on an open-water mission of 200 targets round a 100 m square (about
four hours of flying), so nothing ends the run but the time limit (`--max-time`).
Every `sample_s` wall seconds psutil reads each process's resident memory and open file
descriptors; the first `warmup` share of the run is left out (imports, first allocations).

Growth is the difference between the median of the last quarter and of the first quarter after the
warm-up. The controller keeps one small timing record per tick by design (LoopStats, at most
200 000 of them); the plant keeps the true trajectory for its result; both are reported as the
expected growth per hour so a leak stands out from them.
"""
from __future__ import annotations

import json
import logging
import os
import statistics
import tempfile
import time
from pathlib import Path

# named, not __name__: run as `python -m`, __name__ is "__main__", outside the project's log (mapless/logs.py)
log = logging.getLogger("mapless.hil.soak")

_SQUARE = [[150.0, 150.0], [150.0, 250.0], [250.0, 250.0], [250.0, 150.0]]
SOAK_SCENARIO = """
format = 1
name = "soak-open-water"
description = "soak: a 100 m square in open water, flown round and round"

[world]
north = 400.0
east = 400.0
walls = true

[start]
north = 200.0
east = 150.0
heading_deg = 90.0
random = false

[targets]
radius = 3.0
points = """ + str(_SQUARE * 50) + """

[episode]
max_steps_per_target = 2000
"""


def _standin_policy(path: Path, policy: str | None) -> str:
    if policy:
        return policy
    from mapless.controller.policy import DEFAULT_POLICY

    if DEFAULT_POLICY.exists():
        return str(DEFAULT_POLICY)
    from mapless.hil.standin import steer_policy

    return steer_policy(path / "steer.onnx")


def run_soak(sim_seconds: float = 3600.0, policy: str | None = None, out_dir: str | None = None,
             sample_s: float = 0.5, warmup: float = 0.2, timeout: float | None = None, quiet: bool = True) -> dict:
    import psutil

    from mapless.mavlink.link import free_udp_port
    from mapless.mavlink.sitl import controller_command, plant_server_command, start_process, stop_process
    from mapless.plant.scenario import load_scenario

    tmp = None
    if out_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="mapless-soak-")
        out_dir = tmp.name
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scen_path = out / "soak-open-water.toml"
    scen_path.write_text(SOAK_SCENARIO)
    scenario = load_scenario(str(scen_path))
    pol = _standin_policy(out, policy)
    port = free_udp_port()
    ctrl_json, plant_json = out / "controller.json", out / "plant.json"
    ctrl_cmd = controller_command(f"udpin:127.0.0.1:{port}", pol, lockstep=True, tlog=str(out / "soak.tlog"),
                                  json_out=str(ctrl_json), max_steps_per_target=10 ** 6,
                                  extra=["--max-time", repr(float(sim_seconds)), "--no-collision-abort", "--quiet"])
    srv_cmd = plant_server_command(scenario, f"udpout:127.0.0.1:{port}", realtime=False, result_json=str(plant_json),
                                   extra=["--quiet"])
    timeout = timeout if timeout is not None else max(600.0, sim_seconds / 20.0)
    t0 = time.monotonic()
    ctrl = start_process(ctrl_cmd, out / "controller.log")
    srv = start_process(srv_cmd, out / "plant-server.log")
    procs = {"controller": psutil.Process(ctrl.pid), "plant": psutil.Process(srv.pid)}
    samples = {k: [] for k in procs}  # (wall s, rss MB, fds)
    timed_out = False
    try:
        while ctrl.poll() is None:
            now = time.monotonic() - t0
            if now > timeout:
                timed_out = True
                break
            for name, p in procs.items():
                try:
                    with p.oneshot():
                        samples[name].append((now, p.memory_info().rss / 2 ** 20, p.num_fds()))
                except (psutil.NoSuchProcess, psutil.AccessDenied):
                    pass
            time.sleep(sample_s)
        try:
            ctrl.wait(20)
            srv.wait(10)
        except Exception:  # noqa: BLE001
            pass
    finally:
        stop_process(ctrl)
        stop_process(srv)
    wall = time.monotonic() - t0
    c = _read(ctrl_json)
    p = _read(plant_json)
    sim = p.get("time_s") or 0.0
    result = {"sim_seconds_target": sim_seconds, "sim_seconds": sim, "wall_s": wall, "timed_out": timed_out,
              "realtime_factor": sim / wall if wall > 0 else None, "ticks": c.get("ticks"),
              "controller_exit": ctrl.returncode, "plant_exit": srv.returncode, "collided": p.get("collided"),
              "samples": {k: len(v) for k, v in samples.items()}}
    for name, ss in samples.items():
        result[name] = _growth(ss, warmup, sim)
    if tmp is not None:
        tmp.cleanup()
    else:
        (out / "soak.json").write_text(json.dumps({**result, "series": samples}, indent=1))
    if not quiet:
        log.info(format_soak(result))
    return result


def _growth(ss, warmup, sim):
    if len(ss) < 8:
        return {"rss_start_mb": None, "rss_end_mb": None, "rss_growth_mb": None, "fds_start": None, "fds_end": None}
    ss = ss[int(len(ss) * warmup):]
    q = max(2, len(ss) // 4)
    first, last = ss[:q], ss[-q:]
    rss0 = statistics.median(s[1] for s in first)
    rss1 = statistics.median(s[1] for s in last)
    fds0 = max(s[2] for s in first)
    fds1 = max(s[2] for s in last)
    span = (statistics.median(s[0] for s in last) - statistics.median(s[0] for s in first)) or 1.0
    total = (ss[-1][0] - ss[0][0]) or 1.0
    hours = sim / 3600.0 * span / total if sim else None
    return {"rss_start_mb": rss0, "rss_end_mb": rss1, "rss_growth_mb": rss1 - rss0,
            "rss_growth_mb_per_sim_hour": (rss1 - rss0) / hours if hours else None,
            "rss_max_mb": max(s[1] for s in ss), "fds_start": fds0, "fds_end": fds1, "fds_max": max(s[2] for s in ss)}


def _read(path):
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}


def format_soak(r: dict) -> str:
    lines = [f"soak: {r['sim_seconds']:.0f} s simulated in {r['wall_s']:.0f} s wall "
             f"({(r['realtime_factor'] or 0):.0f}x), {r['ticks']} ticks"]
    for name in ("controller", "plant"):
        g = r[name]
        if g.get("rss_start_mb") is None:
            lines.append(f"soak: {name}: too few samples")
            continue
        lines.append(f"soak: {name:10s} RSS {g['rss_start_mb']:.1f} -> {g['rss_end_mb']:.1f} MB "
                     f"({g['rss_growth_mb']:+.2f} MB, {(g['rss_growth_mb_per_sim_hour'] or 0):+.2f} MB per simulated "
                     f"hour), file descriptors {g['fds_start']} -> {g['fds_end']}")
    return "\n".join(lines)


if __name__ == "__main__":
    import sys

    os.environ.setdefault("MAVLINK20", "1")
    from mapless import logs

    logs.configure()
    log.info(format_soak(run_soak(float(sys.argv[1]) if len(sys.argv) > 1 else 3600.0, quiet=True)))
