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


def register(sub) -> None:
    p = sub.add_parser("plot", help="draw a scenario's map to a PNG")
    p.add_argument("--scenario", required=True, metavar="NAME_OR_FILE",
                   help="a bundled scenario (training, single-target, multi-target) or a .toml file")
    p.add_argument("--out", metavar="PNG", help="output file (default: NAME.png)")
    p.set_defaults(func=_plot)
