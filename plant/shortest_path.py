"""The map-aware optimum: the shortest collision-free path with a safety clearance.

The planners never see the map; this module does, and gives the lower bound that their path
lengths are compared with. Geometry is asked of the plant's C core itself (point and segment
clearance through a one-vehicle :class:`~mapless.plant.batch.BatchPlant`), so the obstacles,
walls and distances are the ones the vehicle collides with, to the last bit.

Method (a path of the vehicle's centre, a point, kept more than `clearance_m` from every
obstacle and wall):

1. An occupancy grid of cell size `resolution_m` (default 0.5 m, coarser for very large
   worlds): a cell is free when its centre's clearance exceeds ``clearance_m + 0.75 h``. The
   margin makes every grid edge exactly feasible (every point of a 16-connected edge lies within
   0.56 h of a free cell centre, and clearance is 1-Lipschitz).
2. Dijkstra on the 16-connected grid (scipy.sparse.csgraph) from the start to the goal, each
   joined to the free cells within a few cells that they see. This picks the homotopy class.
3. Any-angle refinement on the exact geometry: string pulling (drop every vertex the previous
   one sees past), then an elastic band (each vertex moved towards the midpoint of its
   neighbours as far as both its segments keep the clearance; segments re-split to <= 1 m)
   until the length changes by less than 1e-6 of itself. The result is a locally shortest
   path: straight segments and polygonal arcs (chords <= 1 m) around inflated obstacles.

Tolerance: on maps with an analytic answer (a straight line, a circle, a box corner) the length
is within 0.2 % (tests/test_shortest_path.py checks 0.5 %); every returned path is feasible
(each segment's clearance >= clearance_m, up to 1e-9 m). Gaps narrower than about
``2 (clearance_m + 0.75 h)`` are invisible to step 2, so the answer may take a longer way
around them: pass a smaller `resolution_m` for such maps.

>>> length, points = shortest_path(load_scenario("single-target"), (160, 340), (20, 20), 0.5)
>>> route_length(load_scenario("multi-target"))   # start -> every target in order, metres
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Mapping, Sequence

import numpy as np

Point = tuple[float, float]

DEFAULT_RESOLUTION_M = 0.5
MAX_CELLS = 1_500_000  # the default resolution coarsens so that the grid stays below this
GRID_MARGIN = 0.75  # cells: free-cell clearance margin that makes every grid edge feasible
BAND_SPACING_M = 1.0  # elastic-band vertex spacing (chord length on arcs)
REL_TOL = 1e-6
_EPS = 1e-9

# 16-connectivity offsets (d_row, d_col) with the cells the straight edge crosses
_OFFSETS = [
    ((0, 1), ()),
    ((1, 0), ()),
    ((1, 1), ((0, 1), (1, 0))),
    ((1, -1), ((0, -1), (1, 0))),
    ((1, 2), ((0, 1), (1, 1))),
    ((2, 1), ((1, 0), (1, 1))),
    ((1, -2), ((0, -1), (1, -1))),
    ((2, -1), ((1, 0), (1, -1))),
]


# ------------------------------------------------------------------------------ geometry ---
def _geometry_key(scenario_or_params) -> tuple:
    """(world_north, world_east, walls, obstacles) of a Scenario or a plant-parameter mapping."""
    if isinstance(scenario_or_params, Mapping):
        p = scenario_or_params
        return (
            float(p.get("world_north", 180.0)),
            float(p.get("world_east", 360.0)),
            bool(p.get("walls", True)),
            str(p.get("obstacles", "")),
        )
    s = scenario_or_params
    return (float(s.world_north), float(s.world_east), bool(s.walls), s.obstacles_string())


@lru_cache(maxsize=16)
def _geometry_plant(key: tuple):
    from mapless.plant.batch import BatchPlant

    world_north, world_east, walls, obstacles = key
    plant = BatchPlant(1)
    plant.set_parameters({"world_north": world_north, "world_east": world_east, "walls": walls, "obstacles": obstacles})
    plant.init()
    return plant


class _Geometry:
    def __init__(self, key: tuple):
        self.key = key
        self.world_north, self.world_east, self.walls, _ = key
        self.plant = _geometry_plant(key)
        self.calls = 0

    def point(self, p) -> float:
        self.calls += 1
        return self.plant.segment_clearance(0, (float(p[0]), float(p[1])), (float(p[0]), float(p[1])))

    def segment(self, a, b) -> float:
        self.calls += 1
        return self.plant.segment_clearance(0, (float(a[0]), float(a[1])), (float(b[0]), float(b[1])))

    def inside(self, p) -> bool:
        return 0.0 <= p[0] <= self.world_north and 0.0 <= p[1] <= self.world_east


# ---------------------------------------------------------------------------------- grid ---
@dataclass
class _Grid:
    h: float
    rows: int  # along north
    cols: int  # along east
    free: np.ndarray  # (rows, cols) bool
    graph: object  # scipy CSR matrix over rows*cols nodes

    def center(self, node: int) -> Point:
        r, c = divmod(int(node), self.cols)
        return ((r + 0.5) * self.h, (c + 0.5) * self.h)


def _resolution(key: tuple, resolution_m: float | None) -> float:
    if resolution_m is not None:
        if not resolution_m > 0:
            raise ValueError(f"resolution_m must be > 0, got {resolution_m}")
        return float(resolution_m)
    area = key[0] * key[1]
    return max(DEFAULT_RESOLUTION_M, math.sqrt(area / MAX_CELLS))


@lru_cache(maxsize=8)
def _grid(key: tuple, clearance_m: float, h: float) -> _Grid:
    from scipy.sparse import csr_matrix

    geo = _Geometry(key)
    rows = max(1, int(math.floor(key[0] / h)))
    cols = max(1, int(math.floor(key[1] / h)))
    need = clearance_m + GRID_MARGIN * h
    seg = geo.plant.segment_clearance
    free = np.zeros((rows, cols), dtype=bool)
    for r in range(rows):
        n = (r + 0.5) * h
        free[r] = [seg(0, (n, (c + 0.5) * h), (n, (c + 0.5) * h)) > need for c in range(cols)]
    src, dst, w = [], [], []
    idx = np.arange(rows * cols).reshape(rows, cols)
    for (dr, dc), crossed in _OFFSETS:
        r0, r1 = 0, rows - dr
        c0, c1 = max(0, -dc), cols - max(0, dc)
        if r1 <= r0 or c1 <= c0:
            continue
        ok = free[r0:r1, c0:c1] & free[r0 + dr : r1 + dr, c0 + dc : c1 + dc]
        for cr, cc in crossed:
            ok &= free[r0 + cr : r1 + cr, c0 + cc : c1 + cc]
        a = idx[r0:r1, c0:c1][ok]
        b = idx[r0 + dr : r1 + dr, c0 + dc : c1 + dc][ok]
        length = h * math.hypot(dr, dc)
        src += [a, b]
        dst += [b, a]
        w += [np.full(a.size, length), np.full(a.size, length)]
    src = np.concatenate(src) if src else np.zeros(0, int)
    dst = np.concatenate(dst) if dst else np.zeros(0, int)
    w = np.concatenate(w) if w else np.zeros(0)
    graph = csr_matrix((w, (src, dst)), shape=(rows * cols, rows * cols))
    return _Grid(h, rows, cols, free, graph)


def _attach(grid: _Grid, geo: _Geometry, p: Point, clearance_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Free cells near p that p sees with the clearance, and their distances."""
    for reach in (2, 4, 8):
        r0 = int(math.floor(p[0] / grid.h))
        c0 = int(math.floor(p[1] / grid.h))
        nodes, dist = [], []
        for r in range(max(0, r0 - reach), min(grid.rows, r0 + reach + 1)):
            for c in range(max(0, c0 - reach), min(grid.cols, c0 + reach + 1)):
                if not grid.free[r, c]:
                    continue
                q = ((r + 0.5) * grid.h, (c + 0.5) * grid.h)
                if geo.segment(p, q) > clearance_m:
                    nodes.append(r * grid.cols + c)
                    dist.append(math.hypot(q[0] - p[0], q[1] - p[1]) + 1e-12)
        if nodes:
            return np.asarray(nodes), np.asarray(dist)
    return np.zeros(0, int), np.zeros(0)


