"""Hardware-in-the-loop: the plant-server and the controller as two processes in real time over a
pseudo-terminal pair at 57600 baud (or UDP), with the impairment layer between them.

Bounds are generous: the machine has two cores and may be training at the same time. What must
hold under any load is asserted always; what needs an idle machine (no missed tick) is asserted
when the machine was idle during the run (load average measured before and after), and otherwise
the test checks that every missed tick was counted by the controller as an overrun.
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest

from mapless.hil.impair import LinkImpairment
from mapless.hil.run import TIMING_COLUMNS, HilConfig, run_hil
from mapless.plant.scenario import open_water_toml

sys.path.insert(0, os.path.dirname(__file__))
from controller_support import save, steer_model  # noqa: E402

PERIOD = 0.5

@pytest.fixture(scope="module")
def env(tmp_path_factory):
    d = tmp_path_factory.mktemp("hil")
    policy = save(steer_model(), d / "steer.onnx")

    def scenario(name, points, radius=3.0, steps=300):
        p = d / f"{name}.toml"
        p.write_text(open_water_toml(name, points, description="HIL test: open water, start heading east",
                                     radius=radius, max_steps_per_target=steps))
        return str(p)

    return {"dir": d, "policy": policy, "scenario": scenario}


def _load() -> float:
    return os.getloadavg()[0] / (os.cpu_count() or 1)


def _run(env, name, points, link="serial", impair="", duration=None, seed=1, radius=3.0, steps=300, **kw):
    out = env["dir"] / name
    load0 = _load()
    s = run_hil(HilConfig(scenario=env["scenario"](name, points, radius, steps), link=link, baud=57600,
                          impair=LinkImpairment.parse(impair, seed=seed), duration=duration, policy=env["policy"],
                          out_dir=str(out), quiet=True, **kw))
    s["_load"] = max(load0, _load())
    s["_out"] = out
    return s


def _no_crash(s):
    assert not s["timed_out"]
    assert s["controller_exit"] == 0, (s["_out"] / "controller.log").read_text()[-2000:]
    assert s["plant_exit"] == 0, (s["_out"] / "plant-server.log").read_text()[-2000:]


# -- a clean run over the serial link at 57600 baud: the latency and the outputs ----------------------
@pytest.fixture(scope="module")
def serial_run(env):
    return _run(env, "serial-clean", [[90.0, 125.0]])


def test_serial_run_completes_and_writes_its_outputs(serial_run):
    s = serial_run
    _no_crash(s)
    assert s["targets_reached"] == s["targets_total"] == 1 and not s["collided"]
    assert s["port_bauds"] == {"vehicle": 57600, "controller": 57600}  # both ends opened the pty as a UART
    for key in ("loop_rate_hz", "missed_ticks", "overruns", "jitter_p99_ms", "latency_p50_ms", "latency_p99_ms",
                "targets_reached", "collided", "impair_counters"):
        assert key in s, key
    saved = json.loads((s["_out"] / "hil.json").read_text())
    assert saved["latency_p99_ms"] == pytest.approx(s["latency_p99_ms"])
    lines = (s["_out"] / "timing.csv").read_text().splitlines()
    assert lines[0].split(",") == list(TIMING_COLUMNS)
    assert len(lines) - 1 == s["wire_ticks"] >= 20
    assert s["controller_ticks_joined"] >= 0.9 * s["ticks"]  # the controller's own filter/inference/send times
    assert Path(s["latency_png"]).stat().st_size > 10_000
    c = s["impair_counters"]
    assert c["down"]["frames_in"] == c["down"]["frames_out"] > 200 and c["up"]["frames_out"] >= s["wire_ticks"]


def test_serial_57600_carries_the_telemetry_at_the_line_rate(serial_run):
    s = serial_run
    # measured bytes per second on the downlink: what the budget predicts at most, and below the line rate
    assert s["link_bytes_per_s"]["down"] < s["budget"]["downlink_bytes_per_s"] * 1.05
    assert s["link_bytes_per_s"]["down"] < 5760 * 0.6
    assert s["impair_counters"]["down"]["dropped_overflow"] == 0
    # ten sonars at 57600 baud take tens of milliseconds on the wire, never less than their bytes allow
    assert 30.0 < s["downlink_p50_ms"] < 250.0


def test_transport_latency_over_serial_57600_is_under_one_period(serial_run):
    """Everything but the wait for the controller's tick: the sonar frame on the wire, the command on the
    wire, and the wait for the plant's next step."""
    s = serial_run
    rows = [r for r in _rows(s) if r["latency_ms"] is not None]
    assert len(rows) >= 20
    transport = sorted(r["downlink_ms"] + r["uplink_ms"] + r["plant_wait_ms"] for r in rows)
    p99 = transport[int(0.99 * (len(transport) - 1))]
    assert p99 < PERIOD * 1000.0
    # end to end adds the wait for the tick: less than one period after the sample arrived
    assert s["latency_p99_ms"] < PERIOD * 1000.0 + p99 + 100.0


def test_end_to_end_latency_over_serial_57600_is_under_one_period(serial_run):
    assert serial_run["latency_p99_ms"] < PERIOD * 1000.0


def _rows(s):
    import csv

    with open(s["timing_csv"]) as f:
        out = []
        for r in csv.DictReader(f):
            out.append({k: (None if v == "" else (v == "True" if k == "lost" else float(v))) for k, v in r.items()})
        return out


