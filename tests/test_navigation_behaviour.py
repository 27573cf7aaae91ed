"""controller/navigation/behaviour.py and the stack: the state machine's transitions, and the
UNREACHABLE verdict on a sealed target and on a target outside the fence."""
import math

import numpy as np
import pytest

from mapless.controller.contract import CONTROL_PERIOD_S, SONAR_RANGE_M
from mapless.controller.navigation.behaviour import Behaviour, NavState
from mapless.controller.navigation.config import BehaviourConfig, NavigationConfig
from mapless.controller.navigation.stack import NavigationBackend, NavigationStack, inside_turning_circle

DT = CONTROL_PERIOD_S
CFG = BehaviourConfig(stall_s=10.0, verdict_s=20.0)


def run(beh, ticks, t0=0.0, target=(1.0, 1.0), **kw):
    args = dict(outside_fence=False, cost_to_go=100.0, headway_m=0.0, new_cells=5, detour_m=math.inf)
    args.update(kw)
    states = []
    for k in range(ticks):
        t = t0 + k * DT
        a = {key: (v(t) if callable(v) else v) for key, v in args.items()}
        states.append(beh.step(t, target, **a))
    return states


def test_line_of_sight_chooses_between_policy_and_route():
    beh = Behaviour(CFG)
    assert run(beh, 1, headway_m=0.5, detour_m=0.0) == [NavState.FOLLOW_POLICY]
    assert run(beh, 1, t0=DT, headway_m=0.5) == [NavState.FOLLOW_ROUTE]
    assert run(beh, 1, t0=2 * DT, headway_m=0.5, detour_m=0.0) == [NavState.FOLLOW_POLICY]
    assert [(t.old, t.new) for t in beh.log] == [(NavState.FOLLOW_POLICY, NavState.FOLLOW_ROUTE),
                                                (NavState.FOLLOW_ROUTE, NavState.FOLLOW_POLICY)]
    assert beh.log[0].reason == "route round an obstacle"
    assert len(beh.log[0].statustext()) <= 50


def test_no_progress_recovers_for_stall_s_then_follows_again():
    beh = Behaviour(CFG)
    states = run(beh, int(35 / DT))  # cost-to-go stuck at 100: no progress
    t_recover = states.index(NavState.RECOVER) * DT
    assert t_recover == 10.0
    back = states.index(NavState.FOLLOW_ROUTE, states.index(NavState.RECOVER)) * DT
    assert back == 20.0  # RECOVER lasts stall_s
    assert states[int(30 / DT)] == NavState.RECOVER  # and comes again after a whole window
    assert beh.stalled


def test_headway_is_progress_and_hovering_is_not():
    beh = Behaviour(CFG)
    # a metre a second along the route (a dead end found on the way costs no credit: headway is
    # measured on the map as it is now)
    assert NavState.RECOVER not in run(beh, int(30 / DT), headway_m=0.5)
    # hovering: as much lost as gained, the cost-to-go moving up and down with the map
    beh = Behaviour(CFG)
    sway = lambda t: 0.8 if int(t / DT) % 2 else -0.8  # noqa: E731
    states = run(beh, int(15 / DT), headway_m=sway, cost_to_go=lambda t: 100.0 + 10 * math.sin(t))
    assert states.index(NavState.RECOVER) * DT == 10.0


def test_recover_goes_on_while_it_gets_on_up_to_a_lookahead():
    beh = Behaviour(CFG, handback_m=12.0)
    head = lambda t: 0.0 if t < 10.0 else 0.25  # noqa: E731  (RECOVER at 10 s, then half a metre a second)
    states = run(beh, int(60 / DT), headway_m=head)
    start = states.index(NavState.RECOVER)
    end = states.index(NavState.FOLLOW_ROUTE, start)
    assert start * DT == 10.0
    assert (end - start) * DT > 10.0  # longer than stall_s: it got on
    assert (end - start) * DT == pytest.approx(24.0, abs=1.0)  # 12 m at 0.5 m/s, then the policy


def test_recover_flies_on_to_a_target_within_the_lookahead():
    head = lambda t: 0.0 if t < 10.0 else 0.25  # noqa: E731  (RECOVER at 10 s, then half a metre a second)
    far = run(Behaviour(CFG, handback_m=12.0), int(60 / DT), headway_m=head, distance_m=30.0)
    near = run(Behaviour(CFG, handback_m=12.0), int(60 / DT), headway_m=head, distance_m=8.0)
    assert far.index(NavState.FOLLOW_ROUTE, far.index(NavState.RECOVER)) * DT == pytest.approx(34.0, abs=1.0)
    # the policy flies past a target that near: the recovery holds the approach while it gets on
    assert set(near[far.index(NavState.RECOVER):]) == {NavState.RECOVER}


