"""controller/navigation/planner.py: D* Lite's incremental replanning equals a fresh search, and
the subgoal never cuts a corner."""
import math

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from mapless.controller.navigation.costmap import LETHAL
from mapless.controller.navigation.planner import DStarLite, line_of_sight, pull_subgoal, segment_cells

_SQ2 = math.sqrt(2.0)
_MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1))


def fresh_cost_to_go(cost: np.ndarray, goal: tuple[int, int], cell_m: float) -> np.ndarray:
    """Every cell's cost-to-go to `goal` by a plain Dijkstra (scipy.sparse.csgraph) on the graph
    of planner.py built afresh with array slices: what D* Lite must agree with."""
    h, w = cost.shape
    idx = np.arange(h * w).reshape(h, w)
    ok = np.isfinite(cost)
    src, dst, wt = [], [], []
    for di, dj in _MOVES:
        a = (slice(max(0, -di), h - max(0, di)), slice(max(0, -dj), w - max(0, dj)))
        b = (slice(max(0, di), h - max(0, -di)), slice(max(0, dj), w - max(0, -dj)))
        edge = ok[a] & ok[b]
        if di and dj:
            # the two cells whose shared corner the diagonal cuts: (i, j + dj) and (i + di, j)
            side1 = (a[0], b[1])
            side2 = (b[0], a[1])
            edge &= ok[side1] & ok[side2]
        src.append(idx[a][edge])
        dst.append(idx[b][edge])
        length = cell_m * (_SQ2 if di and dj else 1.0)
        wt.append(length * 0.5 * (cost[a][edge] + cost[b][edge]))
    graph = csr_matrix((np.concatenate(wt), (np.concatenate(src), np.concatenate(dst))), shape=(h * w, h * w))
    return dijkstra(graph, directed=True, indices=goal[0] * w + goal[1]).reshape(h, w)



def random_costs(rng, shape, lethal=0.2):
    cost = 1.0 + rng.uniform(0.0, 3.0, shape)
    cost[rng.uniform(size=shape) < lethal] = LETHAL
    return cost


def route_cost(cost, route, cell_m):
    total = 0.0
    for (a, b), (c, d) in zip(route, route[1:]):
        total += cell_m * math.hypot(c - a, d - b) * 0.5 * (cost[a, b] + cost[c, d])
    return total


@pytest.mark.parametrize("seed", range(6))
def test_incremental_replanning_equals_a_fresh_search(seed):
    rng = np.random.default_rng(seed)
    shape = (30, 40)
    cost = random_costs(rng, shape)
    goal, start = (25, 35), (2, 3)
    cost[goal] = cost[start] = 1.0
    planner = DStarLite(cost, goal, 2.0, start)
    for step in range(25):
        g0 = planner.plan(start)
        fresh = fresh_cost_to_go(cost, goal, 2.0)
        assert g0 == pytest.approx(fresh[start]) if math.isfinite(fresh[start]) else g0 == math.inf
        route = planner.route(start)
        if math.isfinite(g0):
            assert route[0] == start and route[-1] == goal
            assert route_cost(cost, route, 2.0) == pytest.approx(g0)
            assert all(math.isfinite(cost[c]) for c in route)
        else:
            assert route == []
        # the world changes (cells turn lethal or clear, costs move) and the vehicle moves on its route
        cells = rng.choice(cost.size, size=int(rng.integers(1, 40)), replace=False)
        new = random_costs(rng, (cells.size,), lethal=0.3)
        flat = cost.ravel()
        flat[cells] = new
        cost[goal] = 1.0
        if len(route) > 2 and math.isfinite(cost[route[1]]):
            start = route[1]
        cost[start] = 1.0
        planner.update_cells(np.concatenate([cells, [goal[0] * 40 + goal[1], start[0] * 40 + start[1]]]), cost)


def test_a_wall_found_on_the_route_is_replanned_round():
    cost = np.ones((20, 20))
    planner = DStarLite(cost, (10, 18), 2.0, (10, 1))
    assert planner.plan((10, 1)) == pytest.approx(34.0)
    cost[2:18, 10] = LETHAL  # a wall across, gaps at both ends
    planner.update_cells(np.flatnonzero(cost.ravel() == LETHAL), cost)
    g = planner.plan((10, 1))
    assert g == pytest.approx(fresh_cost_to_go(cost, (10, 18), 2.0)[10, 1]) and g > 34.0
    route = planner.route((10, 1))
    assert any(c[1] == 10 and c[0] in (0, 1, 18, 19) for c in route)
    cost[:, 10] = LETHAL  # sealed
    planner.update_cells(np.array([0 * 20 + 10, 1 * 20 + 10, 18 * 20 + 10, 19 * 20 + 10]), cost)
    assert planner.plan((10, 1)) == math.inf and planner.route((10, 1)) == []


