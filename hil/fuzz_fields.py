"""Fuzz the values, not the framing: valid-checksum frames with NaN, infinities and type extremes
in every field of every message an endpoint handles, then check that it still answers.

`hil/fuzz.py` fuzzes the parsers with broken frames; this one sends well-formed frames whose
*values* are hostile, the way a ground station's bug (or a forwarding controller) would. For each
message type, for each field, for each special value of the field's type:

* floats: NaN, +inf, -inf, +-3.4e38 (float32's extremes), -0.0;
* integers: the type's minimum and maximum, 0;
* char arrays: empty, 0xFF bytes;

the frame is the type's baseline (a message the endpoint would act on: addressed to it, a known
command, inside a mission upload) with that one field replaced. Commands are fuzzed per command
id the endpoint handles (`mavlink.validate.COMMANDS`, param by param), mission items inside a
MISSION_COUNT transaction. After each field's cases a probe checks that the endpoint is alive
(`probe="command"`: MAV_CMD_REQUEST_MESSAGE answered by a COMMAND_ACK; `probe="heartbeat"`: a
HEARTBEAT from it). The endpoint is any pymavlink URL, so the same run points at the
plant-server or at the controller:

    python -m mapless.hil.fuzz_fields --connect udpin:127.0.0.1:14551 --target 1:1 --source 255:190

An endpoint that acts on a zero field (a controller flying a mission: an ARM_DISARM with param1 0
disarms the vehicle it flies) takes `bases`, per message type, of fields set so that the frame is
harmless unless the spoilt field makes it otherwise, `values` that leave out the genuine ones
among the specials (a zero), and `probe_target` when the probe goes to another component than
the frames (the vehicle behind a controller that forwards to it).
"""
from __future__ import annotations

import argparse
import logging
import math
import os
import time
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")

logger = logging.getLogger(__name__)

FLOAT_SPECIALS = (math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, -0.0)
INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
              "int32_t": (-2 ** 31, 2 ** 31 - 1), "uint32_t": (0, 2 ** 32 - 1), "int64_t": (-2 ** 63, 2 ** 63 - 1),
              "uint64_t": (0, 2 ** 64 - 1)}


def specials(ftype: str, length: int):
    """The hostile values of one field (a list per value for an array field)."""
    if ftype == "char":
        return [b"", b"\xff" * max(length, 1)]
    vals = FLOAT_SPECIALS if ftype in ("float", "double") else (*INT_RANGES.get(ftype, (0, 255)), 0)
    return [[v] * length for v in vals] if length else list(vals)


@dataclass
class FieldFuzzResult:
    frames: int = 0
    probes: int = 0
    dead: list = field(default_factory=list)  # (message, field, value) after which the probe failed
    by_type: dict = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.dead and self.probes > 0

    def as_dict(self) -> dict:
        return {"frames": self.frames, "probes": self.probes, "dead": [list(map(repr, d)) for d in self.dead],
                "by_type": self.by_type, "seconds": self.seconds, "ok": self.ok}


def _dialect():
    from pymavlink.dialects.v20 import ardupilotmega

    return ardupilotmega


def baseline(name: str, target: tuple[int, int], command: int | None = None, bases: dict | None = None):
    """A message of type `name` the endpoint would act on, every field zero but the addressing;
    `bases[(name, command)]` or `bases[name]` (field -> value) set over it."""
    m = _dialect()
    cls = getattr(m, f"MAVLink_{name.lower()}_message")
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    vals = []
    for fname, t in zip(cls.fieldnames, cls.fieldtypes):
        n = lengths[fname]
        v = b"" if t == "char" else ([0] * n if n else 0)
        if fname in ("target_system", "target"):
            v = target[0]
        elif fname == "target_component":
            v = target[1]
        vals.append(v)
    msg = cls(*vals)
    if command is not None:
        msg.command = command
    if name == "MANUAL_CONTROL":
        msg.z = 500
    if name in ("MISSION_ITEM_INT", "MISSION_ITEM"):
        msg.seq, msg.command, msg.frame, msg.autocontinue = 1, m.MAV_CMD_NAV_WAYPOINT, m.MAV_FRAME_LOCAL_NED, 1
    if name == "PARAM_SET":
        msg.param_id, msg.param_value = b"FS_PILOT_TIMEOUT", 1.5
    if name == "MISSION_COUNT":
        msg.count = 2
    for fname, v in ((bases or {}).get((name, command)) or (bases or {}).get(name) or {}).items():
        n = lengths[fname]
        setattr(msg, fname, [v] * n if n and not isinstance(v, (list, bytes)) else v)
    return msg


