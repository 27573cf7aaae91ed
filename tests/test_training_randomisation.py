"""Domain randomisation in training (training/randomisation.py): the current's law over many
episodes, its variation reaching the plant, the sensors' noise and dropouts, starts beside walls,
and the same episodes for the same seed."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

pytest.importorskip("gymnasium")

from mapless.plant.scenario import load_scenario, vehicle_dimensions  # noqa: E402
from mapless.training.env import VectorAUVEnv  # noqa: E402
from mapless.training.randomisation import (CURRENT_PERIOD_S, INS_NOISE_AT_SCALE_1, WALL_START_BAND_M,  # noqa: E402
                                            CurrentLaw, Randomisation, draw_current)

ALL_ON = Randomisation(random_current=0.75, current_variation=0.3, random_sonar_noise=0.3, random_sonar_dropout=0.2,
                       random_ins_noise=1.0, wall_starts=0.5)


def test_current_law_speeds_and_directions_over_many_episodes():
    law = Randomisation(random_current=0.75)
    rng = np.random.default_rng(5)
    drawn = [draw_current(law, rng) for _ in range(20_000)]
    speed = np.array([math.hypot(c.north, c.east) for c in drawn])
    direction = np.array([math.atan2(c.east, c.north) % (2 * math.pi) for c in drawn])
    assert speed.max() <= 0.75 and speed.min() >= 0.0
    # speed uniform in [0, 0.75], direction uniform on the circle (Kolmogorov-Smirnov; 20000 draws
    # detect a departure of ~1 % of the CDF)
    assert stats.kstest(speed, stats.uniform(0.0, 0.75).cdf).pvalue > 1e-3
    assert stats.kstest(direction, stats.uniform(0.0, 2 * math.pi).cdf).pvalue > 1e-3
    # and not some other law: a current uniform over the disc has speeds ~ sqrt(U), which the test tells apart
    assert stats.kstest(0.75 * np.sqrt(rng.uniform(size=20_000)), stats.uniform(0.0, 0.75).cdf).pvalue < 1e-6
    # each quadrant a quarter, every speed third a third
    np.testing.assert_allclose(np.histogram(direction, bins=4, range=(0, 2 * math.pi))[0] / 20_000, 0.25, atol=0.02)
    np.testing.assert_allclose(np.histogram(speed, bins=3, range=(0, 0.75))[0] / 20_000, 1 / 3, atol=0.02)


def test_varying_current_law():
    rng = np.random.default_rng(1)
    for _ in range(200):
        c = draw_current(Randomisation(random_current=0.75, current_variation=0.4), rng)
        assert CURRENT_PERIOD_S[0] <= c.period_s <= CURRENT_PERIOD_S[1] and 0 <= c.phase <= 2 * math.pi
        t = np.linspace(0.0, c.period_s, 400)
        s = np.array([math.hypot(*c.at(x)) for x in t])
        mean = math.hypot(c.north, c.east)
        assert s.max() == pytest.approx(1.4 * mean, rel=1e-3) and s.min() == pytest.approx(0.6 * mean, rel=1e-3)
        # the direction stays
        n, e = c.at(0.3 * c.period_s)
        assert abs(n * c.east - e * c.north) < 1e-12


def test_the_env_flies_the_drawn_current_step_by_step():
    env = VectorAUVEnv("training", 8, seed=2, randomisation=Randomisation(random_current=0.75, current_variation=0.5))
    env.reset()
    for _ in range(30):
        env.step(np.tile([0.5, 0.0], (8, 1)))
    for ep in env.episodes:
        law = CurrentLaw(*ep.current_law)
        assert (law.north, law.east) == ep.current and math.hypot(*ep.current) <= 0.75
        for k, row in enumerate(ep.inputs):  # the current columns of every applied input row
            np.testing.assert_allclose(row[2:4], law.at(k * 0.5), rtol=0, atol=1e-15)
        speeds = [math.hypot(*r[2:4]) for r in ep.inputs]
        assert max(speeds) > min(speeds)  # it varies in 15 s (the period is 60 to 600 s, amplitude 0.5)


def test_the_env_draws_the_same_episodes_for_a_seed():
    def run(seed):
        env = VectorAUVEnv("training", 6, seed=seed, randomisation=ALL_ON)
        obs = [env.reset()[0]]
        for _ in range(25):
            obs.append(env.step(np.tile([0.6, 0.2], (6, 1)))[0])
        eps = [(ep.pose, ep.seed, ep.current, ep.current_law, sorted(ep.sensors.items())) for ep in env.episodes]
        return np.array(obs), eps

    a, b, c = run(11), run(11), run(12)
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1] == b[1]
    assert a[1] != c[1] and not np.array_equal(a[0], c[0])


def test_sensor_noise_is_drawn_per_episode_and_reaches_the_plant():
    """Held at rest beside walls, each vehicle's INS error has the drawn standard deviation and its
    sonars drop returns at the drawn rate."""
    law = Randomisation(random_ins_noise=1.0, random_sonar_dropout=0.6, wall_starts=1.0)
    env = VectorAUVEnv("training", 12, seed=4, randomisation=law)
    env.reset()
    ix = env.plant.index
    err, drop, seen = [[] for _ in range(12)], np.zeros(12), np.zeros(12)
    for _ in range(80):
        env.step(np.zeros((12, 2)))
        out = env._out
        for i in range(12):
            err[i].append(out[i, ix["ins_north"]] - out[i, ix["north"]])
            n, e, psi = out[i, ix["north"]], out[i, ix["east"]], out[i, ix["psi"]]
            clean = np.array([env.plant.sonar_range(i, k, n, e, psi) for k in range(10)])
            hits = clean < 19.0
            seen[i] += hits.sum()
            drop[i] += (out[i, env.plant.sonar_columns][hits] >= 20.0).sum()
    stds = [ep.sensors["ins_pos_std"] for ep in env.episodes]
    assert len(set(stds)) == 12 and max(stds) <= INS_NOISE_AT_SCALE_1["ins_pos_std"]
    for i, ep in enumerate(env.episodes):
        assert ep.sensors["ins_psi_std"] / ep.sensors["ins_pos_std"] == pytest.approx(0.02 / 0.5)
        assert np.std(err[i]) == pytest.approx(ep.sensors["ins_pos_std"], rel=0.35, abs=0.02)
        assert seen[i] > 40  # beside a wall: some beams see it
        p = ep.sensors["sonar_dropout"]
        assert drop[i] / seen[i] == pytest.approx(p, abs=4 * math.sqrt(p * (1 - p) / seen[i]) + 0.03)


def test_wall_starts_share_and_clearance():
    scn = load_scenario("training")
    shell = vehicle_dimensions()["shell_radius"]
    env = VectorAUVEnv(scn, 50, seed=9, randomisation=Randomisation(wall_starts=0.5))
    near = 0
    for k in range(6):
        env.reset(seed=100 + k)
        for ep in env.episodes:
            c = scn.hull_axis_clearance(ep.pose[0], ep.pose[1], math.degrees(ep.pose[2]))
            assert c > shell  # never touching
            default = (ep.pose[0], ep.pose[1]) == (scn.start_north, scn.start_east)
            if not default:
                assert c <= shell + WALL_START_BAND_M + 1e-9
                near += 1
    assert 0.4 < near / 300 < 0.6


def test_laws_refuse_bad_ranges():
    with pytest.raises(ValueError, match="wall_starts"):
        Randomisation(wall_starts=1.5)
    with pytest.raises(ValueError, match="random_sonar_dropout"):
        Randomisation(random_sonar_dropout=float("nan"))
    with pytest.raises(ValueError, match="random_current and randomisation"):
        VectorAUVEnv("training", 2, random_current=0.5, randomisation=Randomisation(random_current=0.5))


def test_a_new_episode_starts_at_rest_in_its_own_current():
    """The first INS sample of an episode is taken at the plant's reset: at rest, its velocity over
    ground is the new episode's current (in the body frame), not the one the vehicle flew before."""
    from mapless.controller import contract
    from mapless.plant.scenario import parse_scenario

    scn = parse_scenario({
        "format": 1, "name": "short", "world": {"north": 200.0, "east": 200.0, "walls": False},
        "start": {"north": 100.0, "east": 100.0, "heading_deg": 30.0},
        "targets": {"radius": 3.0, "points": [[190.0, 190.0]], "min_clearance": 0.0},
        "episode": {"max_steps_per_target": 3}, "obstacles": [],
    }, "short")
    env = VectorAUVEnv(scn, 4, seed=6, randomisation=Randomisation(random_current=0.75))
    obs, _ = env.reset()
    for k in range(7):  # episodes of 3 steps: new ones after steps 3 and 6
        if k in (0, 3, 6):
            cur = np.array([ep.current for ep in env.episodes])
            x, y = contract.current_in_body(cur[:, 0], cur[:, 1], math.radians(30.0))
            np.testing.assert_allclose(obs[:, 12], x, atol=1e-6)
            np.testing.assert_allclose(obs[:, 13], y, atol=1e-6)
        obs, *_, info = env.step(np.zeros((4, 2)))
        assert info["done"].all() == (k in (2, 5))
