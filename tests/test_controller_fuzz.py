"""Field-level fuzzing of the controller's --gcs endpoint (issue 24: any field of any message may
hold NaN, +-inf or the extremes of its type), with the plant-server's fuzzer (hil/fuzz_fields.py):
every message the controller reads from a ground station, one field at a time set to each special
value of its type, valid checksums, into a controller flying a real plant-server; addressed to the
controller and to the vehicle through it. Neither may crash; each field's cases are followed by a
probe through the controller to the vehicle; the controller carries on flying (its loop at 2 Hz,
its status) and ends normally."""
from __future__ import annotations

import json
import os
import sys
import time

from mapless.hil.fuzz_fields import cases, fuzz_fields, specials
from mapless.mavlink import link
from mapless.mavlink.link import mavlink
from mapless.mavlink.sitl import controller_command, plant_server_command, start_process, stop_process

sys.path.insert(0, os.path.dirname(__file__))
from controller_support import save, steer_model  # noqa: E402
from test_sitl import _scenario, _wait_for_line  # noqa: E402

M = mavlink
# the messages the controller reads (controller/ground_station.py, the SYSID_MYGCS check), each
# with a base that is harmless when no field is spoilt (an ARM while armed, the mode we fly in,
# continue, a read), so that what happens is the spoilt field's doing
TYPES = ("COMMAND_LONG", "COMMAND_INT", "SET_MODE", "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT",
         "RC_CHANNELS_OVERRIDE", "MANUAL_CONTROL", "PARAM_SET", "PARAM_REQUEST_READ", "MISSION_ITEM_INT",
         "MISSION_ITEM", "MISSION_SET_CURRENT", "MISSION_REQUEST_INT")
COMMANDS = (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_DO_PAUSE_CONTINUE,
            M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_DO_REPOSITION)
BASES = {
    ("COMMAND_LONG", M.MAV_CMD_COMPONENT_ARM_DISARM): dict(param1=1.0),
    ("COMMAND_INT", M.MAV_CMD_COMPONENT_ARM_DISARM): dict(param1=1.0),
    ("COMMAND_LONG", M.MAV_CMD_DO_SET_MODE): dict(param1=1.0, param2=19.0),
    ("COMMAND_INT", M.MAV_CMD_DO_SET_MODE): dict(param1=1.0, param2=19.0),
    ("COMMAND_LONG", M.MAV_CMD_DO_PAUSE_CONTINUE): dict(param1=1.0),
    ("COMMAND_INT", M.MAV_CMD_DO_PAUSE_CONTINUE): dict(param1=1.0),
    ("COMMAND_LONG", M.MAV_CMD_REQUEST_MESSAGE): dict(param1=float(M.MAVLINK_MSG_ID_HOME_POSITION)),
    ("COMMAND_INT", M.MAV_CMD_REQUEST_MESSAGE): dict(param1=float(M.MAVLINK_MSG_ID_HOME_POSITION)),
    ("COMMAND_LONG", M.MAV_CMD_DO_REPOSITION): dict(param5=float("nan"), param6=float("nan")),
    ("COMMAND_INT", M.MAV_CMD_DO_REPOSITION): dict(frame=M.MAV_FRAME_GLOBAL_INT),
    "SET_MODE": dict(base_mode=M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode=19),
    "SET_POSITION_TARGET_LOCAL_NED": dict(coordinate_frame=M.MAV_FRAME_LOCAL_NED, type_mask=0x0FF8, x=90.0, y=300.0),
    "SET_POSITION_TARGET_GLOBAL_INT": dict(coordinate_frame=M.MAV_FRAME_GLOBAL_INT, type_mask=0x0FF8),
    "PARAM_REQUEST_READ": dict(param_id=b"SYSID_MYGCS", param_index=-1),
    "MISSION_ITEM_INT": dict(seq=0, current=2),  # a guided waypoint (MAVProxy's `guided`)
    "MISSION_ITEM": dict(seq=0, current=2),
    "MISSION_SET_CURRENT": dict(seq=1),
}


def hostile(ftype: str, length: int):
    """The fuzzer's special values less the genuine zeros: a float 0 or -0 is a value (an
    ARM_DISARM with param1 = 0 disarms, and the SITL ends), an integer gets its type's two ends."""
    vals = specials(ftype, length)
    if ftype in ("float", "double"):
        return [v for v in vals if (v[0] if length else v) != 0]
    return vals if ftype == "char" else vals[:2]