def test_ticks_of_an_unsettled_search_stop_the_stall_clock():
    beh = Behaviour(CFG)
    states = run(beh, int(8 / DT))
    for _ in range(int(5 / DT)):  # the search went on for 5 s: the vehicle kept the last goal
        beh.hold(DT)
    states += run(beh, int(10 / DT), t0=13.0)
    assert NavState.RECOVER not in states[: int(8 / DT)]
    assert 13.0 + (states[int(8 / DT):].index(NavState.RECOVER)) * DT == 15.0  # 10 s of stall_s, 5 s later


def test_cut_off_recovers_then_is_unreachable_after_verdict_s_until_a_new_target():
    beh = Behaviour(CFG)
    states = run(beh, int(25 / DT), cost_to_go=math.inf)
    assert states[0] == NavState.RECOVER and beh.log[-1].new == NavState.UNREACHABLE
    assert states.index(NavState.UNREACHABLE) * DT == 20.0
    assert beh.log[-1].reason == "cut off for 20 s"
    # the verdict holds for this target even if a way seems to open
    assert run(beh, 1, t0=30.0, cost_to_go=50.0, headway_m=1.0, detour_m=0.0) == [NavState.UNREACHABLE]
    # a new target starts afresh
    assert run(beh, 1, t0=31.0, target=(5.0, 5.0), detour_m=0.0) == [NavState.FOLLOW_POLICY]
    assert beh.log[-1].reason == "target in line of sight" or beh.log[-1].reason == "new target"


def test_a_way_that_opens_before_verdict_s_is_followed():
    beh = Behaviour(CFG)
    cost = lambda t: math.inf if t < 15.0 else 100.0 - t  # noqa: E731
    states = run(beh, int(40 / DT), cost_to_go=cost, headway_m=lambda t: 0.0 if t < 15.0 else 0.5)
    assert NavState.UNREACHABLE not in states and states[-1] == NavState.FOLLOW_ROUTE


def test_nothing_explored_and_no_progress_for_verdict_s_is_unreachable():
    beh = Behaviour(CFG)
    states = run(beh, int(30 / DT), new_cells=0)
    assert states.index(NavState.UNREACHABLE) * DT == 20.0
    assert "explored" in beh.log[-1].reason
    # exploring keeps it going
    beh = Behaviour(CFG)
    assert NavState.UNREACHABLE not in run(beh, int(70 / DT), new_cells=3)


def test_the_stack_says_unreachable_for_a_target_outside_the_fence():
    stack = NavigationStack(1, fence=(0.0, 100.0, 0.0, 100.0))
    goal = stack.look([0], [np.full(10, SONAR_RANGE_M)], [50.0], [50.0], [0.0], [[150.0, 50.0]])
    assert stack.states[0] == NavState.UNREACHABLE
    assert stack.behaviours[0].log[-1].reason == "target outside the fence"
    assert np.allclose(goal[0], [150.0, 50.0])  # the controller decides what to do with the target


def sealed_stack(cfg=None):
    """A stack whose grid holds a closed ring of wall round the target at (80, 80), more than a
    sonar range from the vehicle (so that its looks cannot take it back)."""
    stack = NavigationStack(1, cfg, fence=(0.0, 100.0, 0.0, 100.0))
    g = stack.grids
    c = g.cfg.cell_m
    cn, ce = g.origin[0, 0] + (np.arange(g.shape[0]) + 0.5) * c, g.origin[0, 1] + (np.arange(g.shape[1]) + 0.5) * c
    d = np.hypot(cn[:, None] - 80.0, ce[None, :] - 80.0)
    ring = (d > 6.0) & (d < 9.0)
    g.logodds[0][ring] = g.l_max
    g.seen[0][ring] = True
    stack.costs.reset(0, stack.fence)
    return stack


def test_a_sealed_target_is_unreachable_within_verdict_s():
    stack = sealed_stack()
    confirm = stack.cfg.behaviour.verdict_s
    assert confirm <= 300.0  # the bound: within 5 minutes of simulated time
    scan = np.full(10, SONAR_RANGE_M)
    for k in range(int(300 / DT)):
        stack.look([0], [scan], [20.0], [20.0 + 0.01 * k], [0.0], [[80.0, 80.0]])
        if stack.states[0] == NavState.UNREACHABLE:
            break
    assert stack.states[0] == NavState.UNREACHABLE
    t = stack.ticks[0] * DT
    assert confirm <= t <= confirm + DT
    assert stack.behaviours[0].log[0].new == NavState.RECOVER


