"""The route planner's two fallbacks (controller/routing.py): the breach (no route on what the
sonars have seen: one through the weakest returns) and the tracker (the policy makes no
progress along the route: a slow pure-pursuit flies it for a while)."""
import math

import numpy as np
import pytest

from mapless.controller import contract
from mapless.controller.routing import RouteConfig, RoutePlanner

FREE = np.full(contract.N_SONARS, contract.SONAR_RANGE_M)


def _shut_in(cfg, smear=3, wall=20):
    """A planner in a 100 m square fence holding the memory of a slip between the west boundary
    and a pier along east = 20 from north = 30 to the north boundary, whose T-head (north = 30,
    east 8-30) and the head's smear on across the gap to the boundary (`smear` returns a cell,
    never seen clear) shut the vehicle at (50, 10) in; the pier and head hold `wall` returns a
    cell. The target (10, 90) lies beyond."""
    rp = RoutePlanner(cfg, fence=(0.0, 100.0, 0.0, 100.0))
    rp.step(np.zeros(contract.N_SONARS), 50.0, 10.0, 0.0, (10.0, 90.0))
    cell = rp._cell
    for n in np.arange(30.0, 100.0, 2.0):
        rp.occ[cell(n, 20.0)] = wall
        for e in np.arange(2.0, 19.0, 2.0):
            if n > 34.0:
                rp.free[cell(n, e)] = 5  # the slip, seen clear
    for e in np.arange(0.0, 31.0, 2.0):
        rp.occ[cell(30.0, e)] = wall if e >= 8.0 else smear
    return rp, cell


def _route(rp, cell):
    rp._plan(cell(50.0, 10.0), (10.0, 90.0))
    return rp._trace(cell(50.0, 10.0))


def _crossings(rp, path, lo, hi, axis):
    """Where the route crosses the band lo < coordinate `axis` < hi (the other coordinate; cell
    centres lie on odd metres here)."""
    pts = [(rp.origin[0] + (i + 0.5) * rp.cfg.cell_m, rp.origin[1] + (j + 0.5) * rp.cfg.cell_m) for i, j in path]
    return [p[1 - axis] for p in pts if lo < p[axis] < hi]


def test_a_vehicle_the_memory_shuts_in_is_routed_through_the_weakest_returns():
    """Every inflation and the last resort leave no way (the smear's cells were never seen
    clear). The breach plans through the smear across the gap, the weakest returns, not through
    the pier or its head, and the policy flies it seeing its ranges as near the target."""
    off, cell = _shut_in(RouteConfig(breach_cost=0.0, last_wall_ratio=0.0))
    assert _route(off, cell) is None  # shut in: no route
    rp, cell = _shut_in(RouteConfig(last_wall_ratio=0.0))
    path = _route(rp, cell)
    assert path and rp.breaches == 1 and rp._last_resort
    across_head = _crossings(rp, path, 30.0, 32.0, 0)
    assert across_head and max(across_head) < 8.0  # through the smear, west of the head's end
    assert not [n for n in _crossings(rp, path, 20.0, 22.0, 1) if n > 32.0]  # never through the pier
    rp._path = path
    sonar = np.full(contract.N_SONARS, 10.0)
    assert np.allclose(rp.policy_sonar(sonar, 50.0, 10.0, (10.0, 90.0)), sonar + rp.cfg.approach_bias_m)
    rp.using_route = True
    assert rp._track_aim(50.0, 10.0) is None  # the tracker never flies a breach: the policy looks


def test_a_breach_prefers_the_weaker_of_two_walls():
    """With the smear as strong as the head (a wall the sonars confirmed), the breach is no
    cheaper there than anywhere on the pier; the weaker part of the pier then wins."""
    rp, cell = _shut_in(RouteConfig(last_wall_ratio=0.0), smear=20)
    for n in (60.0, 62.0):
        rp.occ[cell(n, 20.0)] = 2  # a weak stretch of the pier's face
    path = _route(rp, cell)
    assert path
    through_pier = _crossings(rp, path, 20.0, 22.0, 1)
    assert through_pier and all(58.0 < n < 64.0 for n in through_pier)


NARROW = FREE.copy()
NARROW[0] = NARROW[-1] = 5.0  # walls 5 m to port and starboard: a channel


def _hold(rp, ticks, target, pos=(0.0, 0.0), psi=0.0, sonar=NARROW):
    for _ in range(ticks):
        rp.step(sonar, pos[0], pos[1], psi, target)


def test_the_tracker_is_on_by_default_and_0_turns_it_off():
    on, off = RoutePlanner(), RoutePlanner(RouteConfig(track_after_ticks=0))
    for rp in (on, off):
        _hold(rp, 200, (100.0, 0.0))  # no headway in a channel
    assert on.tracks > 0
    assert off.tracks == 0 and not off.tracking


