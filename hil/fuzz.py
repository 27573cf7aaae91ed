"""Fuzz both ends' MAVLink parsers: random and mutated frames, no crash, no hang, all counted.

Each end is opened exactly as the plant-server and the controller open theirs
(`mapless.mavlink.link.connect`, MAVLink 2, robust parsing; the vehicle optionally with signing
through `link.enable_signing`) and read with the same call they use (`link.recv_messages`).
The bytes arrive over the real transport: UDP datagrams on loopback, or a pseudo-terminal pair
(the serial path, where pymavlink's `recv_msg` and its per-message bookkeeping run).

One case = one frame, bad or good, then "sentinel" HEARTBEATs (valid, signed where the end
checks signatures, numbered) until the sentinel numbered for this case comes through. What the
parser reported between the case and its sentinel belongs to the case:

* a bad frame must be counted: at least one receive error (pymavlink's BAD_DATA and
  `total_receive_errors`; a rejected signature is one too) or an UNKNOWN message (an id the
  dialect does not know, which pymavlink cannot check and both ends ignore). A bad frame that
  came out as a valid message is "uncounted" and fails the run.
* a good frame (a well-formed message of a random type with random field values) must come out
  as that message, with no error.
* the parser must find the sentinel again within 64 sentinels ("desync" otherwise) and each case
  must finish within `case_timeout` seconds ("hang", enforced with an interval timer).
* any exception out of the receive call is a crash.

Mutations: bit flips anywhere, truncation, a wrong length byte, wrong CRC, garbage incompat
flags, an unknown message id, trailing junk, pure garbage, MAVLink 1 frames mutated, a header
without a body; on the signing end also unsigned frames, wrong keys, replays and forged
signature timestamps.
"""
from __future__ import annotations

import os
import random
import select
import signal
import socket
import struct
import time
from collections import Counter
from contextlib import contextmanager
from dataclasses import dataclass, field

from mapless.hil.fuzz_fields import FLOAT_SPECIALS, INT_RANGES

os.environ.setdefault("MAVLINK20", "1")

VEHICLE_TYPES = ("HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "DISTANCE_SENSOR",
                 "SYS_STATUS", "SYSTEM_TIME", "MISSION_CURRENT", "GPS_GLOBAL_ORIGIN", "HOME_POSITION", "STATUSTEXT",
                 "COMMAND_ACK", "MISSION_ITEM_REACHED", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ACK")
CONTROLLER_TYPES = ("MANUAL_CONTROL", "HEARTBEAT", "COMMAND_LONG", "MISSION_COUNT", "MISSION_ITEM_INT",
                    "MISSION_REQUEST_INT", "MISSION_REQUEST_LIST", "MISSION_ACK", "NAMED_VALUE_INT", "SET_MODE",
                    "STATUSTEXT", "MISSION_SET_CURRENT", "MISSION_CLEAR_ALL")
BAD_KINDS = ("bitflip", "truncate", "length", "crc", "incompat", "unknown_id", "trailing_junk", "garbage", "v1_bitflip",
             "header_only", "zero_payload")
SIGNED_BAD_KINDS = ("unsigned", "wrong_key", "bad_signature", "replay", "forged_timestamp")
SENTINEL_MAX = 64


@dataclass
class EndResult:
    end: str
    transport: str
    signed: bool
    cases: int = 0
    bad: int = 0
    good: int = 0
    counted: int = 0
    errors: int = 0  # pymavlink receive errors over the run (the ends' own counter)
    unknown: int = 0
    good_ok: int = 0
    valid_by_chance: int = 0
    uncounted: list = field(default_factory=list)  # (case, kind)
    good_failed: list = field(default_factory=list)
    crashes: list = field(default_factory=list)  # (case, kind, repr)
    hangs: list = field(default_factory=list)
    desyncs: list = field(default_factory=list)
    signing_rejected: int = 0
    by_kind: Counter = field(default_factory=Counter)
    seconds: float = 0.0
    max_case_ms: float = 0.0
    notes: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not (self.uncounted or self.good_failed or self.crashes or self.hangs or self.desyncs)

    def as_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ("end", "transport", "signed", "cases", "bad", "good", "counted", "errors",
                                           "unknown", "good_ok", "valid_by_chance", "signing_rejected", "seconds", "max_case_ms")}
        d.update(uncounted=len(self.uncounted), good_failed=len(self.good_failed), crashes=len(self.crashes),
                 hangs=len(self.hangs), desyncs=len(self.desyncs), ok=self.ok, by_kind=dict(self.by_kind),
                 examples={"uncounted": self.uncounted[:5], "good_failed": self.good_failed[:5],
                           "crashes": self.crashes[:5], "hangs": self.hangs[:5], "desyncs": self.desyncs[:5]},
                 notes=self.notes)
        return d


