"""Log-odds occupancy grids from the ten wide-beam sonars, N vehicles at once.

Occupancy grid mapping (Moravec & Elfes 1985; Thrun, Burgard & Fox, *Probabilistic Robotics*,
ch. 9). Each cell m holds the log odds of being occupied given the scans z_1..t and poses
x_1..t, updated per scan as in the occupancy grid algorithm (Table 9.1):

    l_t(m) = l_{t-1}(m) + inverse_sensor_model(m, x_t, z_t) - l_0,        l_0 = 0 (p = 0.5)

clipped to [-l_max, l_max] (l_max = logit(p_max)) so that no belief becomes too certain to be
revised (a smeared arc taken back by later looks, a wrong "free" corrected by a return).

Inverse sensor model of one sonar (Table 9.2, for a cone instead of a beam). A range z is the
distance to the nearest obstacle point anywhere inside the sonar's 20 deg cone. For a cell whose
centre lies at distance r and bearing phi inside cone k (the ten cones tile +-100 deg of the
bow, so a cell lies in at most one):

    z < z_max - c/2 (a return):   r <= z - c/2          -> l_free = logit(p_free)
                                  |r - z| < c/2         -> l_occ  = logit(p_occupied)   (the arc)
                                  r > z + c/2           -> l_0    (behind the return: no evidence)
    no return (z >= z_max - c/2): r <= z_max            -> l_free (the whole cone is clear)

with c the cell size (the arc's thickness). A wall seen at a slant is over-marked along the
arc; the clear insides of other cones take that back, while the wall itself keeps its marks
(no cone sees through it). The vehicle's own cell is observed free every tick (footprint
clearing: the vehicle is there).

Unknown is a state of its own (`seen`): a cell no cone has covered is neither free nor
occupied; the costmap prices it and the planner treats it as free (the freespace assumption).

The grid is fixed to the navigation frame: to the mission's fence when it has one, otherwise a
square centred on the first pose. numpy only: it runs onboard, and a batch of N vehicles
(training, evaluation) is one array operation per tick.
"""
from __future__ import annotations

import math

import numpy as np

from mapless.controller.contract import SONAR_BEARING_DEG, SONAR_CONE_DEG, SONAR_RANGE_M
from mapless.controller.navigation.config import GridConfig

OPEN_EXTENT_M = 1000.0  # without a fence, the grid spans this square round the first pose
_FIRST_EDGE_DEG = SONAR_BEARING_DEG[0] - SONAR_CONE_DEG / 2.0  # -100: port edge of the first cone


def logit(p: float) -> float:
    return math.log(p / (1.0 - p))


def occupancy_probability(logodds) -> np.ndarray:
    """p(m) = 1 - 1 / (1 + exp(l)): the log odds turned back into a probability (ch. 9)."""
    return 1.0 - 1.0 / (1.0 + np.exp(np.asarray(logodds, dtype=np.float64)))


