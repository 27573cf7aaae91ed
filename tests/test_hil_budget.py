"""The telemetry budget: sizes from pymavlink, and the plant's telemetry fits 57600 baud."""
import os

import pytest

os.environ.setdefault("MAVLINK20", "1")

from mapless.hil.budget import budget, format_budget, frame_size  # noqa: E402


def test_frame_sizes_are_what_pymavlink_packs():
    from pymavlink.dialects.v20 import ardupilotmega as m

    mav = m.MAVLink(None, 1, 1)
    def full(name):  # every field non-zero in every byte, so MAVLink 2 truncates nothing
        cls = getattr(m, f"MAVLink_{name.lower()}_message")
        vals = []
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # array_lengths is in wire order
        for fname, t in zip(cls.fieldnames, cls.fieldtypes):
            n = lengths[fname]
            v = {"float": 1.5, "double": 1.5, "char": b"x"}.get(t, 0x0101 if "16" in t else 0x01010101 if "32" in t
                                                              else 0x0101010101010101 if "64" in t else 1)
            vals.append([v] * n if n else v)
        return cls(*vals)

    names = ["DISTANCE_SENSOR", "ATTITUDE", "HEARTBEAT", "MANUAL_CONTROL", "GLOBAL_POSITION_INT", "SYS_STATUS"]
    full = {n: full(n) for n in names}
    for name, msg in full.items():
        assert len(msg.pack(mav)) == frame_size(name), name
    assert frame_size("DISTANCE_SENSOR") == 51
    assert frame_size("DISTANCE_SENSOR", signed=True) == 64


def test_plant_telemetry_fits_57600_with_margin():
    b = budget(57600)
    assert b["capacity_bytes_per_s"] == 5760
    assert b["fits"] and b["downlink_margin"] > 2.0
    assert b["required_margin"] > 3.0  # ten sonars and navigation at 2 Hz
    assert b["burst_ms"] < 250  # a whole telemetry frame leaves well inside a control period
    names = [r["message"] for r in b["downlink"]]
    assert names.count("DISTANCE_SENSOR") == 1 and b["downlink"][0]["count"] == 10
    signed = budget(57600, signed=True)
    assert signed["fits"] and signed["downlink_bytes_per_s"] > b["downlink_bytes_per_s"]
    assert not budget(9600)["fits"]
    text = format_budget(b)
    assert "5760 bytes/s" in text and "it fits" in text


def test_cli_budget_and_refusals(capsys, tmp_path):
    import json

    from mapless.cli import main

    out = tmp_path / "b.json"
    assert main(["hil", "--budget", "--baud", "57600", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "DISTANCE_SENSOR" in text and "it fits" in text
    assert json.loads(out.read_text())["baud"] == 57600
    assert main(["hil", "--budget", "--baud", "9600"]) == 1  # does not fit
    capsys.readouterr()
    assert main(["hil", "--impair", "loss=2"]) == 2
    assert "probability" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:  # refused while parsing (mapless/cli_types.py)
        main(["hil", "--baud", "0", "--budget"])
    assert stop.value.code == 2 and "--baud" in capsys.readouterr().err
    assert main(["hil", "--policy", str(tmp_path / "missing.onnx")]) == 2
    with pytest.raises(SystemExit) as stop:
        main(["hil", "--fuzz", "0"])
    assert stop.value.code == 2 and "--fuzz" in capsys.readouterr().err
