"""Scenario files, format 1.

A scenario is one TOML file: the world (extent, walls, obstacles), the start pose, the targets
in the order they must be reached, the water current and the episode limits. The loader
checks every key and refuses anything it does not understand with one line naming the file,
the dotted key (``targets.points[2]``, ``obstacles[3].size``; indices count from 0) and what
is wrong; an obstacle wholly outside the world is refused, and so is a file whose fixed target
no collision-free path reaches (sealed off by obstacles, _FreeCells). Geometry (inside an
obstacle, clearances, free-space sampling, reachability) is asked of the
plant's C core itself, through a one-vehicle :class:`~mapless.plant.batch.BatchPlant`, so the
loader, the training environment and the FMU agree to the last bit.

>>> scn = load_scenario("multi-target").with_current(-0.25, 0.0)
>>> plant = BatchPlant(64, scn.plant_parameters())
"""
from __future__ import annotations

import dataclasses
import difflib
import json
import math
import tomllib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterable, Sequence

from mapless.errors import UserError

FORMAT = 1
BUNDLED_DIR = Path(__file__).resolve().parent / "scenarios"
MAX_TRIES = 10_000  # rejection-sampling draws per sampled start or target
MAX_POLYGON_POINTS = 256  # the C core's limit (512 numbers per entry)

DEFAULT_WALLS = True
DEFAULT_START_RANDOM = False
DEFAULT_TARGET_RADIUS = 3.0
DEFAULT_MIN_CLEARANCE = 5.0
DEFAULT_MAX_STEPS = 500

_TOP_KEYS = ("format", "name", "description", "world", "start", "targets", "current", "episode", "obstacles")
_WORLD_KEYS = ("north", "east", "walls")
_START_KEYS = ("north", "east", "heading_deg", "random")
_TARGET_KEYS = ("radius", "points", "random", "min_clearance")
_CURRENT_KEYS = ("north", "east")
_EPISODE_KEYS = ("max_steps_per_target",)
_OBSTACLE_KEYS = {
    "box": ("kind", "center", "size", "angle_deg"),
    "circle": ("kind", "center", "radius"),
    "polygon": ("kind", "points"),
}


class ScenarioError(UserError):
    """A scenario file (or a request made of a scenario) that cannot be honoured."""


Point = tuple[float, float]