def _grid_path(grid: _Grid, geo: _Geometry, start: Point, goal: Point, clearance_m: float) -> list[Point] | None:
    from scipy.sparse import bmat, csr_matrix
    from scipy.sparse.csgraph import dijkstra

    sn, sd = _attach(grid, geo, start, clearance_m)
    gn, gd = _attach(grid, geo, goal, clearance_m)
    if sn.size == 0 or gn.size == 0:
        return None
    N = grid.rows * grid.cols
    S, G = N, N + 1
    rows = np.concatenate([np.full(sn.size, S), gn])
    cols = np.concatenate([sn, np.full(gn.size, G)])
    extra = csr_matrix((np.concatenate([sd, gd]), (rows, cols)), shape=(N + 2, N + 2))
    base = bmat([[grid.graph, None], [None, csr_matrix((2, 2))]], format="csr")
    graph = base + extra
    dist, pred = dijkstra(graph, directed=True, indices=S, return_predecessors=True, limit=np.inf)
    if not np.isfinite(dist[G]):
        return None
    nodes = []
    k = int(pred[G])
    while k != S and k >= 0:
        nodes.append(k)
        k = int(pred[k])
    nodes.reverse()
    return [tuple(start)] + [grid.center(k) for k in nodes] + [tuple(goal)]


