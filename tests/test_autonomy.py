"""The autonomy tick (controller/autonomy.py): the paper's tick without a planner, the route
planner's look and command around the policy, the tracker off for training, a new mission's
fence, idle lanes, and a second navigation backend plugged in."""
import numpy as np
import pytest

from mapless.controller.autonomy import Autonomy, AutonomySettings
from mapless.controller.contract import SONAR_RANGE_M, build_observation
from mapless.controller.routing import RouteConfig, RoutePlanner

FENCE = (0.0, 200.0, 0.0, 300.0)


def _state(k, seed=0):
    rng = np.random.default_rng(seed)
    sonar = rng.uniform(2.0, SONAR_RANGE_M, (k, 10))
    n, e = rng.uniform(50, 150, k), rng.uniform(50, 250, k)
    psi, u, v, r = rng.uniform(-3, 3, k), rng.uniform(0, 1.5, k), rng.uniform(-0.1, 0.1, k), rng.uniform(-0.1, 0.1, k)
    targets = np.stack([n + 40.0, e - 30.0], axis=1)
    return sonar, n, e, psi, u, v, r, targets


def test_without_a_planner_the_tick_is_the_observation_and_the_policys_action():
    tick = Autonomy(AutonomySettings(), 3)
    sonar, n, e, psi, u, v, r, targets = _state(3)
    obs = tick.observe(sonar, n, e, psi, u, v, r, targets)
    np.testing.assert_array_equal(obs, build_observation(sonar, n, e, psi, u, v, r, targets[:, 0], targets[:, 1]))
    act = np.array([[-0.2, 0.5], [1.0, -1.0], [0.3, 0.0]], dtype=np.float32)
    assert tick.command(act, n, e, psi, u) is act
    assert not tick.routed


def test_with_the_route_planner_each_vehicle_looks_once_per_tick_and_idle_lanes_do_not():
    tick = Autonomy(AutonomySettings(RouteConfig()), 3, fence=FENCE)
    sonar, n, e, psi, u, v, r, targets = _state(3, seed=1)
    ref = [RoutePlanner(RouteConfig(), fence=FENCE) for _ in range(3)]
    obs = tick.observe(sonar, n, e, psi, u, v, r, targets, [0, None, 2])
    for j in (0, 2):
        goal, ranges = ref[j].look(sonar[j], n[j], e[j], psi[j], targets[j])
        want = build_observation(ranges, n[j], e[j], psi[j], u[j], v[j], r[j], goal[0], goal[1])
        np.testing.assert_array_equal(obs[j], want)
    idle = build_observation(sonar[1], n[1], e[1], psi[1], u[1], v[1], r[1], targets[1, 0], targets[1, 1])
    np.testing.assert_array_equal(obs[1], idle)
    assert [p.tick for p in tick.navigators] == [1, 0, 1]


def test_tracker_off_guards_the_policys_action_and_never_tracks():
    cfg = RouteConfig(track_after_ticks=1, track_progress_m=1e6)  # would track at once if it could
    on, off = Autonomy(AutonomySettings(cfg), 1, fence=FENCE), Autonomy(AutonomySettings(cfg, tracker=False), 1,
                                                                           fence=FENCE)
    assert off.navigators[0].cfg.track_after_ticks == 0 and on.navigators[0].cfg.track_after_ticks == 1
    sonar, n, e, psi, u, v, r, targets = _state(1, seed=2)
    sonar[:] = 4.0  # hemmed in: a remembered return all round
    for _ in range(5):
        for tick in (on, off):
            tick.observe(sonar, n, e, psi, u, v, r, targets)
    reverse = np.array([[-0.2, 0.1]])
    got = off.command(reverse, n, e, psi, u)
    np.testing.assert_array_equal(got[0], off.navigators[0].guard(reverse[0], n[0], e[0], psi[0], u[0]))
    assert off.navigators[0].tracks == 0


def test_start_forgets_and_sets_the_new_missions_fence():
    tick = Autonomy(AutonomySettings(RouteConfig()), 2, fence=FENCE)
    sonar, n, e, psi, u, v, r, targets = _state(2, seed=3)
    tick.observe(sonar, n, e, psi, u, v, r, targets)
    tick.start([1], fence=None)
    assert tick.navigators[0].tick == 1 and tick.navigators[0].fence == FENCE
    assert tick.navigators[1].tick == 0 and tick.navigators[1].fence is None


class _Backend:
    """Another navigator with the interface: it always asks for a point 10 m north and halves surge."""

    def __init__(self):
        self.fence, self.resets = None, 0

    def reset(self):
        self.resets += 1

    def look(self, sonar, north, east, psi, target):
        return (north + 10.0, east), np.asarray(sonar)

    def command(self, action, north, east, psi, u):
        return np.array([action[0] * 0.5, action[1]])

    guard = command


def test_a_second_navigation_backend_plugs_in():
    navs = [_Backend(), _Backend()]
    tick = Autonomy(AutonomySettings(), 2, fence=FENCE, navigators=navs)
    assert tick.routed and all(b.fence == FENCE for b in navs)
    sonar, n, e, psi, u, v, r, targets = _state(2, seed=4)
    obs = tick.observe(sonar, n, e, psi, u, v, r, targets)
    np.testing.assert_allclose(obs[:, 10:12], build_observation(sonar, n, e, psi, u, v, r, n + 10.0, e)[:, 10:12])
    np.testing.assert_array_equal(tick.command(np.array([[0.8, 0.2], [0.4, -0.2]]), n, e, psi, u),
                                  [[0.4, 0.2], [0.2, -0.2]])
    tick.start()
    assert [b.resets for b in navs] == [1, 1]
    with pytest.raises(ValueError, match="3 navigators for 2 vehicles"):
        Autonomy(AutonomySettings(), 2, navigators=[_Backend()] * 3)


def test_bad_route_settings_are_refused_naming_the_parameter():
    with pytest.raises(ValueError, match="unknown route parameter.*nonsense"):
        AutonomySettings.from_overrides({"nonsense": 1})
    assert AutonomySettings.from_overrides(None).route is None
    assert AutonomySettings.from_overrides({}).route == RouteConfig()
