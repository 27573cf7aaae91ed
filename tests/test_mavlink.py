"""The plant-server as a MAVLink vehicle, driven by a pymavlink ground-station script (in-process)."""
from __future__ import annotations

import math
import threading
import time

import pytest

from mapless.mavlink import link
from mapless.mavlink.link import LocalOrigin, mavlink
from mapless.mavlink.plant_server import PlantServer, PlantServerConfig
from mapless.plant.scenario import load_scenario
from mavlink_support import recv


def _server(port, scenario="single-target", **kw):
    kw.setdefault("quiet", True)
    kw.setdefault("idle_timeout", 20.0)
    srv = PlantServer(load_scenario(scenario), PlantServerConfig(connect=f"udpout:127.0.0.1:{port}", **kw))
    th = threading.Thread(target=srv.run, daemon=True)
    th.start()
    return srv, th


def _stop(srv, th):
    srv.stop()
    th.join(timeout=10)
    assert not th.is_alive()


def _recv(conn, kind, timeout=5.0, cond=None):
    return recv(conn, kind, timeout, cond)


def _command(conn, cmd, *params, timeout=3.0):
    p = list(params) + [0] * (7 - len(params))
    conn.mav.command_long_send(1, 1, cmd, 0, *p)
    return _recv(conn, "COMMAND_ACK", timeout, lambda m: m.command == cmd)


@pytest.fixture
def vehicle():
    port = link.free_udp_port()
    gcs = link.connect(f"udpin:127.0.0.1:{port}", 255, 190)
    srv, th = _server(port)
    yield srv, gcs
    _stop(srv, th)
    gcs.close()


def test_vehicle_identity_and_telemetry(vehicle):
    srv, gcs = vehicle
    hb = _recv(gcs, "HEARTBEAT")
    assert hb is not None and hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.type == mavlink.MAV_TYPE_SUBMARINE and hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.custom_mode == 19 and not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    for kind in ("ATTITUDE", "LOCAL_POSITION_NED", "SYS_STATUS", "HOME_POSITION", "GPS_GLOBAL_ORIGIN",
                 "MISSION_CURRENT", "SYSTEM_TIME"):
        assert _recv(gcs, kind) is not None, kind
    scn = load_scenario("single-target")
    gp = _recv(gcs, "GLOBAL_POSITION_INT")
    lat, lon = LocalOrigin().to_global(scn.start_north, scn.start_east)
    assert abs(gp.lat / 1e7 - lat) < 1e-5 and abs(gp.lon / 1e7 - lon) < 1e-5
    assert gp.hdg == pytest.approx(scn.start_heading_deg * 100, abs=5)
    sonars = {}
    end = time.monotonic() + 5
    while len(sonars) < 10 and time.monotonic() < end:
        m = _recv(gcs, "DISTANCE_SENSOR")
        sonars[m.id] = m
    assert sorted(sonars) == list(range(1, 11))
    yaws = [round(math.degrees(2 * math.atan2(m.quaternion[3], m.quaternion[0]))) for _, m in sorted(sonars.items())]
    assert yaws == [-90, -70, -50, -30, -10, 10, 30, 50, 70, 90]  # distinct orientations, port to starboard
    assert all(m.orientation == mavlink.MAV_SENSOR_ROTATION_CUSTOM and m.max_distance == 2000 for m in sonars.values())
    assert all(0 <= m.current_distance <= 2000 for m in sonars.values())