@dataclass(frozen=True)
class Obstacle:
    """One obstacle. Fields a kind does not use are None."""

    kind: str  # "box", "circle" or "polygon"
    center: Point | None = None  # box, circle: (north, east)
    size: Point | None = None  # box: length along north, along east, before rotation
    angle_deg: float | None = None  # box: rotation about the centre, clockwise from north
    radius: float | None = None  # circle
    points: tuple[Point, ...] | None = None  # polygon: (north, east) vertices in order

    def entry(self) -> str:
        """This obstacle in the C core's obstacle-string syntax (floats written with repr)."""
        if self.kind == "box":
            (n, e), (sn, se) = self.center, self.size
            return f"box {n!r} {e!r} {sn!r} {se!r} {self.angle_deg!r}"
        if self.kind == "circle":
            n, e = self.center
            return f"circle {n!r} {e!r} {self.radius!r}"
        if self.kind == "polygon":
            return "polygon " + " ".join(f"{n!r} {e!r}" for n, e in self.points)
        raise ValueError(f"unknown obstacle kind {self.kind!r}")

    def vertices(self) -> tuple[Point, ...] | None:
        """Outline (north, east) of a box or polygon, as the C core builds it; None for a circle."""
        if self.kind == "polygon":
            return self.points
        if self.kind == "box":
            (n, e), (sn, se) = self.center, self.size
            a = math.radians(self.angle_deg)
            c, s = math.cos(a), math.sin(a)
            hn, he = sn / 2, se / 2
            # rotation clockwise from north, the same sense as psi (auv_world_parse)
            return tuple((n + c * dn - s * de, e + s * dn + c * de) for dn, de in ((-hn, -he), (-hn, he), (hn, he), (hn, -he)))
        return None


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    path: Path | None
    world_north: float
    world_east: float
    walls: bool
    start_north: float | None  # None only when start_random and the file gives no pose
    start_east: float | None
    start_heading_deg: float | None
    start_random: bool
    target_radius: float
    target_points: tuple[Point, ...] | None  # fixed targets in order, or None when random
    target_random: int  # targets drawn per episode (0 with fixed points)
    target_min_clearance: float
    current_north: float
    current_east: float
    max_steps_per_target: int
    obstacles: tuple[Obstacle, ...]

    # -- derived -----------------------------------------------------------------------------
    @property
    def n_targets(self) -> int:
        """Targets per episode: the fixed points, or the number drawn."""
        return len(self.target_points) if self.target_points is not None else self.target_random

    @property
    def source(self) -> str:
        """How messages name this scenario's file."""
        return self.path.name if self.path is not None else f"scenario '{self.name}'"

    def with_current(self, north: float, east: float) -> "Scenario":
        """The same scenario with a constant current (m/s, earth frame), e.g. (-0.25, 0) south."""
        return dataclasses.replace(self, current_north=float(north), current_east=float(east))

    def obstacles_string(self) -> str:
        """The obstacles in the C core's format: entries separated by ';'."""
        return "; ".join(o.entry() for o in self.obstacles)

    def plant_parameters(self, start: tuple[float, float, float] | None = None) -> dict:
        """FMU / BatchPlant parameters of this scenario: the world, the obstacles, the start.

        `start` (north, east, heading_deg) overrides the file's pose, e.g. with sample_start();
        a random-start scenario whose file gives no pose needs it.
        """
        if start is None:
            if self.start_north is None:
                raise ScenarioError(
                    f"{self.source}: start.random: the start is drawn per episode and the file gives no "
                    "pose: pass one (e.g. plant_parameters(start=scenario.sample_start(rng)))"
                )
            start = (self.start_north, self.start_east, self.start_heading_deg)
        north, east, heading_deg = (float(x) for x in start)
        return {
            "initial_north": north,
            "initial_east": east,
            "initial_psi": math.radians(heading_deg),
            **self._geometry_parameters(),
        }

    def _geometry_parameters(self) -> dict:
        return {
            "world_north": self.world_north,
            "world_east": self.world_east,
            "walls": self.walls,
            "obstacles": self.obstacles_string(),
        }

    # -- geometry, asked of the plant ------------------------------------------------------
    def point_clearance(self, north: float, east: float) -> float:
        """Distance from a point to the nearest obstacle or wall (0 inside or touching)."""
        return _plant_for(self).point_clearance(0, (float(north), float(east)))

    def hull_axis_clearance(self, north: float, east: float, heading_deg: float) -> float:
        """Distance from the hull's axis segment at this pose to the nearest obstacle or wall.

        The hull touches an obstacle when it is <= hull_radius, the safety shell when it is
        <= shell_radius (the plant's collision test).
        """
        a, b = hull_axis(north, east, heading_deg)
        return _plant_for(self).segment_clearance(0, a, b)

    def pose_is_clear(self, north: float, east: float, heading_deg: float) -> bool:
        """The safety shell at this pose touches nothing (the plant would not flag a collision)."""
        return self.hull_axis_clearance(north, east, heading_deg) > vehicle_dimensions()["shell_radius"]

    # -- free-space sampling ---------------------------------------------------------------
    def sample_start(self, rng) -> tuple[float, float, float]:
        """A pose (north, east, heading_deg) drawn uniformly whose safety shell is clear."""
        for _ in range(MAX_TRIES):
            n = float(rng.uniform(0.0, self.world_north))
            e = float(rng.uniform(0.0, self.world_east))
            h = float(rng.uniform(0.0, 360.0))
            if self.pose_is_clear(n, e, h):
                return n, e, h
        raise ScenarioError(
            f"{self.source}: start.random: no clear start pose found in {MAX_TRIES} draws: the free "
            "space is too small (or the world is filled with obstacles)"
        )

    def sample_targets(self, rng, n: int | None = None, max_clearance: float | None = None) -> list[Point]:
        """`n` targets (default: targets.random) drawn uniformly, each at least
        target_min_clearance from every obstacle and wall (and, with `max_clearance`, at most
        that far from the nearest one: a target close to a wall)."""
        n = self.target_random if n is None else int(n)
        plant = _plant_for(self)
        hi = math.inf if max_clearance is None else float(max_clearance)
        out: list[Point] = []
        for k in range(n):
            for _ in range(MAX_TRIES):
                p = (float(rng.uniform(0.0, self.world_north)), float(rng.uniform(0.0, self.world_east)))
                c = plant.point_clearance(0, p)
                if self.target_min_clearance <= c <= hi and c > 0.0:
                    out.append(p)
                    break
            else:
                band = f" and at most {hi:g} m" if max_clearance is not None else ""
                raise ScenarioError(
                    f"{self.source}: targets.min_clearance: no point at least {self.target_min_clearance:g} m{band} "
                    f"from every obstacle and wall found in {MAX_TRIES} draws (target {k + 1} of {n}): "
                    "the free space is too small"
                )
        return out


# ---------------------------------------------------------------------------- the vehicle ---
@lru_cache(maxsize=1)
def vehicle_dimensions() -> dict:
    """The plant's own hull numbers (length, hull_radius, shell_radius), from its variable table."""
    from mapless.plant.native import variable

    return {k: float(variable(k).start) for k in ("length", "hull_radius", "shell_radius")}


