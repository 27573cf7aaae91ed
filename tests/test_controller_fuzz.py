"""Field-level fuzzing of the controller's --gcs endpoint (issue 24: any field of any message may
hold NaN, +-inf or the extremes of its type): every message the controller takes from a ground
station or forwards to the vehicle, one field at a time set to each special value, valid
checksums, into a controller flying a real plant-server. Neither may crash; the controller
carries on flying (its loop at 2 Hz, its status) and ends normally. The values are NaN, +-inf and
+-1e38 for floats and the two ends of each integer type (a zero float is a genuine value: an
ARM_DISARM with param1 = 0 is a disarm).

The values come from hil/fuzz.py (`_SPECIAL_FLOATS`, `_RANGES`), the frame-level fuzzer's own;
the field-by-field walk is here until the vehicle side's field fuzzer covers the controller."""
from __future__ import annotations

import json
import os
import sys
import time

from mapless.hil.fuzz import _RANGES, _SPECIAL_FLOATS
from mapless.mavlink import link
from mapless.mavlink.link import mavlink
from mapless.mavlink.sitl import controller_command, plant_server_command, start_process, stop_process

sys.path.insert(0, os.path.dirname(__file__))
from test_controller_support import save, steer_model  # noqa: E402
from test_sitl import _scenario, _wait_for_line  # noqa: E402

M = mavlink
# (message, base fields): a base that is harmless when no field is spoilt (an ARM while armed, the
# mode we fly in, continue, a read), so that what happens is the spoilt field's doing
BASES = [
    ("COMMAND_LONG", dict(command=M.MAV_CMD_COMPONENT_ARM_DISARM, param1=1.0)),
    ("COMMAND_LONG", dict(command=M.MAV_CMD_DO_SET_MODE, param1=1.0, param2=19.0)),
    ("COMMAND_LONG", dict(command=M.MAV_CMD_DO_PAUSE_CONTINUE, param1=1.0)),
    ("COMMAND_LONG", dict(command=M.MAV_CMD_REQUEST_MESSAGE, param1=float(M.MAVLINK_MSG_ID_HOME_POSITION))),
    ("COMMAND_LONG", dict(command=M.MAV_CMD_DO_REPOSITION, param5=float("nan"), param6=float("nan"))),
    ("COMMAND_INT", dict(command=M.MAV_CMD_DO_REPOSITION, frame=M.MAV_FRAME_GLOBAL_INT)),
    ("SET_MODE", dict(base_mode=M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode=19)),
    ("SET_POSITION_TARGET_LOCAL_NED", dict(coordinate_frame=M.MAV_FRAME_LOCAL_NED, type_mask=0x0FF8, x=90.0, y=300.0)),
    ("SET_POSITION_TARGET_GLOBAL_INT", dict(coordinate_frame=M.MAV_FRAME_GLOBAL_INT, type_mask=0x0FF8)),
    ("RC_CHANNELS_OVERRIDE", dict()),
    ("MANUAL_CONTROL", dict(z=500)),
    ("PARAM_SET", dict(param_id=b"FS_PILOT_TIMEOUT", param_value=1.5, param_type=M.MAV_PARAM_TYPE_REAL32)),
    ("PARAM_REQUEST_READ", dict(param_id=b"SYSID_MYGCS", param_index=-1)),
    ("MISSION_ITEM_INT", dict(seq=0, frame=M.MAV_FRAME_LOCAL_NED, command=M.MAV_CMD_NAV_WAYPOINT, current=2)),
    ("MISSION_ITEM", dict(seq=0, frame=M.MAV_FRAME_LOCAL_NED, command=M.MAV_CMD_NAV_WAYPOINT, current=2)),
    ("MISSION_SET_CURRENT", dict(seq=1)),
    ("MISSION_REQUEST_INT", dict(seq=0)),
]
# fields kept as they are: who it is for (a field walk of those is the frame fuzzer's), the
# command itself, and a name
KEEP = {"target_system", "target_component", "target", "command", "param_id", "mission_type"}


def spoilt_messages(target_component: int):
    """Every BASES message with one field at a time set to each special value of its type."""
    out = []
    for name, base in BASES:
        cls = getattr(M, f"MAVLink_{name.lower()}_message")
        for field, ftype in zip(cls.fieldnames, cls.fieldtypes):
            if field in KEEP or ftype == "char":
                continue
            if ftype in ("float", "double"):
                values = [x for x in _SPECIAL_FLOATS if not -1.0 < x < 1.0]  # NaN, +-inf, +-1e38: 0 is a value
            else:
                lo, hi = _RANGES.get(ftype, (0, 255))
                values = (lo, hi)
            for value in values:
                kw = {f: (base.get(f, 0) if t != "char" else base.get(f, b"")) for f, t in zip(cls.fieldnames, cls.fieldtypes)}
                for tf in ("target_system", "target"):
                    if tf in kw:
                        kw[tf] = 1
                if "target_component" in kw:
                    kw["target_component"] = target_component
                lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
                for f, t in zip(cls.fieldnames, cls.fieldtypes):
                    if lengths[f] and t != "char":
                        kw[f] = [kw[f] or (65535 if name == "RC_CHANNELS_OVERRIDE" else 0)] * lengths[f]
                v = [value] * lengths[field] if lengths[field] else value
                kw[field] = v
                out.append((name, field, value, cls(**kw)))
    return out


def test_the_controller_carries_on_under_field_level_fuzzing_of_its_gcs_link(tmp_path):
    policy = save(steer_model(surge=0.7), tmp_path / "steer.onnx")
    scn = _scenario(tmp_path, [[90.0, 300.0]])
    port, gcs_port = link.free_udp_port(), link.free_udp_port()
    gcs = link.connect(f"udpin:127.0.0.1:{gcs_port}", 250, 190)
    out = tmp_path / "out"
    out.mkdir()
    ctrl = start_process(controller_command(f"udpin:127.0.0.1:{port}", policy, lockstep=False,
                                            json_out=str(out / "c.json"), gcs=f"udpout:127.0.0.1:{gcs_port}",
                                            extra=["--max-time", "16"]), out / "controller.log")
    srv = start_process(plant_server_command(scn, f"udpout:127.0.0.1:{port}", realtime=True,
                                             result_json=str(out / "p.json")), out / "plant.log")
    sent = 0
    try:
        assert _wait_for_line(out / "controller.log", "armed;", 30), (out / "controller.log").read_text()
        assert gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=5) is not None  # udpin: learn the peer
        frames = spoilt_messages(191) + spoilt_messages(1)  # to the controller, and to the vehicle through it
        t_end = time.monotonic() + 6.0
        for i, (_, _, _, msg) in enumerate(frames):
            gcs.mav.send(msg)
            sent += 1
            if i % 20 == 19:
                time.sleep(0.02)  # a ground station's pace, not a flood (the flood is the frame fuzzer's)
            if time.monotonic() > t_end:
                break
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
        gcs.close()
    log = (out / "controller.log").read_text()
    assert sent > 500, sent
    assert "Traceback" not in log, log[-3000:]
    assert "Traceback" not in (out / "plant.log").read_text(), (out / "plant.log").read_text()[-3000:]
    assert ctrl.returncode == 0 and srv.returncode == 0, (ctrl.returncode, srv.returncode)
    c = json.loads((out / "c.json").read_text())
    assert c["stopped_by"] is None and c["mission_state"] != "aborted"  # ended by --max-time, not by a frame
    assert abs(c["loop_rate_hz"] - 2.0) < 0.1