# -- the loop over 60 s ------------------------------------------------------------------------------
def test_loop_holds_2hz_over_60_s(env):
    s = _run(env, "loop-60s", [[90.0, 340.0]], duration=60.0, radius=0.5, steps=10_000)
    _no_crash(s)
    assert s["ticks"] >= 118
    assert s["wire_span_s"] >= 59.0
    # on average 2 Hz within 1 %: ticks on the wire over their span (absolute deadlines, no drift);
    # a deadline skipped under load costs one tick (1/119 of the rate), and is accounted for below
    assert abs(s["wire_loop_rate_hz"] - 2.0) / 2.0 < 0.01 + s["missed_ticks"] / 119, s["wire_loop_rate_hz"]
    assert abs(s["loop_rate_hz"] - 2.0) / 2.0 < 0.02, s["loop_rate_hz"]  # the controller's own count
    # overruns are counted, not hidden: a tick missing on the wire is a deadline the controller skipped
    assert s["missed_ticks"] <= s["skipped_deadlines"], (s["missed_ticks"], s["skipped_deadlines"])
    assert s["skipped_deadlines"] == 0 or s["overruns"] > 0
    if s["_load"] < 0.5:  # an idle machine: no tick missed
        assert s["missed_ticks"] == 0 and s["skipped_deadlines"] == 0
    assert s["wire_jitter_p99_ms"] < 100.0


# -- impaired links ----------------------------------------------------------------------------------
def test_no_control_slot_goes_empty_with_10_percent_loss(env):
    """Issue 24, defect 8: with loss, a mission download retried after the loop started and a
    disarm whose COMMAND_ACK was lost held up the MANUAL_CONTROL stream (empty slots on the wire
    that were no overrun). The controller now sends zero thrust at those deadlines (held ticks)."""
    s = _run(env, "slots-loss-10", [[90.0, 300.0]], impair="loss=0.1", duration=8.0)
    _no_crash(s)
    assert s["wire_ticks"] >= 16 and s["held_ticks"] is not None
    # a slot can only go empty where the controller overran and counted the deadlines it skipped
    assert s["missed_ticks"] <= s["skipped_deadlines"], (s["missed_ticks"], s["skipped_deadlines"], s["held_ticks"])
    if s["_load"] < 0.5:
        assert s["missed_ticks"] == 0


def test_mission_completes_with_10_percent_loss(env):
    s = _run(env, "loss-10", [[90.0, 125.0]], impair="loss=0.1")
    _no_crash(s)
    c = s["impair_counters"]
    assert c["down"]["dropped_loss"] > 50 and c["up"]["dropped_loss"] >= 1
    assert 0.05 < c["down"]["dropped_loss"] / c["down"]["frames_in"] < 0.15
    assert s["targets_reached"] == 1 and not s["collided"] and s["mission_state"] == "complete"


def test_2_s_outage_triggers_the_failsafe_and_the_run_recovers(env):
    s = _run(env, "outage-2s", [[90.0, 135.0]], impair="outage=12:2")
    _no_crash(s)
    c = s["impair_counters"]
    assert c["down"]["dropped_outage"] > 10 and c["up"]["dropped_outage"] >= 2
    hist = s["failsafe_history"]
    engaged = [h for h in hist if h["kind"] == "engaged" and "link" in h["text"]]
    assert engaged, hist
    assert any(h["kind"] == "recovered" and h["t"] > engaged[0]["t"] for h in hist), hist
    plant_log = (s["_out"] / "plant-server.log").read_text()
    assert "pilot input failsafe" in plant_log and "pilot input restored" in plant_log  # the vehicle's side too
    assert s["targets_reached"] == 1 and not s["collided"] and s["mission_state"] == "complete"


def test_corrupted_bytes_are_counted_and_neither_end_crashes(env):
    s = _run(env, "corrupt", [[90.0, 125.0]], impair="corrupt=0.002")
    _no_crash(s)
    c = s["impair_counters"]
    assert c["down"]["corrupted_bytes"] > 20
    assert s["targets_reached"] == 1 and not s["collided"]
    errors = s["receive_errors"]
    assert errors["controller"] is not None and errors["vehicle"] is not None
    assert errors["controller"] > 0
    if c["up"]["corrupted_frames"]:
        assert errors["vehicle"] > 0


@pytest.mark.slow
def test_udp_with_every_impairment(env):
    s = _run(env, "udp-impaired", [[90.0, 125.0]], link="udp",
             impair="loss=0.05,delay=0.05,jitter=0.02,reorder=0.02,corrupt=0.0005")
    _no_crash(s)
    c = s["impair_counters"]
    for d in ("down", "up"):
        assert c[d]["delayed"] > 0
    assert c["down"]["dropped_loss"] > 0 and c["down"]["reordered"] > 0
    assert s["uplink_p50_ms"] >= 50.0 and s["downlink_p50_ms"] >= 50.0  # the delay is on the wire
    assert s["targets_reached"] == 1 and not s["collided"]


def test_mapless_hil_command_over_udp(env, tmp_path, capsys):
    from mapless.cli import main

    scen = env["scenario"]("cli-udp", [[90.0, 300.0]])
    out = tmp_path / "run.json"
    rc = main(["hil", "--scenario", scen, "--link", "udp", "--impair", "loss=0.05,delay=20ms,seed=4", "--duration", "4",
               "--policy", env["policy"], "--out", str(tmp_path / "hil"), "--json", str(out), "--no-plot"])
    text = capsys.readouterr().out
    assert rc == 0, text
    s = json.loads(out.read_text())
    assert s["link"] == "udp" and s["impairment"]["seed"] == 4 and s["impairment"]["down"]["loss"] == 0.05
    assert s["ticks"] >= 6 and s["uplink_p50_ms"] >= 20.0
    assert "hil: loop" in text and (tmp_path / "hil" / "timing.csv").exists()