def test_the_tracker_takes_over_from_a_policy_that_makes_no_progress():
    cfg = RouteConfig(track_after_ticks=20, track_min_ticks=10, track_ticks=50, stall_ticks=0)
    target = (100.0, 0.0)  # in clear sight, dead ahead
    open_water = RoutePlanner(cfg)
    _hold(open_water, 3 * cfg.track_after_ticks, target, sonar=FREE)
    assert open_water.tracks == 0  # no headway in open water: turning round, faster without the tracker
    rp = RoutePlanner(cfg)
    _hold(rp, cfg.track_after_ticks - 1, target)  # in a channel
    assert not rp.tracking
    policy = np.array([-0.2, 0.7])
    assert np.array_equal(rp.command(policy, 0.0, 0.0, 0.0, 0.0), rp.guard(policy, 0.0, 0.0, 0.0, 0.0))
    _hold(rp, 1, target)  # the whole window without progress
    assert rp.tracking and rp.tracks == 1
    surge, yaw = rp.command(policy, 0.0, 0.0, 0.0, 0.0)
    assert surge == pytest.approx(cfg.track_surge) and yaw == pytest.approx(0.0)  # straight at it
    _hold(rp, cfg.track_min_ticks - 1, target)
    assert rp.tracking
    _hold(rp, 1, target)  # track_min_ticks later, and it makes no headway either: the policy again
    assert not rp.tracking and np.array_equal(rp.command(policy, 0.0, 0.0, 0.0, 0.0), rp.guard(policy, 0.0, 0.0, 0.0, 0.0))
    assert rp.tracked_ticks == cfg.track_min_ticks


def test_a_policy_on_its_way_is_never_tracked():
    rp = RoutePlanner(RouteConfig(track_after_ticks=20))
    for k in range(100):
        rp.step(NARROW, 1.0 * k, 0.0, 0.0, (200.0, 0.0))  # a metre a tick towards the target, in a channel
    assert rp.tracks == 0 and not rp.tracking


def test_the_tracker_turns_on_the_spot_slows_near_a_return_and_hands_back():
    cfg = RouteConfig(track_after_ticks=10, stall_ticks=0)
    rp = RoutePlanner(cfg)
    _hold(rp, cfg.track_after_ticks, (0.0, 100.0))  # abeam to starboard
    assert rp.tracking
    surge, yaw = rp.command(np.zeros(2), 0.0, 0.0, 0.0, 0.0)
    assert surge == 0.0 and yaw == pytest.approx(1.0)  # 90 deg off: turn on the spot, to starboard
    near = NARROW.copy()
    near[4] = 0.5 * (cfg.track_stop_m + cfg.track_slow_m)  # ahead, half way from the stop to the slow range
    rp.step(near, 0.0, 0.0, math.radians(90.0), (0.0, 100.0))  # now facing the target
    surge, yaw = rp.command(np.zeros(2), 0.0, 0.0, math.radians(90.0), 0.0)
    assert surge == pytest.approx(0.5 * cfg.track_surge) and yaw == pytest.approx(0.0)
    blocked = NARROW.copy()
    blocked[4] = cfg.track_stop_m - 0.5  # a return close ahead that the memory did not hold
    rp.step(blocked, 0.0, 0.0, math.radians(90.0), (0.0, 100.0))
    policy = np.array([0.4, -1.0])
    assert not rp.tracking and np.array_equal(rp.command(policy, 0.0, 0.0, math.radians(90.0), 0.0), policy)
    again = RoutePlanner(cfg)
    _hold(again, cfg.track_after_ticks, (0.0, 100.0))
    assert again.tracking
    again.step(NARROW, 0.0, 0.0, 0.0, (50.0, 50.0))  # the next target: the policy flies
    assert not again.tracking


def test_a_goal_astern_is_turned_to_through_the_side_with_more_room():
    cfg = RouteConfig(track_after_ticks=10, stall_ticks=0)
    for port, starboard, side in ((5.0, 20.0, 1.0), (20.0, 5.0, -1.0)):
        sonar = np.where(np.asarray(contract.SONAR_BEARING_DEG) < 0, port, starboard)
        rp = RoutePlanner(cfg)
        target = (-100.0, 1.0)  # astern, a little to starboard: the short turn is to starboard
        _hold(rp, cfg.track_after_ticks, target, sonar=sonar)
        assert rp.tracking
        surge, yaw = rp.command(np.zeros(2), 0.0, 0.0, 0.0, 0.0)
        assert surge == 0.0 and yaw == pytest.approx(side)
        # the side is kept through the turn, while the room swings round
        rp.step(sonar[::-1], 0.0, 0.0, math.radians(20.0 * side), target)  # 20 deg into the turn
        assert rp.command(np.zeros(2), 0.0, 0.0, math.radians(20.0 * side), 0.0)[1] == pytest.approx(side)