class _Hang(Exception):
    pass


@contextmanager
def _deadline(seconds: float):
    """Raise _Hang in the main thread after `seconds` (SIGALRM interval timer)."""
    use = hasattr(signal, "setitimer") and _main_thread()
    if not use:
        yield
        return

    def on_alarm(signum, frame):
        raise _Hang()

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


# -- frames -------------------------------------------------------------------------------------
def _dialect():
    from pymavlink.dialects.v20 import ardupilotmega

    return ardupilotmega


# the field fuzzer's special values (hil/fuzz_fields.py), and a zero and a denormal-sized float
_SPECIAL_FLOATS = FLOAT_SPECIALS + (0.0, 1e-38)


def random_message(rng: random.Random, name: str):
    """A message of type `name` with random field values (NaN, infinities and extremes included)."""
    cls = getattr(_dialect(), f"MAVLink_{name.lower()}_message")
    vals = []
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # array_lengths is in wire order
    for fname, t in zip(cls.fieldnames, cls.fieldtypes):
        n = lengths[fname]

        def one():
            if t in ("float", "double"):
                return rng.choice(_SPECIAL_FLOATS) if rng.random() < 0.2 else rng.uniform(-1e4, 1e4)
            lo, hi = INT_RANGES.get(t, (0, 255))
            return rng.choice((lo, hi, 0)) if rng.random() < 0.2 else rng.randint(lo, hi)

        if t == "char":
            vals.append(bytes(rng.randrange(1, 256) for _ in range(rng.randrange(0, n + 1))))
        elif n:
            vals.append([one() for _ in range(n)])
        else:
            vals.append(one())
    return cls(*vals)


class Sender:
    """Packs frames as the other end would (its system/component ids, MAVLink 2, signed or not)."""

    def __init__(self, sysid: int, compid: int, key: bytes | None = None, link_id: int = 0):
        m = _dialect()
        self.mav = m.MAVLink(None, sysid, compid)
        self.key = key
        if key:
            s = self.mav.signing
            s.secret_key = key
            s.sign_outgoing = True
            s.link_id = link_id
            s.timestamp = int((time.time() - 1420070400) * 100000)  # 10 us units since 2015, as pymavlink

    def pack(self, msg, force_v1: bool = False) -> bytes:
        buf = bytes(msg.pack(self.mav, force_mavlink1=force_v1))
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf


def _crc(buf: bytes, crc_extra: int) -> int:
    from pymavlink.generator.mavcrc import x25crc

    c = x25crc(buf)
    c.accumulate(bytes([crc_extra]))
    return c.crc


