"""The fence on MAVLink (mavlink/fence.py, mission_type FENCE in mavlink/mission_protocol.py):
the plant-server serves the scenario's operating area as an inclusion polygon and takes a
ground station's fence as ArduPilot does; the controller downloads it after the mission and
gives the navigation layer the same operating area as `--mission-from-scenario` does. Real
ground stations (MAVSDK-Python, MAVProxy) read and write it."""
from __future__ import annotations

import asyncio
import json
import math
import os
import sys
import threading
import time
import warnings

import numpy as np
import pytest

from mapless.plant.scenario import scenario_fence
from mapless.controller.runtime import Controller, ControllerConfig
from mapless.mavlink import fence, link, mission_protocol
from mapless.mavlink.link import LocalOrigin, mavlink
from mapless.mavlink.mission_protocol import FENCE, MISSION, Refused
from mapless.mavlink.plant_server import PlantServer, PlantServerConfig
from mapless.plant.scenario import load_scenario, open_water_toml

sys.path.insert(0, os.path.dirname(__file__))
from controller_support import save, steer_model  # noqa: E402
from mavlink_support import recv, start_vehicle, stop_vehicle  # noqa: E402

WALLED = "single-target"  # a walled world, 180 x 360 m: its fence is (0, 180, 0, 360)


def _unwalled(tmp_path):
    """A world without walls (open all round): it has no operating area to fence in."""
    p = tmp_path / "unwalled.toml"
    p.write_text(open_water_toml("unwalled", [[50.0, 60.0]], description="test: no walls")
                 .replace("walls = true", "walls = false"))
    scn = load_scenario(p)
    assert not scn.walls and scenario_fence(scn) is None
    return scn


@pytest.fixture
def vehicle():
    srv, th, gcs = start_vehicle(load_scenario(WALLED))
    yield srv, gcs
    stop_vehicle(srv, th, gcs)


def _download(gcs, mission_type=FENCE, timeout=1.0):
    return mission_protocol.download(gcs, (1, 1), lambda pred, s: recv(gcs, None, s, pred), timeout,
                                     mission_type=mission_type)


def _upload(gcs, items, mission_type=FENCE, timeout=3.0):
    """MISSION_COUNT, then each item the vehicle asks for: (its MISSION_ACK or None, STATUSTEXTs)."""
    gcs.mav.mission_count_send(1, 1, len(items), mission_type)
    texts = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = gcs.recv_match(blocking=True, timeout=0.1)
        if m is None:
            continue
        if m.get_type() == "STATUSTEXT":
            texts.append(m.text)
        elif m.get_type() == "MISSION_ACK" and m.mission_type == mission_type:
            return m, texts
        elif m.get_type() == "MISSION_REQUEST_INT" and m.mission_type == mission_type:
            gcs.mav.send(items[m.seq])
    return None, texts


def _polygon(points, command=fence.VERTEX_INCLUSION, first=0, origin=LocalOrigin()):
    """Vertex items of the local points (north, east), seq from `first`."""
    return [fence.vertex_item(first + k, *origin.to_global(n, e), len(points), command, 1, 1)
            for k, (n, e) in enumerate(points)]


def _corners(box):
    n0, n1, e0, e1 = box
    return [(n0, e0), (n1, e0), (n1, e1), (n0, e1)]


# -- the vehicle's end ---------------------------------------------------------------------------
def test_the_operating_area_comes_back_as_the_same_box_over_udp(vehicle):
    srv, gcs = vehicle
    items = _download(gcs)
    area = scenario_fence(load_scenario(WALLED))
    assert area == (0.0, 180.0, 0.0, 360.0)
    assert [it.seq for it in items] == [0, 1, 2, 3]
    for it in items:
        assert (it.mission_type, it.command, it.frame, it.param1) == (FENCE, fence.VERTEX_INCLUSION,
                                                                       mavlink.MAV_FRAME_GLOBAL, 4.0)
    origin = LocalOrigin()
    for it, (n, e) in zip(items, _corners(area)):  # 1e-7 degrees: within 1 cm of where it was
        assert origin.to_local(it.x / 1e7, it.y / 1e7) == pytest.approx((n, e), abs=0.01)
    got = fence.navigation_fence(items, origin.to_local)
    assert got.box == area and got.vertices == 4  # exactly: the same grid to the cell
    # the mission is still its own plan, home first, of its own type
    mission = _download(gcs, MISSION)
    assert [it.seq for it in mission] == [0, 1] and {it.mission_type for it in mission} == {MISSION}


