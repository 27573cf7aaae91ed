"""`mapless sitl`: the plant-server and the controller as two processes over UDP on loopback.

    run_sitl(load_scenario("multi-target"), "controller/policies/default.onnx")

Lockstep by default (the vehicle advances one control step per command, timestamps in
simulated time: far faster than real time); --realtime runs both on the monotonic clock.
Writes under out_dir: <scenario>.tlog (every message, from the controller's side),
<scenario>.png (the true trajectory on the map), controller.json, plant.json (ground truth),
timing.csv (the controller's per-tick timing) and the two processes' logs; returns (and writes to json_out) the summary.

SIGTERM or SIGINT to the supervisor stops the controller first (it zeroes the thrust, disarms and
writes its summary), then the vehicle; the summary's `stopped_by` names the signal, and
`mapless sitl` then ends by that signal (mapless.signals).
"""
from __future__ import annotations

import json
import logging
from pathlib import Path

from mapless.errors import UserError
from mapless.mavlink.link import CONTROLLER_SYSID, free_udp_port
from mapless.mavlink.processes import (PairTiming, cli, controller_summary, read_json, run_pair, start_process,
                                       stop_process)
from mapless.plant.scenario import load_scenario

__all__ = ["controller_command", "plant_server_command", "run_sitl", "start_process", "stop_process"]

log = logging.getLogger(__name__)

DEFAULT_INS_NOISE = {"ins_pos_std": 0.5, "ins_psi_std": 0.01, "ins_vel_std": 0.05, "ins_r_std": 0.005}


def _scenario_arg(scenario) -> str:
    if getattr(scenario, "path", None) is not None and Path(scenario.path).exists():
        return str(scenario.path)
    return scenario.name


def plant_server_command(scenario, connect: str, realtime: bool = False, result_json: str | None = None,
                         signing_key: str | None = None, ins_noise: dict | None = None, extra=(),
                         gcs_sysid: int | None = None) -> list[str]:
    """The plant-server's command line; it obeys MANUAL_CONTROL from `gcs_sysid`, by default the
    controller's system (link.CONTROLLER_SYSID)."""
    gcs_sysid = CONTROLLER_SYSID if gcs_sysid is None else gcs_sysid
    cmd = cli() + ["plant-server", "--scenario", _scenario_arg(scenario), "--connect", connect, "--exit-on-disarm",
                    "--idle-timeout", "15", "--gcs-sysid", str(int(gcs_sysid))]
    if realtime:
        cmd.append("--realtime")
    if result_json:
        cmd += ["--result-json", result_json]
    if signing_key:
        cmd += ["--signing-key", str(signing_key)]
    if scenario.current_north or scenario.current_east:
        cmd += ["--current", f"{scenario.current_north},{scenario.current_east}"]
    for k, val in (ins_noise or {}).items():
        cmd += ["--" + k.replace("_", "-"), repr(float(val))]
    return cmd + list(extra)


def controller_command(connect: str, policy: str | None, lockstep: bool = True, tlog: str | None = None,
                       json_out: str | None = None, gcs: str | list | None = None, signing_key: str | None = None,
                       max_steps_per_target: int | None = None, extra=()) -> list[str]:
    cmd = cli() + ["controller", "--connect", connect, "--exit-when-done", "--heartbeat-wait", "60",
                    "--tlog", tlog or "none"]
    if policy:
        cmd += ["--policy", str(policy)]
    if lockstep:
        cmd.append("--lockstep")
    if json_out:
        cmd += ["--json", json_out]
    for url in ([gcs] if isinstance(gcs, str) else list(gcs or [])):
        cmd += ["--gcs", url]  # one per ground station
    if signing_key:
        cmd += ["--signing-key", str(signing_key)]
    if max_steps_per_target:
        cmd += ["--max-steps-per-target", str(int(max_steps_per_target))]
    return cmd + list(extra)


