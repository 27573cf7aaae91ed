"""AUTO (MISSION_START, mode AUTO, DO_PAUSE_CONTINUE, MISSION_CURRENT) and the pilot's override
(RC_CHANNELS_OVERRIDE), with a plant-server and the controller over UDP and a pymavlink ground
station on the controller's --gcs link (controller/ground_station.py, controller/override.py)."""
from __future__ import annotations

import math
import os
import sys
import time

import pytest

from mapless.controller.override import PilotOverride
from mapless.mavlink.link import mavlink

sys.path.insert(0, os.path.dirname(__file__))
from gcs_session import Session, open_water  # noqa: E402
from controller_support import save, steer_model  # noqa: E402

M = mavlink
VEHICLE = (1, 1)


@pytest.fixture
def steer(tmp_path):
    return save(steer_model(), tmp_path / "steer.onnx")


def _speeds(s, seconds: float) -> list[float]:
    """Horizontal speeds (LOCAL_POSITION_NED) the vehicle reports for `seconds` of wall time."""
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        m = s.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED", end - time.monotonic())
        if m is not None:
            out.append(math.hypot(m.vx, m.vy))
    return out


def _over_simulated(s, seconds: float, timeout: float = 30.0):
    """Read the vehicle's telemetry over `seconds` of its (simulated) time: the MISSION_CURRENT
    seqs seen, and the speeds of the last 5 s."""
    first = s.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED", timeout).time_boot_ms
    seqs, speeds = set(), []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = s.wait(lambda m: m.get_type() in ("LOCAL_POSITION_NED", "MISSION_CURRENT"), end - time.monotonic())
        if m is None:
            break
        if m.get_type() == "MISSION_CURRENT":
            seqs.add(m.seq)
        elif m.time_boot_ms > first + (seconds - 5.0) * 1000:
            speeds.append(math.hypot(m.vx, m.vy))
            if m.time_boot_ms > first + seconds * 1000:
                break
    return seqs, speeds


def test_mission_start_pause_continue_with_mission_current_true(tmp_path, steer):
    """--start command: nothing moves until MISSION_START; MISSION_CURRENT follows the target flown
    (home is seq 0, the targets 1..3); DO_PAUSE_CONTINUE stops the vehicle and resumes."""
    # target 2 far from target 1 (about 90 s of the vehicle's time), so the pause lands on the way
    # to it however slowly this test's ground station reads (lockstep runs at about 200x)
    scn = open_water(tmp_path, [[90.0, 125.0], [90.0, 250.0], [100.0, 270.0]])
    with Session(tmp_path, scn, steer, controller_extra=["--start", "command"]) as s:
        s.start()
        assert s.wait_text("AUTO or MISSION_START flies it", 60), s.logs()
        assert max(_speeds(s, 0.5)) < 0.01  # held, disarmed
        s.command_long(M.MAV_CMD_MISSION_START, (float("inf"),), target=VEHICLE)
        ack = s.wait_ack(M.MAV_CMD_MISSION_START)
        assert ack is not None and ack.result == M.MAV_RESULT_DENIED  # a bad first item: refused, nothing flies
        s.command_long(M.MAV_CMD_MISSION_START, (0, 0), target=VEHICLE)
        ack = s.wait_ack(M.MAV_CMD_MISSION_START)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, s.logs()
        assert (ack.get_srcSystem(), ack.get_srcComponent()) == VEHICLE  # answered for the component asked
        assert s.wait_text("AUTO: flying the mission from target 1/3 (seq 1)", 30), s.logs()
        assert s.wait_text("target 1/3 reached", 60), s.logs()
        assert s.wait(lambda m: m.get_type() == "MISSION_CURRENT" and m.seq == 2, 10) is not None
        # pause on the way to target 2: the vehicle stops, the current seq stays 2
        s.command_long(M.MAV_CMD_DO_PAUSE_CONTINUE, (float("nan"),), target=VEHICLE)
        ack = s.wait_ack(M.MAV_CMD_DO_PAUSE_CONTINUE)
        assert ack is not None and ack.result == M.MAV_RESULT_DENIED
        s.command_long(M.MAV_CMD_DO_PAUSE_CONTINUE, (0,), target=VEHICLE)
        ack = s.wait_ack(M.MAV_CMD_DO_PAUSE_CONTINUE)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert s.wait_text("paused at target 2/3 (seq 2): thrust zero", 10), s.logs()
        seqs, speeds = _over_simulated(s, 40.0)  # 40 s of the vehicle's time with zero thrust
        assert seqs == {2} and speeds and max(speeds) < 0.05, (seqs, speeds[-3:])
        assert not any("target 2/3 reached" in t for t in s.texts)
        s.command_long(M.MAV_CMD_DO_PAUSE_CONTINUE, (1,), target=VEHICLE)
        ack = s.wait_ack(M.MAV_CMD_DO_PAUSE_CONTINUE)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert s.wait_text("continuing at target 2/3 (seq 2)", 10), s.logs()
        assert s.wait(lambda m: m.get_type() == "MISSION_CURRENT" and m.seq == 3, 60) is not None
        assert s.wait_text("mission complete", 60), s.logs()
        s.ctrl.wait(30)
        summary = s.controller_summary()
        p = s.plant_result()
    assert summary["mission_state"] == "complete" and summary["targets_reached_estimate"] == 3
    req = summary["ground_station"]["requests"]
    assert (req["auto"], req["pause"], req["continue"], req["refused"]) == (1, 1, 1, 2)
    assert p["targets_reached"] == 3 and not p["collided"]


