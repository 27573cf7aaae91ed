"""MAVSDK-Python (mavsdk<4, which ships mavsdk_server) against the plant-server in real time:
it connects, sees health OK and the version, sets parameters, uploads a mission with
mission_raw and starts it; the vehicle flies it in AUTO.

MAVSDK's own `mission_raw.start_mission()` switches the flight mode, which MAVSDK cannot map for
MAV_TYPE_SUBMARINE ("Cannot translate flight mode to ArduPilot mode, for MAV_TYPE: 12"), so the
mission is started with MAV_CMD_MISSION_START sent through MAVSDK's mavlink_direct plugin, as
an ArduSub user of MAVSDK does.
"""
from __future__ import annotations

import asyncio
import json
import math
import threading
import warnings

import pytest

from mapless.mavlink import link
from mapless.mavlink.link import mavlink
from mapless.mavlink.plant_server import AUTO, PlantServer, PlantServerConfig
from mapless.plant.scenario import load_scenario

with warnings.catch_warnings():
    warnings.simplefilter("ignore", FutureWarning)  # the package's note that it was renamed mavsdk-grpc
    from mavsdk import System
    from mavsdk.mavlink_direct import MavlinkMessage
    from mavsdk.mission_raw import MissionItem


async def _first(stream, pred, timeout):
    async def scan():
        async for x in stream:
            if pred(x):
                return x
    return await asyncio.wait_for(scan(), timeout)


def test_mavsdk_connects_sees_health_and_version_and_flies_a_mission_raw():
    port, grpc_port = link.free_udp_port(), link.free_udp_port()
    srv = PlantServer(load_scenario("single-target"),
                      PlantServerConfig(connect=f"udpout:127.0.0.1:{port}", realtime=True, quiet=True, idle_timeout=30))
    th = threading.Thread(target=srv.run, daemon=True)
    th.start()
    got = {}

    async def fly():
        drone = System(port=grpc_port)
        await drone.connect(system_address=f"udpin://127.0.0.1:{port}")
        await _first(drone.core.connection_state(), lambda s: s.is_connected, 20)
        got["version"] = await asyncio.wait_for(drone.info.get_version(), 10)
        got["health"] = await _first(drone.telemetry.health(),
                                     lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable, 10)
        got["all_ok"] = await _first(drone.telemetry.health_all_ok(), lambda ok: ok, 5)
        # no joystick here: the pilot-input failsafe off, as an ArduSub user of AUTO without one does
        await drone.param.set_param_float("FS_PILOT_INPUT", 0.0)
        await drone.param.set_param_float("WPNAV_SPEED", 200.0)  # cm/s
        got["speed"] = await drone.param.get_param_float("WPNAV_SPEED")
        o, n0, e0 = srv.cfg.origin, srv.truth_n[0], srv.truth_e[0]
        ahead = math.radians(srv.scenario.start_heading_deg)  # 6 m straight ahead of the start
        items = []
        for seq, (n, e) in enumerate([(n0, e0), (n0 + 6 * math.cos(ahead), e0 + 6 * math.sin(ahead))]):  # 0: home
            lat, lon = o.to_global(n, e)
            items.append(MissionItem(seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_WAYPOINT,
                                     int(seq == 0), 1, 0.0, 2.0, 0.0, float("nan"), int(round(lat * 1e7)),
                                     int(round(lon * 1e7)), 0.0, mavlink.MAV_MISSION_TYPE_MISSION))
        await asyncio.wait_for(drone.mission_raw.upload_mission(items), 10)
        got["mission"] = list(srv.mission)
        await asyncio.wait_for(drone.action.arm(), 10)
        start = {"target_system": 1, "target_component": 1, "command": mavlink.MAV_CMD_MISSION_START,
                 "confirmation": 0, **{f"param{i}": 0 for i in range(1, 8)}}
        await drone.mavlink_direct.send_message(MavlinkMessage("COMMAND_LONG", 245, 190, 1, 1, json.dumps(start)))
        got["done"] = await _first(drone.mission_raw.mission_progress(), lambda p: p.current == p.total, 25)
        await asyncio.wait_for(drone.action.disarm(), 10)

    try:
        asyncio.run(fly())
    finally:
        srv.stop()
        th.join(timeout=10)
    assert not th.is_alive()
    v = got["version"]
    assert (v.flight_sw_major, v.flight_sw_minor) == tuple(int(x) for x in
                                                           __import__("importlib.metadata").metadata.version("mapless")
                                                           .split(".")[:2])
    assert got["all_ok"] and got["health"].is_local_position_ok
    assert got["speed"] == pytest.approx(200.0) and srv.cfg.guided_speed == pytest.approx(2.0)
    assert len(got["mission"]) == 1  # home is not a target
    assert srv.mode == AUTO and srv.reached == [0] and srv.mission_complete and not srv.collided
    assert got["done"].total == 2  # MAVSDK counts home as an item
    assert srv.commands.get(mavlink.MAV_CMD_REQUEST_MESSAGE, 0) < 20  # AUTOPILOT_VERSION answered: no storm
    assert srv.handler_errors == 0 and not srv.refused
