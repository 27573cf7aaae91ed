"""The `mapless` command. Each area registers its own subcommands; heavy imports (torch, fmpy,
pymavlink) happen inside the handlers, so `mapless controller` never loads PyTorch."""
from __future__ import annotations

import argparse
import importlib
import logging
import sys

from mapless import logs
from mapless.cli_types import OneLineParser
from mapless.errors import UserError

log = logging.getLogger("mapless")

# Modules that define register(subparsers); each adds its subcommands.
COMMAND_MODULES = (
    "mapless.plant.cli",
    "mapless.training.cli",
    "mapless.training.sweep",
    "mapless.controller.cli",
    "mapless.mavlink.cli",
    "mapless.hil.cli",
    "mapless.evaluation_cli",
    "mapless.worlds_cli",
    "mapless.bench",
    "mapless.demo",
    "mapless.cosim.cli",
    "mapless.view.cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="mapless", description="Mapless motion planning for an underactuated AUV.")
    # own dests: a subcommand's --quiet (controller, plant-server, hil) is that command's own
    parser.add_argument("-v", "--verbose", dest="log_verbose", action="count", default=0,
                        help="more log lines (debug), before the command: mapless -v eval ...")
    parser.add_argument("-q", "--quiet", dest="log_quiet", action="count", default=0,
                        help="fewer log lines: -q warnings and errors only, -qq errors only")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name or name.startswith(f"{exc.name}."):  # an area not in this install (onboard/)
                continue
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    logs.configure(args.log_verbose - args.log_quiet)
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        log.error("mapless %s: error: %s", args.command, exc)
        return 2
    except KeyboardInterrupt:
        log.error("mapless %s: interrupted", args.command)
        return 130


if __name__ == "__main__":
    sys.exit(main())
