"""The navigation stack's parameters: 15 in all, each with its unit and physical meaning.

Nested by the module that reads them (grid, costmap, planner, behaviour, safety). Every value is
checked when the dataclass is built, so a bad setting fails before a mission starts.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields


def _check(obj, positive=(), probability=()) -> None:
    for f in fields(obj):
        value = getattr(obj, f.name)
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) or value < 0:
            raise ValueError(f"navigation parameter {type(obj).__name__}.{f.name} must be a finite number >= 0, not {value!r}")
        if f.name in positive and value == 0:
            raise ValueError(f"navigation parameter {type(obj).__name__}.{f.name} must be > 0")
        if f.name in probability and not 0.0 < value < 1.0:
            raise ValueError(f"navigation parameter {type(obj).__name__}.{f.name} must be a probability in (0, 1), not {value!r}")


@dataclass(frozen=True)
class GridConfig:
    cell_m: float = 2.0  # m: side of a grid cell (also the thickness of a return's arc)
    p_occupied: float = 0.7  # 1: probability that a cell on a return's arc holds the obstacle
    p_free: float = 0.3  # 1: probability that a cell inside the cone, short of the range, is occupied
    p_max: float = 0.97  # 1: saturation: no cell is believed occupied (or free) with more than this

    def __post_init__(self):
        _check(self, positive=("cell_m",), probability=("p_occupied", "p_free", "p_max"))
        if not self.p_free < 0.5 < self.p_occupied < self.p_max:
            raise ValueError("navigation grid: need p_free < 0.5 < p_occupied < p_max")


@dataclass(frozen=True)
class CostmapConfig:
    vehicle_radius_m: float = 0.5  # m: inscribed radius (the plant's safety shell); nearer an obstacle is lethal
    decay_m: float = 3.0  # m: e-folding distance of the inflation cost beyond the inscribed radius
    wall_cost: float = 20.0  # 1: extra cost per metre at the inscribed radius, relative to open water seen clear
    unknown_cost: float = 0.5  # 1: extra cost per metre of water never seen (free by the freespace assumption)

    def __post_init__(self):
        _check(self, positive=("decay_m",))


@dataclass(frozen=True)
class PlannerConfig:
    lookahead_m: float = 12.0  # m: the subgoal is the farthest route point within this, in line of sight
    subgoal_m: float = 25.0  # m: the subgoal is shown at least this far along its bearing (the adaptor, docs/navigation.md)

    def __post_init__(self):
        _check(self, positive=("lookahead_m",))


@dataclass(frozen=True)
class BehaviourConfig:
    stall_s: float = 20.0  # s: no progress along the route this long -> RECOVER, which lasts as long (> a turn about, 17 s)
    recover_speed_mps: float = 1.0  # m/s: speed through the water at which RECOVER flies the route itself
    verdict_s: float = 60.0  # s: cut off this long, or nothing explored and no progress this long -> UNREACHABLE

    def __post_init__(self):
        _check(self, positive=("stall_s", "verdict_s"))


@dataclass(frozen=True)
class SafetyConfig:
    reverse_guard_m: float = 4.0  # m: reversing needs this strip behind the stern seen clear (0: no guard)
    drift_horizon_s: float = 6.0  # s: drift under the current checked this far ahead against remembered walls (0: off)

    def __post_init__(self):
        _check(self)


@dataclass(frozen=True)
class NavigationConfig:
    grid: GridConfig = field(default_factory=GridConfig)
    costmap: CostmapConfig = field(default_factory=CostmapConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    behaviour: BehaviourConfig = field(default_factory=BehaviourConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)

    def to_dict(self) -> dict:
        return asdict(self)


def config_from(values: dict | None) -> NavigationConfig:
    """A NavigationConfig from overrides {"section.name": value} (ValueError naming an unknown key)."""
    values = dict(values or {})
    sections = {f.name: f.type for f in fields(NavigationConfig)}
    per: dict[str, dict] = {}
    for key, value in values.items():
        section, _, name = str(key).partition(".")
        base = getattr(NavigationConfig(), section, None) if section in sections else None
        if base is None or name not in {f.name for f in fields(base)}:
            known = [f"{s}.{f.name}" for s in sections for f in fields(getattr(NavigationConfig(), s))]
            raise ValueError(f"unknown navigation parameter {key!r} (known: {', '.join(known)})")
        per.setdefault(section, {})[name] = value
    default = NavigationConfig()
    return NavigationConfig(**{s: type(getattr(default, s))(**{**asdict(getattr(default, s)), **per.get(s, {})})
                               for s in sections})
