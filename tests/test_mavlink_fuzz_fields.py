"""Issue 24: valid-checksum frames with NaN, infinities and type extremes in every field of every
message the plant-server handles: it answers, raises nothing, and carries on."""
from __future__ import annotations

import threading

from mapless.hil.fuzz_fields import baseline, fuzz_fields, specials
from mapless.mavlink import link, validate
from mapless.mavlink.plant_server import PlantServer, PlantServerConfig
from mapless.plant.scenario import load_scenario


def test_every_field_of_every_handled_message_with_hostile_values():
    port = link.free_udp_port()
    srv = PlantServer(load_scenario("single-target"),
                      PlantServerConfig(connect=f"udpout:127.0.0.1:{port}", quiet=True, idle_timeout=60))
    th = threading.Thread(target=srv.run, daemon=True)
    th.start()
    try:
        r = fuzz_fields(f"udpin:127.0.0.1:{port}", target=(1, 1), source=(255, 190))
    finally:
        srv.stop()
        th.join(timeout=10)
    assert not th.is_alive()
    assert r.ok, r.dead
    assert set(r.by_type) == set(validate.HANDLED)  # every handled type was fuzzed
    assert r.frames > 1500 and r.probes > 300
    assert srv.handler_errors == 0  # not even a caught exception: every value met its rule
    assert sum(srv.refused.values()) > 250  # and the hostile ones were refused


def test_the_cases_cover_each_type_and_value():
    assert [str(v) for v in specials("float", 0)] == ["nan", "inf", "-inf", "3.4e+38", "-3.4e+38", "-0.0"]
    assert specials("int16_t", 0) == [-32768, 32767, 0] and specials("uint8_t", 3)[1] == [255, 255, 255]
    msg = baseline("COMMAND_LONG", (1, 1), 400)
    assert (msg.target_system, msg.target_component, msg.command) == (1, 1, 400)
