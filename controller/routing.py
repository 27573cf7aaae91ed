"""A route out of dead ends: an obstacle memory built from the sonars during the mission, and a
shortest route on it that gives the policy a subgoal.

The paper's policy is reactive: one sonar scan and the target in, one action out. A wall that
runs beyond the 20 m sonar range between the vehicle and its target (a pier from the shore, a
slalom wall, the base of a U) is a local minimum it cannot leave (issue #7, and the paper's own
"future work"). The vehicle is given no map, but it knows its own pose, so it can remember
what its sonars returned. This planner sits between the navigation estimate and the policy
and changes only the point the policy is asked to reach:

* memory: a grid (`cell_m`) fixed to the navigation frame counts, per cell, the evidence of
  the scans: a range is the nearest obstacle point somewhere in its 20 deg cone, so the cone's
  arc at that range may hold it and the cone's inside nearer than the range is clear. A cell
  is occupied while its return evidence outweighs its clear evidence (a wall seen at a slant
  is over-marked by the arc and taken back by later cones; the wall itself keeps its marks,
  as no cone sees through it), and occupied cells are inflated by `inflate_m`. Space never
  seen is assumed free (the optimistic assumption of D*-style navigation in unknown terrain);
* route: a shortest path (8-connected Dijkstra, scipy.sparse.csgraph) from the target over
  the free cells of a window round the vehicle and the target (`window_margin_m` beyond their
  bounding box), with a cost that grows near occupied cells (`keep_off_m`) so the route stays
  in open water where it can. It is recomputed when a new return blocks it, when the target
  changes, and every `replan_steps` ticks;
* subgoal: while the straight line to the target crosses no occupied or inflated cell, the
  policy gets the real target, exactly as without the planner; otherwise it gets the route's
  point `lookahead_m` ahead (the last one in clear sight), pushed out along the same bearing
  to `subgoal_m` so the policy sees a direction to fly rather than a target to slow down for;
* approach: within `approach_m` of the target the policy's sonar ranges above
  `approach_floor_m` read `approach_bias_m` longer (`policy_sonar`), so a policy that keeps
  about 10 m from walls still gets within the 3 m radius of a target that lies near one; the
  planner's own memory always uses the true ranges;
* operating area: a fence (north_min, north_max, east_min, east_max), when the mission has one
  (a walled scenario's boundary, or the mission file's "fence"), is a wall to the route before
  the sonars have seen it, so the route never looks for a wall's end beyond the area's edge;
* shores: a wall seen running straight away from the fence, along the axis it is longer along,
  is taken to reach the fence through the water not yet seen between them (`shore_run_m`;
  piers, jetties and slalom walls stand on the shore), unless that water was seen clear; one
  seen running towards two opposite edges, neither end seen, is taken to stand on the edge its
  seen part lies nearer to, and kept there until the other edge is `shore_flip_m` nearer. The
  route tries without this when it leaves no way, at the full inflation or (`shore_narrow`)
  through a priced gap.
  With `shore_proof` (the default) the guess waits until some wall has been seen standing on
  the shore in this mission: it wins in a harbour of piers and loses among free-standing
  obstacles, which never give that proof (docs/routing.md step 11);
* unseen water costs `unknown_cost` more per metre than water seen clear, so of two ways the
  one already seen open wins unless the unseen one is clearly shorter;
* narrow gaps: water seen clear closer than `inflate_m` to a return is priced (`gap_cost`)
  and open down to `narrow_inflate_m`, so a gap is taken when the way round is much longer
  (the keep-off cost still holds the route mid-gap); when no inflation leaves a way, a last
  plan goes as close as `last_inflate_m` to walls, a cell being one only while its return
  evidence outweighs its clear evidence `last_wall_ratio` times over, rather than give up,
  and the policy flies that route seeing its ranges as near the target;
* reversing (`guard`): the sonars look ahead only, so backing up is allowed only into water
  seen clear with no return remembered near the stern;
* stalls: a vehicle that has not moved `stall_m` in `stall_ticks` ticks sits on a fixed point of
  the policy; for `unstick_ticks` ticks it then sees its ranges as near the target and a goal
  astern abeam;
* breach: when nothing above leaves a way, the memory holds the vehicle or the target shut in,
  and part of that is smear (a mission's targets are reachable); the route then goes through
  the weakest returns (`breach_cost`), for the sonars to look at from close by;
* tracker (on by default; `track_after_ticks=0` turns it off): a policy that makes under `track_progress_m` of headway
  along the route in `track_after_ticks` ticks is not flying it (a channel or a corner it shies
  from); a slow pure-pursuit loop then flies the route (`command`) while the water is confined
  and it gets on.

One planner flies one vehicle (`look` and `command` once per control tick with that tick's
sonar ranges and pose estimate; training applies `guard` instead of `command`, so that the
policy's own action is the one applied); `mapless eval --route` runs one per lane and the
controller one; docs/routing.md has the measurements. It uses
numpy and scipy only: it runs onboard. Nothing here learns; the parameters were set on
generated worlds with seeds 700000+ (never the suite's 900000+ or the bundled scenarios).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass, fields

import numpy as np
from scipy.ndimage import binary_dilation, distance_transform_edt, find_objects, label
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from mapless.controller.contract import SONAR_BEARING_DEG, SONAR_CONE_DEG, SONAR_RANGE_M


@dataclass(frozen=True)
class RouteConfig:
    cell_m: float = 2.0  # grid resolution
    extent_m: float = 1000.0  # the grid spans this square, centred on the mission's first pose
    inflate_m: float = 6.0  # an occupied cell blocks the cells within this distance (4 m: more collisions under current)
    keep_off_m: float = 12.0  # route cost rises inside this distance of a return ...
    keep_off_cost: float = 3.0  # ... up to 1 + this, per metre, at the return
    window_margin_m: float = 120.0  # the route may leave the vehicle/target bounding box by this much
    replan_steps: int = 10  # recompute at least this often (ticks) while the route is in use
    lookahead_m: float = 12.0  # subgoal: this far along the route
    subgoal_m: float = 25.0  # ... pushed out to this distance along its bearing
    return_m: float = 0.5  # a range within this of the maximum is "no return"
    free_margin_m: float = 3.0  # a cone is clear up to this short of its range (free evidence)
    fence_return_m: float = 1.0  # > 0: a range within this of the fence's nearest point in the cone is the fence's: its arc is marked on the fence only (0: all of it; docs/routing.md, "Explained returns")
    known_wall_ratio: float = 5.0  # > 0: an arc crossing a cell with more than this times as much return as clear evidence ...
    known_wall_min: int = 12  # ... and at least this many returns is that wall's: marked there only
    approach_m: float = 12.0  # within this of the target, the policy's sonar ranges read ...
    approach_bias_m: float = 5.0  # ... this much longer (a wall-shy policy then reaches a target near a wall) ...
    approach_floor_m: float = 6.0  # ... except ranges under this, which it always gets as they are
    unknown_cost: float = 0.5  # route cost per metre of water never seen, on top of 1 for water seen clear
    narrow_inflate_m: float = 3.0  # no route with inflate_m: plan again with this (0: give up, fly at the target)
    last_inflate_m: float = 2.5  # still no route: plan once more this close to walls, water never seen included (0: give up) ...
    last_beyond_m: float = 40.0  # ... when the target is farther than this (nearer, the policy flown at it does better)
    last_wall_ratio: float = 1.5  # ... where a cell is a wall only with more than this times as much return as clear evidence (0: any cell an arc ever covered) ...
    last_bias: bool = True  # ... and, while its route is flown, the policy sees its ranges as near the target
    reverse_guard_m: float = 4.0  # no reversing when a return is remembered within this of the stern (0: off) ...
    reverse_needs_seen: bool = True  # ... or when that water was never seen clear ...
    reverse_brake: float = 0.3  # ... then surge this while still moving astern, 0 once stopped
    stall_ticks: int = 20  # moved under stall_m in this many ticks (0: never): stuck ...
    stall_m: float = 3.0
    unstick_ticks: int = 20  # ... then for this many ticks the policy sees ranges as near the target, and a goal
    unstick_abeam: bool = True  # ... more than 100 deg off the bow is shown abeam, on its side
    gap_cost: float = 12.0  # > 0: one plan with narrow_inflate_m, a gap narrower than 2 x inflate_m costing up to this much more per metre (0: tried only when nothing else is left)
    shore_run_m: float = 20.0  # returns running this far straight away from the fence: a wall from the shore (0: off; docs/routing.md)
    shore_proof: bool = True  # ... assumed only once a wall has been seen standing on the shore in this mission (False: from the start)
    shore_flip_m: float = 20.0  # ... a wall's shore taken by nearness is taken afresh when the other edge is this much nearer (0: kept)
    shore_narrow: bool = True  # ... and kept where it leaves a way through a priced gap, not only at the full inflation (False: dropped)
    gap_unseen: bool = False  # ... and with the guess in force, water never seen is priced in a gap as water seen clear is (False: only water seen clear)
    fence_gap_unseen: bool = True  # water never seen within inflate_m of the fence is priced in a gap as water seen clear is (a slip's mouth between the shore and a T-head's end; False: only water seen clear)
    sight_exempt_m: float = 0.0  # > 0: the line of sight ignores the inflated cells the vehicle starts in for this far only (0: all of that stretch)
    entry_sight: bool = True  # the vehicle's cell cut off: the route is entered only at a cell in straight sight through no return (False: any within reach, across a wall too)
    subgoal_next: bool = True  # the route's next point out of clear sight: the subgoal is still along it (False: towards the vehicle's own cell's centre)
    breach_cost: float = 10.0  # no route at all: one through the weakest returns, each this many metres dearer per count of evidence (0: off)
    track_after_ticks: int = 40  # headway along the route over this many ticks (0: never track) ...
    track_progress_m: float = 8.0  # ... under this (route cost-metres; metres in clear sight of the target): the tracker flies ...
    track_min_ticks: int = 10  # ... for at least this many ticks, and on (up to track_ticks) while it makes headway ...
    track_ticks: int = 120
    track_narrow_m: float = 8.0  # ... with a sonar reading under this (a channel the policy turns back from) ...
    track_near_m: float = 15.0  # ... or the target nearer than this (one the policy circles)
    track_surge: float = 0.3  # the tracker's surge command with open water ahead (about 1 m/s in still water) ...
    track_slow_m: float = 10.0  # ... down to a third of it as the nearest forward range falls from this to track_stop_m
    track_lookahead_m: float = 5.0  # ... aimed at the route's point this far ahead (the target when in clear sight)
    track_stop_m: float = 3.0  # ... and hands back to the policy when a forward sonar (+-30 deg) reads under this

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool):
                continue
            if (not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0
                    or (f.name in _POSITIVE and value == 0)):
                raise ValueError(f"route parameter {f.name} must be a number {'>' if f.name in _POSITIVE else '>='} 0, not {value!r}")

    def to_dict(self) -> dict:
        return asdict(self)


# parameters the planner divides by or sizes its grid with; every other one may be 0 (most: off)
_POSITIVE = frozenset({"cell_m", "extent_m", "inflate_m", "keep_off_m", "lookahead_m", "subgoal_m"})


def config_from(values: dict | None) -> RouteConfig:
    """A RouteConfig from a dict of overrides (an unknown key: ValueError naming it)."""
    if not values:
        return RouteConfig()
    known = set(RouteConfig.__dataclass_fields__)
    bad = sorted(set(values) - known)
    if bad:
        raise ValueError(f"unknown route parameter(s) {', '.join(bad)} (known: {', '.join(sorted(known))})")
    return RouteConfig(**values)


def parse_settings(items, flag: str = "--route-set") -> dict:
    """{"name": value} from KEY=VALUE strings (the command line's --route-set), each value read
    as its parameter's type; a malformed item, an unknown name or a bad value: ValueError naming it."""
    fields = RouteConfig.__dataclass_fields__
    out: dict = {}
    for item in items or ():
        key, sep, text = str(item).partition("=")
        key, text = key.strip(), text.strip()
        if not sep or not key or not text:
            raise ValueError(f"{flag} {item}: give NAME=VALUE, e.g. shore_run_m=20")
        if key not in fields:
            raise ValueError(f"{flag} {item}: unknown route parameter {key!r} (known: {', '.join(sorted(fields))})")
        kind = type(fields[key].default)
        try:
            if kind is bool:
                if text.lower() not in ("true", "false", "1", "0"):
                    raise ValueError
                value = text.lower() in ("true", "1")
            else:
                value = kind(text)
                if kind is float and not math.isfinite(value):
                    raise ValueError
        except ValueError:
            raise ValueError(f"{flag} {item}: {key} takes a {'boolean (true or false)' if kind is bool else kind.__name__}, "
                             f"not {text!r}") from None
        out[key] = value
    try:
        RouteConfig(**out)  # the ranges, checked here so that a bad value is refused before a run starts
    except ValueError as e:
        raise ValueError(f"{flag}: {e}") from None
    return out


_BEARINGS = np.radians(np.asarray(SONAR_BEARING_DEG, dtype=np.float64))
_HALF_CONE = math.radians(SONAR_CONE_DEG / 2.0)
_STERN_M = 1.1  # the safety shell's stern, behind the centre (plant: 0.73 - 0.105 + 0.5 m)
_ABEAM_M = np.array([-0.6, 0.0, 0.6])  # samples across the shell's 1 m width
_OFFSETS = ((0, 1), (1, 0), (0, -1), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))


