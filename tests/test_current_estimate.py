"""controller/current_estimate.py: the water current estimated from the INS and the commands,
on trajectories flown by the C core (the batch plant) under a known current."""
import copy
import json
import math
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from mapless.controller import current_estimate
from mapless.controller.contract import STEADY_SURGE_DAMPING, action_to_velocity
from mapless.controller.current_estimate import SURGE_TIME_S, BatchCurrentEstimator, CurrentEstimator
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
    class SteadyState(BatchCurrentEstimator):
        def _predict(self, rows, dt):
            super()._predict(rows, dt)
            self.x[rows, 0] = self.w_ss[rows]

    truth = (-0.25, 0.0)
    model, steady = (float(np.mean(errors_after(fly(truth, manoeuvres, seed=1, estimator=make), truth, 30.0)))
                     for make in (CurrentEstimator, lambda: CurrentEstimator.of(SteadyState(1))))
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
    w_ss = est.lane.w_ss[0]
    assert est.updates == 2 and abs(est.surge_through_water - w_ss) < 0.3


def _random_feed(n: int, steps: int, seed: int):
    """What a fleet's filters get, as (lanes, commands (k, 2)) and (lanes, times (k,), samples
    (k, 6)) events on random subsets of lanes: INS samples 0.1 or 0.5 s apart or odd, repeated,
    after a gap or from the past (restarts), some not finite; commands some not finite."""
    rng = np.random.default_rng(seed)
    t = np.zeros(n)
    for k in range(steps):
        lanes = np.flatnonzero(rng.uniform(size=n) < 0.6)
        cmd = rng.uniform(-1.2, 1.2, (len(lanes), 2))
        if k % 17 == 3 and len(lanes):
            cmd[0, k % 2] = np.nan
        yield "command", lanes, cmd
        lanes = np.flatnonzero(rng.uniform(size=n) < 0.8)
        t[lanes] += rng.choice([0.1, 0.5, 0.73, 0.0, 3.0, -1.0], size=len(lanes), p=[0.4, 0.3, 0.1, 0.1, 0.05, 0.05])
        z = np.column_stack([rng.normal(0, 50, (len(lanes), 2)), rng.uniform(-7, 7, len(lanes)),
                             rng.uniform(-2, 2, (len(lanes), 2)), rng.normal(0, 0.1, len(lanes))])
        if k % 13 == 5 and len(lanes):
            z[0, 2 + k % 3] = np.inf
        yield "sample", lanes, t[lanes].copy(), z


def test_each_lane_of_the_batch_is_exactly_a_one_vehicle_filter():
    """The batch fed on random subsets of lanes (restarts, repeated times, bad samples and
    commands among them) holds in each lane, bit for bit, what a CurrentEstimator (the
    controller's, one lane) fed that lane's commands and samples holds: the lanes never mix,
    and the per-lane numbers of RK4 steps give each lane its own."""
    n = 9
    batch, own = BatchCurrentEstimator(n), [CurrentEstimator() for _ in range(n)]
    for kind, lanes, *values in _random_feed(n, 300, seed=4):
        if kind == "command":
            batch.command(values[0][:, 0], values[0][:, 1], lanes)
            for i, c in zip(lanes, values[0]):
                own[i].command(*c)
        else:
            batch.update(*values, lanes)
            for i, t, z in zip(lanes, *values):
                own[i].update(t, z)
        np.testing.assert_array_equal(batch.x, [e.x for e in own])
        np.testing.assert_array_equal(batch.P, [e.P for e in own])
    assert batch.updates.tolist() == [e.updates for e in own] and min(batch.updates) > 100
    assert [None if math.isnan(t) else t for t in batch.t] == [e.t for e in own]
    np.testing.assert_array_equal(batch.current(), [e.current() for e in own])
    np.testing.assert_array_equal(batch.std([2, 5]), [own[2].std(), own[5].std()])


