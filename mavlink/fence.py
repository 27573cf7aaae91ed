"""The geofence as ArduPilot exchanges it: a plan of its own, MAV_MISSION_TYPE_FENCE.

The fence travels with the mission protocol (mavlink/mission_protocol.py, mission_type 1) as
MISSION_ITEM_INT seq 0..n-1 (no home item), latitude and longitude in 1e-7 degrees in a global
frame (ArduPilot sends MAV_FRAME_GLOBAL, z = 0), one item per vertex or circle:

* MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION: a polygon's vertices in order, each
  with param1 = the polygon's vertex count (3..255: ArduPilot stores the count in a byte);
* MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION / _EXCLUSION: a circle, param1 = its radius in metres;
* MAV_CMD_NAV_FENCE_RETURN_POINT: at most one.

The vehicle must stay inside every inclusion fence and outside every exclusion fence
(AC_PolyFence_loader). The rules an upload is checked against are ArduPilot's
(MissionItemProtocol_Fence::convert_MISSION_ITEM_INT_to_AC_PolyFenceItem per item,
AC_PolyFence_loader::validate_fence for the whole): a non-global frame is UNSUPPORTED_FRAME, an
unknown command UNSUPPORTED, a bad latitude or longitude INVALID_PARAM5_X / 6_Y, a vertex count
outside 3..255 or a radius that is not positive INVALID_PARAM1; a plan whose polygons do not
add up (a vertex of another polygon type or count inside a polygon, a polygon cut short, a
second return point) MAV_MISSION_ERROR, with ArduPilot's STATUSTEXT.

Vehicle end (`mapless plant-server`): :class:`StoredFence` keeps the items and checks uploads;
:func:`box_items` gives the scenario's operating area as one inclusion polygon, placed with the
same flat-earth conversion as the mission's waypoints (link.LocalOrigin).

Controller end: :func:`navigation_fence` turns downloaded items into the box the navigation
layer takes (north_min, north_max, east_min, east_max in the vehicle's local frame; see
controller/autonomy.py), or says why it cannot.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

from mapless.mavlink.link import GLOBAL_FRAMES, LocalOrigin, mavlink
from mapless.mavlink.mission_protocol import Problem
from mapless.mavlink.validate import Rule

R = mavlink
VERTEX_INCLUSION = R.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
VERTEX_EXCLUSION = R.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
CIRCLE_INCLUSION = R.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
CIRCLE_EXCLUSION = R.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
RETURN_POINT = R.MAV_CMD_NAV_FENCE_RETURN_POINT
POLYGONS = (VERTEX_INCLUSION, VERTEX_EXCLUSION)
CIRCLES = (CIRCLE_INCLUSION, CIRCLE_EXCLUSION)
COMMANDS = POLYGONS + CIRCLES + (RETURN_POINT,)
NAMES = {VERTEX_INCLUSION: "inclusion polygon", VERTEX_EXCLUSION: "exclusion polygon",
         CIRCLE_INCLUSION: "inclusion circle", CIRCLE_EXCLUSION: "exclusion circle", RETURN_POINT: "return point"}
FRAME = R.MAV_FRAME_GLOBAL  # ArduPilot's fence items (x, y in 1e-7 degrees in MISSION_ITEM_INT)
VERTEX_COUNT = Rule(3, 255, whole=True)  # ArduPilot: 3 at least (validate_fence), a byte (storage)
RADIUS = Rule(0.0, 1e7)  # m, and positive (checked apart)
# The box's edges are taken to the decimetre: 1e-7 degrees moves a vertex by at most 5.6 mm
# (north; 3.8 mm east at 47 deg), so an operating area given in decimetres (the scenarios give
# theirs in metres) comes back as exactly the box that was sent, the same grid to the cell.
EDGE_STEPS_PER_M = 10


def vertex_item(seq: int, lat: float, lon: float, count: int, command: int = VERTEX_INCLUSION,
                target_system: int = 0, target_component: int = 0):
    """One polygon vertex as MISSION_ITEM_INT (param1 = the polygon's vertex count)."""
    return R.MAVLink_mission_item_int_message(target_system, target_component, seq, FRAME, command, 0, 1,
                                              float(count), 0.0, 0.0, 0.0, int(round(lat * 1e7)),
                                              int(round(lon * 1e7)), 0.0, R.MAV_MISSION_TYPE_FENCE)


def box_items(box, origin: LocalOrigin) -> list:
    """The box (north_min, north_max, east_min, east_max, metres in the local frame of `origin`)
    as one inclusion polygon: its four corners clockwise from the south-west one."""
    n0, n1, e0, e1 = (float(x) for x in box)
    corners = ((n0, e0), (n1, e0), (n1, e1), (n0, e1))
    return [vertex_item(seq, *origin.to_global(n, e), len(corners)) for seq, (n, e) in enumerate(corners)]


def _open_polygon(items: list) -> tuple[int, int, int] | None:
    """(command, vertex count, vertices still to come) of the polygon the items end inside, or None."""
    i = 0
    while i < len(items):
        it = items[i]
        if it.command in POLYGONS:
            count = int(it.param1)
            if len(items) - i < count:
                return it.command, count, count - (len(items) - i)
            i += count
        else:
            i += 1
    return None


def item_problem(item, before: list) -> Problem | None:
    """What refuses `item` after the plan's items `before` (seq 0..k-1); None when it fits."""
    seq = item.seq
    if item.frame not in GLOBAL_FRAMES:
        return Problem(R.MAV_MISSION_UNSUPPORTED_FRAME, f"fence item {seq}: frame {item.frame}: a fence is "
                                                       "latitude and longitude (a global frame)")
    if item.command not in COMMANDS:
        return Problem(R.MAV_MISSION_UNSUPPORTED, f"fence item {seq}: command {item.command} is no fence item")
    for axis, limit, result in (("x", 90e7, R.MAV_MISSION_INVALID_PARAM5_X), ("y", 180e7, R.MAV_MISSION_INVALID_PARAM6_Y)):
        why = Rule(-limit, limit).problem(getattr(item, axis))
        if why:
            return Problem(result, f"fence item {seq}: {axis} = {getattr(item, axis)} {why} (WGS84 degrees x 1e7)")
    open_polygon = _open_polygon(before)
    if item.command in POLYGONS:
        why = VERTEX_COUNT.problem(item.param1)
        if why:
            return Problem(R.MAV_MISSION_INVALID_PARAM1, f"fence item {seq}: vertex count {item.param1:g} {why}")
        if open_polygon is not None:
            command, count, _ = open_polygon
            if item.command != command:
                return Problem(R.MAV_MISSION_ERROR, f"fence item {seq}: a {NAMES[item.command]} vertex inside "
                                                    f"a {NAMES[command]}")
            if int(item.param1) != count:
                return Problem(R.MAV_MISSION_ERROR, f"fence item {seq}: vertex count {int(item.param1)} inside "
                                                    f"a polygon of {count}")
        return None
    if open_polygon is not None:
        command, count, left = open_polygon
        return Problem(R.MAV_MISSION_ERROR, f"fence item {seq}: a {NAMES[item.command]} where the {NAMES[command]} "
                                            f"of {count} vertices has {left} to come")
    if item.command in CIRCLES:
        why = RADIUS.problem(item.param1) or (None if item.param1 > 0 else "is not positive")
        if why:
            return Problem(R.MAV_MISSION_INVALID_PARAM1, f"fence item {seq}: radius {item.param1:g} m {why}")
    elif any(it.command == RETURN_POINT for it in before):
        return Problem(R.MAV_MISSION_ERROR, f"fence item {seq}: a second return point")
    return None


def plan_problem(items: list) -> Problem | None:
    """What refuses a whole plan whose items each passed item_problem: a polygon cut short."""
    open_polygon = _open_polygon(items)
    if open_polygon is None:
        return None
    command, count, left = open_polygon
    return Problem(R.MAV_MISSION_ERROR, f"fence: the last {NAMES[command]} has {count - left} of its {count} vertices")


def items_problem(items: list) -> Problem | None:
    """item_problem of each item in turn (seq as sent), then plan_problem: a fence from elsewhere."""
    for k, it in enumerate(items):
        why = item_problem(it, items[:k])
        if why:
            return why
    return plan_problem(items)


class StoredFence:
    """The vehicle's fence: the protocol server's plan of type FENCE (mission_protocol.PlanStore)."""

    def __init__(self, items=()):
        self.items = list(items)

    def count(self) -> int:
        return len(self.items)

    def item(self, seq: int):
        if not 0 <= seq < len(self.items):
            return None
        it = self.items[seq]
        it.seq = seq
        return it

    def current_seq(self) -> int | None:
        return None  # a fence has no item being flown to

    def item_problem(self, item, before: list) -> Problem | None:
        return item_problem(item, before)

    def plan_problem(self, items: list) -> Problem | None:
        return plan_problem(items)

    def uploaded(self, items: list) -> None:
        self.items = list(items)

    def cleared(self) -> None:
        self.items = []


# -- the controller's end: the navigation layer's box ------------------------------------------
@dataclass
class FencePlan:
    """A fence's shapes: polygons as (lat, lon) vertex lists, circles as (command, lat, lon, radius)."""

    inclusion: list = field(default_factory=list)
    exclusion: list = field(default_factory=list)
    circles: list = field(default_factory=list)
    return_point: tuple[float, float] | None = None

    @property
    def vertices(self) -> int:
        return sum(len(p) for p in self.inclusion + self.exclusion)


def read_plan(items: list) -> FencePlan:
    """The shapes of a plan that items_problem accepts."""
    plan = FencePlan()
    i = 0
    while i < len(items):
        it = items[i]
        if it.command in POLYGONS:
            count = int(it.param1)
            polygon = [(v.x / 1e7, v.y / 1e7) for v in items[i : i + count]]
            (plan.inclusion if it.command == VERTEX_INCLUSION else plan.exclusion).append(polygon)
            i += count
            continue
        if it.command in CIRCLES:
            plan.circles.append((it.command, it.x / 1e7, it.y / 1e7, float(it.param1)))
        else:
            plan.return_point = (it.x / 1e7, it.y / 1e7)
        i += 1
    return plan


def _snap(metres: float) -> float:
    return round(metres * EDGE_STEPS_PER_M) / EDGE_STEPS_PER_M + 0.0  # + 0.0: no -0.0


def rectangle(points: list[tuple[float, float]]) -> tuple[float, float, float, float] | None:
    """The box (north_min, north_max, east_min, east_max) a polygon of local (north, east)
    vertices is, when it is a rectangle along north and east; else None. Repeated vertices and
    vertices in the middle of a straight side are not corners."""
    pts = [p for k, p in enumerate(points) if p != points[k - 1]] if len(points) > 1 else list(points)
    corners = [p for k, p in enumerate(pts)
               if not (pts[k - 1][0] == p[0] == pts[(k + 1) % len(pts)][0]
                       or pts[k - 1][1] == p[1] == pts[(k + 1) % len(pts)][1])]
    if len(corners) != 4:
        return None
    for k, (n, e) in enumerate(corners):
        pn, pe = corners[k - 1]
        if (pn == n) == (pe == e):  # a side along neither axis (or none at all)
            return None
    ns, es = sorted({n for n, _ in corners}), sorted({e for _, e in corners})
    if len(ns) != 2 or len(es) != 2:
        return None
    return ns[0], ns[1], es[0], es[1]


@dataclass
class NavigationFence:
    """What the controller makes of the vehicle's fence: the box for the navigation layer (None:
    none) and what it says about it (the log line, and the --json summary's "fence")."""

    box: tuple[float, float, float, float] | None
    text: str
    items: int = 0
    vertices: int = 0
    answer: str = "fence"  # "fence", "none" (count 0), "refused" (a MISSION_ACK error), "no answer"

    def report(self) -> dict:
        return {"source": "vehicle", "answer": self.answer, "items": self.items, "vertices": self.vertices,
                "box": list(self.box) if self.box is not None else None, "text": self.text}


def navigation_fence(items: list, to_local: Callable[[float, float], tuple[float, float]] | None,
                     max_area_m2: float = math.inf) -> NavigationFence:
    """The navigation layer's box from the vehicle's fence items (seq 0..n-1). `to_local(lat, lon)`
    places a point in the vehicle's local frame (None: not known yet); a box of more than
    `max_area_m2` is not taken (the layer's grid spans its fence). The vehicle must stay in
    every inclusion fence, so the box is the intersection of the inclusion rectangles; the rest
    (exclusions, circles, a polygon that is no rectangle along north and east) is named in the
    text, not taken: the autopilot enforces its own fence, the layer only plans inside it."""
    n = len(items)
    if n == 0:
        return NavigationFence(None, "the vehicle has no fence", answer="none")
    why = items_problem(items)
    if why is not None:
        return NavigationFence(None, f"the vehicle's fence is not used: {why.text}", n)
    plan = read_plan(items)
    if to_local is None:
        return NavigationFence(None, "the vehicle's fence is not used: its local frame is not known "
                                     "(no GPS_GLOBAL_ORIGIN or HOME_POSITION)", n, plan.vertices)
    boxes, left_out = [], []
    for polygon in plan.inclusion:
        box = rectangle([tuple(_snap(x) for x in to_local(lat, lon)) for lat, lon in polygon])
        if box is None:
            left_out.append(f"an inclusion polygon of {len(polygon)} vertices that is no rectangle along north and east")
        else:
            boxes.append(box)
    for what, count in (("exclusion polygon", len(plan.exclusion)),
                        ("inclusion circle", sum(c[0] == CIRCLE_INCLUSION for c in plan.circles)),
                        ("exclusion circle", sum(c[0] == CIRCLE_EXCLUSION for c in plan.circles))):
        if count:
            left_out.append(f"{count} {what}{'s' if count > 1 else ''}")
    note = f"; not taken by the navigation layer: {', '.join(left_out)}" if left_out else ""
    if not boxes:
        return NavigationFence(None, f"the vehicle's fence is not used: no inclusion rectangle{note}", n, plan.vertices)
    box = (max(b[0] for b in boxes), min(b[1] for b in boxes), max(b[2] for b in boxes), min(b[3] for b in boxes))
    if box[0] >= box[1] or box[2] >= box[3]:
        return NavigationFence(None, f"the vehicle's fence is not used: its inclusion rectangles do not overlap{note}",
                               n, plan.vertices)
    if (box[1] - box[0]) * (box[3] - box[2]) > max_area_m2:
        return NavigationFence(None, f"the vehicle's fence is not used: {box[1] - box[0]:.0f} x {box[3] - box[2]:.0f} m "
                                     f"is more than the navigation grid's {max_area_m2 / 1e6:g} km2{note}",
                               n, plan.vertices)
    text = (f"fence from the vehicle: north {box[0]:g}..{box[1]:g} m, east {box[2]:g}..{box[3]:g} m "
            f"({n} items, {plan.vertices} vertices){note}")
    return NavigationFence(box, text, n, plan.vertices)
