"""GUIDED both ways: a ground station's target flown by the controller, and the controller driving
an autopilot in GUIDED with velocity setpoints (controller/guided.py, controller/contract.py)."""
from __future__ import annotations

import math
import os
import sys
import time

import numpy as np
import pytest

from mapless.controller.contract import (STEADY_SURGE_DAMPING, STEADY_YAW_DAMPING, action_to_velocity,
                                         velocity_to_action)
from mapless.controller.guided import TYPE_MASK_VELOCITY_YAW_RATE, Refused, VelocitySetpoints, target_from_message
from mapless.controller.mission import Home
from mapless.mavlink import link
from mapless.mavlink.link import LocalOrigin, mavlink

sys.path.insert(0, os.path.dirname(__file__))
from gcs_session import Session, geo, open_water  # noqa: E402
from controller_support import save, steer_model  # noqa: E402

M = mavlink
HOME = Home(*LocalOrigin().to_global(90.0, 100.0), north=90.0, east=100.0)
POSITION_ONLY = 0xDF8  # x, y, z used; velocity, acceleration, yaw and yaw rate ignored


@pytest.fixture
def steer(tmp_path):
    return save(steer_model(), tmp_path / "steer.onnx")


# -- the action as velocity setpoints: the plant's physics -------------------------------------------
def test_steady_state_constants_are_the_c_cores():
    from mapless.plant.native import variable

    F, d = variable("thrust_max").start, variable("prop_offset").start
    assert STEADY_SURGE_DAMPING == pytest.approx((-variable("X_u").start / (2 * F), -variable("X_uu").start / (2 * F)))
    assert STEADY_YAW_DAMPING == pytest.approx((-variable("N_r").start / (2 * F * d),
                                                -variable("N_rr").start / (2 * F * d)))


@pytest.mark.parametrize("surge,yaw", [(0.6, 0.0), (1.0, 0.0), (-0.2, 0.0), (0.0, 0.5), (0.0, -1.0)])
def test_steady_state_is_what_the_plant_reaches(fmu_path, surge, yaw):
    """The plant held at a command for 60 s settles at the speed / yaw rate the mapping gives."""
    from mapless.plant.fmu import FmuPlant

    with FmuPlant(fmu_path) as plant:
        plant.set_inputs(surge_cmd=surge, yaw_cmd=yaw)
        for _ in range(120):
            plant.step(0.5)
        out = plant.outputs()
    u, r = action_to_velocity(surge, yaw)
    # within 1 % (and the couplings the decoupled mapping leaves out: a turn on the spot drifts
    # astern by 4 mm/s)
    assert out["u"] == pytest.approx(u, rel=0.01, abs=0.01)
    assert out["r"] == pytest.approx(r, rel=0.01, abs=0.002)
    assert velocity_to_action(u, r) == pytest.approx((surge, yaw), abs=1e-9)


def test_mapping_is_monotonic_and_saturates_as_the_allocation():
    s = np.linspace(-0.2, 1.0, 25)
    u = [action_to_velocity(x, 0.0)[0] for x in s]
    assert all(b > a for a, b in zip(u, u[1:])) and u[-1] == pytest.approx(2.0, abs=0.01)
    # full surge and full yaw: one propeller saturates, so both are less than alone
    u_both, r_both = action_to_velocity(1.0, 1.0)
    assert u_both < action_to_velocity(1.0, 0.0)[0] and r_both < action_to_velocity(0.0, 1.0)[1]
    assert action_to_velocity(float("inf"), 0.0)[0] == pytest.approx(2.0, abs=0.01)  # clipped first


def test_setpoint_encoding_as_pymavlink_decodes_it():
    """What VelocitySetpoints sends, read back by pymavlink on the other end of a UDP link."""
    port = link.free_udp_port()
    rx = link.connect(f"udpin:127.0.0.1:{port}", 1, 1)
    tx = link.connect(f"udpout:127.0.0.1:{port}", 1, 191)
    try:
        sp = VelocitySetpoints(tx, 1, 1, resend_s=0.25)
        u, r = sp.send(0.8, -0.4, 1234, wall=10.0)
        assert not sp.resend_due(10.2) and sp.resend_due(10.25)
        sp.resend(1484, wall=10.25)
        got = []
        end = time.monotonic() + 5
        while len(got) < 2 and time.monotonic() < end:
            m = rx.recv_match(type="SET_POSITION_TARGET_LOCAL_NED", blocking=True, timeout=0.5)
            if m is not None:
                got.append(m)
    finally:
        rx.close()
        tx.close()
    assert len(got) == 2
    m = got[0]
    assert (m.target_system, m.target_component, m.time_boot_ms) == (1, 1, 1234)
    assert m.coordinate_frame == M.MAV_FRAME_BODY_OFFSET_NED and m.type_mask == TYPE_MASK_VELOCITY_YAW_RATE == 0x5C7
    assert m.vx == pytest.approx(u, rel=1e-6) and m.vy == 0.0 and m.vz == 0.0 and m.yaw_rate == pytest.approx(r, rel=1e-6)
    assert (u, r) == pytest.approx(action_to_velocity(0.8, -0.4)) and u > 0 and r < 0
    assert got[1].time_boot_ms == 1484 and got[1].vx == m.vx and sp.sent == 2