def test_a_vehicle_without_a_fence_answers_count_0_and_clear_all_clears_it(vehicle, tmp_path):
    srv, gcs = vehicle
    gcs.mav.mission_clear_all_send(1, 1, FENCE)
    ack = recv(gcs, "MISSION_ACK")
    assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_ACCEPTED, FENCE)
    assert _download(gcs) == [] and len(srv.mission) == 1  # the fence gone, the mission kept
    gcs.mav.mission_clear_all_send(1, 1, mavlink.MAV_MISSION_TYPE_ALL)
    ack = recv(gcs, "MISSION_ACK")
    assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_ACCEPTED, mavlink.MAV_MISSION_TYPE_ALL)
    assert srv.mission == []
    srv2, th2, gcs2 = start_vehicle(_unwalled(tmp_path))
    try:
        assert _download(gcs2) == []
        assert not srv2.fence.items
    finally:
        stop_vehicle(srv2, th2, gcs2)


def test_a_type_the_vehicle_does_not_keep_is_unsupported(vehicle):
    srv, gcs = vehicle
    rally = mavlink.MAV_MISSION_TYPE_RALLY
    assert _download(gcs, rally) == Refused(mavlink.MAV_MISSION_UNSUPPORTED)
    ack, _ = _upload(gcs, _polygon(_corners((10, 20, 10, 20))), rally)
    assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_UNSUPPORTED, rally)
    srv.mission_server.plans.pop(FENCE)  # a vehicle that keeps no fence
    assert _download(gcs) == Refused(mavlink.MAV_MISSION_UNSUPPORTED)
    ack, _ = _upload(gcs, _polygon(_corners((10, 20, 10, 20))))
    assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_UNSUPPORTED, FENCE)
    assert srv.handler_errors == 0


def test_a_ground_stations_fence_is_taken_and_served(vehicle):
    srv, gcs = vehicle
    pentagon = [(10.0, 10.0), (10.0, 100.0), (60.0, 120.0), (120.0, 100.0), (120.0, 10.0)]
    ack, _ = _upload(gcs, _polygon(pentagon) + _polygon(_corners((40, 50, 40, 50)), fence.VERTEX_EXCLUSION, 5))
    assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_ACCEPTED, FENCE)
    items = _download(gcs)
    assert len(items) == 9 and [it.command for it in items] == [fence.VERTEX_INCLUSION] * 5 + [fence.VERTEX_EXCLUSION] * 4
    got = fence.navigation_fence(items, LocalOrigin().to_local)
    assert got.box is None and got.vertices == 9
    assert "no rectangle along north and east" in got.text and "1 exclusion polygon" in got.text
    # a rectangle, as a ground station draws one (a repeated closing vertex, one on a side, anticlockwise)
    drawn = [(20.0, 30.0), (20.0, 130.0), (20.0, 230.0), (150.0, 230.0), (150.0, 30.0), (20.0, 30.0)]
    ack, _ = _upload(gcs, _polygon(drawn[::-1]))
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    assert fence.navigation_fence(_download(gcs), LocalOrigin().to_local).box == (20.0, 150.0, 30.0, 230.0)


def _vertex(seq, count=4, **changes):
    it = fence.vertex_item(seq, *LocalOrigin().to_global(10.0 * seq, 5.0 * (seq % 2)), count, target_system=1,
                           target_component=1)
    for k, v in changes.items():
        setattr(it, k, v)
    return it


