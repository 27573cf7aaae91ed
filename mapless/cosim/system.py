"""The system folder `mapless cosim build` writes, laid out as OSP's cosim CLI expects:

    DIR/OspSystemStructure.xml   OSP-IS system structure: the simulators, their initial values,
                                 the connections (libcosim's XSD, OspSystemStructure 0.1)
    DIR/LogConfig.xml            what libcosim's file observer writes, and how precisely
    DIR/AUV.fmu                  the plant, as `mapless fmu --scenario` builds it: the scenario's
                                 world, obstacles and start pose are its start values
    DIR/TidalCurrent.fmu         the current source (mapless.cosim.current)

The rule for where a value lives: an FMU carries its model (the AUV's scenario); the system
structure carries how this system uses the FMUs (the tide's parameters, the AUV's constant
commands and first target), so an OSP user edits them in one place.
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

from mapless.controller.contract import ACTION_HIGH, ACTION_LOW
from mapless.errors import UserError

STRUCTURE_FILE = "OspSystemStructure.xml"
LOG_CONFIG_FILE = "LogConfig.xml"
AUV_FMU = "AUV.fmu"
AUV = "auv"  # simulator (instance) names, also the CSV files' names
TIDE = "tide"
OSP_NAMESPACE = "http://opensimulationplatform.com/MSMI/OSPSystemStructure"
LOG_NAMESPACE = "http://opensimulationplatform.com/LogConfig"
# tide output -> AUV input (plant/csrc/auv_variables.h: the current in the earth frame)
CONNECTIONS = (("current_north", "current_north"), ("current_east", "current_east"))
LOGGED = {
    AUV: ("north", "east", "psi", "u", "v", "r", "thrust_port", "thrust_starboard", "clearance",
          "min_clearance", "collided", "target_reached", "surge_cmd", "yaw_cmd", "current_north", "current_east"),
    TIDE: ("current_north", "current_east", "current_speed", "current_direction_deg"),
}
# libcosim writes reals with this many fixed decimals: 17 significant digits, so bit for bit, for
# every value of magnitude 1e-3 or more; smaller ones to 5e-21 (its default is 6 significant digits)
CSV_DECIMALS = 20


@dataclass(frozen=True)
class Tide:
    """Parameters of the tidal-current FMU (plant/envsrc/tidal_current.h, docs/cosim.md Eq. C1-C3);
    None takes the FMU's own start value. The mean flow is the scenario's current."""

    semi_major: float | None = None
    semi_minor: float | None = None
    inclination_deg: float | None = None
    phase_deg: float | None = None
    period: float | None = None

    def parameters(self, scenario) -> dict[str, float]:
        """Every parameter of the FMU, written out so that an OSP user sees and edits them all."""
        from mapless.cosim.current import variables

        values = {v.name: v.start for v in variables() if v.causality == "parameter"}
        values.update(mean_north=float(scenario.current_north), mean_east=float(scenario.current_east))
        values.update({name: float(value) for name, value in vars(self).items() if value is not None})
        return values


@dataclass(frozen=True)
class Commands:
    """The AUV's inputs that no FMU drives here: constant commands and the scenario's first target."""

    surge: float
    yaw: float

    def inputs(self, scenario) -> dict[str, float]:
        values = {"surge_cmd": self.surge, "yaw_cmd": self.yaw}
        if scenario.target_points:
            north, east = scenario.target_points[0]
            values.update(target_north=float(north), target_east=float(east), target_radius=float(scenario.target_radius))
        return values


def check_step(step: float) -> None:
    from mapless.plant.native import variable

    internal = variable("internal_step").start
    if not (math.isfinite(step) and step > 0) or abs(round(step / internal) * internal - step) > 1e-9:
        raise UserError(f"--step {step}: must be a positive multiple of the AUV's {internal} s internal step")


def check_commands(commands: Commands) -> None:
    for flag, value, low, high in (("--surge", commands.surge, ACTION_LOW[0], ACTION_HIGH[0]),
                                   ("--yaw", commands.yaw, ACTION_LOW[1], ACTION_HIGH[1])):
        if not (low <= value <= high):
            raise UserError(f"{flag} {value}: must be in [{float(low):g}, {float(high):g}] (controller/contract.py)")


def check_tide(fmu_path: str, parameters: dict[str, float]) -> None:
    """Let the tidal FMU's own check (tide_check in C) judge the parameters, before any run."""
    from mapless.plant.fmu import FmuPlant

    messages: list[str] = []
    try:
        FmuPlant(fmu_path, parameters=parameters, instance_name=TIDE, logger=messages.append).close()
    except Exception as exc:  # fmpy raises when the FMU refuses fmi2ExitInitializationMode
        reason = messages[-1] if messages else str(exc)
        named = [n for n in parameters if re.search(rf"\b{n}\b", reason)]
        flags = ["the scenario's current" if n.startswith("mean_") else f"--tide-{n.replace('_', '-')}" for n in named]
        raise UserError(f"{', '.join(dict.fromkeys(flags)) or '--tide-*'}: {reason}") from exc