# ---------------------------------------------------------------------------- refinement ---
def _length(pts: Sequence[Point]) -> float:
    a = np.asarray(pts, dtype=float)
    return float(np.sum(np.hypot(*(a[1:] - a[:-1]).T))) if len(a) > 1 else 0.0


def _pull(pts: list[Point], geo: _Geometry, c: float) -> list[Point]:
    """String pulling: from each kept vertex, jump to the farthest later vertex it sees."""
    out = [pts[0]]
    i, n = 0, len(pts)
    while i < n - 1:
        j = i + 1
        # advance while the next vertex is also visible; try a doubling jump first
        step = 1
        while j + step < n and geo.segment(pts[i], pts[j + step]) > c:
            j += step
            step *= 2
        while step > 1:
            step //= 2
            if j + step < n and geo.segment(pts[i], pts[j + step]) > c:
                j += step
        out.append(pts[j])
        i = j
    return out


def _densify(pts: list[Point], spacing: float) -> list[Point]:
    out = [pts[0]]
    for a, b in zip(pts[:-1], pts[1:]):
        d = math.hypot(b[0] - a[0], b[1] - a[1])
        k = max(1, int(math.ceil(d / spacing)))
        for j in range(1, k + 1):
            t = j / k
            out.append((a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])))
    return out


def _relax(pts: list[Point], geo: _Geometry, c: float, sweeps: int) -> list[Point]:
    """Elastic band: move each interior vertex towards its neighbours' midpoint, feasibly."""
    p = [tuple(x) for x in pts]
    for _ in range(sweeps):
        moved = 0.0
        for i in range(1, len(p) - 1):
            a, x, b = p[i - 1], p[i], p[i + 1]
            q = (0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]))
            dn, de = q[0] - x[0], q[1] - x[1]
            if dn * dn + de * de < 1e-18:
                continue

            def ok(t):
                y = (x[0] + t * dn, x[1] + t * de)
                return geo.segment(a, y) >= c and geo.segment(y, b) >= c

            if ok(1.0):
                t = 1.0
            else:
                lo, hi = 0.0, 1.0
                for _ in range(12):
                    mid = 0.5 * (lo + hi)
                    if ok(mid):
                        lo = mid
                    else:
                        hi = mid
                t = lo
            if t > 0.0:
                p[i] = (x[0] + t * dn, x[1] + t * de)
                moved = max(moved, t * math.hypot(dn, de))
        if moved < 1e-7:
            break
    return p


def _refine(pts: list[Point], geo: _Geometry, c: float) -> list[Point]:
    """Pull, then elastic band at decreasing vertex spacing (the finest resolves arcs of radius
    about the clearance: box corners), each level until the length settles."""
    pts = _pull(pts, geo, c)
    best = _length(pts)
    finest = min(BAND_SPACING_M, max(0.05, 0.25 * c)) if c > 0 else 0.05
    levels = [BAND_SPACING_M]
    while levels[-1] > finest * 1.001:
        levels.append(max(finest, levels[-1] / 2))
    for spacing in levels:
        for _ in range(40):
            band = _pull(_relax(_densify(pts, spacing), geo, c, sweeps=25), geo, c)
            length = _length(band)
            improved = length < best - REL_TOL * best
            if length < best:
                pts, best = band, length
            if not improved:
                break
    return pts


