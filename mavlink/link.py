"""MAVLink link helpers shared by the vehicle side (plant-server) and the controller.

* connect(url, ...): any pymavlink URL (udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT,
  tcpin:HOST:PORT, a serial device /dev/ttyACM0 with `baud`, or DEVICE:BAUD / DEVICE,BAUD),
  MAVLink 2, explicit system and component ids.
* Signing: load_signing_key(FILE), enable_signing(conn, key): MAVLink 2 signing; unsigned or
  wrongly signed messages are rejected and counted (SigningStats).
* LocalOrigin: flat-earth conversion between the local NED frame and latitude/longitude.
* Tlog: a .tlog (8-byte big-endian microsecond timestamp + raw message) of a run.
* UdpRelay: a loopback UDP relay that can cut the link (tests, demos).
"""
from __future__ import annotations

import contextlib
import hashlib
import io
import logging
import math
import os
import re
import select
import socket
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported: MAVLink 2 (signing, extensions)
os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from mapless.errors import UserError  # noqa: E402

log = logging.getLogger(__name__)

# Ids used by default. ArduSub: the autopilot is 1:1 and obeys MANUAL_CONTROL only from
# SYSID_MYGCS, 255 out of the box (the ground station's id). The controller is a companion
# computer: the vehicle's own system id with component 191, so ground stations show its messages;
# a vehicle it drives has SYSID_MYGCS set to that system (the SITL and HIL launchers do so).
VEHICLE_SYSID = 1
VEHICLE_COMPID = mavlink.MAV_COMP_ID_AUTOPILOT1  # 1
GCS_SYSID = 255  # ArduSub's SYSID_MYGCS default
CONTROLLER_SYSID = VEHICLE_SYSID
CONTROLLER_COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191

# ArduSub flight modes (custom_mode in HEARTBEAT)
ARDUSUB_MODES = {"STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "CIRCLE": 7, "SURFACE": 9,
                 "POSHOLD": 16, "MANUAL": 19, "MOTOR_DETECT": 20, "SURFTRAK": 21}
MODE_NAMES = {v: k for k, v in ARDUSUB_MODES.items()}
# ArduSub's RC input (RCMAP defaults: channel 3 throttle, 4 yaw, 5 forward; 1100..1900 us around
# 1500); RC_CHANNELS_OVERRIDE chan1..8: 0 releases the channel, UINT16_MAX leaves it as it is
RC_THROTTLE, RC_YAW, RC_FORWARD = 3, 4, 5
PWM_NEUTRAL, PWM_HALF_RANGE = 1500, 400
RC_RELEASE, RC_IGNORE = 0, 65535


def rc_stick(pwm: int) -> float:
    """A PWM value as -1..1 around 1500."""
    return max(-1.0, min(1.0, (pwm - PWM_NEUTRAL) / PWM_HALF_RANGE))


_SERIAL_RE = re.compile(r"^(?:serial:)?(/dev/[^:,]+|COM\d+)(?:[:,](\d+))?$")


def parse_url(url: str, baud: int | None = None) -> tuple[str, int | None]:
    """(device, baud) for mavutil; raises UserError on an URL pymavlink cannot open."""
    url = url.strip()
    m = _SERIAL_RE.match(url)
    if m:
        return m.group(1), int(m.group(2)) if m.group(2) else (baud or 115200)
    if re.match(r"^(udpin|udpout|udp|udpbcast|tcp|tcpin|mcast):", url):
        parts = url.split(":")
        if parts[0] != "mcast" and (len(parts) != 3 or not parts[2].isdigit()):
            raise UserError(f"connection '{url}': expected KIND:HOST:PORT (e.g. udpin:0.0.0.0:14550)")
        return url, None
    raise UserError(f"connection '{url}': not a pymavlink URL (udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, "
                    "tcpin:HOST:PORT, /dev/ttyACM0:115200)")


