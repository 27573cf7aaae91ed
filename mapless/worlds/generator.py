"""Procedural worlds: a family's obstacles, a start and targets in free space, a feasibility
check, and scenario files.

>>> scn = generate_world("slalom", seed=3)            # a Scenario (fixed start and targets)
>>> write_scenario_toml(scn, "slalom-3.toml")          # loads with load_scenario()
>>> sampler = WorldSampler({"rocks": 1, "traps": 2}, seed=7)
>>> draw = sampler.sample()                             # a new world per episode

Determinism: a world is a pure function of (family, seed, the keyword arguments) and of this
module's GENERATOR_VERSION; the draws use one numpy Generator seeded from the seed and the
family's name. Every world shipped is feasible: the map-aware shortest path
(:func:`mapless.plant.shortest_path.route`, the project's one planner) finds a path from the
start through every target, in order, that keeps FEASIBILITY clearance from every obstacle and
wall. An infeasible draw (or one where the start or a target finds no room) is redrawn from
the same Generator, at most `max_tries` times, then :class:`WorldError` says why.
"""
from __future__ import annotations

import json
import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from mapless.errors import UserError
from mapless.plant.scenario import (
    DEFAULT_MAX_STEPS,
    DEFAULT_MIN_CLEARANCE,
    DEFAULT_TARGET_RADIUS,
    FORMAT,
    Obstacle,
    Scenario,
    ScenarioError,
    parse_scenario,
    vehicle_dimensions,
)
from mapless.worlds.families import DEFAULT_EXTENT, FAMILIES, Layout, Region, r2

GENERATOR_VERSION = 1  # bump when a family or the placement changes what a seed draws
# World seeds below this are never drawn by a WorldSampler: they are for named worlds
# (`mapless world generate --seed S`) and held-out evaluation suites, which so never meet a
# world seen in training.
HELD_OUT_SEEDS = 1_000_000
DEFAULT_N_TARGETS = 3
DEFAULT_MAX_TRIES = 50
DEFAULT_START_CLEARANCE = 3.0  # m from the start point to any obstacle or wall: room to turn
DEFAULT_MIN_LEG = 30.0  # m, straight-line, between consecutive points (start, targets)
PLACEMENT_TRIES = 400  # rejection draws per start or target within one world draw
# The feasibility check's grid (mapless.plant.shortest_path): 1 m cells. Coarser than the
# planner's default 0.5 m, so about 4x faster; only conservative (a gap narrower than
# ~2 (clearance + 0.75 m) is unseen and the draw redrawn), never a false 'feasible': every
# returned path is checked on the exact geometry.
FEASIBILITY_RESOLUTION_M = 1.0
# Step budget per target: at least the format's default, and at least STEP_BUDGET_FACTOR times
# the steps the optimal leg takes at NOMINAL_SPEED (the vehicle's top speed is ~1.4 m/s).
NOMINAL_SPEED_M_S = 1.2
STEP_BUDGET_FACTOR = 2.0
CONTROL_STEP_S = 0.5


class WorldError(UserError):
    """A world that cannot be generated as asked (unknown family, no feasible draw...)."""


def feasibility_clearance() -> float:
    """The clearance (m) a feasible path keeps from every obstacle and wall: the radius of the
    disc that holds the safety shell at any heading, shell_radius + length/2 - hull_radius
    (1.125 m for the paper's vehicle). A centre path with this clearance keeps the shell clear
    whatever the vehicle's heading along it."""
    d = vehicle_dimensions()
    return d["shell_radius"] + 0.5 * d["length"] - d["hull_radius"]


def family_names() -> list[str]:
    """Names of the world families."""
    return list(FAMILIES)


def family_seed_sequence(family: str, seed: int) -> np.random.SeedSequence:
    """The SeedSequence of (family, seed): the family's name enters through its CRC-32, so
    families with the same seed draw independent worlds."""
    return np.random.SeedSequence(entropy=int(seed), spawn_key=(zlib.crc32(family.encode()), GENERATOR_VERSION))


# --------------------------------------------------------------------------- feasibility ---
@dataclass
class Feasibility:
    """The result of check_feasible: per-leg optimal lengths (math.inf where blocked)."""

    feasible: bool
    legs_m: list[float]
    clearance_m: float
    route_m: float

    @property
    def blocked_leg(self) -> int | None:
        """Index of the first unreachable leg (0: start -> target 1), None when feasible."""
        for k, v in enumerate(self.legs_m):
            if not math.isfinite(v):
                return k
        return None