def _initial_values(values: dict[str, float], indent: str) -> list[str]:
    lines = [f"{indent}<InitialValues>"]
    for name, value in values.items():
        lines.append(f"{indent}  <InitialValue variable={quoteattr(name)}><Real value=\"{float(value)!r}\"/></InitialValue>")
    return lines + [f"{indent}</InitialValues>"]


def system_structure(scenario, step: float, tide: Tide, commands: Commands, tide_fmu: str) -> str:
    """OspSystemStructure.xml (elements in the order of libcosim's OspSystemStructure.xsd)."""
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f"<!-- mapless cosim: the AUV of {scenario.source} under a tidal current (docs/cosim.md) -->",
        f'<OspSystemStructure xmlns="{OSP_NAMESPACE}" version="0.1">',
        "  <StartTime>0.0</StartTime>",
        f"  <BaseStepSize>{float(step)!r}</BaseStepSize>",
        "  <Algorithm>fixedStep</Algorithm>",
        "  <Simulators>",
        f'    <Simulator name="{AUV}" source="{AUV_FMU}" stepSize="{float(step)!r}">',
        *_initial_values(commands.inputs(scenario), "      "),
        "    </Simulator>",
        f'    <Simulator name="{TIDE}" source="{tide_fmu}" stepSize="{float(step)!r}">',
        *_initial_values(tide.parameters(scenario), "      "),
        "    </Simulator>",
        "  </Simulators>",
        "  <Connections>",
    ]
    for out, inp in CONNECTIONS:
        lines += ["    <VariableConnection>",
                  f'      <Variable simulator="{TIDE}" name="{out}"/>',
                  f'      <Variable simulator="{AUV}" name="{inp}"/>',
                  "    </VariableConnection>"]
    lines += ["  </Connections>", "</OspSystemStructure>", ""]
    return "\n".join(lines)


def log_config() -> str:
    """LogConfig.xml in libcosim's format: <configuration> beside <simulators>, as its parser reads it."""
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        "<!-- libcosim's file observer: one <name>.csv per simulator in the output folder -->",
        f'<configuration timestampedFilenames="false" floatingPointPrecision="{CSV_DECIMALS}"/>',
        f'<simulators xmlns="{LOG_NAMESPACE}">',
    ]
    for simulator, names in LOGGED.items():
        lines.append(f'  <simulator name="{simulator}" decimationFactor="1">')
        lines += [f"    <variable name={quoteattr(n)}/>" for n in names]
        lines.append("  </simulator>")
    lines += ["</simulators>", ""]
    return "\n".join(lines)


def build_system(out_dir: str | os.PathLike, scenario, commands: Commands, tide: Tide = Tide(),
                 step: float | None = None, platforms: tuple[str, ...] = ("linux64",)) -> Path:
    """Write the system folder; returns it. Refuses bad steps, commands and tide parameters.
    The step defaults to the AUV FMU's DefaultExperiment step (the policy's control period).
    `platforms` are the AUV FMU's (mapless.plant.fmu); the tide FMU gets the binary ones."""
    from mapless.cosim.current import FMU_NAME, PLATFORMS, build_current_fmu
    from mapless.plant.fmu import DEFAULT_STEP, build_fmu

    step = DEFAULT_STEP if step is None else step
    tide_platforms = tuple(p for p in platforms if p in PLATFORMS)
    if not tide_platforms:
        raise UserError(f"--platforms {','.join(platforms)}: the tidal-current FMU needs a binary too "
                        f"({' or '.join(PLATFORMS)}); it has no source build")

    check_step(step)
    check_commands(commands)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    build_fmu(str(out / AUV_FMU), scenario, platforms=platforms)
    tide_fmu = build_current_fmu(str(out / FMU_NAME), tide_platforms)
    if "linux64" in tide_platforms:  # a binary this machine loads
        check_tide(tide_fmu, tide.parameters(scenario))
    (out / STRUCTURE_FILE).write_text(system_structure(scenario, step, tide, commands, FMU_NAME))
    (out / LOG_CONFIG_FILE).write_text(log_config())
    return out
