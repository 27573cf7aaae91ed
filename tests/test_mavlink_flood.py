"""Issue 24, defect 4: a flood of garbage datagrams must not cost genuine frames.

pymavlink's parser kept its buffer across datagrams, so a garbage datagram whose length byte
claimed more than it held swallowed the start of the next, genuine one (48 of about 90
MANUAL_CONTROL arrived in 45 s, six pilot-input failsafes). The plant-server runs in real time
here, as on a vehicle; a ground-station thread sends MANUAL_CONTROL at 20 Hz for 10 s with three
garbage datagrams before each one. At most 1 % of the genuine frames may be lost, and the
pilot-input failsafe must not trip.
"""
from __future__ import annotations

import random
import socket
import threading
import time

from mapless.mavlink import link
from mapless.mavlink.link import mavlink
from mapless.mavlink.plant_server import PlantServer, PlantServerConfig
from mapless.plant.scenario import load_scenario

RATE_HZ = 20.0
SECONDS = 10.0


def _garbage(rng: random.Random) -> bytes:
    kind = rng.randrange(3)
    if kind == 0:  # a frame start whose length byte claims more than the datagram holds
        return bytes([0xFD, rng.randrange(40, 256), 0, 0, rng.randrange(256)]) + rng.randbytes(rng.randrange(0, 30))
    if kind == 1:  # a truncated genuine-looking frame
        buf = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mavlink.MAVLink(None, 7, 7))
        return bytes(buf[:rng.randrange(1, len(buf))])
    return rng.randbytes(rng.randrange(1, 300))  # noise


def test_a_garbage_flood_costs_at_most_one_percent_of_genuine_frames():
    port = link.free_udp_port()
    gcs = link.connect(f"udpin:127.0.0.1:{port}", 255, 190)
    srv = PlantServer(load_scenario("single-target"),
                      PlantServerConfig(connect=f"udpout:127.0.0.1:{port}", realtime=True, quiet=True,
                                        idle_timeout=20.0, pilot_timeout=1.0))
    th = threading.Thread(target=srv.run, daemon=True)
    th.start()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10) is not None
        vehicle = ("127.0.0.1", next(iter(gcs.clients))[1])
        gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        end = time.monotonic() + 5
        while not srv.armed and time.monotonic() < end:
            time.sleep(0.02)
        assert srv.armed
        rng = random.Random(24)
        mav = mavlink.MAVLink(None, 255, 190)
        count0, garbage_sent, sent = srv.manual_count, 0, 0
        t0 = time.monotonic()
        while sent < RATE_HZ * SECONDS:
            for _ in range(3):
                tx.sendto(_garbage(rng), vehicle)
                garbage_sent += 1
            tx.sendto(bytes(mavlink.MAVLink_manual_control_message(1, 300, 0, 500, 0, 0).pack(mav)), vehicle)
            mav.seq = (mav.seq + 1) % 256
            sent += 1
            time.sleep(max(0.0, t0 + sent / RATE_HZ - time.monotonic()))
        time.sleep(0.5)  # the last ones in flight
        got = srv.manual_count - count0
        failsafes = srv.pilot_failsafes
    finally:
        srv.stop()
        th.join(timeout=10)
        tx.close()
        gcs.close()
    assert not th.is_alive()
    lost = sent - got
    assert lost <= 0.01 * sent, f"{lost} of {sent} genuine MANUAL_CONTROL lost among {garbage_sent} garbage datagrams"
    assert failsafes == 0
    assert srv.conn.mav.total_receive_errors >= garbage_sent  # every garbage datagram counted
