"""Incremental planning in unknown water: D* Lite on the costmap, then a line-of-sight subgoal.

D* Lite (Koenig & Likhachev, "D* Lite", AAAI 2002; the optimised version, Fig. 4) searches
from the goal towards the vehicle, so that when the vehicle moves only the priority offset k_m
changes, and when cells change cost only the vertices whose cost-to-go they affect are
re-expanded. Under the freespace assumption, water never seen is passable (at the costmap's
unknown price), so a route exists until the grid proves otherwise.

Graph: the cells of the grid, 8-connected. An edge's cost is its length times the mean of its
two cells' costs per metre (costmap.py); an edge into a LETHAL cell is absent, and a diagonal
edge is absent when either cell it cuts the corner of is lethal (no squeezing between two
obstacle cells that touch at a corner). Heuristic: the octile distance (a metre costs at least
1), admissible and consistent, as D* Lite requires.

    key(s)  = [min(g(s), rhs(s)) + h(s_start, s) + k_m ; min(g(s), rhs(s))]
    rhs(s)  = min over successors s' of c(s, s') + g(s'),   rhs(goal) = 0

Subgoal: the route from the vehicle is the greedy descent of c + g. String pulling then takes
the farthest route point within `lookahead_m` whose straight segment from the vehicle crosses
no cell dearer than the dearest cell of the route it replaces (a segment through lethal or
costlier water would cut the route's corner; Theta* uses the same test on its parents).
"""
from __future__ import annotations

import heapq
import math

import numpy as np

_INF = math.inf
_SQ2 = math.sqrt(2.0)
_MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1))


