"""The telemetry budget of the link: does what the plant-server sends fit the baud rate?

Frame sizes come from pymavlink's message definitions (the ardupilotmega dialect, MAVLink 2):
a frame is 10 header bytes + the payload + 2 CRC bytes (+ 13 when signed). The payload is the
message's full wire size with its extension fields (`unpacker.size`); MAVLink 2 drops trailing
zero bytes of a payload, so real frames are often shorter: the budget counts the full size, the
worst case. A serial byte is 10 bits on the wire (8N1), so 57600 baud carries 5760 bytes/s.

The schedule is the plant-server's in real time (mavlink/plant_server.py, `--telemetry-period`
0.1 s): every plant step ATTITUDE, LOCAL_POSITION_NED and SYSTEM_TIME (the end of a frame);
every 0.5 s (2 Hz, the control period) ten DISTANCE_SENSOR and GLOBAL_POSITION_INT; once a
second HEARTBEAT, SYS_STATUS, MISSION_CURRENT, GPS_GLOBAL_ORIGIN, GPS_RAW_INT, BATTERY_STATUS,
VFR_HUD; HOME_POSITION every 10 s.
The controller sends MANUAL_CONTROL every tick (2 Hz) and HEARTBEAT once a second.

    mapless hil --budget [--baud 57600] [--signing] [--telemetry-period 0.1]
"""
from __future__ import annotations

import os
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")

HEADER_V2 = 10
CRC = 2
SIGNATURE = 13
BITS_PER_BYTE = 10

N_SONARS = 10


def _dialect():
    from pymavlink.dialects.v20 import ardupilotmega

    return ardupilotmega


def payload_size(name: str) -> int:
    """Bytes of the message's payload with every extension field (pymavlink's definition)."""
    cls = getattr(_dialect(), f"MAVLink_{name.lower()}_message")
    return int(cls.unpacker.size)


def frame_size(name: str, signed: bool = False) -> int:
    """Bytes of one MAVLink 2 frame of this message at its full (untruncated) size."""
    return HEADER_V2 + payload_size(name) + CRC + (SIGNATURE if signed else 0)


def msg_id(name: str) -> int:
    return int(getattr(_dialect(), f"MAVLink_{name.lower()}_message").id)


@dataclass(frozen=True)
class Stream:
    name: str  # message name
    count: int  # messages per send
    rate_hz: float  # sends per second
    why: str = ""


def vehicle_streams(telemetry_period: float = 0.1) -> list[Stream]:
    """What the plant-server sends in real time (the downlink)."""
    step_hz = 1.0 / telemetry_period
    sonar_hz = 1.0 / max(telemetry_period, round(0.5 / telemetry_period) * telemetry_period)
    return [
        Stream("DISTANCE_SENSOR", N_SONARS, sonar_hz, "one per sonar, 2 Hz"),
        Stream("GLOBAL_POSITION_INT", 1, sonar_hz, "2 Hz"),
        Stream("ATTITUDE", 1, step_hz, "every plant step"),
        Stream("LOCAL_POSITION_NED", 1, step_hz, "every plant step"),
        Stream("SYSTEM_TIME", 1, step_hz, "end of each frame"),
        Stream("HEARTBEAT", 1, 1.0, "1 Hz"),
        Stream("SYS_STATUS", 1, 1.0, "1 Hz"),
        Stream("MISSION_CURRENT", 1, 1.0, "1 Hz"),
        Stream("GPS_GLOBAL_ORIGIN", 1, 1.0, "1 Hz"),
        Stream("GPS_RAW_INT", 1, 1.0, "1 Hz"),
        Stream("BATTERY_STATUS", 1, 1.0, "1 Hz"),
        Stream("VFR_HUD", 1, 1.0, "1 Hz"),
        Stream("HOME_POSITION", 1, 0.1, "every 10 s"),
    ]


def controller_streams(rate_hz: float = 2.0) -> list[Stream]:
    """What the controller sends (the uplink)."""
    return [
        Stream("MANUAL_CONTROL", 1, rate_hz, "every tick"),
        Stream("HEARTBEAT", 1, 1.0, "1 Hz"),
    ]


def minimal_streams() -> list[Stream]:
    """The issue's requirement: ten DISTANCE_SENSOR and the navigation messages at 2 Hz."""
    return [Stream("DISTANCE_SENSOR", N_SONARS, 2.0), Stream("ATTITUDE", 1, 2.0), Stream("LOCAL_POSITION_NED", 1, 2.0),
            Stream("GLOBAL_POSITION_INT", 1, 2.0), Stream("HEARTBEAT", 1, 1.0), Stream("SYS_STATUS", 1, 1.0)]