class Mutator:
    def __init__(self, rng: random.Random, types, sender: Sender, wrong: Sender | None = None,
                 unsigned: Sender | None = None, good_sender: Sender | None = None):
        self.rng = rng
        self.types = types
        self.sender = sender
        self.wrong = wrong  # same ids, another key
        self.unsigned = unsigned  # same ids, no signing
        self.good_sender = good_sender or sender
        m = _dialect()
        self.known_ids = set(m.mavlink_map)
        self.accepted_before: list[bytes] = []  # for replays

    def good(self) -> tuple[bytes, str]:
        name = self.rng.choice(self.types)
        buf = self.good_sender.pack(random_message(self.rng, name))
        if len(self.accepted_before) < 64:
            self.accepted_before.append(buf)
        else:
            self.accepted_before[self.rng.randrange(64)] = buf
        return buf, name

    def _valid(self, force_v1=False, sender=None) -> bytearray:
        name = self.rng.choice(self.types)
        return bytearray((sender or self.sender).pack(random_message(self.rng, name), force_v1=force_v1))

    def bad(self, kind: str) -> bytes:
        rng = self.rng
        if kind == "bitflip":
            b = self._valid()
            covered = 8 * (len(b) - (13 if b[2] & 1 else 0))  # a signature is not under the CRC
            for bit in rng.sample(range(covered), rng.randint(1, 3)):  # distinct bits: a real change
                b[bit // 8] ^= 1 << (bit % 8)
            return bytes(b)
        if kind == "truncate":
            b = self._valid()
            return bytes(b[:rng.randrange(1, len(b))])
        if kind == "length":
            b = self._valid()
            b[1] = (b[1] + rng.randrange(1, 256)) % 256
            return bytes(b)
        if kind == "crc":
            b = self._valid()
            j = len(b) - (15 if b[2] & 1 else 2)
            old = b[j:j + 2]
            while b[j:j + 2] == old:
                b[j:j + 2] = bytes([rng.randrange(256), rng.randrange(256)])
            return bytes(b)
        if kind == "incompat":
            b = self._valid()
            b[2] = rng.randrange(2, 256) | (b[2] & 1)  # a flag this parser does not know
            return bytes(b)
        if kind == "unknown_id":
            b = self._valid()
            while True:
                mid = rng.randrange(1, 1 << 24)
                if mid not in self.known_ids:
                    break
            b[7:10] = bytes([mid & 0xFF, (mid >> 8) & 0xFF, mid >> 16])
            return bytes(b)
        if kind == "trailing_junk":
            b = self._valid()
            junk = bytes(rng.choice([x for x in range(256) if x not in (0xFD, 0xFE)]) for _ in range(rng.randint(1, 40)))
            return bytes(b) + junk
        if kind == "garbage":
            first = rng.choice([x for x in range(256) if x not in (0xFD, 0xFE)])
            return bytes([first]) + bytes(rng.randrange(256) for _ in range(rng.randint(0, 300)))
        if kind == "v1_bitflip":
            b = self._valid(force_v1=True)
            i = rng.randrange(1, len(b))
            b[i] ^= 1 << rng.randrange(8)
            return bytes(b)
        if kind == "header_only":
            return bytes([0xFD]) + bytes(rng.randrange(256) for _ in range(9))
        if kind == "zero_payload":
            b = self._valid()
            hdr = bytearray(b[:10])
            hdr[1] = 0
            hdr[2] &= 0xFE
            cls = _dialect().mavlink_map.get(hdr[7] | (hdr[8] << 8) | (hdr[9] << 16))
            good_crc = _crc(bytes(hdr[1:]), cls.crc_extra) if cls is not None else None
            crc = rng.randrange(65536)
            while crc == good_crc:  # all-zero fields with the right CRC would be a valid message
                crc = rng.randrange(65536)
            return bytes(hdr) + struct.pack("<H", crc)
        # signing-end kinds
        if kind == "unsigned":
            return bytes(self._valid(sender=self.unsigned))
        if kind == "wrong_key":
            return bytes(self._valid(sender=self.wrong))
        if kind == "bad_signature":
            b = self._valid()
            k = len(b) - rng.randrange(1, 7)  # one of the 6 signature bytes
            b[k] ^= 1 << rng.randrange(8)
            return bytes(b)
        if kind == "replay":
            if self.accepted_before:
                return rng.choice(self.accepted_before)
            return bytes(self._valid(sender=self.unsigned))
        if kind == "forged_timestamp":
            # a frame that claims the sentinel's stream with a timestamp far in the future and a
            # signature that cannot be right (no key): it must be rejected, and must not lock the
            # stream out (pymavlink stores the timestamp before checking the signature)
            b = self._valid()
            ts = struct.unpack("<Q", bytes(b[-12:-6]) + b"\x00\x00")[0]
            ts = min(ts + rng.randrange(1, 1 << 40), (1 << 48) - 1)
            b[-12:-6] = struct.pack("<Q", ts)[:6]
            return bytes(b)
        raise ValueError(kind)


# -- the two transports --------------------------------------------------------------------------
class UdpFeed:
    """A real UDP end (`link.connect('udpin:127.0.0.1:PORT', ...)`) fed with datagrams."""

    transport = "udp"

    def __init__(self, sysid, compid):
        from mapless.mavlink import link

        port = link.free_udp_port()
        self.conn = link.connect(f"udpin:127.0.0.1:{port}", sysid, compid)
        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.addr = ("127.0.0.1", port)

    def send(self, data: bytes) -> None:
        self.tx.sendto(data, self.addr)

    def wait(self, timeout: float) -> None:
        pass  # loopback UDP is queued before sendto returns

    def unread(self) -> int:
        return 0  # each datagram is read whole by the receive call that follows its sendto

    def close(self):
        self.tx.close()
        self.conn.close()


class PtyFeed:
    """A real serial end on a pseudo-terminal (`link.connect('/dev/pts/N:57600', ...)`)."""

    transport = "serial"

    def __init__(self, sysid, compid):
        import tty

        from mapless.mavlink import link

        self.master, slave = os.openpty()
        tty.setraw(slave)
        self.slave = slave
        path = os.ttyname(slave)
        self.conn = link.connect(f"{path}:57600", sysid, compid)
        self.fd = self.conn.port.fileno()
        self.written = self.read = 0
        port_recv = self.conn.recv

        def counted_recv(n=None):  # the end's own read, only counted
            data = port_recv(n)
            self.read += len(data)
            return data

        self.conn.recv = counted_recv

    def send(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.write(self.master, view)
            self.written += n
            view = view[n:]

    def wait(self, timeout: float) -> None:
        select.select([self.fd], [], [], timeout)

    def unread(self) -> int:
        """Bytes written to the line that the end has not read yet."""
        return self.written - self.read

    def close(self):
        self.conn.close()
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


# -- one end ---------------------------------------------------------------------------------------
def fuzz_end(end: str, n: int, seed: int = 0, transport: str = "udp", signed: bool = False,
             good_fraction: float = 0.15, case_timeout: float = 2.0) -> EndResult:
    """Feed `n` cases into one end ('vehicle' or 'controller') and account for each."""
    from mapless.mavlink import link

    rng = random.Random(f"{seed}:{end}:{transport}:{signed}")
    if end == "vehicle":
        my_ids, peer_ids, types = (link.VEHICLE_SYSID, link.VEHICLE_COMPID), (link.CONTROLLER_SYSID,
                                                                             link.CONTROLLER_COMPID), CONTROLLER_TYPES
    elif end == "controller":
        my_ids, peer_ids, types = (link.CONTROLLER_SYSID, link.CONTROLLER_COMPID), (link.VEHICLE_SYSID,
                                                                                   link.VEHICLE_COMPID), VEHICLE_TYPES
    else:
        raise ValueError(end)
    key = bytes(rng.randrange(256) for _ in range(32)) if signed else None
    feed = (UdpFeed if transport == "udp" else PtyFeed)(*my_ids)
    stats = link.enable_signing(feed.conn, key) if signed else None
    sender = Sender(*peer_ids, key=key, link_id=1)
    sentinel_sender = Sender(*peer_ids, key=key, link_id=2)  # its own signing stream
    good_sender = Sender(*peer_ids, key=key, link_id=3)  # and the good frames theirs
    wrong = Sender(*peer_ids, key=bytes(32), link_id=1) if signed else None
    unsigned = Sender(*peer_ids) if signed else None
    mut = Mutator(rng, types, sender, wrong, unsigned, good_sender)
    kinds = BAD_KINDS + (SIGNED_BAD_KINDS if signed else ())
    m = _dialect()
    res = EndResult(end, feed.transport, signed)
    mav = feed.conn.mav
    sentinel_no = 0

    def sentinel(k):
        """A HEARTBEAT numbered k with no start marker after its first byte, so the parser can
        never take a false start inside a sentinel (the instrument must not cause desyncs)."""
        code, n = 0, k
        for i in range(4):  # k in base 250: no 0xFD/0xFE byte in custom_mode
            code |= (n % 250) << (8 * i)
            n //= 250
        for variant in range(1000):
            buf = sentinel_sender.pack(m.MAVLink_heartbeat_message(6, 8, variant % 200, code, 0, 3))
            if 0xFD not in buf[1:] and 0xFE not in buf[1:]:
                return buf
        return buf

    def sentinel_code(k):
        code, n = 0, k
        for i in range(4):
            code |= (n % 250) << (8 * i)
            n //= 250
        return code

    def receive(wait):
        feed.wait(wait)
        return link.recv_messages(feed.conn)

    t_start = time.perf_counter()
    errors0 = mav.total_receive_errors
    try:
        for case in range(n):
            good = rng.random() < good_fraction
            if good:
                data, name = mut.good()
                kind = "good"
            else:
                kind = rng.choice(kinds)
                data = mut.bad(kind)
                name = None
            res.cases += 1
            res.by_kind[kind] += 1
            e0 = mav.total_receive_errors
            t0 = time.perf_counter()
            got, unknown, found, crashed = [], 0, False, None
            sentinel_no += 1
            try:
                with _deadline(case_timeout):
                    feed.send(data)

                    def take(msgs):
                        nonlocal found, unknown
                        for msg in msgs:
                            t = msg.get_type()
                            if t == "BAD_DATA":
                                continue
                            if t == "HEARTBEAT" and msg.type == 6 and msg.autopilot == 8:
                                if msg.custom_mode == sentinel_code(sentinel_no):
                                    found = True  # an earlier, swallowed sentinel is ignored
                            elif msg.get_msgId() < 0 or t.startswith("UNKNOWN"):
                                unknown += 1
                            else:
                                got.append(msg)

                    for attempt in range(SENTINEL_MAX):
                        feed.send(sentinel(sentinel_no))
                        while True:  # everything the end has now (serial: until the line is quiet)
                            msgs = receive(0.005 if feed.transport == "serial" else 0.0)
                            take(msgs)
                            if found or not msgs or feed.transport == "udp":
                                break
                        if found:
                            break
                    # A desync is judged by bytes, not by time: the parser must have read every
                    # byte sent (the pty hands bytes over from a kernel worker, which a loaded
                    # machine can delay past any short wait) and still not found the sentinel.
                    while not found and feed.unread() > 0:
                        take(receive(0.05))
            except _Hang:
                res.hangs.append((case, kind))
            except Exception as exc:  # noqa: BLE001 - any exception out of the parser is a finding
                crashed = repr(exc)[:200]
                res.crashes.append((case, kind, crashed))
            dt = time.perf_counter() - t0
            res.max_case_ms = max(res.max_case_ms, dt * 1000.0)
            errs = mav.total_receive_errors - e0
            res.unknown += unknown
            if not found and not crashed and (case, kind) not in res.hangs:
                res.desyncs.append((case, kind, data.hex()[:200]))
                _reset_parser(feed.conn)
            if good:
                res.good += 1
                if any(g.get_type() == name for g in got) and errs == 0:
                    res.good_ok += 1
                else:
                    res.good_failed.append((case, name, errs, [g.get_type() for g in got]))
            else:
                res.bad += 1
                if errs > 0 or unknown > 0:
                    res.counted += 1
                elif _valid_frame(data):
                    res.valid_by_chance += 1  # the mutation made a valid frame (a 1 in 65536 CRC match)
                    res.counted += 1
                else:
                    res.uncounted.append((case, kind, data.hex()[:120], [g.get_type() for g in got]))
    finally:
        res.errors = mav.total_receive_errors - errors0
        res.seconds = time.perf_counter() - t_start
        if stats is not None:
            res.signing_rejected = stats.rejected
        feed.close()
    return res


def _valid_frame(data: bytes) -> bool:
    """Whether `data` is exactly one MAVLink frame a strict parser (no signing) accepts."""
    m = _dialect()
    p = m.MAVLink(None)
    try:
        msgs = p.parse_buffer(data) or []
    except Exception:  # noqa: BLE001
        return False
    return len(msgs) == 1 and msgs[0].get_type() != "BAD_DATA" and p.buf_len() == 0


def _reset_parser(conn) -> None:
    """After a desync (already recorded as a failure) start the next case from a clean parser."""
    from mapless.mavlink import link

    link.reset_parser(conn.mav)
    if getattr(conn.mav, "signing", None) is not None:
        conn.mav.signing.stream_timestamps = {}


def fuzz(n: int = 100_000, seed: int = 0, serial_fraction: float = 0.1, case_timeout: float = 2.0) -> dict:
    """`n` cases over both ends: controller (unsigned), vehicle (unsigned), vehicle with signing;
    a `serial_fraction` share of each over a pty (pymavlink's serial path), the rest over UDP."""
    plan = [("controller", False), ("vehicle", False), ("vehicle", True)]
    per = [n // len(plan) + (1 if i < n % len(plan) else 0) for i in range(len(plan))]
    results = []
    t0 = time.perf_counter()
    for (end, signed), k in zip(plan, per):
        k_serial = int(round(k * serial_fraction))
        if k - k_serial:
            results.append(fuzz_end(end, k - k_serial, seed, "udp", signed, case_timeout=case_timeout))
        if k_serial:
            results.append(fuzz_end(end, k_serial, seed, "serial", signed, case_timeout=case_timeout))
    total = time.perf_counter() - t0
    out = {
        "frames": sum(r.cases for r in results),
        "bad_frames": sum(r.bad for r in results),
        "good_frames": sum(r.good for r in results),
        "counted": sum(r.counted for r in results),
        "uncounted": sum(len(r.uncounted) for r in results),
        "crashes": sum(len(r.crashes) for r in results),
        "hangs": sum(len(r.hangs) for r in results),
        "desyncs": sum(len(r.desyncs) for r in results),
        "good_failed": sum(len(r.good_failed) for r in results),
        "receive_errors": sum(r.errors for r in results),
        "signing_rejected": sum(r.signing_rejected for r in results),
        "seconds": total,
        "frames_per_s": sum(r.cases for r in results) / total if total > 0 else None,
        "max_case_ms": max((r.max_case_ms for r in results), default=0.0),
        "ends": [r.as_dict() for r in results],
    }
    out["ok"] = all(r.ok for r in results)
    return out


def format_fuzz(r: dict) -> str:
    lines = [f"fuzz: {r['frames']} frames ({r['bad_frames']} bad, {r['good_frames']} good) in {r['seconds']:.1f} s "
             f"({r['frames_per_s']:.0f}/s), longest case {r['max_case_ms']:.1f} ms"]
    for e in r["ends"]:
        lines.append(f"  {e['end']:10s} {e['transport']:6s} {'signed' if e['signed'] else 'unsigned':8s} "
                     f"{e['cases']:6d} cases: bad {e['bad']} counted {e['counted']} (receive errors {e['errors']}, "
                     f"unknown ids {e['unknown']}{', signing rejected ' + str(e['signing_rejected']) if e['signed'] else ''})"
                     f", good {e['good_ok']}/{e['good']}; uncounted {e['uncounted']}, crashes {e['crashes']}, "
                     f"hangs {e['hangs']}, desyncs {e['desyncs']}")
    lines.append("fuzz: OK" if r["ok"] else "fuzz: FAILED")
    return "\n".join(lines)


def signing_lockout_check() -> dict:
    """Can one forged (or line-corrupted) signed frame lock a legitimate signed stream out?

    The MAVLink 2 CRC does not cover the signature block, so a flipped bit in its 48-bit
    timestamp passes the CRC. pymavlink's check_signature stores the stream's timestamp before
    it compares the signature; if that is so, the stream's next genuine frames are "old" and
    rejected until the sender's clock passes the forged time (years for a high bit).
    """
    from mapless.mavlink import link

    m = _dialect()
    key = bytes(range(32))
    feed = UdpFeed(link.VEHICLE_SYSID, link.VEHICLE_COMPID)
    link.enable_signing(feed.conn, key)
    sender = Sender(link.CONTROLLER_SYSID, link.CONTROLLER_COMPID, key=key, link_id=0)

    def manual(x):
        return sender.pack(m.MAVLink_manual_control_message(1, x, 0, 500, 0, 0))

    def accepted(buf):
        feed.send(buf)
        return [x for x in link.recv_messages(feed.conn) if x.get_type() == "MANUAL_CONTROL"]

    try:
        before = bool(accepted(manual(100)))
        forged = bytearray(manual(200))
        forged[-12 + 5] ^= 0x80  # the timestamp's top bit (bytes -12..-7), as line noise could flip it
        forged_accepted = bool(accepted(bytes(forged)))
        after = [bool(accepted(manual(300 + i))) for i in range(5)]
    finally:
        feed.close()
    return {"genuine_before": before, "forged_accepted": forged_accepted, "genuine_after": after,
            "locked_out": before and not forged_accepted and not any(after)}