def hull_axis(north: float, east: float, heading_deg: float) -> tuple[Point, Point]:
    """End points of the hull capsule's axis at a pose: the segment along the heading from
    -(length/2 - hull_radius) to +(length/2 - hull_radius) about the centre (the C core's
    hull_segment)."""
    d = vehicle_dimensions()
    half = 0.5 * d["length"] - d["hull_radius"]
    psi = math.radians(heading_deg)
    c, s = math.cos(psi), math.sin(psi)
    return (north - c * half, east - s * half), (north + c * half, east + s * half)


# --------------------------------------------------------------------- the geometry plant ---
def _plant_for(scn: Scenario):
    """The scenario's geometry oracle: a one-vehicle BatchPlant, cached per distinct world (so
    with_current() and equal scenarios share it)."""
    from mapless.plant.batch import PlantError

    p = scn._geometry_parameters()
    try:
        return _geometry_plant(p["world_north"], p["world_east"], p["walls"], p["obstacles"])
    except PlantError as exc:
        raise ScenarioError(f"{scn.source}: the plant refused the world: {exc}") from None


@lru_cache(maxsize=32)
def _geometry_plant(world_north: float, world_east: float, walls: bool, obstacles: str):
    from mapless.plant.batch import BatchPlant

    plant = BatchPlant(1)
    plant.set_parameters({"world_north": world_north, "world_east": world_east, "walls": walls, "obstacles": obstacles})
    plant.init()  # a refusal raises before anything is cached
    return plant


def _what_touches(scn: Scenario, a: Point, b: Point, limit: float) -> str:
    """Name what lies within `limit` of segment a-b: 'obstacles[3] (box)' or 'the wall'."""
    from mapless.plant.batch import BatchPlant

    with BatchPlant(1) as probe:
        for i, o in enumerate(scn.obstacles):
            probe.set_parameters({"walls": False, "obstacles": o.entry()})
            probe.init()
            if probe.segment_clearance(0, a, b) <= limit:
                return f"obstacles[{i}] ({o.kind})"
        if scn.walls:
            probe.set_parameters(
                {"walls": True, "world_north": scn.world_north, "world_east": scn.world_east, "obstacles": ""}
            )
            probe.init()
            if probe.segment_clearance(0, a, b) <= limit:
                return "the wall"
    return "an obstacle"


# ------------------------------------------------------------------------- open water ---
def open_water_toml(name: str, points: Sequence[Sequence[float]], *, description: str,
                    radius: float = DEFAULT_TARGET_RADIUS, max_steps_per_target: int = DEFAULT_MAX_STEPS) -> str:
    """The text of a scenario file in open water: a walled 180 m x 360 m world, no obstacles, no
    current, the vehicle at (90, 100) heading east (090), and the fixed targets `points` [[north,
    east], ...] of `radius` m. The world of the HIL benchmark and of the two-process tests."""
    return f"""format = {FORMAT}
name = {json.dumps(name)}
description = {json.dumps(description)}

[world]
north = 180.0
east = 360.0
walls = true

[start]
north = 90.0
east = 100.0
heading_deg = 90.0
random = false

[targets]
radius = {float(radius)!r}
points = {json.dumps([[float(n), float(e)] for n, e in points])}

[episode]
max_steps_per_target = {int(max_steps_per_target)}
"""


# ------------------------------------------------------------------------------ loading ---
def bundled_scenarios() -> list[str]:
    """Names of the scenarios shipped with mapless (plant/scenarios/*.toml)."""
    return sorted(p.stem for p in BUNDLED_DIR.glob("*.toml"))


