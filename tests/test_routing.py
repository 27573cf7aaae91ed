"""The route planner (controller/routing.py): the target passes through in open water, a wall
seen by the sonars is routed round, a dead end that an obstacle-blind pursuit (and the shipped
reactive policy) cannot leave is left, memory resets, bad parameters are refused, and the
controller flies through it."""
import math

import numpy as np
import pytest
from scipy.ndimage import binary_dilation

from mapless.controller import contract
from mapless.controller.routing import RouteConfig, RoutePlanner, config_from
from mapless.evaluation.planners import Controller
from mapless.evaluation.runner import EvalSpec, evaluate
from mapless.plant.scenario import load_scenario, parse_scenario

FREE = np.full(contract.N_SONARS, contract.SONAR_RANGE_M)


class Pursuit(Controller):
    """Half surge, yaw proportional to the goal's bearing: blind to obstacles, so whatever it
    avoids, the planner made it avoid."""

    name = "pursuit"

    def act(self, obs):
        bearing = np.arctan2(obs[:, 11], obs[:, 10])
        return np.stack([np.full(len(obs), 0.5), np.clip(2.0 * bearing - 2.0 * obs[:, 14], -1, 1)], 1).astype(np.float32)


def _world(obstacles, start=(50.0, 20.0, 90.0), target=(50.0, 110.0), max_steps=600):
    return parse_scenario({
        "format": 1, "name": "routing-test",
        "world": {"north": 120.0, "east": 140.0, "walls": True},
        "start": {"north": start[0], "east": start[1], "heading_deg": start[2]},
        "targets": {"radius": 3.0, "points": [list(target)]},
        "episode": {"max_steps_per_target": max_steps},
        "obstacles": list(obstacles),
    }, "routing-test.toml")


# a pier from the south shore, 80 m long (four sonar ranges), between the start and the target
PIER = {"kind": "box", "center": [40.0, 65.0], "size": [80.0, 3.0]}


def test_sonar_bearings_match_the_plant():
    from mapless.plant.native import variable

    assert contract.SONAR_BEARING_DEG == tuple(variable(f"sonar_bearing_deg[{i}]").start for i in range(1, 11))
    assert all(variable(f"sonar_width_deg[{i}]").start == contract.SONAR_CONE_DEG for i in range(1, 11))


def test_near_the_target_the_policy_sees_walls_further_off_but_never_close_ones():
    rp = RoutePlanner(RouteConfig(approach_m=12.0, approach_bias_m=5.0, approach_floor_m=6.0))
    sonar = np.array([20.0, 15.0, 10.0, 6.0, 5.9, 3.0, 12.0, 16.0, 18.0, 20.0])
    far = rp.policy_sonar(sonar, 0.0, 0.0, (30.0, 0.0))
    assert np.array_equal(far, sonar)  # 30 m from the target: as measured
    near = rp.policy_sonar(sonar, 0.0, 0.0, (8.0, 6.0))  # 10 m from it
    assert np.array_equal(near, [20.0, 20.0, 15.0, 11.0, 5.9, 3.0, 17.0, 20.0, 20.0, 20.0])
    off = RoutePlanner(RouteConfig(approach_m=0.0))
    assert np.array_equal(off.policy_sonar(sonar, 0.0, 0.0, (1.0, 0.0)), sonar)


def test_open_water_passes_the_target_through():
    rp = RoutePlanner()
    for k in range(20):
        goal = rp.step(FREE, 10.0 + k, 5.0, 0.3, (200.0, 40.0))
        assert goal == (200.0, 40.0)
    assert not rp.using_route and rp.replans == 0 and not rp.hits.any()


def _wall_scan(e: float, wall_n: float, west: float, east: float) -> np.ndarray:
    """The ranges a vehicle at (0, e) heading north reads of a wall along north = wall_n."""
    sonar = FREE.copy()
    for i, b in enumerate(contract.SONAR_BEARING_DEG):
        a = math.radians(b)
        if math.cos(a) > 0.05:
            r = wall_n / math.cos(a)
            if r < contract.SONAR_RANGE_M and west <= e + r * math.sin(a) <= east:
                sonar[i] = r
    return sonar


@pytest.mark.parametrize("here, way", [(-5.0, -1), (40.0, +1)])
def test_a_wall_ahead_is_routed_round_its_nearer_end(here, way):
    """Sonar returns of a wall across the line to the target, seen end to end while driving
    along it: the subgoal leads round the nearer end, and never through the wall."""
    rp = RoutePlanner()
    target, wall_n, west, east = (100.0, 10.0), 12.0, -30.0, 60.0
    for e in np.arange(-20.0, 50.0, 2.0):
        rp.step(_wall_scan(e, wall_n, west, east), 0.0, e, 0.0, target)
    goal = rp.step(_wall_scan(here, wall_n, west, east), 0.0, here, 0.0, target)
    assert rp.using_route
    assert way * (goal[1] - here) > 10.0  # towards the nearer end
    # the straight line to the subgoal stays south of the wall or passes beyond its end
    if goal[0] > wall_n:
        crossing = here + (goal[1] - here) * wall_n / goal[0]
        assert not west - 2.0 <= crossing <= east + 2.0


def test_a_dead_end_is_left_with_the_planner():
    """Obstacle-blind pursuit runs into the pier; through the planner it goes round its tip."""
    scn = _world([PIER], start=(65.0, 20.0, 90.0), target=(65.0, 110.0))
    kw = dict(episodes=1, seed=0, jitter_m=0.0, jitter_deg=0.0, sonar_noise_std=0.1, optimum=False)
    alone, _ = evaluate(EvalSpec(scn, controller=Pursuit(), **kw))
    assert alone["collision_rate"] == 1.0
    routed, res = evaluate(EvalSpec(scn, controller=Pursuit(), route={}, **kw))
    assert routed["success_rate"] == 1.0, res[0].outcome
    assert routed["controller"] == "pursuit+route"
    assert res[0].min_clearance_m > 1.0


def test_the_shipped_policy_completes_single_target_through_the_planner():
    """The L-shaped pocket of `single-target` traps the reactive policy (its card); the planner
    leads it out."""
    from mapless.controller.policy import DEFAULT_POLICY

    s, res = evaluate(EvalSpec(load_scenario("single-target"), policy=str(DEFAULT_POLICY), route={}, episodes=2,
                               seed=0, optimum=False), workers=1)
    assert s["success_rate"] == 1.0, [r.outcome for r in res]


