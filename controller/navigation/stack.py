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

from mapless.controller.contract import CONTROL_PERIOD_S, SONAR_BEARING_DEG, action_to_velocity, velocity_to_action
from mapless.controller.navigation.behaviour import Behaviour, NavState
from mapless.controller.navigation.config import NavigationConfig
from mapless.controller.navigation.costmap import LETHAL, Costmaps
from mapless.controller.navigation.grid import OccupancyGrids
from mapless.controller.navigation.planner import DStarLite, grid_tables, line_of_sight, pull_subgoal, segment_cost
from mapless.controller.navigation.safety import filter_actions

_FORWARD = np.abs(np.asarray(SONAR_BEARING_DEG)) <= 30.0  # the sonars within 30 deg of the bow


_PASSABLE = float(np.finfo(np.float64).max)  # a line-of-sight ceiling that only a lethal cell exceeds
_TURN_ON_SPOT = math.radians(60.0)  # RECOVER turns on the spot while its aim lies further off the bow
_YAW_RATE_MAX = abs(action_to_velocity(0.0, 1.0)[1])  # rad/s: the full yaw command's steady rate (0.18)


def _bearing_error(aim, north: float, east: float, psi: float) -> float:
    """The aim's bearing off the bow (rad, -pi..pi, positive to starboard)."""
    err = math.atan2(aim[1] - east, aim[0] - north) - psi
    return (err + math.pi) % (2 * math.pi) - math.pi


def inside_turning_circle(target, north: float, east: float, psi: float, speed_mps: float) -> bool:
    """The target lies inside the circle the vehicle turns on at the full yaw rate at this speed
    (radius R = u / r_max, centred R abeam on the target's side): no turn at this speed reaches
    it, the vehicle passes it and comes round again (Dubins: a point inside the minimum turning
    circle needs a slower or a longer way)."""
    radius = max(0.0, speed_mps) / _YAW_RATE_MAX
    dn, de = target[0] - north, target[1] - east
    ahead = dn * math.cos(psi) + de * math.sin(psi)
    abeam = -dn * math.sin(psi) + de * math.cos(psi)  # positive to starboard
    return math.hypot(ahead, abs(abeam) - radius) < radius


def grid_shape_for(fence, cell_m: float):
    """The grid's shape and origin for a fence (one cell beyond it on every side: the fence's own
    cells are walls); (None, None) without one (the open grid, placed at the first pose)."""
    if fence is None:
        return None, None
    n0, n1, e0, e1 = (float(x) for x in fence)
    return ((int(math.ceil((n1 - n0) / cell_m)) + 2, int(math.ceil((e1 - e0) / cell_m)) + 2),
            (n0 - cell_m, e0 - cell_m))


# D* Lite's vertex updates and expansions per tick: a bound on the tick's work (a count, not a
# clock, so that a seed gives the same episode on any machine); a search that needs more goes on
# next tick, and the tick keeps the last goal (docs/navigation.md, "Tick time")
WORK_PER_TICK = 500