class TextbookFilter:
    """One vehicle's filter as the module doc writes it, in full matrices: F and Q of the
    prediction, the gain through np.linalg.inv of the innovation covariance, the Joseph form.
    The reference for the batch's arithmetic (F P F' as the scaling of row and column 0, the
    products stacked over lanes)."""

    def __init__(self):
        c = self.c = current_estimate.CurrentEstimateConfig()
        self.x, self.P = np.zeros(3), np.diag([0.0, c.initial_std ** 2, c.initial_std ** 2])
        self.R = np.diag([c.along_std ** 2, c.across_std ** 2])
        self.s = self.w_ss = 0.0
        self.t = None

    def command(self, surge, yaw):
        if math.isfinite(surge) and math.isfinite(yaw):
            a1, a2 = STEADY_SURGE_DAMPING
            self.w_ss = action_to_velocity(surge, yaw)[0]
            self.s = a1 * self.w_ss + a2 * self.w_ss * abs(self.w_ss)

    def update(self, t, z):
        psi, u, v = z[2:5]
        if not np.isfinite([psi, u, v]).all():
            return
        c, a1, a2 = self.c, *STEADY_SURGE_DAMPING
        if self.t is None or t - self.t > c.max_gap_s or t < self.t - 1e-9:
            self.x[0] = self.w_ss
            self.P[0, :] = self.P[:, 0] = 0.0
            self.P[0, 0] = c.along_std ** 2 + c.surge_std ** 2 * SURGE_TIME_S
        elif t > self.t:
            dt = t - self.t
            n = max(1, math.ceil(dt / current_estimate.MAX_STEP_S))
            w = self.x[0]
            for _ in range(n):
                w = current_estimate._surge_rk4_step(w, self.s, dt / n)
            F = np.diag([math.exp(-(a1 + 2 * a2 * abs(0.5 * (w + self.x[0]))) * dt / SURGE_TIME_S), 1.0, 1.0])
            self.x[0] = w
            self.P = F @ self.P @ F.T + np.diag([c.surge_std ** 2, c.drift_std ** 2, c.drift_std ** 2]) * dt
        self.t = t
        H = np.array([[1.0, math.cos(psi), math.sin(psi)], [0.0, -math.sin(psi), math.cos(psi)]])
        K = self.P @ H.T @ np.linalg.inv(H @ self.P @ H.T + self.R)
        self.x = self.x + K @ (np.array([u, v]) - H @ self.x)
        I_KH = np.eye(3) - K @ H
        self.P = I_KH @ self.P @ I_KH.T + K @ self.R @ K.T


def test_the_batch_is_the_textbook_filter_to_rounding():
    """Against the full-matrix equations, lane by lane: equal to 1e-12 (bit for bit on the
    machine this was written on; numpy's exp, cos and sin need not round as math's do on every
    CPU)."""
    n = 6
    batch, ref = BatchCurrentEstimator(n), [TextbookFilter() for _ in range(n)]
    for kind, lanes, *values in _random_feed(n, 300, seed=8):
        if kind == "command":
            batch.command(values[0][:, 0], values[0][:, 1], lanes)
            for i, c in zip(lanes, values[0]):
                ref[i].command(*c)
        else:
            batch.update(*values, lanes)
            for i, t, z in zip(lanes, *values):
                ref[i].update(t, z)
        np.testing.assert_allclose(batch.x, [f.x for f in ref], rtol=0, atol=1e-12)
        np.testing.assert_allclose(batch.P, [f.P for f in ref], rtol=0, atol=1e-12)
    assert np.abs(batch.current()).max() > 0.1  # the samples moved the estimates


def test_a_lane_is_a_one_vehicle_filter_on_the_batchs_arrays():
    batch = BatchCurrentEstimator(4)
    lane = batch[2]
    assert isinstance(lane, CurrentEstimator) and len(batch) == 4 and len(list(batch)) == 4
    lane.command(0.8, 0.2)
    lane.update(0.0, [0, 0, 0.3, 1.0, 0.1, 0])
    lane.update(0.5, [0, 0, 0.3, 1.2, 0.1, 0])
    assert batch.updates.tolist() == [0, 0, 2, 0] and batch.t[2] == 0.5 == lane.t
    np.testing.assert_array_equal(batch.current([2])[0], lane.current())
    np.testing.assert_array_equal(batch.current([0, 1, 3]), 0.0)
    kept = copy.deepcopy(lane)  # a copy has arrays of its own
    batch.reset([2])
    assert kept.updates == 2 and kept.current() != (0.0, 0.0) and lane.updates == 0 and lane.t is None
    assert batch[-1].current() == batch[3].current()
    with pytest.raises(IndexError):
        batch[4]
    with pytest.raises(ValueError):
        CurrentEstimator.of(batch)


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
