"""The MAVLink mission protocol (mavlink.io/en/services/mission.html), both ends, written once.

The plan types are told apart by mission_type (a MAVLink 2 extension of MISSION_COUNT,
MISSION_REQUEST_LIST, MISSION_REQUEST_INT, MISSION_ITEM_INT, MISSION_ACK and MISSION_CLEAR_ALL;
absent, it is 0): MAV_MISSION_TYPE_MISSION, whose seq 0 is home as ArduPilot keeps it, and
MAV_MISSION_TYPE_FENCE (mavlink/fence.py), seq 0..n-1. Each type is stored apart; a type the
vehicle does not keep (rally points; the fence on a vehicle without one) is answered MISSION_ACK
MAV_MISSION_UNSUPPORTED with that mission_type, and a vehicle that keeps a fence but holds none
answers MISSION_COUNT 0. MISSION_CLEAR_ALL with MAV_MISSION_TYPE_ALL clears every type. The INT
forms are used (MISSION_REQUEST_INT, MISSION_ITEM_INT); a MISSION_ITEM or MISSION_REQUEST from an
older ground station is taken as its INT form.

Upload, the ground station to the vehicle (:class:`MissionServer`, the vehicle's end):

    MISSION_COUNT n  ->  MISSION_REQUEST_INT 0 .. n-1  <-  MISSION_ITEM_INT 0 .. n-1  ->  MISSION_ACK

  The vehicle asks for each item in turn, again after ITEM_TIMEOUT_S without it, and gives up
  after ITEM_RETRIES (a STATUSTEXT says so); a repeated item is ignored, one ahead of the request
  is answered INVALID_SEQUENCE (the request stands), an item from another system (or of another
  mission_type than the upload's) is DENIED, and one the vehicle cannot take ends the upload
  with the result the vehicle names; so does a complete plan that does not hold together (a
  fence polygon cut short). n = 0 clears that type. One upload at a time.

Download, the vehicle to whoever asks (:func:`download` is the asking end, the vehicle's end is
MissionServer again):

    MISSION_REQUEST_LIST  ->  MISSION_COUNT n  ->  MISSION_REQUEST_INT k  ->  MISSION_ITEM_INT k  ...  MISSION_ACK

MISSION_CLEAR_ALL clears (ACCEPTED) and MISSION_SET_CURRENT moves the vehicle to an item.

What a plan *means* stays with the vehicle: the server asks each type's :class:`PlanStore` for
the items to send, whether an uploaded item (and the whole upload) can be taken, and hands it
the finished upload. The mission's store is the vehicle's :class:`MissionStore`.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

from mapless.mavlink.link import GLOBAL_FRAMES, mavlink

ITEM_TIMEOUT_S = 0.5  # the vehicle asks again for an upload's next item after this (wall) time
ITEM_RETRIES = 5  # ... this many times, then the upload ends
SERVER_KINDS = ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT",
                "MISSION_REQUEST", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT", "MISSION_ACK")
MISSION = mavlink.MAV_MISSION_TYPE_MISSION
FENCE = mavlink.MAV_MISSION_TYPE_FENCE
ALL = mavlink.MAV_MISSION_TYPE_ALL  # MISSION_CLEAR_ALL only
TYPE_NAMES = {MISSION: "mission", FENCE: "fence", mavlink.MAV_MISSION_TYPE_RALLY: "rally"}
INT32 = 2 ** 31 - 1


@dataclass(frozen=True)
class Problem:
    """Why the vehicle refuses an uploaded item or plan: the MISSION_ACK result and a STATUSTEXT."""

    result: int
    text: str | None = None


@dataclass(frozen=True)
class Refused:
    """The vehicle answered a download with a MISSION_ACK error: `result` (MAV_MISSION_RESULT)."""

    result: int


def float_item_problem(msg) -> Problem | None:
    """What keeps a MISSION_ITEM's x / y from MISSION_ITEM_INT's int32 (NaN, inf, out of range)."""
    scale = 1e7 if msg.frame in GLOBAL_FRAMES else 1e4
    for axis, result in (("x", mavlink.MAV_MISSION_INVALID_PARAM5_X), ("y", mavlink.MAV_MISSION_INVALID_PARAM6_Y)):
        v = getattr(msg, axis)
        if not (math.isfinite(v) and abs(v * scale) <= INT32):
            return Problem(result, f"MISSION_ITEM {msg.seq}: {axis} = {v!r} does not fit MISSION_ITEM_INT")
    return None


def int_item(msg):
    """A MISSION_ITEM (float latitude/longitude, or metres in a local frame) as MISSION_ITEM_INT
    (1e-7 degrees, or 1e-4 m; float_item_problem first); a MISSION_ITEM_INT as it is."""
    if msg.get_type() != "MISSION_ITEM":
        return msg
    scale = 1e7 if msg.frame in GLOBAL_FRAMES else 1e4
    return mavlink.MAVLink_mission_item_int_message(
        msg.target_system, msg.target_component, msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue,
        msg.param1, msg.param2, msg.param3, msg.param4, int(round(msg.x * scale)), int(round(msg.y * scale)), msg.z,
        getattr(msg, "mission_type", MISSION))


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


class PlanStore(Protocol):
    """One plan type the vehicle keeps (fence.StoredFence is the fence's), as the server needs it."""

    def count(self) -> int: ...

    def item(self, seq: int):
        """The MISSION_ITEM_INT of `seq`, or None when there is none."""
        ...

    def current_seq(self) -> int | None:
        """The seq flown to now (MISSION_ITEM_INT.current = 1 on download); None: none."""
        ...

    def item_problem(self, item, before: list) -> Problem | None:
        """What refuses an uploaded item after the upload's items `before`; None: it is taken."""
        ...

    def plan_problem(self, items: list) -> Problem | None:
        """What refuses the complete upload `items`; None: it is taken."""
        ...

    def uploaded(self, items: list) -> None: ...

    def cleared(self) -> None: ...


class _Mission:
    """The vehicle's MissionStore as the plan store of type MISSION."""

    def __init__(self, store: MissionStore):
        self.store = store

    def count(self) -> int:
        return self.store.mission_count()

    def item(self, seq: int):
        return self.store.mission_item(seq)

    def current_seq(self) -> int | None:
        return self.store.mission_current_seq()

    def item_problem(self, item, before: list) -> Problem | None:
        result = self.store.mission_item_problem(item)  # the store says why on its own
        return None if result is None else Problem(result)

    def plan_problem(self, items: list) -> Problem | None:
        return None

    def uploaded(self, items: list) -> None:
        self.store.mission_uploaded(items)

    def cleared(self) -> None:
        self.store.mission_cleared()


@dataclass
class _Upload:
    count: int
    peer: tuple[int, int]
    mission_type: int = MISSION
    items: list = field(default_factory=list)
    last: float = 0.0  # monotonic time of the last request
    tries: int = 0


class MissionServer:
    """The vehicle's end of upload, download, clear and set-current, over `conn` (its .mav), for
    the mission `store` and, when the vehicle keeps one, the `fence` (a PlanStore)."""

    def __init__(self, conn, store: MissionStore, fence: PlanStore | None = None):
        self.conn = conn
        self.store = store
        self.plans: dict[int, PlanStore] = {MISSION: _Mission(store)}
        if fence is not None:
            self.plans[FENCE] = fence
        self.upload: _Upload | None = None

    def _ack(self, peer, result: int, mission_type: int = MISSION) -> None:
        self.conn.mav.mission_ack_send(peer[0], peer[1], result, mission_type)

    def _request(self, up: _Upload) -> None:
        up.last = time.monotonic()
        self.conn.mav.mission_request_int_send(up.peer[0], up.peer[1], len(up.items), up.mission_type)

    def end_upload(self, peer, result: int, mission_type: int | None = None) -> None:
        """End the upload with MISSION_ACK `result` for `mission_type` (None: the upload's) (a
        refused message: as ArduPilot, an error ends the transaction)."""
        if mission_type is None:
            mission_type = self.upload.mission_type if self.upload is not None else MISSION
        self.upload = None
        self._ack(peer, result, mission_type)

    def _refuse(self, peer, problem: Problem, mission_type: int) -> None:
        if problem.text:
            self.store.mission_status(problem.text, mavlink.MAV_SEVERITY_WARNING)
        self.end_upload(peer, problem.result, mission_type)

    def handle(self, msg) -> None:
        """One mission-protocol message addressed to the vehicle (SERVER_KINDS)."""
        kind = msg.get_type()
        mission_type = getattr(msg, "mission_type", MISSION)
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "MISSION_ACK":
            return  # the end of a download: nothing to do
        if kind == "MISSION_SET_CURRENT":
            self.store.mission_set_current(msg.seq)
            return
        if kind == "MISSION_CLEAR_ALL" and mission_type == ALL:
            for plan in self.plans.values():
                plan.cleared()
            self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, ALL)
            return
        plan = self.plans.get(mission_type)
        if plan is None:
            self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
        elif kind == "MISSION_COUNT":
            if msg.count == 0:
                self.upload = None
                plan.cleared()
                self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mission_type)
                return
            self.upload = _Upload(msg.count, peer, mission_type)
            self._request(self.upload)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            problem = float_item_problem(msg) if kind == "MISSION_ITEM" else None
            if problem is not None:
                self._refuse(peer, problem, mission_type)
                return
            self._item(int_item(msg), peer, mission_type)
        elif kind == "MISSION_REQUEST_LIST":
            self.conn.mav.mission_count_send(peer[0], peer[1], plan.count(), mission_type)
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            it = plan.item(msg.seq)
            if it is None:
                self._ack(peer, mavlink.MAV_MISSION_INVALID_SEQUENCE, mission_type)
                return
            current = 1 if it.seq == plan.current_seq() else 0
            self.conn.mav.mission_item_int_send(peer[0], peer[1], it.seq, it.frame, it.command, current,
                                                it.autocontinue, it.param1, it.param2, it.param3, it.param4, it.x,
                                                it.y, it.z, mission_type)
        elif kind == "MISSION_CLEAR_ALL":
            plan.cleared()
            self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mission_type)

    def _item(self, item, peer, mission_type: int) -> None:
        up = self.upload
        if up is None or peer != up.peer or mission_type != up.mission_type:
            self._ack(peer, mavlink.MAV_MISSION_DENIED, mission_type)
            return
        if item.seq != len(up.items):
            if item.seq > len(up.items):  # ahead of the request: refused, the request stands
                self._ack(peer, mavlink.MAV_MISSION_INVALID_SEQUENCE, mission_type)
            return  # behind it: a repeat
        plan = self.plans[mission_type]
        problem = plan.item_problem(item, up.items)
        if problem is not None:
            self._refuse(peer, problem, mission_type)
            return
        up.items.append(item)
        up.tries = 0
        if len(up.items) < up.count:
            self._request(up)
            return
        self.upload = None
        problem = plan.plan_problem(up.items)
        if problem is not None:
            self._refuse(peer, problem, mission_type)
            return
        plan.uploaded(up.items)  # stored before the ACK, as ArduPilot (transfer_is_complete): ACCEPTED means held
        self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mission_type)

    def check_timeout(self) -> None:
        """Ask again for an upload's item that did not come; end the upload after ITEM_RETRIES."""
        up = self.upload
        if up is None or time.monotonic() - up.last <= ITEM_TIMEOUT_S:
            return
        up.tries += 1
        if up.tries > ITEM_RETRIES:
            self.upload = None
            self.store.mission_status(f"{TYPE_NAMES.get(up.mission_type, 'plan')} upload timed out",
                                      mavlink.MAV_SEVERITY_WARNING)
        else:
            self._request(up)