class NavigationStack:
    def __init__(self, n: int, config: NavigationConfig | None = None, fence=None, current=(0.0, 0.0)):
        self.cfg = config or NavigationConfig()
        self.n = int(n)
        c = self.cfg.grid.cell_m
        shape, self._fence_origin = grid_shape_for(fence, c)
        self.fence = fence
        self.grids = OccupancyGrids(self.n, self.cfg.grid, shape)
        grid_tables(*self.grids.shape)  # the search's geometry, built before the mission flies, not on its first tick
        self.costs = Costmaps(self.grids, self.cfg.costmap)
        self.current = np.zeros((self.n, 2))
        self.current[:] = current
        self.planners: list[DStarLite | None] = [None] * self.n
        self.behaviours = [Behaviour(self.cfg.behaviour, c, self.cfg.planner.lookahead_m) for _ in range(self.n)]
        self.ticks = np.zeros(self.n, dtype=np.int64)
        self.states = np.zeros(self.n, dtype=np.int8)
        self.safety_acts = np.zeros(self.n, dtype=np.int64)  # ticks on which a filter changed the action
        self.routes: list[list | None] = [None] * self.n
        self.unsettled_ticks = np.zeros(self.n, dtype=np.int64)  # ticks whose search ran out of expansions
        self._last_goal: list[tuple | None] = [None] * self.n  # (target north, east, goal north, east) of the last tick
        self._new_cells = [0] * self.n  # cells first seen since the behaviour last stepped
        self._aim: list[tuple[float, float] | None] = [None] * self.n  # RECOVER flies at this point this tick
        self._prev_cell: list[tuple[int, int] | None] = [None] * self.n  # the vehicle's cell at the last settled tick
        self.flown_ticks = np.zeros(self.n, dtype=np.int64)  # ticks the stack flew the vehicle itself
        self.speed = np.zeros(self.n)  # m/s: each vehicle's surge speed through the water at the last command
        self._approach: list[tuple | None] = [None] * self.n  # the target whose final approach the stack flies
        self.tick_s: list[float] = []  # wall time of each look() + command() pair, per lane share
        self.tick_cpu_s: list[float] = []  # and the CPU time of this thread (less at the mercy of a loaded machine)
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
            self.unsettled_ticks[k] = 0
            self._last_goal[k] = None
            self._new_cells[k] = 0
            self._aim[k] = None
            self._prev_cell[k] = None
            self.flown_ticks[k] = 0
            self.speed[k] = 0.0
            self._approach[k] = None
            if current is not None:
                self.current[k] = current
            self.costs.reset(int(k), self.fence)  # all unknown (without a fence, independent of the origin)

    # -- one tick ---------------------------------------------------------------------------
    def look(self, lanes, sonar, north, east, psi, targets) -> np.ndarray:
        """The goals (L, 2) the policy is to fly to this tick (the target or a subgoal)."""
        t0, c0 = time.perf_counter(), time.thread_time()
        lanes = np.atleast_1d(np.asarray(lanes, dtype=np.int64))
        sonar = np.atleast_2d(np.asarray(sonar, dtype=np.float64))
        north, east, psi = (np.atleast_1d(np.asarray(x, dtype=np.float64)) for x in (north, east, psi))
        targets = np.atleast_2d(np.asarray(targets, dtype=np.float64))
        boxes, new_cells = self.grids.update(lanes, sonar, north, east, psi)
        changed = self.costs.update(lanes, boxes)
        goals = targets.copy()
        for row, k in enumerate(lanes.tolist()):
            self.ticks[k] += 1
            self._aim[k] = None
            goals[row] = self._lane(k, sonar[row], north[row], east[row], psi[row],
                                    (float(targets[row, 0]), float(targets[row, 1])), changed[row], int(new_cells[row]))
            self._last_goal[k] = (float(targets[row, 0]), float(targets[row, 1]), float(goals[row, 0]), float(goals[row, 1]))
        self._t_look = ((time.perf_counter() - t0) / max(1, len(lanes)), (time.thread_time() - c0) / max(1, len(lanes)))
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
        self._new_cells[k] += new_cells
        to_go, route = math.inf, []
        if on_grid and not outside:
            planner = self.planners[k]
            if planner is None or planner.goal != goal[0] * w + goal[1]:
                planner = self.planners[k] = DStarLite(self._planning_cost(cost, goal), goal, c, here)
            elif len(changed):
                planner.update_cells(changed, self._planning_cost(cost, goal))
            to_go = planner.plan(here, WORK_PER_TICK)
            if not planner.settled:
                # the search goes on next tick: this tick keeps the last one's goal and verdicts
                self.unsettled_ticks[k] += 1
                beh.hold(CONTROL_PERIOD_S)
                last = self._last_goal[k]
                return last[2:] if last is not None and last[:2] == target else target
            route = planner.route(here, max_cells=int(math.ceil(2 * cfg.planner.lookahead_m / c)) + 8) if to_go < math.inf else []
            cost = self._planning_cost(cost, goal)
        # Theta*'s test: the target is in sight when the straight segment is no dearer than the
        # route; the behaviour holds the policy on it with hysteresis (behaviour.py)
        detour = segment_cost(cost, here_f, goal_f, c) - to_go if route else math.inf
        if not on_grid and not outside:
            to_go, detour = 0.0, 0.0  # off the grid: the policy flies at the target
        prev = self._prev_cell[k]
        headway = 0.0
        if prev is not None and on_grid and not outside and math.isfinite(to_go) and prev != here:
            then = planner.cost_to_go(prev)  # on the map as it is now
            headway = then - to_go if math.isfinite(then) else 0.0
        self._prev_cell[k] = here
        state = beh.step(t_s, target, outside_fence=outside, cost_to_go=to_go, headway_m=headway,
                         new_cells=self._new_cells[k], detour_m=detour,
                         distance_m=math.hypot(target[0] - north, target[1] - east))
        in_sight = detour <= 1e-9
        self._new_cells[k] = 0
        self.states[k] = state
        self.routes[k] = route or None
        near = math.hypot(target[0] - north, target[1] - east) <= cfg.planner.lookahead_m and bool(route) \
            and line_of_sight(cost, here_f, goal_f, _PASSABLE)
        if state in (NavState.FOLLOW_POLICY, NavState.FOLLOW_ROUTE) and self._final_approach(k, sonar, target, north, east, psi, near):
            return target
        if state == NavState.FOLLOW_ROUTE and near:
            return target  # within a lookahead and no wall between: the route's end itself, not a point past it
        if state == NavState.FOLLOW_ROUTE:
            i = pull_subgoal(cost, here_f, route, cfg.planner.lookahead_m / c)
            pi, pj = route[i]
            if (pi, pj) == goal:
                return target  # the route's end in sight: the target itself, not a point beyond it
            point = (g.origin[k, 0] + (pi + 0.5) * c, g.origin[k, 1] + (pj + 0.5) * c)
            return self._pushed(north, east, point, target)
        if state == NavState.RECOVER and beh.stalled and route:
            # the adaptor (docs/navigation.md): the stack flies the route itself this tick
            if in_sight or near:
                aim = target
            else:
                pi, pj = route[pull_subgoal(cost, here_f, route, cfg.planner.lookahead_m / c)]
                aim = target if (pi, pj) == goal else (g.origin[k, 0] + (pi + 0.5) * c, g.origin[k, 1] + (pj + 0.5) * c)
            front = float(np.min(sonar[_FORWARD]))
            if front >= cfg.costmap.vehicle_radius_m + c:  # nothing close ahead: else the policy, which avoids it
                self._aim[k] = aim
                if abs(_bearing_error(aim, north, east, psi)) > _TURN_ON_SPOT:
                    beh.turning(CONTROL_PERIOD_S)
            return aim
        return target

    def _final_approach(self, k, sonar, target, north, east, psi, near) -> bool:
        """The adaptor's second use (docs/navigation.md), Nav2's goal approach: a target within a
        lookahead, in line of sight, that lies inside the turning circle at the present speed is
        approached by the stack at recover_speed_mps (stack._pursue turns on the spot), and so
        until the target changes or leaves the lookahead or the sight; the policy at 2 m/s flies
        past it and circles. Nothing close ahead is asked of it (else the policy, which avoids it)."""
        if not near:
            self._approach[k] = None
            return False
        if self._approach[k] != target and inside_turning_circle(target, north, east, psi, float(self.speed[k])):
            self._approach[k] = target
        if self._approach[k] != target or float(np.min(sonar[_FORWARD])) < self.cfg.costmap.vehicle_radius_m + self.cfg.grid.cell_m:
            return False
        self._aim[k] = target
        return True

    def _planning_cost(self, cost, goal):
        """The costmap the search runs on: the goal's own cell is never lethal (a target near a
        wall must not be cut off by its own inflation)."""
        if cost[goal] == LETHAL:
            cost = cost.copy()
            cost[goal] = 1.0 + self.cfg.costmap.wall_cost
        return cost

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
        t0, c0 = time.perf_counter(), time.thread_time()
        lanes = np.atleast_1d(np.asarray(lanes, dtype=np.int64))
        action = np.array(action, dtype=np.float64).reshape(-1, 2)
        if u is not None:
            self.speed[lanes] = np.broadcast_to(np.asarray(u, dtype=np.float64), lanes.shape)
        for row, k in enumerate(lanes.tolist()):
            if self._aim[k] is not None:
                action[row] = self._pursue(self._aim[k], float(np.atleast_1d(north)[row]), float(np.atleast_1d(east)[row]),
                                           float(np.atleast_1d(psi)[row]))
                self.flown_ticks[k] += 1
        out, acted = filter_actions(action, self.grids, self.costs.fence, lanes, north, east, psi,
                                    self.current[lanes], self.cfg.safety)
        self.safety_acts[lanes] += acted > 0
        wall, cpu = getattr(self, "_t_look", (0.0, 0.0))
        self.tick_s.append(wall + (time.perf_counter() - t0) / max(1, len(lanes)))
        self.tick_cpu_s.append(cpu + (time.thread_time() - c0) / max(1, len(lanes)))
        return out

    def _pursue(self, aim, north: float, east: float, psi: float) -> np.ndarray:
        """Pure pursuit of `aim` at recover_speed_mps: turn on the spot while it lies more than
        60 deg off the bow, else surge scaled by the cosine of the error; yaw saturates at 20 deg
        of error (the policy's own full-rate turn)."""
        err = _bearing_error(aim, north, east, psi)
        surge, _ = velocity_to_action(self.cfg.behaviour.recover_speed_mps, 0.0)
        yaw = max(-1.0, min(1.0, err / math.radians(20.0)))
        return np.array([surge * math.cos(err) if abs(err) < _TURN_ON_SPOT else 0.0, yaw])

    def summary(self, lane: int) -> dict:
        """Per episode: the behaviour's states and transitions, and the safety filter's count."""
        return {**self.behaviours[lane].summary(), "safety_ticks": int(self.safety_acts[lane]),
                "unsettled_ticks": int(self.unsettled_ticks[lane]), "flown_ticks": int(self.flown_ticks[lane])}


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
        self._earlier: dict = _empty_totals()  # the counts of the runs before the last reset

    @property
    def fence(self):
        return self._fence

    @fence.setter
    def fence(self, fence) -> None:
        self._fence = None if fence is None else tuple(float(x) for x in fence)

    def reset(self) -> None:
        """Forget the grid (a grid of the fence's shape when the fence changed), at a mission's
        start or after a failsafe. The counts so far are kept for summary(): a failsafe must not
        wipe the record of what the safety filter did before it."""
        _add_totals(self._earlier, self._stack.summary(0))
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

    @property
    def tracking(self) -> bool:
        """The stack flies the vehicle this tick (RECOVER's adaptor), not the policy."""
        return self.stack._aim[0] is not None

    def look(self, sonar, north, east, psi, target):
        """(the goal to fly to, the ranges to show): the ranges are the sonar's, unaltered."""
        goal = self.stack.look([0], [sonar], [north], [east], [psi], [target])[0]
        return (float(goal[0]), float(goal[1])), np.asarray(sonar, dtype=np.float64)

    def command(self, action, north, east, psi, u):
        return self.stack.command([0], [action], [north], [east], [psi], [u])[0]

    guard = command

    def summary(self, since_reset: bool = False) -> dict:
        """The state, ticks per state, transitions and the filter's counts, added up over every
        reset since this backend was built (the controller's mission); since_reset: only since
        the last reset (`mapless eval` resets once per episode and reports each)."""
        now = self.stack.summary(0)
        if since_reset:
            return now
        total = _add_totals(_empty_totals(), self._earlier)
        _add_totals(total, now)
        return {**now, **total}


_COUNTS = ("safety_ticks", "unsettled_ticks", "flown_ticks")


def _empty_totals() -> dict:
    return {"ticks": {s.name: 0 for s in NavState}, "transitions": [], **{key: 0 for key in _COUNTS}}


def _add_totals(total: dict, summary: dict) -> dict:
    """Add one run's summary (NavigationStack.summary) to `total`, in place. A transition's t_s
    counts from the reset before it."""
    for name, n in summary["ticks"].items():
        total["ticks"][name] += n
    total["transitions"] += summary["transitions"]
    for key in _COUNTS:
        total[key] += summary[key]
    return total
