"""Controller pieces without MAVLink: policy check, navigation filter, loop, mission, failsafe."""
from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from mapless.controller.contract import ONNX_METADATA
from mapless.controller.failsafe import Failsafe, FailsafeConfig, check_ages
from mapless.controller.filter import NavFilter, NavFilterConfig, wrap_pi
from mapless.controller.loop import FixedRateLoop
from mapless.controller.mission import Mission
from mapless.controller.mission_files import load_mission_file
from mapless.controller.policy import PolicyError, load_policy
from mapless.errors import UserError

sys.path.insert(0, os.path.dirname(__file__))
from controller_support import constant_model, recurrent_model, save, steer_model  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# -- policy check --------------------------------------------------------------------------------
def test_good_policy_loads_and_acts(tmp_path):
    p = load_policy(save(steer_model(), tmp_path / "steer.onnx"))
    obs = np.zeros(15, np.float32)
    obs[10], obs[11] = 10.0, 5.0  # target ahead and to starboard
    a = p.act(obs)
    assert a.shape == (2,) and a[0] == pytest.approx(0.7) and a[1] > 0.5


def test_corrupt_onnx_is_refused(tmp_path):
    bad = tmp_path / "corrupt.onnx"
    data = open(save(steer_model(), tmp_path / "ok.onnx"), "rb").read()
    bad.write_bytes(data[: len(data) // 3] + b"\x00garbage" * 10)
    with pytest.raises(PolicyError, match="not a valid ONNX model"):
        load_policy(bad)
    (tmp_path / "text.onnx").write_text("this is not a model")
    with pytest.raises(PolicyError, match="not a valid ONNX model"):
        load_policy(tmp_path / "text.onnx")
    (tmp_path / "empty.onnx").write_bytes(b"")
    with pytest.raises(PolicyError, match="empty"):
        load_policy(tmp_path / "empty.onnx")
    with pytest.raises(PolicyError, match="no such file"):
        load_policy(tmp_path / "missing.onnx")


def test_wrong_shape_model_is_refused(tmp_path):
    path = save(constant_model(clip=True, in_shape=("batch", 12)), tmp_path / "in12.onnx")
    with pytest.raises(PolicyError, match=r"input 'observation' has shape \['batch', 12\], expected \[batch, 15\]"):
        load_policy(path)
    path = save(constant_model(action=(0.1, 0.0, 0.0), clip=False, out_shape=("batch", 3)), tmp_path / "out3.onnx")
    with pytest.raises(PolicyError, match=r"output 'action' has shape \['batch', 3\], expected \[batch, 2\]"):
        load_policy(path)


def test_wrong_names_metadata_and_ranges_are_refused(tmp_path):
    with pytest.raises(PolicyError, match="expected an output named 'action'"):
        load_policy(save(steer_model(out_name="actions"), tmp_path / "names.onnx"))
    meta = {k: v for k, v in ONNX_METADATA.items() if k != "mapless.observation"}
    with pytest.raises(PolicyError, match="mapless.observation missing"):
        load_policy(save(steer_model(metadata=meta), tmp_path / "meta.onnx"))
    meta = dict(ONNX_METADATA, **{"mapless.contract": "99"})
    with pytest.raises(PolicyError, match="mapless.contract = '99'"):
        load_policy(save(steer_model(metadata=meta), tmp_path / "contract.onnx"))
    with pytest.raises(PolicyError, match="outside the contract's ranges"):
        load_policy(save(constant_model(action=(2.0, 0.0)), tmp_path / "range.onnx"))


def test_recurrent_policy_carries_its_state_and_resets(tmp_path):
    p = load_policy(save(recurrent_model(), tmp_path / "rnn.onnx"))
    assert p.recurrent and p.state_pairs == [("h_in", "h_out", (1, 1, 4))]
    obs = np.zeros(15, np.float32)
    surges = [float(p.act(obs)[0]) for _ in range(4)]
    assert surges == pytest.approx([0.0, 0.1, 0.2, 0.3])
    p.reset_state()
    assert float(p.act(obs)[0]) == pytest.approx(0.0)
    with pytest.raises(PolicyError, match="no output carries it back"):
        m = recurrent_model()
        m.graph.output.pop()  # drop h_out from the outputs
        load_policy(save(m, tmp_path / "broken.onnx"))


def test_policy_error_is_a_user_error():
    assert issubclass(PolicyError, UserError)


def test_controller_refuses_bad_policy_before_connecting(tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_text("nope")
    r = subprocess.run([sys.executable, "-m", "mapless.cli", "controller", "--connect", "udpin:127.0.0.1:1",
                        "--policy", str(bad), "--tlog", "none"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert "not a valid ONNX model" in r.stderr and "Traceback" not in r.stderr


def test_controller_process_does_not_import_torch(tmp_path):
    """The onboard process, as started on the vehicle, never loads PyTorch."""
    policy = save(steer_model(), tmp_path / "steer.onnx")
    r = subprocess.run([sys.executable, "-X", "importtime", "-m", "mapless.cli", "controller", "--connect",
                        "udpin:127.0.0.1:0", "--policy", policy, "--heartbeat-wait", "0.3", "--tlog", "none"],
                       capture_output=True, text=True, timeout=120)
    imported = [line.rsplit("|", 1)[-1].strip() for line in r.stderr.splitlines() if line.startswith("import time:")]
    assert "mapless.controller.runtime" in imported and "onnxruntime" in imported  # it did get going
    assert "no HEARTBEAT" in r.stderr
    assert not [m for m in imported if m == "torch" or m.startswith("torch.")], "the controller imported torch"


# -- filter --------------------------------------------------------------------------------------
def _noisy_run(tmp_path, seconds=80.0, dt=0.1):
    from mapless.plant.fmu import FmuPlant, build_fmu

    fmu = build_fmu(str(tmp_path / "auv.fmu"))
    noise = {"ins_pos_std": 1.0, "ins_psi_std": 0.03, "ins_vel_std": 0.08, "ins_r_std": 0.01, "seed": 7}
    truth, meas = [], []
    with FmuPlant(fmu, parameters=noise) as plant:
        t = 0.0
        while t < seconds:
            yaw = 0.5 * math.sin(2 * math.pi * t / 30.0)
            plant.set_inputs(surge_cmd=0.6, yaw_cmd=yaw)
            plant.step(dt)
            t += dt
            o = plant.outputs()
            truth.append([o["north"], o["east"], o["psi"], o["u"], o["v"], o["r"]])
            meas.append([o["ins_north"], o["ins_east"], o["ins_psi"], o["ins_u"], o["ins_v"], o["ins_r"]])
    return np.array(truth), np.array(meas), noise


def test_filter_beats_raw_measurements_on_a_noisy_run(tmp_path):
    truth, meas, noise = _noisy_run(tmp_path)
    cfg = NavFilterConfig(pos_std=noise["ins_pos_std"], psi_std=noise["ins_psi_std"], vel_std=noise["ins_vel_std"],
                          r_std=noise["ins_r_std"])
    f = NavFilter(cfg)
    est = []
    for k, z in enumerate(meas):
        f.update(0.1 * (k + 1), z)
        est.append(f.estimate())
    est = np.array(est)
    skip = 50  # after the filter has settled (5 s)

    def rms(a, b, angle=False):
        d = a[skip:] - b[skip:]
        if angle:
            d = np.array([wrap_pi(x) for x in d])
        return float(np.sqrt(np.mean(d ** 2)))

    pos_raw = math.hypot(rms(meas[:, 0], truth[:, 0]), rms(meas[:, 1], truth[:, 1]))
    pos_kf = math.hypot(rms(est[:, 0], truth[:, 0]), rms(est[:, 1], truth[:, 1]))
    psi_raw, psi_kf = rms(meas[:, 2], truth[:, 2], True), rms(est[:, 2], truth[:, 2], True)
    u_raw, u_kf = rms(meas[:, 3], truth[:, 3]), rms(est[:, 3], truth[:, 3])
    assert pos_raw > 1.0  # the run really is noisy
    assert pos_kf < 0.6 * pos_raw, (pos_kf, pos_raw)
    assert psi_kf < 0.8 * psi_raw, (psi_kf, psi_raw)
    assert u_kf < u_raw, (u_kf, u_raw)


def test_filter_heading_wraps_and_reinitialises_after_a_gap():
    f = NavFilter()
    f.update(0.0, [0, 0, math.pi - 0.01, 1.0, 0, 0])
    f.update(0.1, [0.1, 0, -math.pi + 0.01, 1.0, 0, 0])
    assert abs(wrap_pi(f.estimate()[2] - math.pi)) < 0.02
    f.update(10.0, [50, 50, 0.0, 0, 0, 0])  # a 10 s gap: start again from the measurement
    assert f.estimate()[0] == pytest.approx(50.0)
    f.update(10.1, [np.nan] * 6)  # ignored
    assert np.all(np.isfinite(f.estimate()))


# -- loop ----------------------------------------------------------------------------------------
class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_loop_uses_absolute_deadlines_and_counts_overruns():
    clock = FakeClock()
    loop = FixedRateLoop(2.0, clock=clock)
    loop.start()
    dues = []

    def pump(timeout):
        clock.t += timeout  # sleeping
    for k in range(6):
        kk, due, late = loop.wait_next(pump)
        dues.append(due)
        clock.t += 0.013 if k != 3 else 1.2  # work; tick 3 overruns by more than two periods
        loop.end_tick()
    assert dues[:4] == [100.0, 100.5, 101.0, 101.5]  # no drift from the work time
    assert dues[4] == pytest.approx(103.0) and dues[5] == pytest.approx(103.5)  # missed deadlines skipped
    assert loop.stats.overruns == 1 and loop.stats.skipped == 2


def test_loop_jitter_on_the_real_clock_is_small():
    import time

    loop = FixedRateLoop(50.0)
    loop.start()
    late = []
    for _ in range(15):
        _, due, lateness = loop.wait_next(lambda t: time.sleep(t))
        late.append(lateness)
        loop.end_tick()
    assert max(late) < 0.05  # generous: the machine is shared


# -- mission -------------------------------------------------------------------------------------
def test_mission_reaches_in_order_and_completes():
    m = Mission([(0.0, 10.0), (20.0, 10.0)], radius=3.0)
    assert m.active and m.current() == (0.0, 10.0)
    assert m.step(0.0, 0.0) == []
    assert "target 1/2 reached" in m.step(0.0, 8.0)[0]
    assert m.current() == (20.0, 10.0)
    assert m.mark_reached(0, "vehicle") == ""  # old news
    text = m.mark_reached(1, "vehicle")
    assert "mission complete: 2/2" in text and m.state == "complete" and m.current() is None


def test_mission_aborts_after_max_steps():
    m = Mission([(100.0, 100.0)], max_steps_per_target=3)
    for _ in range(3):
        assert m.step(0, 0) == []
    assert "not reached in 3 steps" in m.step(0, 0)[0] and m.state == "aborted"


def test_mission_files(tmp_path):
    p = tmp_path / "m.json"
    p.write_text('{"targets": [[1, 2], [3, 4]], "radius": 2.5}')
    m = load_mission_file(p)
    assert m.targets == [(1.0, 2.0), (3.0, 4.0)] and m.radius == 2.5
    p.write_text('{"targets": [[1, 2, 3]]}')
    with pytest.raises(UserError, match=r"targets\[0\]"):
        load_mission_file(p)
    m = load_mission_file("multi-target")
    assert m.total == 10 and m.max_steps_per_target
    assert m.fence == (0.0, m_world("multi-target")[0], 0.0, m_world("multi-target")[1])  # its walls
    p.write_text('{"targets": [[1, 2]]}')
    assert load_mission_file(p).fence is None  # none given: none assumed
    p.write_text('{"targets": [[1, 2]], "fence": [0, 50, -10, 40]}')
    assert load_mission_file(p).fence == (0.0, 50.0, -10.0, 40.0)
    p.write_text('{"targets": [[1, 2]], "fence": [0, 50, 40]}')
    with pytest.raises(UserError, match=r"m.json: fence = \[0, 50, 40\]"):
        load_mission_file(p)
    p.write_text('{"targets": [[1, 2], [60, 2]], "fence": [0, 50, -10, 40]}')
    with pytest.raises(UserError, match=r"targets\[1\] = \[60.0, 2.0\] lies outside the fence"):
        load_mission_file(p)


def m_world(name):
    from mapless.plant.scenario import load_scenario

    scn = load_scenario(name)
    return scn.world_north, scn.world_east


# -- failsafe ------------------------------------------------------------------------------------
def test_failsafe_engages_and_recovers():
    cfg = FailsafeConfig(sensor_timeout=1.5, link_timeout=1.0)
    fs = Failsafe(cfg)
    ok = check_ages(10.0, 9.9, 9.6, 100.0, 100.2, cfg)
    assert ok == {}
    stale = check_ages(10.0, 8.4, 9.6, 100.0, 100.2, cfg)
    assert list(stale) == ["ins"] and "1.6 s old" in stale["ins"]
    lost = check_ages(10.0, 9.9, 9.9, 100.0, 101.1, cfg)
    assert "link" in lost
    ev = fs.update(0.0, stale)
    assert ev[0][0] == "engaged" and fs.engaged
    assert fs.update(0.5, stale) == []  # no repeat while it lasts
    ev = fs.update(1.0, {})
    assert [k for k, _ in ev] == ["cleared", "recovered"] and not fs.engaged