def test_mode_auto_resumes_after_a_guided_detour(tmp_path, steer):
    """Mode AUTO flies the vehicle's mission; a GUIDED target takes over; AUTO again resumes the
    mission at the target it had reached (ArduPilot's AUTO resumes at the current item)."""
    scn = open_water(tmp_path, [[90.0, 125.0], [100.0, 300.0]])  # target 2 far: the detour comes first
    with Session(tmp_path, scn, steer, controller_extra=["--start", "command"]) as s:
        s.start()
        assert s.wait_text("AUTO or MISSION_START flies it", 60), s.logs()
        s.set_mode("AUTO")
        ack = s.wait_ack(M.MAV_CMD_DO_SET_MODE)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert s.wait_text("AUTO: flying the mission from target 1/2", 30), s.logs()
        assert s.wait_text("target 1/2 reached", 60), s.logs()
        s.gcs.mav.set_position_target_local_ned_send(0, *VEHICLE, M.MAV_FRAME_LOCAL_NED, 0xDF8, 75.0, 130.0, 0,
                                                     0, 0, 0, 0, 0, 0, 0, 0)
        assert s.wait_text("GUIDED: to north 75.0 east 130.0", 30), s.logs()
        mark = len(s.texts)
        assert s.wait_text("target 1/1 reached", 60, since=mark), s.logs()
        s.gcs.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3)  # SET_MODE AUTO, as MAVProxy sends it
        ack = s.wait_ack(M.MAV_CMD_DO_SET_MODE)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert s.wait_text("AUTO: flying the mission from target 2/2 (seq 2)", 30), s.logs()
        assert s.wait_text("mission complete", 60), s.logs()
        s.ctrl.wait(30)
        summary = s.controller_summary()
        p = s.plant_result()
    assert summary["mission_state"] == "complete" and summary["targets_reached_estimate"] == 2
    n, e = p["trajectory"]["north"], p["trajectory"]["east"]
    assert min(math.hypot(a - 75.0, b - 130.0) for a, b in zip(n, e)) < 3.5  # the detour was flown
    assert set(p["reached"]) == {0, 1} and not p["collided"]


# -- the pilot's override -------------------------------------------------------------------------------
def _rc(ch3=65535, ch4=65535, ch5=65535):
    return M.MAVLink_rc_channels_override_message(1, 1, 65535, 65535, ch3, ch4, ch5, 65535, 65535, 65535)


def test_override_channels_release_and_timeout():
    o = PilotOverride(timeout_s=3.0)
    assert o.update_rc(_rc(), 0.0) is None and not o.active  # all UINT16_MAX: nothing overridden
    assert o.update_rc(_rc(ch5=1900, ch4=1300), 0.0) == "taken" and o.active
    assert o.command() == pytest.approx((1.0, -0.5, 500))
    assert o.update_rc(_rc(ch3=1700), 1.0) is None  # throttle added; forward and yaw kept (UINT16_MAX)
    assert o.command() == pytest.approx((1.0, -0.5, 750))
    assert o.update_rc(_rc(ch5=1100), 1.5) is None and o.command()[0] == pytest.approx(-0.2)  # clipped to the contract
    assert o.update_rc(_rc(ch4=0, ch5=0), 2.0) is None and o.active  # throttle still held
    assert o.update_rc(_rc(ch3=0), 2.5) == "released" and not o.active
    assert o.update_rc(_rc(ch4=1500), 3.0) == "taken"  # a neutral stick is the pilot holding still
    assert o.expire(5.9) is None and o.expire(6.1) == "timeout" and not o.active
    assert o.update_rc(_rc(ch5=40000), 7.0) is None and not o.active and o.rejected == 1  # not a servo pulse
    assert o.takeovers == 2


def test_pilot_override_takes_over_and_hands_back(tmp_path, steer):
    """While the pilot's RC_CHANNELS_OVERRIDE comes, the vehicle does what the sticks say (a full
    right yaw spins it at the plant's full rate), the mission waits; released, the controller flies
    again; a second override that stops coming hands back after --override-timeout."""
    scn = open_water(tmp_path, [[90.0, 160.0]])
    with Session(tmp_path, scn, steer, controller_extra=["--override-timeout", "1"]) as s:
        s.start()
        assert s.wait_text("armed; flying 1 targets", 60), s.logs()
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            s.gcs.mav.send(_rc(ch4=1900, ch5=1500))  # full yaw to starboard, no surge
            s.wait(lambda m: False, 0.2)
        assert any("pilot override: the pilot has the vehicle" in t for t in s.texts), s.logs()
        att = s.wait(lambda m: m.get_type() == "ATTITUDE", 5)
        assert att.yawspeed == pytest.approx(0.18, abs=0.02)  # the plant's steady rate at full yaw
        s.gcs.mav.send(_rc(ch3=0, ch4=0, ch5=0))
        assert s.wait_text("pilot override ended (released): the controller flies again", 10), s.logs()
        s.gcs.mav.send(_rc(ch5=1500))
        mark = len(s.texts)
        assert s.wait_text("pilot override ended (no pilot input for 1 s)", 10, since=mark), s.logs()
        assert s.wait_text("mission complete", 120), s.logs()
        s.ctrl.wait(30)
        summary = s.controller_summary()
        p = s.plant_result()
    assert summary["ground_station"]["pilot_takeovers"] == 2
    assert summary["mission_state"] == "complete" and p["targets_reached"] == 1 and not p["collided"]