def connect(url: str, source_system: int, source_component: int, baud: int | None = None):
    device, baud = parse_url(url, baud)
    kwargs = dict(source_system=source_system, source_component=source_component, autoreconnect=True)
    if baud:
        kwargs["baud"] = baud
    # pymavlink prints each refused TCP attempt ("... sleeping") to stdout: a refusal is the one
    # line below, and retries that ended in a connection go to the log
    retries = io.StringIO()
    try:
        with contextlib.redirect_stdout(retries):
            conn = mavutil.mavlink_connection(device, **kwargs)
    except (OSError, ValueError) as exc:
        raise UserError(f"connection '{url}': {exc}") from None
    for line in retries.getvalue().splitlines():
        log.info("connection '%s': %s", url, line)
    conn.mav.robust_parsing = True
    return conn


def fileno(conn) -> int | None:
    try:
        return conn.port.fileno()
    except Exception:
        try:
            return conn.fd
        except Exception:
            return None


def wait_readable(conns, timeout: float) -> None:
    """Sleep until one of the connections has data or `timeout` passes."""
    fds = [f for f in (fileno(c) for c in conns if c is not None) if f is not None]
    if timeout <= 0:
        return
    if not fds:
        time.sleep(timeout)
        return
    try:
        select.select(fds, [], [], timeout)
    except (OSError, ValueError):
        time.sleep(min(timeout, 0.01))


# -- signing ---------------------------------------------------------------------------------
def load_signing_key(path) -> bytes:
    """A 32-byte MAVLink 2 secret key from a file.

    64 hex digits are the key itself; anything else is a passphrase, hashed with SHA-256 as
    MAVProxy's `signing setup PASSPHRASE` does (so the same passphrase works there).
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise UserError(f"signing key {p}: {exc.strerror or exc}") from None
    text = raw.decode(errors="replace").strip()
    if not text:
        raise UserError(f"signing key {p}: the file is empty")
    if re.fullmatch(r"[0-9a-fA-F]{64}", text):
        return bytes.fromhex(text)
    return hashlib.sha256(text.encode()).digest()


@dataclass
class SigningStats:
    rejected: int = 0
    by_type: dict = field(default_factory=dict)

    def as_dict(self, conn=None) -> dict:
        d = {"rejected": self.rejected, "rejected_by_type": dict(self.by_type)}
        if conn is not None:
            s = conn.mav.signing
            d.update(good=s.goodsig_count, bad_signature=s.badsig_count)
        return d


def enable_signing(conn, key: bytes, link_id: int = 0) -> SigningStats:
    """Sign everything sent on `conn`; reject (and count) every unsigned or badly signed message."""
    stats = SigningStats()

    def _reject(mav, msg_id):
        cls = mavlink.mavlink_map.get(msg_id)
        name = cls.msgname if cls is not None else str(msg_id)
        stats.rejected += 1
        stats.by_type[name] = stats.by_type.get(name, 0) + 1
        return False

    conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=_reject, link_id=link_id)
    conn.mav.check_signature = _checked_signature(conn.mav)
    return stats


def _checked_signature(mav):
    """pymavlink's check_signature with the order fixed: the signature first, then the stream's
    timestamp. pymavlink stores a stream's timestamp before it compares the signature, so one
    forged or line-corrupted frame with a far-future timestamp (the CRC does not cover the
    signature block) made every later genuine frame "old" and locked the stream out."""

    def check_signature(msgbuf, src_system, src_component) -> bool:
        signing = mav.signing
        h = hashlib.sha256()
        h.update(signing.secret_key)
        h.update(msgbuf[:-6])
        if h.digest()[:6] != bytes(msgbuf[-6:]):
            return False
        tlow, thigh = mav.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        timestamp = tlow + (thigh << 32)
        stream_key = (msgbuf[-13], src_system, src_component)
        last = signing.stream_timestamps.get(stream_key)
        if last is not None:
            if timestamp <= last:
                return False  # a replay, or out of order
        elif timestamp + 6000 * 1000 < signing.timestamp:
            return False  # a new stream more than a minute behind our clock
        signing.stream_timestamps[stream_key] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        return True

    return check_signature


# -- geography ---------------------------------------------------------------------------------
EARTH_RADIUS_M = 6378137.0


@dataclass(frozen=True)
class LocalOrigin:
    """Latitude/longitude (deg) and altitude (m AMSL) of the local frame's (0, 0)."""

    lat: float = 47.3977420  # the ArduPilot SITL default site (CMAC-like), editable by --origin
    lon: float = 8.5455940
    alt: float = 0.0

    @classmethod
    def parse(cls, text: str) -> "LocalOrigin":
        try:
            vals = [float(x) for x in text.split(",")]
        except ValueError:
            vals = []
        if len(vals) not in (2, 3) or not (-90 <= vals[0] <= 90 and -180 <= vals[1] <= 180):
            raise UserError(f"--origin '{text}': expected LAT,LON[,ALT] in degrees (and metres)")
        return cls(*vals)

    def to_global(self, north: float, east: float) -> tuple[float, float]:
        lat = self.lat + math.degrees(north / EARTH_RADIUS_M)
        lon = self.lon + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(self.lat))))
        return lat, lon

    def to_local(self, lat: float, lon: float) -> tuple[float, float]:
        north = math.radians(lat - self.lat) * EARTH_RADIUS_M
        east = math.radians(lon - self.lon) * EARTH_RADIUS_M * math.cos(math.radians(self.lat))
        return north, east


