"""Layered costmap: pure functions of the occupancy grid, as Nav2's layers are.

The cost of a cell is what a metre through it costs the planner, relative to a metre of open
water seen clear (1). Layers, combined by taking the worst lethal verdict and summing the rest:

* fence (static layer): cells whose centre lies outside the mission's operating area are lethal
  (a walled scenario's boundary, a mission file's "fence"), before any sonar has seen them;
* obstacles: cells the grid believes occupied (seen, p > 0.5) are lethal, and so is the fence;
* inflation (Nav2's inflation layer): with d the distance from a cell's centre to the nearest
  obstacle or fence cell's centre, r the vehicle's inscribed radius and c the cell size,

      d < r + c/2 :  lethal  (an obstacle anywhere in its cell may lie within r of the vehicle)
      otherwise   :  wall_cost * exp(-(d - r) / decay_m)        (Nav2: exp(-k (d - r)), k = 1/decay_m)

  cut off where it falls under CUTOFF_COST per metre;
* unknown water: + unknown_cost for a cell never seen. Under the freespace assumption it is
  passable, but of two ways the one already seen open wins unless the other is clearly shorter.

`cost_map` is the whole map as a pure function; `Costmaps` keeps N of them and recomputes only
the window a scan changed (the same function on the window plus the inflation's reach, so the
incremental map equals the full one: tests/test_navigation_costmap.py).
"""
from __future__ import annotations

import math

import numpy as np

from mapless.controller.navigation.config import CostmapConfig

CUTOFF_COST = 0.05  # per metre: inflation below this is left out (bounds the window a change reaches)
LETHAL = np.inf


def fence_layer(shape, origin, cell_m: float, fence) -> np.ndarray:
    """True for cells whose centre lies outside the fence (north_min, north_max, east_min, east_max);
    all False without one."""
    h, w = shape
    if fence is None:
        return np.zeros((h, w), dtype=bool)
    n0, n1, e0, e1 = fence
    cn = origin[0] + (np.arange(h) + 0.5) * cell_m
    ce = origin[1] + (np.arange(w) + 0.5) * cell_m
    return ((cn < n0) | (cn > n1))[:, None] | ((ce < e0) | (ce > e1))[None, :]


def obstacle_layer(logodds, seen) -> np.ndarray:
    """Cells believed occupied: seen and p(m) > 0.5 (log odds > 0)."""
    return np.asarray(seen) & (np.asarray(logodds) > 0.0)


def reach_m(cfg: CostmapConfig) -> float:
    """The distance beyond which the inflation is left out (under CUTOFF_COST per metre)."""
    if cfg.wall_cost <= CUTOFF_COST:
        return cfg.vehicle_radius_m
    return cfg.vehicle_radius_m + cfg.decay_m * math.log(cfg.wall_cost / CUTOFF_COST)


def wall_distance(walls, radius_cells: float) -> np.ndarray:
    """Per cell, the Euclidean distance (in cells) to the centre of the nearest True cell of
    `walls`, exact where it is at most radius_cells and inf beyond: scipy's
    distance_transform_edt of ~walls, bounded to the disc the inflation reaches (numpy only:
    the onboard install has no scipy). Separable, as the exact EDTs are (Felzenszwalb &
    Huttenlocher 2012): g, the distance to the nearest wall in the cell's own column, then
    d^2 = min over column offsets dj of dj^2 + g^2 at that column; a nearest wall within the
    radius lies within it in both offsets, so both minima may stop at the radius."""
    walls = np.asarray(walls, dtype=bool)
    h, w = walls.shape
    r = int(math.floor(radius_cells))
    padded = np.zeros((h + 2 * r, w), dtype=bool)
    padded[r : r + h] = walls
    g2 = np.full((h, w), np.inf)  # squared distance to the nearest wall in the same column
    for di in range(r, -1, -1):  # farthest first: nearer offsets overwrite
        g2[padded[r - di : r - di + h] | padded[r + di : r + di + h]] = float(di * di)
    padded = np.full((h, w + 2 * r), np.inf)
    padded[:, r : r + w] = g2
    d2 = g2.copy()
    for dj in range(1, r + 1):
        np.minimum(d2, np.minimum(padded[:, r - dj : r - dj + w], padded[:, r + dj : r + dj + w]) + float(dj * dj), out=d2)
    d2[d2 > radius_cells * radius_cells] = np.inf
    return np.sqrt(d2)


