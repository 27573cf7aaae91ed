"""`mapless plant-server` (the FMU plant as a MAVLink vehicle) and `mapless sitl`."""
from __future__ import annotations

import logging

from mapless.cli_types import (accept_negative_pairs, current_pair, float_in, mavlink_id, nonnegative_float,
                                positive_float, seed)

log = logging.getLogger(__name__)

# ArduSub's FS_PILOT_TIMEOUT range (s)
_pilot_timeout = float_in(0.1, 3.0, unit="s")


def _plant_server(args) -> int:
    from mapless.mavlink import link
    from mapless.mavlink.plant_server import PlantServer, PlantServerConfig
    from mapless.plant.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    if args.current:
        scenario = scenario.with_current(*args.current)
    noise = {}
    for name in ("ins_pos_std", "ins_psi_std", "ins_vel_std", "ins_r_std"):
        val = getattr(args, name)
        if val is not None:
            noise[name] = val
    if args.seed is not None:
        noise["seed"] = args.seed
    cfg = PlantServerConfig(
        connect=args.connect, realtime=args.realtime, step=args.step, telemetry_period=args.telemetry_period,
        sysid=args.sysid, gcs_sysid=args.gcs_sysid,
        origin=link.LocalOrigin.parse(args.origin) if args.origin else link.LocalOrigin(),
        signing_key=link.load_signing_key(args.signing_key) if args.signing_key else None,
        pilot_timeout=args.pilot_timeout, preload_mission=not args.no_mission, ins_noise=noise,
        result_json=args.result_json, exit_on_disarm=args.exit_on_disarm, max_time=args.max_time,
        idle_timeout=args.idle_timeout, quiet=args.quiet)
    result = PlantServer(scenario, cfg).run()
    log.info(f"plant-server: {result['time_s']:.1f} s simulated in {result['wall_s']:.1f} s, "
             f"{result['targets_reached']}/{result['targets_total']} waypoints, "
             f"{'COLLIDED' if result['collided'] else 'no collision'}")
    return 0


def _sitl(args) -> int:
    from mapless.mavlink.sitl import run_sitl
    from mapless.plant.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    summary = run_sitl(scenario, args.policy, realtime=args.realtime, gcs=args.gcs, json_out=args.json_out,
                       out_dir=args.out, signing_key=args.signing_key, ins_noise=args.ins_noise,
                       controller_extra=["--nav", args.nav]
                       + (["--mission", str(scenario.path or scenario.name)] if args.mission_from_scenario else []))
    if summary.get("stopped_by"):
        import signal

        from mapless.signals import exit_by_signal

        exit_by_signal(signal.Signals[summary["stopped_by"]])
    ok = summary["targets_reached"] == summary["targets_total"] and not summary["collided"]
    return 0 if ok else 1


def register(sub) -> None:
    p = sub.add_parser("plant-server", help="the FMU plant as a MAVLink vehicle (ArduSub-like, MANUAL mode)")
    p.add_argument("--scenario", required=True, metavar="NAME_OR_FILE")
    p.add_argument("--connect", default="udpout:127.0.0.1:14551", metavar="URL",
                   help="where the controller is (default udpout:127.0.0.1:14551)")
    p.add_argument("--realtime", action="store_true", help="run on the clock (default: lockstep with the controller)")
    p.add_argument("--step", type=positive_float, default=0.5, help="lockstep: simulated seconds per command (default 0.5)")
    p.add_argument("--telemetry-period", type=positive_float, default=0.1, help="real time: plant step (default 0.1 s)")
    p.add_argument("--sysid", type=mavlink_id, default=1)
    p.add_argument("--gcs-sysid", type=mavlink_id, default=255, help="SYSID_MYGCS: MANUAL_CONTROL only from it (ArduSub's default 255; `mapless controller` runs as the vehicle's system, 1, as a companion computer does, and `mapless sitl` passes 1)")
    p.add_argument("--origin", metavar="LAT,LON[,ALT]", help="geographic position of north=0, east=0")
    p.add_argument("--signing-key", metavar="FILE")
    p.add_argument("--pilot-timeout", type=_pilot_timeout, default=1.5,
                   help="s without MANUAL_CONTROL -> thrust zero (0.1 to 3, as ArduSub's FS_PILOT_TIMEOUT)")
    p.add_argument("--no-mission", action="store_true", help="start without the scenario's targets as the mission")
    p.add_argument("--current", type=current_pair, metavar="N,E", help="water current (m/s), overrides the scenario's")
    for name, unit in (("ins_pos_std", "m"), ("ins_psi_std", "rad"), ("ins_vel_std", "m/s"), ("ins_r_std", "rad/s")):
        p.add_argument("--" + name.replace("_", "-"), dest=name, type=nonnegative_float, metavar=unit.upper())
    p.add_argument("--seed", type=seed)
    p.add_argument("--result-json", metavar="FILE", help="ground truth of the run (trajectory, reached, collided)")
    p.add_argument("--exit-on-disarm", action="store_true")
    p.add_argument("--max-time", type=positive_float, metavar="S", help="simulated seconds, then exit")
    p.add_argument("--idle-timeout", type=positive_float, metavar="S", help="exit after S wall seconds without a message")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_plant_server)
    accept_negative_pairs(p)

    s = sub.add_parser("sitl", help="fly a scenario: plant-server and controller over UDP loopback")
    s.add_argument("--scenario", default="multi-target")
    s.add_argument("--policy", metavar="FILE.onnx")
    s.add_argument("--realtime", action="store_true", help="run on the clock (default: lockstep, faster than real time)")
    s.add_argument("--gcs", metavar="URL", action="append",
                   help="forward to a ground station, e.g. udpout:127.0.0.1:14550; repeatable")
    s.add_argument("--json", dest="json_out", metavar="OUT.json")
    s.add_argument("--out", default="out/sitl", help="directory for the .tlog, the PNG and the logs")
    s.add_argument("--signing-key", metavar="FILE", help="sign the link on both ends")
    s.add_argument("--ins-noise", action="store_true", help="noisy INS (0.5 m, 0.01 rad, 0.05 m/s, 0.005 rad/s)")
    s.add_argument("--nav", choices=("routing", "stack"), default="routing",
                   help="the controller's navigation layer (`mapless controller --nav`): routing (default) or stack")
    s.add_argument("--mission-from-scenario", action="store_true",
                   help="the controller reads its mission from the scenario file (targets in metres and the "
                        "operating area, as `mapless eval` has them) instead of downloading it from the vehicle")
    s.set_defaults(func=_sitl)
