"""The stack's behaviour: an explicit state machine per vehicle, its state and every transition
reported (the controller's NAMED_VALUE_INT "NAV_STATE" and STATUSTEXT, `--json`, and per
episode by `mapless eval --nav stack`).

States (the integer is what telemetry carries):

    0 FOLLOW_POLICY  the target is in line of sight on the costmap: the policy gets the real
                     target, as without the stack
    1 FOLLOW_ROUTE   otherwise: the policy gets the route's subgoal (planner.pull_subgoal)
    2 RECOVER        (a) no progress along the route for stall_s: the stack flies the vehicle
                     itself along the route (stack.py, the adaptor: the wall-shy policy holds
                     station short of a target near a wall, turns back from a channel much
                     narrower than its sonar range, and flies past a target inside its turning
                     circle); (b) no way on the grid: the policy flies at the target and its
                     sonars look again at what closes the way (a smeared arc is taken back)
    3 UNREACHABLE    the verdict, kept until the target changes: the target lies outside the
                     fence; or the grid and the fence have held it cut off from the vehicle
                     (under the freespace assumption) for verdict_s in all since the vehicle was
                     last nearer the target than ever; or for verdict_s no new water was seen and
                     no progress made

Transitions, checked in this order every tick (t the mission time, s):

    any              -> FOLLOW_POLICY   new target (the machine starts afresh)
    any              -> UNREACHABLE     target outside the fence
    any              -> UNREACHABLE     cut off for verdict_s in all since the nearest approach, or
                                        explored nothing and made no progress for verdict_s
    any              -> RECOVER (b)     cut off (no route), not yet for verdict_s
    RECOVER (a)      stays              until stall_s pass without progress, or lookahead_m of headway
                                        is made while the target lies farther than lookahead_m
    FOLLOW_*         -> RECOVER (a)     no progress for stall_s
    FOLLOW_POLICY    stays              while the straight segment costs less than the route + lookahead_m
    any              -> FOLLOW_POLICY   the straight segment costs no more than the route (Theta*'s test)
    any              -> FOLLOW_ROUTE    otherwise

The hand-over's hysteresis is a lookahead: the route brings its subgoal no farther than
lookahead_m ahead, so a straight way that costs less than a lookahead more than the route is
kept, and the line of sight flickering by a few metres of cost beside a wall does not switch
the goal every tick.

Progress is headway along the route: each tick is credited with the fall of the cost-to-go from
the last tick's cell to this one's, both on the map as it is now (so a dead end found costs no
credit, and flying back out of it under the new map is headway). Credit of at least a cell since
the last progress is progress; a loss must be made good first. Ticks on which the bounded search
went on (the vehicle kept the last goal) stop the stall clock (hold).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from mapless.controller.navigation.config import BehaviourConfig


class NavState(IntEnum):
    FOLLOW_POLICY = 0
    FOLLOW_ROUTE = 1
    RECOVER = 2
    UNREACHABLE = 3


@dataclass(frozen=True)
class Transition:
    t_s: float
    old: NavState
    new: NavState
    reason: str

    def to_dict(self) -> dict:
        return {"t_s": float(self.t_s), "from": self.old.name, "to": self.new.name, "reason": self.reason}

    def statustext(self) -> str:
        """One STATUSTEXT line (at most 50 characters, MAVLink's limit)."""
        return f"nav {self.new.name}: {self.reason}"[:50]


class Behaviour:
    """One vehicle's state machine. step() once per tick with what the grid, costmap and planner found."""

    def __init__(self, config: BehaviourConfig | None = None, cell_m: float = 2.0, handback_m: float = 12.0):
        self.cfg = config or BehaviourConfig()
        self.cell_m = cell_m
        self.handback_m = handback_m  # RECOVER hands back after this much headway (the planner's lookahead_m)
        self.reset()

    def reset(self) -> None:
        self.state = NavState.FOLLOW_POLICY
        self.log: list[Transition] = []
        self.target = None
        self.counts = {s.name: 0 for s in NavState}  # ticks spent in each state
        self._new_target(None, 0.0)

    def _new_target(self, target, t_s: float) -> None:
        self.target = target
        self._credit = 0.0  # headway (m of cost-to-go) since the last progress
        self._progress_t = t_s  # the last progress
        self._stall_t = t_s  # the stall window's start: the last progress or the end of a recovery
        self._explored_t = t_s
        self._cut_s = 0.0  # time cut off since the vehicle was last nearer the target than ever
        self._nearest_m = math.inf  # the nearest it has been to the target
        self._last_t = None
        self._recover_until = None
        self._recovered_m = 0.0  # headway made by this recovery
        self.reason = ""

    def _dt(self, t_s: float) -> float:
        return 0.0 if self._last_t is None else t_s - self._last_t

    def _go(self, new: NavState, t_s: float, reason: str) -> NavState:
        if new != self.state:
            self.log.append(Transition(t_s, self.state, new, reason))
            self.state = new
        self.reason = reason
        return new

    def step(self, t_s: float, target, *, outside_fence: bool, cost_to_go: float, headway_m: float,
             new_cells: int, detour_m: float, distance_m: float = math.inf) -> NavState:
        """The state for this tick. cost_to_go: the vehicle cell's (inf: cut off); headway_m: the
        fall of the cost-to-go since the last tick, on the present map; new_cells: cells seen for
        the first time; detour_m: what the straight segment to the target costs over the route
        (m of open water; <= 0: in line of sight, inf: no straight way); distance_m: the
        straight distance to the target."""
        cfg = self.cfg
        if target != self.target:
            self._new_target(target, t_s)
            self._go(NavState.FOLLOW_POLICY, t_s, "new target")
        if distance_m < self._nearest_m - self.cell_m:
            # Bug algorithms' progress (Lumelsky & Stepanov 1987): nearer the target than ever
            # before, by a cell. Only this restarts the cut-off time: headway towards a way
            # that flickers open through a sealing wall's smeared arc proves nothing
            self._nearest_m = distance_m
            self._cut_s = 0.0
        state = self._decide(t_s, outside_fence, cost_to_go, headway_m, new_cells, detour_m, distance_m, cfg)
        self.counts[state.name] += 1
        return state

    def hold(self, dt_s: float) -> None:
        """A tick on which the bounded search went on and the vehicle kept the last goal: the
        stall clock and a recovery's time stand still (they judge the route, which was not there)."""
        self._stall_t += dt_s
        if self._recover_until is not None:
            self._recover_until += dt_s

    def _decide(self, t_s, outside_fence, cost_to_go, headway_m, new_cells, detour_m, distance_m, cfg) -> NavState:
        if self.state == NavState.UNREACHABLE:
            return self.state
        if outside_fence:
            return self._go(NavState.UNREACHABLE, t_s, "target outside the fence")
        if new_cells > 0:
            self._explored_t = t_s
        reachable = cost_to_go < float("inf")
        if reachable:
            if math.isfinite(headway_m):
                self._credit += headway_m
            if self._credit >= self.cell_m:
                self._credit = 0.0
                self._progress_t = self._stall_t = t_s
        else:
            # the time cut off adds up until progress is made: a way that seems to open for a tick
            # (a cell of the sealing wall seen clear through a cone's edge) proves nothing
            self._cut_s += self._dt(t_s)
        self._last_t = t_s
        if self._cut_s >= cfg.verdict_s:
            return self._go(NavState.UNREACHABLE, t_s, f"cut off for {cfg.verdict_s:g} s")  # in all, since progress
        if t_s - max(self._progress_t, self._explored_t) >= cfg.verdict_s:
            return self._go(NavState.UNREACHABLE, t_s, f"nothing explored, no progress {cfg.verdict_s:g} s")
        if not reachable:
            self._recover_until = None
            self._stall_t = t_s  # the stall clock runs only while there is a way to make headway on
            return self._go(NavState.RECOVER, t_s, "no way on the grid")
        if self._recover_until is not None:
            if self._progress_t == t_s:
                self._recover_until = t_s + cfg.stall_s  # it gets on: it flies on while it does ...
                self._recovered_m += self.cell_m
            # ... for a lookahead's worth, or to the target once it lies within the lookahead (the
            # approach it began: handed back, the policy would fly past a target that near)
            if t_s < self._recover_until and (self._recovered_m < self.handback_m or distance_m <= self.handback_m):
                return self._go(NavState.RECOVER, t_s, f"no progress for {cfg.stall_s:g} s")
            self._recover_until = None
            self._stall_t = t_s  # a whole window before the next recovery
            self._credit = 0.0
        elif t_s - self._stall_t >= cfg.stall_s:
            self._recover_until = t_s + cfg.stall_s
            self._recovered_m = 0.0
            return self._go(NavState.RECOVER, t_s, f"no progress for {cfg.stall_s:g} s")
        # hysteresis: the policy takes over when the straight way is no dearer than the route,
        # and keeps it until the straight way costs a lookahead more (the route's own reach)
        hold = self.handback_m if self.state == NavState.FOLLOW_POLICY else 0.0
        if detour_m <= hold + 1e-9:
            return self._go(NavState.FOLLOW_POLICY, t_s, "target in line of sight")
        return self._go(NavState.FOLLOW_ROUTE, t_s, "route round an obstacle")

    def turning(self, dt_s: float) -> None:
        """RECOVER's flight is still turning the vehicle towards its aim (at 0.18 rad/s at most, a
        turn astern takes 17 s): the time spent turning does not count against it."""
        if self._recover_until is not None:
            self._recover_until += dt_s

    @property
    def stalled(self) -> bool:
        """RECOVER for lack of progress (not for lack of a way)."""
        return self.state == NavState.RECOVER and self._recover_until is not None

    def summary(self) -> dict:
        """Per episode: the last state, ticks per state and the transitions."""
        return {"state": self.state.name, "ticks": dict(self.counts), "transitions": [t.to_dict() for t in self.log]}
