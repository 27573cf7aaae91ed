"""The navigation stack of N vehicles: grid -> costmap -> planner -> behaviour -> subgoal, and
the safety filter on the policy's action.

    look(lanes, sonar, north, east, psi, targets) -> goals    once per control tick, before the policy
    command(lanes, action, north, east, psi, u)   -> actions  once per tick, after it

The policy's sonar ranges are not altered; what changes is the point it is asked to reach (the
observation's target in the body frame becomes the subgoal). The grid and costmap step all
lanes as array operations; each lane has its own D* Lite search and state machine.

`NavigationBackend` is one vehicle's stack with the interface of controller.routing.RoutePlanner
(look, command, guard, reset, fence), so the controller, training and evaluation can take
either backend.
"""
from __future__ import annotations

import math
import time

import numpy as np

from mapless.controller.contract import CONTROL_PERIOD_S, SONAR_BEARING_DEG
from mapless.controller.navigation.behaviour import Behaviour, NavState
from mapless.controller.navigation.config import NavigationConfig
from mapless.controller.navigation.costmap import LETHAL, Costmaps
from mapless.controller.navigation.grid import OccupancyGrids
from mapless.controller.navigation.planner import DStarLite, line_of_sight, pull_subgoal
from mapless.controller.navigation.safety import filter_actions

_STARBOARD = np.asarray(SONAR_BEARING_DEG) > 0


def grid_shape_for(fence, cell_m: float):
    """The grid's shape and origin for a fence (one cell beyond it on every side: the fence's own
    cells are walls); (None, None) without one (the open grid, placed at the first pose)."""
    if fence is None:
        return None, None
    n0, n1, e0, e1 = (float(x) for x in fence)
    return ((int(math.ceil((n1 - n0) / cell_m)) + 2, int(math.ceil((e1 - e0) / cell_m)) + 2),
            (n0 - cell_m, e0 - cell_m))


