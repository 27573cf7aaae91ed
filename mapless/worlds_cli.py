"""`mapless world generate`: a procedural world (mapless.worlds) written as a scenario file."""
from __future__ import annotations

import argparse
import logging

log = logging.getLogger(__name__)


def _nonneg_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 0, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 0, got {v}")
    return v


def _pos_int(text: str) -> int:
    v = _nonneg_int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def _generate(args) -> int:
    from mapless.worlds.generator import generate_world, write_scenario_toml

    kwargs = {}
    if args.extent is not None:
        kwargs["extent"] = tuple(args.extent)
    scn = generate_world(
        args.family,
        args.seed,
        n_targets=args.targets,
        current=tuple(args.current),
        max_tries=args.max_tries,
        **kwargs,
    )
    path = write_scenario_toml(scn, args.out)
    if args.png:
        from mapless.plant.plot import plot_scenario

        plot_scenario(scn, args.png)
    log.info(f"{path}: {scn.description}")
    return 0


def register(sub) -> None:
    from mapless.worlds.families import FAMILIES

    w = sub.add_parser("world", help="procedural worlds (scenario files) for training and evaluation")
    wsub = w.add_subparsers(dest="world_command", metavar="WORLD_COMMAND")
    w.set_defaults(func=lambda args: (w.print_help(), 2)[1])

    g = wsub.add_parser(
        "generate",
        help="draw a feasible world of a family and write it as a scenario file",
        description="Draw a world of FAMILY for SEED (the same seed always gives the same file), with a "
        "start and targets in free space, checked feasible (a path with the safety clearance from the "
        "start through every target), and write it in scenario format 1.",
    )
    g.add_argument("--family", required=True, choices=list(FAMILIES), metavar="NAME",
                   help=f"one of: {', '.join(FAMILIES)}")
    g.add_argument("--seed", required=True, type=_nonneg_int, metavar="S")
    g.add_argument("--out", required=True, metavar="FILE.toml")
    g.add_argument("--targets", type=_pos_int, default=3, metavar="N", help="targets, in order (default 3)")
    g.add_argument("--current", type=float, nargs=2, default=(0.0, 0.0), metavar=("NORTH", "EAST"),
                   help="constant current in m/s (default none)")
    g.add_argument("--extent", type=float, nargs=2, default=None, metavar=("NORTH", "EAST"),
                   help="world size in metres (default 180 360, the training map's)")
    g.add_argument("--max-tries", type=_pos_int, default=50, metavar="K",
                   help="draws before giving up on an infeasible family/seed (default 50)")
    g.add_argument("--png", metavar="FILE.png", help="also draw the map")
    g.set_defaults(func=_generate)