def test_the_same_target_unsealed_is_reached_by_a_route():
    stack = sealed_stack()
    g = stack.grids
    # open a gap in the ring on its west side
    i, j = g.cell_of([0], [80.0], [72.5])
    g.logodds[0, int(i[0]) - 1 : int(i[0]) + 2, int(j[0]) - 1 : int(j[0]) + 1] = -g.l_max
    stack.costs.reset(0, stack.fence)
    scan = np.full(10, SONAR_RANGE_M)
    for k in range(int(60 / DT)):
        stack.look([0], [scan], [20.0], [20.0], [0.0], [[80.0, 80.0]])
    assert stack.states[0] != NavState.UNREACHABLE


def test_the_backend_reports_state_and_transitions_and_keeps_the_sonar():
    nav = NavigationBackend(fence=(0.0, 100.0, 0.0, 100.0))
    scan = np.linspace(5.0, 20.0, 10)
    goal, ranges = nav.look(scan, 50.0, 50.0, 0.0, (60.0, 50.0))
    assert np.array_equal(ranges, scan)  # the policy's sonar inputs are not altered
    assert nav.state in (NavState.FOLLOW_POLICY, NavState.FOLLOW_ROUTE)
    summary = nav.summary()
    assert set(summary) >= {"state", "ticks", "transitions", "safety_ticks"}
    nav.fence = (0.0, 200.0, 0.0, 200.0)
    nav.reset()
    assert nav.stack.grids.shape == (102, 102)


def test_a_target_sealed_inside_walls_is_unreachable_within_five_minutes_on_the_plant():
    """Flown on the plant through `mapless eval`'s runner: a target inside a closed square of walls
    gets the verdict within 5 minutes of simulated time (issue 22), after the vehicle has looked."""
    import dataclasses

    from mapless.controller.policy import DEFAULT_POLICY
    from mapless.evaluation.runner import EvalSpec, episode_setups, run_block
    from mapless.plant.scenario import Obstacle, load_scenario

    base = load_scenario("single-target")
    ring = tuple(Obstacle("box", c, s, 0.0) for c, s in (
        ((101.0, 180.0), (2.0, 24.0)), ((79.0, 180.0), (2.0, 24.0)), ((90.0, 169.0), (24.0, 2.0)), ((90.0, 191.0), (24.0, 2.0))))
    # the file's check refuses a sealed target; built here on purpose
    scn = dataclasses.replace(base, obstacles=ring, target_points=((90.0, 180.0),), start_north=120.0, start_east=260.0)
    spec = EvalSpec(scn, policy=str(DEFAULT_POLICY), episodes=1, seed=0, route={}, navigation="stack", optimum=False)
    result = run_block(spec, episode_setups(spec))[0]
    assert result.outcome == "timeout"
    verdicts = [t for t in result.navigation["transitions"] if t["to"] == "UNREACHABLE"]
    assert verdicts and verdicts[0]["t_s"] <= 300.0
    assert verdicts[0]["t_s"] >= 60.0  # it looked first: at least verdict_s cut off
    assert result.navigation["state"] == "UNREACHABLE"


def test_the_policy_keeps_the_target_until_the_straight_way_costs_a_lookahead_more():
    beh = Behaviour(CFG, handback_m=12.0)
    # beside a wall the straight segment and the route trade places by a few metres each tick
    sway = lambda t: 3.0 if int(t / DT) % 2 else -1.0  # noqa: E731
    states = run(beh, int(20 / DT), headway_m=0.5, detour_m=sway)
    assert set(states) == {NavState.FOLLOW_POLICY} and beh.log == []
    # a wall across the straight way: the route takes over, and holds until the target is in sight
    states = run(beh, int(10 / DT), t0=20.0, headway_m=0.5, detour_m=lambda t: 12.5 if t < 25.0 else 3.0)
    assert set(states) == {NavState.FOLLOW_ROUTE}
    assert [(t.old, t.new) for t in beh.log] == [(NavState.FOLLOW_POLICY, NavState.FOLLOW_ROUTE)]
    assert run(beh, 1, t0=30.0, headway_m=0.5, detour_m=0.0) == [NavState.FOLLOW_POLICY]


def wall_sonar(north, east, psi, wall_north, east0, east1):
    """The ten ranges of the sonar cones to the straight wall north = wall_north, east0..east1."""
    from mapless.controller.contract import SONAR_BEARING_DEG, SONAR_CONE_DEG

    pts_e = np.arange(east0, east1, 0.05)
    dn, de = wall_north - north, pts_e - east
    r = np.hypot(dn, de)
    bearing = np.degrees(np.arctan2(de, dn) - psi)
    bearing = (bearing + 180.0) % 360.0 - 180.0
    out = np.full(10, SONAR_RANGE_M)
    for k, b in enumerate(SONAR_BEARING_DEG):
        inside = np.abs(bearing - b) <= SONAR_CONE_DEG / 2.0
        if inside.any():
            out[k] = min(SONAR_RANGE_M, float(r[inside].min()))
    return out