GLOBAL_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                 mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                 mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
LOCAL_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED,)


def item_to_local(item, origin: LocalOrigin) -> tuple[float, float] | None:
    """(north, east) of a MISSION_ITEM_INT in a global or local NED frame, else None."""
    if item.frame in GLOBAL_FRAMES:
        return origin.to_local(item.x / 1e7, item.y / 1e7)
    if item.frame in LOCAL_FRAMES:
        return item.x / 1e4, item.y / 1e4
    return None


def waypoint_item(seq: int, north: float, east: float, radius: float, origin: LocalOrigin, target_system: int,
                  target_component: int, global_frame: bool = True, depth: float = 0.0):
    """A MAV_CMD_NAV_WAYPOINT MISSION_ITEM_INT at (north, east), acceptance radius in param2."""
    if global_frame:
        lat, lon = origin.to_global(north, east)
        x, y, frame = int(round(lat * 1e7)), int(round(lon * 1e7)), mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        z = -depth
    else:
        x, y, frame, z = int(round(north * 1e4)), int(round(east * 1e4)), mavlink.MAV_FRAME_LOCAL_NED, depth
    return mavlink.MAVLink_mission_item_int_message(target_system, target_component, seq, frame,
                                                    mavlink.MAV_CMD_NAV_WAYPOINT, 1 if seq == 0 else 0, 1,
                                                    0.0, float(radius), 0.0, float("nan"), x, y, float(z),
                                                    mavlink.MAV_MISSION_TYPE_MISSION)


# -- tlog ------------------------------------------------------------------------------------
class Tlog:
    """Every message of a run as MAVProxy/QGC write them: >Q microseconds then the raw bytes.

    `clock` gives the timestamp in seconds since the epoch; lockstep runs pass the start time
    plus simulated time, so a replay runs at the simulated pace.
    """

    def __init__(self, path, clock=time.time):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")
        self.clock = clock
        self.count = 0

    def write(self, msgbuf: bytes, t: float | None = None) -> None:
        if self._f is None:
            return
        usec = int((self.clock() if t is None else t) * 1e6) & ~3
        self._f.write(struct.pack(">Q", usec) + bytes(msgbuf))
        self.count += 1

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


# -- a relay that can cut the link ---------------------------------------------------------------
class UdpRelay:
    """Listens on listen_port (loopback); forwards datagrams to target_port and the replies back.

    cut() drops everything both ways until restore(); `loss` drops datagrams at random. Runs in
    a daemon thread.
    """

    def __init__(self, target_port: int, listen_port: int = 0, host: str = "127.0.0.1", loss: float = 0.0,
                 seed: int = 0):
        import random

        self.loss = loss  # probability that a datagram is dropped (either way)
        self._rng = random.Random(seed)
        self.host = host
        self.target = (host, target_port)
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind((host, listen_port))
        self.listen_port = self.front.getsockname()[1]
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind((host, 0))
        self.peer = None
        self.cut_flag = threading.Event()
        self.stop_flag = threading.Event()
        self.dropped = 0
        self.forwarded = 0
        self.thread = threading.Thread(target=self._run, name="udp-relay", daemon=True)
        self.thread.start()

    def cut(self) -> None:
        self.cut_flag.set()

    def restore(self) -> None:
        self.cut_flag.clear()

    def _run(self) -> None:
        while not self.stop_flag.is_set():
            try:
                ready, _, _ = select.select([self.front, self.back], [], [], 0.1)
            except (OSError, ValueError):
                return
            for s in ready:
                try:
                    data, addr = s.recvfrom(65535)
                except OSError:
                    continue
                if self.cut_flag.is_set() or (self.loss and self._rng.random() < self.loss):
                    self.dropped += 1
                    continue
                try:
                    if s is self.front:
                        self.peer = addr
                        self.back.sendto(data, self.target)
                    elif self.peer is not None:
                        self.front.sendto(data, self.peer)
                    self.forwarded += 1
                except OSError:
                    pass

    def close(self) -> None:
        self.stop_flag.set()
        self.thread.join(timeout=1.0)
        self.front.close()
        self.back.close()


