"""Procedural worlds (mapless.worlds): determinism, feasibility, loading, round trip, sampler, CLI."""
from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np
import pytest

from mapless.plant.scenario import load_scenario, parse_scenario, vehicle_dimensions
from mapless.worlds import (
    WorldError,
    WorldSampler,
    check_feasible,
    family_names,
    feasibility_clearance,
    generate_world,
    parse_mixture,
    scenario_toml,
    write_scenario_toml,
)
import mapless.worlds.families as fam_mod
from mapless.worlds.families import SONAR_RANGE_M, Layout, Region, box


def _same(a, b) -> bool:
    return dataclasses.replace(a, path=None) == dataclasses.replace(b, path=None)


def _open_world(obstacles, north=60.0, east=100.0, start=(30.0, 20.0, 90.0), targets=((30.0, 80.0),)):
    return parse_scenario(
        {
            "format": 1,
            "name": "probe",
            "world": {"north": north, "east": east},
            "start": {"north": start[0], "east": start[1], "heading_deg": start[2]},
            "targets": {"points": [list(t) for t in targets]},
            "obstacles": obstacles,
        },
        "probe",
    )


# ------------------------------------------------------------------------ determinism ---
def test_same_seed_same_world_other_seed_other_world():
    a = generate_world("rocks", 11, n_targets=2)
    b = generate_world("rocks", 11, n_targets=2)
    assert a == b and scenario_toml(a) == scenario_toml(b)
    c = generate_world("rocks", 12, n_targets=2)
    assert c.obstacles != a.obstacles
    # the same seed in another family draws independently (not the same random numbers)
    d = generate_world("bars", 11, n_targets=2)
    assert (d.start_north, d.start_east) != (a.start_north, a.start_east)


# Pinned worlds: a seed named in a report must keep naming the same world. If a family or the
# placement changed on purpose, bump GENERATOR_VERSION (mapless/worlds/generator.py) and update.
PINNED = {("bars", 0): "384ee0044779a04d", ("traps", 0): "f3020e0c8fb9277f"}


def test_pinned_worlds_unchanged():
    import hashlib

    from mapless.worlds import GENERATOR_VERSION

    assert GENERATOR_VERSION == 1
    for (family, seed), digest in PINNED.items():
        text = scenario_toml(generate_world(family, seed, n_targets=1))
        assert hashlib.sha256(text.encode()).hexdigest()[:16] == digest, (
            f"{family} seed {seed} draws another world than generator version 1 did: bump GENERATOR_VERSION"
        )


# ------------------------------------------------------------------ families: feasible ---
@pytest.mark.parametrize("family", family_names())
def test_every_family_feasible_and_loads(family, tmp_path):
    scn = generate_world(family, 3, n_targets=2)
    path = write_scenario_toml(scn, tmp_path / f"{family}.toml")
    loaded = load_scenario(path)  # the project's loader: all its checks pass
    assert _same(loaded, scn)
    assert loaded.name == f"{family}-3" and "Feasible" in loaded.description
    f = check_feasible(loaded)
    assert f.feasible and len(f.legs_m) == 2 and all(math.isfinite(x) for x in f.legs_m)
    assert f.clearance_m == pytest.approx(feasibility_clearance())
    # start clear with room, targets in free water with the format's clearance
    assert loaded.pose_is_clear(loaded.start_north, loaded.start_east, loaded.start_heading_deg)
    assert loaded.point_clearance(loaded.start_north, loaded.start_east) >= 3.0
    for t in loaded.target_points:
        assert loaded.point_clearance(*t) >= loaded.target_min_clearance
    assert loaded.max_steps_per_target >= 500
    assert len(loaded.obstacles) > 0


def test_family_character():
    piers = generate_world("piers", 4, n_targets=1)
    long_boxes = [o for o in piers.obstacles if o.kind == "box" and max(o.size) > 1.5 * SONAR_RANGE_M]
    assert len(long_boxes) >= 3  # piers run well beyond the sonar range
    for o in long_boxes:  # each from the shore (north or south wall)
        n, half = o.center[0], o.size[0] / 2
        assert min(abs(n - half), abs(n + half - piers.world_north)) < 1e-6

    slalom = generate_world("slalom", 4, n_targets=1)
    walls = sorted(o.center[1] for o in slalom.obstacles)
    s, t = slalom.start_east, slalom.target_points[-1][1]
    assert min(s, t) < walls[0] and max(s, t) > walls[-1]  # start and last target on either side
    assert all(o.size[0] > 0.6 * slalom.world_north for o in slalom.obstacles)

    traps = generate_world("traps", 4, n_targets=1)
    # the first target lies behind a dead end: the straight line from the start is blocked
    straight = math.dist((traps.start_north, traps.start_east), traps.target_points[0])
    f = check_feasible(traps)
    assert f.feasible and f.legs_m[0] > straight + 1.0

    kinds = {o.kind for o in generate_world("rocks", 4, n_targets=1).obstacles}
    assert kinds == {"circle", "polygon"}


