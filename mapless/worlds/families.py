"""World families: obstacle layouts drawn from a numpy Generator.

Each family is a function ``family(rng, region) -> Layout`` that fills a rectangle of the
world (north n0..n1, east e0..e1; the whole world unless `mixed` splits it into strips) with
obstacles of the scenario format (:class:`mapless.plant.scenario.Obstacle`) and may say where
the start and the targets should be drawn (zones), so that a world poses the problem its
family is about (a slalom starts on one side and ends on the other; a trap's target lies
behind it). The generator (:mod:`mapless.worlds.generator`) draws the start and targets in
free space, checks feasibility and redraws on failure; a family never needs to be feasible
by construction, only usually.

Families
- ``bars``: long thin boxes on a jittered grid at assorted angles, like the bundled
  ``training`` map.
- ``rocks``: circles and star-shaped polygons, of mixed size (radius 1.5 m to 14 m).
- ``piers``: long boxes from the north and south shore (30 % to 65 % of the world's depth,
  always longer than 1.5 x the 20 m sonar range), some with a T-head; the start and the
  targets lie in slips between piers, two slips apart at least.
- ``slalom``: long walls from alternate shores; the start lies before the first wall, the
  last target beyond the last one.
- ``traps``: U- and L-shaped dead ends built from boxes, deeper than the sonar range sees
  round; the first three are aimed in a chain: the start lies in front of the first one's
  opening and target 1 behind its base, the second opens towards target 1 with target 2
  behind it, and so on.
- ``mixed``: the world split into 2 or 3 strips along east, each filled by one of the other
  families; 60 % of the time the start and targets follow one strip's zones (its slalom, its
  chain of traps), otherwise they are drawn anywhere.

All numbers are rounded to centimetres (GRID) so a written file loads back to the same world.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from mapless.plant.scenario import Obstacle, polygon_problem

GRID = 0.01  # metres: every coordinate a family writes is a multiple of this
SONAR_RANGE_M = 20.0  # the paper's sonar range; piers and slalom walls run well beyond it


def r2(x: float) -> float:
    """Rounded to the centimetre (the precision of generated files)."""
    return round(float(x), 2) + 0.0  # + 0.0: no -0.0 in files


@dataclass(frozen=True)
class Region:
    """A rectangle of the world: north n0..n1, east e0..e1 (metres)."""

    n0: float
    n1: float
    e0: float
    e1: float

    @property
    def height(self) -> float:
        return self.n1 - self.n0

    @property
    def width(self) -> float:
        return self.e1 - self.e0

    @property
    def area(self) -> float:
        return self.height * self.width

    def shrink(self, m: float) -> "Region":
        return Region(self.n0 + m, self.n1 - m, self.e0 + m, self.e1 - m)

    def contains(self, p, margin: float = 0.0) -> bool:
        return self.n0 + margin <= p[0] <= self.n1 - margin and self.e0 + margin <= p[1] <= self.e1 - margin


@dataclass
class Layout:
    """What a family draws: obstacles, and optionally where the start and targets go.

    start_zone: the start is drawn uniformly in it (None: anywhere in the world).
    start_heading: (centre_deg, half_width_deg) of the start heading (None: any heading).
    target_zones: {target index: zone}; index -1 is the last target. Targets without a zone
    are drawn anywhere in the world.
    """

    obstacles: list[Obstacle] = field(default_factory=list)
    start_zone: Region | None = None
    start_heading: tuple[float, float] | None = None
    target_zones: dict[int, Region] = field(default_factory=dict)


# ----------------------------------------------------------------------------- shapes ---
def box(center, size, angle_deg: float = 0.0) -> Obstacle:
    """A box: size (length along north, along east) before a rotation clockwise from north."""
    return Obstacle(
        "box",
        center=(r2(center[0]), r2(center[1])),
        size=(max(GRID, r2(size[0])), max(GRID, r2(size[1]))),
        angle_deg=r2(angle_deg % 360.0),
    )


def bar(center, length: float, width: float, heading_deg: float) -> Obstacle:
    """A box whose long axis (length) points along heading_deg (clockwise from north)."""
    return box(center, (length, width), heading_deg)


def shore_box(n_base: float, sign: float, length: float, east: float, width: float) -> Obstacle:
    """A box along north from the shore at n_base (sign +1: north of it, -1: south of it),
    touching the shore exactly: its length is rounded to 2 cm so its half is whole cm."""
    length = max(0.02, round(length / 0.02) * 0.02)
    return box((n_base + sign * length / 2, east), (length, width))


def circle(center, radius: float) -> Obstacle:
    return Obstacle("circle", center=(r2(center[0]), r2(center[1])), radius=max(GRID, r2(radius)))


def star_polygon(rng: np.random.Generator, center, radius: float, n_min: int = 5, n_max: int = 11) -> Obstacle | None:
    """A star-shaped polygon around `center` (simple by construction: vertices at increasing
    angles with positive radii); None in the rare case rounding broke it."""
    k = int(rng.integers(n_min, n_max + 1))
    step = 2 * math.pi / k
    # evenly spread angles, each jittered by under half a step: increasing, never equal
    ang = rng.uniform(0.0, 2 * math.pi) + step * (np.arange(k) + rng.uniform(-0.35, 0.35, size=k))
    rad = radius * rng.uniform(0.55, 1.0, size=k)
    pts = tuple((r2(center[0] + r * math.cos(a)), r2(center[1] + r * math.sin(a))) for a, r in zip(ang, rad))
    if polygon_problem(pts):
        return None
    return Obstacle("polygon", points=pts)


def _unit(heading_deg: float) -> tuple[float, float]:
    a = math.radians(heading_deg)
    return math.cos(a), math.sin(a)


def _add(p, d, s: float = 1.0):
    return (p[0] + s * d[0], p[1] + s * d[1])


# ----------------------------------------------------------------------------- families ---
def bars(rng: np.random.Generator, region: Region) -> Layout:
    """Long thin boxes (4 m x 28-42 m) on a jittered grid of ~60 m cells, assorted angles."""
    rows = max(1, round(region.height / 60.0))
    cols = max(1, round(region.width / 60.0))
    ch, cw = region.height / rows, region.width / cols
    angles = (0.0, 30.0, 45.0, 60.0, 90.0, 120.0, 135.0, 150.0)
    out = []
    for i in range(rows):
        for j in range(cols):
            if rng.random() < 0.12:
                continue  # an empty cell now and then
            c = (
                region.n0 + (i + 0.5) * ch + rng.uniform(-0.25, 0.25) * ch,
                region.e0 + (j + 0.5) * cw + rng.uniform(-0.25, 0.25) * cw,
            )
            length = rng.uniform(28.0, 42.0)
            ang = float(angles[rng.integers(len(angles))]) + rng.uniform(-8.0, 8.0)
            out.append(bar(c, length, rng.uniform(3.0, 5.0), ang))
    return Layout(out)


def rocks(rng: np.random.Generator, region: Region) -> Layout:
    """Circles and star-shaped polygons, radius log-uniform in 1.5-14 m, ~1 per 2000 m^2."""
    n = max(1, int(round(region.area / 2000.0 * rng.uniform(0.8, 1.2))))
    out = []
    for _ in range(n):
        r = min(math.exp(rng.uniform(math.log(1.5), math.log(14.0))), 0.25 * min(region.height, region.width))
        c = (rng.uniform(region.n0 + r, region.n1 - r), rng.uniform(region.e0 + r, region.e1 - r))
        if rng.random() < 0.5:
            out.append(circle(c, r))
        else:
            p = star_polygon(rng, c, r)
            out.append(p if p is not None else circle(c, r))
    return Layout(out)


def piers(rng: np.random.Generator, region: Region) -> Layout:
    """Long boxes (3-6 m wide) from the region's north or south edge (the shore), 25-55 m
    apart, 30-65 % of the depth and never under 1.5 x the sonar range (nor over 70 % of the
    depth, in a shallow world); 30 % with a T-head.
    The start lies in one slip (the water between two neighbouring piers) and the first three
    targets each in a slip at least two slips away from the previous point's, so legs go
    round pier heads."""
    h = region.height
    out = []
    xs = []
    e = region.e0 + rng.uniform(15.0, 35.0)
    while e < region.e1 - 15.0:
        width = rng.uniform(3.0, 6.0)
        length = min(max(1.5 * SONAR_RANGE_M, rng.uniform(0.30, 0.65) * h), 0.7 * h)
        south = rng.random() < 0.5
        n_base = region.n0 if south else region.n1
        sign = 1.0 if south else -1.0
        out.append(shore_box(n_base, sign, length, e, width))
        if rng.random() < 0.3:  # a T-head at the tip
            head = rng.uniform(10.0, 20.0)
            out.append(box((n_base + sign * (length - 1.5), e), (3.0, head)))
        xs.append(e)
        e += rng.uniform(25.0, 55.0)
    edges = [region.e0] + xs + [region.e1]
    slips = [Region(region.n0 + 6.0, region.n1 - 6.0, a + 6.0, b - 6.0) for a, b in zip(edges[:-1], edges[1:]) if b - a > 14.0]
    layout = Layout(out)
    if len(slips) >= 3:
        k = int(rng.integers(len(slips)))
        layout.start_zone = slips[k]
        for j in range(3):
            far = [i for i in range(len(slips)) if abs(i - k) >= 2] or [i for i in range(len(slips)) if i != k]
            k = int(far[int(rng.integers(len(far)))])
            layout.target_zones[j] = slips[k]
    return layout


def slalom(rng: np.random.Generator, region: Region) -> Layout:
    """Walls (3-4 m thick) from alternate shores, 65-80 % of the depth, 40-60 m apart; the
    start before the first wall, the last target beyond the last one (either direction)."""
    h = region.height
    spacing = rng.uniform(40.0, 60.0)
    n_walls = max(2, int((region.width - 40.0) // spacing))
    span = spacing * (n_walls - 1)
    first = region.e0 + (region.width - span) / 2
    south = rng.random() < 0.5
    out, xs = [], []
    for k in range(n_walls):
        e = first + k * spacing + rng.uniform(-0.12, 0.12) * spacing
        length = rng.uniform(0.65, 0.80) * h
        n_base = region.n0 if south else region.n1
        sign = 1.0 if south else -1.0
        out.append(shore_box(n_base, sign, length, e, rng.uniform(3.0, 4.0)))
        xs.append(e)
        south = not south
    west = Region(region.n0 + 6.0, region.n1 - 6.0, region.e0 + 6.0, xs[0] - 8.0)
    east = Region(region.n0 + 6.0, region.n1 - 6.0, xs[-1] + 8.0, region.e1 - 6.0)
    a, b = (west, east) if rng.random() < 0.5 else (east, west)
    heading = 90.0 if a is west else 270.0
    return Layout(out, start_zone=a, start_heading=(heading, 60.0), target_zones={-1: b})


def _trap_boxes(kind: str, c, axis_deg: float, width: float, depth: float, t: float) -> list[Obstacle]:
    """A U (base and two sides) or an L (base and one side) whose opening faces axis_deg."""
    u = _unit(axis_deg)  # out of the opening
    v = _unit(axis_deg + 90.0)
    base = bar(_add(c, u, -(depth / 2 - t / 2)), width + t, t, axis_deg + 90.0)
    side_a = bar(_add(c, v, width / 2), depth, t, axis_deg)
    side_b = bar(_add(c, v, -width / 2), depth, t, axis_deg)
    return [base, side_a, side_b] if kind == "U" else [base, side_a]


AIMED_TRAPS = 3  # traps whose dead end lies on a leg: start -> target 1 -> target 2 -> target 3


def traps(rng: np.random.Generator, region: Region) -> Layout:
    """U- and L-shaped dead ends (about one per 11000 m^2), inside 14-30 m wide and 22-45 m
    deep (deeper than a 20 m sonar sees round), walls 2-3 m thick, 10 m apart at least.

    The first AIMED_TRAPS are aimed, in a chain: the start lies 15-35 m in front of the first
    one's opening, facing into it, and target 1 9-18 m behind its base; trap k+1 opens
    towards target k, 15-45 m from it, with target k+1 behind its base. So on every leg the
    straight line to the target runs into a dead end (75 % of aimed traps are U, 25 % L).
    The others (half U, half L) lie anywhere in any orientation."""
    n = max(1, int(round(region.area / 11000.0 * rng.uniform(0.8, 1.25))))
    traps_at: list[tuple[tuple[float, float], float]] = []  # centre, bounding radius
    points: list[tuple[float, float]] = []  # start and aimed targets: later traps keep off them
    layout = Layout()
    prev = None  # the previous aimed target: the next aimed trap opens towards it
    prev_away = None  # heading from the previous trap to its target (continue away from it)
    chain = True  # still building the aimed chain
    for k in range(n):
        aimed = chain and k < AIMED_TRAPS
        for _ in range(80):
            kind = "U" if rng.random() < (0.75 if aimed else 0.5) else "L"
            width = rng.uniform(14.0, 30.0)
            depth = rng.uniform(22.0, 45.0)
            t = rng.uniform(2.0, 3.0)
            reach = 0.5 * math.hypot(width + t, depth) + 2.0
            if aimed and prev is not None:
                bearing = prev_away + rng.uniform(-70.0, 70.0)
                c = _add(prev, _unit(bearing), depth / 2 + rng.uniform(15.0, 45.0))
                axis = bearing + 180.0  # the opening faces the previous target
                front = prev
            else:
                axis = rng.uniform(0.0, 360.0)
                if region.height <= 2 * reach or region.width <= 2 * reach:
                    continue  # no room for this one in the region
                c = (rng.uniform(region.n0 + reach, region.n1 - reach), rng.uniform(region.e0 + reach, region.e1 - reach))
                front = _add(c, _unit(axis), depth / 2 + rng.uniform(15.0, 35.0))
            u = _unit(axis)
            target = _add(c, u, -(depth / 2 + rng.uniform(9.0, 18.0)))
            if not region.contains(c, reach):
                continue
            if aimed and not (region.contains(front, 6.0) and region.contains(target, 6.0)):
                continue
            if any(math.dist(c, pc) < reach + pr + 10.0 for pc, pr in traps_at):
                continue
            if any(math.dist(c, p) < reach + 6.0 for p in points):
                continue
            if aimed and any(math.dist(target, pc) < pr + 6.0 for pc, pr in traps_at):
                continue
            layout.obstacles += _trap_boxes(kind, c, axis, width, depth, t)
            traps_at.append((c, reach))
            if aimed:
                if prev is None:
                    layout.start_zone = Region(front[0] - 2.0, front[0] + 2.0, front[1] - 2.0, front[1] + 2.0)
                    layout.start_heading = ((axis + 180.0) % 360.0, 30.0)  # facing into the trap
                    points.append(front)
                layout.target_zones[k] = Region(target[0] - 2.0, target[0] + 2.0, target[1] - 2.0, target[1] + 2.0)
                points.append(target)
                prev, prev_away = target, (axis + 180.0) % 360.0
            break
        else:
            chain = False  # no room for the next aimed trap: the rest are free
    return layout


def mixed(rng: np.random.Generator, region: Region) -> Layout:
    """The region split along east into 2 or 3 strips (each at least 100 m wide when the
    region allows), each filled by a different one of the other families; with probability
    0.6 the zones of one strip that has them (slalom, traps) become the world's."""
    k = int(rng.integers(2, 4))
    k = max(1, min(k, int(region.width // 100.0)))
    cuts = np.sort(rng.uniform(0.0, 1.0, size=k - 1))
    # widths proportional to a draw, but no strip under 100 m (or an equal share)
    min_w = min(100.0, region.width / k)
    free = region.width - k * min_w
    edges = [region.e0] + [region.e0 + (i + 1) * min_w + free * c for i, c in enumerate(cuts)] + [region.e1]
    names = list(rng.permutation([n for n in FAMILIES if n != "mixed"]))[:k]
    out = Layout()
    zoned = []
    for name, a, b in zip(names, edges[:-1], edges[1:]):
        sub = FAMILIES[name](rng, Region(region.n0, region.n1, a, b))
        out.obstacles += sub.obstacles
        if sub.start_zone is not None:
            zoned.append(sub)
    if zoned and rng.random() < 0.6:  # often pose one strip's problem (its slalom, its traps)
        z = zoned[int(rng.integers(len(zoned)))]
        out.start_zone, out.start_heading, out.target_zones = z.start_zone, z.start_heading, z.target_zones
    return out


FAMILIES: dict[str, Callable[[np.random.Generator, Region], Layout]] = {
    "bars": bars,
    "rocks": rocks,
    "piers": piers,
    "slalom": slalom,
    "traps": traps,
    "mixed": mixed,
}

# Default world extent per family (north, east), metres: the training map's 180 x 360.
DEFAULT_EXTENT: dict[str, tuple[float, float]] = {name: (180.0, 360.0) for name in FAMILIES}