def test_the_cases_are_the_shared_fuzzers_with_harmless_bases():
    got = list(cases(TYPES, (1, 191), COMMANDS, BASES, hostile))
    assert {m.get_type() for _, m, _, _ in got} == set(TYPES)
    assert {m.command for _, m, _, _ in got if m.get_type() == "COMMAND_INT"} == set(COMMANDS)
    arm = [m for _, m, f, _ in got if m.get_type() == "COMMAND_LONG" and m.command == 400 and f != "param1"]
    assert arm and all(m.param1 == 1.0 for m in arm)  # an ARM while armed unless param1 is the spoilt field
    nan_lat = [m for _, m, f, v in got if m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT" and f == "lat_int"]
    assert {m.lat_int for m in nan_lat} == {-2 ** 31, 2 ** 31 - 1}
    zero = [m for _, m, f, _ in got if m.get_type() == "COMMAND_LONG" and m.command == 400 and f == "param1"]
    assert [str(m.param1) for m in zero] == ["nan", "inf", "-inf", "3.4e+38", "-3.4e+38"]  # never a disarm
    assert all(not pre for pre, m, _, _ in got if m.get_type().startswith("MISSION_ITEM"))  # guided: no upload


def test_the_controller_carries_on_under_field_level_fuzzing_of_its_gcs_link(tmp_path):
    policy = save(steer_model(surge=0.7), tmp_path / "steer.onnx")
    scn = _scenario(tmp_path, [[90.0, 300.0]])
    port, gcs_port = link.free_udp_port(), link.free_udp_port()
    out = tmp_path / "out"
    out.mkdir()
    ctrl = start_process(controller_command(f"udpin:127.0.0.1:{port}", policy, lockstep=False,
                                            json_out=str(out / "c.json"), gcs=f"udpout:127.0.0.1:{gcs_port}",
                                            extra=["--max-time", "25"]), out / "controller.log")
    srv = start_process(plant_server_command(scn, f"udpout:127.0.0.1:{port}", realtime=True,
                                             result_json=str(out / "p.json")), out / "plant.log")
    gcs = None
    try:
        assert _wait_for_line(out / "controller.log", "armed;", 30), (out / "controller.log").read_text()
        # to the controller, then to the vehicle through it; each field's cases probed at the vehicle
        # through the controller (its COMMAND_ACK comes back over the --gcs link)
        results = [fuzz_fields(f"udpin:127.0.0.1:{gcs_port}", target=target, source=(250, 190), types=TYPES,
                               commands=COMMANDS, bases=BASES, probe_target=(1, 1), values=hostile)
                   for target in ((1, 191), (1, 1))]
        for r in results:
            assert r.ok, (r.dead, (out / "controller.log").read_text()[-3000:])
            assert set(r.by_type) == set(TYPES)
        sent = sum(r.frames for r in results)
        gcs = link.connect(f"udpin:127.0.0.1:{gcs_port}", 250, 190)
        # still flying: its status keeps coming after the last frame, the loop at 2 Hz (the last 20 ticks)
        t_last = time.monotonic()
        rates = []
        while time.monotonic() < t_last + 4:
            m = gcs.recv_match(type="NAMED_VALUE_FLOAT", blocking=True, timeout=0.5)
            if m is not None and m.name == "loop_hz" and m.get_srcComponent() == 191:
                rates.append(m.value)
        assert len(rates) >= 2 and abs(rates[-1] - 2.0) < 0.3, rates
        ctrl.wait(60)
        srv.wait(20)
    finally:
        stop_process(ctrl)
        stop_process(srv)
        if gcs is not None:
            gcs.close()
    log = (out / "controller.log").read_text()
    assert sent > 500, sent
    assert "Traceback" not in log, log[-3000:]
    assert "Traceback" not in (out / "plant.log").read_text(), (out / "plant.log").read_text()[-3000:]
    assert ctrl.returncode == 0 and srv.returncode == 0, (ctrl.returncode, srv.returncode)
    c = json.loads((out / "c.json").read_text())
    assert c["stopped_by"] is None and c["mission_state"] != "aborted"  # ended by --max-time, not by a frame
    assert abs(c["loop_rate_hz"] - 2.0) < 0.1
