"""controller/current_estimate.py: the water current estimated from the INS and the commands,
on trajectories flown by the C core (the batch plant) under a known current."""
import json
import math
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from mapless.controller.current_estimate import SURGE_TIME_S, CurrentEstimator
from mapless.plant.native import variable

sys.path.insert(0, str(Path(__file__).parent))
from plant_helpers import open_water  # noqa: E402

INS = ("ins_north", "ins_east", "ins_psi", "ins_u", "ins_v", "ins_r")
NOISY_INS = {"ins_pos_std": 0.5, "ins_psi_std": 0.01, "ins_vel_std": 0.05, "ins_r_std": 0.005}  # mapless sitl --ins-noise


def fly(current, commands, seconds=90.0, seed=0, estimator=CurrentEstimator):
    """The plant flown for `seconds` under `current`, the command (surge, yaw) = commands(k, rng)
    held for each 0.5 s control step, and the estimator fed every 0.1 s INS sample as the
    controller feeds it. Returns [(t, estimate (north, east), std (north, east))]."""
    plant = open_water(**NOISY_INS)
    rng = np.random.default_rng(seed)
    x = np.zeros((1, 7))
    x[0, 2:4] = current
    est = estimator()
    history = []
    cmd = (0.0, 0.0)
    for k in range(int(seconds / 0.5)):
        cmd = commands(k, rng, cmd)
        x[0, 0:2] = cmd
        est.command(*cmd)
        for j in range(5):  # the INS's 10 Hz within the step
            out = plant.step(x, 5)[0]
            est.update(k * 0.5 + (j + 1) * 0.1, [out[plant.index[c]] for c in INS])
            history.append((k * 0.5 + (j + 1) * 0.1, est.current(), est.std()))
    plant.close()
    return history


def manoeuvres(k, rng, cmd):
    """A new random surge (astern included) and turn every 5 s: the speed through the water
    changes often, the case a steady-state model gets wrong."""
    return (float(rng.uniform(-0.2, 1.0)), float(rng.uniform(-1.0, 1.0))) if k % 10 == 0 else cmd


def straight(k, rng, cmd):
    return (0.6, 0.0)


def errors_after(history, truth, t0):
    return [math.hypot(c[0] - truth[0], c[1] - truth[1]) for t, c, _ in history if t >= t0]


def test_the_surge_time_constant_is_the_c_cores():
    m, xu, f = (variable(n).start for n in ("mass", "X_udot", "thrust_max"))
    assert SURGE_TIME_S == pytest.approx((m - xu) / (2 * f), rel=1e-9)


@pytest.mark.parametrize("current", [(-0.25, 0.0), (0.3, 0.2), (0.0, 0.5)])
@pytest.mark.parametrize("commands", [manoeuvres, straight])
def test_converges_to_a_constant_current_within_30_s(current, commands):
    history = fly(current, commands)
    assert max(errors_after(history, current, 30.0)) < 0.06
    _, _, std = history[-1]
    assert max(std) < 0.05  # and says it is that sure


@pytest.mark.parametrize("commands", [manoeuvres, straight, lambda k, rng, cmd: (0.0, 0.0)])
def test_still_water_reads_about_zero(commands):
    history = fly((0.0, 0.0), commands, seed=3)
    assert max(errors_after(history, (0.0, 0.0), 30.0)) < 0.06


def test_the_first_order_surge_model_beats_its_steady_state():
    """Half of what the model is for: with w held at the command's steady state (no inertia) the
    estimate under manoeuvres is off by several times more."""
    class SteadyState(CurrentEstimator):
        def _predict(self, dt):
            super()._predict(dt)
            self.x[0] = self._w_ss

    truth = (-0.25, 0.0)
    model, steady = (float(np.mean(errors_after(fly(truth, manoeuvres, seed=1, estimator=cls), truth, 30.0)))
                     for cls in (CurrentEstimator, SteadyState))
    assert model < 0.03 and steady > 2 * model


def test_disarmed_drift_is_all_current():
    """At rest in the water (no thrust) the vehicle moves with the current: the estimate is its
    drift, whatever the heading."""
    history = fly((0.2, -0.1), lambda k, rng, cmd: (0.0, 0.0), seconds=40.0)
    assert max(errors_after(history, (0.2, -0.1), 20.0)) < 0.04


def test_bad_samples_are_ignored_and_a_gap_restarts_the_surge():
    est = CurrentEstimator()
    est.command(0.5, 0.0)
    est.update(0.0, [0, 0, 0.0, 1.0, 0.0, 0])
    before = (est.current(), est.updates)
    est.update(0.1, [0, 0, float("nan"), 1.0, 0.0, 0])
    assert (est.current(), est.updates) == before
    est.update(10.0, [0, 0, 0.0, 1.0, 0.0, 0])  # 10 s without samples: w from the command's steady state
    w_ss = est._w_ss
    assert est.updates == 2 and abs(est.surge_through_water - w_ss) < 0.3


SHIPPED = Path(__file__).resolve().parent.parent / "controller" / "policies" / "default.onnx"


@pytest.mark.skipif(not SHIPPED.exists(), reason="controller/policies/default.onnx is not there yet")
def test_the_controller_reports_its_estimate_in_json_and_telemetry(tmp_path):
    """SITL under the paper's 0.25 m/s current (south): the controller's --json and its
    NAMED_VALUE_FLOAT cur_n / cur_e to the ground station carry the estimate."""
    from mapless.mavlink import link
    from mapless.mavlink.sitl import run_sitl
    from mapless.plant.scenario import load_scenario

    port = link.free_udp_port()
    gcs = link.connect(f"udpin:127.0.0.1:{port}", 255, 190)
    heard: dict[str, list[float]] = {"cur_n": [], "cur_e": []}
    done = threading.Event()

    def listen():
        while not done.is_set():
            m = gcs.recv_match(type="NAMED_VALUE_FLOAT", blocking=True, timeout=0.2)
            if m is not None and m.name in heard:
                heard[m.name].append(m.value)

    listener = threading.Thread(target=listen, daemon=True)
    listener.start()
    try:
        s = run_sitl(load_scenario("single-target").with_current(-0.25, 0.0), str(SHIPPED), out_dir=str(tmp_path),
                     gcs=f"udpout:127.0.0.1:{port}", show_progress=False, png=False, controller_extra=["--nav", "stack"])
    finally:
        done.set()
        listener.join(5)
        gcs.close()
    assert s["targets_reached"] == 1
    est = json.loads((tmp_path / "controller.json").read_text())["current_estimate"]
    assert math.hypot(est["north"] + 0.25, est["east"]) < 0.05 and max(est["std_north"], est["std_east"]) < 0.05
    assert est["updates"] > 100
    assert heard["cur_n"] and len(heard["cur_n"]) == len(heard["cur_e"])
    assert heard["cur_n"][-1] == pytest.approx(-0.25, abs=0.06) and heard["cur_e"][-1] == pytest.approx(0.0, abs=0.06)