class RoutePlanner:
    """step(sonar, north, east, psi, target) -> (north, east) the policy should fly to;
    policy_sonar(sonar, north, east, target) -> the ranges the policy should see."""

    def __init__(self, config: RouteConfig | None = None, fence=None):
        self.cfg = config or RouteConfig()
        self.fence = fence  # (north_min, north_max, east_min, east_max) of the operating area, or None
        c = self.cfg
        self.n_cells = int(math.ceil(c.extent_m / c.cell_m))
        r = int(math.ceil(c.inflate_m / c.cell_m))
        yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
        self._disk = (yy * yy + xx * xx) * c.cell_m**2 <= c.inflate_m**2  # the inflation's footprint
        self._r = r  # the inflation radius in cells
        # sample points of a cone: its arc at the range (where the return may be) and its inside
        # (clear: nothing in the cone is nearer than the range), at about half a cell apart
        n_arc = max(3, int(math.ceil(2 * _HALF_CONE * SONAR_RANGE_M / (0.5 * c.cell_m))) + 1)
        self._arc = np.linspace(-_HALF_CONE, _HALF_CONE, n_arc)
        self._inside_r = np.arange(1.0, SONAR_RANGE_M, 0.5 * c.cell_m)
        self._inside_a = np.linspace(-0.9 * _HALF_CONE, 0.9 * _HALF_CONE, 5)
        self.reset()

    # -- state ------------------------------------------------------------------------------
    def reset(self) -> None:
        """A new mission (or after a failsafe): forget everything."""
        self.origin = None  # navigation-frame (north, east) of cell (0, 0)
        # evidence per cell: ticks on which a return's arc covered it, ticks on which a cone's
        # clear inside covered it; a cell is occupied while the first outweighs the second
        self.occ = np.zeros((self.n_cells, self.n_cells), dtype=np.int32)
        self.free = np.zeros((self.n_cells, self.n_cells), dtype=np.int32)
        self.blocked = np.zeros((self.n_cells, self.n_cells), dtype=bool)  # occupied, inflated
        # water never seen between the fence and a wall running from it (_shore_shadow): the
        # wall itself, assumed to reach the shore; and that, inflated (both None: none)
        self.shadow = None
        self.shade = None
        # per grid line, the shore a wall on it was taken to stand on when neither end was seen
        # (-1: south or west, 1: north or east, by nearness; -2, 2: seen reaching that edge; 0: none
        # yet): [columns, rows]
        self._shore_side = (np.zeros(self.n_cells, dtype=np.int8), np.zeros(self.n_cells, dtype=np.int8))
        self._shore_proven = False  # a wall has been seen standing on the shore (shore_proof)
        self.tick = 0
        self.replans = 0
        self.route_ticks = 0  # ticks on which the policy flew to a subgoal rather than the target
        self.using_route = False
        self.target = None
        self._route = None  # (window (i0, j0, h, w), predecessors, cost-to-go) of the last plan
        self._path = None  # the route being flown: cells from the vehicle to the target
        self._last_resort = False  # the last plan is the last resort's (step 8) or a breach's
        self.breaches = 0  # plans through the weakest returns (no route otherwise)
        self._breach = False  # the last plan is a breach's
        self._planned_tick = -10**9
        self._trail = deque()  # the last stall_ticks + 1 positions
        self._unstick_until = -1
        self.unsticks = 0
        self._credit = deque()  # progress per tick along the route, the last track_after_ticks ticks
        self._prev_pos = None
        self._track_target = None
        self._track_until = -1
        self._track_from = -1
        self.tracks = 0  # times the tracker took over from the policy
        self.tracked_ticks = 0  # ticks it flew
        self._aim = None  # the tracker's aim point this tick (None: it does not fly)
        self._front_m = math.inf  # the nearest forward (+-30 deg) range this tick
        self._open_side = 1.0  # the side with more sonar room this tick (+1 starboard, -1 port)
        self._turn = 0.0  # the side the tracker turns a goal astern through (0: none yet)

    # -- one tick ---------------------------------------------------------------------------
    def step(self, sonar, north: float, east: float, psi: float, target) -> tuple[float, float]:
        goal = self._step(sonar, north, east, psi, target)
        cfg = self.cfg
        if cfg.stall_ticks > 0:
            # a reactive policy has fixed points: hemmed in by walls on all sides, or a goal dead
            # astern, it holds still until the time runs out. Ranges read as near the target
            # (policy_sonar) and a goal astern shown abeam move it off them.
            self._trail.append((float(north), float(east)))
            if len(self._trail) > cfg.stall_ticks:
                self._trail.popleft()
                a = self._trail[0]
                if not self.unsticking and math.hypot(a[0] - north, a[1] - east) < cfg.stall_m:
                    self._unstick_until = self.tick + cfg.unstick_ticks
                    self.unsticks += 1
                    self._trail.clear()
            if self.unsticking and cfg.unstick_abeam:
                dn, de = goal[0] - north, goal[1] - east
                b = math.atan2(de, dn) - psi
                b = (b + math.pi) % (2 * math.pi) - math.pi
                if abs(b) > math.radians(100):
                    a = psi + math.copysign(math.pi / 2, b)
                    goal = (north + cfg.subgoal_m * math.cos(a), east + cfg.subgoal_m * math.sin(a))
        if cfg.track_after_ticks > 0:
            self._update_track(sonar, float(north), float(east))
        return goal

    # -- the tracker: when the policy does not fly the route ----------------------------------
    @property
    def tracking(self) -> bool:
        """The tracker flies the vehicle this tick (command() replaces the policy's action)."""
        return self._aim is not None

    def _to_go(self, north: float, east: float) -> float | None:
        """Cost-to-go from a point: the last plan's (route cost-metres) while a route is flown,
        the straight distance while the target is in clear sight (None: off the plan)."""
        if not self.using_route:
            return math.hypot(self.target[0] - north, self.target[1] - east)
        if self._route is None:
            return None
        (i0, j0, h, w), _, to_go = self._route
        i, j = self._cell(north, east)
        i, j = i - i0, j - j0
        if not (0 <= i < h and 0 <= j < w):
            return None
        v = float(to_go[i * w + j])
        return v if math.isfinite(v) else None

    def _update_track(self, sonar, north: float, east: float) -> None:
        """Watch the progress along the route, and hand the vehicle to the tracker when it stops.

        The wall-shy policy will not fly a channel much narrower than 20 m, nor close on a target
        in a corner: it circles or holds station short of it while the route runs on. Each tick
        is credited with the fall of the cost-to-go from the last position to this one, both on
        the current plan (route cost-metres, at least a metre per metre flown along it; the
        straight distance while the target is in clear sight), so a route that turns round at a
        dead end found late costs one tick's credit, not the way back. A policy flying the route
        earns about a metre a tick; one that earns under `track_progress_m` in
        `track_after_ticks` ticks is not flying it. When the water is also confined (a sonar
        under `track_narrow_m`, or the target nearer than `track_near_m`: in open water a policy
        without headway is turning round, which it does faster) and nothing is close ahead, the
        tracker flies the route instead, slowly (command()): at least `track_min_ticks` ticks,
        then on while the water is confined and it makes headway, up to `track_ticks`; a return
        closer ahead than `track_stop_m` hands back at once. The docs: docs/routing.md step 13."""
        cfg = self.cfg
        s = np.asarray(sonar, dtype=np.float64)
        s = np.where(np.isfinite(s) & (s > 0), s, SONAR_RANGE_M)
        self._front_m = float(s[np.abs(np.degrees(_BEARINGS)) <= 30.0 + 1e-9].min())
        self._open_side = 1.0 if s[_BEARINGS > 0].sum() >= s[_BEARINGS < 0].sum() else -1.0  # +1: starboard
        if self._track_target != self.target:
            self._credit.clear()  # a new target: progress counts from here, and the policy flies
            self._track_until, self._track_target, self._prev_pos = -1, self.target, None
        credit = 0.0
        if self._prev_pos is not None:
            then, now = self._to_go(*self._prev_pos), self._to_go(north, east)
            if then is not None and now is not None:
                credit = then - now
        self._prev_pos = (north, east)
        self._credit.append(credit)
        if len(self._credit) > cfg.track_after_ticks:
            self._credit.popleft()
        confined = float(s.min()) < cfg.track_narrow_m or math.hypot(
            self.target[0] - north, self.target[1] - east) < cfg.track_near_m
        aim = None  # the walk along the route is done only when the tracker flies or may take over
        if self.tick < self._track_until:
            aim = self._track_aim(north, east)
            flown = self.tick - self._track_from
            if self._front_m < cfg.track_stop_m or aim is None:
                # a return close ahead that the memory did not hold: the policy, which avoids what
                # it sees, flies (held at the stop, the tracker was drifted onto a bar by the
                # current); or no route to fly (a breach, or none)
                self._track_until = self.tick
            elif flown >= cfg.track_min_ticks and not (
                    confined and sum(list(self._credit)[-cfg.track_min_ticks:]) > 0):
                self._track_until = self.tick  # open water again, or no headway: the policy flies
        elif self._track_until >= 0:
            self._track_until = -1  # its time is up: the policy gets a whole window before it comes back
            self._credit.clear()
        elif (confined and self._front_m >= cfg.track_stop_m and len(self._credit) >= cfg.track_after_ticks
              and sum(self._credit) < cfg.track_progress_m
              and (aim := self._track_aim(north, east)) is not None):
            self._track_from, self._track_until = self.tick, self.tick + cfg.track_ticks
            self.tracks += 1
            self._credit.clear()
        self._aim = aim if self.tick < self._track_until else None
        if self._aim is None:
            self._turn = 0.0  # the next spell chooses its turning side afresh
        else:
            self.tracked_ticks += 1

    def _track_aim(self, north: float, east: float):
        """The tracker's aim: the target in clear sight, else the route's farthest point within
        track_lookahead_m that is in clear sight, and at least the one after the vehicle's own
        cell (beside a wall the vehicle sits in the inflation, and its route may leap from there
        to the target); None: no route."""
        if not self.using_route:
            return self.target
        path = self._path
        if not path or len(path) < 2 or self._breach:
            return None  # a breach is for the sonars to look at from close by, not to fly into
        # the point after the vehicle's own cell, whatever its distance, then on along the route
        aim = self._in_sight(path, north, east, self.target, self.cfg.track_lookahead_m, start=2, sighted_from=2)
        return aim if aim is not None else self._route_point(path, 1, self.target)

    def command(self, action, north: float, east: float, psi: float, u: float) -> np.ndarray:
        """The action to apply this tick: the tracker's while it flies (see _update_track),
        else the policy's, guarded (guard()). A pure-pursuit heading loop on the aim point: turn
        on the spot while it lies more than 60 deg off the bow (through the side with more room
        when it lies astern), else `track_surge` scaled by the cosine of the error and slowed as
        the nearest forward range falls towards `track_stop_m` (under it the policy flies)."""
        if self._aim is None:
            return self.guard(action, north, east, psi, u)
        err = math.atan2(self._aim[1] - east, self._aim[0] - north) - psi
        err = (err + math.pi) % (2 * math.pi) - math.pi
        if abs(err) > math.radians(100.0):
            # the aim lies astern: turn through the side with more room (the sonars' sum), not
            # the bow through the nearer return (on `training`, under the current, turning the
            # short way swung the bow to 4 m off a bar and left the policy there to crash); the
            # side is kept until the aim is off the bow, or the room would swing it back
            self._turn = self._turn or self._open_side
            err = math.copysign(abs(err), self._turn)
        else:
            self._turn = 0.0
        yaw = max(-1.0, min(1.0, err / math.radians(20.0)))
        cfg = self.cfg
        surge = 0.0
        if abs(err) < math.radians(60.0):
            slow = (self._front_m - cfg.track_stop_m) / max(cfg.track_slow_m - cfg.track_stop_m, 1e-6)
            surge = cfg.track_surge * math.cos(err) * min(1.0, max(1.0 / 3.0, slow))
        return np.array([surge, yaw], dtype=np.float64)

    def look(self, sonar, north: float, east: float, psi: float, target) -> tuple[tuple[float, float], np.ndarray]:
        """One tick as the policy sees it: (the goal to fly to, the ranges to show). The
        controller, `mapless eval --route` and `mapless train --route` all call this, once per
        control step."""
        goal = self.step(sonar, north, east, psi, target)
        return goal, self.policy_sonar(sonar, north, east, target)

    @property
    def route(self) -> list | None:
        """The route being flown: grid cells (i, j) from the vehicle to the target (None: none)."""
        return self._path

    @property
    def unsticking(self) -> bool:
        """A stall was found within the last unstick_ticks ticks."""
        return self.tick < self._unstick_until

    def _step(self, sonar, north: float, east: float, psi: float, target) -> tuple[float, float]:
        cfg = self.cfg
        north, east, psi = float(north), float(east), float(psi)
        target = (float(target[0]), float(target[1]))
        if self.origin is None:
            half = self.n_cells * cfg.cell_m / 2.0
            self.origin = (north - half, east - half)
        self.tick += 1
        new = self._mark(np.asarray(sonar, dtype=np.float64), north, east, psi)
        if new:
            self._shore_shadow()
        if target != self.target:
            self.target, self._route, self._path = target, None, None
        if self._line_clear((north, east), target, shade=True):
            self.using_route = False
            self._path = None
            return target
        self.using_route = True
        self.route_ticks += 1
        here = self._cell(north, east)
        path = self._follow(here)
        due = self.tick - self._planned_tick >= cfg.replan_steps
        if path is None or due or (new and self._obstructed(path)):
            # no hysteresis: on generated worlds (seeds 700000+) keeping to the route being flown
            # (a fresh route had to be 10 % or 25 % cheaper to replace it) cost more in dead
            # ends, found late, than it saved in dithering between two ways round an obstacle
            self._plan(here, target)
            path = self._trace(here)
        if not path:
            self._path = None
            return target  # no route on what has been seen (or off the grid): let the policy try
        self._path = path
        return self._subgoal(path, north, east, target)

    def _follow(self, here) -> list | None:
        """The route being flown, from the point nearest the vehicle (None: none, or strayed)."""
        path = self._path
        if not path:
            return None
        look = path[: 40]
        d = [max(abs(c[0] - here[0]), abs(c[1] - here[1])) for c in look]
        k = int(np.argmin(d))
        if d[k] > 3:
            return None  # the vehicle has left the route (the policy avoided something): plan afresh
        return [here] + path[k + 1 :] if path[k] != here else path[k:]

    def _obstructed(self, path) -> bool:
        r = self._r + 1  # its freed ends (see _plan)
        return any(self.blocked[c] for c in path[r:-r])

    def policy_sonar(self, sonar, north: float, east: float, target) -> np.ndarray:
        """The sonar ranges for the policy's observation: as measured, except close to the
        target (`approach_m`), where ranges above `approach_floor_m` read `approach_bias_m`
        longer, so a policy that keeps its distance from walls comes close enough to a target
        that lies near one; and the same while the vehicle is being moved off a stall, and while
        it flies a last-resort route (`last_bias`)."""
        cfg = self.cfg
        sonar = np.asarray(sonar, dtype=np.float64)
        near = cfg.approach_m > 0 and math.hypot(target[0] - north, target[1] - east) <= cfg.approach_m
        # a last-resort route passes closer to walls than the wall-shy policy likes to fly: at
        # the 9 m mouth of a slip it held still 12 m short, and the route was for nothing
        squeeze = cfg.last_bias and self._last_resort and self._path is not None
        if not (near or self.unsticking or squeeze):
            return sonar
        return np.where(sonar >= cfg.approach_floor_m, np.minimum(sonar + cfg.approach_bias_m, SONAR_RANGE_M), sonar)

    def guard(self, action, north: float, east: float, psi: float, u: float) -> np.ndarray:
        """The action with its reversing held back where the stern would go blind into danger.

        The ten sonars cover the bow's +-100 deg only, and the shipped policy backs up when its
        goal lies astern (a subgoal that swings round does that): on generated worlds (seeds
        700000+) every collision through the planner was the stern backing into a return the
        sonars had seen before, or into water they never saw. So surge < 0 is allowed only when
        the strip `reverse_guard_m` behind the stern (the shell's width) holds no remembered
        return and, with `reverse_needs_seen`, was seen clear; otherwise the vehicle brakes
        (surge `reverse_brake` while still moving astern) and turns on the spot with the
        policy's own yaw."""
        cfg = self.cfg
        a = np.array(action, dtype=np.float64)
        if cfg.reverse_guard_m <= 0 or a[0] >= 0 or self.origin is None:
            return a
        d = _STERN_M + np.arange(0.0, cfg.reverse_guard_m + 1e-9, 0.5)  # behind the centre
        c, s = math.cos(psi), math.sin(psi)
        pn = north - d[:, None] * c - _ABEAM_M[None, :] * s
        pe = east - d[:, None] * s + _ABEAM_M[None, :] * c
        i, j = self._indices(pn.ravel(), pe.ravel())
        danger = self.occ[i, j] > self.free[i, j]
        if cfg.reverse_needs_seen:
            danger |= self.free[i, j] == 0
        if len(i) == pn.size and not np.any(danger):
            return a
        a[0] = cfg.reverse_brake if u < -0.1 else 0.0
        return a

    # -- memory -----------------------------------------------------------------------------
    def _cell(self, north: float, east: float) -> tuple[int, int]:
        c = self.cfg.cell_m
        return int((north - self.origin[0]) // c), int((east - self.origin[1]) // c)

    def _inside(self, cell) -> bool:
        return 0 <= cell[0] < self.n_cells and 0 <= cell[1] < self.n_cells

    @property
    def hits(self) -> np.ndarray:
        """Cells taken for obstacles: more return evidence than clear evidence."""
        return self.occ > self.free

    def _grid_index(self, pn, pe):
        """Grid indices (i, j) of the points, in their shape, and which fall on the grid."""
        c = self.cfg.cell_m
        i = ((pn - self.origin[0]) // c).astype(np.int64)
        j = ((pe - self.origin[1]) // c).astype(np.int64)
        return i, j, (i >= 0) & (i < self.n_cells) & (j >= 0) & (j < self.n_cells)

    def _indices(self, pn, pe):
        """Grid indices (i, j) of the points that fall on the grid."""
        i, j, ok = self._grid_index(pn, pe)
        return i[ok], j[ok]

    def _cells_of(self, pn, pe):
        i, j = self._indices(pn, pe)
        return np.unique(i * self.n_cells + j)

    def _mark(self, sonar, north, east, psi) -> bool:
        """Add one scan's evidence; True when the inflated obstacles changed."""
        cfg = self.cfg
        sonar = np.where(np.isfinite(sonar), sonar, 0.0)  # no reading: no evidence
        ret = (sonar > 0.0) & (sonar < SONAR_RANGE_M - cfg.return_m)
        seen = sonar > 0.0
        # clear inside of every cone up to free_margin_m short of its range (the full range without a return)
        reach = np.where(ret, sonar - cfg.free_margin_m, SONAR_RANGE_M)
        rr = self._inside_r[None, :, None]
        a = (psi + _BEARINGS[:, None, None] + self._inside_a[None, None, :])
        inside = (rr < reach[:, None, None]) & seen[:, None, None]
        rr, a, inside = np.broadcast_arrays(rr, a, inside)
        free_cells = self._cells_of(north + (rr * np.cos(a))[inside], east + (rr * np.sin(a))[inside])
        occ_cells = np.empty(0, dtype=np.int64)
        if ret.any():
            a = psi + _BEARINGS[ret][:, None] + self._arc[None, :]
            r = sonar[ret][:, None]
            pn, pe = north + r * np.cos(a), east + r * np.sin(a)
            if (self.fence is not None and cfg.fence_return_m > 0) or cfg.known_wall_ratio > 0:
                pn, pe = self._explained(pn, pe, north, east, a, r[:, 0])
            occ_cells = self._cells_of(pn.ravel(), pe.ravel())
        if free_cells.size == 0 and occ_cells.size == 0:
            return False
        touched = np.union1d(free_cells, occ_cells)
        was = self.occ.ravel()[touched] > self.free.ravel()[touched]
        self.free.ravel()[free_cells] += 1
        self.occ.ravel()[occ_cells] += 1
        flipped = touched[was != (self.occ.ravel()[touched] > self.free.ravel()[touched])]
        if flipped.size == 0:
            return False  # no cell changed sides: the inflation is as it was
        # re-inflate round the cells that changed sides (the inflation is exact everywhere:
        # every change is followed by this over all the cells it can reach)
        n, r = self.n_cells, self._r
        fi, fj = np.divmod(flipped, n)
        i0, i1 = max(0, int(fi.min()) - r), min(n, int(fi.max()) + r + 1)
        j0, j1 = max(0, int(fj.min()) - r), min(n, int(fj.max()) + r + 1)
        e0, e1, f0, f1 = max(0, i0 - r), min(n, i1 + r), max(0, j0 - r), min(n, j1 + r)
        occupied = self.occ[e0:e1, f0:f1] > self.free[e0:e1, f0:f1]
        grown = binary_dilation(occupied, structure=self._disk) if occupied.any() else occupied
        inner = grown[i0 - e0 : i1 - e0, j0 - f0 : j1 - f0]
        changed = bool(np.any(inner != self.blocked[i0:i1, j0:j1]))
        self.blocked[i0:i1, j0:j1] = inner
        return changed

    def _explained(self, pn, pe, north: float, east: float, a, r):
        """The points of each returning cone's arc (rows of pn, pe at bearings a, range r) to
        mark: where a wall already known explains the range, that wall's points only (the rest
        of the arc holds no evidence of anything else: the range is the nearest point in the
        cone, and the wall is there); elsewhere the whole arc. Flattened."""
        cfg = self.cfg
        point = np.zeros(pn.shape, dtype=bool)  # the explaining points of each arc
        if self.fence is not None and cfg.fence_return_m > 0:
            # a cone that meets the fence (a walled area's boundary) at a slant returns the range
            # to its nearest point there, and the arc sweeps on into the water beside it: between
            # the fence and a pier's T-head that is a slip's one mouth (7-9 m), closed for good
            n0, n1, e0, e1 = self.fence
            on = np.minimum(np.minimum(pn - n0, n1 - pn), np.minimum(pe - e0, e1 - pe)) <= cfg.fence_return_m
            point |= on & (np.abs(self._fence_range(north, east, a) - r) <= cfg.fence_return_m)[:, None]
        if cfg.known_wall_ratio > 0:
            # the same for a wall seen many times over: a pier head's corner seen from the slip
            # sweeps its arc across the mouth beside it on every look
            i, j, ok = self._grid_index(pn, pe)
            i, j = np.where(ok, i, 0), np.where(ok, j, 0)
            o = self.occ[i, j]
            point |= ok & (o >= cfg.known_wall_min) & (o > cfg.known_wall_ratio * self.free[i, j])
        keep = point | ~point.any(axis=1)[:, None]
        return pn[keep], pe[keep]

    def _fence_range(self, north: float, east: float, a) -> np.ndarray:
        """Per row of ray bearings `a` (a cone's arc), the distance from (north, east) to the
        fence along the nearest of them: the range the cone would return if the fence were all
        there is (a point inside the fence)."""
        n0, n1, e0, e1 = self.fence
        c, s = np.cos(a), np.sin(a)
        with np.errstate(divide="ignore", invalid="ignore"):
            tn = np.where(c > 1e-9, (n1 - north) / c, np.where(c < -1e-9, (n0 - north) / c, np.inf))
            te = np.where(s > 1e-9, (e1 - east) / s, np.where(s < -1e-9, (e0 - east) / s, np.inf))
        return np.minimum(tn, te).min(axis=1)

    def _line_clear(self, a, b, shade: bool = False) -> bool:
        """No blocked cell on the segment a-b (sampled at half a cell); with `shade`, nor a wall
        assumed to run on to the shore."""
        n = max(2, int(math.hypot(b[0] - a[0], b[1] - a[1]) / (0.5 * self.cfg.cell_m)) + 1)
        t = np.linspace(0.0, 1.0, n)
        i, j = self._indices(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))
        if np.any(self.occ[i, j] > self.free[i, j]):
            return False  # through an obstacle
        if shade and self.shade is not None and np.any(self.shade[i, j]):
            return False
        blocked = self.blocked[i, j]
        # the vehicle may be inside the inflation when it passes close: ignore the stretch of
        # inflated cells it starts in (no obstacle on it, checked above); with sight_exempt_m,
        # only its first metres: a line that runs on inside the inflation runs along a wall or
        # through a gap, where the route's mid-gap cells are the way (a straight line through a
        # slip's mouth passed 0.3 m inside the end of a T-head never seen)
        if blocked.size and blocked[0]:
            k = int(np.argmax(~blocked)) if (~blocked).any() else blocked.size
            if self.cfg.sight_exempt_m > 0:
                k = min(k, int(self.cfg.sight_exempt_m / (0.5 * self.cfg.cell_m)) + 1)
            blocked = blocked[k:]
        return not blocked.any()

    def _shore_shadow(self) -> None:
        """Assume that a wall seen running straight away from the fence reaches it.

        Piers, jetties and slalom walls stand on the shore; a reactive vehicle that sees one
        from the side cannot tell its free end from its shore end, and the optimistic route
        (unseen water is free) sends it to look for a way round at the shore end as often as
        at the free one. So, along every grid line at right angles to an edge of the fence,
        the cells between the edge and the line's first return are taken for wall (`shadow`)
        when the returns run on from it, away from the edge, for `shore_run_m` (straight within
        one cell either side: a wall's face, not a rock's curve), the obstacle they belong to
        is longer along the line than across it, and no water on the line before the return
        was seen clear. `shade` is the shadow inflated like the returns. At each inflation
        the route uses it first and plans without it when it leaves no way (_plan). With
        `shore_proof`, nothing is assumed until a wall has been seen reaching an edge: among
        free-standing obstacles the guess only costs, and they never give that proof."""
        cfg = self.cfg
        if self.fence is None or cfg.shore_run_m <= 0 or self.origin is None:
            self.shadow = self.shade = None
            return
        c, (o_n, o_e) = cfg.cell_m, self.origin
        n0, n1, e0, e1 = self.fence
        i0, i1 = max(0, math.ceil((n0 - o_n) / c - 0.5)), min(self.n_cells, math.floor((n1 - o_n) / c - 0.5) + 1)
        j0, j1 = max(0, math.ceil((e0 - o_e) / c - 0.5)), min(self.n_cells, math.floor((e1 - o_e) / c - 0.5) + 1)
        if i1 - i0 < 3 or j1 - j0 < 3:
            self.shadow = self.shade = None
            return
        occ, free = self.occ[i0:i1, j0:j1], self.free[i0:i1, j0:j1]
        hit, seen = occ > free, (occ > 0) | (free > 0)
        # the area's own boundary, where the sonars see it, is a wall along the fence, not one
        # running from it
        b = max(1, int(math.ceil(cfg.inflate_m / c)))
        band = np.zeros_like(hit)
        band[:b] = band[-b:] = True
        band[:, :b] = band[:, -b:] = True
        hit &= ~band
        if cfg.shore_proof and not self._shore_proven and not (
                hit[b : b + 2].any() or hit[-b - 2 : -b].any() or hit[:, b : b + 2].any() or hit[:, -b - 2 : -b].any()):
            # no return just inside the band: no wall can be seen reaching an edge yet (the
            # proof below), and the guess waits for one; skip the work (most ticks in open water)
            self.shadow = self.shade = None
            return
        # water seen clear, away from any return (the cells beside a wall's face hold evidence
        # both ways); not the band just cleared of the boundary's returns, where a wall that
        # stands on the shore meets it (counted clear, it made the wall's own shore end look
        # open, and the wall was then taken to run to the far shore instead)
        clear = seen & ~hit & ~band & ~binary_dilation(hit, structure=np.ones((3, 3), dtype=bool))
        # a wall stands on the shore at one end, so it is taken to run on along its length,
        # not across it: the returns of one obstacle (those within a cell of each other) may
        # run on along the lines of the axis it is longer along (a pier, not its T-head)
        groups, n_groups = label(binary_dilation(hit, structure=np.ones((3, 3), dtype=bool)) & seen)
        along = [np.ones(1, dtype=bool), np.ones(1, dtype=bool)]  # [N-S lines, E-W lines] per group (0: none)
        if n_groups:
            ext = np.array([(a.stop - a.start, b.stop - b.start) for a, b in find_objects(groups)])
            along = [np.r_[True, ext[:, 0] >= ext[:, 1]], np.r_[True, ext[:, 1] >= ext[:, 0]]]
        k = max(2, int(round(cfg.shore_run_m / c)))
        box = np.zeros_like(hit)
        # walk in from both edges of one axis at a time: along axis 0 of the views from the
        # south and the north, then of those from the west and the east
        views = ((lambda x: x, lambda x: x[::-1]), (lambda x: x.T, lambda x: x.T[::-1]))
        per_axis = []
        for axis, (lo, hi) in enumerate(views):
            found = []
            for view in (lo, hi):
                h_, c_, g_ = view(hit), view(clear), view(groups)
                n_ = h_.shape[0]
                first = np.where(h_.any(axis=0), np.argmax(h_, axis=0), n_)  # the line's first return from this edge
                opened = np.where(c_.any(axis=0), np.argmax(c_, axis=0), n_)  # ... and its first water seen clear
                cols = np.arange(h_.shape[1])
                band = h_.copy()
                band[:, 1:] |= h_[:, :-1]
                band[:, :-1] |= h_[:, 1:]
                run = np.concatenate([np.zeros((1, h_.shape[1]), dtype=np.int64), np.cumsum(band, axis=0)])
                at = np.minimum(first, n_ - 1)
                end = np.minimum(at + k, n_)
                ok = (first > 0) & (first < opened) & (run[end, cols] - run[at, cols] >= k - 1)
                ok &= along[axis][g_[at, cols]]
                found.append((ok, first, np.arange(n_)[:, None] < first[None, :]))
            per_axis.append(found)
        # a wall seen reaching an edge: its returns run on straight from the band along the
        # boundary (with `shore_proof`, the water is taken for a harbour only from then on)
        if not self._shore_proven:
            self._shore_proven = any(bool((ok & (first <= b + 1)).any()) for found in per_axis for ok, first, _ in found)
        if cfg.shore_proof and not self._shore_proven:
            self.shadow = self.shade = None
            return
        for axis, ((lo, hi), found) in enumerate(zip(views, per_axis)):
            (ok_lo, first_lo, before_lo), (ok_hi, first_hi, before_hi) = found
            # a wall seen running towards both edges, neither end seen, stands on one shore:
            # more likely the one its seen part lies nearer to (a wall from an edge covers the
            # stretch from the edge to its free end, and the seen part lies within it). Decided
            # per wall (the neighbouring lines its returns cover) and then kept for those lines
            # (`_shore_side`), so that the route does not swing between the two ends as more of
            # the wall is seen; equally near and nothing decided yet: no assumption
            side = self._shore_side[axis][(j0, i0)[axis]:][: ok_lo.size]
            keep_lo, keep_hi = ok_lo.copy(), ok_hi.copy()
            any_ = ok_lo | ok_hi
            starts = np.flatnonzero(any_ & ~np.r_[False, any_[:-1]])
            ends = np.flatnonzero(any_ & ~np.r_[any_[1:], False]) + 1
            for a, z in zip(starts, ends):
                if not (ok_lo[a:z].any() and ok_hi[a:z].any()):
                    continue
                known = side[a:z][side[a:z] != 0]  # +-2: seen reaching that edge; +-1: by nearness
                near_lo, near_hi = first_lo[a:z][ok_lo[a:z]].min(), first_hi[a:z][ok_hi[a:z]].min()
                # a wall seen to reach one edge (its returns run on from the band along the
                # boundary) stands on that shore, whatever was guessed before
                at_lo, at_hi = (ok_lo[a:z] & (first_lo[a:z] <= b + 1)).any(), (ok_hi[a:z] & (first_hi[a:z] <= b + 1)).any()
                if at_lo != at_hi:
                    lo_wins, hi_wins = at_lo, at_hi
                    side[a:z] = -2 if lo_wins else 2
                elif known.size and not (cfg.shore_flip_m > 0 and np.abs(known).max() == 1
                                         and self._flips(near_lo, near_hi, int(known.sum()))):
                    lo_wins = known.sum() < 0
                    hi_wins = known.sum() > 0
                else:
                    lo_wins, hi_wins = near_lo < near_hi, near_hi < near_lo
                    if lo_wins or hi_wins:
                        side[a:z] = -1 if lo_wins else 1
                keep_lo[a:z] &= lo_wins
                keep_hi[a:z] &= hi_wins
            lo(box)[...] |= before_lo & keep_lo[None, :]
            hi(box)[...] |= before_hi & keep_hi[None, :]
        if not box.any():
            self.shadow = self.shade = None
            return
        self.shadow = np.zeros_like(self.blocked)
        self.shadow[i0:i1, j0:j1] = box
        r = self._r
        a0, a1, b0, b1 = max(0, i0 - r), min(self.n_cells, i1 + r), max(0, j0 - r), min(self.n_cells, j1 + r)
        self.shade = np.zeros_like(self.blocked)
        self.shade[a0:a1, b0:b1] = binary_dilation(self.shadow[a0:a1, b0:b1], structure=self._disk)

    def _flips(self, near_lo: int, near_hi: int, kept: int) -> bool:
        """A wall's shore, taken by nearness (cells from each edge to its seen part), is taken
        afresh when the other edge has become nearer by shore_flip_m (a tie of the kept
        lines' votes, `kept` 0, is no shore either way and stays so)."""
        if kept == 0:
            return False
        k = self.cfg.shore_flip_m / self.cfg.cell_m
        return bool(near_lo + k <= near_hi) if kept > 0 else bool(near_hi + k <= near_lo)

    # -- route ------------------------------------------------------------------------------
    def _plan(self, here, target) -> None:
        cfg = self.cfg
        self.replans += 1
        self._planned_tick = self.tick
        self._last_resort = self._breach = False
        goal = self._cell(*target)
        m = int(math.ceil(cfg.window_margin_m / cfg.cell_m))
        i0 = max(0, min(here[0], goal[0]) - m)
        j0 = max(0, min(here[1], goal[1]) - m)
        i1 = min(self.n_cells, max(here[0], goal[0]) + m + 1)
        j1 = min(self.n_cells, max(here[1], goal[1]) + m + 1)
        if not (self._inside(here) and self._inside(goal)):
            self._route = None
            return
        h, w = i1 - i0, j1 - j0
        hits = self.occ[i0:i1, j0:j1] > self.free[i0:i1, j0:j1]
        edge = None
        fence_wall = np.zeros((h, w), dtype=bool)
        if self.fence is not None:
            # the operating area's edge is a wall whether or not it has been seen yet
            cn = self.origin[0] + (np.arange(i0, i1) + 0.5) * cfg.cell_m
            ce = self.origin[1] + (np.arange(j0, j1) + 0.5) * cfg.cell_m
            n0, n1, e0, e1 = self.fence
            edge = np.minimum(np.minimum(cn - n0, n1 - cn)[:, None], np.minimum(ce - e0, e1 - ce)[None, :])
            fence_wall = edge < 0.5 * cfg.cell_m  # edge: distance inside the fence (negative: outside)
            hits = hits | fence_wall

        def clearance(walls):
            """Metres from each cell to the nearest of `walls` (inf: there are none)."""
            return distance_transform_edt(~walls) * cfg.cell_m if walls.any() else np.full((h, w), np.inf)

        dist = clearance(hits)
        cost = 1.0 + cfg.keep_off_cost * np.clip(1.0 - dist / cfg.keep_off_m, 0.0, 1.0)
        if cfg.unknown_cost > 0:
            unseen = (self.free[i0:i1, j0:j1] == 0) & (self.occ[i0:i1, j0:j1] == 0)
            cost = cost + cfg.unknown_cost * unseen
        # the target's and the vehicle's own neighbourhoods are free of the inflation (a target
        # near a wall, or a vehicle passing close, must not be cut off), but never the returns
        # themselves or the cells next to them: no route through a thin wall
        solid = binary_dilation(hits, structure=np.ones((3, 3), dtype=bool))
        g = (goal[0] - i0) * w + (goal[1] - j0)
        # at each inflation, walls assumed to run on to the shore first (a way round a pier's
        # free end, not its shore end), then without them (the guess fenced the target in: the
        # arms of a U, not two piers); dropping the guess comes before squeezing through a gap
        shadow = None if self.shadow is None else self.shadow[i0:i1, j0:j1]
        if shadow is not None and not shadow.any():
            shadow = None
        priced = cfg.gap_cost > 0 and 0 < cfg.narrow_inflate_m < cfg.inflate_m

        def reaches(to_go) -> bool:
            """The vehicle's neighbourhood reaches the target on this plan: its own cell, or (its
            cell cut off) a cell it can enter the route at (_entry)."""
            return self._entry(to_go, (i0, j0, h, w), here) is not None

        def gap_priced(inflate):
            """The step cost with water closer than inflate_m to a return dearer the closer it
            lies, up to gap_cost more per metre at `inflate` from it."""
            return cost + cfg.gap_cost * np.clip((cfg.inflate_m - dist) / (cfg.inflate_m - inflate), 0.0, 1.0)

        def attempt(inflate, shore, last=False):
            """Cost-to-go over the cells free at this inflation, with or without the guess (or,
            `last`, the last resort's cells), and whether the vehicle's neighbourhood reaches
            the target."""
            step_cost = cost
            if last:
                # the last resort, when the vehicle is cut off at every other inflation: a way
                # out of a slip whose one exit (the 9-14 m between the shore and a pier's
                # T-head) the smeared arcs of returns seen from afar have closed, at the price
                # of the narrowest gap: flying there, the sonars see through the gap and take
                # the smear back (flying at the target instead, the policy holds still against
                # the pier until time runs out). A cell is a wall here only while its return
                # evidence clearly outweighs its clear evidence: the smear across such a gap
                # is seen clear nearly as often as an arc covers it (12 returns to 10 clear
                # looks), a wall's face is covered many times more often than it is seen clear
                # (40-55 returns to 2-9 clear looks), also where it was seen at a slant. The
                # route keeps `inflate` from those walls, seen water or not
                if cfg.last_wall_ratio > 0:
                    wall = self.occ[i0:i1, j0:j1] > cfg.last_wall_ratio * self.free[i0:i1, j0:j1]
                    free = clearance(wall | fence_wall) >= inflate
                else:
                    # every cell an arc ever covered is a wall (the first version of this step)
                    free = (dist >= inflate) & (self.occ[i0:i1, j0:j1] == 0)
                step_cost = gap_priced(inflate)
            elif inflate == cfg.inflate_m:
                free = ~self.blocked[i0:i1, j0:j1]
                if edge is not None:
                    free &= edge >= inflate
                if shore:
                    free &= ~self.shade[i0:i1, j0:j1]
            elif priced:
                # a gap narrower than twice inflate_m costs more per metre the narrower it is,
                # so the route takes it when the way round is much longer, not only when there
                # is no other way (unseen water always offers one: a pier's shore end). Only gaps
                # between returns, and seen open: a wall assumed to reach the shore keeps the
                # full inflation, and so does water never seen (the unseen stretch between a
                # wall's last return and the shore is most often more wall)
                # with gap_unseen and the guess in force, the unseen stretch between a wall's last
                # return and the shore is wall already (shade, below), and what unseen water is
                # left in a gap is most often water: a slip's mouth between a T-head's end and
                # the shore, never seen because it lies round the head's corner from every look
                seen_clear = ~hits if shore and cfg.gap_unseen else (self.free[i0:i1, j0:j1] > 0) & ~hits
                if cfg.fence_gap_unseen and edge is not None:
                    # the fence is where it is: water beside it is not closed for being unseen,
                    # only for lying near a return (the gap between the shore and a T-head's end
                    # lies round the head's corner from every look, and is never seen clear)
                    seen_clear = seen_clear | ((edge < cfg.inflate_m) & ~hits)
                free = (dist >= cfg.inflate_m) | ((dist >= inflate) & seen_clear)
                if shore:
                    free &= ~self.shade[i0:i1, j0:j1]
                step_cost = gap_priced(inflate)
            else:
                # no way with the full inflation: a gap narrower than twice it may still let the
                # vehicle through (the keep-off cost keeps it mid-gap); better than no route at all
                free = (clearance(hits | shadow) if shore else dist) >= inflate
            wall = solid | binary_dilation(shadow, structure=np.ones((3, 3), dtype=bool)) if shore else solid
            r = int(math.ceil(inflate / cfg.cell_m))
            for ci, cj in (goal, here):
                box = (slice(max(0, ci - i0 - r), max(0, ci - i0 + r + 1)), slice(max(0, cj - j0 - r), max(0, cj - j0 + r + 1)))
                free[box] |= ~wall[box]
            to_go, pred = self._solve(free, step_cost, g)
            return to_go, pred, reaches(to_go)

        if priced:
            # one inflation: gaps are priced, not closed. The guess is kept where it leaves a
            # way with the full inflation (as without pricing: a U's arms taken for piers fence
            # the target in, and then a priced squeeze beside the guess is no way out) and, with
            # shore_narrow, where it leaves one through a priced gap (in a proven harbour: a
            # slip's narrow mouth; among free-standing traps the proof never comes); else it is
            # dropped
            keep = shadow is not None and attempt(cfg.inflate_m, True)[2]
            found = False
            if not keep and shadow is not None and cfg.shore_narrow:
                to_go, pred, found = attempt(cfg.narrow_inflate_m, True)
            if not found:
                to_go, pred, found = attempt(cfg.narrow_inflate_m, keep)
        else:
            variants = [(inflate, shore) for inflate in (cfg.inflate_m, cfg.narrow_inflate_m) if inflate > 0
                        for shore in ((True, False) if shadow is not None else (False,))]
            for inflate, shore in variants:
                to_go, pred, found = attempt(inflate, shore)
                if found:
                    break
        if not found and 0 < cfg.last_inflate_m < cfg.inflate_m and math.hypot(
                self.origin[0] + (here[0] + 0.5) * cfg.cell_m - target[0],
                self.origin[1] + (here[1] + 0.5) * cfg.cell_m - target[1]) > cfg.last_beyond_m:
            # not near the target: there the policy, flown at it, sees what lies between, and
            # on `training` (bars; targets near them) a last-resort route cost time-outs
            to_go, pred, found = attempt(cfg.last_inflate_m, False, last=True)
            self._last_resort = found
        if not found and cfg.breach_cost > 0:
            # still no way: the memory holds the vehicle or the target shut in, and the world
            # has a way (a mission's targets are reachable), so some of what shuts them in is
            # smear: arcs of returns seen from afar across a gap. The route goes through the
            # weakest of it, every cell open but each return's cell dearer by its evidence (its
            # returns less its clear looks, `breach_cost` metres each): flying there, the sonars
            # see the gap from close by and take the smear back, or confirm the wall, which then
            # costs more, and the next plan tries elsewhere
            margin = np.maximum(self.occ[i0:i1, j0:j1] - self.free[i0:i1, j0:j1], 0)
            to_go, pred = self._solve(~fence_wall, cost + cfg.breach_cost * margin, g)
            found = reaches(to_go)
            self._last_resort = self._breach = found
            self.breaches += found
        self._route = ((i0, j0, h, w), pred, to_go)

    def _solve(self, free, cost, g):
        """Cost-to-go to cell g and predecessors over the free cells (8-connected Dijkstra)."""
        cfg = self.cfg
        h, w = free.shape
        idx = np.arange(h * w).reshape(h, w)
        src, dst, wt = [], [], []
        for di, dj in _OFFSETS:
            a = (slice(max(0, -di), h - max(0, di)), slice(max(0, -dj), w - max(0, dj)))
            b = (slice(max(0, di), h - max(0, -di)), slice(max(0, dj), w - max(0, -dj)))
            ok = free[a] & free[b]
            src.append(idx[a][ok])
            dst.append(idx[b][ok])
            wt.append(math.hypot(di, dj) * cfg.cell_m * 0.5 * (cost[a][ok] + cost[b][ok]))
        graph = csr_matrix((np.concatenate(wt), (np.concatenate(src), np.concatenate(dst))), shape=(h * w, h * w))
        return dijkstra(graph, directed=True, indices=g, return_predecessors=True)

    def _trace(self, here) -> list | None:
        """The route's cells from `here` to the target (None: no route from here)."""
        if self._route is None:
            return None
        (i0, j0, h, w), pred, to_go = self._route
        li, lj = here[0] - i0, here[1] - j0
        if not (0 <= li < h and 0 <= lj < w):
            return None
        k = li * w + lj
        path = []
        if not np.isfinite(to_go[k]):
            # the vehicle's cell is cut off (it passes close to a return): start from where it
            # enters the route
            k = self._entry(to_go, (i0, j0, h, w), here)
            if k is None:
                return None
            path.append(here)
        while k >= 0:
            path.append((i0 + k // w, j0 + k % w))
            k = pred[k]
        return path

    def _entry(self, to_go, window, here):
        """Where the vehicle enters the route when its own cell is cut off (it passes close to
        a return, in the cells next to it that no route crosses): the reachable cell within the
        inflation radius and 2 cells that has the least cost-to-go plus the straight step to it
        and, with `entry_sight`, is in straight sight through no return. A cell across a thin
        wall or across a slip's mouth closed by smear is no way in: taken for one, the plan
        counted the vehicle as on its way (no last resort, no breach) while the route leapt
        through a T-head. The flat index in the window, its own cell's if that is reachable;
        None: no way in."""
        i0, j0, h, w = window
        li, lj = here[0] - i0, here[1] - j0
        if not (0 <= li < h and 0 <= lj < w):
            return None
        grid = to_go.reshape(h, w)
        if np.isfinite(grid[li, lj]):
            return li * w + lj
        r = self._r + 2
        a0, b0 = max(0, li - r), max(0, lj - r)
        sub = grid[a0 : li + r + 1, b0 : lj + r + 1]
        ii, jj = np.nonzero(np.isfinite(sub))
        if ii.size == 0:
            return None
        ii, jj = ii + a0, jj + b0
        cost = sub[ii - a0, jj - b0] + self.cfg.cell_m * np.hypot(ii - li, jj - lj)
        for k in np.argsort(cost, kind="stable"):
            if not self.cfg.entry_sight:
                return int(ii[k]) * w + int(jj[k])
            di, dj = int(ii[k]) - li, int(jj[k]) - lj
            t = np.linspace(0.0, 1.0, max(2, int(math.ceil(2 * math.hypot(di, dj))) + 1))
            ci = (i0 + li + np.floor(0.5 + t * di)).astype(np.int64)
            cj = (j0 + lj + np.floor(0.5 + t * dj)).astype(np.int64)
            away = (ci != i0 + li) | (cj != j0 + lj)  # the vehicle's own cell may hold smear
            if not np.any(self.occ[ci[away], cj[away]] > self.free[ci[away], cj[away]]):
                return int(ii[k]) * w + int(jj[k])
        return None

    def _route_point(self, path, k: int, target) -> tuple[float, float]:
        """Route point k in metres: its cell's centre, or the target for the last one."""
        if k == len(path) - 1:
            return target
        c = self.cfg.cell_m
        return self.origin[0] + (path[k][0] + 0.5) * c, self.origin[1] + (path[k][1] + 0.5) * c

    def _in_sight(self, path, north: float, east: float, target, reach: float, start: int = 0, sighted_from: int = 1):
        """Walking the route from point `start`: the last point before the first one beyond
        `reach` of the vehicle or, from point `sighted_from` on, out of its clear sight (never
        aim across a corner of the route); None: not even point `start`."""
        point = None
        for k in range(start, len(path)):
            p = self._route_point(path, k, target)
            if math.hypot(p[0] - north, p[1] - east) > reach:
                break
            if k >= sighted_from and not self._line_clear((north, east), p):
                break
            point = p
        return point

    def _subgoal(self, path, north, east, target) -> tuple[float, float]:
        cfg = self.cfg
        point = self._in_sight(path, north, east, target, cfg.lookahead_m)
        if cfg.subgoal_next and len(path) > 1 and point == self._route_point(path, 0, target):
            # not even the route's next point is in clear sight (the vehicle sits in the
            # inflation beside a wall): its own cell's centre is no direction; the next point is
            point = self._route_point(path, 1, target)
        if point is None or point == target:
            return target
        dn, de = point[0] - north, point[1] - east
        d = math.hypot(dn, de)
        if d < 1e-6:
            return target
        return north + dn / d * cfg.subgoal_m, east + de / d * cfg.subgoal_m
