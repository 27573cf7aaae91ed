"""The `mapless` command. Each area registers its own subcommands; heavy imports (torch, fmpy,
pymavlink) happen inside the handlers, so `mapless controller` never loads PyTorch."""
from __future__ import annotations

import argparse
import importlib
import sys

from mapless.cli_types import OneLineParser
from mapless.errors import UserError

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
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"mapless {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"mapless {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