MALFORMED = {
    "two vertices": ([_vertex(0, 2), _vertex(1, 2)], mavlink.MAV_MISSION_INVALID_PARAM1, "vertex count 2"),
    "vertex count NaN": ([_vertex(0, param1=math.nan)] + [_vertex(k) for k in (1, 2, 3)],
                         mavlink.MAV_MISSION_INVALID_PARAM1, "is NaN"),
    "counts that disagree": ([_vertex(0), _vertex(1), _vertex(2, 3), _vertex(3)], mavlink.MAV_MISSION_ERROR,
                             "vertex count 3 inside a polygon of 4"),
    "a polygon cut short": ([_vertex(k) for k in range(3)], mavlink.MAV_MISSION_ERROR, "has 3 of its 4 vertices"),
    "a circle inside a polygon": ([_vertex(0), _vertex(1, command=fence.CIRCLE_INCLUSION, param1=20.0)],
                                  mavlink.MAV_MISSION_ERROR, "has 3 to come"),
    "local frame": ([_vertex(0, frame=mavlink.MAV_FRAME_LOCAL_NED)], mavlink.MAV_MISSION_UNSUPPORTED_FRAME, "frame 1"),
    "latitude 214": ([_vertex(0, x=2_140_000_000)], mavlink.MAV_MISSION_INVALID_PARAM5_X, "WGS84"),
    "a waypoint": ([_vertex(0, command=mavlink.MAV_CMD_NAV_WAYPOINT)], mavlink.MAV_MISSION_UNSUPPORTED, "command 16"),
    "a circle of radius 0": ([_vertex(0, command=fence.CIRCLE_INCLUSION, param1=0.0)],
                             mavlink.MAV_MISSION_INVALID_PARAM1, "not positive"),
    "a second return point": ([_vertex(0, command=fence.RETURN_POINT), _vertex(1, command=fence.RETURN_POINT)],
                              mavlink.MAV_MISSION_ERROR, "a second return point"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_a_malformed_fence_upload_is_refused_and_the_fence_kept(vehicle, case):
    srv, gcs = vehicle
    items, result, said = MALFORMED[case]
    before = [(it.x, it.y) for it in srv.fence.items]
    ack, texts = _upload(gcs, items)
    assert ack is not None and (ack.type, ack.mission_type) == (result, FENCE), (case, ack)
    assert said in "".join(texts), (case, texts)  # STATUSTEXT in chunks of 50 characters
    assert [(it.x, it.y) for it in srv.fence.items] == before and srv.mission_server.upload is None
    assert srv.handler_errors == 0


def test_a_float_mission_item_that_fits_no_int_is_refused(vehicle):
    srv, gcs = vehicle
    gcs.mav.mission_count_send(1, 1, 4, FENCE)
    assert recv(gcs, "MISSION_REQUEST_INT", cond=lambda m: m.mission_type == FENCE) is not None
    gcs.mav.mission_item_send(1, 1, 0, mavlink.MAV_FRAME_GLOBAL, fence.VERTEX_INCLUSION, 0, 1, 4.0, 0, 0, 0,
                              math.nan, 8.5, 0.0, FENCE)
    ack = recv(gcs, "MISSION_ACK")
    assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_INVALID_PARAM5_X, FENCE)
    assert srv.handler_errors == 0 and len(srv.fence.items) == 4


def test_a_fence_item_inside_a_mission_upload_is_denied(vehicle):
    srv, gcs = vehicle
    gcs.mav.mission_count_send(1, 1, 2, MISSION)
    assert recv(gcs, "MISSION_REQUEST_INT", cond=lambda m: m.seq == 0 and m.mission_type == MISSION) is not None
    gcs.mav.send(_vertex(0))  # mission_type FENCE: not this upload's
    ack = recv(gcs, "MISSION_ACK")
    assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_DENIED, FENCE)
    assert srv.mission_server.upload is not None and srv.mission_server.upload.mission_type == MISSION


# -- the navigation layer's box ------------------------------------------------------------------------
def _items(*polygons):
    out = []
    for command, points in polygons:
        out += [fence.vertex_item(len(out) + k, *LocalOrigin().to_global(n, e), len(points), command)
                for k, (n, e) in enumerate(points)]
    return out