# -------------------------------------------------------- feasibility: known answers ---
WALL_FULL = {"kind": "box", "center": [30.0, 50.0], "size": [60.0, 4.0]}  # north 0..60: closes the world
WALL_GAP = {"kind": "box", "center": [20.0, 50.0], "size": [40.0, 4.0]}  # north 0..40: 20 m gap


def test_feasibility_wall_blocks_completely():
    f = check_feasible(_open_world([WALL_FULL]))
    assert not f.feasible and f.blocked_leg == 0 and f.route_m == math.inf


def test_feasibility_gap_is_feasible_and_length_is_right():
    f = check_feasible(_open_world([WALL_GAP]))
    assert f.feasible and f.blocked_leg is None
    # over the wall's tip at north 40 (+ clearance): two tangents and the 4 m top, ~64.3 m
    c = feasibility_clearance()
    lower = 2 * math.hypot(10.0 + c, 28.0) + 4.0
    assert lower - 0.5 < f.route_m < lower + 1.5


def test_feasibility_gap_narrower_than_clearance_is_infeasible():
    # two walls leaving a gap of 1.5 m: the shell needs 2 x clearance (2.25 m)
    walls = [
        {"kind": "box", "center": [14.625, 50.0], "size": [29.25, 4.0]},
        {"kind": "box", "center": [45.375, 50.0], "size": [29.25, 4.0]},
    ]
    assert not check_feasible(_open_world(walls)).feasible
    assert check_feasible(_open_world(walls), clearance_m=0.5, resolution_m=0.25).feasible


def test_feasibility_every_target_in_order():
    # the second target sits in a closed pocket (a ring of boxes): leg 1 is blocked
    pocket = [
        {"kind": "box", "center": [45.0, 80.0], "size": [2.0, 30.0]},
        {"kind": "box", "center": [15.0, 80.0], "size": [2.0, 30.0]},
        {"kind": "box", "center": [30.0, 65.0], "size": [32.0, 2.0]},
        {"kind": "box", "center": [30.0, 95.0], "size": [32.0, 2.0]},
    ]
    scn = _open_world(pocket, targets=((50.0, 40.0), (30.0, 80.0)))
    f = check_feasible(scn)
    assert not f.feasible and f.blocked_leg == 1 and math.isfinite(f.legs_m[0])


# ------------------------------------------------------------------- redraw, errors ---
def test_infeasible_draw_is_redrawn(monkeypatch):
    calls = []

    def sometimes_closed(rng, region: Region) -> Layout:
        calls.append(1)
        mid = 0.5 * (region.e0 + region.e1)
        obstacles = [box((region.n1 / 2, mid), (region.height, 4.0))]  # closes the world in two
        if len(calls) > 1:
            obstacles = [box((region.n1 * 0.35, mid), (region.height * 0.7, 4.0))]  # a gap at the north
        west = Region(region.n0 + 5, region.n1 - 5, region.e0 + 5, mid - 20)
        east = Region(region.n0 + 5, region.n1 - 5, mid + 20, region.e1 - 5)
        return Layout(obstacles, start_zone=west, target_zones={-1: east})

    monkeypatch.setitem(fam_mod.FAMILIES, "probe", sometimes_closed)
    monkeypatch.setitem(fam_mod.DEFAULT_EXTENT, "probe", (60.0, 120.0))
    scn = generate_world("probe", 0, n_targets=1)
    assert len(calls) == 2 and "(draw 2)" in scn.description
    assert check_feasible(scn).feasible

    def always_closed(rng, region: Region) -> Layout:
        calls.clear()  # sometimes_closed with its first (closed) draw, every time
        return sometimes_closed(rng, region)

    monkeypatch.setitem(fam_mod.FAMILIES, "probe", always_closed)
    with pytest.raises(WorldError, match=r"no feasible world in 3 draws \(last draw: no path"):
        generate_world("probe", 0, n_targets=1, max_tries=3)


def test_generate_errors():
    with pytest.raises(WorldError, match="unknown world family 'trapz'"):
        generate_world("trapz", 1)
    with pytest.raises(WorldError, match="seed"):
        generate_world("bars", -1)
    with pytest.raises(WorldError, match="n_targets"):
        generate_world("bars", 1, n_targets=0)


# ----------------------------------------------------------------------- round trip ---
@pytest.mark.parametrize("name", ["training", "single-target", "multi-target"])
def test_toml_round_trip_bundled(name, tmp_path):
    scn = load_scenario(name)
    assert _same(load_scenario(write_scenario_toml(scn, tmp_path / "x.toml")), scn)


