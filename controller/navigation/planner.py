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
    cost array changed there; route(start) -> the cells from start to goal.

    Written for CPython without a compiler (the onboard install): vertices are flat cell ids,
    g, rhs, the costs, each vertex's open key and its cached edges are lists indexed by them,
    the grid's geometry (neighbours, the 3 x 3 block round a cell, rows and columns) comes from
    tables built once per grid shape (grid_tables: neighbour offsets shared by all cells of one
    border pattern, 8 bytes a cell and table, not a tuple of ids each), and the hot loops work
    on local names; the edge cache
    is filled only for vertices expanded underconsistent or on a route. The queue is a
    heap of (k1, k2, vertex) with lazy deletion: an entry is current while it equals the
    vertex's open key (k1, k2), and a vertex is pushed again only when its key changes."""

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
        self._axis, self._diagonal, self._around, self._row, self._col = grid_tables(self.h, self.w)
        self._half_axis, self._half_diagonal = 0.5 * self.cell_m, 0.5 * self.cell_m * _SQ2  # half an edge's length
        self.queue: list = []  # heap of (k1, k2, vertex)
        self._k1: list = [None] * n  # the open key of each vertex in the queue (None: not in it)
        self._k2: list = [None] * n
        self._edges: list = [None] * n  # per vertex ((v, c(u, v)), ...), None until needed or after a change
        self._pending: set[int] = set()  # vertices whose edges changed, rhs not yet recomputed
        self.expanded = 0  # vertices expanded by the last plan() (a measure of its work)
        self.settled = False  # the last plan() finished: rhs(start) is the cost-to-go
        self._update_vertex(self.goal)

    # -- the graph --------------------------------------------------------------------------
    def _h(self, a: int, b: int) -> float:
        di, dj = abs(a // self.w - b // self.w), abs(a % self.w - b % self.w)
        return self.cell_m * (max(di, dj) + (_SQ2 - 1.0) * min(di, dj))

    def neighbours(self, u: int) -> tuple:
        """((v, c(u, v)), ...) for every edge out of u (the graph is undirected: also its predecessors);
        kept until a cost it depends on changes (update_cells)."""
        edges = self._edges[u]
        if edges is None:
            edges = self._edges[u] = self._edges_of(u)
        return edges

    def _edges_of(self, u: int) -> tuple:
        # a tuple of (int, float) tuples: the cyclic garbage collector stops tracking it after one
        # pass, so that a full collection need not walk the cache (lists stay tracked: ~20 ms each)
        cost = self.cost
        cu = cost[u]
        if cu == _INF:
            return ()
        half, half_diagonal = self._half_axis, self._half_diagonal
        # a diagonal's corner cells a, b are the two cells it cuts between
        return (*[(u + d, half * (cu + cost[u + d])) for d in self._axis[u] if cost[u + d] != _INF],
                *[(u + d, half_diagonal * (cu + cost[u + d])) for d, da, db in self._diagonal[u]
                  if cost[u + d] != _INF and cost[u + da] != _INF and cost[u + db] != _INF])

    def _best_rhs(self, u: int) -> float:
        """min over the edges out of u of c(u, v) + g(v) (inf: none). Without cached edges the
        costs are read in line and no cache is built: most vertices whose rhs a change makes
        recompute are never expanded after it."""
        g = self.g
        edges = self._edges[u]
        best = _INF
        if edges is not None:
            for v, c in edges:
                t = c + g[v]
                if t < best:
                    best = t
            return best
        cost = self.cost
        cu = cost[u]
        if cu == _INF:
            return best
        half = self._half_axis
        for d in self._axis[u]:
            v = u + d
            cv = cost[v]
            if cv != _INF:
                t = half * (cu + cv) + g[v]
                if t < best:
                    best = t
        half = self._half_diagonal
        for d, da, db in self._diagonal[u]:
            v = u + d
            cv = cost[v]
            if cv != _INF and cost[u + da] != _INF and cost[u + db] != _INF:
                t = half * (cu + cv) + g[v]
                if t < best:
                    best = t
        return best

    def _relax(self, u: int, gu: float) -> list:
        """rhs(v) = min(rhs(v), c(v, u) + g(u)) over the neighbours v of u but the goal; those
        lowered. Without cached edges the costs are read in line (a first search expands each
        vertex once, overconsistent, and never needs them again)."""
        rhs, goal, out = self.rhs, self.goal, []
        edges = self._edges[u]
        if edges is not None:
            for v, c in edges:
                if v != goal and c + gu < rhs[v]:
                    rhs[v] = c + gu
                    out.append(v)
            return out
        cost = self.cost
        cu = cost[u]
        if cu == _INF:
            return out
        half = self._half_axis
        for d in self._axis[u]:
            v = u + d
            cv = cost[v]
            if cv != _INF and v != goal:
                t = half * (cu + cv) + gu
                if t < rhs[v]:
                    rhs[v] = t
                    out.append(v)
        half = self._half_diagonal
        for d, da, db in self._diagonal[u]:
            v = u + d
            cv = cost[v]
            if cv != _INF and cost[u + da] != _INF and cost[u + db] != _INF and v != goal:
                t = half * (cu + cv) + gu
                if t < rhs[v]:
                    rhs[v] = t
                    out.append(v)
        return out

    # -- the queue --------------------------------------------------------------------------
    def _update_vertex(self, u: int) -> None:
        """UpdateVertex of Fig. 4: u is in the queue, with its key, exactly when inconsistent."""
        g, r = self.g[u], self.rhs[u]
        if g != r:
            m = g if g < r else r
            di, dj = abs(self._row[self.start] - self._row[u]), abs(self._col[self.start] - self._col[u])
            k1 = m + self.cell_m * (di + (_SQ2 - 1.0) * dj if di >= dj else dj + (_SQ2 - 1.0) * di) + self.km
            if self._k1[u] != k1 or self._k2[u] != m:
                self._k1[u], self._k2[u] = k1, m
                heapq.heappush(self.queue, (k1, m, u))
        else:
            self._k1[u] = None

    # -- D* Lite ----------------------------------------------------------------------------
    def _compute_shortest_path(self, max_expansions: int | None = None) -> None:
        """ComputeShortestPath of Fig. 4, at most `max_expansions` expansions. The key of a vertex
        s is computed in line as [m + h(start, s) + k_m ; m], m = min(g(s), rhs(s)), with h the
        octile distance; the start's h is 0."""
        g, rhs, k1s, k2s, queue = self.g, self.rhs, self._k1, self._k2, self.queue
        row, col, edges_cache, edges_of = self._row, self._col, self._edges, self._edges_of
        best_rhs, relax = self._best_rhs, self._relax
        heappush, heappop = heapq.heappush, heapq.heappop
        start, goal, km, cm, cq = self.start, self.goal, self.km, self.cell_m, _SQ2 - 1.0
        sr, sc = row[start], col[start]
        limit = _INF if max_expansions is None else max_expansions
        expanded = 0
        settled = False
        while expanded < limit:
            while queue:  # the top, past stale entries
                k1, k2, u = queue[0]
                if k1s[u] == k1 and k2s[u] == k2:
                    break
                heappop(queue)
            else:
                settled = True
                break
            gs, rs = g[start], rhs[start]
            ms = gs if gs < rs else rs
            ks1 = ms + km
            if not (k1 < ks1 or (k1 == ks1 and k2 < ms) or rs > gs):
                settled = True
                break
            expanded += 1
            gu, ru = g[u], rhs[u]
            mu = gu if gu < ru else ru
            di, dj = abs(sr - row[u]), abs(sc - col[u])
            n1 = mu + cm * (di + cq * dj if di >= dj else dj + cq * di) + km
            if k1 < n1 or (k1 == n1 and k2 < mu):
                k1s[u], k2s[u] = n1, mu
                heappush(queue, (n1, mu, u))
                continue
            if gu > ru:  # overconsistent: u's cost-to-go is final; its neighbours may lower theirs
                g[u] = ru
                k1s[u] = None
                changed = relax(u, ru)
            else:  # underconsistent: u's cost-to-go rose; neighbours that went through it look again
                edges = edges_cache[u]
                if edges is None:
                    edges = edges_cache[u] = edges_of(u)
                g[u] = _INF
                for v, c in edges:
                    if v != goal and rhs[v] == c + gu:
                        rhs[v] = best_rhs(v)
                changed = [v for v, c in edges]
                if u != goal:
                    best = _INF
                    for x, cx in edges:
                        t = cx + g[x]
                        if t < best:
                            best = t
                    rhs[u] = best
                changed.append(u)
            for v in changed:  # UpdateVertex, in line
                gv, rv = g[v], rhs[v]
                if gv != rv:
                    m = gv if gv < rv else rv
                    di, dj = abs(sr - row[v]), abs(sc - col[v])
                    n1 = m + cm * (di + cq * dj if di >= dj else dj + cq * di) + km
                    if k1s[v] != n1 or k2s[v] != m:
                        k1s[v], k2s[v] = n1, m
                        heappush(queue, (n1, m, v))
                else:
                    k1s[v] = None
        self.settled = settled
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
        limit = _INF if max_work is None else max_work
        g, rhs, k1s, k2s, queue, best_rhs = self.g, self.rhs, self._k1, self._k2, self.queue, self._best_rhs
        goal, km, cm, cq, heappush = self.goal, self.km, self.cell_m, _SQ2 - 1.0, heapq.heappush
        sr, sc, row, col = self._row[s], self._col[s], self._row, self._col
        while pending and work < limit:
            u = pending.pop()
            work += 1
            if u != goal:
                rhs[u] = best_rhs(u)
            gu, ru = g[u], rhs[u]
            if gu != ru:  # UpdateVertex, in line (as in _compute_shortest_path)
                m = gu if gu < ru else ru
                di, dj = abs(sr - row[u]), abs(sc - col[u])
                k1 = m + cm * (di + cq * dj if di >= dj else dj + cq * di) + km
                if k1s[u] != k1 or k2s[u] != m:
                    k1s[u], k2s[u] = k1, m
                    heappush(queue, (k1, m, u))
            else:
                k1s[u] = None
        if pending:
            self.settled = False
            return rhs[self.start]
        self._compute_shortest_path(None if max_work is None else max_work - work)
        return rhs[self.start]

    def update_cells(self, cells, cost: np.ndarray) -> None:
        """The costs of `cells` (flat indices) are now those of `cost`. The edges they touch (their
        own, and the diagonals cutting their corners: all between them and their neighbours) are
        dropped from the cache, and the vertices whose rhs they enter wait for the next plan()."""
        cells = np.asarray(cells, dtype=np.int64)
        values = cost.ravel()[cells].tolist()
        old, edges, around, pending = self.cost, self._edges, self._around, self._pending
        for k, value in zip(cells.tolist(), values):
            if value == old[k]:
                continue
            old[k] = value
            for d in around[k]:
                edges[k + d] = None
                pending.add(k + d)
        if pending:
            self.settled = False

    def cost_to_go(self, cell: tuple[int, int]) -> float:
        """A cell's cost-to-go on the search's present map: min(g, rhs). The search stops once
        the start's key is the least (Fig. 4), which may leave a vertex overconsistent (g = inf,
        rhs its cost): the last tick's start, one cell behind the vehicle, usually is."""
        u = cell[0] * self.w + cell[1]
        g, rhs = self.g[u], self.rhs[u]
        return g if g < rhs else rhs

    def route(self, start: tuple[int, int], max_cells: int | None = None) -> list[tuple[int, int]]:
        """The route from `start` to the goal, greedily along min c + g; [] when there is none."""
        s = start[0] * self.w + start[1]
        if self.rhs[s] == _INF:
            return []
        out = [divmod(s, self.w)]
        limit = max_cells or self.h * self.w
        g = self.g
        while s != self.goal and len(out) < limit:
            best, nxt = _INF, -1
            for v, c in self.neighbours(s):
                if c + g[v] < best:
                    best, nxt = c + g[v], v
            if nxt < 0 or best == _INF:
                break
            s = nxt
            out.append(divmod(s, self.w))
        return out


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


def _offsets(w: int, top: bool, bottom: bool, left: bool, right: bool) -> tuple:
    """The neighbour offsets of a cell on the given borders (flat ids: v = u + d), in _MOVES order."""
    axis, diagonal, block = [], [], [0]
    for di, dj in _MOVES:
        if (di < 0 and top) or (di > 0 and bottom) or (dj < 0 and left) or (dj > 0 and right):
            continue
        d = di * w + dj
        block.append(d)
        if di and dj:
            diagonal.append((d, dj, di * w))  # the corner cells (i, j + dj) and (i + di, j)
        else:
            axis.append(d)
    return tuple(axis), tuple(diagonal), tuple(block)


@functools.lru_cache(maxsize=4)
def grid_tables(h: int, w: int) -> tuple:
    """The grid's geometry, built once per shape (it is the same for every target), per vertex
    u as offsets d (neighbour u + d): its axis neighbours; its diagonal neighbours as (d, corner
    offset a, corner offset b), both in _MOVES order (the order route() breaks ties in); the
    vertex and its in-grid neighbours (the vertices whose edges a change of its cost touches);
    its row; its column. A cell's offsets depend only on which borders it lies on, so the nine
    patterns are shared: 8 bytes a cell and table (per-cell tuples of ids took ~1.2 kB a cell,
    290 MB on a 500 x 500 grid)."""
    axis, diagonal, around = [], [], []
    for i in range(h):
        top, bottom = i == 0, i == h - 1
        pats = [_offsets(w, top, bottom, j == 0, j == w - 1) for j in ((0, 1, w - 1) if w > 2 else range(w))]
        row = [pats[0]] + [pats[1]] * (w - 2) + [pats[2]] if w > 2 else pats
        axis.extend(p[0] for p in row)
        diagonal.extend(p[1] for p in row)
        around.extend(p[2] for p in row)
    rows = [i for i in range(h) for _ in range(w)]  # the loop's own int objects: shared, not one per cell
    cols = list(range(w)) * h
    return axis, diagonal, around, rows, cols