def test_reset_forgets_and_a_new_target_replans():
    rp = RoutePlanner()
    sonar = FREE.copy()
    sonar[4] = sonar[5] = 8.0  # something just ahead
    for _ in range(3):
        rp.step(sonar, 0.0, 0.0, 0.0, (50.0, 0.0))
    assert rp.hits.any() and rp.using_route and rp.replans >= 1
    before = rp.replans
    rp.step(sonar, 0.0, 0.0, 0.0, (50.0, 1.0))  # another target: a new route at once
    assert rp.replans == before + 1
    rp.reset()
    assert not rp.hits.any() and not rp.blocked.any() and rp.replans == 0 and rp.origin is None


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="unknown route parameter.*inflate"):
        config_from({"inflate": 3.0})
    with pytest.raises(ValueError, match="route parameter inflate_m must be a number > 0, not -3.0"):
        config_from({"inflate_m": -3.0})
    with pytest.raises(ValueError, match="route parameter cell_m must be a number > 0, not 0"):
        RouteConfig(cell_m=0)
    with pytest.raises(ValueError, match="route parameter gap_cost must be a number >= 0, not -1"):
        RouteConfig(gap_cost=-1)
    with pytest.raises(ValueError, match="route parameter stall_m must be a number >= 0, not 'far'"):
        config_from({"stall_m": "far"})  # e.g. from a hand-written JSON
    assert RouteConfig(gap_cost=0, last_inflate_m=0, shore_run_m=0).gap_cost == 0  # 0: off
    assert config_from({"inflate_m": 5.0}).inflate_m == 5.0
    assert config_from(None) == RouteConfig()


def test_the_controller_flies_through_the_planner_and_forgets_at_a_new_mission(tmp_path):
    from mapless.controller.runtime import Controller as Onboard, ControllerConfig

    mission = tmp_path / "m.json"
    mission.write_text('{"targets": [[50, 100]]}')
    off = Onboard(ControllerConfig(connect="udpin:127.0.0.1:0", mission=str(mission), route=False))
    assert off.router is None
    on = Onboard(ControllerConfig(connect="udpin:127.0.0.1:0", mission=str(mission)))
    assert isinstance(on.router, RoutePlanner)
    sonar = FREE.copy()
    sonar[5] = 6.0
    on.router.step(sonar, 0.0, 0.0, 0.0, (50.0, 100.0))
    assert on.router.hits.any()
    on._forget()
    assert not on.router.hits.any()


# ------------------------------------------------------------------ reversing, fence, narrow gaps, stalls
def _scan_south(wall_distance: float) -> np.ndarray:
    """Heading south, a wall across the way `wall_distance` ahead (seen by the forward sonars)."""
    sonar = FREE.copy()
    for i, b in enumerate(contract.SONAR_BEARING_DEG):
        r = wall_distance / math.cos(math.radians(b))
        if abs(b) < 45 and r < contract.SONAR_RANGE_M:
            sonar[i] = r
    return sonar


def test_reversing_stops_short_of_a_remembered_return_and_of_water_never_seen():
    """The sonars look ahead only, so backing up goes blind: the planner's memory decides."""
    back = np.array([-0.2, 0.4])
    # a wall 5 m to the south, seen while heading south; then the vehicle turns north
    rp = RoutePlanner()
    rp.step(_scan_south(5.0), 0.0, 0.0, math.pi, (100.0, 0.0))
    rp.step(FREE, 0.0, 0.0, 0.0, (100.0, 0.0))
    assert np.array_equal(rp.guard(back, 0.0, 0.0, 0.0, 0.0), [0.0, 0.4])  # no reversing, the turn is kept
    assert np.array_equal(rp.guard(back, 0.0, 0.0, 0.0, -0.6), [rp.cfg.reverse_brake, 0.4])  # and brake
    assert np.array_equal(rp.guard([0.8, -0.3], 0.0, 0.0, 0.0, -0.6), [0.8, -0.3])  # ahead: unchanged
    # open water seen clear to the south: reversing is allowed
    rp = RoutePlanner()
    rp.step(FREE, 0.0, 0.0, math.pi, (100.0, 0.0))
    rp.step(FREE, 0.0, 0.0, 0.0, (100.0, 0.0))
    assert np.array_equal(rp.guard(back, 0.0, 0.0, 0.0, -0.6), back)
    # nothing seen astern yet (the first tick of a mission): no reversing into it
    rp = RoutePlanner()
    rp.step(FREE, 0.0, 0.0, 0.0, (100.0, 0.0))
    assert rp.guard(back, 0.0, 0.0, 0.0, 0.0)[0] == 0.0
    assert np.array_equal(RoutePlanner(RouteConfig(reverse_guard_m=0.0)).guard(back, 0.0, 0.0, 0.0, -0.6), back)


def _two_walls_scan(e: float, wall_n: float, walls) -> np.ndarray:
    return np.min([_wall_scan(e, wall_n, w, x) for w, x in walls], axis=0)


def _drive_along(rp, walls, target, wall_n=10.0, east=(-30.0, 70.0)):
    for e in np.arange(east[0], east[1], 2.0):
        rp.step(_two_walls_scan(e, wall_n, walls), 0.0, e, 0.0, target)


