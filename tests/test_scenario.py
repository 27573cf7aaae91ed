"""Scenario files, format 1 (spec: docs shared as scenario.md): every rule, every refusal."""
from __future__ import annotations

import collections
import copy
import math

import numpy as np
import pytest

from mapless.errors import UserError
from mapless.plant.batch import BatchPlant
from mapless.plant.native import variable
from mapless.plant.scenario import (
    Obstacle,
    Scenario,
    ScenarioError,
    bundled_scenarios,
    hull_axis,
    load_scenario,
    polygon_problem,
)

# The example of the spec, verbatim: a file written from the spec must load.
SPEC_EXAMPLE = """
format = 1                      # required; any other value is refused
name = "multi-target"           # required; short identifier
description = "free text"       # optional

[world]
north = 180.0                   # extent along north, metres (> 0)
east = 360.0                    # extent along east, metres (> 0)
walls = true                    # the boundary is an obstacle the sonars see (default true)

[start]
north = 90.0
east = 180.0
heading_deg = 90.0
random = false                  # true: drawn uniformly in free space each episode (default false)

[targets]
radius = 3.0                    # metres (default 3.0)
points = [[30.0, 20.0], [150.0, 300.0]]   # reached in this order
# instead of points: random = N draws N targets uniformly in free space each episode,
# each at least `min_clearance` metres from every obstacle (default 5.0)
random = 0
min_clearance = 5.0

[current]                       # optional; constant over space and time; default no current
north = -0.25                   # m/s in the earth frame
east = 0.0

[episode]
max_steps_per_target = 500      # control steps (0.5 s each) allowed per target (default 500)

[[obstacles]]                   # any number, in any order
kind = "box"
center = [90.0, 120.0]          # [north, east]
size = [4.0, 40.0]              # length along north, length along east, before rotation
angle_deg = 0.0                 # rotation about the centre, clockwise from north (default 0)

[[obstacles]]
kind = "circle"
center = [40.0, 200.0]
radius = 6.0

[[obstacles]]
kind = "polygon"                # simple polygon, convex or not, at least 3 points
points = [[10.0, 10.0], [10.0, 30.0], [25.0, 20.0]]
"""

BASE = {
    "format": 1,
    "name": "t",
    "world": {"north": 100.0, "east": 200.0, "walls": True},
    "start": {"north": 50.0, "east": 100.0, "heading_deg": 90.0},
    "targets": {"points": [[20.0, 20.0], [80.0, 180.0]]},
    "obstacles": [
        {"kind": "box", "center": [50.0, 50.0], "size": [4.0, 30.0], "angle_deg": 30.0},
        {"kind": "circle", "center": [20.0, 150.0], "radius": 5.0},
        {"kind": "polygon", "points": [[70.0, 100.0], [70.0, 130.0], [90.0, 115.0]]},
    ],
}