def check_feasible(
    scenario: Scenario,
    clearance_m: float | None = None,
    start: Sequence[float] | None = None,
    targets: Sequence[Sequence[float]] | None = None,
    resolution_m: float | None = FEASIBILITY_RESOLUTION_M,
) -> Feasibility:
    """Whether a path keeping `clearance_m` (default feasibility_clearance()) from every
    obstacle and wall leads from the start through every target in order, computed on the map
    by mapless.plant.shortest_path (the project's map-aware planner). A start or target within
    the clearance makes its leg blocked. `start` and `targets` default to the scenario's."""
    from mapless.plant.shortest_path import route

    c = feasibility_clearance() if clearance_m is None else float(clearance_m)
    kw = {}
    if targets is not None:
        kw["targets"] = [(float(t[0]), float(t[1])) for t in targets]
    if start is not None:
        kw["start"] = (float(start[0]), float(start[1]))
    r = route(scenario, c, resolution_m=resolution_m, **kw)
    legs = [float(x) for x in r.legs_m]
    # legs after a blocked one are still computed by route(); the world is feasible only if all are
    ok = bool(legs) and all(math.isfinite(x) for x in legs)
    return Feasibility(ok, legs, c, float(sum(legs)) if ok else math.inf)


# ------------------------------------------------------------------------------ drawing ---
@dataclass
class _Geometry:
    """Point clearance on a world's obstacles (the C core), for placing start and targets."""

    plant: object

    def clearance(self, p) -> float:
        return self.plant.point_clearance(0, (float(p[0]), float(p[1])))


def _geometry(world_north: float, world_east: float, walls: bool, obstacles: Sequence[Obstacle]) -> _Geometry:
    from mapless.plant.batch import BatchPlant, PlantError

    plant = BatchPlant(1)
    try:
        plant.set_parameters(
            {
                "world_north": world_north,
                "world_east": world_east,
                "walls": walls,
                "obstacles": "; ".join(o.entry() for o in obstacles),
            }
        )
        plant.init()
    except PlantError as exc:  # a family bug, never the user's
        raise WorldError(f"the plant refused a generated world: {exc}") from None
    return _Geometry(plant)


def _draw_point(rng, zone: Region, geo: _Geometry, need: float, away_from, min_dist: float):
    for _ in range(PLACEMENT_TRIES):
        p = (r2(rng.uniform(zone.n0, zone.n1)), r2(rng.uniform(zone.e0, zone.e1)))
        if away_from is not None and math.dist(p, away_from) < min_dist:
            continue
        if geo.clearance(p) >= need:
            return p
    return None


def _clip(zone: Region | None, world: Region) -> Region:
    if zone is None:
        return world
    z = Region(max(zone.n0, world.n0), min(zone.n1, world.n1), max(zone.e0, world.e0), min(zone.e1, world.e1))
    return z if z.n1 > z.n0 and z.e1 > z.e0 else world


@dataclass
class _Draw:
    layout: Layout
    start: tuple[float, float, float] | None = None
    targets: list[tuple[float, float]] = field(default_factory=list)
    why: str = ""


def _place(rng, layout: Layout, world: Region, walls: bool, n_targets: int, start_clearance: float,
           min_clearance: float, min_leg: float) -> _Draw:
    d = _Draw(layout)
    geo = _geometry(world.n1, world.e1, walls, layout.obstacles)
    s = _draw_point(rng, _clip(layout.start_zone, world), geo, start_clearance, None, 0.0)
    if s is None:
        d.why = f"no start with {start_clearance:g} m clearance found in {PLACEMENT_TRIES} draws"
        return d
    if layout.start_heading is not None:
        c, w = layout.start_heading
        heading = r2((c + rng.uniform(-w, w)) % 360.0)
    else:
        heading = r2(rng.uniform(0.0, 360.0))
    d.start = (s[0], s[1], heading)
    prev = s
    for k in range(n_targets):
        zone = layout.target_zones.get(k, layout.target_zones.get(k - n_targets))
        t = _draw_point(rng, _clip(zone, world), geo, min_clearance, prev, min_leg)
        if t is None:
            d.why = (f"no target {k + 1} with {min_clearance:g} m clearance, {min_leg:g} m from the "
                     f"previous point, found in {PLACEMENT_TRIES} draws")
            return d
        d.targets.append(t)
        prev = t
    return d