def test_the_fence_keeps_the_route_inside_the_operating_area():
    """A wall that runs to the edge of the operating area: without the fence the planner would
    look for its unseen end beyond the edge; with it, the way round is the other end, or (with
    `fence_gap_unseen`, the default) a priced gap in the unseen stretch beside the fence, never
    beyond it. That gap is the trade-off of `fence_gap_unseen` (docs/routing.md, "Entering the
    route in sight"): here the wall runs on to the fence, and flying there the sonars find it;
    at a slip's mouth it is the one way out."""
    walls = [(-12.0, 100.0)]  # seen from e = -24 on: its west end is in view, its east end never is
    target = (30.0, 40.0)
    fenced = RoutePlanner(RouteConfig(fence_gap_unseen=False), fence=(-50.0, 50.0, -60.0, 55.0))
    guessed = RoutePlanner(fence=(-50.0, 50.0, -60.0, 55.0))
    open_ = RoutePlanner()
    for rp in (fenced, guessed, open_):
        _drive_along(rp, walls, target, east=(-10.0, 36.0))
    here = (0.0, 34.0)
    for rp in (fenced, guessed, open_):
        rp._plan(rp._cell(*here), target)
    path_f = fenced._trace(fenced._cell(*here))
    path_g = guessed._trace(guessed._cell(*here))
    path_o = open_._trace(open_._cell(*here))
    c = fenced.cfg.cell_m
    east_of = lambda path: max(fenced.origin[1] + (j + 0.5) * c for _, j in path)
    west_of = lambda path: min(fenced.origin[1] + (j + 0.5) * c for _, j in path)
    assert east_of(path_o) > 55.0  # round the unseen east end, past the edge of the area
    assert east_of(path_f) < 55.0 and west_of(path_f) < -12.0  # round the seen west end
    assert 46.0 < east_of(path_g) <= 55.0 - guessed.cfg.narrow_inflate_m and west_of(path_g) > 30.0  # beside the fence