def inflation_layer(walls, cfg: CostmapConfig, cell_m: float) -> np.ndarray:
    """Per cell: LETHAL within r + c/2 of a wall cell (obstacle or fence), else the decaying cost."""
    walls = np.asarray(walls, dtype=bool)
    if not walls.any():
        return np.zeros(walls.shape)
    lethal_m = cfg.vehicle_radius_m + cell_m / 2.0
    d = wall_distance(walls, max(reach_m(cfg), lethal_m) / cell_m) * cell_m
    cost = cfg.wall_cost * np.exp(-(d - cfg.vehicle_radius_m) / cfg.decay_m)
    cost[d > reach_m(cfg)] = 0.0
    cost[d < lethal_m] = LETHAL
    return cost


def unknown_layer(seen, cfg: CostmapConfig) -> np.ndarray:
    return cfg.unknown_cost * ~np.asarray(seen, dtype=bool)


def cost_map(logodds, seen, fence_cells, cfg: CostmapConfig, cell_m: float) -> np.ndarray:
    """The cost per metre of every cell (LETHAL: impassable)."""
    walls = obstacle_layer(logodds, seen) | fence_cells
    return 1.0 + inflation_layer(walls, cfg, cell_m) + unknown_layer(seen, cfg)


class Costmaps:
    """N costmaps over the grids of an OccupancyGrids, kept equal to cost_map() of each lane."""

    def __init__(self, grids, config: CostmapConfig | None = None):
        self.grids = grids
        self.cfg = config or CostmapConfig()
        n, (h, w) = grids.n, grids.shape
        self.cost = np.ones((n, h, w))
        self.fence = np.zeros((n, h, w), dtype=bool)
        self.margin = int(math.ceil(reach_m(self.cfg) / grids.cfg.cell_m)) + 1  # cells a change reaches

    def reset(self, lane: int, fence=None) -> None:
        """Lane `lane`'s map from its grid as it is now (after grids.reset, all unknown)."""
        g = self.grids
        self.fence[lane] = fence_layer(g.shape, g.origin[lane], g.cfg.cell_m, fence)
        self.cost[lane] = cost_map(g.logodds[lane], g.seen[lane], self.fence[lane], self.cfg, g.cfg.cell_m)

    def update(self, lanes, boxes) -> list[np.ndarray]:
        """Recompute each lane's window round its changed box; per lane, the flat indices of the
        cells whose cost changed."""
        g = self.grids
        h, w = g.shape
        m = self.margin
        out = []
        for lane, (i0, i1, j0, j1) in zip(np.atleast_1d(lanes), boxes):
            if i1 <= i0:
                out.append(np.empty(0, dtype=np.int64))
                continue
            # cells within m of the box may change; their cost depends on walls within m of them
            a0, a1, b0, b1 = max(0, i0 - m), min(h, i1 + m), max(0, j0 - m), min(w, j1 + m)
            e0, e1, f0, f1 = max(0, a0 - m), min(h, a1 + m), max(0, b0 - m), min(w, b1 + m)
            win = cost_map(g.logodds[lane, e0:e1, f0:f1], g.seen[lane, e0:e1, f0:f1], self.fence[lane, e0:e1, f0:f1],
                           self.cfg, g.cfg.cell_m)[a0 - e0 : a1 - e0, b0 - f0 : b1 - f0]
            old = self.cost[lane, a0:a1, b0:b1]
            di, dj = np.nonzero(old != win)
            self.cost[lane, a0:a1, b0:b1] = win
            out.append((di + a0) * w + (dj + b0))
        return out