def test_the_tracker_flies_on_in_narrow_water_and_near_the_target_while_it_gets_on():
    """After track_min_ticks the tracker keeps the vehicle, up to track_ticks, while a sonar reads
    under track_narrow_m or the target is nearer than track_near_m, and it makes headway; in open
    water far from the target, or making no headway, it hands back. (Each case takes over in
    a channel or near the target: it never does in open water.)"""
    cfg = RouteConfig(track_after_ticks=10, track_min_ticks=10, track_ticks=30, stall_ticks=0)
    flown = {}
    for name, sonar, speed, target in (("open", FREE, 0.5, (200.0, 0.0)), ("narrow", NARROW, 0.5, (200.0, 0.0)),
                                       ("stuck", NARROW, 0.0, (200.0, 0.0)), ("near", FREE, 0.2, (12.0, 0.0)),
                                       ("near, stuck", FREE, 0.0, (12.0, 0.0))):
        rp = RoutePlanner(cfg)
        _hold(rp, cfg.track_after_ticks, target)
        assert rp.tracking, name
        k = 0
        while rp.tracking and k < 100:
            k += 1
            rp.step(sonar, speed * k, 0.0, 0.0, target)
        flown[name] = rp.tracked_ticks
    assert flown == {"open": cfg.track_min_ticks, "narrow": cfg.track_ticks, "stuck": cfg.track_min_ticks,
                     "near": cfg.track_ticks, "near, stuck": cfg.track_min_ticks}


def test_a_target_in_a_corner_is_reached_with_the_tracker():
    """A target 6 m from two boundary walls: the wall-shy policy circles off it (in some of these
    episodes until the time runs out); after track_after_ticks without progress the tracker
    flies the vehicle in."""
    from mapless.controller.policy import DEFAULT_POLICY
    from mapless.evaluation.runner import EvalSpec, episode_setups, run_block
    from test_routing import _world

    scn = _world([], start=(60.0, 70.0, 90.0), target=(6.0, 134.0), max_steps=400)
    from mapless.evaluation.metrics import summarize

    on = 40  # the default (docs/routing.md step 13); 0 turns the tracker off
    outcomes, results = {}, {}
    for after in (0, on):
        spec = EvalSpec(scn, policy=str(DEFAULT_POLICY), route={"track_after_ticks": after}, episodes=4, seed=0,
                        optimum=False)
        results[after] = run_block(spec, episode_setups(spec))
        outcomes[after] = [r.outcome for r in results[after]]
    assert outcomes[on] == ["success"] * 4
    assert outcomes[0].count("success") < 4, "the policy alone now reaches the corner: pick a harder one"
    # mapless eval counts the tracker's steps when it is on (None when off), some in every episode it rescued
    assert all(r.tracked_steps is None for r in results[0]) and "tracked_step_share" not in summarize(results[0])
    rescued = [r for r, before in zip(results[on], outcomes[0]) if before != "success"]
    assert rescued and all(0 < r.tracked_steps < r.steps for r in rescued)
    s = summarize(results[on])
    assert s["tracked_step_share"] == pytest.approx(sum(r.tracked_steps for r in results[on]) / sum(r.steps for r in results[on]))
    assert s["tracked_episodes"] >= len(rescued)
    spec = EvalSpec(scn, policy=str(DEFAULT_POLICY), episodes=1, seed=0, optimum=False)
    alone = run_block(spec, episode_setups(spec))
    assert alone[0].tracked_steps is None and "tracked_step_share" not in summarize(alone)


def test_no_spell_is_counted_when_there_is_no_route_to_fly():
    """Shut in (above), with the breach and without it: no headway in confined water, but
    nothing for the tracker to fly (a breach is for the sonars; no route is none), so no spell
    starts, none is counted and the policy keeps the vehicle."""
    for cost in (10.0, 0.0):
        rp, cell = _shut_in(RouteConfig(last_wall_ratio=0.0, breach_cost=cost, track_after_ticks=5, track_near_m=1e4))
        for _ in range(20):
            rp.step(np.zeros(contract.N_SONARS), 50.0, 10.0, 0.0, (10.0, 90.0))
        assert rp.using_route and (rp.breaches > 0) == (cost > 0)
        assert rp.tracks == 0 and rp.tracked_ticks == 0 and not rp.tracking


def test_the_controller_reports_the_tracker(tmp_path):
    """Onboard, with the tracker turned on: the ground station's `route` value reads 2 while it
    flies, and the run's JSON summary counts its spells and ticks."""
    from types import SimpleNamespace

    from mapless.controller.runtime import Controller as Onboard, ControllerConfig

    mission = tmp_path / "m.json"
    mission.write_text('{"targets": [[100, 0]]}')
    on = Onboard(ControllerConfig(connect="udpin:127.0.0.1:0", mission=str(mission),
                                  route_set={"track_after_ticks": 10, "stall_ticks": 0}))
    sent = {}
    on.gcs = SimpleNamespace(mav=SimpleNamespace(named_value_float_send=lambda ms, name, value: sent.update({name: value})))
    on._send_status()
    assert sent[b"route"] == 0.0  # flying at the target
    _hold(on.router, 10, (100.0, 0.0))
    assert on.router.tracking
    on._send_status()
    assert sent[b"route"] == 2.0
    route = on.summary(1.0)["route"]
    assert route["tracks"] == 1 and route["tracked_ticks"] == 1
