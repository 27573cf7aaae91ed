"""Procedural worlds for generalisation: families of obstacle layouts, a generator that ships
only feasible worlds (scenario format 1), and a per-episode sampler for training.
See docs/worlds.md."""
from mapless.worlds.families import FAMILIES
from mapless.worlds.generator import (
    GENERATOR_VERSION,
    HELD_OUT_SEEDS,
    Feasibility,
    WorldDraw,
    WorldError,
    WorldSampler,
    check_feasible,
    family_names,
    feasibility_clearance,
    generate_world,
    parse_mixture,
    scenario_toml,
    write_scenario_toml,
)

__all__ = [
    "FAMILIES",
    "GENERATOR_VERSION",
    "HELD_OUT_SEEDS",
    "Feasibility",
    "WorldDraw",
    "WorldError",
    "WorldSampler",
    "check_feasible",
    "family_names",
    "feasibility_clearance",
    "generate_world",
    "parse_mixture",
    "scenario_toml",
    "write_scenario_toml",
]
