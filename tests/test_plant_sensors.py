"""Sonars, collision (safety shell) and arrival (hull) of the C core."""
import numpy as np
import pytest

from mapless.plant.batch import BatchPlant
from mapless.plant.native import variable
from plant_helpers import run

SONAR_X = variable("sonar_x").start
HULL_R = variable("hull_radius").start
SHELL_R = variable("shell_radius").start
HALF = 0.5 * variable("length").start - HULL_R  # half-length of the capsule's segment


def plant_at(north, east, psi, obstacles="", walls=False, **params):
    p = BatchPlant(1, {"walls": walls, "world_north": 180.0, "world_east": 360.0, "obstacles": obstacles,
                       "initial_north": north, "initial_east": east, "initial_psi": psi, **params})
    p.init()
    return p


def outputs(p):
    return dict(zip(p.output_names, p.outputs(np.zeros((1, 7)))[0]))


def test_a_ray_to_a_wall_reads_its_distance():
    p = plant_at(170.0, 100.0, 0.0, walls=True, **{"sonar_bearing_deg[1]": 0.0, "sonar_width_deg[1]": 0.0})
    assert outputs(p)["sonar_range[1]"] == pytest.approx(180.0 - 170.0 - SONAR_X, abs=1e-12)
    # the same wall seen at 60 degrees: the slant distance
    assert p.sonar_range(0, 0, 170.0, 100.0, np.radians(60)) == pytest.approx(
        (10.0 - SONAR_X * np.cos(np.radians(60))) / np.cos(np.radians(60)), abs=1e-9)


def test_nothing_is_seen_beyond_twenty_metres():
    p2 = plant_at(50.0, 50.0, 0.0, obstacles="circle 72.0 50 1.0")  # nearest point 20.4 m from the sonar
    assert [p2.sonar_range(0, i, 50.0, 50.0, 0.0) for i in range(10)] == [20.0] * 10
    p3 = plant_at(50.0, 50.0, 0.0, obstacles="circle 69.1 50 1.0")  # now 17.5 m from the sonar
    assert p3.sonar_range(0, 4, 50.0, 50.0, 0.0) == pytest.approx(69.1 - 1.0 - 50.0 - SONAR_X)


def test_cones_see_a_thin_obstacle_between_two_sonars_centrelines():
    # default layout: sonars 5 and 6 point 10 deg to port and starboard, 20 deg wide each
    post = "circle 60.6 50.0 0.15"  # dead ahead, 10 m from the sonar, on neither centreline
    cones = plant_at(50.0, 50.0, 0.0, obstacles=post)
    r = [cones.sonar_range(0, i, 50.0, 50.0, 0.0) for i in range(10)]
    assert r[4] == pytest.approx(10.0 - 0.15, abs=1e-9) and r[5] == pytest.approx(10.0 - 0.15, abs=1e-9)
    assert all(x == 20.0 for k, x in enumerate(r) if k not in (4, 5))
    rays = plant_at(50.0, 50.0, 0.0, obstacles=post, **{f"sonar_width_deg[{i}]": 0.0 for i in range(1, 11)})
    assert [rays.sonar_range(0, i, 50.0, 50.0, 0.0) for i in range(10)] == [20.0] * 10


def test_cone_sees_the_nearest_point_of_a_wall_inside_it():
    # a wall 5 m to starboard; sonar 10 points 90 deg to starboard (cone 80..100 deg)
    p = plant_at(50.0, 50.0, 0.0, obstacles="box 50 55.05 40 0.1")
    assert p.sonar_range(0, 9, 50.0, 50.0, 0.0) == pytest.approx(5.0, abs=1e-9)
    # sonar 8 (cone 40..60 deg): nearest point of the wall inside the cone is on its 60 deg edge
    assert p.sonar_range(0, 7, 50.0, 50.0, 0.0) == pytest.approx(5.0 / np.cos(np.radians(30)), abs=1e-9)


def test_sonar_noise_and_dropouts_are_seeded():
    args = dict(obstacles="box 50 58 40 2", sonar_noise_std=0.3)
    a, b, c = (plant_at(50.0, 50.0, 0.0, seed=s, **args) for s in (7, 7, 8))
    ra, rb, rc = (run(p, 0.0, 0.0, 5)[:, p.sonar_columns] for p in (a, b, c))
    np.testing.assert_array_equal(ra, rb)
    assert not np.array_equal(ra, rc)
    assert np.all((ra >= 0) & (ra <= 20))
    d = plant_at(50.0, 50.0, 0.0, obstacles="box 50 58 40 2", sonar_dropout=1.0)
    assert np.all(run(d, 0.0, 0.0, 2)[:, d.sonar_columns] == 20.0)


