"""One episode flown through SITL (`mapless sitl`: plant-server and controller as two processes
over MAVLink, lockstep) and through `mapless eval`'s batch path takes the same path, bit for bit,
with the shipped policy straight at the targets (multi-target) and through the navigation stack
(--nav stack, single-target), in still water and under a current.

Same scenario, start and targets, no sensor noise. The batch path models what the link carries
and what the controller makes of it (EvalSpec.mavlink, mapless/evaluation/over_mavlink.py:
DISTANCE_SENSOR centimetres, float32 LOCAL_POSITION_NED and ATTITUDE, the controller's Kalman
filter, MANUAL_CONTROL per mille); the controller is given the scenario as its mission file, as
the batch path has it (targets in metres and the operating area; a mission downloaded over
MAVLink carries its waypoints, and the fence that follows it its vertices, in 1e-7 degrees:
tests/test_fence_mavlink.py). Without that model the two part
after the first step (test_without_the_link_...): the comparison is sharp enough to see one
per mille of thrust.

Under a current the controller's safety filter assumes its own estimate of it
(controller/current_estimate.py); the batch path runs the same estimator, fed the same samples
and commands. The case: single-target under 0.5 m/s to the north, where the safety filter
acts and the estimate, not the true current, decides the path (the batch path given the true
current parts from SITL: test_the_true_current_...).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mapless.evaluation.runner import EvalSpec, evaluate
from mapless.mavlink import wire
from mapless.mavlink.sitl import run_sitl
from mapless.plant.scenario import load_scenario
from mapless.vehicle import SURGE_CMD_RANGE, YAW_CMD_RANGE

REPO = Path(__file__).resolve().parent.parent
SHIPPED = REPO / "controller" / "policies" / "default.onnx"
# (scenario, the controller's navigation flags, current north, east m/s): ten targets straight
# at each (the mission's target switching), one target through the stack (its behaviours,
# RECOVER among them), and that one under a cross current (the current's estimator)
CASES = {"none": ("multi-target", ["--no-route"], (0.0, 0.0)),
         "stack": ("single-target", ["--nav", "stack"], (0.0, 0.0)),
         "stack-current": ("single-target", ["--nav", "stack"], (0.5, 0.0))}

needs_policy = pytest.mark.skipif(not SHIPPED.exists(), reason="controller/policies/default.onnx is not there")


def _scenario(nav: str):
    scenario, _, current = CASES[nav]
    return load_scenario(scenario).with_current(*current)


def _eval(nav: str, mavlink: bool, navigation_current: str = "estimated"):
    stack = nav.startswith("stack")
    spec = EvalSpec(scenario=_scenario(nav), policy=str(SHIPPED), episodes=1, seed=0, jitter_m=0.0,
                    jitter_deg=0.0, sonar_noise_std=0.0, record=1, optimum=False,
                    route={} if stack else None, navigation="stack" if stack else "routing",
                    mavlink=mavlink, navigation_current=navigation_current)
    _, (episode,) = evaluate(spec, workers=1)
    return episode


@pytest.fixture(scope="module", params=sorted(CASES))
def flown(request, tmp_path_factory):
    """(nav, SITL summary, plant ground truth, controller summary) of one lockstep SITL run."""
    nav = request.param
    flags = CASES[nav][1]
    scn = _scenario(nav)
    out = tmp_path_factory.mktemp(f"sitl-{nav}")
    s = run_sitl(scn, str(SHIPPED), out_dir=str(out), show_progress=False, png=False,
                 controller_extra=["--mission", str(scn.path), *flags])
    return nav, s, json.loads(Path(s["plant_json"]).read_text()), json.loads(Path(s["controller_json"]).read_text())


def _track(plant: dict) -> np.ndarray:
    return np.column_stack([plant["trajectory"]["north"], plant["trajectory"]["east"]])


@needs_policy
def test_sitl_and_eval_fly_the_same_path(flown):
    nav, s, plant, ctrl = flown
    ep = _eval(nav, mavlink=True)
    sitl, batch = _track(plant), np.asarray(ep.trajectory)
    # the episode ends on the step that decides it; SITL then flies the controller's last
    # command(s) (zero thrust, the disarm) before the vehicle stops: its track is longer
    assert len(batch) == ep.steps + 1 and len(sitl) >= len(batch), (len(sitl), len(batch))
    np.testing.assert_array_equal(sitl[: len(batch)], batch)
    assert ep.targets_reached == s["targets_reached"] and (ep.outcome == "collision") == s["collided"]
    assert (ep.outcome == "success") == (s["mission_state"] == "complete"), (ep.outcome, s["mission_state"])
    if nav.startswith("stack"):  # the behaviour's states and transitions, tick for tick
        assert ep.navigation["transitions"] and ep.navigation["transitions"] == ctrl["navigation"]["transitions"]
        assert ep.navigation["ticks"] == ctrl["navigation"]["ticks"]


@needs_policy
def test_without_the_link_the_batch_path_parts_from_sitl(flown):
    nav, _, plant, _ = flown
    sitl, batch = _track(plant), np.asarray(_eval(nav, mavlink=False).trajectory)
    assert np.array_equal(sitl[0], batch[0])  # the same start
    assert not np.array_equal(sitl[1], batch[1])  # MANUAL_CONTROL's per mille already moves the first step


@needs_policy
@pytest.mark.parametrize("flown", ["stack-current"], indirect=True)
def test_the_true_current_is_not_what_sitl_flies_on(flown):
    nav, _, plant, _ = flown
    ep = _eval(nav, mavlink=True, navigation_current="oracle")
    assert ep.navigation["safety_ticks"] > 0  # the safety filter acts here, so the current it assumes matters
    sitl, batch = _track(plant), np.asarray(ep.trajectory)
    n = min(len(sitl), len(batch))
    assert not np.array_equal(sitl[:n], batch[:n])


def test_sonar_on_the_link_is_what_the_two_ends_make_of_it():
    ranges = np.array([0.0, -1.0, 0.004999, 0.005, 0.015, 7.125, 7.135, 12.3456, 19.994, 19.995, 19.999, 20.0, 25.0,
                       math.inf, math.nan])
    one_by_one = [wire.sonar_m(wire.sonar_cm(r)) for r in ranges]
    assert wire.sonar_on_link(ranges).tolist() == one_by_one
    assert one_by_one[-3:] == [20.0, 20.0, 20.0]  # beyond the range and no reading: free to 20 m


def test_commands_on_the_link_are_what_the_vehicle_applies():
    rng = np.random.default_rng(3)
    actions = np.concatenate([rng.uniform(-1.2, 1.2, (500, 2)), [[0.0005, -0.0005], [0.0015, 0.1235], [-0.3, 2.0]]])
    one_by_one = [[wire.stick_command(wire.stick(a), SURGE_CMD_RANGE), wire.stick_command(wire.stick(b), YAW_CMD_RANGE)]
                  for a, b in actions]
    assert wire.action_on_link(actions).tolist() == one_by_one
    assert wire.stick(0.0005) == 0 and wire.stick(0.0015) == 2 and wire.stick(-2.0) == -1000  # half to even