def test_no_diagonal_squeeze_between_two_corner_cells():
    cost = np.ones((3, 3))
    cost[0, 1] = cost[1, 0] = LETHAL
    planner = DStarLite(cost, (0, 0), 1.0, (1, 1))
    assert planner.plan((1, 1)) == math.inf  # (0, 0) is reachable only through the corner
    assert math.isinf(fresh_cost_to_go(cost, (0, 0), 1.0)[1, 1])


def test_the_subgoal_never_cuts_a_corner():
    """An L-shaped route round a block: the farthest point in line of sight is the corner, not a
    point beyond it, and the segment to it crosses nothing dearer than the route."""
    cost = np.ones((20, 20))
    cost[5:15, 5:15] = LETHAL
    cost[4, 4:16] = cost[4:16, 4] = 3.0  # the inflation round the block
    route = [(2, j) for j in range(2, 18)] + [(i, 17) for i in range(3, 18)]
    k = pull_subgoal(cost, (2.5, 2.5), route, lookahead_cells=40)
    assert route[k] == (2, 17) or route[k][1] == 17 and route[k][0] <= 4
    assert line_of_sight(cost, (2.5, 2.5), (route[k][0] + 0.5, route[k][1] + 0.5), 1.0)
    far = (17.5, 17.5)
    assert not line_of_sight(cost, (2.5, 2.5), far, 1.0)  # straight at the goal: through the block
    # a lookahead shorter than the first leg: the farthest route point within it
    k = pull_subgoal(cost, (2.5, 2.5), route, lookahead_cells=6)
    assert route[k] == (2, 8)


def test_segment_cells_cover_the_line():
    i, j = segment_cells((0.5, 0.5), (3.5, 0.5))
    assert list(dict.fromkeys(zip(i.tolist(), j.tolist()))) == [(0, 0), (1, 0), (2, 0), (3, 0)]


@pytest.mark.parametrize("seed", range(3))
def test_a_search_bounded_per_tick_resumes_to_the_fresh_answer(seed):
    """plan(max_work=...) stops part way; ticks later, with moves and changes between them, the
    finished search agrees with a fresh one (the stack bounds each tick's work this way)."""
    rng = np.random.default_rng(100 + seed)
    cost = random_costs(rng, (30, 40), lethal=0.15)
    goal, start = (25, 35), (2, 3)
    cost[goal] = cost[start] = 1.0
    planner = DStarLite(cost, goal, 2.0, start)
    planner.plan(start, max_work=20)
    assert not planner.settled
    cells = rng.choice(cost.size, size=30, replace=False)
    cost.ravel()[cells] = random_costs(rng, (30,), lethal=0.2)
    cost[goal] = cost[start] = 1.0
    planner.update_cells(np.concatenate([cells, [goal[0] * 40 + goal[1], start[0] * 40 + start[1]]]), cost)
    ticks = 0
    while True:
        g0 = planner.plan(start, max_work=50)
        ticks += 1
        if planner.settled:
            break
    fresh = fresh_cost_to_go(cost, goal, 2.0)[start]
    assert ticks > 1
    assert g0 == pytest.approx(fresh) if math.isfinite(fresh) else g0 == math.inf


@pytest.mark.parametrize("seed", range(3))
def test_bounded_ticks_of_a_moving_vehicle_agree_with_a_fresh_search(seed):
    """The stack's use: unseen water at 1.5 a metre, walls and their inflation revealed a patch at
    a time round a vehicle that moves along its route, a bounded plan() every tick. Every tick
    keeps the bound, and on every tick the search finishes its cost-to-go is a fresh Dijkstra's
    and its route costs that much; the vehicle ends at the goal or the goal is proven cut off."""
    rng = np.random.default_rng(200 + seed)
    shape, goal, start = (40, 50), (35, 45), (3, 3)
    truth = random_costs(rng, shape, lethal=0.12)
    truth[goal] = truth[start] = 1.0
    cost = np.full(shape, 1.5)  # nothing seen yet: freespace at the unknown price
    planner = DStarLite(cost, goal, 2.0, start)
    settled = 0
    for tick in range(400):
        i0, j0 = max(0, start[0] - 4), max(0, start[1] - 4)
        window = (slice(i0, start[0] + 5), slice(j0, start[1] + 5))
        changed = np.flatnonzero((cost[window] != truth[window]).ravel())
        if changed.size:
            cost[window] = truth[window]
            rows, cols = np.unravel_index(changed, cost[window].shape)
            planner.update_cells((rows + i0) * shape[1] + cols + j0, cost)
        g0 = planner.plan(start, max_work=60)
        assert planner.expanded <= 60
        if not planner.settled:
            continue
        settled += 1
        fresh = fresh_cost_to_go(cost, goal, 2.0)[start]
        if not math.isfinite(fresh):
            assert g0 == math.inf and planner.route(start) == []
            break
        assert g0 == pytest.approx(fresh, rel=1e-12)
        route = planner.route(start)
        assert route[0] == start and route[-1] == goal
        assert route_cost(cost, route, 2.0) == pytest.approx(g0, rel=1e-12)
        if start == goal:
            break
        start = route[1]
    assert settled > 10 and (start == goal or not math.isfinite(fresh))