def _scenario_data(family: str, seed: int, world: Region, walls: bool, d: _Draw, target_radius: float,
                   min_clearance: float, current: tuple[float, float], max_steps: int, note: str) -> dict:
    data = {
        "format": FORMAT,
        "name": f"{family}-{seed}",
        "description": (f"Procedural world (mapless.worlds, generator {GENERATOR_VERSION}): family {family}, "
                        f"seed {seed}. {note}").strip(),
        "world": {"north": world.n1, "east": world.e1, "walls": walls},
        "start": {"north": d.start[0], "east": d.start[1], "heading_deg": d.start[2], "random": False},
        "targets": {"radius": target_radius, "points": [list(t) for t in d.targets], "min_clearance": min_clearance},
        "episode": {"max_steps_per_target": int(max_steps)},
        "obstacles": [_obstacle_table(o) for o in d.layout.obstacles],
    }
    if current[0] or current[1]:
        data["current"] = {"north": current[0], "east": current[1]}
    return data


def _obstacle_table(o: Obstacle) -> dict:
    if o.kind == "box":
        return {"kind": "box", "center": list(o.center), "size": list(o.size), "angle_deg": o.angle_deg}
    if o.kind == "circle":
        return {"kind": "circle", "center": list(o.center), "radius": o.radius}
    return {"kind": "polygon", "points": [list(p) for p in o.points]}


def step_budget(longest_leg_m: float) -> int:
    """episode.max_steps_per_target for a world whose longest optimal leg is this long."""
    steps = math.ceil(STEP_BUDGET_FACTOR * longest_leg_m / (NOMINAL_SPEED_M_S * CONTROL_STEP_S))
    return max(DEFAULT_MAX_STEPS, steps)


def generate_world(
    family: str,
    seed: int,
    n_targets: int = DEFAULT_N_TARGETS,
    *,
    extent: tuple[float, float] | None = None,
    walls: bool = True,
    current: tuple[float, float] = (0.0, 0.0),
    target_radius: float = DEFAULT_TARGET_RADIUS,
    min_clearance: float = DEFAULT_MIN_CLEARANCE,
    start_clearance: float = DEFAULT_START_CLEARANCE,
    min_leg_m: float = DEFAULT_MIN_LEG,
    clearance_m: float | None = None,
    max_tries: int = DEFAULT_MAX_TRIES,
) -> Scenario:
    """A feasible world of `family` for `seed`: obstacles, a fixed start pose and
    `n_targets` fixed targets (in free space: the start `start_clearance` m and each target
    `min_clearance` m from every obstacle and wall, consecutive points `min_leg_m` apart),
    the constant `current` (m/s north, east), as a Scenario built by the project's loader
    (parse_scenario). Redrawn until feasible (check_feasible with `clearance_m`, default
    feasibility_clearance()), at most `max_tries` draws."""
    if family not in FAMILIES:
        raise WorldError(f"unknown world family {family!r} (families: {', '.join(FAMILIES)})")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise WorldError(f"seed must be a whole number >= 0, got {seed!r}")
    if n_targets < 1:
        raise WorldError(f"n_targets must be >= 1, got {n_targets}")
    if max_tries < 1:
        raise WorldError(f"max_tries must be >= 1, got {max_tries}")
    seed = int(seed)
    north, east = extent if extent is not None else DEFAULT_EXTENT[family]
    if not (north > 0 and east > 0):
        raise WorldError(f"extent must be positive (north, east), got {extent}")
    world = Region(0.0, float(north), 0.0, float(east))
    c = feasibility_clearance() if clearance_m is None else float(clearance_m)
    current = (r2(current[0]), r2(current[1]))
    rng = np.random.default_rng(family_seed_sequence(family, seed))
    why = ""
    for attempt in range(1, max_tries + 1):
        layout = FAMILIES[family](rng, world)
        if not layout.obstacles:
            why = f"the family placed no obstacle in a {north:g} m x {east:g} m world (too small for it?)"
            continue
        d = _place(rng, layout, world, walls, n_targets, start_clearance, min_clearance, min_leg_m)
        if d.why:
            why = d.why
            continue
        # the scenario as the loader builds it (its own checks: start clear, targets free)
        data = _scenario_data(family, seed, world, walls, d, target_radius, min_clearance, current, DEFAULT_MAX_STEPS, "")
        try:
            scn = parse_scenario(data, f"world {family} seed {seed}")
        except ScenarioError as exc:
            why = f"the loader refused the draw: {exc}"
            continue
        f = check_feasible(scn, c)
        if not f.feasible:
            leg = f.blocked_leg
            why = f"no path with {c:.3g} m clearance from {'the start' if leg == 0 else f'target {leg}'} to target {leg + 1}"
            continue
        note = (f"Feasible: shortest route start -> targets {f.route_m:.1f} m with {c:.3g} m clearance "
                f"(draw {attempt}).")
        data = _scenario_data(family, seed, world, walls, d, target_radius, min_clearance, current,
                              step_budget(max(f.legs_m)), note)
        return parse_scenario(data, f"world {family} seed {seed}")
    raise WorldError(f"world family {family}, seed {seed}: no feasible world in {max_tries} draws "
                     f"(last draw: {why}); try another seed or fewer targets")


