"""Mission files (controller/mission_files.py): the project's JSON, QGroundControl .plan, QGC WPL
110 .waypoints; geographic targets placed at the vehicle's home; bad files refused in one line."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from mapless.controller.mission import Home, Mission
from mapless.controller.mission_files import load_mission_file, mission_from_items
from mapless.errors import UserError
from mapless.mavlink.link import LocalOrigin, mavlink

HOME = Home(47.3977420, 8.5455940, north=90.0, east=100.0)  # the vehicle's home: its lat/lon and local x, y


def _geo(north, east):
    """Latitude/longitude of a local (north, east) for the home above."""
    return LocalOrigin(HOME.lat, HOME.lon).to_global(north - HOME.north, east - HOME.east)


def _plan(items, home=(47.0, 8.0, 0.0)):
    return {"fileType": "Plan", "groundStation": "QGroundControl", "version": 1,
            "geoFence": {"circles": [], "polygons": [], "version": 2}, "rallyPoints": {"points": [], "version": 2},
            "mission": {"cruiseSpeed": 1, "firmwareType": 3, "hoverSpeed": 1, "vehicleType": 12, "version": 2,
                        "plannedHomePosition": list(home), "items": items}}


def _simple(i, lat, lon, radius=0, command=16):
    return {"AMSLAltAboveTerrain": None, "Altitude": -2, "AltitudeMode": 1, "autoContinue": True, "command": command,
            "doJumpId": i + 1, "frame": 3, "params": [0, radius, 0, None, lat, lon, -2], "type": "SimpleItem"}


def test_qgc_plan_is_placed_at_the_vehicles_home(tmp_path):
    pts = [(95.0, 130.0), (110.0, 150.0), (80.0, 160.0)]
    p = tmp_path / "survey.plan"
    p.write_text(json.dumps(_plan([_simple(i, *_geo(n, e), radius=2.5 if i == 0 else 0) for i, (n, e) in enumerate(pts)])))
    m = load_mission_file(p)
    assert m.needs_home and m.total == 3 and m.state == "idle" and m.radius == 2.5
    assert m.seqs == [1, 2, 3]  # QGroundControl uploads its planned home as seq 0
    assert m.localise(HOME) is None
    assert m.state == "active" and not m.needs_home
    for (n, e), (tn, te) in zip(m.targets, pts):
        assert n == pytest.approx(tn, abs=0.01) and e == pytest.approx(te, abs=0.01)


def test_qgc_plan_refusals_name_the_item(tmp_path):
    p = tmp_path / "bad.plan"
    cases = [
        ([_simple(0, 47.39, 8.54), _simple(1, 47.39, 8.54, command=22)], r"mission.items\[1\]: command 22"),
        ([_simple(0, 214.0, 8.54)], r"mission.items\[0\]: latitude = 214.0 is outside \[-90, 90\]"),
        ([{"type": "ComplexItem", "complexItemType": "survey"}], r"mission.items\[0\]: a 'survey' item"),
        ([], "no mission.items"),
    ]
    for items, pattern in cases:
        p.write_text(json.dumps(_plan(items)))
        with pytest.raises(UserError, match=pattern):
            load_mission_file(p)
    m = load_mission_file(_write(p, json.dumps(_plan([_simple(0, *_geo(90.0, 9000.0))]))))
    problem = m.localise(HOME)
    assert problem and "target 1" in problem and "5000 m" in problem  # 9 km east of the local origin
    assert m.state == "idle"


def _write(p, text):
    p.write_text(text)
    return p


def test_wpl_110_with_home_at_seq_0(tmp_path):
    """A QGC WPL 110 file as MAVProxy, Mission Planner and QGC write it: seq 0 is home, not flown."""
    home_lat, home_lon = _geo(90.0, 100.0)
    a, b = _geo(95.0, 120.0), _geo(100.0, 130.0)
    lines = ["QGC WPL 110",
             f"0\t1\t0\t16\t0\t0\t0\t0\t{home_lat:.8f}\t{home_lon:.8f}\t0\t1",
             f"1\t0\t3\t16\t0\t4\t0\t0\t{a[0]:.8f}\t{a[1]:.8f}\t-2\t1",
             f"2\t0\t3\t16\t0\t0\t0\t0\t{b[0]:.8f}\t{b[1]:.8f}\t-2\t1"]
    p = _write(tmp_path / "m.waypoints", "\n".join(lines) + "\n")
    m = load_mission_file(p)
    assert m.needs_home and m.total == 2 and m.seqs == [1, 2] and m.radius == 4.0
    assert m.localise(HOME) is None
    assert m.targets[0] == pytest.approx((95.0, 120.0), abs=0.01)
    assert m.targets[1] == pytest.approx((100.0, 130.0), abs=0.01)
    # the local frame: x north, y east in metres, flown as they are
    p = _write(tmp_path / "local.waypoints", "QGC WPL 110\n0\t1\t1\t16\t0\t0\t0\t0\t0\t0\t0\t1\n"
               "1\t0\t1\t16\t0\t0\t0\t0\t12.5\t-3\t0\t1\n")
    m = load_mission_file(p)
    assert not m.needs_home and m.targets == [(12.5, -3.0)] and m.state == "active"


def test_wpl_refusals(tmp_path):
    p = tmp_path / "m.waypoints"
    for text, pattern in [
        ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47\t8\t0\t1\n1\t0\t3\t16\t0\t0\t0\t0\tnan\t8\t0\t1\n",
         r"item 1: latitude = nan is outside"),
        ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47\t8\t0\t1\n1\t0\t1\t16\t0\t0\t0\t0\t214000\t0\t0\t1\n",
         r"item 1: north = 214000 m is more than 5000 m"),
        ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47\t8\t0\t1\n1\t0\t3\t178\t0\t1\t0\t0\t0\t0\t0\t1\n",
         r"item 1: command 178"),
        ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\n", r"m.waypoints: invalid waypoint line with 7 values"),
        ("QGC WPL 100\n", r"'QGC WPL 100': the controller reads QGC WPL 110"),
    ]:
        p.write_text(text)
        with pytest.raises(UserError, match=pattern):
            load_mission_file(p)


def test_project_json_refuses_nan_inf_and_far_targets(tmp_path):
    p = tmp_path / "m.json"
    for text, pattern in [
        ('{"targets": [[1, 2], [NaN, 4]]}', r"m.json: targets\[1\]: north = nan is not a finite number"),
        ('{"targets": [[1, 1e400]]}', r"m.json: targets\[0\]: east = inf is not a finite number"),
        ('{"targets": [[214000, 0]]}', r"targets\[0\]: north = 214000 m is more than 5000 m"),
        ('{"targets": [[1, 2]], "radius": Infinity}', r"radius = inf"),
        ('{"targets": [[true, 2]]}', r"targets\[0\] = \[True, 2\]"),
    ]:
        p.write_text(text)
        with pytest.raises(UserError, match=pattern):
            load_mission_file(p)


def test_files_of_other_kinds_get_one_line_naming_the_kinds(tmp_path):
    for name, data in [("m.json", b'{"waypoints": []}'), ("m.kml", b"<kml></kml>"), ("m.csv", b"1,2\n3,4\n")]:
        p = tmp_path / name
        p.write_bytes(data)
        with pytest.raises(UserError, match=r"not a mission file the controller reads; it reads a JSON mission .*"
                                            r"QGroundControl plan \(.plan\), a QGC WPL 110 waypoint file"):
            load_mission_file(p)
    p = tmp_path / "latin1.json"
    p.write_bytes('{"targets": [[1, 2]], "name": "caf\u00e9"}'.encode("latin-1"))
    with pytest.raises(UserError, match=r"latin1.json: not UTF-8 text \(byte 0xe9 at offset 34\)"):
        load_mission_file(p)
    with pytest.raises(UserError, match="no such file"):
        load_mission_file(tmp_path / "missing.plan")


def test_bad_mission_file_is_one_line_from_the_command_line(tmp_path):
    p = tmp_path / "latin1.json"
    p.write_bytes(b'{"targets": [[1, 2]], "note": "\xe9"}')
    r = subprocess.run([sys.executable, "-m", "mapless.cli", "controller", "--connect", "udpin:127.0.0.1:1",
                        "--mission", str(p), "--tlog", "none"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [f"mapless controller: error: mission {p}: not UTF-8 text (byte 0xe9 at "
                                             "offset 31); the controller reads a JSON mission {\"targets\": [[north, "
                                             "east], ...]}, a QGroundControl plan (.plan), a QGC WPL 110 waypoint file "
                                             "(.waypoints) or a scenario (.toml, or a bundled name)"]


def test_vehicle_items_in_global_frames_are_placed_through_home():
    origin = LocalOrigin(HOME.lat, HOME.lon)
    items = []
    for seq, (n, e) in enumerate([(90.0, 100.0), (96.0, 110.0), (99.0, 125.0)]):  # seq 0: home
        lat, lon = origin.to_global(n - HOME.north, e - HOME.east)
        items.append(mavlink.MAVLink_mission_item_int_message(1, 1, seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16,
                                                              0, 1, 0, 2.0, 0, 0, int(round(lat * 1e7)),
                                                              int(round(lon * 1e7)), -2.0, 0))
    m = mission_from_items(items, "vehicle")
    assert m.seqs == [1, 2] and m.needs_home and m.localise(HOME) is None
    assert m.targets[0] == pytest.approx((96.0, 110.0), abs=0.02) and m.targets[1] == pytest.approx((99.0, 125.0), abs=0.02)
    assert m.seq_of(0) == 1 and m.seq_of(2) == 3 and m.index_of(2) == 1 and m.index_of(0) is None
    bad = mavlink.MAVLink_mission_item_int_message(1, 1, 1, mavlink.MAV_FRAME_GLOBAL_INT, 16, 0, 1, 0, 0, 0, 0,
                                                   2140000000, 0, 0.0, 0)
    with pytest.raises(UserError, match="item 1: latitude = 214.0 is outside"):
        mission_from_items([items[0], bad], "vehicle")


def test_home_from_home_position():
    msg = mavlink.MAVLink_home_position_message(473977420, 85455940, 0, 90.0, 100.0, 0.0, [1, 0, 0, 0], 0, 0, 0)
    assert Home.from_message(msg) == Home(47.397742, 8.545594, 90.0, 100.0)
    msg.x = float("nan")
    assert Home.from_message(msg) is None
    assert Mission([(1.0, 2.0)]).seq_of(0) == 0  # no seqs: the index is the seq


def test_controller_flies_a_qgc_plan_placed_at_the_vehicles_home(tmp_path):
    """`mapless controller --mission survey.plan` against a plant-server: the plan's latitudes and
    longitudes are placed through the vehicle's HOME_POSITION and flown."""
    import os

    import numpy as np

    sys.path.insert(0, os.path.dirname(__file__))
    from gcs_session import Session, geo, open_water
    from controller_support import save, steer_model

    pts = [(95.0, 125.0), (105.0, 145.0)]
    plan = tmp_path / "survey.plan"
    plan.write_text(json.dumps(_plan([_simple(i, *geo(n, e)) for i, (n, e) in enumerate(pts)],
                                     home=(47.0, 8.0, 0.0))))  # a planned home elsewhere: the vehicle's is used
    steer = save(steer_model(), tmp_path / "steer.onnx")
    scn = open_water(tmp_path, [[90.0, 300.0]])
    with Session(tmp_path, scn, steer, controller_extra=["--mission", str(plan)], server_extra=["--no-mission"]) as s:
        s.ctrl.wait(120)
        summary = s.controller_summary()
        p = s.plant_result()
    assert summary["mission_state"] == "complete" and summary["targets_reached_estimate"] == 2, summary["events"][-5:]
    assert any("2 waypoints placed at the vehicle's home" in e["text"] for e in summary["events"])
    n, e = np.asarray(p["trajectory"]["north"]), np.asarray(p["trajectory"]["east"])
    for tn, te in pts:
        assert np.min(np.hypot(n - tn, e - te)) < 3.5
