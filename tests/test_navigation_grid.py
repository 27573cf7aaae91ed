"""controller/navigation/grid.py: the inverse sensor model of a 20 deg cone against a known wall,
log-odds saturation, unknown as a state of its own, N lanes stepped together."""
import math

import numpy as np
import pytest

from mapless.controller.contract import SONAR_BEARING_DEG, SONAR_CONE_DEG, SONAR_RANGE_M
from mapless.controller.navigation.config import GridConfig
from mapless.controller.navigation.grid import OccupancyGrids, logit, occupancy_probability


def ranges_to_wall(dist: float) -> np.ndarray:
    """The ten ranges of a vehicle heading north with a straight east-west wall `dist` ahead: each
    cone returns its nearest point of the wall (the cone's edge nearest the bow), or nothing."""
    out = []
    for b in SONAR_BEARING_DEG:
        lo, hi = b - SONAR_CONE_DEG / 2, b + SONAR_CONE_DEG / 2
        th = 0.0 if lo <= 0 <= hi else min(abs(lo), abs(hi))
        out.append(min(dist / math.cos(math.radians(th)), SONAR_RANGE_M))
    return np.array(out)


def test_one_scan_of_a_wall_ahead():
    g = OccupancyGrids(1, shape=(40, 40))
    g.reset([0], [[0.0, 0.0]])
    g.update([0], [ranges_to_wall(11.0)], [10.0], [40.0], [0.0])  # wall at north 21, the row of centres 21
    occ, seen, lo = g.occupied()[0], g.seen[0], g.logodds[0]
    # straight ahead (the cones at -10 and +10 deg): free short of the range, occupied on the arc, unknown behind
    assert all(lo[i, 20] == pytest.approx(g.l_free) for i in range(5, 10))  # centres 11 .. 19 m north
    assert occ[10, 20] and lo[10, 20] == pytest.approx(g.l_occ)  # centre 21: on the arc
    assert not seen[11:, 18:23].any()  # beyond the return: no evidence
    # the cones at +-90 deg return nothing: free out to the full 20 m, abeam
    assert not occ[5, 20 + 9] and seen[5, 20 + 9] and lo[5, 20 + 9] < 0  # 18 m to starboard
    # astern (outside +-100 deg) nothing is seen but the vehicle's own cell (footprint clearing)
    assert not seen[:4, 19:22].any()
    assert seen[5, 20] and not occ[5, 20]


def test_a_wall_swept_along_is_occupied_and_its_smear_is_taken_back():
    """Flying along a wall 11 m ahead: its row ends occupied over the swept stretch, the water
    before it free (the slanted cones' arcs, which fall short of the wall, are taken back by the
    clear insides of other cones), nothing beyond it is seen."""
    g = OccupancyGrids(1, shape=(40, 80))
    g.reset([0], [[0.0, 0.0]])
    scan = ranges_to_wall(11.0)
    for east in np.arange(20.0, 140.0, 1.0):
        g.update([0], [scan], [10.0], [east], [0.0])
    occ, seen = g.occupied()[0], g.seen[0]
    interior = slice(15, 65)  # east 30 .. 130 m, seen from both sides
    assert occ[10, interior].all()  # the wall's row
    assert seen[5:10, interior].all() and not occ[:10, interior].any()  # the water before it (the vehicle at row 5)
    assert not seen[11:, :].any()  # behind the wall


def test_saturation_bounds_and_revision():
    cfg = GridConfig(p_occupied=0.7, p_free=0.3, p_max=0.9)
    g = OccupancyGrids(1, cfg, shape=(40, 40))
    g.reset([0], [[0.0, 0.0]])
    scan = ranges_to_wall(11.0)
    for _ in range(50):
        g.update([0], [scan], [10.0], [40.0], [0.0])
    lmax = logit(0.9)
    assert g.logodds[0, 10, 20] == pytest.approx(lmax, rel=1e-6)  # the arc: held at the bound
    assert g.logodds[0, 7, 20] == pytest.approx(-lmax, rel=1e-6)  # the inside: held at the other
    assert occupancy_probability(g.logodds[0, 10, 20]) == pytest.approx(0.9, rel=1e-6)
    # one clear look through the wall's cell (it moved away) moves it by l_free from the bound, not
    # from wherever 50 unclipped hits would have left it
    g.update([0], [np.full(10, SONAR_RANGE_M)], [10.0], [40.0], [0.0])
    assert g.logodds[0, 10, 20] == pytest.approx(lmax + logit(0.3), rel=1e-5)


def test_unknown_is_its_own_state_and_lanes_are_independent():
    g = OccupancyGrids(3, shape=(40, 40))
    g.reset([0, 1, 2], [[0.0, 0.0]] * 3)
    assert not g.seen.any() and not g.occupied().any()
    scans = np.stack([ranges_to_wall(11.0), np.full(10, SONAR_RANGE_M)])
    boxes, new = g.update([0, 2], scans, [10.0, 10.0], [40.0, 40.0], [0.0, 0.0])
    assert g.occupied()[0].any() and not g.occupied()[2].any() and g.seen[2].any()
    assert not g.seen[1].any()  # a lane not stepped learns nothing
    assert new[0] > 0 and new[1] > 0 and (boxes[:, 1] > boxes[:, 0]).all()
    # the same scan again: nothing new to explore, nothing changes side
    boxes, new = g.update([0, 2], scans, [10.0, 10.0], [40.0, 40.0], [0.0, 0.0])
    assert (new == 0).all() and (boxes[:, 1] == boxes[:, 0]).all()


def test_bad_grid_parameters_are_refused():
    with pytest.raises(ValueError, match="p_free < 0.5 < p_occupied < p_max"):
        GridConfig(p_occupied=0.4)
    with pytest.raises(ValueError, match="cell_m"):
        GridConfig(cell_m=0.0)