# -- a ground station's target -------------------------------------------------------------------------
def _local_ned(x, y, frame=M.MAV_FRAME_LOCAL_NED, mask=POSITION_ONLY):
    return M.MAVLink_set_position_target_local_ned_message(0, 1, 191, frame, mask, x, y, 0, 0, 0, 0, 0, 0, 0, 0, 0)


def test_targets_from_each_message_kind():
    lat, lon = geo(80.0, 130.0)
    est = np.array([90.0, 100.0, math.pi / 2, 0, 0, 0])  # at the home, heading east
    cases = [
        (_local_ned(12.0, -3.0), (12.0, -3.0)),
        (_local_ned(5.0, 1.0, M.MAV_FRAME_LOCAL_OFFSET_NED), (95.0, 101.0)),
        (_local_ned(10.0, 2.0, M.MAV_FRAME_BODY_OFFSET_NED), (88.0, 110.0)),  # 10 ahead (east), 2 to starboard (south)
        (_local_ned(10.0, 0.0, M.MAV_FRAME_BODY_NED, mask=POSITION_ONLY | 2 | 4), (90.0, 110.0)),  # MAVProxy's guided forward
        (M.MAVLink_set_position_target_global_int_message(0, 1, 191, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POSITION_ONLY,
                                                          int(round(lat * 1e7)), int(round(lon * 1e7)), -2, 0, 0, 0,
                                                          0, 0, 0, 0, 0), (80.0, 130.0)),
        (M.MAVLink_command_int_message(1, 191, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, 0,
                                       int(round(lat * 1e7)), int(round(lon * 1e7)), 0), (80.0, 130.0)),
        (M.MAVLink_command_long_message(1, 191, M.MAV_CMD_DO_REPOSITION, 0, -1, 1, 0, 0, lat, lon, 0), (80.0, 130.0)),
        (M.MAVLink_mission_item_int_message(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16, 2, 1, 0, 0, 0, 0,
                                            int(round(lat * 1e7)), int(round(lon * 1e7)), 0, 0), (80.0, 130.0)),
    ]
    for msg, (n, e) in cases:
        got = target_from_message(msg, HOME, est)
        assert got == pytest.approx((n, e), abs=0.02), msg


def test_bad_targets_are_refused_naming_the_field():
    est = np.zeros(6)
    cases = [
        (_local_ned(float("nan"), 0.0), "x = nan is not a finite number"),
        (_local_ned(0.0, float("inf")), "y = inf is not a finite number"),
        (_local_ned(214000.0, 0.0), "north = 214000 m is more than 5000 m"),
        (_local_ned(1.0, 1.0, mask=0xDFF), "ignores the position"),
        (_local_ned(1.0, 1.0, frame=M.MAV_FRAME_GLOBAL), "coordinate_frame 0"),
        (M.MAVLink_command_long_message(1, 191, M.MAV_CMD_DO_REPOSITION, 0, -1, 1, 0, 0, float("nan"), 8.5, 0),
         "param5 (latitude) = nan"),
        (M.MAVLink_command_int_message(1, 191, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, 0,
                                       2140000000, 85455940, 0), "latitude = 214.0 is outside"),
        (M.MAVLink_command_int_message(1, 191, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, 0,
                                       475000000, 85455940, 0), "more than 5000 m"),  # 11 km north of home
    ]
    for msg, text in cases:
        with pytest.raises(Refused, match=text.replace("(", r"\(").replace(")", r"\)")):
            target_from_message(msg, HOME, est)
    with pytest.raises(Refused, match="no HOME_POSITION"):
        target_from_message(cases[6][0].__class__(1, 191, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_REPOSITION, 0, 0, -1,
                                                  1, 0, 0, 473977420, 85455940, 0), None, est)
    with pytest.raises(Refused, match="needs the position estimate"):
        target_from_message(_local_ned(1.0, 1.0, M.MAV_FRAME_BODY_OFFSET_NED), HOME, None)


def _passes(traj, point, within=3.5) -> bool:
    n, e = np.asarray(traj["north"]), np.asarray(traj["east"])
    return bool(np.min(np.hypot(n - point[0], e - point[1])) <= within)