_local = LocalOrigin().to_local


def test_the_box_is_the_intersection_of_the_inclusion_rectangles():
    a, b = _corners((0, 100, 0, 200)), _corners((50, 150, -10, 120))
    got = fence.navigation_fence(_items((fence.VERTEX_INCLUSION, a), (fence.VERTEX_INCLUSION, b[::-1])), _local)
    assert got.box == (50.0, 100.0, 0.0, 120.0)
    apart = fence.navigation_fence(_items((fence.VERTEX_INCLUSION, a), (fence.VERTEX_INCLUSION,
                                                                       _corners((110, 150, 0, 10)))), _local)
    assert apart.box is None and "do not overlap" in apart.text


@pytest.mark.parametrize("points", [
    [(0, 0), (10, 10), (0, 10), (10, 0)],  # a bow tie over the four corners
    [(0, 0), (10, 1), (11, 11), (1, 10)],  # a square turned by a few degrees
    [(0, 0), (10, 0), (10, 10)],  # a triangle
], ids=["bow tie", "turned", "triangle"])
def test_a_polygon_that_is_no_rectangle_along_north_and_east_is_not_taken(points):
    got = fence.navigation_fence(_items((fence.VERTEX_INCLUSION, points)), _local)
    assert got.box is None and "no rectangle along north and east" in got.text


def test_a_fence_too_large_for_the_grid_or_without_a_frame_is_not_taken():
    big = fence.navigation_fence(_items((fence.VERTEX_INCLUSION, _corners((0, 500, 0, 2500)))), _local, 1e6)
    assert big.box is None and "500 x 2500 m is more than the navigation grid's 1 km2" in big.text
    lost = fence.navigation_fence(_items((fence.VERTEX_INCLUSION, _corners((0, 1, 0, 1)))), None)
    assert lost.box is None and "local frame is not known" in lost.text


# -- the controller's end ----------------------------------------------------------------------------
@pytest.fixture
def policy(tmp_path):
    return save(steer_model(), tmp_path / "steer.onnx")


def _controller(policy, port=None, **cfg):
    connect = f"udpin:127.0.0.1:{port}" if port else "udpin:127.0.0.1:0"
    return Controller(ControllerConfig(connect=connect, policy=policy, navigation="stack", quiet=True,
                                       heartbeat_wait=10.0, **cfg))


def _connected(policy, scn, prepare=None):
    """A controller connected to a plant-server of `scn` (`prepare(srv)` first); (ctrl, srv, th)."""
    port = link.free_udp_port()
    ctrl = _controller(policy, port)
    ctrl.open()
    srv = PlantServer(scn, PlantServerConfig(connect=f"udpout:127.0.0.1:{port}", quiet=True, idle_timeout=20.0,
                                             gcs_sysid=link.CONTROLLER_SYSID))
    if prepare is not None:
        prepare(srv)
    th = threading.Thread(target=srv.run, daemon=True)
    th.start()
    ctrl.wait_vehicle()
    return ctrl, srv, th


def test_the_controller_gives_the_navigation_layer_the_scenarios_fence(policy):
    scn = load_scenario(WALLED)
    ctrl, srv, th = _connected(policy, scn)
    try:
        m = ctrl.download_mission()
    finally:
        stop_vehicle(srv, th)
        ctrl.close()
    assert m.total == 1 and m.fence == scenario_fence(scn)
    assert ctrl.summary(0.0)["fence"] == {"source": "vehicle", "answer": "fence", "items": 4, "vertices": 4,
                                          "box": [0.0, 180.0, 0.0, 360.0],
                                          "text": "fence from the vehicle: north 0..180 m, east 0..360 m "
                                                  "(4 items, 4 vertices)"}
    ctrl.mission = m
    ctrl._forget()  # the mission starts: the layer takes its fence
    ref = _controller(policy, mission=str(scn.path))  # --mission-from-scenario: the scenario file
    ref._forget()
    got, want = ctrl.nav_stack.stack, ref.nav_stack.stack
    assert ref.mission.fence == m.fence and got.fence == want.fence
    assert got.grids.shape == want.grids.shape
    np.testing.assert_array_equal(got.grids.origin, want.grids.origin)
    np.testing.assert_array_equal(got.costs.fence, want.costs.fence)
    np.testing.assert_array_equal(got.costs.cost, want.costs.cost)


