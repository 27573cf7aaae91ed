"""Picks the onboard wheel's files from the one source tree (../), under the full install's
package names: the `mapless` package, mapless.controller and mapless.mavlink, less what needs the
plant's C core or a workstation (each left-out module is named below with why)."""
from __future__ import annotations

from pathlib import Path

from hatchling.builders.hooks.plugin.interface import BuildHookInterface

TREE = Path(__file__).resolve().parent.parent

# source directory -> (package in the wheel, files and folders of it left out)
PACKAGES = {
    "mapless": ("mapless", {
        "evaluation", "evaluation_cli.py",  # mapless eval / report: flies the plant
        "worlds", "worlds_cli.py",  # procedural worlds: scenario files for the plant
        "demo.py",  # make demo: plant-server and controller in SITL
        "cosim",  # the FMU in OSP's co-simulation engine
    }),
    "controller": ("mapless/controller", {
        "curricula",  # the report's Models 1-4; the vehicle flies policies/default.onnx
        "default-training.csv",  # the default policy's training curve (its card cites it)
    }),
    "mavlink": ("mapless/mavlink", {
        "plant_server.py", "sitl.py",  # the FMU plant as a vehicle
        "processes.py",  # sitl's and hil's supervisor of the plant-server and controller processes
        "cli.py",  # registers plant-server and sitl only
    }),
}


def onboard_files() -> dict[str, str]:
    """{source path: path in the wheel}."""
    files = {}
    for source, (package, left_out) in PACKAGES.items():
        root = TREE / source
        for path in sorted(root.rglob("*")):
            rel = path.relative_to(root)
            if not path.is_file() or "__pycache__" in rel.parts or left_out & set(rel.parts):
                continue
            if path.suffix in (".pyc", ".pyo", ".so"):
                continue
            files[str(path)] = f"{package}/{rel.as_posix()}"
    return files


class OnboardFiles(BuildHookInterface):
    PLUGIN_NAME = "custom"

    def initialize(self, version, build_data):
        build_data["force_include"].update(onboard_files())