def test_sonars_are_sampled_at_two_hertz():
    p = plant_at(50.0, 50.0, 0.0, obstacles="box 62 50 2 40", initial_u=2.0)
    x = np.zeros((1, 7))
    readings = [p.step(x, 5)[0, p.sonar_columns[4]] for _ in range(25)]  # 0.1 s per call
    changes = [k for k in range(1, 25) if readings[k] != readings[k - 1]]
    assert changes == [4, 9, 14, 19, 24]  # every 0.5 s


@pytest.mark.parametrize("obstacle, gap_ok, gap_hit", [
    # box side: the box's south face is `gap` north of the hull's tip
    ("box {n} 50 2 10", 0.55, 0.45),
    # circle ahead
    ("circle {n} 50 1", 0.55, 0.45),
    # polygon edge (a triangle with its base facing the vehicle)
    ("polygon {n0} 45 {n0} 55 {n1} 50", 0.55, 0.45),
])
def test_shell_touches_box_circle_and_polygon(obstacle, gap_ok, gap_hit):
    tip = 50.0 + HALF  # the capsule's segment ends here; the shell extends SHELL_R beyond
    for gap, expect in ((gap_ok, 0), (gap_hit, 1)):
        face = tip + gap
        text = obstacle.format(n=face + 1.0, n0=face, n1=face + 5.0)
        p = plant_at(50.0, 50.0, 0.0, obstacles=text)
        o = outputs(p)
        assert o["collided"] == expect, (text, o["clearance"])
        assert o["clearance"] == pytest.approx(gap - HULL_R, abs=1e-9)


def test_shell_touches_a_box_corner_and_a_polygon_vertex():
    # a box rotated 45 degrees presents its corner to the bow
    for gap, expect in ((0.55, 0), (0.45, 1)):
        c = 50.0 + HALF + gap + np.sqrt(2)  # corner at the gap; half-diagonal of a 2x2 box
        p = plant_at(50.0, 50.0, 0.0, obstacles=f"box {c} 50 2 2 45")
        assert outputs(p)["collided"] == expect
        v = 50.0 + HALF + gap
        q = plant_at(50.0, 50.0, 0.0, obstacles=f"polygon {v} 50 {v + 3} 48 {v + 3} 52")
        assert outputs(q)["collided"] == expect


def test_walls_collide_with_the_shell():
    p = plant_at(179.0 - HALF - 0.45, 100.0, 0.0, walls=True)  # 0.45 + 1 m... shell reaches 0.5 past the tip
    o = outputs(p)
    assert o["clearance"] == pytest.approx(180.0 - (179.0 - 0.45) - HULL_R, abs=1e-9)
    q = plant_at(180.0 - HALF - 0.45, 100.0, 0.0, walls=True)
    assert outputs(q)["collided"] == 1


def test_no_tunnelling_through_a_thin_wall_at_top_speed():
    wall = "box 70 50 0.2 30"  # 0.2 m thick, across the path
    p = plant_at(50.0, 50.0, 0.0, obstacles=wall, initial_u=2.0)
    out = run(p, 1.0, 0.0, 20)
    assert out[-1, p.index["collided"]] == 1
    # and even a faster vehicle (half the drag, 2.8 m/s) cannot skip it
    q = plant_at(50.0, 50.0, 0.0, obstacles=wall, initial_u=2.8, X_uu=-22.0)
    assert run(q, 1.0, 0.0, 20)[-1, q.index["collided"]] == 1


def test_target_counts_only_when_the_hull_overlaps_it():
    def reached(gap):
        p = plant_at(50.0, 50.0, 0.0)
        x = np.zeros((1, 7))
        x[0, 4:7] = (50.0 + HALF + HULL_R + gap + 1.0, 50.0, 1.0)  # target circle 1 m radius, `gap` past the hull
        return p.step(x, 1)[0, p.index["target_reached"]]

    assert reached(-0.01) == 1
    assert reached(+0.01) == 0  # inside the safety shell, but not touching the hull
    # the latch clears when the target changes
    p = plant_at(50.0, 50.0, 0.0)
    x = np.zeros((1, 7))
    x[0, 4:7] = (50.0, 50.0, 2.0)
    assert p.step(x, 1)[0, p.index["target_reached"]] == 1
    x[0, 4:7] = (100.0, 50.0, 2.0)
    assert p.step(x, 1)[0, p.index["target_reached"]] == 0


def test_collision_latches():
    p = plant_at(50.0, 50.0, 0.0, obstacles="box 53 50 2 2")
    ahead = run(p, 1.0, 0.0, 3)
    back = run(p, -0.2, 0.0, 30)  # backs away: the shell no longer touches, the flag stays
    c = np.concatenate([ahead, back])[:, p.index["collided"]]
    first = int(np.argmax(c))
    assert c[first] == 1 and np.all(c[first:] == 1)
    assert back[-1, p.index["clearance"]] > SHELL_R
