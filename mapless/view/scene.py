"""What the page and the export draw that does not change: the scenario's map and the sonars."""
from __future__ import annotations

from mapless.controller.contract import CONTROL_PERIOD_S, SONAR_BEARING_DEG, SONAR_CONE_DEG, SONAR_RANGE_M


def scenario_map(scn) -> dict | None:
    """The scenario's world, walls and obstacles (north, east), from plant/scenario.py's Scenario."""
    if scn is None:
        return None
    obstacles = []
    for o in scn.obstacles:
        if o.kind == "circle":
            obstacles.append({"kind": "circle", "center": list(o.center), "radius": o.radius})
        else:
            obstacles.append({"kind": "polygon", "points": [list(p) for p in o.vertices()]})
    return {"name": scn.name, "north": scn.world_north, "east": scn.world_east, "walls": scn.walls,
            "obstacles": obstacles, "targets": [list(p) for p in scn.target_points or ()],
            "target_radius": scn.target_radius}


def sonar_geometry() -> dict:
    """The ten sonars' bearings (deg from the bow, clockwise), cone width and range: the contract's."""
    return {"bearing_deg": list(SONAR_BEARING_DEG), "cone_deg": SONAR_CONE_DEG, "range_m": SONAR_RANGE_M}


def meta(kind: str, source: str, scn, state, extra: dict | None = None) -> dict:
    """/meta.json: live or replay, the map, the sonars, the route planner's grid."""
    return {"kind": kind, "source": source, "scenario": scenario_map(scn), "sonar": sonar_geometry(),
            "period_s": CONTROL_PERIOD_S, "grid": {"n_cells": state.n_cells, "cell_m": state.cell_m},
            **(extra or {})}