# ------------------------------------------------------------------------------ writing ---
def _toml_str(s: str) -> str:
    out = json.dumps(s, ensure_ascii=False)  # JSON escapes are valid TOML basic-string escapes
    return out.replace("\x7f", "\\u007F")


def _toml_num(x: float) -> str:
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"cannot write a non-finite number {x!r} to a scenario file")
    return repr(x)


def _toml_point(p) -> str:
    return f"[{_toml_num(p[0])}, {_toml_num(p[1])}]"


def scenario_toml(scenario: Scenario) -> str:
    """The scenario as format-1 TOML text; load_scenario() of it gives the same Scenario."""
    s = scenario
    lines = [f"format = {FORMAT}", f"name = {_toml_str(s.name)}"]
    if s.description:
        lines.append(f"description = {_toml_str(s.description)}")
    lines += ["", "[world]", f"north = {_toml_num(s.world_north)}", f"east = {_toml_num(s.world_east)}",
              f"walls = {'true' if s.walls else 'false'}", "", "[start]"]
    if s.start_north is not None:
        lines += [f"north = {_toml_num(s.start_north)}", f"east = {_toml_num(s.start_east)}",
                  f"heading_deg = {_toml_num(s.start_heading_deg)}"]
    lines += [f"random = {'true' if s.start_random else 'false'}", "", "[targets]", f"radius = {_toml_num(s.target_radius)}"]
    if s.target_points is not None:
        lines.append("points = [" + ", ".join(_toml_point(p) for p in s.target_points) + "]")
    else:
        lines.append(f"random = {int(s.target_random)}")
    lines.append(f"min_clearance = {_toml_num(s.target_min_clearance)}")
    if s.current_north or s.current_east:
        lines += ["", "[current]", f"north = {_toml_num(s.current_north)}", f"east = {_toml_num(s.current_east)}"]
    lines += ["", "[episode]", f"max_steps_per_target = {int(s.max_steps_per_target)}"]
    for o in s.obstacles:
        lines += ["", "[[obstacles]]", f'kind = "{o.kind}"']
        if o.kind == "box":
            lines += [f"center = {_toml_point(o.center)}", f"size = {_toml_point(o.size)}",
                      f"angle_deg = {_toml_num(o.angle_deg)}"]
        elif o.kind == "circle":
            lines += [f"center = {_toml_point(o.center)}", f"radius = {_toml_num(o.radius)}"]
        else:
            lines.append("points = [" + ", ".join(_toml_point(p) for p in o.points) + "]")
    return "\n".join(lines) + "\n"


def write_scenario_toml(scenario: Scenario, path: str | Path) -> Path:
    """Write the scenario as a format-1 file (parent folders made as needed); returns the path."""
    out = Path(path)
    if out.parent and not out.parent.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(scenario_toml(scenario), encoding="utf-8")
    return out


# ------------------------------------------------------------------------------ sampling ---
@dataclass(frozen=True)
class WorldDraw:
    """One episode's world: what the training environment needs to set up the plant."""

    index: int  # the draw's index in its sampler
    family: str
    seed: int  # the world's seed: generate_world(family, seed, ...) draws it again
    scenario: Scenario
    plant_parameters: dict  # BatchPlant / FMU parameters: world, walls, obstacles, start pose
    start: tuple[float, float, float]  # north, east, heading_deg
    targets: np.ndarray  # (k, 2) north, east, in order
    current: tuple[float, float]  # m/s north, east
    target_radius: float
    max_steps_per_target: int