class OccupancyGrids:
    """N occupancy grids of one shape; lane i has its own origin (the frame's cell (0, 0) corner).

    logodds: (N, H, W) float32; seen: (N, H, W) bool (False: unknown).
    """

    def __init__(self, n: int, config: GridConfig | None = None, shape: tuple[int, int] | None = None):
        self.cfg = config or GridConfig()
        c = self.cfg.cell_m
        if shape is None:
            side = int(math.ceil(OPEN_EXTENT_M / c))
            shape = (side, side)
        self.n = int(n)
        self.shape = (int(shape[0]), int(shape[1]))
        self.logodds = np.zeros((self.n, *self.shape), dtype=np.float32)
        self.seen = np.zeros((self.n, *self.shape), dtype=bool)
        self.origin = np.full((self.n, 2), np.nan)  # NaN: placed on the lane's first update
        self.l_occ = logit(self.cfg.p_occupied)
        self.l_free = logit(self.cfg.p_free)
        self.l_max = logit(self.cfg.p_max)
        # the patch of cells any sonar can reach from a vehicle's cell, as offsets from it
        reach = int(math.ceil(SONAR_RANGE_M / c)) + 1
        di, dj = np.mgrid[-reach : reach + 1, -reach : reach + 1]
        # a cell's centre lies at least c (|offset| - sqrt(2)/2) from a vehicle anywhere in its own
        # cell; beyond the sonar range no cone says anything of it. The disc is centrally symmetric,
        # so its middle entry is still the offset (0, 0)
        near = c * (np.hypot(di, dj) - 0.7072) <= SONAR_RANGE_M
        self._di, self._dj = di[near], dj[near]

    # -- lanes ---------------------------------------------------------------------------------
    def reset(self, lanes, origins=None) -> None:
        """Forget lanes' grids; `origins` (len(lanes), 2): their cell (0, 0) corners in the
        navigation frame (None: placed round each lane's first pose)."""
        lanes = np.atleast_1d(np.asarray(lanes, dtype=np.int64))
        self.logodds[lanes] = 0.0
        self.seen[lanes] = False
        self.origin[lanes] = np.nan if origins is None else np.asarray(origins, dtype=np.float64).reshape(-1, 2)

    def cell_of(self, lanes, north, east) -> tuple[np.ndarray, np.ndarray]:
        c = self.cfg.cell_m
        o = self.origin[lanes]
        return (np.floor((np.asarray(north) - o[:, 0]) / c).astype(np.int64),
                np.floor((np.asarray(east) - o[:, 1]) / c).astype(np.int64))

    def centre_of(self, lane: int, i, j) -> tuple[np.ndarray, np.ndarray]:
        c = self.cfg.cell_m
        return self.origin[lane, 0] + (np.asarray(i) + 0.5) * c, self.origin[lane, 1] + (np.asarray(j) + 0.5) * c

    def occupied(self) -> np.ndarray:
        """Cells believed occupied: seen, with p(m) > 0.5."""
        return self.seen & (self.logodds > 0.0)

    # -- one scan per lane ---------------------------------------------------------------------
    def inverse_sensor_model(self, sonar, north, east, psi, cell_north, cell_east) -> np.ndarray:
        """Log-odds of Table 9.2 (above) for cells centred at (cell_north, cell_east) (shape (L, P))
        from each lane's scan; NaN where the scan says nothing about a cell. sonar (L, 10) m;
        north, east, psi (L,) the pose (m, rad)."""
        c = self.cfg.cell_m
        dn = cell_north - np.asarray(north)[:, None]
        de = cell_east - np.asarray(east)[:, None]
        r = np.hypot(dn, de)
        phi = np.degrees(np.arctan2(de, dn) - np.asarray(psi)[:, None])
        phi = (phi + 180.0) % 360.0 - 180.0
        k = np.floor((phi - _FIRST_EDGE_DEG) / SONAR_CONE_DEG).astype(np.int64)
        in_cone = (k >= 0) & (k < len(SONAR_BEARING_DEG))
        z = np.take_along_axis(np.asarray(sonar, dtype=np.float64), np.clip(k, 0, len(SONAR_BEARING_DEG) - 1), axis=1)
        valid = in_cone & np.isfinite(z) & (z > 0.0)
        ret = z < SONAR_RANGE_M - c / 2.0
        free = valid & np.where(ret, r <= z - c / 2.0, r <= SONAR_RANGE_M)
        occ = valid & ret & (np.abs(r - z) < c / 2.0)
        out = np.full(r.shape, np.nan)
        out[free] = self.l_free
        out[occ] = self.l_occ
        return out

    def update(self, lanes, sonar, north, east, psi) -> tuple[np.ndarray, np.ndarray]:
        """Add one scan per lane (Table 9.1, with saturation). Returns, per lane, the box
        (i0, i1, j0, j1) of cells whose occupied state (p > 0.5) or seen state changed
        (i0 == i1: none), for the costmap's incremental update, and the number of cells seen
        for the first time (the explored area's growth)."""
        lanes = np.atleast_1d(np.asarray(lanes, dtype=np.int64))
        north, east, psi = (np.atleast_1d(np.asarray(x, dtype=np.float64)) for x in (north, east, psi))
        unplaced = np.isnan(self.origin[lanes, 0])
        if unplaced.any():
            c, (h, w) = self.cfg.cell_m, self.shape
            self.origin[lanes[unplaced]] = np.stack([north[unplaced] - h * c / 2.0, east[unplaced] - w * c / 2.0], axis=1)
        i_v, j_v = self.cell_of(lanes, north, east)
        ci = i_v[:, None] + self._di[None, :]
        cj = j_v[:, None] + self._dj[None, :]
        c = self.cfg.cell_m
        l_upd = self.inverse_sensor_model(np.atleast_2d(sonar), north, east, psi,
                                          self.origin[lanes, 0:1] + (ci + 0.5) * c, self.origin[lanes, 1:2] + (cj + 0.5) * c)
        centre = len(self._di) // 2  # the patch's offset (0, 0): the vehicle's own cell
        l_upd[:, centre] = np.where(np.isnan(l_upd[:, centre]), self.l_free, l_upd[:, centre])
        h, w = self.shape
        ok = np.isfinite(l_upd) & (ci >= 0) & (ci < h) & (cj >= 0) & (cj < w)
        ll = np.broadcast_to(lanes[:, None], ci.shape)[ok]
        ii, jj, upd = ci[ok], cj[ok], l_upd[ok]
        before = self.logodds[ll, ii, jj]
        was_occ = self.seen[ll, ii, jj] & (before > 0.0)
        was_seen = self.seen[ll, ii, jj]
        after = np.clip(before + upd, -self.l_max, self.l_max).astype(np.float32)
        self.logodds[ll, ii, jj] = after  # the cells of one lane's patch are distinct: no lost update
        self.seen[ll, ii, jj] = True
        # footprint clearing: the vehicle is in its own cell, so that cell is water, whatever arcs said
        own = np.broadcast_to(np.arange(ci.shape[1]) == centre, ci.shape)[ok]
        after[own] = np.minimum(after[own], self.l_free)
        self.logodds[ll[own], ii[own], jj[own]] = after[own]
        changed = (was_occ != (after > 0.0)) | ~was_seen
        boxes = np.zeros((len(lanes), 4), dtype=np.int64)
        row = np.broadcast_to(np.arange(len(lanes))[:, None], ci.shape)[ok][changed]
        if row.size:
            ic, jc = ii[changed], jj[changed]
            lo_i = np.full(len(lanes), h, dtype=np.int64)
            hi_i = np.zeros(len(lanes), dtype=np.int64)
            lo_j, hi_j = np.full(len(lanes), w, dtype=np.int64), np.zeros(len(lanes), dtype=np.int64)
            np.minimum.at(lo_i, row, ic)
            np.maximum.at(hi_i, row, ic + 1)
            np.minimum.at(lo_j, row, jc)
            np.maximum.at(hi_j, row, jc + 1)
            has = hi_i > 0
            boxes[has] = np.stack([lo_i, hi_i, lo_j, hi_j], axis=1)[has]
        new_cells = np.bincount(np.broadcast_to(np.arange(len(lanes))[:, None], ci.shape)[ok][~was_seen],
                                minlength=len(lanes))
        return boxes, new_cells