# -- a tiny TOML writer for the test documents -------------------------------------------------
def _val(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_val(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_val(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def dump(doc: dict) -> str:
    lines = []
    for k, v in doc.items():
        if not isinstance(v, dict) and not (k == "obstacles" and isinstance(v, list) and v and all(isinstance(o, dict) for o in v)):
            lines.append(f"{k} = {_val(v)}")
    for k, v in doc.items():
        if isinstance(v, dict):
            lines.append(f"\n[{k}]")
            lines += [f"{kk} = {_val(x)}" for kk, x in v.items()]
    obs = doc.get("obstacles")
    if isinstance(obs, list) and obs and all(isinstance(o, dict) for o in obs):
        for o in obs:
            lines.append("\n[[obstacles]]")
            lines += [f"{kk} = {_val(x)}" for kk, x in o.items()]
    return "\n".join(lines) + "\n"


def write(tmp_path, doc_or_text, name="case.toml"):
    p = tmp_path / name
    p.write_text(doc_or_text if isinstance(doc_or_text, str) else dump(doc_or_text))
    return p


def doc(**changes) -> dict:
    d = copy.deepcopy(BASE)
    for path, value in changes.items():
        *parents, last = path.split("__")
        t = d
        for k in parents:
            t = t[int(k)] if isinstance(t, list) else t[k]
        if value is DELETE:
            del t[last]
        else:
            t[last] = value
    return d


DELETE = object()


def refused(tmp_path, d, *fragments, name="case.toml"):
    p = write(tmp_path, d, name)
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    msg = str(ei.value)
    assert name in msg, msg
    for f in fragments:
        assert f in msg, f"{f!r} not in {msg!r}"
    assert "\n" not in msg and "Traceback" not in msg
    return msg


# -- loading what the spec allows -------------------------------------------------------------
def test_spec_example_loads(tmp_path):
    s = load_scenario(write(tmp_path, SPEC_EXAMPLE))
    assert s.name == "multi-target" and s.description == "free text"
    assert (s.world_north, s.world_east, s.walls) == (180.0, 360.0, True)
    assert (s.start_north, s.start_east, s.start_heading_deg, s.start_random) == (90.0, 180.0, 90.0, False)
    assert s.target_points == ((30.0, 20.0), (150.0, 300.0)) and s.target_random == 0 and s.n_targets == 2
    assert (s.target_radius, s.target_min_clearance) == (3.0, 5.0)
    assert (s.current_north, s.current_east) == (-0.25, 0.0)
    assert s.max_steps_per_target == 500
    assert [o.kind for o in s.obstacles] == ["box", "circle", "polygon"]
    assert s.obstacles[0] == Obstacle("box", center=(90.0, 120.0), size=(4.0, 40.0), angle_deg=0.0)


def test_defaults(tmp_path):
    d = doc()
    del d["world"]["walls"]
    s = load_scenario(write(tmp_path, d))
    assert s.walls is True and s.start_random is False
    assert s.target_radius == 3.0 and s.target_min_clearance == 5.0 and s.max_steps_per_target == 500
    assert (s.current_north, s.current_east) == (0.0, 0.0)
    assert s.description == ""
    d = doc()
    d["obstacles"][0].pop("angle_deg")
    assert load_scenario(write(tmp_path, d)).obstacles[0].angle_deg == 0.0
    d = doc()
    del d["obstacles"]
    assert load_scenario(write(tmp_path, d)).obstacles == ()


def test_integers_are_numbers(tmp_path):
    s = load_scenario(write(tmp_path, doc(world__north=100, start__heading_deg=0)))
    assert isinstance(s.world_north, float) and s.world_north == 100.0 and s.start_heading_deg == 0.0


def test_random_targets_and_random_start(tmp_path):
    d = doc()
    d["targets"] = {"random": 3, "min_clearance": 4.0}
    d["start"] = {"random": True}
    s = load_scenario(write(tmp_path, d))
    assert s.target_points is None and s.target_random == 3 and s.n_targets == 3
    assert s.start_random and s.start_north is None
    with pytest.raises(ScenarioError, match="start.random"):
        s.plant_parameters()
    p = s.plant_parameters(start=(10.0, 20.0, 180.0))
    assert p["initial_north"] == 10.0 and p["initial_psi"] == pytest.approx(math.pi)


def test_plant_parameters_and_with_current():
    s = load_scenario("multi-target")
    p = s.plant_parameters()
    assert set(p) == {"initial_north", "initial_east", "initial_psi", "world_north", "world_east", "walls", "obstacles"}
    assert p["initial_psi"] == pytest.approx(math.radians(s.start_heading_deg))
    assert p["walls"] is True and p["obstacles"] == s.obstacles_string()
    for name in p:
        assert variable(name).causality == "parameter"
    c = s.with_current(-0.25, 0.0)
    assert (c.current_north, c.current_east) == (-0.25, 0.0) and (s.current_north, s.current_east) == (0.0, 0.0)
    assert c.obstacles == s.obstacles and c.target_points == s.target_points


# -- bundled ------------------------------------------------------------------------------
def test_bundled_names():
    assert bundled_scenarios() == ["multi-target", "single-target", "training"]


def test_bundled_load():
    t = load_scenario("training")
    assert (t.world_north, t.world_east, t.walls) == (180.0, 360.0, True)
    assert (t.start_north, t.start_east, t.start_heading_deg) == (90.0, 180.0, 90.0)
    assert t.target_points is None and t.target_random == 1 and t.max_steps_per_target == 500
    assert 15 <= len(t.obstacles) <= 20 and all(o.kind == "box" for o in t.obstacles)
    s = load_scenario("single-target")
    assert s.n_targets == 1 and s.start_north > 150 and s.start_east > 330
    assert s.target_points[0][0] <= 30 and s.target_points[0][1] <= 30
    assert {o.kind for o in s.obstacles} == {"box", "circle", "polygon"}
    m = load_scenario("multi-target")
    assert m.n_targets == 10 and {o.kind for o in m.obstacles} == {"box", "circle", "polygon"}
    for sc in (t, s, m):
        assert "exact" in sc.description  # says the paper's exact maps are not available
        assert sc.current_north == 0.0 and sc.current_east == 0.0


def _free_grid(s: Scenario, clearance: float, h: float):
    nn, ne = int(s.world_north / h) + 1, int(s.world_east / h) + 1
    return np.array([[s.point_clearance(i * h, j * h) >= clearance for j in range(ne)] for i in range(nn)])


def _connected(free, a, b, h):
    A, B = (round(a[0] / h), round(a[1] / h)), (round(b[0] / h), round(b[1] / h))
    if not (free[A] and free[B]):
        return False
    seen, q = {A}, collections.deque([A])
    while q:
        c = q.popleft()
        if c == B:
            return True
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                n = (c[0] + di, c[1] + dj)
                if 0 <= n[0] < free.shape[0] and 0 <= n[1] < free.shape[1] and free[n] and n not in seen:
                    seen.add(n)
                    q.append(n)
    return False


@pytest.mark.parametrize("name", ["single-target", "multi-target"])
def test_bundled_routes_have_clearance(name):
    """Every leg (start = position 0, then the targets in order) has a route whose every point is
    at least 6 m from obstacles and walls (gaps of 12 m), though straight lines may be blocked."""
    s = load_scenario(name)
    h = 2.0
    free = _free_grid(s, 6.0, h)
    stops = [(s.start_north, s.start_east), *s.target_points]
    for k in range(len(stops) - 1):
        assert _connected(free, stops[k], stops[k + 1], h), f"{name}: no 12 m corridor from {k} to {k + 1}"


def test_bundled_legs_are_not_all_straight():
    s = load_scenario("multi-target")
    stops = [(s.start_north, s.start_east), *s.target_points]
    plant = BatchPlant(1, s.plant_parameters())
    plant.init()
    blocked = sum(plant.segment_clearance(0, stops[k], stops[k + 1]) == 0.0 for k in range(10))
    assert blocked >= 3  # obstacles stand between targets


# -- the C core agrees -------------------------------------------------------------------------
def test_obstacles_string_round_trips_through_the_core(tmp_path):
    d = doc()
    d["obstacles"][1]["radius"] = 0.1 + 0.2  # repr keeps every digit
    s = load_scenario(write(tmp_path, d))
    text = s.obstacles_string()
    assert text.split("; ")[0] == "box 50.0 50.0 4.0 30.0 30.0"
    assert text.split("; ")[1] == f"circle 20.0 150.0 {0.1 + 0.2!r}"
    assert text.split("; ")[2] == "polygon 70.0 100.0 70.0 130.0 90.0 115.0"
    plant = BatchPlant(1, s.plant_parameters())
    plant.init()
    assert plant.point_clearance(0, (50.0, 50.0)) == 0.0
    assert plant.point_clearance(0, (20.0, 150.0)) == 0.0
    assert plant.point_clearance(0, (75.0, 115.0)) == 0.0
    assert plant.point_clearance(0, (20.0, 160.0)) == pytest.approx(10.0 - (0.1 + 0.2), abs=1e-9)
    for name in bundled_scenarios():
        sc = load_scenario(name)
        p = BatchPlant(1, sc.plant_parameters())
        p.init()
        for o in sc.obstacles:
            probes = [o.center] if o.center else list(o.points)  # a polygon's vertices lie on it
            for q in probes:
                assert p.point_clearance(0, q) == 0.0, (name, o)


def test_box_outline_matches_core():
    s = load_scenario("training")
    plant = BatchPlant(1, {**s.plant_parameters(), "walls": False})
    plant.init()
    for o in s.obstacles:
        for v in o.vertices():
            assert plant.point_clearance(0, v) == pytest.approx(0.0, abs=1e-9)
            c = o.center
            out = (c[0] + 1.05 * (v[0] - c[0]), c[1] + 1.05 * (v[1] - c[1]))
            assert plant.point_clearance(0, out) > 0.0


def test_hull_numbers_come_from_the_plant():
    a, b = hull_axis(0.0, 0.0, 90.0)
    half = variable("length").start / 2 - variable("hull_radius").start
    assert a == pytest.approx((0.0, -half)) and b == pytest.approx((0.0, half))


# -- sampling -----------------------------------------------------------------------------
def test_sampling_is_deterministic_and_respects_clearance():
    s = load_scenario("training")
    a = s.sample_targets(np.random.default_rng(7), 50)
    b = s.sample_targets(np.random.default_rng(7), 50)
    c = s.sample_targets(np.random.default_rng(8), 50)
    assert a == b and a != c and len(a) == 50
    plant = BatchPlant(1, s.plant_parameters())
    plant.init()
    for p in a:
        assert plant.point_clearance(0, p) >= s.target_min_clearance
        assert 0 <= p[0] <= s.world_north and 0 <= p[1] <= s.world_east
    assert len(s.sample_targets(np.random.default_rng(1))) == 1  # default n: targets.random
    shell = variable("shell_radius").start
    starts = [s.sample_start(np.random.default_rng(3)) for _ in range(2)]
    assert starts[0] == starts[1]
    for seed in range(20):
        n, e, h = s.sample_start(np.random.default_rng(seed))
        ax, bx = hull_axis(n, e, h)
        assert plant.segment_clearance(0, ax, bx) > shell
        assert 0.0 <= h < 360.0


def test_sampling_refuses_a_full_world(tmp_path):
    d = doc()
    d["targets"] = {"random": 1, "min_clearance": 60.0}
    s = load_scenario(write(tmp_path, d))
    with pytest.raises(ScenarioError, match=r"case.toml: targets.min_clearance: .*free space is too small"):
        s.sample_targets(np.random.default_rng(0), 1)
    d = doc()
    d["start"] = {"random": True}
    d["targets"] = {"random": 1}
    d["obstacles"] = [{"kind": "box", "center": [50.0, 100.0], "size": [99.5, 199.5]}]
    s = load_scenario(write(tmp_path, d))
    with pytest.raises(ScenarioError, match=r"case.toml: start.random: .*free space is too small"):
        s.sample_start(np.random.default_rng(0))


# -- refusals -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "changes, key, reason",
    [
        ({"world__north": -5}, "world.north", "must be > 0, got -5"),
        ({"world__east": 0.0}, "world.east", "must be > 0"),
        ({"world__north": "180"}, "world.north", "must be a number, got the string '180'"),
        ({"world__north": True}, "world.north", "must be a number, got the boolean true"),
        ({"world__north": float("nan")}, "world.north", "finite"),
        ({"world__walls": 1}, "world.walls", "must be true or false"),
        ({"world__north": DELETE}, "world.north", "missing"),
        ({"world": DELETE}, "world", "missing"),
        ({"world": 5}, "world", "must be a table"),
        ({"name": DELETE}, "name", "missing"),
        ({"name": 3}, "name", "must be a string"),
        ({"name": "  "}, "name", "must not be empty"),
        ({"description": 1}, "description", "must be a string"),
        ({"start": DELETE}, "start", "missing"),
        ({"start__heading_deg": DELETE}, "start.heading_deg", "missing"),
        ({"start__heading_deg": "east"}, "start.heading_deg", "must be a number"),
        ({"start__random": "no"}, "start.random", "must be true or false"),
        ({"start__north": 120.0}, "start.north", "within the world"),
        ({"start__east": -1.0}, "start.east", "within the world"),
        ({"targets": DELETE}, "targets", "missing"),
        ({"targets__radius": 0.0}, "targets.radius", "must be > 0"),
        ({"targets__radius": "3"}, "targets.radius", "must be a number"),
        ({"targets__min_clearance": -1.0}, "targets.min_clearance", "must be >= 0"),
        ({"targets__points": [[1.0, 2.0], [3.0]]}, "targets.points[1]", "2 numbers"),
        ({"targets__points": [[1.0, 2.0], [3.0, "x"]]}, "targets.points[1][1]", "must be a number"),
        ({"targets__points": "here"}, "targets.points", "must be an array of points"),
        ({"targets__points": []}, "targets.points", "at least 1 point"),
        ({"targets__points": [[20.0, 20.0], [101.0, 20.0]]}, "targets.points[1]", "outside the world"),
        ({"targets__random": 1.0, "targets__points": DELETE}, "targets.random", "whole number"),
        ({"targets__random": True, "targets__points": DELETE}, "targets.random", "whole number"),
        ({"targets__random": -1, "targets__points": DELETE}, "targets.random", "must be >= 0"),
        ({"current": {"north": "south"}}, "current.north", "must be a number"),
        ({"current": 0.25}, "current", "must be a table"),
        ({"episode": {"max_steps_per_target": 0}}, "episode.max_steps_per_target", "must be >= 1"),
        ({"episode": {"max_steps_per_target": 500.0}}, "episode.max_steps_per_target", "whole number"),
        ({"obstacles": "box 1 2 3 4"}, "obstacles", "array of tables"),
        ({"obstacles": [1.0]}, "obstacles[0]", "must be a table"),
        ({"obstacles__0__kind": "square"}, "obstacles[0].kind", "unknown kind 'square'"),
        ({"obstacles__0__kind": DELETE}, "obstacles[0].kind", "missing"),
        ({"obstacles__0__kind": 1}, "obstacles[0].kind", "must be a string"),
        ({"obstacles__0__center": DELETE}, "obstacles[0].center", "missing"),
        ({"obstacles__0__size": [4.0, -1.0]}, "obstacles[0].size[1]", "must be > 0"),
        ({"obstacles__0__size": [4.0, 1.0, 2.0]}, "obstacles[0].size", "2 numbers"),
        ({"obstacles__0__size": DELETE}, "obstacles[0].size", "missing"),
        ({"obstacles__0__angle_deg": "30"}, "obstacles[0].angle_deg", "must be a number"),
        ({"obstacles__1__radius": 0.0}, "obstacles[1].radius", "must be > 0"),
        ({"obstacles__1__radius": DELETE}, "obstacles[1].radius", "missing"),
        ({"obstacles__1__center": [20.0, True]}, "obstacles[1].center[1]", "boolean"),
        ({"obstacles__2__points": DELETE}, "obstacles[2].points", "missing"),
    ],
)
def test_refusals(tmp_path, changes, key, reason):
    refused(tmp_path, doc(**changes), f"{key}: ", reason)


def test_message_shape(tmp_path):
    msg = refused(tmp_path, doc(world__north=-5), name="training.toml")
    assert msg.endswith("/training.toml: world.north: must be > 0, got -5")  # the path as given
    assert isinstance(ScenarioError("x"), UserError)


def test_format(tmp_path):
    refused(tmp_path, doc(format=2), "format: ", "must be 1", "got 2")
    refused(tmp_path, doc(format=1.0), "format: ", "must be 1")
    refused(tmp_path, doc(format="1"), "format: ", "must be 1")
    refused(tmp_path, doc(format=True), "format: ", "must be 1")
    refused(tmp_path, doc(format=DELETE), "format: ", "missing")


@pytest.mark.parametrize(
    "where, key",
    [
        ("", "nmae"),
        ("world", "wall"),
        ("start", "heading"),
        ("targets", "radious"),
        ("current", "up"),
        ("episode", "max_steps"),
    ],
)
def test_unknown_keys(tmp_path, where, key):
    d = doc()
    if where == "current":
        d["current"] = {"north": 0.0}
    if where == "episode":
        d["episode"] = {"max_steps_per_target": 100}
    (d[where] if where else d)[key] = 1.0
    dotted = f"{where}.{key}" if where else key
    refused(tmp_path, d, f"{dotted}: ", "unknown key", "allowed:")


@pytest.mark.parametrize(
    "index, key",
    [(0, "radius"), (0, "points"), (1, "size"), (1, "angle_deg"), (2, "center"), (2, "radius"), (2, "colour")],
)
def test_unknown_obstacle_keys_by_kind(tmp_path, index, key):
    d = doc()
    d["obstacles"][index][key] = 1.0
    kind = d["obstacles"][index]["kind"]
    refused(tmp_path, d, f"obstacles[{index}].{key}: ", f"unknown key for a {kind}")


def test_unknown_key_suggests(tmp_path):
    d = doc()
    d["world"]["nort"] = 1.0
    refused(tmp_path, d, "world.nort: ", "did you mean 'north'")


def test_points_and_random_are_exclusive(tmp_path):
    refused(tmp_path, doc(targets__random=2), "targets: ", "exclusive")
    d = doc()
    d["targets"] = {"radius": 3.0}
    refused(tmp_path, d, "targets: ", "neither points nor random")
    d["targets"] = {"random": 0}
    refused(tmp_path, d, "targets.random: ", "must be >= 1")
    # random = 0 beside points (as in the spec's example) means no random targets: accepted
    assert load_scenario(write(tmp_path, doc(targets__random=0))).n_targets == 2


def test_polygon_rules(tmp_path):
    refused(tmp_path, doc(obstacles__2__points=[[70.0, 100.0], [70.0, 130.0]]), "obstacles[2].points: ", "at least 3 points, got 2")
    bowtie = [[70.0, 100.0], [90.0, 130.0], [90.0, 100.0], [70.0, 130.0]]
    refused(tmp_path, doc(obstacles__2__points=bowtie), "obstacles[2].points: ", "not a simple polygon", "crosses")
    closed = [[70.0, 100.0], [70.0, 130.0], [90.0, 115.0], [70.0, 100.0]]
    refused(tmp_path, doc(obstacles__2__points=closed), "obstacles[2].points: ", "same point", "do not repeat")
    line = [[70.0, 100.0], [70.0, 110.0], [70.0, 120.0]]
    refused(tmp_path, doc(obstacles__2__points=line), "obstacles[2].points: ", "not a simple polygon")
    spike = [[70.0, 100.0], [70.0, 130.0], [80.0, 130.0], [70.0, 135.0]]  # last edge runs back over the first
    refused(tmp_path, doc(obstacles__2__points=spike), "obstacles[2].points: ", "not a simple polygon")
    concave = [[60.0, 100.0], [60.0, 130.0], [70.0, 130.0], [70.0, 110.0], [90.0, 110.0], [90.0, 100.0]]
    s = load_scenario(write(tmp_path, doc(obstacles__2__points=concave)))
    assert s.obstacles[2].points[3] == (70.0, 110.0)
    assert polygon_problem([(0, 0), (0, 1), (1, 1), (1, 0)]) is None
    assert polygon_problem([(0, 0), (1, 1), (0, 1), (1, 0)])
    assert polygon_problem([(0, 0), (0, 2), (1, 2), (1, 1), (0, 1), (-1, 0)])  # touches itself at a vertex


def test_start_inside_an_obstacle(tmp_path):
    d = doc()
    d["obstacles"].append({"kind": "circle", "center": [50.0, 100.0], "radius": 2.0})
    refused(tmp_path, d, "start: ", "lies inside obstacles[3] (circle)")


def test_start_inside_the_shell_only(tmp_path):
    hull, shell = variable("hull_radius").start, variable("shell_radius").start
    gap = 0.5 * (hull + shell)  # outside the hull, inside the shell
    d = doc()
    d["obstacles"].append({"kind": "circle", "center": [50.0 + gap + 2.0, 100.0], "radius": 2.0})
    refused(tmp_path, d, "start: ", "safety shell", "obstacles[3] (circle)")
    d["obstacles"][-1]["center"] = [50.0 + shell + 0.05 + 2.0, 100.0]  # just clear: loads
    load_scenario(write(tmp_path, d))


def test_start_against_the_wall(tmp_path):
    refused(tmp_path, doc(start__north=0.3), "start: ", "safety shell", "the wall")
    refused(tmp_path, doc(start__north=0.0), "start: ", "wall")
    load_scenario(write(tmp_path, doc(start__north=0.3, world__walls=False)))


def test_fixed_target_inside_an_obstacle(tmp_path):
    refused(tmp_path, doc(targets__points=[[20.0, 20.0], [20.0, 151.0]]), "targets.points[1]: ", "inside obstacles[1] (circle)")
    refused(tmp_path, doc(targets__points=[[50.0, 50.0]]), "targets.points[0]: ", "inside obstacles[0] (box)")


def test_toml_syntax_error(tmp_path):
    p = write(tmp_path, 'format = 1\nname = "x"\n[world\nnorth = 1\n', "broken.toml")
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    msg = str(ei.value)
    assert "broken.toml" in msg and "TOML" in msg and "line 3" in msg


def test_missing_file_and_unknown_name(tmp_path):
    with pytest.raises(ScenarioError) as ei:
        load_scenario(tmp_path / "nope.toml")
    assert "nope.toml" in str(ei.value) and "training" in str(ei.value) and "multi-target" in str(ei.value)
    with pytest.raises(ScenarioError, match="bundled: multi-target, single-target, training"):
        load_scenario("trainig")
    with pytest.raises(ScenarioError, match="not a scenario file"):
        load_scenario(tmp_path)


# -- plot and CLI ---------------------------------------------------------------------------
def test_plot_writes_png(tmp_path):
    from mapless.plant.plot import plot_scenario

    s = load_scenario("multi-target")
    out = plot_scenario(s, tmp_path / "m.png", [("line", [90.0, 150.0], [15.0, 40.0])])
    assert out == tmp_path / "m.png" and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_plot(tmp_path, capsys):
    from mapless.cli import main

    out = tmp_path / "map.png"
    assert main(["plot", "--scenario", "training", "--out", str(out)]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"
    f = write(tmp_path, doc(world__north=-5), "bad.toml")
    assert main(["plot", "--scenario", str(f), "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "bad.toml: world.north: must be > 0, got -5" in err