def _segment_scan(here, psi_deg, a, b) -> np.ndarray:
    """Ranges of the ten cones from `here` (heading psi_deg) to the segment a-b, each the
    nearest point inside the cone (201 rays a cone), or the full range."""
    scan = FREE.copy()
    p, a, b = np.asarray(here, float), np.asarray(a, float), np.asarray(b, float)
    d = b - a
    for k, bearing in enumerate(contract.SONAR_BEARING_DEG):
        ang = np.radians(psi_deg + bearing + np.linspace(-contract.SONAR_CONE_DEG / 2, contract.SONAR_CONE_DEG / 2, 201))
        u = np.stack([np.cos(ang), np.sin(ang)], 1)  # (north, east) of each ray
        den = u[:, 0] * d[1] - u[:, 1] * d[0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((a[0] - p[0]) * d[1] - (a[1] - p[1]) * d[0]) / den  # along the ray
            s = ((a[0] - p[0]) * u[:, 1] - (a[1] - p[1]) * u[:, 0]) / den  # along the segment
        t = np.where((np.abs(den) > 1e-12) & (t > 0) & (s >= 0) & (s <= 1), t, np.inf)
        scan[k] = min(contract.SONAR_RANGE_M, float(t.min()))
    return scan


def test_a_return_from_the_fence_at_a_slant_is_marked_on_the_fence_not_across_its_arc():
    """A cone that meets the fence (a walled area's boundary) at a slant returns the range to
    its nearest point there, and the arc at that range sweeps metres on into the water beside
    it (in a harbour: a slip's narrow mouth). The fence explains those ranges, so only its own
    cells are marked (`fence_return_m`, off by default); a range the fence does not explain
    (something nearer) is marked across its arc."""
    fence = (0.0, 100.0, 0.0, 100.0)
    here = (50.0, 10.0)  # heading north, 10 m from the west edge: the port cones see it

    def marked_east(cfg, scan, ticks=5):
        rp = RoutePlanner(cfg, fence=fence)
        for _ in range(ticks):
            rp.step(scan, here[0], here[1], 0.0, (90.0, 90.0))
        i, j = np.nonzero(rp.hits)
        return rp.origin[1] + (j + 0.5) * rp.cfg.cell_m

    scan = _segment_scan(here, 0.0, (0.0, 0.0), (100.0, 0.0))  # the west edge, the only one in range
    assert (scan < contract.SONAR_RANGE_M).sum() == 4  # the four port cones up to 40 deg off the bow
    assert marked_east(RouteConfig(fence_return_m=1.0), scan).max() < 1.5  # the fence's own cells only
    assert marked_east(RouteConfig(fence_return_m=0.0), scan).max() > 2.5  # off: the water beside it
    nearer = scan.copy()
    nearer[contract.SONAR_BEARING_DEG.index(-50.0)] = 8.0  # a return 3.5 m short of the fence's range
    assert marked_east(RouteConfig(fence_return_m=1.0), nearer).max() > 2.5  # marked across its arc


def test_a_wall_seen_many_times_explains_the_range_of_a_cone_on_its_corner():
    """A wall's face, seen from in front many times over, is known; then a cone meets its end
    from beside it, and the arc at the corner's range sweeps 5 m on into the open water beyond
    the end (in a harbour: the mouth between a T-head and the shore). With known_wall_ratio
    (off by default) the known wall explains that range and the water beyond gets no more return evidence, so
    it stays open; without, every look adds to it until it is taken for wall."""
    wall = ((20.0, 10.0), (20.0, 40.0))  # its face looks south; its west end is at east 10

    def beyond_the_end(cfg):
        rp = RoutePlanner(cfg)
        for e in np.arange(10.0, 36.0, 0.5):  # along the face, 15 m off: its cells are known
            rp.step(_segment_scan((5.0, e), 0.0, *wall), 5.0, e, 0.0, (60.0, 25.0))
        west = (slice(None), slice(None, rp._cell(0.0, 9.0)[1]))  # cells wholly west of east 9
        before = int(rp.occ[west].sum())
        for _ in range(10):  # below the end: the corner is in the cone 10 deg to port
            rp.step(_segment_scan((5.0, 10.0), 0.0, *wall), 5.0, 10.0, 0.0, (60.0, 25.0))
        i, j = np.nonzero(rp.hits)
        assert np.all(np.abs(rp.origin[0] + (i + 0.5) * rp.cfg.cell_m - 20.0) < 2.5)  # all on the face's row
        return int(rp.occ[west].sum()) - before, int(rp.hits[west].sum())

    assert beyond_the_end(RouteConfig(known_wall_ratio=2.0, known_wall_min=3)) == (0, 0)
    added, walls = beyond_the_end(RouteConfig(known_wall_ratio=0.0))
    assert added >= 10 and walls >= 1


def test_the_line_of_sight_ignores_the_inflation_it_starts_in_only_as_far_as_sight_exempt_m():
    """A vehicle 4 m from a wall is inside its inflation. A line that leaves the inflation at
    once is clear either way; one that runs on beside the wall for 30 m is clear by default
    (the whole stretch the vehicle starts in is ignored) and blocked with sight_exempt_m=6, so
    the route, not the straight line, is flown there (with gap_unseen: a slip's mouth)."""
    sight = {}
    for exempt in (0.0, 6.0):
        rp, cell = _blank_shore_memory((50.0, 20.0), (90.0, 90.0), RouteConfig(sight_exempt_m=exempt))
        for e in np.arange(10.0, 61.0, 2.0):
            rp.occ[cell(54.0, e)] = 5  # a wall along north = 54
        rp.blocked[...] = binary_dilation(rp.occ > rp.free, structure=rp._disk)
        assert rp.blocked[cell(50.0, 20.0)]
        sight[exempt] = (rp._line_clear((50.0, 20.0), (50.0, 50.0)), rp._line_clear((50.0, 20.0), (30.0, 20.0)))
    assert sight[0.0] == (True, True)
    assert sight[6.0] == (False, True)


def test_a_gap_narrower_than_twice_the_inflation_is_still_a_way():
    """Two walls with a 10 m gap, fenced in at both ends: the full inflation (6 m) closes the gap,
    and the planner then plans again with `narrow_inflate_m` rather than give up."""
    walls = [(-60.0, 18.0), (28.0, 120.0)]
    target = (30.0, 23.0)
    fence = (-40.0, 60.0, -45.0, 85.0)
    wide = RoutePlanner(RouteConfig(narrow_inflate_m=0.0, last_inflate_m=0.0, breach_cost=0.0), fence=fence)
    narrow = RoutePlanner(RouteConfig(narrow_inflate_m=3.0), fence=fence)
    for rp in (wide, narrow):
        _drive_along(rp, walls, target, east=(-35.0, 76.0))
        rp.step(_two_walls_scan(0.0, 10.0, walls), 0.0, 0.0, 0.0, target)
    assert wide._trace(wide._cell(0.0, 0.0)) is None  # shut with 6 m of inflation
    path = narrow._trace(narrow._cell(0.0, 0.0))
    assert path
    c = narrow.cfg.cell_m
    crossing = [narrow.origin[1] + (j + 0.5) * c for i, j in path if abs(narrow.origin[0] + (i + 0.5) * c - 10.0) < 1.5]
    assert crossing and all(18.0 < e < 28.0 for e in crossing)  # through the gap


def test_a_priced_gap_is_taken_when_the_way_round_is_much_longer():
    """The same 10 m gap, but the east wall ends at e = 120, short of the area's edge: with the
    full inflation there is a way, past the seen part of that wall into water never seen, and
    with `gap_cost=0` the gap is never tried. With `gap_cost` (12, the default) the planner prices narrow water instead of closing it, and the 35 m way through
    the gap beats the 200 m one round the unseen part."""
    walls = [(-60.0, 18.0), (28.0, 120.0)]
    target = (30.0, 23.0)
    fence = (-40.0, 60.0, -45.0, 170.0)
    closed = RoutePlanner(RouteConfig(gap_cost=0.0), fence=fence)
    priced = RoutePlanner(RouteConfig(), fence=fence)  # gap_cost 12, the default
    for rp in (closed, priced):
        _drive_along(rp, walls, target, east=(-35.0, 76.0))
        rp.step(_two_walls_scan(0.0, 10.0, walls), 0.0, 0.0, 0.0, target)

    def crossing(rp):
        path = rp._trace(rp._cell(0.0, 0.0))
        assert path
        c = rp.cfg.cell_m
        return [rp.origin[1] + (j + 0.5) * c for i, j in path if abs(rp.origin[0] + (i + 0.5) * c - 10.0) < 1.5]

    assert crossing(closed) and min(crossing(closed)) > 80.0  # past the seen part of the wall, into the unseen
    assert crossing(priced) and all(18.0 < e < 28.0 for e in crossing(priced))  # through the gap


def test_a_stalled_vehicle_is_shown_more_room_and_a_goal_astern_brought_abeam():
    cfg = RouteConfig(stall_ticks=20, stall_m=3.0, unstick_ticks=20)
    rp = RoutePlanner(cfg)
    target = (-100.0, 10.0)  # astern, a little to starboard
    for k in range(cfg.stall_ticks):
        assert rp.step(FREE, 0.0, 0.0, 0.0, target) == target and not rp.unsticking
    goal = rp.step(FREE, 0.0, 0.0, 0.0, target)  # 20 ticks without moving: stuck
    assert rp.unsticking and rp.unsticks == 1
    assert goal[0] == pytest.approx(0.0, abs=1e-9) and goal[1] == pytest.approx(cfg.subgoal_m)  # abeam, starboard
    sonar = np.array([20.0, 15.0, 10.0, 6.0, 5.9, 3.0, 12.0, 16.0, 18.0, 20.0])
    assert np.array_equal(rp.policy_sonar(sonar, 0.0, 0.0, target), [20.0, 20.0, 15.0, 11.0, 5.9, 3.0, 17.0, 20.0, 20.0, 20.0])
    for k in range(cfg.unstick_ticks):
        rp.step(FREE, 0.0, 1.0 * k, 0.0, target)
    assert not rp.unsticking  # after unstick_ticks: as before
    assert np.array_equal(rp.policy_sonar(sonar, 0.0, 0.0, target), sonar)
    moving = RoutePlanner(cfg)
    for k in range(60):
        moving.step(FREE, 1.0 * k, 0.0, 0.0, (200.0, 0.0))
    assert moving.unsticks == 0


SHORE = RouteConfig(shore_run_m=20.0, shore_proof=False)  # step 11, the guess made from the start


def _path_m(rp, path):
    """A route's cells as (north, east) in metres."""
    c = rp.cfg.cell_m
    return [(rp.origin[0] + (i + 0.5) * c, rp.origin[1] + (j + 0.5) * c) for i, j in path]


def _east_of(rp, path):
    return max(e for _, e in _path_m(rp, path))


def _west_of(rp, path):
    return min(e for _, e in _path_m(rp, path))


def _shadow_east(rp, north):
    """The east coordinates (m) of the cells on the row through `north` taken for a wall that
    runs to the shore."""
    return [rp.origin[1] + (j + 0.5) * rp.cfg.cell_m for j in np.flatnonzero(rp.shadow[rp._cell(north, 0.0)[0]])]


def test_a_wall_running_to_the_shore_is_taken_to_reach_it():
    """A wall from the east edge of the area, seen from its free west end on: the water between
    its seen part and the edge was never seen, and the optimistic route looks for a way round
    there, the shorter way if the wall stopped short. Taken to stand on the shore
    (`shore_run_m`), the wall is gone round its seen free end."""
    walls = [(-12.0, 200.0)]  # seen from e = -12 (its free end) to about e = 36
    target = (30.0, 70.0)
    fence = (-50.0, 50.0, -60.0, 110.0)
    shore = RoutePlanner(SHORE, fence=fence)
    blind = RoutePlanner(fence=fence)
    here = (0.0, 18.0)
    for rp in (shore, blind):
        _drive_along(rp, walls, target, east=(-10.0, 20.0))
        rp._plan(rp._cell(*here), target)
    assert blind.shadow is None
    path_b = blind._trace(blind._cell(*here))
    assert _east_of(blind, path_b) > 40.0 and _west_of(blind, path_b) > -12.0  # east, through the unseen
    assumed = _shadow_east(shore, 10.0)
    assert assumed and min(assumed) > 30.0 and max(assumed) > 100.0  # from the seen part to the edge
    path_s = shore._trace(shore._cell(*here))
    assert _west_of(shore, path_s) < -12.0  # round the free end
    # the assumption keeps the policy off the straight line too
    assert shore._line_clear(here, (9.0, 60.0)) and not shore._line_clear(here, (9.0, 60.0), shade=True)


def test_a_wall_seen_in_its_middle_is_taken_to_stand_on_the_nearer_shore_and_kept_there():
    """Neither end of the wall seen: it is taken to stand on the edge its seen part lies nearer
    to (a wall from a shore covers the stretch from the shore to its free end), and that choice
    is kept as more of it is seen, so that the route does not swing between the two ends
    (`shore_flip_m=0`: kept for good; the default takes it afresh at 20 m, the next test)."""
    walls = [(-200.0, 200.0)]  # beyond both edges
    target = (30.0, 70.0)
    fence = (-50.0, 50.0, -60.0, 110.0)
    rp = RoutePlanner(RouteConfig(shore_run_m=20.0, shore_proof=False, shore_flip_m=0.0), fence=fence)

    def assumed():
        return _shadow_east(rp, 10.0)

    _drive_along(rp, walls, target, east=(10.0, 20.0))  # seen from about e = -7 to 37: nearer the west edge
    here = (0.0, 18.0)
    rp._plan(rp._cell(*here), target)
    west = assumed()
    assert west and max(west) < 5.0 and min(west) < -55.0
    assert _east_of(rp, rp._trace(rp._cell(*here))) > 40.0  # so the way is round the east end
    _drive_along(rp, walls, target, east=(20.0, 60.0))  # now seen to about e = 77: nearer the east edge
    assert assumed() == west


def test_a_shore_taken_by_nearness_is_taken_again_when_the_other_end_is_clearly_nearer():
    """`shore_flip_m`: the wall of the test above, first seen nearer the west edge, then seen
    on until the east edge is 18 m nearer than the west one (20 and 29 cells). Kept with
    shore_flip_m=0; with shore_flip_m=10 the east edge is taken instead, and the route turns
    back to go round the west end (in a harbour the wall's far end, seen on and on, was searched
    for until its root was in sight: development world piers-701418). A side seen reaching its
    edge is never re-taken by nearness."""
    walls = [(-200.0, 200.0)]
    target = (30.0, 70.0)
    fence = (-50.0, 50.0, -60.0, 110.0)
    sides = {}
    for flip in (0.0, 10.0):
        rp = RoutePlanner(RouteConfig(shore_run_m=20.0, shore_proof=False, shore_flip_m=flip), fence=fence)
        _drive_along(rp, walls, target, east=(10.0, 20.0))
        first = _shadow_east(rp, 10.0)
        assert first and max(first) < 5.0  # the west shore, by nearness
        _drive_along(rp, walls, target, east=(20.0, 60.0))
        now = _shadow_east(rp, 10.0)
        here = (0.0, 58.0)
        rp._plan(rp._cell(*here), target)
        sides[flip] = (now, rp._trace(rp._cell(*here)), rp)
    kept, path_k, rp_k = sides[0.0]
    assert kept and max(kept) < 5.0 and _east_of(rp_k, path_k) > 75.0  # still looking east
    flipped, path_f, rp_f = sides[10.0]
    assert flipped and min(flipped) > 65.0 and max(flipped) > 100.0  # the east shore now
    assert _west_of(rp_f, path_f) < -7.0  # round the west end
    # a side set by the proof (seen reaching the edge: +-2) stays, however near the other edge
    row_side = rp_f._shore_side[1]  # the wall's grid lines run east-west
    decided = np.flatnonzero(row_side != 0)
    assert decided.size and all(row_side[decided] == 1)
    row_side[decided] = -2  # as if it had been seen reaching the west edge
    rp_f._shore_shadow()
    assert all(row_side[decided] == -2)
    west = _shadow_east(rp_f, 10.0)
    assert west and max(west) < 5.0  # the west shore, whatever nearness says


def _blank_shore_memory(here, target, cfg=SHORE):
    """A planner (the shore option by default) in a 100 m square fence whose grid is fixed at
    `here` and holds no evidence yet (the tests set its memory directly), and its cell lookup."""
    rp = RoutePlanner(cfg, fence=(0.0, 100.0, 0.0, 100.0))
    rp.step(np.zeros(contract.N_SONARS), here[0], here[1], 0.0, target)
    return rp, rp._cell


def test_a_pier_is_taken_to_run_on_to_the_shore_along_its_length_not_across_its_head():
    """Memory as the sonars would leave it: a pier from the south edge, seen from north = 40 to
    its T-head at north = 70 (20 m across), the water beyond the head seen clear. The unseen
    water between the pier and the south edge is taken for the pier; the head, although it too
    runs straight at the west and east edges, is part of an obstacle longer north-south and
    is not taken to reach them."""
    rp, cell = _blank_shore_memory((50.0, 50.0), (90.0, 90.0))
    for n in np.arange(40.0, 71.0, 2.0):
        rp.occ[cell(n, 50.0)] = 5
    for e in np.arange(40.0, 61.0, 2.0):
        rp.occ[cell(70.0, e)] = 5
    for n in np.arange(76.0, 90.0, 2.0):
        for e in np.arange(30.0, 71.0, 2.0):
            rp.free[cell(n, e)] = 5
    rp._shore_shadow()
    assert rp.shadow is not None
    assert all(rp.shadow[cell(n, 50.0)] for n in np.arange(8.0, 38.0, 2.0))  # down to the south edge
    assert not rp.shadow[cell(80.0, 50.0)]  # the head's side was seen clear
    assert not any(rp.shadow[cell(70.0, e)] for e in (10.0, 30.0, 36.0, 64.0, 90.0))  # not across the head


def test_a_pier_seen_reaching_one_shore_is_not_taken_to_reach_the_other():
    """Memory as the sonars would leave it: a pier from the north edge, seen all the way from
    its free end at north = 60 up to the boundary, the boundary's own band seen too. The band
    is cleared of returns (the boundary is not a wall running from the edge), but it is not
    water seen clear either: the pier is known to stand on the north shore, so the unseen water
    between it and the south edge stays free (the way round its free end)."""
    rp, cell = _blank_shore_memory((50.0, 30.0), (20.0, 90.0))
    for n in np.arange(60.0, 100.0, 2.0):
        rp.occ[cell(n, 50.0)] = 5
        for e in np.arange(30.0, 47.0, 2.0):
            rp.free[cell(n, e)] = 5  # the water along its west face, up to the boundary
    for n in (96.0, 98.0):
        rp.free[cell(n, 50.0)] = 1  # the band where it meets the boundary, seen both ways
    rp._shore_shadow()
    assert rp.shadow is None or not any(rp.shadow[cell(n, 50.0)] for n in np.arange(8.0, 56.0, 2.0))
    rp._plan(cell(50.0, 30.0), (20.0, 90.0))
    path = rp._trace(cell(50.0, 30.0))
    assert path and min(rp.origin[0] + (i + 0.5) * rp.cfg.cell_m for i, _ in path) < 56.0  # round the free end


def test_with_shore_proof_walls_are_taken_to_reach_the_shore_only_once_one_was_seen_to():
    """`shore_proof`: a pier seen in its middle, neither end seen, is not taken to reach a shore
    until the sonars have seen some wall stand on one (its returns run on from the band along
    the boundary); from then on the water is taken for a harbour, that pier included."""
    rp, cell = _blank_shore_memory((50.0, 30.0), (90.0, 90.0), RouteConfig(shore_run_m=20.0, shore_proof=True))
    for n in np.arange(40.0, 71.0, 2.0):
        rp.occ[cell(n, 50.0)] = 5  # a pier seen from north = 40 to 70
    rp._shore_shadow()
    assert rp.shadow is None and not rp._shore_proven
    always, cell_a = _blank_shore_memory((50.0, 30.0), (90.0, 90.0))
    always.occ[...] = rp.occ
    always._shore_shadow()
    assert always.shadow is not None and always.shadow.any()  # without the proof: guessed at once
    for n in np.arange(6.0, 41.0, 2.0):
        rp.occ[cell(n, 80.0)] = 5  # a second wall, seen from the south boundary's band on
    rp._shore_shadow()
    assert rp._shore_proven and rp.shadow is not None
    assert rp.shadow[cell(80.0, 50.0)] or rp.shadow[cell(20.0, 50.0)]  # the first pier: one shore now


def test_the_shore_guess_is_kept_through_a_priced_gap_with_shore_narrow():
    """A target in a slip whose one mouth is 8 m wide, between the west boundary and the T-head
    of a pier that stands on the north shore (seen from its free end at north = 40 to 70; a
    second wall seen standing on the south shore proves the harbour). No way keeps the full
    inflation there, and by default the guess is then dropped: the route looks for a way
    over the pier's unseen root, a dead end. With `shore_narrow` the guess is kept where it
    leaves a way through a priced gap, and the route takes the mouth; where it leaves none (the
    mouth never seen clear), it is dropped as before, unless `gap_unseen` prices water never
    seen in a gap too (the guess already takes the pier's unseen root for wall)."""
    paths = {}
    for narrow, mouth_seen, unseen in ((False, True, False), (True, True, False), (True, False, False), (True, False, True)):
        cfg = RouteConfig(shore_run_m=20.0, shore_proof=True, shore_narrow=narrow, gap_unseen=unseen,
                          fence_gap_unseen=False)  # the mouth lies beside the fence: that option would price it
        rp, cell = _blank_shore_memory((55.0, 40.0), (80.0, 10.0), cfg)
        for n in np.arange(40.0, 71.0, 2.0):
            rp.occ[cell(n, 20.0)] = 5  # the pier
        for e in np.arange(8.0, 29.0, 2.0):
            rp.occ[cell(40.0, e)] = 5  # its T-head
        for n in np.arange(6.0, 41.0, 2.0):
            rp.occ[cell(n, 80.0)] = 5  # a wall seen from the south boundary's band on: the proof
        for n in np.arange(24.0, 37.0, 2.0):
            for e in np.arange(2.0, 37.0, 2.0):
                rp.free[cell(n, e)] = 5  # the water south of the head, seen clear
        for n in np.arange(38.0, 51.0, 2.0):
            for e in np.arange(2.0, 7.0, 2.0):
                rp.free[cell(n, e)] = 5 if mouth_seen else 0  # ... and the mouth beside it
        rp.blocked[...] = binary_dilation(rp.occ > rp.free, structure=rp._disk)  # as _mark inflates
        rp._shore_shadow()
        assert rp._shore_proven and rp.shadow[cell(90.0, 20.0)]  # the pier, taken to reach the north shore
        rp._plan(cell(55.0, 40.0), (80.0, 10.0))
        path = rp._trace(cell(55.0, 40.0))
        assert path
        paths[narrow, mouth_seen, unseen] = _path_m(rp, path)
    crossing = lambda path: [n for n, e in path if 18.0 < e < 22.0]
    assert max(crossing(paths[False, True, False])) > 70.0  # over the unseen root
    for through in (paths[True, True, False], paths[True, False, True]):
        assert max(crossing(through)) < 40.0  # under the head, and up through the mouth
        assert min(e for n, e in through if 38.0 < n < 42.0) < 10.0
    # a mouth never seen clear is no priced gap: the guess leaves no way, and is dropped still
    assert max(crossing(paths[True, False, False])) > 70.0


def _slip(cfg, pier_clear=0):
    """A planner holding the memory of a slip between the west boundary and a pier (seen all
    along it, `pier_clear` clear looks per cell) that runs to the north boundary, closed at the
    south by the pier's T-head at north = 30, 8 m short of the boundary; the vehicle at
    (50, 10), the target at (10, 90), beyond the head."""
    rp, cell = _blank_shore_memory((50.0, 10.0), (10.0, 90.0), cfg)
    for n in np.arange(30.0, 100.0, 2.0):
        rp.occ[cell(n, 20.0)], rp.free[cell(n, 20.0)] = 5, pier_clear  # the pier
        for e in np.arange(2.0, 19.0, 2.0):
            if n > 34.0:
                rp.free[cell(n, e)] = 5  # the slip, seen clear
    for e in np.arange(8.0, 31.0, 2.0):
        rp.occ[cell(30.0, e)] = 5  # the T-head
    return rp, cell


def _leaves_by_the_gap(rp, path) -> bool:
    """The route crosses the pier's line only below the head, and passes the head west of it."""
    north = [rp.origin[0] + (i + 0.5) * rp.cfg.cell_m for i, _ in path]
    east = [rp.origin[1] + (j + 0.5) * rp.cfg.cell_m for _, j in path]
    crossing = [n for n, e in zip(north, east) if 18.0 < e < 22.0]
    return bool(crossing) and max(crossing) < 30.0 and min(e for n, e in zip(north, east) if 29.0 < n < 33.0) < 8.0


def test_a_vehicle_cut_off_in_a_slip_takes_a_gap_the_smear_closed():
    """A slip between the west boundary and a pier that runs to the north boundary, closed at the
    south by the pier's T-head, 8 m short of the boundary: the gap's water was never seen
    clear and lies within 4 m of a return, so every inflation shuts it, and the planner had
    no route (the policy then pressed on at the target, against the pier, until time ran out).
    The last resort (`last_inflate_m`) takes the gap."""
    routes = {}
    for last in (0.0, 2.5):
        rp, cell = _slip(RouteConfig(last_inflate_m=last, breach_cost=0.0 if last == 0.0 else 10.0,
                                     fence_gap_unseen=False))  # the mouth is beside the fence: that would price it
        rp._plan(cell(50.0, 10.0), (10.0, 90.0))
        routes[last] = rp._trace(cell(50.0, 10.0))
    assert routes[0.0] is None  # no route: cut off
    path = routes[2.5]
    assert path and _leaves_by_the_gap(rp, path)  # out by the gap, below the head, not through the pier
    rp, cell = _slip(RouteConfig())  # the defaults: the unseen mouth beside the fence is a priced gap
    rp._plan(cell(50.0, 10.0), (10.0, 90.0))
    path = rp._trace(cell(50.0, 10.0))
    assert path and _leaves_by_the_gap(rp, path) and not rp._last_resort


def test_an_unseen_mouth_beside_the_fence_is_priced_with_fence_gap_unseen():
    """A wall at north = 60 from east = 9 to 85 in a 100 m square fence, seen from the south (the
    water south of it seen clear east of 12 m); the vehicle at (40, 10), the target at (80, 10).
    The 9 m mouth between the west fence and the wall's end was never seen: by default it is
    no priced gap (unseen water within 6 m of a return), and the route goes round the far end,
    80 m east; with `fence_gap_unseen` the water beside the fence is priced as if seen clear,
    and the route takes the mouth, mid-way between the fence and the wall's end."""
    where = {}
    for fg in (False, True):
        rp, cell = _blank_shore_memory((40.0, 10.0), (80.0, 10.0), RouteConfig(fence_gap_unseen=fg))
        for e in np.arange(9.0, 86.0, 2.0):
            rp.occ[cell(60.0, e)] = 5
            for n in np.arange(2.0, 57.0, 2.0):
                if e > 12.0:
                    rp.free[cell(n, e)] = 3
        rp._plan(cell(40.0, 10.0), (80.0, 10.0))
        path = _path_m(rp, rp._trace(cell(40.0, 10.0)))
        where[fg] = [e for n, e in path if 58.0 < n < 62.0]
    assert where[False] and min(where[False]) > 85.0  # round the far end
    assert where[True] and all(3.0 <= e <= 6.0 for e in where[True])  # through the mouth, 3 m off each side


def test_the_subgoal_follows_the_route_when_not_even_its_next_point_is_in_clear_sight():
    """The vehicle in the south-east corner of its cell, a return in the cell east of it, the
    route running north-east from its cell: the line to the route's next cell crosses the
    return. The last point in clear sight is then the vehicle's own cell's centre, north-west
    of it, and the subgoal was pushed out that way, off the route; with `subgoal_next` it lies
    towards the next point."""
    bearing = {}
    for nxt in (False, True):
        rp = RoutePlanner(RouteConfig(subgoal_next=nxt))
        rp.step(np.zeros(contract.N_SONARS), 50.0, 50.0, 0.0, (90.0, 90.0))
        c = rp.cfg.cell_m
        i, j = rp._cell(50.0, 50.0)
        pos = (rp.origin[0] + i * c + 0.2, rp.origin[1] + j * c + 1.8)
        rp.occ[i, j + 1] = 3
        g = rp._subgoal([(i, j), (i + 1, j + 1), (i + 2, j + 2), (i + 3, j + 3)], pos[0], pos[1], (90.0, 90.0))
        bearing[nxt] = math.degrees(math.atan2(g[1] - pos[1], g[0] - pos[0]))
    assert bearing[False] < 0.0  # north-west: towards the own cell's centre
    assert 0.0 < bearing[True] < 45.0  # north-east, towards the next cell's centre


def test_a_vehicle_cut_off_beside_a_wall_enters_the_route_in_sight_not_across_the_wall():
    """The slip above, the vehicle 3 m inside the T-head (its cell next to the head's returns,
    which no route crosses). Cells across the head lie within reach and have a way to the
    target: taking the cheapest of them for the way in, the route leapt through the head and
    the plan counted the vehicle as on its way. With `entry_sight` the way in must be in
    straight sight through no return, so the plan finds none at the usual inflations and the
    last resort leaves by the gap."""
    out = {}
    for sight in (False, True):
        rp, cell = _slip(RouteConfig(entry_sight=sight, fence_gap_unseen=False))
        here = cell(33.0, 14.0)
        rp._plan(here, (10.0, 90.0))
        out[sight] = (rp._trace(here), rp._last_resort, rp)
    path, last, rp = out[False]
    assert not last and _path_m(rp, path)[1][0] < 30.0  # its second point is beyond the head
    path, last, rp = out[True]
    assert last and _leaves_by_the_gap(rp, path)
    assert all(n > 30.0 for n, _ in _path_m(rp, path)[:3])  # in at a cell on its own side


def test_the_last_resort_sees_through_a_smear_seen_clear_nearly_as_often_but_not_through_a_wall():
    """The slip above, its T-head seen from afar: the arcs of its returns smear on across the
    gap to 4 m from the boundary, where clear looks were nearly as many (5 returns, 4 clear); the
    pier's face was seen clear now and then at a slant (5 returns, 2 clear), and has a 4 m hole
    where glancing cones outweighed its returns (4 to 5). Taking every cell an arc covered for
    wall (`last_wall_ratio=0`) shuts the gap; with the default, the route leaves by the gap, not
    through the pier or its hole, and the policy flies it seeing its ranges as near the target
    (`last_bias`), so it does not hold off from the gap's walls. Once a plan finds a way
    without the last resort, the ranges are as measured again."""
    routes = {}
    for ratio in (0.0, 1.5):
        rp, cell = _slip(RouteConfig(last_wall_ratio=ratio, breach_cost=0.0, fence_gap_unseen=False), pier_clear=2)
        for n in (50.0, 52.0):
            rp.occ[cell(n, 20.0)], rp.free[cell(n, 20.0)] = 4, 5  # a hole in the pier's face
        for e in (4.0, 6.0):
            rp.occ[cell(30.0, e)], rp.free[cell(30.0, e)] = 5, 4  # its smear across the gap
        rp._plan(cell(50.0, 10.0), (10.0, 90.0))
        routes[ratio] = rp._trace(cell(50.0, 10.0))
        rp._path = routes[ratio]
        sonar = np.full(contract.N_SONARS, 10.0)
        seen = rp.policy_sonar(sonar, 50.0, 10.0, (10.0, 90.0))
        assert np.allclose(seen, sonar + rp.cfg.approach_bias_m) == (routes[ratio] is not None)
    assert routes[0.0] is None  # every inflation, and the first last resort, shut the gap
    path = routes[1.5]
    assert path and _leaves_by_the_gap(rp, path)  # out by the gap, below the head: not by the hole
    for e in np.arange(0.0, 31.0, 2.0):
        rp.occ[cell(30.0, e)], rp.free[cell(30.0, e)] = 0, 5  # now the head is gone, seen clear
    rp._plan(cell(50.0, 10.0), (10.0, 90.0))
    rp._path = rp._trace(cell(50.0, 10.0))
    assert rp._path and not rp._last_resort  # a way at the full inflation
    assert np.allclose(rp.policy_sonar(sonar, 50.0, 10.0, (10.0, 90.0)), sonar)


def test_route_settings_from_the_command_line_are_typed_and_checked(tmp_path, capsys):
    from mapless.cli import main
    from mapless.controller.routing import parse_settings

    assert parse_settings(["shore_run_m=20", "replan_steps=5", "unstick_abeam=false"]) == {
        "shore_run_m": 20.0, "replan_steps": 5, "unstick_abeam": False}
    for bad, says in (("shore_run_m", "NAME=VALUE"), ("shore=3", "unknown route parameter 'shore'"),
                      ("replan_steps=2.5", "takes a int"), ("shore_run_m=nan", "takes a float"),
                      ("unstick_abeam=maybe", "boolean"),
                      ("last_wall_ratio=-1", "--route-set: route parameter last_wall_ratio must be a number >= 0")):
        with pytest.raises(ValueError, match=says):
            parse_settings([bad])
    # mapless eval: passed to the planner and shown in the JSON, refused without --route or when unknown
    out = tmp_path / "r.json"
    argv = ["eval", "--scenario", "single-target", "--episodes", "1", "--no-progress", "--workers", "1", "--no-optimum"]
    assert main(argv + ["--route", "--route-set", "shore_run_m=20", "--json", str(out)]) == 0
    capsys.readouterr()
    assert main(argv + ["--route-set", "shore_run_m=20"]) == 2
    assert "--route-set shore_run_m=20: only with --route" in capsys.readouterr().err
    assert main(argv + ["--route", "--route-set", "shore=1"]) == 2
    assert "unknown route parameter 'shore'" in capsys.readouterr().err
    # the suite's routed columns carry the overrides
    from mapless.evaluation.suite import resolve_controllers

    cols = resolve_controllers([], "none", route={"shore_run_m": 20.0})
    assert [c.name for c in cols] == ["default", "default+route"]
    assert cols[1].spec_kwargs()["route"] == {"shore_run_m": 20.0} and cols[1].info["route"]["shore_run_m"] == 20.0
    assert cols[0].spec_kwargs()["route"] is None


def test_the_controller_takes_route_settings_and_refuses_bad_ones():
    import subprocess
    import sys

    import argparse

    from mapless.controller.cli import add_controller_arguments, config_from_args

    p = argparse.ArgumentParser()
    add_controller_arguments(p)
    cfg = config_from_args(p.parse_args(["--connect", "udpin:127.0.0.1:1", "--tlog", "none",
                                         "--route-set", "shore_run_m=20", "--route-set", "inflate_m=5"]))
    assert cfg.route_set == {"shore_run_m": 20.0, "inflate_m": 5.0}
    r = subprocess.run([sys.executable, "-m", "mapless.cli", "controller", "--connect", "udpin:127.0.0.1:1",
                        "--route-set", "inflate_m=big", "--tlog", "none"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--route-set inflate_m=big: inflate_m takes a float" in r.stderr
    assert "Traceback" not in r.stderr
