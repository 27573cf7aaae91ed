"""Mission files: what `mapless controller --mission FILE` reads, and the vehicle's mission items.

The kinds it reads, told apart by their content (not their suffix):

* the project's JSON: {"targets": [[north, east], ...], "radius": 3.0, "max_steps_per_target": 500,
  "fence": [north_min, north_max, east_min, east_max]} (metres in the vehicle's local frame);
* a QGroundControl plan (.plan: JSON with "fileType": "Plan", QGC's "Plan File Format"): its
  mission.items of type SimpleItem with command 16 (MAV_CMD_NAV_WAYPOINT); params[1] is the
  acceptance radius (0: the default) and params[4], params[5] the latitude and longitude. The
  plan's plannedHomePosition is the planner's guess: the vehicle's own HOME_POSITION places the
  waypoints, as QGroundControl does when it uploads the plan;
* a QGC WPL 110 waypoint file (.waypoints: MAVProxy, Mission Planner and QGroundControl write
  it; read with pymavlink's mavwp): seq 0 is the home and is not flown (the ArduPilot
  convention); frames GLOBAL, GLOBAL_RELATIVE_ALT (and their _INT and TERRAIN forms) and
  LOCAL_NED (x north, y east in metres);
* a scenario: a bundled name (multi-target) or a .toml file; its targets in order.

The vehicle is planar: altitudes are not used. Only NAV_WAYPOINT items are flown; a file with any
other command is refused with the item named, rather than flown with a part left out. Every
coordinate is checked (finite, latitude within +-90 deg, longitude within +-180 deg, a local
target within mission.MAX_TARGET_M of the origin), and every problem is one line that names the
file and the item.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from mapless.controller.mission import DEFAULT_RADIUS, Mission, geo_problem, target_problem
from mapless.errors import UserError

KINDS = ("a JSON mission {\"targets\": [[north, east], ...]}, a QGroundControl plan (.plan), "
         "a QGC WPL 110 waypoint file (.waypoints) or a scenario (.toml, or a bundled name)")
NAV_WAYPOINT = 16  # MAV_CMD_NAV_WAYPOINT
HOME_SEQ = 0  # ArduPilot, QGroundControl and MAVProxy keep the home at mission seq 0


def load_mission_file(path) -> Mission:
    """A mission from any of the kinds above; UserError (one line) for anything else."""
    p = Path(path)
    if not p.exists():
        if p.suffix.lower() in (".json", ".plan", ".waypoints", ".txt"):
            raise UserError(f"mission {p}: no such file")
        return _scenario(path)  # a bundled name, or a missing .toml (load_scenario says which)
    if p.suffix.lower() == ".toml":
        return _scenario(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise UserError(f"mission {p}: cannot read the file: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise UserError(f"mission {p}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start}); "
                        f"the controller reads {KINDS}") from None
    head = text.lstrip()
    if head.startswith("QGC WPL"):
        return _wpl(p, head.splitlines()[0].strip())
    if head.startswith("{"):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise UserError(f"mission {p}: not valid JSON ({exc})") from None
        if isinstance(data, dict) and data.get("fileType") == "Plan":
            return _plan(p, data)
        if isinstance(data, dict) and "targets" in data:
            return _project_json(p, data)
    raise UserError(f"mission {p}: not a mission file the controller reads; it reads {KINDS}")


def _scenario(path) -> Mission:
    from mapless.plant.scenario import load_scenario, scenario_fence

    scn = load_scenario(path)
    if not scn.target_points:
        raise UserError(f"mission {path}: the scenario has no fixed targets (they are drawn per episode)")
    return Mission(list(scn.target_points), scn.target_radius, scn.max_steps_per_target, source=scn.source,
                   fence=scenario_fence(scn), seqs=list(range(1, len(scn.target_points) + 1)))


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _project_json(p: Path, data: dict) -> Mission:
    if not isinstance(data.get("targets"), list) or not data["targets"]:
        raise UserError(f"mission {p}: expected {{\"targets\": [[north, east], ...]}} with at least one target")
    unknown = set(data) - {"targets", "radius", "max_steps_per_target", "fence"}
    if unknown:
        raise UserError(f"mission {p}: unknown key(s) {', '.join(sorted(unknown))}")
    targets = []
    for i, t in enumerate(data["targets"]):
        if not (isinstance(t, (list, tuple)) and len(t) == 2 and all(_number(x) for x in t)):
            raise UserError(f"mission {p}: targets[{i}] = {t!r}: expected [north, east] in metres")
        problem = target_problem(*t)
        if problem:
            raise UserError(f"mission {p}: targets[{i}]: {problem}")
        targets.append((float(t[0]), float(t[1])))
    radius = data.get("radius", DEFAULT_RADIUS)
    if not _number(radius) or not math.isfinite(radius) or radius <= 0:
        raise UserError(f"mission {p}: radius = {radius!r}: expected a positive number of metres")
    max_steps = data.get("max_steps_per_target")
    if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1):
        raise UserError(f"mission {p}: max_steps_per_target = {max_steps!r}: expected a whole number of steps, at least 1")
    fence = data.get("fence")
    if fence is not None:
        if not (isinstance(fence, list) and len(fence) == 4 and all(_number(x) and math.isfinite(x) for x in fence)
                and fence[0] < fence[1] and fence[2] < fence[3]):
            raise UserError(f"mission {p}: fence = {fence!r}: expected [north_min, north_max, east_min, east_max] "
                            "in metres, each minimum below its maximum")
        fence = tuple(float(x) for x in fence)
        outside = [i for i, (n, e) in enumerate(targets) if not (fence[0] < n < fence[1] and fence[2] < e < fence[3])]
        if outside:
            raise UserError(f"mission {p}: targets[{outside[0]}] = {list(targets[outside[0]])} lies outside the fence {list(fence)}")
    return Mission(targets, float(radius), max_steps, source=str(p), fence=fence,
                   seqs=list(range(1, len(targets) + 1)))  # as if uploaded: home is seq 0


def _radius(values, where: str) -> float | None:
    """The first positive acceptance radius among `values` (None: none given)."""
    for r in values:
        if r is None or r == 0:
            continue
        if not _number(r) or not math.isfinite(r) or r < 0:
            raise UserError(f"{where}: acceptance radius {r!r}: expected a positive number of metres (0: the default)")
        return float(r)
    return None


def _plan(p: Path, data: dict) -> Mission:
    mission = data.get("mission")
    items = mission.get("items") if isinstance(mission, dict) else None
    if not isinstance(items, list) or not items:
        raise UserError(f"mission {p}: a QGroundControl plan with no mission.items")
    geo, seqs, radii = [], [], []
    for i, item in enumerate(items):
        where = f"mission {p}: mission.items[{i}]"
        if not isinstance(item, dict):
            raise UserError(f"{where}: expected an object")
        if item.get("type") != "SimpleItem":
            raise UserError(f"{where}: a {item.get('complexItemType') or item.get('type')!r} item; the controller "
                            "flies SimpleItem waypoints only (QGroundControl: convert the pattern to waypoints)")
        command, params = item.get("command"), item.get("params")
        if command != NAV_WAYPOINT:
            raise UserError(f"{where}: command {command!r}; the controller flies NAV_WAYPOINT (16) only")
        if not (isinstance(params, list) and len(params) == 7):
            raise UserError(f"{where}: params = {params!r}: expected 7 values")
        frame = item.get("frame", 3)
        lat, lon = params[4], params[5]
        if frame == 1:  # MAV_FRAME_LOCAL_NED
            raise UserError(f"{where}: frame 1 (LOCAL_NED); a plan's waypoints are latitude and longitude")
        problem = geo_problem(lat, lon)
        if problem:
            raise UserError(f"{where}: {problem}")
        geo.append((float(lat), float(lon)))
        seqs.append(i + 1)  # QGroundControl uploads the planned home as seq 0, then the items
        radii.append(params[1])
    radius = _radius(radii, f"mission {p}") or DEFAULT_RADIUS
    return Mission([], radius, source=str(p), geo=geo, seqs=seqs)


def _wpl(p: Path, version_line: str) -> Mission:
    from pymavlink import mavwp

    if version_line != "QGC WPL 110":
        raise UserError(f"mission {p}: '{version_line}': the controller reads QGC WPL 110 waypoint files")
    loader = mavwp.MAVWPLoader()
    try:
        loader.load(str(p))
    except mavwp.MAVWPError as exc:
        raise UserError(f"mission {p}: {exc.message}") from None
    except (ValueError, IndexError) as exc:
        raise UserError(f"mission {p}: not a QGC WPL 110 line ({exc})") from None
    items = [loader.item(i) for i in range(loader.count())]
    return mission_from_items(items, str(p), home_seq=HOME_SEQ, int_coordinates=False)


def mission_from_items(items, source: str, home_seq: int | None = HOME_SEQ, int_coordinates: bool = True) -> Mission:
    """A mission from MAVLink mission items (MISSION_ITEM_INT from a vehicle, or MISSION_ITEM as
    mavwp reads them: float degrees); the home (seq `home_seq`) is not a target. Geographic
    items leave the mission waiting for the vehicle's home (Mission.needs_home)."""
    from mapless.mavlink.link import GLOBAL_FRAMES, LOCAL_FRAMES

    local, geo, seqs, radii = [], [], [], []
    for it in items:
        if it.seq == home_seq:
            continue
        where = f"mission {source}: item {it.seq}"
        if it.command != NAV_WAYPOINT:
            raise UserError(f"{where}: command {it.command}; the controller flies NAV_WAYPOINT (16) only")
        if it.frame in GLOBAL_FRAMES:
            lat, lon = (it.x / 1e7, it.y / 1e7) if int_coordinates else (it.x, it.y)
            problem = geo_problem(lat, lon)
            if problem:
                raise UserError(f"{where}: {problem}")
            geo.append((lat, lon))
        elif it.frame in LOCAL_FRAMES:
            north, east = (it.x / 1e4, it.y / 1e4) if int_coordinates else (it.x, it.y)
            problem = target_problem(north, east)
            if problem:
                raise UserError(f"{where}: {problem}")
            local.append((north, east))
        else:
            raise UserError(f"{where}: frame {it.frame}; the controller reads the global frames and LOCAL_NED")
        seqs.append(int(it.seq))
        radii.append(it.param2)
    if local and geo:
        raise UserError(f"mission {source}: mixes local (LOCAL_NED) and geographic waypoints")
    radius = _radius(radii, f"mission {source}") or DEFAULT_RADIUS
    if geo:
        return Mission([], radius, source=source, geo=geo, seqs=seqs)
    m = Mission(local, radius, source=source, seqs=seqs)
    return m