Wait = Callable[[Callable[[object], bool], float], object]


def download(conn, target: tuple[int, int], wait_for: Wait, timeout: float = 1.0, tries: int = 3,
             mission_type: int = MISSION) -> list | Refused | None:
    """The plan of type `mission_type` on the vehicle `target` (system, component): its
    MISSION_ITEM_INT seq 0 .. n-1 (a mission's seq 0 is home; [] when it holds none), Refused
    when it answers with a MISSION_ACK error (MAV_MISSION_UNSUPPORTED: it keeps no such plan),
    or None when it does not answer. `wait_for(predicate, seconds)` returns the first message
    from the vehicle that satisfies the predicate within that time (None if none came), the
    caller keeping its own duties meanwhile; each request is sent up to `tries` times. Only
    answers of that mission_type addressed to this end (conn's ids) count."""
    ts, tc = target
    me = (conn.mav.srcSystem, conn.mav.srcComponent)

    def ours(m) -> bool:
        return (getattr(m, "mission_type", MISSION) == mission_type and getattr(m, "target_system", 0) in (0, me[0])
                and getattr(m, "target_component", 0) in (0, me[1]))

    def refusal(m) -> bool:
        return m.get_type() == "MISSION_ACK" and m.type != mavlink.MAV_MISSION_ACCEPTED and ours(m)

    def ask(send, want):
        for _ in range(tries):
            send()
            got = wait_for(lambda m: (want(m) or refusal(m)), timeout)
            if got is not None:
                return got
        return None

    count = ask(lambda: conn.mav.mission_request_list_send(ts, tc, mission_type),
                lambda m: m.get_type() == "MISSION_COUNT" and ours(m))
    if count is None or count.get_type() == "MISSION_ACK":
        return None if count is None else Refused(count.type)
    items = []
    for seq in range(count.count):
        got = ask(lambda s=seq: conn.mav.mission_request_int_send(ts, tc, s, mission_type),
                  lambda m, s=seq: m.get_type() == "MISSION_ITEM_INT" and m.seq == s and ours(m))
        if got is None or got.get_type() == "MISSION_ACK":
            return None if got is None else Refused(got.type)
        items.append(got)
    conn.mav.mission_ack_send(ts, tc, mavlink.MAV_MISSION_ACCEPTED, mission_type)
    return items
