"""A plant-server in a thread and a pymavlink ground station on UDP loopback: the vehicle end
the mission protocol's and the fence's tests talk to."""
from __future__ import annotations

import threading
import time

from mapless.mavlink import link
from mapless.mavlink.plant_server import PlantServer, PlantServerConfig


def start_vehicle(scn, **cfg):
    """A plant-server of `scn` (PlantServerConfig `cfg`) heard by a ground station: (srv, thread, gcs)."""
    port = link.free_udp_port()
    gcs = link.connect(f"udpin:127.0.0.1:{port}", 255, 190)
    srv = PlantServer(scn, PlantServerConfig(connect=f"udpout:127.0.0.1:{port}", quiet=True, idle_timeout=20.0, **cfg))
    th = threading.Thread(target=srv.run, daemon=True)
    th.start()
    assert gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10) is not None
    return srv, th, gcs


def stop_vehicle(srv, th, conn=None) -> None:
    srv.stop()
    th.join(timeout=10)
    if conn is not None:
        conn.close()


def recv(conn, kind, timeout=3.0, cond=None):
    """The first message of type `kind` (None: any) that satisfies `cond` within `timeout` s, or None."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = conn.recv_match(type=kind, blocking=True, timeout=0.1)
        if m is not None and (cond is None or cond(m)):
            return m
    return None
