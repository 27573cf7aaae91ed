"""Fuzz: random and mutated frames into both ends' parsers (as the plant-server and the
controller open and read them): no crash, no hang, every bad frame counted."""
import os
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")

from mapless.hil.fuzz import fuzz, fuzz_end, random_message, signing_lockout_check  # noqa: E402


def _check(r):
    assert r["crashes"] == 0 and r["hangs"] == 0 and r["desyncs"] == 0, r["ends"]
    assert r["uncounted"] == 0, [e["examples"]["uncounted"] for e in r["ends"]]
    assert r["good_failed"] == 0, [e["examples"]["good_failed"] for e in r["ends"]]
    assert r["counted"] == r["bad_frames"] and r["ok"]
    assert r["receive_errors"] > 0 and r["signing_rejected"] > 0


def test_fuzz_21000_frames_both_ends():
    t0 = time.monotonic()
    r = fuzz(21_000, seed=11, serial_fraction=0.1, case_timeout=5.0)
    took = time.monotonic() - t0
    assert r["frames"] == 21_000
    _check(r)
    ends = {(e["end"], e["transport"], e["signed"]) for e in r["ends"]}
    assert ends == {(end, tr, s) for end, s in (("controller", False), ("vehicle", False), ("vehicle", True))
                    for tr in ("udp", "serial")}
    assert took < 120  # about 11 s on an idle core
    for e in r["ends"]:  # every mutation kind was exercised on every end
        assert len(e["by_kind"]) >= 11


@pytest.mark.slow
def test_fuzz_100000_frames():
    _check(fuzz(100_000, seed=12, serial_fraction=0.1, case_timeout=5.0))


def test_random_messages_of_every_type_the_ends_use_pack_and_parse():
    import random

    from mapless.hil.fuzz import CONTROLLER_TYPES, VEHICLE_TYPES, Sender
    from pymavlink.dialects.v20 import ardupilotmega as m

    rng = random.Random(0)
    s = Sender(1, 1)
    parser = m.MAVLink(None)
    parser.robust_parsing = True
    for name in set(VEHICLE_TYPES + CONTROLLER_TYPES):
        for _ in range(20):
            msgs = parser.parse_buffer(s.pack(random_message(rng, name)))
            assert [x.get_type() for x in msgs] == [name]


def test_a_small_run_reports_what_it_did():
    r = fuzz_end("controller", 300, seed=3)
    assert r.ok and r.cases == 300 and r.bad + r.good == 300 and r.counted == r.bad
    d = r.as_dict()
    assert d["ok"] and d["by_kind"]


def test_one_forged_signed_frame_does_not_lock_the_stream_out():
    # pymavlink stores a signed stream's timestamp before checking the signature; our
    # enable_signing checks first, so one flipped timestamp bit cannot lock the stream out
    r = signing_lockout_check()
    assert r["genuine_before"] and not r["forged_accepted"]
    assert not r["locked_out"], r


def test_the_instrument_reports_a_desync_when_sentinels_cannot_resync(monkeypatch):
    # two sentinels cannot fill a frame whose length byte claims up to 255 bytes: the parser is
    # still inside that frame when every byte sent has been read, which must count as a desync
    import mapless.hil.fuzz as fz

    monkeypatch.setattr(fz, "SENTINEL_MAX", 2)
    r = fz.fuzz_end("vehicle", 400, seed=5, transport="serial", signed=False, case_timeout=5.0)
    assert r.desyncs and not r.hangs and not r.crashes
    assert {kind for _, kind, _ in r.desyncs} & {"length", "garbage", "header_only"}, r.desyncs[:3]
    # UDP: the parser starts every datagram afresh (link.parse_datagram), so the same cases
    # never swallow the sentinel that follows in the next datagram
    r = fz.fuzz_end("vehicle", 400, seed=5, transport="udp", signed=False, case_timeout=5.0)
    assert not r.desyncs and r.ok and r.counted == r.bad
