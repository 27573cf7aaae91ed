"""MAVProxy, the ground station most ArduSub users script, connected to the controller's --gcs
output: it shows the controller's STATUSTEXT (issue 24, defect 7: as system 255, the ground
stations' own id, the controller was hidden; as component 191 of the vehicle's system it is shown).

MAVProxy 1.8 follows one (system, component) once it has seen the autopilot's HEARTBEAT, unless
it is given the system to watch (`--target-system 1`): then it prints the STATUSTEXT of every
component of that system, the controller's too (controller/README.md, section 7)."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time

import pytest

from mapless.mavlink import link
from mapless.mavlink.sitl import run_sitl

sys.path.insert(0, os.path.dirname(__file__))
from test_controller_support import save, steer_model  # noqa: E402
from test_sitl import _scenario  # noqa: E402

MAVPROXY = shutil.which("mavproxy.py", path=os.path.dirname(sys.executable)) or shutil.which("mavproxy.py")
pytestmark = pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy is not installed (the dev extra has it)")


def start_mavproxy(tmp_path, port: int):
    """MAVProxy listening on UDP `port` as a user starts it, headless; returns (process, state dir)."""
    state = tmp_path / "mavproxy"
    state.mkdir()
    mp = subprocess.Popen([sys.executable, MAVPROXY, f"--master=udpin:127.0.0.1:{port}", "--target-system=1", "--daemon",
                           "--non-interactive", f"--state-basedir={state}", f"--logfile={state / 'mav.tlog'}"],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=state)
    end = time.monotonic() + 60
    while not (state / "mav.tlog").exists() and time.monotonic() < end:  # up and listening
        time.sleep(0.1)
    time.sleep(0.5)
    return mp, state


def stop_mavproxy(mp) -> str:
    mp.terminate()
    try:
        text, _ = mp.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        mp.kill()
        text, _ = mp.communicate()
    return text


def test_mavproxy_shows_the_controllers_statustext(tmp_path):
    steer = save(steer_model(), tmp_path / "steer.onnx")
    port = link.free_udp_port()
    mp, state = start_mavproxy(tmp_path, port)
    try:
        scn = _scenario(tmp_path, [[90.0, 130.0], [110.0, 150.0]])
        s = run_sitl(scn, steer, out_dir=str(tmp_path / "out"), gcs=f"udpout:127.0.0.1:{port}", show_progress=False,
                     png=False)
        assert s["targets_reached"] == 2
        time.sleep(1.0)
    finally:
        text = stop_mavproxy(mp)
    assert "Detected vehicle 1:1" in text, text[-2000:]
    # the controller's own STATUSTEXTs (component 191 of the vehicle's system), printed by MAVProxy
    for said in ("armed; flying 2 targets", "target 1/2 reached", "mission complete: 2/2 targets"):
        assert said in text, (said, text[-3000:])
    # and its NAMED_VALUE_FLOATs are in MAVProxy's log, from 1:191
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(state / "mav.tlog"))
    sources = set()
    while True:
        msg = m.recv_match(type="NAMED_VALUE_FLOAT")
        if msg is None:
            break
        sources.add((msg.get_srcSystem(), msg.get_srcComponent()))
    assert (1, 191) in sources


def test_mavproxy_hides_a_controller_at_the_ground_stations_id(tmp_path):
    """The same run with the old ids (--sysid 255, the vehicle's SYSID_MYGCS 255): MAVProxy records the
    controller's STATUSTEXT but does not show it: what the issue reported."""
    steer = save(steer_model(), tmp_path / "steer.onnx")
    port = link.free_udp_port()
    mp, _ = start_mavproxy(tmp_path, port)
    try:
        scn = _scenario(tmp_path, [[90.0, 130.0]])
        s = run_sitl(scn, steer, out_dir=str(tmp_path / "out"), gcs=f"udpout:127.0.0.1:{port}", show_progress=False,
                     png=False, controller_extra=["--sysid", "255"], server_extra=["--gcs-sysid", "255"])
        assert s["targets_reached"] == 1
        time.sleep(1.0)
    finally:
        text = stop_mavproxy(mp)
    assert "AP: reached waypoint 1/1" in text  # the vehicle's own are shown
    assert "armed; flying" not in text and "mission complete" not in text
