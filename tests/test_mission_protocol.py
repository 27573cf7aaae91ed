"""The mission protocol's edges (mavlink/mission_protocol.py) against the plant-server over UDP:
the item asked for again and the upload given up, repeats and items ahead of the request, a
second sender, the float MISSION_ITEM, and the controller's download() end, which takes only
answers of its own mission_type (the fence's edges: tests/test_fence_mavlink.py)."""
from __future__ import annotations

import os
import sys
import time

import pytest

from mapless.mavlink import link, mission_protocol
from mapless.mavlink.link import LocalOrigin, mavlink
from mapless.plant.scenario import load_scenario

sys.path.insert(0, os.path.dirname(__file__))
from mavlink_support import recv, start_vehicle, stop_vehicle  # noqa: E402


@pytest.fixture
def vehicle():
    srv, th, gcs = start_vehicle(load_scenario("single-target"))
    yield srv, gcs
    stop_vehicle(srv, th, gcs)


def _item(seq, north, east):
    return link.waypoint_item(seq, north, east, 3.0, LocalOrigin(), 1, 1)


def test_an_item_that_does_not_come_is_asked_for_again_then_the_upload_ends(vehicle):
    srv, gcs = vehicle
    gcs.mav.mission_count_send(1, 1, 3, 0)
    assert recv(gcs, "MISSION_REQUEST_INT", cond=lambda m: m.seq == 0) is not None
    t0 = time.monotonic()
    asks = 0
    while recv(gcs, "MISSION_REQUEST_INT", timeout=1.5, cond=lambda m: m.seq == 0) is not None:
        asks += 1
    assert asks == mission_protocol.ITEM_RETRIES
    assert time.monotonic() - t0 > mission_protocol.ITEM_RETRIES * mission_protocol.ITEM_TIMEOUT_S
    assert srv.mission_server.upload is None
    assert len(srv.mission) == 1  # the scenario's target is kept


def test_repeats_are_ignored_an_item_ahead_is_refused_and_another_sender_denied(vehicle):
    srv, gcs = vehicle
    gcs.mav.mission_count_send(1, 1, 3, 0)
    assert recv(gcs, "MISSION_REQUEST_INT", cond=lambda m: m.seq == 0) is not None
    gcs.mav.send(_item(0, 0.0, 0.0))
    assert recv(gcs, "MISSION_REQUEST_INT", cond=lambda m: m.seq == 1) is not None
    gcs.mav.send(_item(2, 50.0, 60.0))  # ahead of the request
    ack = recv(gcs, "MISSION_ACK")
    assert ack is not None and ack.type == mavlink.MAV_MISSION_INVALID_SEQUENCE
    other = mavlink.MAVLink(gcs, srcSystem=254, srcComponent=190)  # a second ground station on the link
    other.send(_item(1, 10.0, 10.0))
    ack = recv(gcs, "MISSION_ACK", cond=lambda m: m.target_system == 254)
    assert ack is not None and ack.type == mavlink.MAV_MISSION_DENIED
    gcs.mav.send(_item(0, 0.0, 0.0))  # a repeat: nothing
    # the request for seq 1 stands: the upload goes on from there, the float form taken as INT
    lat, lon = LocalOrigin().to_global(40.0, 30.0)
    gcs.mav.mission_item_send(1, 1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1,
                              0.0, 3.0, 0.0, 0.0, lat, lon, -2.0, 0)
    assert recv(gcs, "MISSION_REQUEST_INT", cond=lambda m: m.seq == 2) is not None
    gcs.mav.send(_item(2, 50.0, 60.0))
    ack = recv(gcs, "MISSION_ACK", cond=lambda m: m.type == mavlink.MAV_MISSION_ACCEPTED)
    assert ack is not None
    (n1, e1, _), (n2, e2, _) = srv.mission
    assert (n1, e1) == pytest.approx((40.0, 30.0), abs=0.5)  # MISSION_ITEM's float32 degrees: ~0.4 m here
    assert (n2, e2) == pytest.approx((50.0, 60.0), abs=0.02)


def test_download_reads_the_vehicles_mission_home_first(vehicle):
    srv, gcs = vehicle

    def wait_for(pred, seconds):
        return recv(gcs, None, seconds, pred)

    items = mission_protocol.download(gcs, (1, 1), wait_for)
    scn = load_scenario("single-target")
    assert [it.seq for it in items] == [0, 1]
    assert link.item_to_local(items[0], LocalOrigin()) == pytest.approx((scn.start_north, scn.start_east), abs=0.02)
    assert link.item_to_local(items[1], LocalOrigin()) == pytest.approx(scn.target_points[0], abs=0.02)
    assert items[1].current == 1  # the target flown to
    assert mission_protocol.download(gcs, (7, 1), wait_for, timeout=0.3) is None  # no such vehicle


def test_download_takes_only_answers_of_its_own_mission_type(vehicle):
    srv, gcs = vehicle

    def wait_for(pred, seconds):
        return recv(gcs, None, seconds, pred)

    gcs.mav.mission_request_list_send(1, 1, mission_protocol.FENCE)  # its MISSION_COUNT 4 comes first
    items = mission_protocol.download(gcs, (1, 1), wait_for)
    assert [(it.seq, it.mission_type) for it in items] == [(0, 0), (1, 0)]
    fence_items = mission_protocol.download(gcs, (1, 1), wait_for, mission_type=mission_protocol.FENCE)
    assert [(it.seq, it.mission_type) for it in fence_items] == [(k, mission_protocol.FENCE) for k in range(4)]
