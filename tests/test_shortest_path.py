"""The map-aware optimum against maps with a known shortest path (plant/shortest_path.py)."""
import math

import numpy as np
import pytest

from mapless.plant.shortest_path import _Geometry, _geometry_key, route, route_length, shortest_path

C = 0.5
OPEN = {"world_north": 100.0, "world_east": 100.0, "walls": False}


def _feasible(params, pts, c):
    geo = _Geometry(_geometry_key(params))
    return min(geo.segment(a, b) for a, b in zip(pts[:-1], pts[1:])) >= c - 1e-9


def test_straight_line_is_exact():
    params = {**OPEN, "obstacles": "circle 80 80 5"}
    length, pts = shortest_path(params, (10, 10), (40, 50), C)
    assert length == pytest.approx(50.0, abs=1e-12)
    assert pts.shape == (2, 2)


def test_around_a_circle():
    # tangent, arc of radius R + c, tangent: the classic answer
    params = {**OPEN, "obstacles": "circle 50 50 10"}
    length, pts = shortest_path(params, (50, 20), (50, 80), C)
    rc, d = 10.0 + C, 30.0
    exact = 2 * math.sqrt(d * d - rc * rc) + rc * (math.pi - 2 * math.acos(rc / d))
    assert exact - 1e-9 <= length <= exact * 1.005
    assert _feasible(params, pts, C)


def test_around_a_box_corner():
    # a wall from the south edge to north 60: round its two northern corners at radius c
    params = {**OPEN, "obstacles": "box 30 50 60 2 0"}
    length, pts = shortest_path(params, (20, 20), (20, 80), C)
    d1 = math.hypot(40, 29)
    alpha, beta = math.atan2(29, 40), math.asin(C / d1)
    exact = 2 * (math.sqrt(d1 * d1 - C * C) + C * (math.pi / 2 - alpha + beta)) + 2.0
    assert exact - 1e-9 <= length <= exact * 1.005
    assert _feasible(params, pts, C)
    assert pts[:, 0].max() > 60.0  # went round the north end


def test_blocked_and_invalid_endpoints():
    wall = {"world_north": 100.0, "world_east": 100.0, "walls": True, "obstacles": "box 50 50 100 2 0"}
    assert shortest_path(wall, (20, 20), (20, 80), C) == (math.inf, None)
    inside = {**OPEN, "obstacles": "circle 50 50 10"}
    assert shortest_path(inside, (50, 50), (90, 90), C) == (math.inf, None)
    assert shortest_path(inside, (50, 39.7), (90, 90), C) == (math.inf, None)  # within the clearance
    assert shortest_path(inside, (-5, 10), (90, 90), C) == (math.inf, None)  # outside the world


def test_route_through_bundled_scenario():
    from mapless.plant.scenario import load_scenario

    scn = load_scenario("single-target")
    r = route(scn)
    straight = math.hypot(scn.target_points[0][0] - scn.start_north, scn.target_points[0][1] - scn.start_east)
    assert r.feasible and straight <= r.length_m < 1.2 * straight
    assert r.points[0] == pytest.approx([scn.start_north, scn.start_east])
    assert r.points[-1] == pytest.approx(scn.target_points[0])
    assert route_length(scn) == pytest.approx(r.length_m)
    with pytest.raises(ValueError, match="random targets"):
        route(load_scenario("training"))
    rt = route(load_scenario("training"), targets=[(90.0, 300.0)])
    assert np.isfinite(rt.length_m)


def test_random_maps_feasible_and_resolution_independent():
    rng = np.random.default_rng(4)
    for _ in range(3):
        circles = [(rng.uniform(20, 80), rng.uniform(20, 80), rng.uniform(3, 8)) for _ in range(8)]
        params = {**OPEN, "walls": True, "obstacles": "; ".join(f"circle {n} {e} {r}" for n, e, r in circles)}
        geo = _Geometry(_geometry_key(params))
        a, b = (5.0, 5.0), (95.0, 95.0)
        length, pts = shortest_path(params, a, b, C)
        assert math.isfinite(length) and length >= math.dist(a, b) - 1e-9
        assert _feasible(params, pts, C) and geo.point(pts[0]) > C
        fine, _ = shortest_path(params, a, b, C, resolution_m=0.25)
        assert fine == pytest.approx(length, rel=0.005)
        assert length == pytest.approx(float(np.sum(np.hypot(*np.diff(pts, axis=0).T))))