def test_toml_round_trip_odd_values(tmp_path):
    base = _open_world(
        [{"kind": "polygon", "points": [[5.0, 5.0], [5.0, 9.5], [8.123456789, 7.0]]},
         {"kind": "circle", "center": [50.0, 50.0], "radius": 0.1 + 0.2},
         {"kind": "box", "center": [20.0, 70.0], "size": [1e-3, 3.0], "angle_deg": -17.5}],
    )
    odd = dataclasses.replace(
        base, description='quotes " and \\ backslash, tab\t, newline\n, unicode Ø, del \x7f',
        current_north=-0.25, current_east=1e-7, start_random=True, walls=False,
    )
    back = load_scenario(write_scenario_toml(odd, tmp_path / "odd.toml"))
    assert _same(back, odd)
    rnd = dataclasses.replace(base, target_points=None, target_random=4, target_min_clearance=2.5,
                              start_north=None, start_east=None, start_heading_deg=None, start_random=True)
    assert _same(load_scenario(write_scenario_toml(rnd, tmp_path / "rnd.toml")), rnd)


# -------------------------------------------------------------------------- sampler ---
def test_sampler_deterministic_and_order_free():
    a = WorldSampler({"piers": 1, "traps": 1}, seed=5, n_targets=1, current_max=0.3)
    b = WorldSampler({"piers": 1, "traps": 1}, seed=5, n_targets=1, current_max=0.3)
    d0, d1 = a.sample(), a.sample()
    assert b.draw(1).scenario == d1.scenario  # index 1 without drawing index 0 first
    assert b.draw(0).scenario == d0.scenario
    for d in (d0, d1):
        assert d.family in ("piers", "traps")
        assert d.scenario == generate_world(d.family, d.seed, 1, current=d.current)
        assert math.hypot(*d.current) <= 0.3 + 0.01
        assert d.targets.shape == (1, 2) and d.plant_parameters["obstacles"] == d.scenario.obstacles_string()
        assert d.plant_parameters["initial_north"] == d.start[0]
        assert d.plant_parameters["initial_psi"] == pytest.approx(math.radians(d.start[2]))
    from mapless.worlds import HELD_OUT_SEEDS

    assert d0.seed >= HELD_OUT_SEEDS and d1.seed >= HELD_OUT_SEEDS  # evaluation seeds stay unseen
    c = WorldSampler({"piers": 1, "traps": 1}, seed=6, n_targets=1)
    assert c.draw(0).scenario != d0.scenario
    a.load_state_dict({"index": 1})
    assert a.sample().scenario == d1.scenario


def test_sampler_mixture():
    assert parse_mixture("bars:3, rocks") == {"bars": 0.75, "rocks": 0.25}
    assert parse_mixture(["slalom", "slalom", "traps"]) == pytest.approx({"slalom": 2 / 3, "traps": 1 / 3})
    assert parse_mixture({"mixed": 2.0, "rocks": 0.0}) == {"mixed": 1.0}
    for bad, msg in (("bars,lava", "unknown world family 'lava'"), ("bars:x", "not a number"),
                     ({"bars": 0}, "weight > 0"), ({"bars": -1}, ">= 0")):
        with pytest.raises(WorldError, match=msg):
            parse_mixture(bad)
    # the family draw follows the weights (draw(i)'s family is cheap to inspect via its rng)
    s = WorldSampler("bars:3,rocks:1", seed=0)
    picks = [s._names[int(np.random.default_rng(np.random.SeedSequence(0, spawn_key=(i,))).choice(2, p=s._p))]
             for i in range(400)]
    assert 0.65 < picks.count("bars") / 400 < 0.85


# ------------------------------------------------------------------------------ CLI ---
def test_cli_generate(tmp_path, capsys):
    from mapless.worlds_cli import register

    parser = argparse.ArgumentParser(prog="mapless")
    register(parser.add_subparsers(dest="command"))
    out = tmp_path / "w.toml"
    args = parser.parse_args(["world", "generate", "--family", "slalom", "--seed", "2", "--out", str(out),
                              "--targets", "1", "--current", "0.1", "-0.2"])
    assert args.func(args) == 0
    scn = load_scenario(out)
    assert _same(scn, generate_world("slalom", 2, n_targets=1, current=(0.1, -0.2)))
    assert str(out) in capsys.readouterr().out
    with pytest.raises(SystemExit):
        parser.parse_args(["world", "generate", "--family", "lava", "--seed", "2", "--out", str(out)])


def test_clearance_is_the_shell_at_any_heading():
    d = vehicle_dimensions()
    assert feasibility_clearance() == pytest.approx(d["shell_radius"] + d["length"] / 2 - d["hull_radius"])