def free_udp_port(host: str = "127.0.0.1") -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((host, 0))
    port = s.getsockname()[1]
    s.close()
    return port


def statustext(conn, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
    """STATUSTEXT (50 characters per message; MAVLink 2 chunks longer text with id/chunk_seq)."""
    data = text.encode("ascii", errors="replace")
    if len(data) <= 50:
        conn.mav.statustext_send(severity, data)
        return
    sid = (hash(text) & 0xFFFF) or 1
    for i in range(0, min(len(data), 50 * 8), 50):
        conn.mav.statustext_send(severity, data[i:i + 50], sid, i // 50)


# -- fast paths ----------------------------------------------------------------------------------
def recv_messages(conn, max_datagrams: int = 256) -> list:
    """Every message waiting on `conn`. UDP: whole datagrams parsed at once (a datagram may hold
    several messages), without mavutil's per-message bookkeeping; other links: recv_msg()."""
    out = []
    if isinstance(conn, mavutil.mavudp):
        for _ in range(max_datagrams):
            data = conn.recv()
            if not data:
                break
            out.extend(parse_datagram(conn.mav, data))
        return out
    for _ in range(max_datagrams * 16):
        m = conn.recv_msg()
        if m is None:
            break
        out.append(m)
    return out


def reset_parser(mav) -> None:
    """The parser back to 'expecting a start marker', its buffer empty (signing state kept)."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False


def parse_datagram(mav, data: bytes) -> list:
    """The messages in one UDP datagram, parsed on their own.

    A MAVLink frame never spans two datagrams, so the parser starts each datagram afresh: a
    garbage datagram whose length byte claims more than it holds must not swallow the start of
    the next, genuine one (pymavlink's parser keeps its buffer across calls, which is right for
    a serial byte stream only). Bytes left over at the end, an unfinished frame, count as one
    receive error; the parser then looks again from the byte after that frame's start marker,
    so a genuine frame inside them is still found. Robust parsing and signing work as before.
    """
    reset_parser(mav)
    msgs = mav.parse_buffer(data) or []
    while mav.buf_len() > 0:
        mav.total_receive_errors += 1
        rest = bytes(mav.buf[mav.buf_index + 1:])
        reset_parser(mav)
        if not rest:
            break
        mav.total_bytes_received -= len(rest)  # counted once already
        msgs.extend(mav.parse_buffer(rest) or [])
    reset_parser(mav)
    return msgs


class Batch:
    """Collects what `conn.mav` sends while active and writes it as one datagram on flush():
    a telemetry frame of 14 messages costs one sendto instead of 14 (UDP carries several
    MAVLink messages per datagram; pymavlink, MAVProxy and QGroundControl parse them)."""

    def __init__(self, conn, limit: int = 1400):
        self.conn = conn
        self.parts: list[bytes] = []
        self.size = 0
        self.limit = limit
        self.active = False
        conn.mav.file = self

    def write(self, buf) -> None:
        if not self.active:
            self.conn.write(buf)
            return
        b = bytes(buf)
        if self.size + len(b) > self.limit:
            self.flush()
        self.parts.append(b)
        self.size += len(b)

    def __enter__(self):
        self.active = True
        return self

    def __exit__(self, *exc):
        self.flush()
        self.active = False

    def flush(self) -> None:
        if self.parts:
            self.conn.write(b"".join(self.parts))
            self.parts, self.size = [], 0