def test_the_controller_flies_without_a_fence_the_vehicle_refuses(policy):
    asked = []  # the mission_type of each MISSION_REQUEST_LIST the vehicle gets

    def refusing(srv):
        srv.mission_server.plans.pop(FENCE)
        handle = srv.mission_server.handle

        def counting(msg):
            if msg.get_type() == "MISSION_REQUEST_LIST":
                asked.append(msg.mission_type)
            handle(msg)

        srv.mission_server.handle = counting

    ctrl, srv, th = _connected(policy, load_scenario(WALLED), refusing)
    try:
        m = ctrl.download_mission()
        fence_asks = asked.count(FENCE)
        again = ctrl.download_fence()  # not asked again (had it asked, it would wait for the answer)
    finally:
        stop_vehicle(srv, th)
        ctrl.close()
    assert m.total == 1 and m.fence is None and again is None
    assert fence_asks >= 1 and asked.count(FENCE) == fence_asks, asked
    report = ctrl.summary(0.0)["fence"]
    assert report["answer"] == "refused" and report["box"] is None
    assert f"MISSION_ACK result {mavlink.MAV_MISSION_UNSUPPORTED}" in report["text"]
    assert any("refuses the fence" in e["text"] for e in ctrl.events)


def test_the_controller_says_why_a_fence_is_not_taken_or_there_is_none(policy, tmp_path):
    def pentagon(srv):
        srv.fence.uploaded(_polygon([(10.0, 10.0), (10.0, 100.0), (60.0, 120.0), (120.0, 100.0), (120.0, 10.0)]))

    ctrl, srv, th = _connected(policy, load_scenario(WALLED), pentagon)
    try:
        m = ctrl.download_mission()
    finally:
        stop_vehicle(srv, th)
        ctrl.close()
    assert m.fence is None and ctrl.fence_report["vertices"] == 5
    assert "fence is not used: no inclusion rectangle" in ctrl.fence_report["text"]
    ctrl, srv, th = _connected(policy, _unwalled(tmp_path))
    try:
        m = ctrl.download_mission()
    finally:
        stop_vehicle(srv, th)
        ctrl.close()
    assert m.total == 1 and m.fence is None
    assert ctrl.fence_report["answer"] == "none" and ctrl.fence_report["items"] == 0


@pytest.mark.slow
def test_sitl_nav_stack_builds_the_scenarios_fence_without_the_scenario_file(tmp_path):
    """`mapless sitl --nav stack` (the mission downloaded, no --mission-from-scenario): the
    controller's navigation layer gets the operating area `--mission-from-scenario` gives it."""
    from mapless.controller.mission_files import load_mission_file
    from mapless.mavlink.sitl import run_sitl

    scn = load_scenario(WALLED)
    s = run_sitl(scn, None, out_dir=str(tmp_path), show_progress=False, png=False, controller_extra=["--nav", "stack"])
    c = json.loads((tmp_path / "controller.json").read_text())
    assert c["fence"]["source"] == "vehicle" and c["fence"]["vertices"] == 4
    assert tuple(c["fence"]["box"]) == load_mission_file(str(scn.path)).fence == scenario_fence(scn)
    assert c["navigation"] is not None and s["targets_reached"] == 1 and not s["collided"]


