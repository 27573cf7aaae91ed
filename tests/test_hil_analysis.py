"""The timing analysis of a HIL run on a synthetic wire log (exact times)."""
import os

import pytest

os.environ.setdefault("MAVLINK20", "1")

from mapless.hil.run import WireLog, analyse, summarise  # noqa: E402


def _wire(period=0.5, n_ticks=20, downlink=0.1, uplink=0.004, tick_offset=0.13, missing=(), extra=(), lost=()):
    """A plant stepping every 0.1 s with sonars every 0.5 s, a controller ticking every period."""
    from pymavlink.dialects.v20 import ardupilotmega as m

    veh, ctl = m.MAVLink(None, 1, 1), m.MAVLink(None, 255, 191)
    w = WireLog()
    t_end = n_ticks * period + 1.0
    k = 0
    while k * 0.1 < t_end:
        t = 10.0 + k * 0.1
        if k % 5 == 0:
            for i in range(10):
                buf = m.MAVLink_distance_sensor_message(k * 100, 10, 2000, 500, 0, i + 1, 100, 255).pack(veh)
                w.tap("down", buf, t + 0.0001 * i, t + downlink * (i + 1) / 10, None)
        buf = m.MAVLink_system_time_message(0, k * 100).pack(veh)
        w.tap("down", buf, t + 0.002, t + 0.003 + (downlink if k % 5 == 0 else 0.01), None)
        k += 1
    for j in range(n_ticks):
        if j in missing:
            continue
        t = 10.0 + tick_offset + j * period
        buf = m.MAVLink_manual_control_message(1, 700, 0, 500, 0, 0).pack(ctl)
        w.tap("up", buf, t, None if j in lost else t + uplink, "loss" if j in lost else None)
        if j in extra:
            w.tap("up", m.MAVLink_manual_control_message(1, 0, 0, 500, 0, 0).pack(ctl), t + 0.2, t + 0.2 + uplink,
                  None)
    return w


def test_latency_is_sample_to_the_next_plant_step_after_delivery():
    rows, s = analyse(_wire(), 0.5, 10.0)
    assert len(rows) == 20
    r = rows[3]
    # sample taken at 11.5, complete at 11.6; tick at 11.63, command delivered 11.634, applied at the
    # plant's step written at 11.702 -> 202 ms end to end
    assert r["sonar_taken_s"] == pytest.approx(1.5)
    assert r["sonar_delivered_s"] == pytest.approx(1.6)
    assert r["sample_age_ms"] == pytest.approx(130.0, abs=1e-6)
    assert r["downlink_ms"] == pytest.approx(100.0, abs=1e-6)
    assert r["uplink_ms"] == pytest.approx(4.0, abs=1e-6)
    assert r["cmd_applied_s"] == pytest.approx(1.702)
    assert r["latency_ms"] == pytest.approx(202.0, abs=1e-6)
    assert s["latency_p50_ms"] == pytest.approx(202.0, abs=1e-6)
    assert s["wire_loop_rate_hz"] == pytest.approx(2.0)
    assert s["wire_missed_ticks"] == 0 and s["wire_extra_sends"] == 0
    assert s["wire_jitter_max_ms"] == pytest.approx(0.0, abs=1e-6)


def test_a_tick_before_the_sample_arrives_uses_the_previous_one():
    rows, s = analyse(_wire(tick_offset=0.05), 0.5, 10.0)  # the tick comes 50 ms after the sample: not there yet
    r = rows[3]
    assert r["sonar_taken_s"] == pytest.approx(1.0)
    assert r["sample_age_ms"] == pytest.approx(550.0, abs=1e-6)


def test_missed_ticks_extra_sends_and_lost_commands():
    rows, s = analyse(_wire(missing=(5, 6), extra=(9,), lost=(12,)), 0.5, 10.0)
    assert s["wire_missed_ticks"] == 2
    assert s["wire_extra_sends"] == 1
    assert s["commands_lost"] == 1
    lost = [r for r in rows if r["lost"]]
    assert len(lost) == 1 and lost[0]["latency_ms"] is None and lost[0]["cmd_applied_s"] is None
    assert s["wire_loop_rate_hz"] == pytest.approx((18 - 1) / 9.5)  # 18 ticks left the controller (a lost one did too)


def test_summary_of_nothing():
    assert summarise([], 0.5)["latency_p50_ms"] is None
