"""`mapless controller --nav stack`: the onboard controller flies through controller/navigation/
and reports the behaviour in telemetry (NAMED_VALUE_INT NAV_STATE, STATUSTEXT, --json)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from mapless.controller.navigation.behaviour import NavState
from mapless.mavlink.sitl import run_sitl
from mapless.plant.scenario import load_scenario

REPO = Path(__file__).resolve().parent.parent
SHIPPED = REPO / "controller" / "policies" / "default.onnx"


def _tlog_frames(path: Path):
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    while (msg := log.recv_match()) is not None:
        yield msg


@pytest.mark.skipif(not SHIPPED.exists(), reason="controller/policies/default.onnx is not there yet")
def test_lockstep_sitl_through_the_stack_reaches_and_reports(tmp_path):
    s = run_sitl(load_scenario("single-target"), str(SHIPPED), out_dir=str(tmp_path / "sitl"),
                 json_out=str(tmp_path / "sitl.json"), show_progress=False, png=False,
                 controller_extra=["--nav", "stack"])
    assert s["targets_reached"] == s["targets_total"] == 1, s
    assert not s["collided"]
    ctrl = json.loads((tmp_path / "sitl" / "controller.json").read_text())
    nav = ctrl["navigation"]
    assert ctrl["route"] is None  # the stack, not the route planner
    assert nav is not None and nav["state"] in NavState.__members__
    assert sum(nav["ticks"].values()) > 0 and nav["transitions"]  # single-target's wall: it routes round
    frames = list(_tlog_frames(Path(s["tlog"])))
    states = [m.value for m in frames if m.get_type() == "NAMED_VALUE_INT" and m.name == "NAV_STATE"]
    # each transition of the --json went out once as STATUSTEXT, in order
    lines = [m.text for m in frames if m.get_type() == "STATUSTEXT" and m.text.startswith("nav ")]
    assert lines == [f"nav {t['to']}: {t['reason']}"[:50] for t in nav["transitions"]]
    # one with each command: about as many as the ticks the behaviour stepped, each a NavState
    assert len(states) >= sum(nav["ticks"].values())
    assert set(states) <= {int(x) for x in NavState}
    assert NavState[nav["state"]] == states[-1]