def parse_mixture(mixture) -> dict[str, float]:
    """A family mixture from a mapping {name: weight}, a sequence of names (equal weights,
    repeats add up) or a string "bars:2,rocks,traps:0.5"; weights normalised to sum 1."""
    if isinstance(mixture, str):
        items = []
        for part in mixture.split(","):
            part = part.strip()
            if not part:
                continue
            name, _, w = part.partition(":")
            try:
                items.append((name.strip(), float(w) if w else 1.0))
            except ValueError:
                raise WorldError(f"family mixture {mixture!r}: weight {w!r} of {name.strip()!r} is not a number") from None
    elif isinstance(mixture, Mapping):
        items = [(str(k), float(v)) for k, v in mixture.items()]
    else:
        items = [(str(k), 1.0) for k in mixture]
    weights: dict[str, float] = {}
    for name, w in items:
        if name not in FAMILIES:
            raise WorldError(f"family mixture: unknown world family {name!r} (families: {', '.join(FAMILIES)})")
        if not (math.isfinite(w) and w >= 0):
            raise WorldError(f"family mixture: weight of {name!r} must be a number >= 0, got {w:g}")
        weights[name] = weights.get(name, 0.0) + w
    total = sum(weights.values())
    if not total > 0:
        raise WorldError(f"family mixture {mixture!r}: needs at least one family with a weight > 0")
    return {k: v / total for k, v in weights.items() if v > 0}


class WorldSampler:
    """A new feasible world per episode from a family mixture, deterministic for a seed.

    ``sample()`` returns the next draw; ``draw(i)`` the i-th, independent of call order (so
    parallel environments can take disjoint indices, and a resumed run replays them). Draw i
    picks its family by weight, a world seed, and a current (uniform direction, speed uniform
    in [0, current_max] m/s) from SeedSequence(seed, i); generate_world() does the rest.
    World seeds are drawn at or above HELD_OUT_SEEDS, so no sampler ever trains on a world
    whose seed is below it (those are for evaluation).

    >>> sampler = WorldSampler("bars,rocks,piers,slalom,traps", seed=1, n_targets=1, current_max=0.3)
    >>> d = sampler.sample(); plant.set_parameters(d.plant_parameters); d.targets, d.current
    """

    def __init__(self, families_mixture="mixed", seed: int = 0, n_targets: int = 1, current_max: float = 0.0,
                 cache_size: int = 0, **world_kwargs):
        self.mixture = parse_mixture(families_mixture)
        self._names = list(self.mixture)
        self._p = np.array([self.mixture[n] for n in self._names])
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise WorldError(f"seed must be a whole number >= 0, got {seed!r}")
        if not (math.isfinite(current_max) and current_max >= 0):
            raise WorldError(f"current_max must be >= 0 m/s, got {current_max}")
        self.seed = int(seed)
        self.n_targets = int(n_targets)
        self.current_max = float(current_max)
        self.world_kwargs = world_kwargs
        self.index = 0
        self._cache: dict[int, WorldDraw] = {}
        self._cache_size = int(cache_size)

    def draw(self, index: int) -> WorldDraw:
        """The index-th world of this sampler (always the same for the same sampler settings)."""
        if index in self._cache:
            return self._cache[index]
        rng = np.random.default_rng(np.random.SeedSequence(entropy=self.seed, spawn_key=(int(index),)))
        family = self._names[int(rng.choice(len(self._names), p=self._p))]
        world_seed = int(rng.integers(HELD_OUT_SEEDS, 2**31 - 1))
        speed = rng.uniform(0.0, self.current_max) if self.current_max > 0 else 0.0
        direction = rng.uniform(0.0, 2 * math.pi)
        current = (r2(speed * math.cos(direction)), r2(speed * math.sin(direction)))
        scn = generate_world(family, world_seed, self.n_targets, current=current, **self.world_kwargs)
        d = WorldDraw(
            index=int(index),
            family=family,
            seed=world_seed,
            scenario=scn,
            plant_parameters=scn.plant_parameters(),
            start=(scn.start_north, scn.start_east, scn.start_heading_deg),
            targets=np.asarray(scn.target_points, dtype=float),
            current=(scn.current_north, scn.current_east),
            target_radius=scn.target_radius,
            max_steps_per_target=scn.max_steps_per_target,
        )
        if self._cache_size > 0:
            if len(self._cache) >= self._cache_size:
                self._cache.pop(next(iter(self._cache)))
            self._cache[int(index)] = d
        return d

    def sample(self) -> WorldDraw:
        """The next world (draw(0), draw(1), ... in turn)."""
        d = self.draw(self.index)
        self.index += 1
        return d

    __call__ = sample

    def state_dict(self) -> dict:
        return {"index": self.index}

    def load_state_dict(self, state: dict) -> None:
        self.index = int(state["index"])