class NavigationStack:
    def __init__(self, n: int, config: NavigationConfig | None = None, fence=None, current=(0.0, 0.0)):
        self.cfg = config or NavigationConfig()
        self.n = int(n)
        c = self.cfg.grid.cell_m
        shape, self._fence_origin = grid_shape_for(fence, c)
        self.fence = fence
        self.grids = OccupancyGrids(self.n, self.cfg.grid, shape)
        self.costs = Costmaps(self.grids, self.cfg.costmap)
        self.current = np.zeros((self.n, 2))
        self.current[:] = current
        self.planners: list[DStarLite | None] = [None] * self.n
        self.behaviours = [Behaviour(self.cfg.behaviour, c) for _ in range(self.n)]
        self.ticks = np.zeros(self.n, dtype=np.int64)
        self.states = np.zeros(self.n, dtype=np.int8)
        self.safety_acts = np.zeros(self.n, dtype=np.int64)  # ticks on which a filter changed the action
        self.routes: list[list | None] = [None] * self.n
        self.tick_s: list[float] = []  # wall time of each look() + command() pair, per lane share
        self._t0 = None
        self.reset(range(self.n))

    def reset(self, lanes, current=None) -> None:
        """New missions on `lanes` (a failsafe, or an episode's end): forget their grids."""
        lanes = np.atleast_1d(np.asarray(list(lanes) if not isinstance(lanes, np.ndarray) else lanes, dtype=np.int64))
        if lanes.size == 0:
            return
        origins = None if self._fence_origin is None else np.tile(self._fence_origin, (len(lanes), 1))
        self.grids.reset(lanes, origins)
        for k in lanes:
            self.planners[k] = None
            self.behaviours[k].reset()
            self.ticks[k] = 0
            self.states[k] = NavState.FOLLOW_POLICY
            self.safety_acts[k] = 0
            self.routes[k] = None
            if current is not None:
                self.current[k] = current
            self.costs.reset(int(k), self.fence)  # all unknown (without a fence, independent of the origin)

    # -- one tick ---------------------------------------------------------------------------
    def look(self, lanes, sonar, north, east, psi, targets) -> np.ndarray:
        """The goals (L, 2) the policy is to fly to this tick (the target or a subgoal)."""
        t0 = time.perf_counter()
        lanes = np.atleast_1d(np.asarray(lanes, dtype=np.int64))
        sonar = np.atleast_2d(np.asarray(sonar, dtype=np.float64))
        north, east, psi = (np.atleast_1d(np.asarray(x, dtype=np.float64)) for x in (north, east, psi))
        targets = np.atleast_2d(np.asarray(targets, dtype=np.float64))
        boxes, new_cells = self.grids.update(lanes, sonar, north, east, psi)
        changed = self.costs.update(lanes, boxes)
        goals = targets.copy()
        for row, k in enumerate(lanes.tolist()):
            self.ticks[k] += 1
            goals[row] = self._lane(k, sonar[row], north[row], east[row], psi[row],
                                    (float(targets[row, 0]), float(targets[row, 1])), changed[row], int(new_cells[row]))
        self._t_look = (time.perf_counter() - t0) / max(1, len(lanes))
        return goals

    def _lane(self, k, sonar, north, east, psi, target, changed, new_cells):
        cfg = self.cfg
        g = self.grids
        c = cfg.grid.cell_m
        beh = self.behaviours[k]
        t_s = self.ticks[k] * CONTROL_PERIOD_S
        h, w = g.shape
        here_f = ((north - g.origin[k, 0]) / c, (east - g.origin[k, 1]) / c)
        here = (int(math.floor(here_f[0])), int(math.floor(here_f[1])))
        goal_f = ((target[0] - g.origin[k, 0]) / c, (target[1] - g.origin[k, 1]) / c)
        goal = (int(math.floor(goal_f[0])), int(math.floor(goal_f[1])))
        outside = self.fence is not None and not (self.fence[0] <= target[0] <= self.fence[1]
                                                  and self.fence[2] <= target[1] <= self.fence[3])
        on_grid = 0 <= here[0] < h and 0 <= here[1] < w and 0 <= goal[0] < h and 0 <= goal[1] < w
        cost = self.costs.cost[k]
        to_go, route = math.inf, []
        if on_grid and not outside:
            planner = self.planners[k]
            if planner is None or planner.goal != goal[0] * w + goal[1]:
                planner = self.planners[k] = DStarLite(self._planning_cost(cost, goal), goal, c, here)
            elif len(changed):
                planner.update_cells(changed, self._planning_cost(cost, goal))
            to_go = planner.plan(here)
            route = planner.route(here, max_cells=int(math.ceil(2 * cfg.planner.lookahead_m / c)) + 8) if to_go < math.inf else []
        in_sight = on_grid and bool(route) and self._target_in_sight(cost, here_f, goal_f, route, planner)
        if not on_grid and not outside:
            to_go, in_sight = 0.0, True  # off the grid: the policy flies at the target
        state = beh.step(t_s, target, outside_fence=outside, cost_to_go=to_go, map_changed=len(changed) > 0,
                         new_cells=new_cells, in_sight=in_sight)
        self.states[k] = state
        self.routes[k] = route or None
        if state == NavState.FOLLOW_ROUTE:
            i = pull_subgoal(cost, here_f, route, cfg.planner.lookahead_m / c)
            pi, pj = route[i]
            point = (g.origin[k, 0] + (pi + 0.5) * c, g.origin[k, 1] + (pj + 0.5) * c)
            return self._pushed(north, east, point, target)
        if state == NavState.RECOVER and beh.stalled:
            # leave a fixed point of the reactive policy: a goal abeam on the side with more room
            side = 1.0 if sonar[_STARBOARD].sum() >= sonar[~_STARBOARD].sum() else -1.0
            a = psi + side * math.pi / 2
            return north + cfg.planner.subgoal_m * math.cos(a), east + cfg.planner.subgoal_m * math.sin(a)
        return target

    def _planning_cost(self, cost, goal):
        """The costmap the search runs on: the goal's own cell is never lethal (a target near a
        wall must not be cut off by its own inflation)."""
        if cost[goal] == LETHAL:
            cost = cost.copy()
            cost[goal] = 1.0 + self.cfg.costmap.wall_cost
        return cost

    def _target_in_sight(self, cost, here_f, goal_f, route, planner) -> bool:
        """The straight segment to the target is no costlier than the route: its dearest cell is
        no dearer than the route's dearest (on the part of the route traced)."""
        if len(route) <= 2:
            return True
        ceiling = max(float(cost[cell]) for cell in route)
        full = planner.route(route[0])  # the whole route, for its dearest cell
        ceiling = max(ceiling, max(float(cost[cell]) for cell in full[:-1])) if len(full) > 1 else ceiling
        return line_of_sight(cost, here_f, goal_f, ceiling)

    def _pushed(self, north, east, point, target):
        """The subgoal pushed out to subgoal_m along its bearing (the policy slows for a target
        near it; a subgoal is a direction to fly, not a place to stop)."""
        dn, de = point[0] - north, point[1] - east
        d = math.hypot(dn, de)
        if d < 1e-6:
            return target
        s = max(d, self.cfg.planner.subgoal_m)
        return north + dn / d * s, east + de / d * s

    def command(self, lanes, action, north, east, psi, u=None) -> np.ndarray:
        """The policy's actions, filtered (safety.py)."""
        t0 = time.perf_counter()
        lanes = np.atleast_1d(np.asarray(lanes, dtype=np.int64))
        out, acted = filter_actions(action, self.grids, self.costs.fence, lanes, north, east, psi,
                                    self.current[lanes], self.cfg.safety)
        self.safety_acts[lanes] += acted > 0
        self.tick_s.append(getattr(self, "_t_look", 0.0) + (time.perf_counter() - t0) / max(1, len(lanes)))
        return out

    def summary(self, lane: int) -> dict:
        """Per episode: the behaviour's states and transitions, and the safety filter's count."""
        return {**self.behaviours[lane].summary(), "safety_ticks": int(self.safety_acts[lane])}