def flown_along_a_wall(handback_m: float) -> list:
    """A scripted wall follow: 8 m off a straight wall (north = 10 m, east -10..120 m), along it
    at 1 m/s, towards a target beyond its end and 18 m off it; the machine's transitions."""
    stack = NavigationStack(1, fence=(-60.0, 60.0, -20.0, 200.0))
    stack.behaviours[0].handback_m = handback_m
    north, psi = 2.0, math.pi / 2  # heading east, the wall to port
    for k in range(int(110 / DT)):
        east = 1.0 * k * DT
        scan = wall_sonar(north, east, psi, 10.0, -10.0, 120.0) + 0.1 * np.sin(1.7 * k)  # a little range noise
        stack.look([0], [np.minimum(scan, SONAR_RANGE_M)], [north], [east], [psi], [(-8.0, 130.0)])
    return [t for t in stack.behaviours[0].log if {t.old, t.new} == {NavState.FOLLOW_POLICY, NavState.FOLLOW_ROUTE}]


def test_no_flapping_between_policy_and_route_along_a_wall():
    """Line of sight and route trade places as the wall comes into view: with the hand-over's
    hysteresis (a lookahead: the default) the machine hands over twice, without it (0 m) it
    switches back and forth."""
    assert len(flown_along_a_wall(NavigationConfig().planner.lookahead_m)) <= 2
    assert len(flown_along_a_wall(0.0)) >= 4  # the same flight without hysteresis flaps


def test_the_backends_counts_outlive_a_failsafe_reset_but_an_episodes_do_not():
    # a reverse command onto unseen water astern is held by the reverse guard: one act per tick
    nav = NavigationBackend(fence=(0.0, 100.0, 0.0, 100.0))
    scan = np.full(10, float(SONAR_RANGE_M))
    for _ in range(3):
        nav.look(scan, 50.0, 50.0, 0.0, (60.0, 50.0))
        nav.command(np.array([-1.0, 0.0]), 50.0, 50.0, 0.0, 0.0)
    assert nav.summary()["safety_ticks"] == 3
    nav.reset()  # the controller's failsafe forgets the grid
    nav.look(scan, 50.0, 50.0, 0.0, (60.0, 50.0))
    nav.command(np.array([-1.0, 0.0]), 50.0, 50.0, 0.0, 0.0)
    mission, episode = nav.summary(), nav.summary(since_reset=True)
    assert mission["safety_ticks"] == 4 and episode["safety_ticks"] == 1
    assert sum(mission["ticks"].values()) == 4 and sum(episode["ticks"].values()) == 1
    assert len(mission["transitions"]) >= len(episode["transitions"])
    assert mission["state"] == episode["state"] == nav.state.name


def test_the_turning_circle_grows_with_speed():
    # at 2 m/s the full yaw rate (0.18 rad/s) turns on a circle of 11 m: a target 5 m ahead and
    # 5 m abeam lies inside it, on either side; at 0.5 m/s (2.8 m) it does not
    for abeam in (5.0, -5.0):
        assert inside_turning_circle((55.0, 50.0 + abeam), 50.0, 50.0, 0.0, 2.0)
        assert not inside_turning_circle((55.0, 50.0 + abeam), 50.0, 50.0, 0.0, 0.5)
    assert not inside_turning_circle((80.0, 50.0), 50.0, 50.0, 0.0, 2.0)  # dead ahead
    assert not inside_turning_circle((50.0, 55.0), 50.0, 50.0, 0.0, 0.0)  # stopped: it turns on the spot


def test_the_stack_flies_the_final_approach_to_a_target_inside_the_turning_circle():
    scan = np.full(10, float(SONAR_RANGE_M))

    def fly(target, speed, ticks=6):
        nav = NavigationBackend(fence=(0.0, 100.0, 0.0, 100.0))
        for _ in range(ticks):
            nav.look(scan, 50.0, 50.0, 0.0, target)
            act = nav.command(np.array([1.0, 0.0]), 50.0, 50.0, 0.0, speed)
        return nav, act

    nav, act = fly((52.0, 58.0), 2.0)  # 8 m to starboard, just forward of the beam, at full speed
    assert nav.tracking and nav.summary()["flown_ticks"] > 0
    assert act[0] == 0.0 and act[1] == 1.0  # 76 deg off the bow: it turns on the spot to starboard
    nav, act = fly((52.0, 42.0), 2.0)  # the same to port
    assert nav.tracking and act[1] == -1.0
    nav, act = fly((60.0, 52.0), 2.0)  # nearly ahead: the policy's, untouched
    assert not nav.tracking and nav.summary()["flown_ticks"] == 0 and np.array_equal(act, [1.0, 0.0])
    nav, act = fly((52.0, 58.0), 0.3)  # slow: a turn reaches it, the policy's
    assert not nav.tracking
