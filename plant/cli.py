"""Subcommands of the plant area. Handlers import heavy modules lazily."""
from __future__ import annotations

import logging

log = logging.getLogger(__name__)


def _plot(args) -> int:
    from mapless.plant.plot import plot_scenario
    from mapless.plant.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    out = args.out if args.out else f"{scenario.name}.png"
    path = plot_scenario(scenario, out)
    log.info(path)
    return 0


def _fmu(args) -> int:
    import os

    from mapless.errors import UserError
    from mapless.plant.fmu import available_platforms, build_fmu, parse_platforms
    from mapless.plant.scenario import load_scenario

    if os.path.isdir(args.out):
        raise UserError(f"--out {args.out}: is a directory; give the path of the .fmu file to write")
    platforms = parse_platforms(args.platforms) if args.platforms else available_platforms()
    scenario = load_scenario(args.scenario) if args.scenario else None
    path = build_fmu(args.out, scenario, platforms=platforms)
    log.info(path)
    return 0


def register(sub) -> None:
    f = sub.add_parser("fmu", help="write the plant as an FMI 2.0 co-simulation FMU")
    f.add_argument("--out", required=True, metavar="FILE.fmu")
    f.add_argument("--scenario", metavar="NAME_OR_FILE",
                   help="its world, obstacles and start pose become the parameters' start values")
    f.add_argument("--platforms", metavar="LIST",
                   help="comma-separated: linux64, win64 (cross-built with mingw-w64), source (sources/ with "
                        "buildDescription.xml); default: every one this machine can build")
    f.set_defaults(func=_fmu)

    p = sub.add_parser("plot", help="draw a scenario's map to a PNG")
    p.add_argument("--scenario", required=True, metavar="NAME_OR_FILE",
                   help="a bundled scenario (training, single-target, multi-target) or a .toml file")
    p.add_argument("--out", metavar="PNG", help="output file (default: NAME.png)")
    p.set_defaults(func=_plot)