class NavigationBackend:
    """One vehicle's navigation stack behind RoutePlanner's interface (look, command, guard,
    reset, a writable fence): the autonomy tick's second backend (controller/autonomy.py,
    `navigators=`). `current` (north, east m/s) is the mission's estimate of the current, for
    the safety filter."""

    def __init__(self, config: NavigationConfig | None = None, fence=None, current=(0.0, 0.0)):
        self.cfg = config or NavigationConfig()
        self.current = (float(current[0]), float(current[1]))
        self._fence = None if fence is None else tuple(float(x) for x in fence)
        self._stack = NavigationStack(1, self.cfg, fence=self._fence, current=self.current)

    @property
    def fence(self):
        return self._fence

    @fence.setter
    def fence(self, fence) -> None:
        self._fence = None if fence is None else tuple(float(x) for x in fence)

    def reset(self) -> None:
        """A new mission: forget the grid (a grid of the fence's shape when the fence changed)."""
        if self._stack.fence != self._fence:
            self._stack = NavigationStack(1, self.cfg, fence=self._fence, current=self.current)
        else:
            self._stack.reset([0], current=self.current)

    @property
    def stack(self) -> NavigationStack:
        if self._stack.fence != self._fence:
            self.reset()
        return self._stack

    @property
    def state(self) -> NavState:
        return NavState(int(self.stack.states[0]))

    @property
    def transitions(self):
        return self.stack.behaviours[0].log

    @property
    def using_route(self) -> bool:
        return self.state == NavState.FOLLOW_ROUTE

    tracking = False  # the stack never flies the vehicle itself: the policy does

    def look(self, sonar, north, east, psi, target):
        """(the goal to fly to, the ranges to show): the ranges are the sonar's, unaltered."""
        goal = self.stack.look([0], [sonar], [north], [east], [psi], [target])[0]
        return (float(goal[0]), float(goal[1])), np.asarray(sonar, dtype=np.float64)

    def command(self, action, north, east, psi, u):
        return self.stack.command([0], [action], [north], [east], [psi], [u])[0]

    guard = command

    def summary(self) -> dict:
        return self.stack.summary(0)