# -- real ground stations ------------------------------------------------------------------------------
def test_mavsdk_downloads_the_fence_and_uploads_its_own():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # the package's note that it was renamed mavsdk-grpc
        from mavsdk import System
        from mavsdk.geofence import FenceType, GeofenceData, Point, Polygon
    port, grpc_port = link.free_udp_port(), link.free_udp_port()
    srv = PlantServer(load_scenario(WALLED), PlantServerConfig(connect=f"udpout:127.0.0.1:{port}", realtime=True,
                                                               quiet=True, idle_timeout=30))
    th = threading.Thread(target=srv.run, daemon=True)
    th.start()
    origin = LocalOrigin()
    theirs = [origin.to_global(n, e) for n, e in _corners((30.0, 90.0, 40.0, 160.0))]
    got = {}

    async def session():
        drone = System(port=grpc_port)
        await drone.connect(system_address=f"udpin://127.0.0.1:{port}")
        async for state in drone.core.connection_state():
            if state.is_connected:
                break
        got["ours"] = await asyncio.wait_for(drone.geofence.download_geofence(), 15)
        await asyncio.wait_for(drone.geofence.upload_geofence(
            GeofenceData([Polygon([Point(lat, lon) for lat, lon in theirs], FenceType.INCLUSION)], [])), 15)

    try:
        asyncio.run(asyncio.wait_for(session(), 40))
    finally:
        stop_vehicle(srv, th)
    (polygon,) = got["ours"].polygons
    assert polygon.fence_type == FenceType.INCLUSION and not got["ours"].circles
    for p, (n, e) in zip(polygon.points, _corners(scenario_fence(load_scenario(WALLED)))):
        assert origin.to_local(p.latitude_deg, p.longitude_deg) == pytest.approx((n, e), abs=0.01)
    assert fence.navigation_fence(srv.fence.items, origin.to_local).box == (30.0, 90.0, 40.0, 160.0)
    assert srv.handler_errors == 0


def test_mavproxy_fence_list_and_fence_load(tmp_path):
    from test_mavproxy import MAVPROXY, MavProxy

    if MAVPROXY is None:
        pytest.skip("MAVProxy is not installed (the dev extra has it)")
    port = link.free_udp_port()
    mp = MavProxy(tmp_path, port, interactive=True)
    srv = PlantServer(load_scenario(WALLED), PlantServerConfig(connect=f"udpout:127.0.0.1:{port}", realtime=True,
                                                               quiet=True, idle_timeout=30))
    th = threading.Thread(target=srv.run, daemon=True)
    th.start()
    origin = LocalOrigin()
    theirs = tmp_path / "fence.txt"  # MAVProxy's fence file: QGC WPL 110 lines of fence items
    theirs.write_text("QGC WPL 110\n" + "".join(
        f"{k}\t0\t0\t{fence.VERTEX_INCLUSION}\t4\t0\t0\t0\t{lat:.8f}\t{lon:.8f}\t0\t1\n"
        for k, (lat, lon) in enumerate(origin.to_global(n, e) for n, e in _corners((20.0, 70.0, 30.0, 90.0)))))
    try:
        assert mp.said("Detected vehicle 1:1", 30), mp.text
        mark = len(mp.lines)
        mp.type_in("fence list")
        assert mp.said("Saved 4 fence items", 20, mark), mp.text[-2000:]
        listed = [ln.split() for ln in mp.lines[mark:] if ln.split()[:1] == [str(fence.VERTEX_INCLUSION)]]
        mark = len(mp.lines)
        mp.type_in(f"fence load {theirs}")
        assert mp.said("Sent all 4 fence items", 20, mark), mp.text[-2000:]
        end = time.monotonic() + 5
        while fence.navigation_fence(srv.fence.items, origin.to_local).box is None and time.monotonic() < end:
            time.sleep(0.05)
        mp.type_in("set requireexit 1")  # then `exit` quits at once (a terminated MAVProxy takes 10 s)
        mp.type_in("exit")
    finally:
        mp.stop()
        stop_vehicle(srv, th)
    assert len(listed) == 4, listed
    for row, (n, e) in zip(listed, _corners(scenario_fence(load_scenario(WALLED)))):
        assert origin.to_local(float(row[2]), float(row[3])) == pytest.approx((n, e), abs=0.01)
    assert fence.navigation_fence(srv.fence.items, origin.to_local).box == (20.0, 70.0, 30.0, 90.0)
    assert srv.handler_errors == 0