def run_sitl(scenario, policy_path=None, realtime: bool = False, gcs: str | list | None = None, json_out: str | None = None,
             out_dir: str = "out/sitl", signing_key: str | None = None, ins_noise=False, timeout: float | None = None,
             show_progress: bool = True, controller_extra=(), server_extra=(), png: bool = True) -> dict:
    """Fly `scenario` with the policy; returns the summary (see the module doc)."""
    if isinstance(scenario, (str, Path)):
        scenario = load_scenario(scenario)
    if not scenario.target_points:
        raise UserError(f"{scenario.source}: SITL needs fixed targets (this scenario draws them per episode)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = scenario.name
    tlog = out / f"{name}.tlog"
    ctrl_json, plant_json = out / "controller.json", out / "plant.json"
    for p in (ctrl_json, plant_json):
        if p.exists():
            p.unlink()
    noise = DEFAULT_INS_NOISE if ins_noise is True else (ins_noise or None)
    port = free_udp_port()
    if timeout is None:
        sim = scenario.n_targets * scenario.max_steps_per_target * 0.5
        timeout = sim * 1.2 + 60 if realtime else max(300.0, sim / 20.0)
    ctrl_cmd = controller_command(f"udpin:127.0.0.1:{port}", policy_path, lockstep=not realtime, tlog=str(tlog),
                                  json_out=str(ctrl_json), gcs=gcs, signing_key=signing_key,
                                  max_steps_per_target=scenario.max_steps_per_target,
                                  extra=["--timing-csv", str(out / "timing.csv"), *controller_extra])
    srv_cmd = plant_server_command(scenario, f"udpout:127.0.0.1:{port}", realtime=realtime,
                                   result_json=str(plant_json), signing_key=signing_key, ins_noise=noise,
                                   extra=server_extra)
    if show_progress:
        log.info(f"sitl: {name}, {scenario.n_targets} targets, {'real time' if realtime else 'lockstep'}, "
                 f"UDP 127.0.0.1:{port}{', gcs ' + ' '.join([gcs] if isinstance(gcs, str) else gcs) if gcs else ''}")
    run = run_pair("sitl", ctrl_cmd, srv_cmd, out, PairTiming(timeout), show=show_progress)
    wall = run.wall_s
    c = controller_summary("sitl", run, ctrl_json, out)
    p = read_json(plant_json)
    summary = {
        "scenario": name,
        "targets_total": scenario.n_targets,
        "targets_reached": p.get("targets_reached", 0),
        "targets_reached_estimate": c.get("targets_reached_estimate"),
        "mission_state": c.get("mission_state"),
        "abort_reason": c.get("abort_reason"),
        "stopped_by": run.stopped_by,  # SIGTERM / SIGINT to `mapless sitl`: the run was stopped, not finished
        "collided": bool(p.get("collided", False)),
        "distance_m": p.get("distance_m"),
        "time_s": p.get("time_s"),
        "wall_s": wall,
        "realtime_factor": p.get("flight_realtime_factor"),
        "loop_rate_hz": c.get("loop_rate_hz"),
        "ticks": c.get("ticks"),
        "overruns": c.get("overruns"),
        "inference_p50_ms": c.get("inference_p50_ms"),
        "inference_p99_ms": c.get("inference_p99_ms"),
        "jitter_p99_ms": c.get("jitter_p99_ms"),
        "work_p99_ms": c.get("work_p99_ms"),
        "failsafe_engaged": c.get("failsafe_engaged"),
        "lockstep": not realtime,
        "signing": {"vehicle": p.get("signing"), "controller": c.get("signing")} if signing_key else None,
        "tlog": str(tlog),
        "png": None,
        "controller_json": str(ctrl_json),
        "plant_json": str(plant_json),
    }
    traj = p.get("trajectory")
    if png and traj:
        try:
            from mapless.plant.plot import plot_scenario

            summary["png"] = str(plot_scenario(scenario, out / f"{name}.png",
                                               [(f"SITL ({summary['targets_reached']}/{summary['targets_total']})",
                                                 traj["north"], traj["east"])]))
        except Exception as exc:  # the plot is a convenience; the run's numbers stand without it
            summary["png_error"] = str(exc)
    if json_out:
        Path(json_out).parent.mkdir(parents=True, exist_ok=True)
        Path(json_out).write_text(json.dumps(summary, indent=1))
    if show_progress:
        d = summary["distance_m"]
        log.info(f"sitl: {summary['targets_reached']}/{summary['targets_total']} targets, "
                 f"{'COLLIDED' if summary['collided'] else 'no collision'}, "
                 f"{(d or 0):.0f} m in {(summary['time_s'] or 0):.0f} s simulated ({wall:.1f} s wall, "
                 f"{(summary['realtime_factor'] or 0):.0f}x real time); loop {(summary['loop_rate_hz'] or 0):.2f} Hz, "
                 f"{summary['overruns']} overruns, inference p99 {(summary['inference_p99_ms'] or 0):.3f} ms")
        log.info(f"sitl: {summary['tlog']}" + (f", {summary['png']}" if summary["png"] else ""))
    return summary