def scenario_fence(scn: Scenario) -> tuple[float, float, float, float] | None:
    """A walled scenario's operating area, (north min, north max, east min, east max) in m: its
    boundary, which the navigation layer treats as a wall before the sonars have seen it, and
    the fence the vehicle serves (an open world: None)."""
    return (0.0, float(scn.world_north), 0.0, float(scn.world_east)) if scn.walls else None


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A bundled scenario by name (`training`, `single-target`, `multi-target`) or any .toml file."""
    text = str(name_or_path)
    bundled = bundled_scenarios()
    if text in bundled:
        return _load_file(BUNDLED_DIR / f"{text}.toml", display=f"{text}.toml")
    path = Path(name_or_path).expanduser()
    if path.is_file():
        return _load_file(path, display=text)
    names = ", ".join(bundled)
    if path.exists():
        raise ScenarioError(f"{text}: not a scenario file (a directory?); bundled scenarios: {names}")
    raise ScenarioError(f"{text}: no such scenario file and no bundled scenario of that name (bundled: {names})")


def _load_file(path: Path, display: str) -> Scenario:
    try:
        with open(path, "rb") as fp:
            data = tomllib.load(fp)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{display}: TOML syntax error: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{display}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise ScenarioError(f"{display}: cannot read the file: {exc.strerror or exc}") from None
    scn = parse_scenario(data, display, path=path.resolve())
    if scn.target_points:
        # a file's own fault; a generated world gets the stricter verdict of check_feasible instead
        _check_reachable(scn, _Reader(display))
    return scn


def parse_scenario(data: dict, source: str, path: Path | None = None) -> Scenario:
    """Check a parsed TOML document and build the Scenario; `source` names it in messages."""
    r = _Reader(source)
    r.keys(data, "", _TOP_KEYS)
    fmt = r.require(data, "", "format")
    if isinstance(fmt, bool) or not isinstance(fmt, int) or fmt != FORMAT:
        r.fail("format", f"must be {FORMAT} (the only format this mapless reads), got {_show(fmt)}")
    name = r.string(data, "", "name", required=True)
    if not name.strip():
        r.fail("name", "must not be empty")
    description = r.string(data, "", "description", default="")

    world = r.table(data, "", "world", _WORLD_KEYS, required=True)
    wn = r.number(world, "world", "north", positive=True)
    we = r.number(world, "world", "east", positive=True)
    walls = r.boolean(world, "world", "walls", default=DEFAULT_WALLS)

    start = r.table(data, "", "start", _START_KEYS, required=True)
    s_random = r.boolean(start, "start", "random", default=DEFAULT_START_RANDOM)
    pose_keys = ("north", "east", "heading_deg")
    given = [k for k in pose_keys if k in start]
    if s_random and not given:
        sn = se = sh = None
    else:
        if s_random and len(given) != 3:
            missing = [k for k in pose_keys if k not in start]
            r.fail(f"start.{missing[0]}", "missing (with random = true give all of north, east, heading_deg or none)")
        sn = r.number(start, "start", "north")
        se = r.number(start, "start", "east")
        sh = r.number(start, "start", "heading_deg")
        r.inside_world("start.north", sn, wn, "north")
        r.inside_world("start.east", se, we, "east")

    targets = r.table(data, "", "targets", _TARGET_KEYS, required=True)
    t_radius = r.number(targets, "targets", "radius", default=DEFAULT_TARGET_RADIUS, positive=True)
    min_clear = r.number(targets, "targets", "min_clearance", default=DEFAULT_MIN_CLEARANCE, nonnegative=True)
    t_random = 0
    if "random" in targets:
        t_random = r.integer(targets, "targets", "random", minimum=0)
    t_points = None
    if "points" in targets:
        t_points = r.points(targets["points"], "targets.points", minimum=1)
        if t_random:
            r.fail("targets", f"points and random are exclusive: give fixed points or random = N, not both (random = {t_random})")
        for k, (n, e) in enumerate(t_points):
            if not (0.0 <= n <= wn and 0.0 <= e <= we):
                r.fail(f"targets.points[{k}]", f"{_show_point((n, e))} is outside the world (north 0 to {wn:g}, east 0 to {we:g})")
    elif t_random == 0:
        if "random" in targets:
            r.fail("targets.random", "must be >= 1 when no points are given, got 0")
        r.fail("targets", "neither points nor random: give points = [[north, east], ...] or random = N")

    current = r.table(data, "", "current", _CURRENT_KEYS, required=False) or {}
    cn = r.number(current, "current", "north", default=0.0)
    ce = r.number(current, "current", "east", default=0.0)

    episode = r.table(data, "", "episode", _EPISODE_KEYS, required=False) or {}
    max_steps = r.integer(episode, "episode", "max_steps_per_target", default=DEFAULT_MAX_STEPS, minimum=1)

    obstacles = tuple(r.obstacles(data.get("obstacles", [])))
    for i, o in enumerate(obstacles):
        if not _overlaps_world(o, wn, we):
            key = f"obstacles[{i}].points" if o.kind == "polygon" else f"obstacles[{i}].center"
            r.fail(key, f"the {o.kind} lies entirely outside the world (north 0 to {wn:g}, east 0 to {we:g})")

    scn = Scenario(
        name=name,
        description=description,
        path=path,
        world_north=wn,
        world_east=we,
        walls=walls,
        start_north=sn,
        start_east=se,
        start_heading_deg=sh,
        start_random=s_random,
        target_radius=t_radius,
        target_points=t_points,
        target_random=t_random if t_points is None else 0,
        target_min_clearance=min_clear,
        current_north=cn,
        current_east=ce,
        max_steps_per_target=max_steps,
        obstacles=obstacles,
    )
    _check_positions(scn, r)
    return scn


def _check_positions(scn: Scenario, r: "_Reader") -> None:
    """The start (hull and safety shell) and the fixed targets must lie in free water."""
    plant = _plant_for(scn)
    dims = vehicle_dimensions()
    if scn.start_north is not None:
        a, b = hull_axis(scn.start_north, scn.start_east, scn.start_heading_deg)
        d = plant.segment_clearance(0, a, b)
        pose = f"the start {_show_point((scn.start_north, scn.start_east))} heading {scn.start_heading_deg:g} deg"
        if d <= dims["hull_radius"]:
            what = _what_touches(scn, a, b, dims["hull_radius"])
            where = "is outside the walls or touches the wall" if what == "the wall" else f"lies inside {what}"
            r.fail("start", f"{pose} {where} (the hull overlaps it)")
        if d <= dims["shell_radius"]:
            what = _what_touches(scn, a, b, dims["shell_radius"])
            r.fail(
                "start",
                f"{pose} is too close to {what}: its safety shell (radius {dims['shell_radius']:g} m) touches it; "
                f"the hull is {d - dims['hull_radius']:.3g} m from it, "
                f"the shell needs more than {dims['shell_radius'] - dims['hull_radius']:.3g} m "
                "(it would start in collision)",
            )
    for k, p in enumerate(scn.target_points or ()):
        if plant.point_clearance(0, p) <= 0.0:
            what = _what_touches(scn, p, p, 0.0)
            where = "lies on the wall" if what == "the wall" else f"lies inside {what}"
            r.fail(f"targets.points[{k}]", f"the target {_show_point(p)} {where}")


# --------------------------------------------------------------- sealed-off targets ---
SEAL_CELL_M = 0.5  # grid cell of the reachability test; must stay below shell_radius * sqrt(2)


class _FreeCells:
    """An 8-connected grid over the water, whose free cells over-approximate where the vehicle's
    centre can be: a collision-free pose keeps its centre more than shell_radius (r) from
    everything, clearance is 1-Lipschitz and a cell's points lie within h / sqrt(2) of its
    centre, so every cell a collision-free path crosses has centre clearance > r - h / sqrt(2).
    No free path on this grid therefore proves that no collision-free path exists."""

    def __init__(self, scn: Scenario, h: float = SEAL_CELL_M):
        self.plant, self.h = _plant_for(scn), h
        self.need = vehicle_dimensions()["shell_radius"] - h / math.sqrt(2)
        lo_n, lo_e, hi_n, hi_e = 0.0, 0.0, scn.world_north, scn.world_east
        if not scn.walls:  # open water all round: the grid runs a margin past the world and the obstacles
            for o in scn.obstacles:
                pts = o.vertices() or [(o.center[0] + dn, o.center[1] + de) for dn, de in
                                       ((-o.radius, -o.radius), (o.radius, o.radius))]
                lo_n, hi_n = min(lo_n, *(q[0] for q in pts)), max(hi_n, *(q[0] for q in pts))
                lo_e, hi_e = min(lo_e, *(q[1] for q in pts)), max(hi_e, *(q[1] for q in pts))
            lo_n, lo_e, hi_n, hi_e = lo_n - 2 * h, lo_e - 2 * h, hi_n + 2 * h, hi_e + 2 * h
        self.origin = (lo_n, lo_e)
        self.rows, self.cols = math.ceil((hi_n - lo_n) / h), math.ceil((hi_e - lo_e) / h)
        self.walls, self.extent = scn.walls, (scn.world_north, scn.world_east)
        self._free: dict[tuple[int, int], bool] = {}

    def cell(self, p: Point) -> tuple[int, int]:
        return (min(self.rows - 1, max(0, int((p[0] - self.origin[0]) // self.h))),
                min(self.cols - 1, max(0, int((p[1] - self.origin[1]) // self.h))))

    def centre(self, c: tuple[int, int]) -> Point:
        return (self.origin[0] + (c[0] + 0.5) * self.h, self.origin[1] + (c[1] + 0.5) * self.h)

    def free(self, c: tuple[int, int]) -> bool:
        if c not in self._free:
            n, e = self.centre(c)
            inside = 0.0 <= n <= self.extent[0] and 0.0 <= e <= self.extent[1]
            # a centre past the walls lies within h / 2 of them: no cell of a collision-free path
            self._free[c] = (inside or not self.walls) and self.plant.point_clearance(0, (n, e)) > self.need
        return self._free[c]

    def near(self, p: Point, radius: float) -> set[tuple[int, int]]:
        """The free cells whose centre lies within `radius` of p."""
        span = int(radius // self.h) + 1
        r0, c0 = self.cell(p)
        out = set()
        for i in range(max(0, r0 - span), min(self.rows, r0 + span + 1)):
            for j in range(max(0, c0 - span), min(self.cols, c0 + span + 1)):
                q = self.centre((i, j))
                if math.hypot(q[0] - p[0], q[1] - p[1]) <= radius and self.free((i, j)):
                    out.add((i, j))
        return out

    def connected(self, a: set, b: set) -> bool:
        """Whether a free path joins a cell of `a` to a cell of `b`: two best-first searches, one
        from each side, a step each in turn, so a sealed pocket is exhausted in about its own
        area whichever side it is on."""
        import heapq

        if not a or not b:
            return False
        seen = [set(a), set(b)]
        if seen[0] & seen[1]:
            return True
        aim = [self.centre(next(iter(b))), self.centre(next(iter(a)))]
        heaps = [[(0.0, c) for c in a], [(0.0, c) for c in b]]
        for h in heaps:
            heapq.heapify(h)
        while heaps[0] and heaps[1]:
            for side in (0, 1):
                _, (i, j) = heapq.heappop(heaps[side])
                for di in (-1, 0, 1):
                    for dj in (-1, 0, 1):
                        c = (i + di, j + dj)
                        if c in seen[side] or not (0 <= c[0] < self.rows and 0 <= c[1] < self.cols) or not self.free(c):
                            continue
                        if c in seen[1 - side]:
                            return True
                        seen[side].add(c)
                        q, t = self.centre(c), aim[side]
                        heapq.heappush(heaps[side], (math.hypot(q[0] - t[0], q[1] - t[1]), c))
                if not heaps[side]:
                    return False
        return False


def _check_reachable(scn: Scenario, r: "_Reader") -> None:
    """Every fixed target must be reachable from the start (from the first target when the start
    is drawn per episode) without the safety shell touching anything: a target sealed inside a
    ring of obstacles is an error in the file."""
    k = _sealed_target(scn)
    if k is not None:
        what = "the start" if scn.start_north is not None else "targets.points[0]"
        r.fail(f"targets.points[{k}]", f"the target {_show_point(scn.target_points[k])} is sealed off: no way from "
               f"{what} reaches it without the safety shell (radius {vehicle_dimensions()['shell_radius']:g} m) "
               "touching an obstacle or the wall")


@lru_cache(maxsize=64)
def _sealed_target(scn: Scenario) -> int | None:
    """Index of the first fixed target that no collision-free path reaches, None if all are reached."""
    grid = _FreeCells(scn)
    shell = vehicle_dimensions()["shell_radius"]
    reach = scn.target_radius + vehicle_dimensions()["length"] / 2 + grid.h / math.sqrt(2)  # the hull touches the circle
    if scn.start_north is not None:  # its cell is free: the start's shell is clear (checked above)
        home = (scn.start_north, scn.start_east)
        origin, first = {grid.cell(home)}, 0
    else:
        home = scn.target_points[0]
        origin, first = grid.near(home, reach), 1
    # points known to be in the origin's water: a straight line from one with clearance > shell
    # crosses only free cells, so it settles a target without a search
    known = [home] if scn.start_north is not None or grid.plant.point_clearance(0, home) > shell else []
    for k in range(first, len(scn.target_points)):
        p = scn.target_points[k]
        if not any(grid.plant.segment_clearance(0, q, p) > shell for q in known):
            if not grid.connected(origin, grid.near(p, reach)):
                return k
        if grid.plant.point_clearance(0, p) > shell:
            known.append(p)
    return None


# ------------------------------------------------------------------------------ checks ---
def _show(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f"the string {v!r}"
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, dict):
        return "a table"
    if isinstance(v, list):
        s = repr(v)
        return s if len(s) <= 60 else s[:57] + "..."
    return repr(v)


def _show_point(p: Sequence[float]) -> str:
    return f"[{p[0]:g}, {p[1]:g}]"


def _kind_of(v: Any) -> str:
    if isinstance(v, bool):
        return f"the boolean {_show(v)}"
    if isinstance(v, str):
        return _show(v)
    if isinstance(v, dict):
        return "a table"
    if isinstance(v, list):
        return f"an array {_show(v)}"
    if isinstance(v, (int, float)):
        return f"the number {_show(v)}"
    return f"a {type(v).__name__} ({v!r})"


def _join(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


class _Reader:
    def __init__(self, source: str):
        self.source = source

    def fail(self, key: str, what: str):
        raise ScenarioError(f"{self.source}: {key}: {what}")

    def keys(self, tbl: dict, prefix: str, allowed: Iterable[str], note: str = "") -> None:
        allowed = tuple(allowed)
        for key in tbl:
            if key not in allowed:
                close = difflib.get_close_matches(key, allowed, n=1)
                hint = f"did you mean '{close[0]}'? " if close else ""
                self.fail(_join(prefix, key), f"unknown key{note} ({hint}allowed: {', '.join(allowed)})")

    def require(self, tbl: dict, prefix: str, key: str):
        if key not in tbl:
            self.fail(_join(prefix, key), "missing (required)")
        return tbl[key]

    def table(self, tbl: dict, prefix: str, key: str, allowed: Iterable[str], required: bool) -> dict | None:
        if key not in tbl:
            if required:
                self.fail(_join(prefix, key), f"missing (required table [{_join(prefix, key)}])")
            return None
        v = tbl[key]
        if not isinstance(v, dict):
            self.fail(_join(prefix, key), f"must be a table [{_join(prefix, key)}], got {_kind_of(v)}")
        self.keys(v, _join(prefix, key), allowed)
        return v

    def string(self, tbl: dict, prefix: str, key: str, required: bool = False, default: str | None = None) -> str:
        if key not in tbl:
            if required:
                self.fail(_join(prefix, key), "missing (required)")
            return default
        v = tbl[key]
        if not isinstance(v, str):
            self.fail(_join(prefix, key), f"must be a string, got {_kind_of(v)}")
        return v

    def boolean(self, tbl: dict, prefix: str, key: str, default: bool) -> bool:
        if key not in tbl:
            return default
        v = tbl[key]
        if not isinstance(v, bool):
            self.fail(_join(prefix, key), f"must be true or false, got {_kind_of(v)}")
        return v

    def value_number(self, v: Any, key: str, positive=False, nonnegative=False) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(key, f"must be a number, got {_kind_of(v)}")
        x = float(v)
        if not math.isfinite(x):
            self.fail(key, f"must be a finite number, got {_show(x)}")
        if positive and not x > 0:
            self.fail(key, f"must be > 0, got {_show(v)}")
        if nonnegative and not x >= 0:
            self.fail(key, f"must be >= 0, got {_show(v)}")
        return x

    def number(self, tbl: dict, prefix: str, key: str, default: float | None = None, positive=False, nonnegative=False) -> float:
        if key not in tbl:
            if default is None:
                self.fail(_join(prefix, key), "missing (required)")
            return float(default)
        return self.value_number(tbl[key], _join(prefix, key), positive, nonnegative)

    def integer(self, tbl: dict, prefix: str, key: str, default: int | None = None, minimum: int | None = None) -> int:
        k = _join(prefix, key)
        if key not in tbl:
            if default is None:
                self.fail(k, "missing (required)")
            return default
        v = tbl[key]
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(k, f"must be a whole number (an integer, no decimal point), got {_kind_of(v)}")
        if minimum is not None and v < minimum:
            self.fail(k, f"must be >= {minimum}, got {v}")
        return v

    def inside_world(self, key: str, x: float, extent: float, axis: str) -> None:
        if not 0.0 <= x <= extent:
            self.fail(key, f"must be within the world, 0 to {extent:g} along {axis}, got {_show(x)}")

    def point(self, v: Any, key: str) -> Point:
        if not isinstance(v, list):
            self.fail(key, f"must be a point [north, east], got {_kind_of(v)}")
        if len(v) != 2:
            self.fail(key, f"must be a point [north, east] (2 numbers), got {len(v)} values")
        return (self.value_number(v[0], f"{key}[0]"), self.value_number(v[1], f"{key}[1]"))

    def points(self, v: Any, key: str, minimum: int) -> tuple[Point, ...]:
        if not isinstance(v, list):
            self.fail(key, f"must be an array of points [[north, east], ...], got {_kind_of(v)}")
        if len(v) < minimum:
            self.fail(key, f"needs at least {minimum} point{'s' if minimum > 1 else ''}, got {len(v)}")
        return tuple(self.point(p, f"{key}[{i}]") for i, p in enumerate(v))

    def obstacles(self, v: Any) -> list[Obstacle]:
        if not isinstance(v, list):
            self.fail("obstacles", f"must be an array of tables [[obstacles]], got {_kind_of(v)}")
        out = []
        for i, o in enumerate(v):
            pre = f"obstacles[{i}]"
            if not isinstance(o, dict):
                self.fail(pre, f"must be a table [[obstacles]], got {_kind_of(o)}")
            kind = o.get("kind")
            if "kind" not in o:
                self.fail(f"{pre}.kind", f"missing (required: one of {', '.join(_OBSTACLE_KEYS)})")
            if not isinstance(kind, str):
                self.fail(f"{pre}.kind", f"must be a string, one of {', '.join(_OBSTACLE_KEYS)}; got {_kind_of(kind)}")
            if kind not in _OBSTACLE_KEYS:
                self.fail(f"{pre}.kind", f"unknown kind {kind!r} (expected {', '.join(_OBSTACLE_KEYS)})")
            self.keys(o, pre, _OBSTACLE_KEYS[kind], note=f" for a {kind}")
            if kind == "box":
                center = self.point(self.require(o, pre, "center"), f"{pre}.center")
                size_v = self.require(o, pre, "size")
                size = self.point(size_v, f"{pre}.size")
                for j, s in enumerate(size):
                    if not s > 0:
                        self.fail(f"{pre}.size[{j}]", f"must be > 0, got {_show(s)}")
                angle = self.number(o, pre, "angle_deg", default=0.0)
                out.append(Obstacle("box", center=center, size=size, angle_deg=angle))
            elif kind == "circle":
                center = self.point(self.require(o, pre, "center"), f"{pre}.center")
                self.require(o, pre, "radius")
                radius = self.number(o, pre, "radius", positive=True)
                out.append(Obstacle("circle", center=center, radius=radius))
            else:
                pts = self.points(self.require(o, pre, "points"), f"{pre}.points", minimum=3)
                if len(pts) > MAX_POLYGON_POINTS:
                    self.fail(f"{pre}.points", f"at most {MAX_POLYGON_POINTS} points, got {len(pts)}")
                problem = polygon_problem(pts)
                if problem:
                    self.fail(f"{pre}.points", problem)
                out.append(Obstacle("polygon", points=pts))
        return out


# ---------------------------------------------------------------------- polygon checks ---
def _inside_polygon(p: Point, pts: Sequence[Point]) -> bool:
    """Even-odd rule (a ray towards +east)."""
    inside = False
    for (n1, e1), (n2, e2) in zip(pts, pts[1:] + pts[:1]):
        if (n1 > p[0]) != (n2 > p[0]) and p[1] < e1 + (p[0] - n1) * (e2 - e1) / (n2 - n1):
            inside = not inside
    return inside


def _overlaps_world(o: Obstacle, world_north: float, world_east: float) -> bool:
    """Whether any of the obstacle lies in the world [0, north] x [0, east] (touching counts)."""
    if o.kind == "circle":
        n = min(max(o.center[0], 0.0), world_north)
        e = min(max(o.center[1], 0.0), world_east)
        return math.hypot(o.center[0] - n, o.center[1] - e) <= o.radius
    pts = tuple(o.vertices())
    rect = ((0.0, 0.0), (0.0, world_east), (world_north, world_east), (world_north, 0.0))
    if any(0.0 <= n <= world_north and 0.0 <= e <= world_east for n, e in pts) or _inside_polygon(rect[0], pts):
        return True
    edges = list(zip(pts, pts[1:] + pts[:1]))
    return any(_segments_touch(a, b, c, d) for a, b in edges for c, d in zip(rect, rect[1:] + rect[:1]))


def _orient(a: Point, b: Point, c: Point) -> float:
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


def _on_segment(a: Point, b: Point, p: Point) -> bool:
    """p, known collinear with a-b, lies on the closed segment a-b."""
    return min(a[0], b[0]) <= p[0] <= max(a[0], b[0]) and min(a[1], b[1]) <= p[1] <= max(a[1], b[1])


def _segments_touch(a: Point, b: Point, c: Point, d: Point) -> bool:
    o1, o2, o3, o4 = _orient(a, b, c), _orient(a, b, d), _orient(c, d, a), _orient(c, d, b)
    if ((o1 > 0 and o2 < 0) or (o1 < 0 and o2 > 0)) and ((o3 > 0 and o4 < 0) or (o3 < 0 and o4 > 0)):
        return True
    return (
        (o1 == 0 and _on_segment(a, b, c))
        or (o2 == 0 and _on_segment(a, b, d))
        or (o3 == 0 and _on_segment(c, d, a))
        or (o4 == 0 and _on_segment(c, d, b))
    )


def polygon_problem(pts: Sequence[Point]) -> str | None:
    """Why these vertices do not make a simple polygon (None when they do)."""
    n = len(pts)
    seen: dict[Point, int] = {}
    for i, p in enumerate(pts):
        if p in seen:
            extra = " (do not repeat the first point at the end: the polygon closes itself)" if i == n - 1 and seen[p] == 0 else ""
            return f"points[{seen[p]}] and points[{i}] are the same point {_show_point(p)}{extra}"
        seen[p] = i
    area2 = sum(pts[i][0] * pts[(i + 1) % n][1] - pts[(i + 1) % n][0] * pts[i][1] for i in range(n))
    edges = [(pts[i], pts[(i + 1) % n]) for i in range(n)]
    name = lambda i: f"edge points[{i}]-points[{(i + 1) % n}]"  # noqa: E731
    for i in range(n):
        for j in range(i + 1, n):
            (a, b), (c, d) = edges[i], edges[j]
            if j == i + 1 or (i == 0 and j == n - 1):
                # adjacent edges share one vertex; they must not fold back onto each other
                if j == i + 1:
                    shared, pa, pb = b, a, d  # a-b, b-d
                else:
                    shared, pa, pb = a, b, c  # a-b and c-a
                if _orient(pa, shared, pb) == 0 and (_on_segment(shared, pa, pb) or _on_segment(shared, pb, pa)):
                    return f"not a simple polygon: {name(i)} and {name(j)} overlap (the outline folds back on itself)"
                continue
            if _segments_touch(a, b, c, d):
                return f"not a simple polygon: {name(i)} crosses or touches {name(j)} (the outline must not self-intersect)"
    if area2 == 0:
        return "not a simple polygon: its area is zero (all points on one line)"
    return None
