"""Subcommands of the plant area. Handlers import heavy modules lazily."""
from __future__ import annotations


def _plot(args) -> int:
    from mapless.plant.plot import plot_scenario
    from mapless.plant.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    out = args.out if args.out else f"{scenario.name}.png"
    path = plot_scenario(scenario, out)
    print(path)
    return 0


def _fmu(args) -> int:
    from mapless.plant.fmu import build_fmu
    from mapless.plant.scenario import load_scenario

    scenario = load_scenario(args.scenario) if args.scenario else None
    path = build_fmu(args.out, scenario)
    print(path)
    return 0


def register(sub) -> None:
    f = sub.add_parser("fmu", help="write the plant as an FMI 2.0 co-simulation FMU")
    f.add_argument("--out", required=True, metavar="FILE.fmu")
    f.add_argument("--scenario", metavar="NAME_OR_FILE",
                   help="its world, obstacles and start pose become the parameters' start values")
    f.set_defaults(func=_fmu)

    p = sub.add_parser("plot", help="draw a scenario's map to a PNG")
    p.add_argument("--scenario", required=True, metavar="NAME_OR_FILE",
                   help="a bundled scenario (training, single-target, multi-target) or a .toml file")
    p.add_argument("--out", metavar="PNG", help="output file (default: NAME.png)")
    p.set_defaults(func=_plot)