# ------------------------------------------------------------------------------- public ---
def shortest_path(
    scenario_or_params,
    start: Sequence[float],
    goal: Sequence[float],
    clearance_m: float | None = None,
    resolution_m: float | None = None,
) -> tuple[float, np.ndarray | None]:
    """Length (m) and vertices ((k, 2) north, east) of the shortest path from start to goal that
    keeps more than `clearance_m` (default: the plant's safety-shell radius) from every obstacle
    and wall. Unreachable (or a start or goal within the clearance): (math.inf, None).

    `scenario_or_params`: a Scenario, or a mapping with the plant parameters world_north,
    world_east, walls and obstacles (the C core's obstacle string).
    """
    if clearance_m is None:
        from mapless.plant.native import variable

        clearance_m = float(variable("shell_radius").start)
    c = float(clearance_m)
    if not c >= 0:
        raise ValueError(f"clearance_m must be >= 0, got {clearance_m}")
    key = _geometry_key(scenario_or_params)
    geo = _Geometry(key)
    s = (float(start[0]), float(start[1]))
    g = (float(goal[0]), float(goal[1]))
    for p in (s, g):
        if not geo.inside(p) or geo.point(p) <= c:
            return math.inf, None
    if geo.segment(s, g) > c:
        return math.hypot(g[0] - s[0], g[1] - s[1]), np.array([s, g])
    grid = _grid(key, c, _resolution(key, resolution_m))
    raw = _grid_path(grid, geo, s, g, c)
    if raw is None:
        return math.inf, None
    pts = _refine(raw, geo, c)
    return _length(pts), np.asarray(pts, dtype=float)


@dataclass
class Route:
    """Start -> every target in order: total and per-leg lengths (m) and the path vertices."""

    length_m: float
    legs_m: list[float] = field(default_factory=list)
    points: np.ndarray | None = None  # (k, 2) north, east; None when a leg is unreachable
    clearance_m: float = 0.0

    @property
    def feasible(self) -> bool:
        return math.isfinite(self.length_m)


def route(
    scenario,
    clearance_m: float | None = None,
    targets: Sequence[Point] | None = None,
    start: Sequence[float] | None = None,
    resolution_m: float | None = None,
) -> Route:
    """The optimum through a scenario's targets in order, from its start (or `start`).

    `targets` defaults to the scenario's fixed points (required for random-target scenarios,
    e.g. from scenario.sample_targets(rng)). Legs are centre to centre: a vehicle reaches a
    target when its hull touches the target circle, up to target_radius + length/2 before its
    centre would, so route lengths are the optimum of a vehicle that passes the centres.
    """
    if clearance_m is None:
        from mapless.plant.native import variable

        clearance_m = float(variable("shell_radius").start)
    if targets is None:
        if scenario.target_points is None:
            raise ValueError(f"{scenario.source}: random targets: pass targets= (e.g. scenario.sample_targets(rng))")
        targets = scenario.target_points
    if start is None:
        if scenario.start_north is None:
            raise ValueError(f"{scenario.source}: random start: pass start=(north, east)")
        start = (scenario.start_north, scenario.start_east)
    here = (float(start[0]), float(start[1]))
    legs, pts = [], [np.asarray([here])]
    for t in targets:
        length, p = shortest_path(scenario, here, t, clearance_m, resolution_m)
        legs.append(length)
        if p is None:
            pts = None
        elif pts is not None:
            pts.append(p[1:])
        here = (float(t[0]), float(t[1]))
    total = float(sum(legs)) if legs else 0.0
    return Route(total, legs, np.concatenate(pts) if pts is not None else None, float(clearance_m))


def route_length(scenario, clearance_m: float | None = None, **kwargs) -> float:
    """Length (m) of the optimum start -> every target in order (math.inf if a leg is blocked)."""
    return route(scenario, clearance_m, **kwargs).length_m