def test_every_command_is_acknowledged_and_arming_works(vehicle):
    srv, gcs = vehicle
    assert _recv(gcs, "HEARTBEAT") is not None
    ack = _command(gcs, 31337)  # not a command the vehicle knows
    assert ack is not None and ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    ack = _command(gcs, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 9)  # SURFACE: no
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    ack = _command(gcs, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 19)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    ack = _command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and ack.target_system == 255
    hb = _recv(gcs, "HEARTBEAT", cond=lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None
    # MANUAL_CONTROL as ArduSub takes it: x = surge, r = yaw, -1000..1000; from the GCS system id only
    t_before = srv.t
    for _ in range(6):
        gcs.mav.manual_control_send(1, 800, 0, 500, -300, 0)
        time.sleep(0.05)
    end = time.monotonic() + 3
    while srv.t < t_before + 1.0 and time.monotonic() < end:
        time.sleep(0.02)
    assert srv.surge == pytest.approx(0.8) and srv.yaw == pytest.approx(-0.3)
    vehicle_port = next(iter(gcs.clients))[1]
    other = link.connect(f"udpout:127.0.0.1:{vehicle_port}", 42, 1)  # not SYSID_MYGCS: ignored
    ignored = srv.manual_ignored
    other.mav.manual_control_send(1, 1000, 0, 500, 1000, 0)
    end = time.monotonic() + 3
    while srv.manual_ignored == ignored and time.monotonic() < end:
        time.sleep(0.02)
    other.close()
    assert srv.manual_ignored == ignored + 1 and srv.surge == pytest.approx(0.8)
    ack = _command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert _command(gcs, mavlink.MAV_CMD_GET_HOME_POSITION).result == mavlink.MAV_RESULT_ACCEPTED
    assert _recv(gcs, "HOME_POSITION") is not None


def test_mission_upload_and_download(vehicle):
    """ArduSub's convention: seq 0 is home (never flown), the targets are seq 1..N."""
    srv, gcs = vehicle
    assert _recv(gcs, "HEARTBEAT") is not None
    origin = LocalOrigin()
    home = (0.0, 0.0, 0.0)  # what a ground station sends as home is stored, never flown
    pts = [(100.0, 200.0, 4.0), (60.0, 150.0, 3.0)]
    gcs.mav.mission_count_send(1, 1, len(pts) + 1, 0)
    for seq, (n, e, r) in enumerate([home] + pts):
        req = _recv(gcs, "MISSION_REQUEST_INT", cond=lambda m, s=seq: m.seq == s)
        assert req is not None, seq
        gcs.mav.send(link.waypoint_item(seq, n, e, r, origin, 1, 1, global_frame=(seq != 2)))
    ack = _recv(gcs, "MISSION_ACK")
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    assert [tuple(round(x, 2) for x in m) for m in srv.mission] == [tuple(p) for p in pts]
    cur = _recv(gcs, "MISSION_CURRENT", cond=lambda m: m.total == 2)  # total: home not counted
    assert cur is not None and cur.seq == 1
    assert srv.plant.get("target_north") == pytest.approx(100.0, abs=0.05)  # flying to seq 1, not home
    # download it again: home at seq 0 (the vehicle's own), the targets after it
    gcs.mav.mission_request_list_send(1, 1, 0)
    assert _recv(gcs, "MISSION_COUNT").count == 3
    gcs.mav.mission_request_int_send(1, 1, 0, 0)
    item = _recv(gcs, "MISSION_ITEM_INT", cond=lambda m: m.seq == 0)
    scn = load_scenario("single-target")
    assert link.item_to_local(item, origin) == pytest.approx((scn.start_north, scn.start_east), abs=0.02)
    gcs.mav.mission_request_int_send(1, 1, 2, 0)
    item = _recv(gcs, "MISSION_ITEM_INT", cond=lambda m: m.seq == 2)
    assert link.item_to_local(item, origin) == pytest.approx((60.0, 150.0)) and item.param2 == 3.0
    # set current: seq 2 is the second target; seq 0 restarts at the first, as ArduPilot
    assert _command(gcs, mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 2).result == mavlink.MAV_RESULT_ACCEPTED
    assert srv.mission_current == 1 and srv.plant.get("target_north") == pytest.approx(60.0, abs=0.05)
    assert _command(gcs, mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 0).result == mavlink.MAV_RESULT_ACCEPTED
    assert srv.mission_current == 0
    assert _command(gcs, mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 3).result == mavlink.MAV_RESULT_DENIED
    # unsupported items are refused
    gcs.mav.mission_count_send(1, 1, 2, 0)
    assert _recv(gcs, "MISSION_REQUEST_INT") is not None
    gcs.mav.send(link.waypoint_item(0, 1, 1, 1, origin, 1, 1))
    assert _recv(gcs, "MISSION_REQUEST_INT", cond=lambda m: m.seq == 1) is not None
    bad = link.waypoint_item(1, 1, 1, 1, origin, 1, 1)
    bad.command = mavlink.MAV_CMD_NAV_LAND
    gcs.mav.send(bad)
    assert _recv(gcs, "MISSION_ACK").type == mavlink.MAV_MISSION_UNSUPPORTED
    assert len(srv.mission) == 2


def test_the_preloaded_mission_starts_at_seq_1_and_reports_reached_by_seq(tmp_path):
    """The scenario's targets are seq 1..N; MISSION_ITEM_REACHED carries the target's seq."""
    port = link.free_udp_port()
    gcs = link.connect(f"udpin:127.0.0.1:{port}", 255, 190)
    srv, th = _server(port)
    try:
        cur = _recv(gcs, "MISSION_CURRENT")
        assert cur.seq == 1 and cur.total == len(load_scenario("single-target").target_points)
        srv.plant.set_inputs(target_north=srv.truth_n[-1], target_east=srv.truth_e[-1])  # the vehicle is there
        assert _command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
        for _ in range(3):
            gcs.mav.manual_control_send(1, 0, 0, 500, 0, 0)
            time.sleep(0.05)
        reached = _recv(gcs, "MISSION_ITEM_REACHED")
        assert reached is not None and reached.seq == 1 and srv.reached == [0]
        done = _recv(gcs, "MISSION_CURRENT", cond=lambda m: m.mission_state == mavlink.MISSION_STATE_COMPLETE)
        assert done.seq == done.total
    finally:
        _stop(srv, th)
        gcs.close()


def test_signing_rejects_unsigned_and_wrongly_signed_commands(tmp_path):
    keyfile = tmp_path / "key"
    keyfile.write_text("correct horse battery staple\n")
    key = link.load_signing_key(keyfile)
    assert len(key) == 32
    port = link.free_udp_port()
    gcs = link.connect(f"udpin:127.0.0.1:{port}", 255, 190)
    srv, th = _server(port, signing_key=key)
    try:
        hb = _recv(gcs, "HEARTBEAT")
        assert hb is not None and hb.get_msgbuf()[2] & mavlink.MAVLINK_IFLAG_SIGNED  # the vehicle signs what it sends
        # unsigned: no answer, counted
        gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        gcs.mav.manual_control_send(1, 1000, 0, 500, 0, 0)
        assert _recv(gcs, "COMMAND_ACK", timeout=1.0) is None
        time.sleep(0.3)
        assert srv.signing.by_type.get("MANUAL_CONTROL", 0) >= 1
        assert srv.signing.by_type.get("COMMAND_LONG", 0) >= 1
        assert not srv.armed and srv.manual_count == 0
        # wrongly signed: rejected too
        gcs.setup_signing(b"\x01" * 32, sign_outgoing=True)
        gcs.mav.manual_control_send(1, 1000, 0, 500, 0, 0)
        time.sleep(0.3)
        assert srv.manual_count == 0 and srv.signing.rejected >= 3
        # signed with the key: accepted
        gcs.setup_signing(key, sign_outgoing=True)
        ack = _command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        gcs.mav.manual_control_send(1, 500, 0, 500, 0, 0)
        end = time.monotonic() + 2
        while srv.manual_count == 0 and time.monotonic() < end:
            time.sleep(0.02)
        assert srv.manual_count >= 1 and srv.surge == pytest.approx(0.5)
        stats = srv.signing.as_dict(srv.conn)
        assert stats["bad_signature"] >= 1 and stats["rejected_by_type"]["MANUAL_CONTROL"] >= 2
    finally:
        _stop(srv, th)
        gcs.close()


def test_urls_and_keys_are_checked(tmp_path):
    from mapless.errors import UserError

    assert link.parse_url("/dev/ttyACM0:921600") == ("/dev/ttyACM0", 921600)
    assert link.parse_url("udpin:0.0.0.0:14550") == ("udpin:0.0.0.0:14550", None)
    with pytest.raises(UserError, match="not a pymavlink URL"):
        link.parse_url("http://example.com")
    with pytest.raises(UserError, match="KIND:HOST:PORT"):
        link.parse_url("udpin:14550")
    (tmp_path / "hex").write_text("ab" * 32)
    assert link.load_signing_key(tmp_path / "hex") == bytes.fromhex("ab" * 32)
    (tmp_path / "empty").write_text("")
    with pytest.raises(UserError, match="empty"):
        link.load_signing_key(tmp_path / "empty")


def test_tlog_is_readable_by_pymavlink(tmp_path):
    from pymavlink import mavutil

    path = tmp_path / "run.tlog"
    log = link.Tlog(path, clock=lambda: 1.7e9)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    log.write(mavlink.MAVLink_heartbeat_message(12, 3, 0, 19, 3, 3).pack(mav))
    log.write(mavlink.MAVLink_attitude_message(500, 0, 0, 1.0, 0, 0, 0.1).pack(mav), t=1.7e9 + 0.5)
    log.close()
    m = mavutil.mavlink_connection(str(path))
    hb = m.recv_match(type="HEARTBEAT")
    att = m.recv_match(type="ATTITUDE")
    assert hb.type == 12 and att.yaw == pytest.approx(1.0) and att._timestamp == pytest.approx(1.7e9 + 0.5)


def test_parameters_for_ground_stations(vehicle):
    srv, gcs = vehicle
    assert _recv(gcs, "HEARTBEAT") is not None
    gcs.mav.param_request_list_send(1, 1)
    got = {}
    end = time.monotonic() + 5
    while time.monotonic() < end:
        m = _recv(gcs, "PARAM_VALUE", timeout=1.0)
        if m is None:
            break
        got[m.param_id] = m.param_value
        if len(got) == m.param_count:
            break
    assert got["SYSID_MYGCS"] == 255 and got["FS_PILOT_TIMEOUT"] == pytest.approx(1.5)
    gcs.mav.param_set_send(1, 1, b"FS_PILOT_TIMEOUT", 2.5, mavlink.MAV_PARAM_TYPE_REAL32)
    m = _recv(gcs, "PARAM_VALUE", cond=lambda m: m.param_id == "FS_PILOT_TIMEOUT")
    assert m.param_value == pytest.approx(2.5) and srv.cfg.pilot_timeout == pytest.approx(2.5)


def test_a_forged_signed_frame_neither_passes_nor_locks_the_stream_out():
    key = bytes(range(32))
    port = link.free_udp_port()
    rx = link.connect(f"udpin:127.0.0.1:{port}", 1, 1)
    stats = link.enable_signing(rx, key)
    tx = link.connect(f"udpout:127.0.0.1:{port}", 255, 191)
    tx.setup_signing(key, sign_outgoing=True)

    def frame(x):
        return bytes(mavlink.MAVLink_manual_control_message(1, x, 0, 500, 0, 0).pack(tx.mav))

    def got():
        time.sleep(0.05)
        return [m.x for m in link.recv_messages(rx) if m.get_type() == "MANUAL_CONTROL"]

    try:
        first = frame(100)
        tx.write(first)
        assert got() == [100]
        forged = bytearray(frame(200))
        forged[-7] ^= 0x80  # the top bit of the 48-bit timestamp: the CRC does not cover it
        tx.write(bytes(forged))
        assert got() == []
        tx.write(frame(300))
        assert got() == [300]  # the genuine stream goes on
        tx.write(first)  # a replay
        assert got() == []
        assert stats.rejected >= 2
    finally:
        rx.close()
        tx.close()


def test_controller_holds_zero_thrust_when_the_vehicle_leaves_its_mode(tmp_path):
    """A ground station switches the vehicle to STABILIZE mid-run: the controller's failsafe."""
    import json
    import sys as _sys

    from mapless.controller.runtime import Controller, ControllerConfig

    _sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from controller_support import save, steer_model

    policy = save(steer_model(), tmp_path / "steer.onnx")
    mission = tmp_path / "m.json"
    mission.write_text(json.dumps({"targets": [[90.0, 300.0]]}))
    port = link.free_udp_port()
    # the vehicle obeys the controller's system, as `mapless sitl` sets it up (ArduSub: SYSID_MYGCS)
    srv, th = _server(port, realtime=True, gcs_sysid=link.CONTROLLER_SYSID)
    ctrl = Controller(ControllerConfig(connect=f"udpin:127.0.0.1:{port}", policy=policy, mission=str(mission),
                                       rate=4.0, max_time=6.0, quiet=True))
    result = {}
    ct = threading.Thread(target=lambda: result.update(ctrl.run()), daemon=True)
    ct.start()
    try:
        end = time.monotonic() + 20
        while not srv.armed and time.monotonic() < end:
            time.sleep(0.05)
        time.sleep(1.5)
        srv.mode = link.ARDUSUB_MODES["STABILIZE"]  # as a ground station's mode change would
        time.sleep(1.5)
        assert srv.surge == 0.0
        srv.mode = link.ARDUSUB_MODES["MANUAL"]
        time.sleep(1.5)
        assert srv.surge > 0.5
        ct.join(timeout=20)
    finally:
        _stop(srv, th)
    texts = [e["text"] for e in result["events"]]
    assert any("FAILSAFE vehicle in mode STABILIZE, not MANUAL" in t for t in texts), texts
    assert any("all clear, resuming" in t for t in texts)


def _upload_one(gcs, item, timeout=3.0):
    """A mission of home (seq 0) and `item` as seq 1, sent on the vehicle's requests; its MISSION_ACK."""
    gcs.mav.mission_count_send(1, 1, 2, 0)
    assert _recv(gcs, "MISSION_REQUEST_INT", timeout, lambda m: m.seq == 0) is not None
    gcs.mav.send(link.waypoint_item(0, 10.0, 10.0, 0.0, LocalOrigin(), 1, 1))
    assert _recv(gcs, "MISSION_REQUEST_INT", timeout, lambda m: m.seq == 1) is not None
    item.seq = 1
    gcs.mav.send(item)
    return _recv(gcs, "MISSION_ACK", timeout)


def test_frames_that_ended_the_vehicle_are_refused_and_it_carries_on(vehicle):
    """Issue 24, defect 1: seven valid frames each ended the plant-server with a traceback."""
    srv, gcs = vehicle
    assert _recv(gcs, "HEARTBEAT") is not None
    nan, inf = float("nan"), float("inf")
    C = mavlink
    for cmd, params in ((C.MAV_CMD_DO_SET_MODE, (1, inf)), (C.MAV_CMD_DO_SET_MODE, (1, nan)),
                        (C.MAV_CMD_DO_SET_MISSION_CURRENT, (nan,)), (C.MAV_CMD_REQUEST_MESSAGE, (nan,)),
                        (C.MAV_CMD_COMPONENT_ARM_DISARM, (nan,)), (C.MAV_CMD_COMPONENT_ARM_DISARM, (-inf,))):
        ack = _command(gcs, cmd, *params)
        assert ack is not None and ack.result == C.MAV_RESULT_DENIED, (cmd, params)
    assert not srv.armed  # ARM with NaN was taken as disarm, now it is neither
    origin = LocalOrigin()
    mission_before = list(srv.mission)
    for field, value, result in (("x", nan, C.MAV_MISSION_INVALID_PARAM5_X), ("x", inf, C.MAV_MISSION_INVALID_PARAM5_X),
                                 ("y", -inf, C.MAV_MISSION_INVALID_PARAM6_Y),
                                 ("param2", inf, C.MAV_MISSION_INVALID_PARAM2)):
        lat, lon = origin.to_global(50.0, 60.0)
        item = C.MAVLink_mission_item_message(1, 1, 0, C.MAV_FRAME_GLOBAL_RELATIVE_ALT, C.MAV_CMD_NAV_WAYPOINT, 0, 1,
                                              0, 2.0, 0, nan, lat, lon, 0.0, 0)
        setattr(item, field, value)
        ack = _upload_one(gcs, item)
        assert ack is not None and ack.type == result, (field, value)
    item = link.waypoint_item(0, 50.0, 60.0, 2.0, origin, 1, 1)
    item.param2 = inf  # acknowledged, then refused by the FMU as an input
    assert _upload_one(gcs, item).type == C.MAV_MISSION_INVALID_PARAM2
    assert srv.mission == mission_before  # no refused upload replaced the mission
    assert srv.handler_errors == 0 and sum(srv.refused.values()) >= 11
    # still flying: telemetry on, and a good command still answered
    assert _recv(gcs, "HEARTBEAT") is not None
    assert _command(gcs, C.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == C.MAV_RESULT_ACCEPTED


def test_an_exception_in_one_handler_is_logged_and_the_vehicle_carries_on(vehicle, caplog):
    srv, gcs = vehicle
    assert _recv(gcs, "HEARTBEAT") is not None

    def broken(msg):
        raise RuntimeError("a handler bug")

    srv._handlers["MISSION_CLEAR_ALL"] = broken
    with caplog.at_level("ERROR", logger="mapless.mavlink.plant_server"):
        gcs.mav.mission_clear_all_send(1, 1, 0)
        end = time.monotonic() + 3
        while srv.handler_errors == 0 and time.monotonic() < end:
            time.sleep(0.02)
    assert srv.handler_errors == 1
    assert any("MISSION_CLEAR_ALL" in r.getMessage() and r.exc_info for r in caplog.records)
    assert _command(gcs, mavlink.MAV_CMD_GET_HOME_POSITION).result == mavlink.MAV_RESULT_ACCEPTED


def test_out_of_range_values_are_refused(vehicle):
    """Issue 24, defect 2: a waypoint at latitude 214 deg or 214 km away, FS_PILOT_TIMEOUT inf or 1e-9."""
    srv, gcs = vehicle
    assert _recv(gcs, "HEARTBEAT") is not None
    C = mavlink
    origin = LocalOrigin()
    item = link.waypoint_item(0, 50.0, 60.0, 2.0, origin, 1, 1)
    item.x = 2_140_000_000  # 214 deg
    assert _upload_one(gcs, item).type == C.MAV_MISSION_INVALID_PARAM5_X
    item = link.waypoint_item(0, 214_000.0, 60.0, 2.0, origin, 1, 1, global_frame=False)  # 214 km north
    assert _upload_one(gcs, item).type == C.MAV_MISSION_INVALID_PARAM5_X
    item = link.waypoint_item(0, 50.0, -30.0, 2.0, origin, 1, 1)  # west of the world
    assert _upload_one(gcs, item).type == C.MAV_MISSION_INVALID_PARAM6_Y
    ok = link.waypoint_item(0, 50.0, 60.0, 2.0, origin, 1, 1)
    assert _upload_one(gcs, ok).type == C.MAV_MISSION_ACCEPTED
    for bad in (float("inf"), 1e-9, 3.5, float("nan")):  # ArduSub's FS_PILOT_TIMEOUT @Range: 0.1 3.0
        gcs.mav.param_set_send(1, 1, b"FS_PILOT_TIMEOUT", bad, C.MAV_PARAM_TYPE_REAL32)
        m = _recv(gcs, "PARAM_VALUE", cond=lambda m: m.param_id == "FS_PILOT_TIMEOUT")
        assert m.param_value == pytest.approx(1.5) and srv.cfg.pilot_timeout == pytest.approx(1.5), bad
    gcs.mav.param_set_send(1, 1, b"FS_PILOT_INPUT", 7, C.MAV_PARAM_TYPE_REAL32)  # 0, 1 or 2
    assert _recv(gcs, "PARAM_VALUE", cond=lambda m: m.param_id == "FS_PILOT_INPUT").param_value == 1
    assert srv.refused["PARAM_SET"] == 5 and srv.handler_errors == 0


def test_bad_ids_on_the_command_line_are_one_clear_line():
    from mapless.errors import UserError

    with pytest.raises(UserError, match=r"--sysid 300: is outside \[1, 255\]"):
        PlantServer(load_scenario("single-target"), PlantServerConfig(sysid=300))
    with pytest.raises(UserError, match="--pilot-timeout"):
        PlantServer(load_scenario("single-target"), PlantServerConfig(pilot_timeout=float("inf")))


def test_the_field_rules_table():
    from mapless.mavlink import validate

    C = mavlink
    area = validate.OperatingArea(LocalOrigin(), 400.0, 400.0)

    def cmd(command, *p):
        p = list(p) + [0.0] * (7 - len(p))
        return C.MAVLink_command_long_message(1, 1, command, 0, *p)

    assert validate.check(cmd(C.MAV_CMD_DO_SET_MODE, 1, 19)) is None
    r = validate.check(cmd(C.MAV_CMD_DO_SET_MODE, 1, 19.5))
    assert r.field == "param2" and "whole" in r.reason and str(r).startswith("COMMAND_LONG.param2 = 19.5")
    assert validate.check(cmd(C.MAV_CMD_COMPONENT_ARM_DISARM, 2)).param == 1
    assert validate.check(cmd(31337, float("nan"))) is None  # not handled: answered UNSUPPORTED by the vehicle
    mc = C.MAVLink_manual_control_message(1, 1000, 0, 500, 32767, 0)  # INT16_MAX: axis unused
    assert validate.check(mc) is None
    mc.x = -32768
    assert validate.check(mc).field == "x"
    nan_yaw = link.waypoint_item(1, 10.0, 10.0, 2.0, LocalOrigin(), 1, 1)  # yaw NaN: keep the heading
    assert validate.check(nan_yaw, area) is None
    sp = C.MAVLink_set_position_target_local_ned_message(0, 1, 1, C.MAV_FRAME_LOCAL_NED, 0b0000_1111_1100_0111,
                                                         float("nan"), 0, 0, 1.0, 0.0, 0, 0, 0, 0, 0, 0.1)
    assert validate.check(sp, area) is None  # x masked out: never read
    sp.vx = float("inf")
    assert validate.check(sp, area).field == "vx"


def test_guided_velocity_setpoints_as_ardusub_takes_them(vehicle):
    """GUIDED: SET_POSITION_TARGET_LOCAL_NED with the velocity mask (vx, yaw rate) is flown by the
    vehicle's own speed and yaw-rate controller; 3 s without one, it stops (ArduSub)."""
    srv, gcs = vehicle
    C = mavlink
    assert _recv(gcs, "HEARTBEAT") is not None
    assert _command(gcs, C.MAV_CMD_DO_SET_MODE, C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4).result == C.MAV_RESULT_ACCEPTED
    hb = _recv(gcs, "HEARTBEAT", cond=lambda m: m.custom_mode == 4)
    assert hb.base_mode & C.MAV_MODE_FLAG_GUIDED_ENABLED
    assert _command(gcs, C.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == C.MAV_RESULT_ACCEPTED
    mask = 0b0000_0101_1100_0111  # use vx, vy, vz and the yaw rate; ignore position, acceleration, yaw

    def frame_after(send):
        before = srv.frames
        send()
        end = time.monotonic() + 2
        while srv.frames == before and time.monotonic() < end:
            time.sleep(0.005)

    for _ in range(40):  # lockstep: one 0.5 s step per setpoint
        frame_after(lambda: gcs.mav.set_position_target_local_ned_send(0, 1, 1, C.MAV_FRAME_BODY_NED, mask, 0, 0, 0,
                                                                        0.8, 0, 0, 0, 0, 0, 0, 0.05))
    out = srv._last_out
    assert out["ins_u"] == pytest.approx(0.8, abs=0.05) and out["ins_r"] == pytest.approx(0.05, abs=0.01)
    assert srv.setpoints == 40
    for _ in range(12):  # 6 s of MANUAL_CONTROL only (the pilot-input failsafe stays fed)
        frame_after(lambda: gcs.mav.manual_control_send(1, 0, 0, 500, 0, 0))
    assert srv.setpoint is None and srv._last_out["ins_u"] < 0.5  # stopped after 3 s
    assert _recv(gcs, "STATUSTEXT", cond=lambda m: "no setpoint for 3 s" in m.text) is not None


def _until(cond, timeout=3.0) -> bool:
    end = time.monotonic() + timeout
    while not cond() and time.monotonic() < end:
        time.sleep(0.005)
    return cond()


def _rc(gcs, forward=65535, yaw=65535):
    ch = [65535] * 18
    ch[3], ch[4] = yaw, forward  # ArduSub's RCMAP: channel 4 yaw, 5 forward
    gcs.mav.rc_channels_override_send(1, 1, *ch)


def test_rc_channels_override_from_the_ground_station_flies_the_vehicle(vehicle):
    """A ground station on the vehicle without the controller: RC_CHANNELS_OVERRIDE from
    SYSID_MYGCS is pilot input as in ArduSub (channel 5 forward, 4 yaw; it feeds the pilot-input
    failsafe; 0 releases a channel to neutral); from another system it is ignored."""
    srv, gcs = vehicle
    C = mavlink
    assert _recv(gcs, "HEARTBEAT") is not None
    assert _command(gcs, C.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == C.MAV_RESULT_ACCEPTED
    before = srv.frames
    for _ in range(16):  # lockstep: each override is the frame's command, 0.5 s each
        n = srv.frames
        _rc(gcs, forward=1900, yaw=1540)
        end = time.monotonic() + 2
        while srv.frames == n and time.monotonic() < end:
            time.sleep(0.005)
    assert srv.frames - before >= 15 and srv.rc_overrides == 16
    assert srv.surge == pytest.approx(1.0) and srv.yaw == pytest.approx(0.1)
    assert srv._last_out["ins_u"] > 0.5 and not srv.pilot_failsafe
    _rc(gcs, forward=0)  # released: neutral, the yaw channel kept
    assert _until(lambda: srv.rc_overrides == 17)
    assert srv.surge == 0.0 and srv.yaw == pytest.approx(0.1)
    _rc(gcs, forward=2500)  # not a servo pulse: the frame is dropped and counted
    assert _until(lambda: srv.refused.get("RC_CHANNELS_OVERRIDE") == 1)
    assert srv.surge == 0.0 and srv.rc_overrides == 17
    other = mavlink.MAVLink(None, srcSystem=42, srcComponent=190)
    msg = other.rc_channels_override_encode(1, 1, *([65535] * 4 + [1900] + [65535] * 13))
    msg.pack(other)
    ignored = srv.manual_ignored
    srv.handle(msg)
    assert srv.manual_ignored == ignored + 1 and srv.surge == 0.0


def test_do_reposition_in_guided_as_ardusub(vehicle):
    """DO_REPOSITION sent to the vehicle: denied outside GUIDED unless param2 has the change-mode
    flag (ArduSub's handle_command_int_do_reposition); then the point is GUIDED's target and the
    vehicle's own controller flies to it. A point off the globe or outside the world is denied."""
    srv, gcs = vehicle
    C = mavlink
    assert _recv(gcs, "HEARTBEAT") is not None
    origin = srv.cfg.origin
    n0, e0 = srv._last_out["ins_north"], srv._last_out["ins_east"]
    lat, lon = origin.to_global(n0 + 20.0, e0)

    def reposition(flags, la, lo, long=False):
        if long:
            return _command(gcs, C.MAV_CMD_DO_REPOSITION, -1, flags, 0, math.nan, la, lo, 0)
        gcs.mav.command_int_send(1, 1, C.MAV_FRAME_GLOBAL_INT, C.MAV_CMD_DO_REPOSITION, 0, 0, -1, flags, 0, math.nan,
                                 int(la * 1e7), int(lo * 1e7), 0)
        return _recv(gcs, "COMMAND_ACK", 3, lambda m: m.command == C.MAV_CMD_DO_REPOSITION)

    assert reposition(0, lat, lon).result == C.MAV_RESULT_DENIED and srv.mode != 4  # MANUAL, no flag
    assert reposition(C.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 21.4, lon).result == C.MAV_RESULT_DENIED  # off the world
    assert _command(gcs, C.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, 214.0, lon, 0).result == C.MAV_RESULT_DENIED
    assert reposition(C.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, lat, lon).result == C.MAV_RESULT_ACCEPTED
    assert _recv(gcs, "HEARTBEAT", cond=lambda m: m.custom_mode == 4) is not None  # GUIDED
    assert srv.setpoint.point == pytest.approx((n0 + 20.0, e0), abs=0.05)
    assert _command(gcs, C.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == C.MAV_RESULT_ACCEPTED
    for _ in range(80):  # lockstep: 40 s, stepped by the (ignored in GUIDED) pilot stream
        n = srv.frames
        gcs.mav.manual_control_send(1, 0, 0, 500, 0, 0)
        end = time.monotonic() + 2
        while srv.frames == n and time.monotonic() < end:
            time.sleep(0.005)
    out = srv._last_out
    assert math.hypot(out["north"] - (n0 + 20.0), out["east"] - e0) < 5.0, (out["north"], out["east"], n0, e0)
    # in GUIDED already, COMMAND_LONG (degrees in param5/6) without the flag is taken
    lat2, lon2 = origin.to_global(n0 + 10.0, e0 - 10.0)
    assert reposition(0, lat2, lon2, long=True).result == C.MAV_RESULT_ACCEPTED, (srv.mode, srv.refused)
    assert srv.setpoint.point == pytest.approx((n0 + 10.0, e0 - 10.0), abs=1.0)  # float32 degrees: ~0.5 m
