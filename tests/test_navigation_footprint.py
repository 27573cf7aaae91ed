"""The navigation stack's footprint: the search's geometry is shared per border pattern (lean on
a 1 km grid), built when the stack is, and the planner's cost-to-go is min(g, rhs)."""
import math
import tracemalloc

import numpy as np

from mapless.controller.navigation.grid import OPEN_EXTENT_M
from mapless.controller.navigation.planner import _MOVES, DStarLite, grid_tables
from mapless.controller.navigation.stack import NavigationStack


def test_tables_list_the_grids_8_neighbours():
    for h, w in [(1, 1), (1, 5), (5, 1), (2, 2), (3, 3), (4, 7), (7, 4)]:
        axis, diagonal, around, rows, cols = grid_tables(h, w)
        for u in range(h * w):
            i, j = divmod(u, w)
            inside = [(i + di, j + dj) for di, dj in _MOVES if 0 <= i + di < h and 0 <= j + dj < w]
            assert [divmod(u + d, w) for d in axis[u]] == [c for c in inside if c[0] == i or c[1] == j]
            assert [(divmod(u + d, w), divmod(u + a, w), divmod(u + b, w)) for d, a, b in diagonal[u]] == \
                [(c, (i, c[1]), (c[0], j)) for c in inside if c[0] != i and c[1] != j]
            assert [divmod(u + d, w) for d in around[u]] == [(i, j), *inside]
            assert (rows[u], cols[u]) == (i, j)


def test_open_grid_stack_is_lean_and_reaches_a_target_450_m_off():
    """Without a fence: the grid spans OPEN_EXTENT_M round the first pose (500 x 500 cells of
    2 m). Per-cell tuples of neighbour ids took 303 MB here (tracemalloc); now ~33 MB."""
    grid_tables.cache_clear()  # count the tables, however the tests before ran
    tracemalloc.start()
    try:
        stack = NavigationStack(1)
        sonar = np.full((1, 10), 50.0)
        stack.look([0], sonar, [0.0], [0.0], [0.0], [(0.0, 450.0)])
        stack.command([0], [[0.5, 0.0]], [0.0], [0.0], [0.0])
        used, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    side = math.ceil(OPEN_EXTENT_M / stack.cfg.grid.cell_m)
    assert stack.grids.shape == (side, side)
    assert used < 100e6, f"{used / 1e6:.0f} MB"
    (i,), (j,) = stack.grids.cell_of([0], [0.0], [450.0])
    assert 0 <= i < side and 0 <= j < side  # the target is on the grid: the search runs towards it
    assert stack.planners[0] is not None and stack.planners[0].goal == i * side + j


def test_tables_are_built_with_the_stack_before_the_first_tick():
    grid_tables.cache_clear()
    stack = NavigationStack(1, fence=(0.0, 100.0, 0.0, 60.0))
    assert grid_tables.cache_info().currsize == 1
    hits = grid_tables.cache_info().hits
    stack.look([0], np.full((1, 10), 50.0), [10.0], [10.0], [0.0], [(90.0, 50.0)])
    assert grid_tables.cache_info().hits == hits + 1 and grid_tables.cache_info().misses == 1


def test_cost_to_go_is_min_of_g_and_rhs():
    rng = np.random.default_rng(3)
    cost = 1.0 + rng.random((30, 30))
    cost[5:25, 14] = math.inf
    planner = DStarLite(cost, (15, 28), 2.0, (15, 1))
    planner.plan((15, 1))
    planner.plan((16, 2))  # the search stops once the new start's key is least: some vertices stay overconsistent
    both = [(planner.g[u], planner.rhs[u]) for u in range(30 * 30)]
    assert any(math.isinf(g) and math.isfinite(r) for g, r in both)  # the case g alone gets wrong
    for u, (g, r) in enumerate(both):
        assert planner.cost_to_go(divmod(u, 30)) == min(g, r)
