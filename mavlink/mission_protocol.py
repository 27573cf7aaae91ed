"""The MAVLink mission protocol (mavlink.io/en/services/mission.html), both ends, written once.

Mission type MAV_MISSION_TYPE_MISSION only (a fence or rally list is answered UNSUPPORTED), the
INT forms (MISSION_REQUEST_INT, MISSION_ITEM_INT; a MISSION_ITEM or MISSION_REQUEST from an older
ground station is taken as its INT form), seq 0 = home as ArduPilot keeps it.

Upload, the ground station to the vehicle (:class:`MissionServer`, the vehicle's end):

    MISSION_COUNT n  ->  MISSION_REQUEST_INT 0 .. n-1  <-  MISSION_ITEM_INT 0 .. n-1  ->  MISSION_ACK

  The vehicle asks for each item in turn, again after ITEM_TIMEOUT_S without it, and gives up
  after ITEM_RETRIES (a STATUSTEXT says so); a repeated item is ignored, one ahead of the request
  is answered INVALID_SEQUENCE (the request stands), an item from another system is DENIED, and
  one the vehicle cannot fly ends the upload with the result the vehicle names. n = 0 clears
  the mission.

Download, the vehicle to whoever asks (:func:`download` is the asking end, the vehicle's end is
MissionServer again):

    MISSION_REQUEST_LIST  ->  MISSION_COUNT n  ->  MISSION_REQUEST_INT k  ->  MISSION_ITEM_INT k  ...  MISSION_ACK

MISSION_CLEAR_ALL clears (ACCEPTED) and MISSION_SET_CURRENT moves the vehicle to an item.

What the mission *means* stays with the vehicle: the server asks its :class:`MissionStore` for
the items to send, whether an uploaded item can be flown, and hands it the finished upload.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

from mapless.mavlink.link import GLOBAL_FRAMES, mavlink

ITEM_TIMEOUT_S = 0.5  # the vehicle asks again for an upload's next item after this (wall) time
ITEM_RETRIES = 5  # ... this many times, then the upload ends
SERVER_KINDS = ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT",
                "MISSION_REQUEST", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT", "MISSION_ACK")
MISSION = mavlink.MAV_MISSION_TYPE_MISSION


def int_item(msg):
    """A MISSION_ITEM (float latitude/longitude, or metres in a local frame) as MISSION_ITEM_INT
    (1e-7 degrees, or 1e-4 m); a MISSION_ITEM_INT as it is."""
    if msg.get_type() != "MISSION_ITEM":
        return msg
    scale = 1e7 if msg.frame in GLOBAL_FRAMES else 1e4
    return mavlink.MAVLink_mission_item_int_message(
        msg.target_system, msg.target_component, msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue,
        msg.param1, msg.param2, msg.param3, msg.param4, int(round(msg.x * scale)), int(round(msg.y * scale)), msg.z,
        MISSION)


class MissionStore(Protocol):
    """The vehicle's mission as the protocol's server needs it."""

    def mission_count(self) -> int:
        """Items held, home (seq 0) included."""
        ...

    def mission_item(self, seq: int):
        """The MISSION_ITEM_INT of `seq` (0: home), or None when there is none."""
        ...

    def mission_current_seq(self) -> int:
        """The seq flown to now (MISSION_ITEM_INT.current = 1 on download)."""
        ...

    def mission_item_problem(self, item) -> int | None:
        """The MAV_MISSION_RESULT that refuses an uploaded item, or None when it can be flown."""
        ...

    def mission_uploaded(self, items: list) -> None:
        """An upload is complete: `items` seq 0 (home) .. n-1, each accepted by mission_item_problem."""
        ...

    def mission_cleared(self) -> None: ...

    def mission_set_current(self, seq: int) -> None: ...

    def mission_status(self, text: str, severity: int) -> None:
        """A line for the log and the ground station (STATUSTEXT)."""
        ...


@dataclass
class _Upload:
    count: int
    peer: tuple[int, int]
    items: list = field(default_factory=list)
    last: float = 0.0  # monotonic time of the last request
    tries: int = 0


class MissionServer:
    """The vehicle's end of upload, download, clear and set-current, over `conn` (its .mav)."""

    def __init__(self, conn, store: MissionStore):
        self.conn = conn
        self.store = store
        self.upload: _Upload | None = None

    def _ack(self, peer, result: int, mission_type: int = MISSION) -> None:
        self.conn.mav.mission_ack_send(peer[0], peer[1], result, mission_type)

    def _request(self, up: _Upload) -> None:
        up.last = time.monotonic()
        self.conn.mav.mission_request_int_send(up.peer[0], up.peer[1], len(up.items), MISSION)

    def end_upload(self, peer, result: int) -> None:
        """End the upload with MISSION_ACK `result` (a refused message: as ArduPilot, an error ends
        the transaction)."""
        self.upload = None
        self._ack(peer, result)

    def handle(self, msg) -> None:
        """One mission-protocol message addressed to the vehicle (SERVER_KINDS)."""
        kind = msg.get_type()
        mission_type = getattr(msg, "mission_type", MISSION)
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        if mission_type != MISSION and kind != "MISSION_ACK":
            self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
        elif kind == "MISSION_COUNT":
            if msg.count == 0:
                self.upload = None
                self.store.mission_cleared()
                self._ack(peer, mavlink.MAV_MISSION_ACCEPTED)
                return
            self.upload = _Upload(msg.count, peer)
            self._request(self.upload)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._item(int_item(msg), peer)
        elif kind == "MISSION_REQUEST_LIST":
            self.conn.mav.mission_count_send(peer[0], peer[1], self.store.mission_count(), MISSION)
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            it = self.store.mission_item(msg.seq)
            if it is None:
                self._ack(peer, mavlink.MAV_MISSION_INVALID_SEQUENCE)
                return
            current = 1 if it.seq == self.store.mission_current_seq() else 0
            self.conn.mav.mission_item_int_send(peer[0], peer[1], it.seq, it.frame, it.command, current,
                                                it.autocontinue, it.param1, it.param2, it.param3, it.param4, it.x,
                                                it.y, it.z, MISSION)
        elif kind == "MISSION_CLEAR_ALL":
            self.store.mission_cleared()
            self._ack(peer, mavlink.MAV_MISSION_ACCEPTED)
        elif kind == "MISSION_SET_CURRENT":
            self.store.mission_set_current(msg.seq)

    def _item(self, item, peer) -> None:
        up = self.upload
        if up is None or peer != up.peer:
            self._ack(peer, mavlink.MAV_MISSION_DENIED)
            return
        if item.seq != len(up.items):
            if item.seq > len(up.items):  # ahead of the request: refused, the request stands
                self._ack(peer, mavlink.MAV_MISSION_INVALID_SEQUENCE)
            return  # behind it: a repeat
        problem = self.store.mission_item_problem(item)
        if problem is not None:
            self.end_upload(peer, problem)
            return
        up.items.append(item)
        up.tries = 0
        if len(up.items) < up.count:
            self._request(up)
            return
        self.upload = None
        self._ack(peer, mavlink.MAV_MISSION_ACCEPTED)
        self.store.mission_uploaded(up.items)

    def check_timeout(self) -> None:
        """Ask again for an upload's item that did not come; end the upload after ITEM_RETRIES."""
        up = self.upload
        if up is None or time.monotonic() - up.last <= ITEM_TIMEOUT_S:
            return
        up.tries += 1
        if up.tries > ITEM_RETRIES:
            self.upload = None
            self.store.mission_status("mission upload timed out", mavlink.MAV_SEVERITY_WARNING)
        else:
            self._request(up)


