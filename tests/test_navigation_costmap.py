"""controller/navigation/costmap.py: each layer, and the incremental map equal to the full one."""
import math
import subprocess
import sys

import numpy as np
import pytest

from mapless.controller.navigation.config import CostmapConfig
from mapless.controller.navigation.costmap import (
    LETHAL, Costmaps, cost_map, fence_layer, inflation_layer, obstacle_layer, reach_m, unknown_layer, wall_distance)
from mapless.controller.navigation.grid import OccupancyGrids


def test_fence_layer_marks_the_cells_outside_the_operating_area():
    fence = fence_layer((10, 20), (-2.0, -2.0), 2.0, (0.0, 16.0, 0.0, 36.0))
    # cell centres -1, 1, ..., 17 north; -1, 1, ..., 37 east
    assert fence[0].all() and fence[-1].all() and fence[:, 0].all() and fence[:, -1].all()
    assert not fence[1:9, 1:19].any()
    assert not fence_layer((10, 20), (0.0, 0.0), 2.0, None).any()


def test_obstacle_layer_needs_a_seen_cell_with_p_over_a_half():
    lo = np.array([[1.0, -1.0, 1.0, 0.0]])
    seen = np.array([[True, True, False, True]])
    assert obstacle_layer(lo, seen).tolist() == [[True, False, False, False]]


def test_inflation_decays_exponentially_from_the_inscribed_radius():
    cfg = CostmapConfig(vehicle_radius_m=0.5, decay_m=3.0, wall_cost=20.0)
    walls = np.zeros((1, 40), dtype=bool)
    walls[0, 0] = True
    cost = inflation_layer(walls, cfg, 2.0)
    assert cost[0, 0] == LETHAL  # the obstacle itself
    for j in range(1, 40):
        d = 2.0 * j
        expected = 20.0 * math.exp(-(d - 0.5) / 3.0) if d <= reach_m(cfg) else 0.0
        assert cost[0, j] == pytest.approx(expected)
    assert np.all(np.diff(cost[0, 1:]) <= 0)  # falls off monotonically
    # a larger vehicle: the neighbouring cell (2 m) is within r + c/2 of the obstacle: lethal
    assert inflation_layer(walls, CostmapConfig(vehicle_radius_m=1.2), 2.0)[0, 1] == LETHAL
    assert not inflation_layer(np.zeros((3, 3), bool), cfg, 2.0).any()


def test_unknown_water_costs_extra_and_the_layers_add_up():
    cfg = CostmapConfig(unknown_cost=0.5)
    seen = np.array([[True, False]])
    assert unknown_layer(seen, cfg).tolist() == [[0.0, 0.5]]
    lo = np.zeros((1, 20))
    seen = np.ones((1, 20), dtype=bool)
    seen[0, 10:] = False
    fence = np.zeros((1, 20), dtype=bool)
    fence[0, 0] = True
    cost = cost_map(lo, seen, fence, cfg, 2.0)
    assert cost[0, 0] == LETHAL  # the fence is a wall
    assert cost[0, 9] == pytest.approx(1.0 + inflation_layer(fence, cfg, 2.0)[0, 9])
    assert cost[0, 19] == pytest.approx(1.5)  # far from walls, never seen


def test_incremental_costmap_equals_the_full_map():
    rng = np.random.default_rng(3)
    grids = OccupancyGrids(2, shape=(50, 70))
    grids.reset([0, 1], [[0.0, 0.0], [0.0, 0.0]])
    maps = Costmaps(grids)
    fence = (0.0, 100.0, 0.0, 140.0)
    for lane in (0, 1):
        maps.reset(lane, fence)
    for _ in range(40):
        north = rng.uniform(5, 95, 2)
        east = rng.uniform(5, 135, 2)
        psi = rng.uniform(-math.pi, math.pi, 2)
        sonar = rng.uniform(3.0, 20.0, (2, 10))
        boxes, _ = grids.update([0, 1], sonar, north, east, psi)
        changed = maps.update([0, 1], boxes)
        for lane in (0, 1):
            full = cost_map(grids.logodds[lane], grids.seen[lane], maps.fence[lane], maps.cfg, 2.0)
            assert np.array_equal(maps.cost[lane], full)
        assert any(len(c) for c in changed)


def test_the_bounded_distance_transform_equals_scipys_edt_within_its_radius():
    ndimage = pytest.importorskip("scipy.ndimage")  # the reference: in the dev install, not onboard
    rng = np.random.default_rng(22)
    for _ in range(200):
        h, w = (int(x) for x in rng.integers(1, 50, 2))
        walls = rng.random((h, w)) < rng.choice([0.002, 0.02, 0.1, 0.4])
        radius = float(rng.uniform(0.5, 12.0))
        d = wall_distance(walls, radius)
        if not walls.any():
            assert np.isinf(d).all()
            continue
        ref = ndimage.distance_transform_edt(~walls)
        near = ref <= radius
        assert np.array_equal(d[near], ref[near])  # the same floats, not merely close
        assert np.isinf(d[~near]).all()


def test_the_inflation_equals_the_one_of_scipys_edt():
    ndimage = pytest.importorskip("scipy.ndimage")
    cfg = CostmapConfig()
    walls = np.random.default_rng(5).random((40, 60)) < 0.03
    d = ndimage.distance_transform_edt(~walls) * 2.0
    expected = cfg.wall_cost * np.exp(-(d - cfg.vehicle_radius_m) / cfg.decay_m)
    expected[d > reach_m(cfg)] = 0.0
    expected[d < cfg.vehicle_radius_m + 1.0] = LETHAL
    assert np.array_equal(inflation_layer(walls, cfg, 2.0), expected)


def test_the_costmap_runs_without_scipy():
    code = ("import sys; sys.modules['scipy'] = None; "  # an import of scipy now fails
            "import numpy as np; from mapless.controller.navigation.costmap import cost_map; "
            "from mapless.controller.navigation.config import CostmapConfig; "
            "lo = np.zeros((8, 8)); lo[4, 4] = 1.0; "
            "print(cost_map(lo, np.ones((8, 8), bool), np.zeros((8, 8), bool), CostmapConfig(), 2.0)[4, 4])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "inf"
