"""mapless view with a controller flying `--nav stack`: the behaviour shown is the state the
controller reported (NAMED_VALUE_INT NAV_STATE), its transitions are on the timeline, and the
route planner's re-run (not what flies) draws nothing; on a synthetic tlog and on a real
lockstep SITL run's."""
from __future__ import annotations

import json
from itertools import groupby
from pathlib import Path

import pytest

from mapless.controller.mission import Mission
from mapless.controller.navigation.behaviour import NavState
from mapless.mavlink.link import mavlink
from mapless.view.replay import replay_frames
from mapless.view.source import read_tlog
from test_view import _write_tlog

REPO = Path(__file__).resolve().parent.parent
SHIPPED = REPO / "controller" / "policies" / "default.onnx"
WALL_NORTH = 30.0  # a wall across the way north: the route planner's re-run would route round it
TARGET = (60.0, 0.0)


def _stack_telemetry(states: list[int | None]) -> list[tuple[float, bytes]]:
    """(t, msgbuf): a vehicle flying north at 1 m/s at a wall 30 m ahead, armed, and its controller's
    command after each frame, with NAV_STATE states[k] (None: a controller that reports none) and
    a "nav STATE: why" STATUSTEXT where the state changes."""
    veh = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    ctl = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    out, t0, last = [], 1.7e9, None
    for k, state in enumerate(states):
        ms = 500 * k
        t = t0 + ms / 1000.0
        north = 4.0 + 0.5 * k
        msgs = [veh.heartbeat_encode(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                     mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 19, mavlink.MAV_STATE_ACTIVE),
                veh.attitude_encode(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                veh.local_position_ned_encode(ms, north, 0.0, 0.0, 1.0, 0.0, 0.0)]
        for i in range(10):
            ahead = WALL_NORTH - north
            cur = int(round(ahead * 100)) if 3 <= i <= 6 and ahead < 20 else 2000
            msgs.append(veh.distance_sensor_encode(ms, 10, 2000, cur, 1, i + 1, 0, 0))
        msgs.append(veh.system_time_encode(int(t * 1e6), ms))
        out += [(t, m.pack(veh)) for m in msgs]
        out.append((t + 0.002, ctl.manual_control_encode(1, 500, 0, 500, 0, 0).pack(ctl)))
        if state is not None:
            out.append((t + 0.002, ctl.named_value_int_encode(ms, b"NAV_STATE", state).pack(ctl)))
            if state != last and last is not None:
                name = NavState(state).name if state in iter(NavState) else str(state)
                text = f"nav {name}: because".encode()
                out.append((t + 0.002, ctl.statustext_encode(mavlink.MAV_SEVERITY_INFO, text, 0, 0).pack(ctl)))
            last = state
    return out


def _cells(frames) -> set:
    cells: set = set()
    for f in frames:
        if f.get("grid_reset"):
            cells.clear()
        cells |= set(f.get("grid_add", ()))
        cells -= set(f.get("grid_del", ()))
    return cells


def test_the_reported_state_is_the_behaviour_and_the_rerun_draws_nothing(tmp_path):
    route, policy, recover = int(NavState.FOLLOW_ROUTE), int(NavState.FOLLOW_POLICY), int(NavState.RECOVER)
    states = [policy] * 8 + [route] * 8 + [recover] * 4 + [int(NavState.UNREACHABLE)] * 4
    frames, _ = replay_frames(_write_tlog(tmp_path / "stack.tlog", _stack_telemetry(states)), Mission([TARGET], 3.0))
    assert len(frames) == len(states)
    # frame k closes before the command of tick k: it shows the state reported after frame k - 1
    assert frames[0]["nav_state"] is None and frames[0]["behaviour"] == "target"
    assert [f["behaviour"] for f in frames[1:]] == [NavState(s).name for s in states[:-1]]
    assert [f["nav_state"] for f in frames[1:]] == [NavState(s).name for s in states[:-1]]
    assert all(f["route"] is None and f["subgoal"] is None for f in frames)
    assert not _cells(frames)  # the wall ahead: the re-run would have marked it, but it does not run
    events = [(e["kind"], e["text"]) for f in frames for e in f["events"]]
    assert ("nav", "controller: flies the navigation stack (NAV_STATE reported)") in events
    assert ("nav", "controller: nav FOLLOW_ROUTE: because") in events
    assert ("nav", "controller: nav RECOVER: because") in events
    assert ("unreachable", "controller: nav UNREACHABLE: because") in events


def test_without_nav_state_the_route_planner_is_rerun_as_before(tmp_path):
    frames, _ = replay_frames(_write_tlog(tmp_path / "routing.tlog", _stack_telemetry([None] * 24)), Mission([TARGET], 3.0))
    assert all(f["nav_state"] is None for f in frames)
    assert _cells(frames)  # the wall, in the re-run's grid
    assert {f["behaviour"] for f in frames} <= {"target", "route", "tracker", "unstick"}
    assert any(f["behaviour"] == "route" for f in frames)


def test_an_unknown_state_number_is_shown_as_its_number(tmp_path):
    frames, _ = replay_frames(_write_tlog(tmp_path / "odd.tlog", _stack_telemetry([0, 9, 9])), Mission([TARGET], 3.0))
    assert [f["nav_state"] for f in frames] == [None, "FOLLOW_POLICY", "NAV_STATE 9"]


@pytest.mark.slow
@pytest.mark.skipif(not SHIPPED.exists(), reason="controller/policies/default.onnx is not there yet")
def test_a_sitl_run_through_the_stack_replays_with_its_reported_states(tmp_path):
    from mapless.mavlink.sitl import run_sitl
    from mapless.plant.scenario import load_scenario

    s = run_sitl(load_scenario("single-target"), str(SHIPPED), out_dir=str(tmp_path / "sitl"),
                 json_out=str(tmp_path / "sitl.json"), show_progress=False, png=False,
                 controller_extra=["--nav", "stack"])
    nav = json.loads((tmp_path / "sitl" / "controller.json").read_text())["navigation"]
    assert nav["transitions"], nav  # single-target's wall: the stack routes round it
    reported = [NavState(m.value).name for _, m in read_tlog(s["tlog"])
                if m.get_type() == "NAMED_VALUE_INT" and m.name == "NAV_STATE"]
    frames, _ = replay_frames(s["tlog"], Mission(list(load_scenario("single-target").target_points), 3.0))
    shown = [f["nav_state"] for f in frames if f["nav_state"] is not None]
    # the same run of states as the controller reported, up to the last report (after the last frame)
    runs = [k for k, _ in groupby(shown)]
    expected = [k for k, _ in groupby(reported)]
    assert runs in (expected, expected[:-1]), (runs, expected)
    assert set(shown) <= set(NavState.__members__)
    texts = [e["text"] for f in frames for e in f["events"] if e["kind"] in ("nav", "unreachable")]
    for t in nav["transitions"]:
        assert "controller: " + f"nav {t['to']}: {t['reason']}"[:50] in texts  # a STATUSTEXT holds 50
    flying = [f for f in frames if f["nav_state"] is not None and f["armed"] and f["current"] is not None]
    assert flying and all(f["behaviour"] == f["nav_state"] for f in flying)
    assert all(f["route"] is None for f in frames if f["nav_state"] is not None)
