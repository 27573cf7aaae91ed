"""`mapless cosim build` and `mapless cosim run`: the AUV in OSP's co-simulation engine.

    mapless cosim build --scenario multi-target --out sys/     # the folder `cosim run sys/` also takes
    mapless cosim run sys/ --duration 120                      # libcosim through libcosimpy; CSV in sys/results/
"""
from __future__ import annotations

import logging
import math

log = logging.getLogger(__name__)


def _build(args) -> int:
    from mapless.cosim.system import Commands, Tide, build_system
    from mapless.errors import UserError
    from mapless.plant.fmu import parse_platforms
    from mapless.plant.scenario import load_scenario

    if args.run is not None and not (math.isfinite(args.run) and args.run > 0):
        raise UserError(f"--run {args.run}: must be a positive number of seconds")
    tide = Tide(semi_major=args.tide_semi_major, semi_minor=args.tide_semi_minor,
                inclination_deg=args.tide_inclination_deg, phase_deg=args.tide_phase_deg, period=args.tide_period)
    platforms = parse_platforms(args.platforms) if args.platforms else ("linux64",)
    folder = build_system(args.out, load_scenario(args.scenario), step=args.step, tide=tide,
                          commands=Commands(surge=args.surge, yaw=args.yaw), platforms=platforms)
    log.info(folder)
    if args.run is not None:
        return _report(folder, args.run, None)
    return 0


def _run(args) -> int:
    return _report(args.system, args.duration, args.output_dir)


def _report(folder, duration: float, output_dir) -> int:
    import numpy as np

    from mapless.cosim.run import run_system
    from mapless.cosim.system import AUV, TIDE

    result = run_system(folder, duration, output_dir)
    steps = len(result.time) - 1
    auv = result.outputs.get(AUV)
    if auv is not None and {"north", "east", "psi"} <= auv.keys():
        travelled = float(np.sum(np.hypot(np.diff(auv["north"]), np.diff(auv["east"]))))
        flags = result.final_flags.get(AUV, {})
        log.info(f"{AUV}: t = {result.time[-1]:g} s: north {auv['north'][-1]:.2f} m, east {auv['east'][-1]:.2f} m, "
                 f"heading {math.degrees(auv['psi'][-1]) % 360:.1f} deg; {travelled:.1f} m travelled"
                 + (f"; min clearance {auv['min_clearance'][-1]:.2f} m" if "min_clearance" in auv else "")
                 + "".join(f"; {name.replace('_', ' ')} {'yes' if v else 'no'}" for name, v in flags.items()))
    tide = result.outputs.get(TIDE)
    if tide is not None and {"current_speed", "current_direction_deg"} <= tide.keys():
        log.info(f"{TIDE}: current {tide['current_speed'][-1]:.3f} m/s towards {tide['current_direction_deg'][-1]:.1f} deg "
                 f"at the end ({tide['current_speed'].min():.3f}..{tide['current_speed'].max():.3f} m/s over the run)")
    log.info("csv: " + ", ".join(str(p) for p in result.csv_files))
    log.info(f"libcosim: {steps} steps in {result.wall_s:.3f} s wall")
    return 0


def register(sub) -> None:
    c = sub.add_parser("cosim", help="the AUV in OSP's co-simulation engine (libcosim): build a system folder, run it")
    actions = c.add_subparsers(dest="cosim_action", metavar="ACTION", required=True)

    b = actions.add_parser("build", help="write OspSystemStructure.xml, LogConfig.xml, AUV.fmu and TidalCurrent.fmu")
    b.add_argument("--out", required=True, metavar="DIR", help="the system folder (created; files in it are replaced)")
    b.add_argument("--scenario", required=True, metavar="NAME_OR_FILE",
                   help="the AUV FMU's world, obstacles and start pose; its current is the tide's mean flow")
    b.add_argument("--step", type=float, metavar="S",
                   help="the co-simulation's base step, a multiple of the AUV's 0.02 s internal step "
                        "(default: the AUV FMU's DefaultExperiment step, the 0.5 s control period)")
    b.add_argument("--surge", type=float, default=0.5, help="constant surge command in [-0.2, 1] (default 0.5)")
    b.add_argument("--yaw", type=float, default=0.0, help="constant yaw command in [-1, 1] (default 0)")
    # the tide's defaults are the FMU's own start values (plant/envsrc/tidal_current.h, docs/cosim.md)
    b.add_argument("--tide-semi-major", type=float, metavar="M/S",
                   help="largest tidal speed, the ellipse's semi-major axis (FMU default 0.25)")
    b.add_argument("--tide-semi-minor", type=float, metavar="M/S",
                   help="semi-minor axis, + counter-clockwise; 0, the FMU default, is a reversing tide")
    b.add_argument("--tide-inclination-deg", type=float, metavar="DEG",
                   help="direction of the flood (major axis), clockwise from north (FMU default 0)")
    b.add_argument("--tide-phase-deg", type=float, metavar="DEG", help="phase lag at t = 0 (FMU default 0)")
    b.add_argument("--tide-period", type=float, metavar="S",
                   help="tidal period (FMU default M2, 44714.164 s = 12.42 h)")
    b.add_argument("--platforms", metavar="LIST",
                   help="the FMUs' binaries, as for `mapless fmu`: linux64 (default), win64 (mingw-w64), and "
                        "source for the AUV FMU; a folder with win64 runs in OSP's cosim on Windows")
    b.add_argument("--run", type=float, metavar="SECONDS", help="then run the folder this long (as `mapless cosim run`)")
    b.set_defaults(func=_build)

    r = actions.add_parser("run", help="run a system folder with libcosim; CSV output as `cosim run` writes it")
    r.add_argument("system", metavar="DIR", help="a folder with OspSystemStructure.xml (and LogConfig.xml)")
    r.add_argument("--duration", "-d", type=float, default=60.0, metavar="S", help="simulated seconds (default 60)")
    r.add_argument("--output-dir", metavar="DIR", help="where the CSV files go (default DIR/results)")
    r.set_defaults(func=_run)