def _rows(streams, signed):
    rows = []
    for s in streams:
        size = frame_size(s.name, signed)
        rows.append({"message": s.name, "id": msg_id(s.name), "payload_bytes": payload_size(s.name),
                     "frame_bytes": size, "count": s.count, "rate_hz": s.rate_hz,
                     "bytes_per_s": size * s.count * s.rate_hz, "why": s.why})
    return rows


def budget(baud: int = 57600, signed: bool = False, telemetry_period: float = 0.1, control_rate: float = 2.0) -> dict:
    """The link's capacity and what each direction uses, in bytes per second."""
    capacity = baud / BITS_PER_BYTE
    down = _rows(vehicle_streams(telemetry_period), signed)
    up = _rows(controller_streams(control_rate), signed)
    minimal = _rows(minimal_streams(), signed)
    d_bps = sum(r["bytes_per_s"] for r in down)
    u_bps = sum(r["bytes_per_s"] for r in up)
    m_bps = sum(r["bytes_per_s"] for r in minimal)
    # the largest frame: a sonar step that is also a 1 Hz and a 10 s step, sent back to back
    burst = sum(r["frame_bytes"] * r["count"] for r in down)
    return {
        "baud": baud,
        "bits_per_byte": BITS_PER_BYTE,
        "capacity_bytes_per_s": capacity,
        "signed": signed,
        "telemetry_period_s": telemetry_period,
        "downlink": down,
        "uplink": up,
        "downlink_bytes_per_s": d_bps,
        "uplink_bytes_per_s": u_bps,
        "downlink_utilisation": d_bps / capacity,
        "uplink_utilisation": u_bps / capacity,
        "downlink_margin": capacity / d_bps,
        "required_bytes_per_s": m_bps,
        "required_utilisation": m_bps / capacity,
        "required_margin": capacity / m_bps,
        "burst_bytes": burst,
        "burst_ms": burst / capacity * 1000.0,
        "fits": d_bps < capacity and u_bps < capacity,
        "min_baud": int(d_bps * BITS_PER_BYTE) + 1,
    }


def format_budget(b: dict) -> str:
    lines = [f"Telemetry budget at {b['baud']} baud ({b['bits_per_byte']} bits a byte: "
             f"{b['capacity_bytes_per_s']:.0f} bytes/s each way), MAVLink 2{' signed' if b['signed'] else ''}, "
             f"full frame sizes from pymavlink's definitions",
             "",
             f"{'downlink (vehicle -> controller)':34s} {'id':>4s} {'frame B':>8s} {'x':>3s} {'Hz':>6s} {'B/s':>8s}"]
    for r in b["downlink"]:
        lines.append(f"  {r['message']:32s} {r['id']:4d} {r['frame_bytes']:8d} {r['count']:3d} {r['rate_hz']:6.2f} "
                     f"{r['bytes_per_s']:8.1f}")
    lines.append(f"  {'total':32s} {'':4s} {'':8s} {'':3s} {'':6s} {b['downlink_bytes_per_s']:8.1f}"
                 f"  = {100 * b['downlink_utilisation']:.0f} % of the link, margin x{b['downlink_margin']:.2f}")
    lines.append(f"{'uplink (controller -> vehicle)':34s}")
    for r in b["uplink"]:
        lines.append(f"  {r['message']:32s} {r['id']:4d} {r['frame_bytes']:8d} {r['count']:3d} {r['rate_hz']:6.2f} "
                     f"{r['bytes_per_s']:8.1f}")
    lines.append(f"  {'total':32s} {'':4s} {'':8s} {'':3s} {'':6s} {b['uplink_bytes_per_s']:8.1f}"
                 f"  = {100 * b['uplink_utilisation']:.1f} % of the link")
    lines += ["",
              f"ten DISTANCE_SENSOR + ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT at 2 Hz, HEARTBEAT and "
              f"SYS_STATUS at 1 Hz: {b['required_bytes_per_s']:.0f} B/s = {100 * b['required_utilisation']:.0f} % "
              f"(margin x{b['required_margin']:.1f})",
              f"largest telemetry frame: {b['burst_bytes']} bytes, {b['burst_ms']:.0f} ms on the wire "
              f"(the sonar's transport delay at this baud rate)",
              f"the plant-server's telemetry needs at least {b['min_baud']} baud: "
              + ("it fits." if b["fits"] else "IT DOES NOT FIT: raise the baud rate or --telemetry-period.")]
    return "\n".join(lines)