class DStarLite:
    """D* Lite on a grid of per-cell costs (cost per metre >= 1, or inf for lethal).

    plan(start) -> cost-to-go of the start (inf: no way); update_cells(flat_indices) after the
    cost array changed there; route(start) -> the cells from start to goal."""

    def __init__(self, cost: np.ndarray, goal: tuple[int, int], cell_m: float, start: tuple[int, int]):
        self.h, self.w = cost.shape
        self.cell_m = float(cell_m)
        self.cost = cost.ravel().tolist()  # Python floats: the search reads them one at a time
        self.goal = goal[0] * self.w + goal[1]
        n = self.h * self.w
        self.g = [_INF] * n
        self.rhs = [_INF] * n
        self.rhs[self.goal] = 0.0
        self.km = 0.0
        self.start = start[0] * self.w + start[1]
        self.last = self.start
        self.queue: list = []  # heap of (k1, k2, vertex); an entry is current while it matches `open`
        self.open: dict[int, tuple[float, float]] = {}
        self._push(self.goal, (self._h(self.start, self.goal), 0.0))
        self.expanded = 0  # vertices expanded by the last plan() (a measure of its work)
        self._edges: dict[int, list] = {}

    # -- the graph --------------------------------------------------------------------------
    def _h(self, a: int, b: int) -> float:
        di, dj = abs(a // self.w - b // self.w), abs(a % self.w - b % self.w)
        return self.cell_m * (max(di, dj) + (_SQ2 - 1.0) * min(di, dj))

    def neighbours(self, u: int) -> list:
        """[(v, c(u, v))] for every edge out of u (the graph is undirected: also its predecessors);
        kept until a cost it depends on changes (update_cells)."""
        edges = self._edges.get(u)
        if edges is None:
            edges = self._edges[u] = list(self._edges_of(u))
        return edges

    def _edges_of(self, u: int):
        w, cost = self.w, self.cost
        i, j = divmod(u, w)
        cu = cost[u]
        if cu == _INF:
            return
        for di, dj in _MOVES:
            a, b = i + di, j + dj
            if not (0 <= a < self.h and 0 <= b < w):
                continue
            v = a * w + b
            cv = cost[v]
            if cv == _INF:
                continue
            if di and dj:
                if cost[i * w + b] == _INF or cost[a * w + j] == _INF:
                    continue
                yield v, self.cell_m * _SQ2 * 0.5 * (cu + cv)
            else:
                yield v, self.cell_m * 0.5 * (cu + cv)

    def _around(self, u: int):
        """u and its 8 neighbours on the grid, passable or not."""
        i, j = divmod(u, self.w)
        yield u
        for di, dj in _MOVES:
            a, b = i + di, j + dj
            if 0 <= a < self.h and 0 <= b < self.w:
                yield a * self.w + b

    # -- the queue --------------------------------------------------------------------------
    def _key(self, s: int) -> tuple[float, float]:
        g, r = self.g[s], self.rhs[s]
        m = g if g < r else r
        w = self.w
        di, dj = abs(self.start // w - s // w), abs(self.start % w - s % w)
        hh = self.cell_m * (di + (_SQ2 - 1.0) * dj if di >= dj else dj + (_SQ2 - 1.0) * di)
        return (m + hh + self.km, m)

    def _push(self, s: int, key) -> None:
        self.open[s] = key
        heapq.heappush(self.queue, (key[0], key[1], s))

    def _top(self):
        q, open_ = self.queue, self.open
        while q:
            k1, k2, s = q[0]
            if open_.get(s) == (k1, k2):
                return (k1, k2), s
            heapq.heappop(q)  # stale: removed or re-keyed since
        return (_INF, _INF), -1

    def _update_vertex(self, u: int) -> None:
        if self.g[u] != self.rhs[u]:
            self._push(u, self._key(u))
        else:
            self.open.pop(u, None)

    def _best_rhs(self, u: int) -> float:
        g = self.g
        return min((c + g[v] for v, c in self.neighbours(u)), default=_INF)

    # -- D* Lite ----------------------------------------------------------------------------
    def _compute_shortest_path(self) -> None:
        g, rhs, start = self.g, self.rhs, self.start
        expanded = 0
        while True:
            k_old, u = self._top()
            if u < 0:
                break
            k_start = self._key(start)
            if not (k_old < k_start or rhs[start] > g[start]):
                break
            expanded += 1
            k_new = self._key(u)
            if k_old < k_new:
                self._push(u, k_new)
            elif g[u] > rhs[u]:
                g[u] = rhs[u]
                self.open.pop(u, None)
                for s, c in self.neighbours(u):
                    if s != self.goal and c + g[u] < rhs[s]:
                        rhs[s] = c + g[u]
                        self._update_vertex(s)
            else:
                g_old = g[u]
                g[u] = _INF
                for s, c in self.neighbours(u) + [(u, None)]:
                    if s != self.goal and (s == u or rhs[s] == c + g_old):
                        rhs[s] = self._best_rhs(s)
                    self._update_vertex(s)
        self.expanded = expanded

    def plan(self, start: tuple[int, int]) -> float:
        """Move the start to `start` and bring the search up to date; the start's cost-to-go."""
        s = start[0] * self.w + start[1]
        if s != self.start:
            self.start = s
            self.km += self._h(self.last, s)
            self.last = s
        self._compute_shortest_path()
        return self.rhs[self.start]

    def update_cells(self, cells, cost: np.ndarray) -> None:
        """The costs of `cells` (flat indices) are now those of `cost`: update the edges they
        touch (their own, and the diagonals cutting their corners: all between them and their
        neighbours) and the vertices whose rhs they enter."""
        flat = cost.ravel()
        touched = set()
        for k in np.asarray(cells, dtype=np.int64).tolist():
            self.cost[k] = float(flat[k])
            touched.update(self._around(k))
        for u in touched:  # every edge that depends on a changed cell joins two of these
            self._edges.pop(u, None)
        for u in touched:
            if u != self.goal:
                self.rhs[u] = self._best_rhs(u)
            self._update_vertex(u)

    def cost_to_go(self, cell: tuple[int, int]) -> float:
        return self.g[cell[0] * self.w + cell[1]]

    def route(self, start: tuple[int, int], max_cells: int | None = None) -> list[tuple[int, int]]:
        """The route from `start` to the goal, greedily along min c + g; [] when there is none."""
        s = start[0] * self.w + start[1]
        if self.rhs[s] == _INF:
            return []
        out = [divmod(s, self.w)]
        limit = max_cells or self.h * self.w
        while s != self.goal and len(out) < limit:
            best, nxt = _INF, -1
            for v, c in self.neighbours(s):
                if c + self.g[v] < best:
                    best, nxt = c + self.g[v], v
            if nxt < 0 or best == _INF:
                break
            s = nxt
            out.append(divmod(s, self.w))
        return out


def fresh_cost_to_go(cost: np.ndarray, goal: tuple[int, int], cell_m: float) -> np.ndarray:
    """Every cell's cost-to-go to `goal` by a plain Dijkstra on the same graph (scipy.sparse.csgraph):
    what D* Lite must agree with (tests), and the reachability test of behaviour.py."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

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


def segment_cells(a: tuple[float, float], b: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """The cells a straight segment between two points (in cell units) passes through, sampled at
    a quarter cell, in order."""
    d = math.hypot(b[0] - a[0], b[1] - a[1])
    t = np.linspace(0.0, 1.0, max(2, int(math.ceil(4.0 * d)) + 1))
    return (np.floor(a[0] + t * (b[0] - a[0])).astype(np.int64), np.floor(a[1] + t * (b[1] - a[1])).astype(np.int64))


def line_of_sight(cost: np.ndarray, a, b, ceiling: float) -> bool:
    """The straight segment a -> b (cell units) crosses no cell costlier than `ceiling` (nor off the grid)."""
    i, j = segment_cells(a, b)
    h, w = cost.shape
    if i.min() < 0 or j.min() < 0 or i.max() >= h or j.max() >= w:
        return False
    return bool(np.all(cost[i, j] <= ceiling))


def pull_subgoal(cost: np.ndarray, here: tuple[float, float], route: list[tuple[int, int]], lookahead_cells: float):
    """String pulling: index of the farthest route cell within `lookahead_cells` of `here` (cell
    units) that the vehicle sees in line of sight through water no costlier than the route's
    stretch up to it; at least 1 (the next cell) when the route has one."""
    if len(route) < 2:
        return len(route) - 1
    best = 1
    ceiling = float(cost[route[0]])
    for k in range(1, len(route)):
        ci, cj = route[k]
        ceiling = max(ceiling, float(cost[ci, cj]))
        centre = (ci + 0.5, cj + 0.5)
        if math.hypot(centre[0] - here[0], centre[1] - here[1]) > lookahead_cells:
            break
        if line_of_sight(cost, here, centre, ceiling):
            best = k
    return best
