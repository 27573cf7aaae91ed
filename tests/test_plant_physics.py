"""Physics of the C core (Eq. 1-9): calibrated speeds and turns, symmetry, decay, current."""
import numpy as np
import pytest

from plant_helpers import open_water, run


def test_full_thrust_settles_near_two_metres_per_second():
    plant = open_water()
    out = run(plant, 1.0, 0.0, 90)
    u = out[:, plant.index["u"]]
    assert u[-1] == pytest.approx(2.0, abs=0.05)
    assert abs(u[-1] - u[-20]) < 1e-3  # settled


def test_full_yaw_at_cruise_turns_with_about_ten_metre_radius():
    plant = open_water()
    out = run(plant, 1.0, 1.0, 180)[-120:]  # the last minute, steady circle
    n, e = out[:, plant.index["north"]], out[:, plant.index["east"]]
    # least-squares circle: n^2 + e^2 = 2 a n + 2 b e + c
    A = np.column_stack([2 * n, 2 * e, np.ones_like(n)])
    a, b, c = np.linalg.lstsq(A, n**2 + e**2, rcond=None)[0]
    radius = np.hypot(n - a, e - b)
    assert radius.mean() == pytest.approx(10.0, abs=0.5)
    assert radius.std() < 0.1


def test_straight_run_keeps_sway_and_yaw_rate_zero():
    plant = open_water(initial_psi=0.7)
    out = run(plant, 0.8, 0.0, 60)
    assert np.abs(out[:, plant.index["v"]]).max() < 1e-12
    assert np.abs(out[:, plant.index["r"]]).max() < 1e-12
    assert np.abs(out[:, plant.index["psi"]] - 0.7).max() < 1e-12


def test_mirrored_commands_give_a_mirrored_path():
    a, b = open_water(), open_water()
    oa, ob = run(a, 0.7, 0.4, 60), run(b, 0.7, -0.4, 60)
    i = a.index
    np.testing.assert_allclose(oa[:, i["north"]], ob[:, i["north"]], atol=1e-9)
    np.testing.assert_allclose(oa[:, i["east"]], -ob[:, i["east"]], atol=1e-9)
    np.testing.assert_allclose(oa[:, i["psi"]], -ob[:, i["psi"]], atol=1e-12)
    np.testing.assert_allclose(oa[:, i["thrust_port"]], ob[:, i["thrust_starboard"]], atol=1e-12)


def test_without_thrust_the_speed_decays():
    plant = open_water(initial_u=2.0)
    u = run(plant, 0.0, 0.0, 60)[:, plant.index["u"]]
    assert np.all(np.diff(u) < 0)
    assert u[-1] < 0.3


def test_without_thrust_the_vehicle_ends_up_drifting_with_the_current():
    plant = open_water(initial_u=1.5, initial_psi=0.3)
    current = (-0.25, 0.1)
    out = run(plant, 0.0, 0.0, 300, current=current)
    i = plant.index
    psi = out[-1, i["psi"]]
    # ground velocity in the earth frame, R(psi) nu, Eq. (1)
    vn = np.cos(psi) * out[-1, i["u"]] - np.sin(psi) * out[-1, i["v"]]
    ve = np.sin(psi) * out[-1, i["u"]] + np.cos(psi) * out[-1, i["v"]]
    assert vn == pytest.approx(current[0], abs=2e-3)
    assert ve == pytest.approx(current[1], abs=2e-3)
    drift = out[-1, [i["north"], i["east"]]] - out[-21, [i["north"], i["east"]]]
    np.testing.assert_allclose(drift / 10.0, current, atol=5e-3)


def test_halving_the_internal_step_moves_the_60_s_position_by_under_a_centimetre():
    coarse, fine = open_water(), open_water(internal_step=0.01)
    commands = [(1.0, 0.0, 10), (0.6, 1.0, 20), (1.0, -0.5, 30)]
    for surge, yaw, seconds in commands:
        oc = run(coarse, surge, yaw, seconds, substeps=25)
        of = run(fine, surge, yaw, seconds, substeps=50)
    i = coarse.index
    d = np.hypot(oc[-1, i["north"]] - of[-1, i["north"]], oc[-1, i["east"]] - of[-1, i["east"]])
    assert d < 0.01


def test_propellers_saturate_at_ten_kilogram_force():
    plant = open_water()
    out = run(plant, 1.0, 1.0, 1)
    i = plant.index
    assert out[-1, i["thrust_port"]] == pytest.approx(98.0665)
    assert out[-1, i["thrust_starboard"]] == pytest.approx(0.0)
    out = run(plant, -0.2, 0.0, 1)
    assert out[-1, i["thrust_port"]] == pytest.approx(-0.2 * 98.0665)