def cases(types, target, commands=None, bases=None, values=specials):
    """(preamble messages, the message, field name, value) for every case: each field of each type
    (each command id of `commands` for COMMAND_LONG/INT, by default every handled one and one
    unknown) set to each of `values(ftype, length)`, by default `specials`."""
    from mapless.mavlink.validate import COMMANDS

    m = _dialect()
    for name in types:
        if name in ("COMMAND_LONG", "COMMAND_INT"):
            ids = sorted(COMMANDS) + [31337] if commands is None else list(commands)
        else:
            ids = [None]
        for command in ids:
            base = baseline(name, target, command, bases)
            cls = type(base)
            lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
            for fname, t in zip(cls.fieldnames, cls.fieldtypes):
                if command is not None and fname == "command":
                    continue  # the command id is what this loop varies
                for v in values(t, lengths[fname]):
                    msg = baseline(name, target, command, bases)
                    setattr(msg, fname, v)
                    pre = []
                    if name in ("MISSION_ITEM_INT", "MISSION_ITEM") and base.current != 2:  # 2: a guided waypoint, no upload
                        home = baseline("MISSION_ITEM_INT", target)
                        home.seq = 0
                        pre = [m.MAVLink_mission_count_message(target[0], target[1], 2, 0), home]
                    yield pre, msg, fname, v


def fuzz_fields(url: str, target: tuple[int, int] = (1, 1), source: tuple[int, int] = (255, 190), types=None,
                probe: str = "command", probe_timeout: float = 2.0, wait_first: float = 10.0, commands=None,
                bases: dict | None = None, probe_target: tuple[int, int] | None = None,
                values=specials) -> FieldFuzzResult:
    """Send every case (`cases`) to the endpoint at `url` (a pymavlink URL) and probe it after each
    field (at `probe_target`, by default `target`)."""
    from mapless.mavlink import link
    from mapless.mavlink.validate import HANDLED

    m = _dialect()
    types = tuple(types or HANDLED)
    probe_target = probe_target or target
    conn = link.connect(url, source[0], source[1])
    res = FieldFuzzResult()
    t0 = time.perf_counter()

    def drain():
        link.recv_messages(conn)

    def alive() -> bool:
        res.probes += 1
        end = time.monotonic() + probe_timeout
        if probe == "command":
            conn.mav.command_long_send(probe_target[0], probe_target[1], m.MAV_CMD_REQUEST_MESSAGE, 0,
                                       m.MAVLINK_MSG_ID_HEARTBEAT, 0, 0, 0, 0, 0, 0)
        while time.monotonic() < end:
            link.wait_readable([conn], 0.05)
            for msg in link.recv_messages(conn):
                if msg.get_srcSystem() != probe_target[0] or msg.get_srcComponent() != probe_target[1]:
                    continue
                if probe == "command" and msg.get_type() == "COMMAND_ACK" and msg.command == m.MAV_CMD_REQUEST_MESSAGE:
                    return True
                if probe == "heartbeat" and msg.get_type() == "HEARTBEAT":
                    return True
        return False

    try:
        end = time.monotonic() + wait_first  # udpin: the endpoint's first message gives its address
        while time.monotonic() < end and not conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2):
            pass
        last = None
        for pre, msg, fname, v in cases(types, target, commands, bases, values):
            key = (msg.get_type(), getattr(msg, "command", None), fname)
            if last is not None and key != last:
                if not alive():
                    res.dead.append(last)
                    logger.error("no answer after %s", last)
                    break
            last = key
            for p in pre:
                conn.mav.send(p)
            conn.mav.send(msg)
            res.frames += 1
            res.by_type[msg.get_type()] = res.by_type.get(msg.get_type(), 0) + 1
            drain()
        else:
            if last is not None and not alive():
                res.dead.append(last)
    finally:
        res.seconds = time.perf_counter() - t0
        conn.close()
    return res


def main(argv=None) -> int:
    def ids(text):
        a, b = (int(x) for x in text.split(":"))
        return a, b

    ap = argparse.ArgumentParser(prog="python -m mapless.hil.fuzz_fields", description=__doc__.splitlines()[0])
    ap.add_argument("--connect", required=True, metavar="URL", help="where the endpoint is (a pymavlink URL)")
    ap.add_argument("--target", type=ids, default=(1, 1), metavar="SYS:COMP", help="the endpoint's ids (1:1)")
    ap.add_argument("--source", type=ids, default=(255, 190), metavar="SYS:COMP", help="ids to send as (255:190)")
    ap.add_argument("--probe", choices=("command", "heartbeat"), default="command")
    ap.add_argument("--types", help="comma-separated message types (default: every type the vehicle handles)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    r = fuzz_fields(args.connect, args.target, args.source, args.types.split(",") if args.types else None, args.probe)
    logger.info("fuzz-fields: %d frames, %d probes in %.1f s: %s", r.frames, r.probes, r.seconds,
                "OK" if r.ok else f"DEAD after {r.dead}")
    return 0 if r.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
