"""The onboard current estimate measured in SITL: `mapless sitl --nav stack` under a known current.

    .venv/bin/python scripts/current_estimate_sitl.py --current=-0.25,0 --ins-noise training multi-target

For each scenario: one lockstep SITL run (plant-server and controller, two processes over
MAVLink) through the navigation stack, the outcome (targets reached, collision) and the
controller's estimate. The estimate over time comes from replaying the controller's .tlog
(LOCAL_POSITION_NED, ATTITUDE received; MANUAL_CONTROL sent; armed from the vehicle's
HEARTBEAT) through controller/current_estimate.py, the code the controller ran; the replay's
last value is printed beside the one in controller.json as a check. One JSON line per scenario.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import tempfile
from pathlib import Path

from pymavlink import mavutil

from mapless.controller.current_estimate import CurrentEstimator
from mapless.controller.filter import ins_measurement
from mapless.mavlink.link import mavlink
from mapless.mavlink.sitl import run_sitl
from mapless.plant.scenario import load_scenario

REPO = Path(__file__).resolve().parent.parent


def replay(tlog: Path) -> list[tuple[float, tuple[float, float]]]:
    """(time since the first INS sample s, estimate) after each INS sample of the controller's log."""
    est, att, armed, t0, out = CurrentEstimator(), None, False, None, []
    log = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    while (m := log.recv_match()) is not None:
        kind = m.get_type()
        if kind == "HEARTBEAT" and m.get_srcComponent() == 1:
            armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        elif kind == "ATTITUDE":
            att = (m.time_boot_ms, m.yaw, m.yawspeed)
        elif kind == "LOCAL_POSITION_NED" and att is not None:
            z = ins_measurement((m.time_boot_ms, m.x, m.y, m.vx, m.vy), att)
            if z is not None:
                t = m.time_boot_ms / 1000.0
                t0 = t if t0 is None else t0
                est.update(t, z)
                out.append((t - t0, est.current()))
        elif kind == "MANUAL_CONTROL":
            est.command(m.x / 1000.0 if armed else 0.0, m.r / 1000.0 if armed else 0.0)
    return out


def measure(name: str, current: tuple[float, float], ins_noise: bool, out_dir: Path, policy: str) -> dict:
    scn = load_scenario(name).with_current(*current)
    s = run_sitl(scn, policy, out_dir=str(out_dir), ins_noise=ins_noise,
                 show_progress=False, png=False, controller_extra=["--nav", "stack"])
    ctrl = json.loads((out_dir / "controller.json").read_text())
    row = {"scenario": name, "current": list(current), "ins_noise": ins_noise, "reached": s["targets_reached"],
           "targets": s["targets_total"], "collided": bool(s["collided"]), "time_s": round(ctrl["time_s"], 1),
           "safety_ticks": (ctrl.get("navigation") or {}).get("safety_ticks")}
    if "current_estimate" in ctrl:  # a controller without an estimate (before it had one): the outcome only
        history = replay(Path(s["tlog"]))

        def error_at(t):
            c = [c for tt, c in history if tt <= t][-1]
            return round(math.hypot(c[0] - current[0], c[1] - current[1]), 4)

        row.update({"error_10s": error_at(10.0), "error_30s": error_at(30.0), "error_60s": error_at(60.0),
                    "error_end": error_at(math.inf), "replayed_end": [round(x, 4) for x in history[-1][1]],
                    "controller_end": [ctrl["current_estimate"]["north"], ctrl["current_estimate"]["east"]]})
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenarios", nargs="+")
    p.add_argument("--current", default="-0.25,0", help="N,E m/s (default -0.25,0: the paper's)")
    p.add_argument("--ins-noise", action="store_true", help="the noisy INS of `mapless sitl --ins-noise`")
    p.add_argument("--policy", default=str(REPO / "controller" / "policies" / "default.onnx"))
    p.add_argument("--out", help="keep each run's logs, .tlog and JSON under OUT/<scenario> (default: a temporary folder)")
    args = p.parse_args()
    logging.basicConfig(level=logging.WARNING)
    current = tuple(float(x) for x in args.current.split(","))
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.scenarios:
            out = Path(args.out or tmp) / name
            print(json.dumps(measure(name, current, args.ins_noise, out, args.policy)), flush=True)


if __name__ == "__main__":
    main()
