"""The controller's ground-station side: one or more `--gcs` MAVLink endpoints, and what of a
ground station's traffic is not passed on to the vehicle.

`GcsLinks` looks like one pymavlink connection to the code that sends (`links.mav.X_send(...)`,
`links.write(buf)`, `link.statustext(links, ...)`): each message is packed once and written to
every endpoint, so every ground station gets the forwarded telemetry and the controller's own
HEARTBEAT, STATUSTEXT and NAMED_VALUE_FLOAT (a reply to one ground station's command reaches the
others too, as on a broadcast link; they ignore what is not addressed to them). `receive()`
returns what each endpoint received, for the controller to handle or forward. The ground
stations do not hear each other (a router such as mavlink-router does that; see controller/README.md).

Take-over parameters: a PARAM_SET of a parameter that decides which system the autopilot obeys
or what it calls itself (`TAKEOVER_PARAMS`) takes the vehicle away from the controller: ArduSub
takes MANUAL_CONTROL only from SYSID_MYGCS, addressed to SYSID_THISMAV. Such writes from a ground
station are not forwarded unless `--gcs-takeover-params` says so; the controller turns the write
into a PARAM_REQUEST_READ of the same parameter (the ground station gets the value in force, as
the parameter protocol answers a write that did not take) and says why in a STATUSTEXT.
"""
from __future__ import annotations

from mapless.mavlink import link
from mapless.mavlink.link import mavlink

# ArduPilot's names (and the 4.7 renames: MAV_GCS_SYSID, MAV_GCS_SYSID_HI, MAV_SYSID, MAV_OPTIONS
# whose bit 0 accepts MAVLink from the GCS id only; SYSID_ENFORCE the same before 4.7)
TAKEOVER_PARAMS = frozenset({"SYSID_MYGCS", "SYSID_THISMAV", "SYSID_ENFORCE", "MAV_GCS_SYSID", "MAV_GCS_SYSID_HI",
                             "MAV_SYSID", "MAV_OPTIONS"})


def param_name(msg) -> str:
    name = msg.param_id
    if isinstance(name, bytes):
        name = name.decode("ascii", errors="replace")
    return name.rstrip("\x00")


def takes_vehicle_away(msg) -> bool:
    """Whether `msg` from a ground station would take the vehicle away from the controller."""
    return msg.get_type() == "PARAM_SET" and param_name(msg).upper() in TAKEOVER_PARAMS


class GcsLinks:
    """Several ground-station endpoints behind one sending interface (see the module doc)."""

    def __init__(self, urls: list[str], sysid: int, compid: int):
        self.urls = list(urls)
        self.conns = []
        try:
            for url in self.urls:
                self.conns.append(link.connect(url, sysid, compid))
        except Exception:
            self.close()
            raise
        # one encoder for all: packed once, written to each endpoint (the `file` is this object)
        self.mav = mavlink.MAVLink(self, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True

    def set_source(self, sysid: int, compid: int) -> None:
        self.mav.srcSystem, self.mav.srcComponent = sysid, compid
        for c in self.conns:
            c.mav.srcSystem, c.mav.srcComponent = sysid, compid

    def write(self, buf) -> None:
        for c in self.conns:
            try:
                c.write(buf)
            except OSError:
                pass  # a ground station that is not there (udpout to a closed port) costs the others nothing

    def receive(self) -> list[tuple[int, object]]:
        """[(endpoint index, message)] of everything waiting, endpoint by endpoint."""
        out = []
        for i, c in enumerate(self.conns):
            out.extend((i, m) for m in link.recv_messages(c))
        return out

    def fileno_conns(self) -> list:
        return list(self.conns)

    def close(self) -> None:
        for c in self.conns:
            try:
                c.close()
            except Exception:  # noqa: BLE001 - closing is best effort
                pass
