"""Soak: one hour of simulated time in lockstep, no growth in memory or file handles."""
import os
import sys

from mapless.hil.soak import run_soak

sys.path.insert(0, os.path.dirname(__file__))
from controller_support import save, steer_model  # noqa: E402


def test_one_simulated_hour_in_lockstep_without_growth(tmp_path):
    policy = save(steer_model(), tmp_path / "steer.onnx")
    r = run_soak(3600.0, policy=policy, out_dir=str(tmp_path / "soak"), timeout=900)
    assert not r["timed_out"] and r["controller_exit"] == 0 and r["plant_exit"] == 0
    assert r["sim_seconds"] >= 3599.0 and r["ticks"] >= 7000 and not r["collided"]
    for name in ("controller", "plant"):
        g = r[name]
        assert g["fds_end"] <= g["fds_start"], (name, g)  # no file handle leaks
    # the plant: flat; the controller keeps one timing record per tick (~0.4 kB, ~3 MB an hour) and no more
    assert r["plant"]["rss_growth_mb"] < 5.0, r["plant"]
    assert r["controller"]["rss_growth_mb"] < 10.0, r["controller"]
    assert (tmp_path / "soak" / "soak.json").exists()