def test_ground_station_guided_targets_are_flown(tmp_path, steer):
    """A ground station sends GUIDED targets (SET_POSITION_TARGET_LOCAL_NED to the controller,
    DO_REPOSITION to the vehicle while the controller has it, MAVProxy's guided waypoint); each is
    flown by the policy and acknowledged, and bad values are refused while the vehicle flies on."""
    scn = open_water(tmp_path, [[90.0, 300.0]])  # the vehicle's own mission: never flown (--start command)
    with Session(tmp_path, scn, steer, controller_extra=["--start", "command", "--max-time", "400"]) as s:
        s.start()
        assert s.wait_text("AUTO or MISSION_START flies it", 60), s.logs()
        s.gcs.mav.set_position_target_local_ned_send(0, *s.controller_ids, M.MAV_FRAME_LOCAL_NED, POSITION_ONLY,
                                                     100.0, 120.0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        assert s.wait_text("GUIDED: to north 100.0 east 120.0", 30), s.logs()
        assert s.wait_text("target 1/1 reached", 60), s.logs()
        # bad values: refused, named, the controller and the vehicle carry on
        s.command_long(M.MAV_CMD_DO_REPOSITION, (-1, 1, 0, 0, float("nan"), 8.5, 0), target=(1, 1))
        ack = s.wait_ack(M.MAV_CMD_DO_REPOSITION)
        assert ack is not None and ack.result == M.MAV_RESULT_DENIED
        s.command_int(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_INT, (-1, 1), 2140000000, 85455940)
        ack = s.wait_ack(M.MAV_CMD_DO_REPOSITION)
        assert ack is not None and ack.result == M.MAV_RESULT_DENIED
        assert s.wait_text("latitude = 214.0 is outside", 10)
        # DO_REPOSITION (COMMAND_INT, global) to the vehicle: the controller has it, and flies it
        lat, lon = geo(80.0, 135.0)
        mark = len(s.texts)
        s.command_int(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_INT, (-1, 1), int(round(lat * 1e7)),
                      int(round(lon * 1e7)), target=(1, 1))
        ack = s.wait_ack(M.MAV_CMD_DO_REPOSITION)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert s.wait_text("GUIDED: to north 80.0 east 135.0", 30, since=mark), s.logs()
        assert s.wait_text("target 1/1 reached", 60, since=mark), s.logs()
        summary = s.stop_controller()
        p = s.plant_result()
    assert summary["ground_station"]["requests"]["guided"] == 2
    assert summary["ground_station"]["requests"]["refused"] == 2
    assert _passes(p["trajectory"], (100.0, 120.0)) and _passes(p["trajectory"], (80.0, 135.0))
    assert not p["collided"] and p["targets_reached"] == 0  # the vehicle's own mission was never flown


def test_controller_drives_the_autopilot_in_guided(tmp_path, steer):
    """--command guided: the vehicle in GUIDED, the policy's action as velocity setpoints; the
    mission is flown, no MANUAL_CONTROL is sent."""
    scn = open_water(tmp_path, [[90.0, 130.0], [110.0, 150.0]])
    with Session(tmp_path, scn, steer, controller_extra=["--command", "guided"], tlog=True) as s:
        s.start()
        assert s.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
                      and m.custom_mode == link.ARDUSUB_MODES["GUIDED"], 60) is not None, s.logs()
        s.ctrl.wait(120)
        summary = s.controller_summary()
        p = s.plant_result()
    assert summary["mission_state"] == "complete" and summary["command"] == "guided", summary["events"][-5:]
    assert p["targets_reached"] == 2 and not p["collided"]
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(s.tlog)
    kinds, frames = {}, set()
    while True:
        msg = m.recv_match()
        if msg is None:
            break
        kinds[msg.get_type()] = kinds.get(msg.get_type(), 0) + 1
        if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            frames.add((msg.coordinate_frame, msg.type_mask))
    assert kinds.get("MANUAL_CONTROL", 0) == 0 and kinds["SET_POSITION_TARGET_LOCAL_NED"] >= summary["setpoints_sent"] > 50
    assert frames == {(M.MAV_FRAME_BODY_OFFSET_NED, TYPE_MASK_VELOCITY_YAW_RATE)}


def test_guided_setpoints_stream_above_the_autopilots_timeouts(tmp_path, steer):
    """Real time: setpoints go out at 4 Hz (each 2 Hz decision and a resend between), so ArduSub's
    3 s setpoint timeout and PX4's 2 Hz offboard rule are never reached."""
    scn = open_water(tmp_path, [[90.0, 300.0]])
    with Session(tmp_path, scn, steer, controller_extra=["--command", "guided", "--max-time", "8"], lockstep=False,
                 tlog=True) as s:
        s.ctrl.wait(90)
        summary = s.controller_summary()
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(s.tlog)
    t = []
    while True:
        msg = m.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")
        if msg is None:
            break
        t.append(msg._timestamp)
    assert len(t) > 20, summary["events"][-5:]
    gaps = np.diff(t)
    rate = (len(t) - 1) / (t[-1] - t[0])
    assert 3.2 < rate < 5.0, rate  # 4 Hz
    assert gaps.max() < 1.5, gaps.max()  # well inside ArduSub's 3 s (a loaded machine may be late)