Wait = Callable[[Callable[[object], bool], float], object]


def download(conn, target: tuple[int, int], wait_for: Wait, timeout: float = 1.0, tries: int = 3) -> list | None:
    """The mission of the vehicle `target` (system, component): its MISSION_ITEM_INT seq 0 (home)
    .. n-1, or None when it does not answer. `wait_for(predicate, seconds)` returns the first
    message from the vehicle that satisfies the predicate within that time (None if none came),
    the caller keeping its own duties meanwhile; each request is sent up to `tries` times."""
    ts, tc = target

    def ask(send, want):
        for _ in range(tries):
            send()
            got = wait_for(want, timeout)
            if got is not None:
                return got
        return None

    count = ask(lambda: conn.mav.mission_request_list_send(ts, tc, MISSION), lambda m: m.get_type() == "MISSION_COUNT")
    if count is None:
        return None
    items = []
    for seq in range(count.count):
        got = ask(lambda s=seq: conn.mav.mission_request_int_send(ts, tc, s, MISSION),
                  lambda m, s=seq: m.get_type() == "MISSION_ITEM_INT" and m.seq == s)
        if got is None:
            return None
        items.append(got)
    conn.mav.mission_ack_send(ts, tc, mavlink.MAV_MISSION_ACCEPTED, MISSION)
    return items
