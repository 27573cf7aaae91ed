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

import functools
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
        self.settled = False  # the last plan() finished: rhs(start) is the cost-to-go
        self._edges: dict[int, list] = {}
        self._pending: set[int] = set()  # vertices whose edges changed, rhs not yet recomputed
        self._nbr = _neighbour_table(self.h, self.w, self.cell_m)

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

    def _edges_of(self, u: int) -> list:
        cost = self.cost
        cu = cost[u]
        if cu == _INF:
            return []
        # a diagonal's corner cells a, b are the cells it cuts between; an axis move's are its ends
        return [(v, half * (cu + cost[v])) for v, half, a, b in self._nbr[u]
                if cost[v] != _INF and cost[a] != _INF and cost[b] != _INF]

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
    def _compute_shortest_path(self, max_expansions: int | None = None) -> None:
        g, rhs, start = self.g, self.rhs, self.start
        expanded = 0
        self.settled = False
        while max_expansions is None or expanded < max_expansions:
            k_old, u = self._top()
            if u < 0:
                self.settled = True
                break
            k_start = self._key(start)
            if not (k_old < k_start or rhs[start] > g[start]):
                self.settled = True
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

    def plan(self, start: tuple[int, int], max_work: int | None = None) -> float:
        """Move the start to `start` and bring the search up to date; the start's cost-to-go.

        With `max_work`, at most that many vertex updates and expansions are done (a bounded
        tick) and `settled` says whether the search finished; the next plan() goes on from
        where this one stopped. The cells' new costs are known at once (update_cells), the
        rhs of the vertices they touch are brought up to date first, then the queue is worked
        off; after every step the queue holds exactly the inconsistent vertices, so a search
        stopped part way resumes after moves and further changes as D* Lite's main loop does."""
        s = start[0] * self.w + start[1]
        if s != self.start:
            self.start = s
            self.km += self._h(self.last, s)
            self.last = s
        work = 0
        pending = self._pending
        while pending and (max_work is None or work < max_work):
            u = pending.pop()
            if u != self.goal:
                self.rhs[u] = self._best_rhs(u)
            self._update_vertex(u)
            work += 1
        if pending:
            self.settled = False
            return self.rhs[self.start]
        self._compute_shortest_path(None if max_work is None else max_work - work)
        return self.rhs[self.start]

    def update_cells(self, cells, cost: np.ndarray) -> None:
        """The costs of `cells` (flat indices) are now those of `cost`. The edges they touch (their
        own, and the diagonals cutting their corners: all between them and their neighbours) are
        dropped from the cache, and the vertices whose rhs they enter wait for the next plan()."""
        flat = cost.ravel()
        pending = self._pending
        for k in np.asarray(cells, dtype=np.int64).tolist():
            value = float(flat[k])
            if value == self.cost[k]:
                continue
            self.cost[k] = value
            for u in self._around(k):
                self._edges.pop(u, None)
                pending.add(u)
        if pending:
            self.settled = False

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


def segment_cost(cost: np.ndarray, a, b, cell_m: float) -> float:
    """The straight segment a -> b (cell units) priced as the route is: its length times the mean
    cost per metre of the cells it crosses (inf: through a lethal cell or off the grid)."""
    i, j = segment_cells(a, b)
    h, w = cost.shape
    if i.min() < 0 or j.min() < 0 or i.max() >= h or j.max() >= w:
        return math.inf
    return float(cell_m * math.hypot(b[0] - a[0], b[1] - a[1]) * np.mean(cost[i, j]))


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


@functools.lru_cache(maxsize=4)
def _neighbour_table(h: int, w: int, cell_m: float) -> tuple:
    """Per vertex, its grid neighbours as (v, half the edge's length, corner cell a, corner cell b):
    built once per grid shape (it is the same for every target)."""
    table = []
    for u in range(h * w):
        i, j = divmod(u, w)
        row = []
        for di, dj in _MOVES:
            a, b = i + di, j + dj
            if 0 <= a < h and 0 <= b < w:
                v = a * w + b
                if di and dj:
                    row.append((v, 0.5 * cell_m * _SQ2, i * w + b, a * w + j))
                else:
                    row.append((v, 0.5 * cell_m, u, v))
        table.append(tuple(row))
    return tuple(table)


class GoalDijkstra:
    """The same search as DStarLite, answered by a fresh Dijkstra from the goal over the whole
    grid (scipy.sparse.csgraph, compiled) whenever cells changed: the "measured equivalent" of
    docs/navigation.md. Its cost-to-go field serves every start, so moving costs nothing; the
    graph's structure (8-neighbour pairs, the corner cells of each diagonal) is built once."""

    def __init__(self, cost: np.ndarray, goal: tuple[int, int], cell_m: float, start: tuple[int, int] | None = None):
        self.h, self.w = cost.shape
        self.cell_m = float(cell_m)
        self.goal = goal[0] * self.w + goal[1]
        self._structure = _graph_structure(self.h, self.w, self.cell_m)
        self._cost = np.array(cost, dtype=np.float64).ravel()
        self._dirty = True
        self.to_go = None
        self.next = None
        self.expanded = 0

    def update_cells(self, cells, cost: np.ndarray) -> None:
        flat = np.asarray(cost, dtype=np.float64).ravel()
        cells = np.asarray(cells, dtype=np.int64)
        if cells.size and not np.array_equal(self._cost[cells], flat[cells]):
            self._cost[cells] = flat[cells]
            self._dirty = True

    def _solve(self) -> None:
        from scipy.sparse import csr_matrix
        from scipy.sparse.csgraph import dijkstra

        src, dst, c1, c2, length, indptr = self._structure
        f = self._cost
        wt = length * 0.5 * (f[src] + f[dst])
        closed = ~(np.isfinite(wt) & np.isfinite(f[c1]) & np.isfinite(f[c2]))
        # a closed edge: weight far beyond any route (csgraph needs finite weights), read back as inf
        wt[closed] = _CLOSED
        graph = csr_matrix((wt, dst, indptr), shape=(self.h * self.w, self.h * self.w))
        to_go, pred = dijkstra(graph, directed=False, indices=self.goal, return_predecessors=True)
        to_go[to_go >= _CLOSED] = np.inf
        self.to_go, self.next = to_go, pred
        self._dirty = False
        self.expanded = self.h * self.w

    def plan(self, start: tuple[int, int], max_work: int | None = None) -> float:
        if self._dirty:
            self._solve()
        return float(self.to_go[start[0] * self.w + start[1]])

    settled = True  # a Dijkstra always finishes

    def cost_to_go(self, cell: tuple[int, int]) -> float:
        return float(self.to_go[cell[0] * self.w + cell[1]])

    def route(self, start: tuple[int, int], max_cells: int | None = None) -> list[tuple[int, int]]:
        s = start[0] * self.w + start[1]
        if not np.isfinite(self.to_go[s]):
            return []
        out = [divmod(s, self.w)]
        limit = max_cells or self.h * self.w
        nxt = self.next
        while s != self.goal and len(out) < limit:
            s = int(nxt[s])
            if s < 0:
                break
            out.append(divmod(s, self.w))
        return out


_CLOSED = 1e15


def _graph_structure(h: int, w: int, cell_m: float):
    """The 8-connected grid's edges in CSR order: (src, dst, corner cell 1, corner cell 2, length,
    indptr); an axis-aligned edge's corner cells are its own ends."""
    idx = np.arange(h * w).reshape(h, w)
    parts = []
    for di, dj in _MOVES:
        a = (slice(max(0, -di), h - max(0, di)), slice(max(0, -dj), w - max(0, dj)))
        b = (slice(max(0, di), h - max(0, -di)), slice(max(0, dj), w - max(0, -dj)))
        src, dst = idx[a].ravel(), idx[b].ravel()
        if di and dj:
            c1, c2 = idx[a[0], b[1]].ravel(), idx[b[0], a[1]].ravel()
        else:
            c1, c2 = src, dst
        parts.append((src, dst, c1, c2, np.full(src.size, cell_m * (_SQ2 if di and dj else 1.0))))
    src, dst, c1, c2, length = (np.concatenate(p) for p in zip(*parts))
    order = np.lexsort((dst, src))
    src, dst, c1, c2, length = src[order], dst[order], c1[order], c2[order], length[order]
    return src, dst, c1, c2, length, np.searchsorted(src, np.arange(h * w + 1))
