"""`mapless bench controller` runs and reports its keys (numbers are never asserted: machine-dependent)."""
from __future__ import annotations

import argparse
import json
import subprocess
import sys


def test_bench_controller_reports_its_keys(tmp_path):
    from mapless.controller.bench import add_arguments, bench_controller

    p = argparse.ArgumentParser()
    add_arguments(p)
    args = p.parse_args(["--inference-runs", "200", "--ticks", "4", "--rate", "10", "--repeats", "1",
                         "--sitl-max-time", "15", "--sitl-scenario", "single-target"])
    r = bench_controller(args)
    for key in ("inference_p50_ms", "inference_p99_ms", "jitter_p99_ms", "sitl_realtime_factor", "controller_rss_mb",
                "sched", "machine", "date"):
        assert r.get(key) is not None, key
    assert r["sitl_realtime_factor"] > 1 and 20 < r["controller_rss_mb"] < 2000
    assert r["loop_ticks"] == 4 and r["sitl_simulated_s"] <= 20
    json.dumps(r)  # serialisable


def test_bench_controller_command_line(tmp_path):
    out = tmp_path / "b.json"
    r = subprocess.run([sys.executable, "-m", "mapless.cli", "bench", "controller", "--no-sitl", "--inference-runs",
                        "100", "--ticks", "3", "--rate", "10", "--json", str(out)], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    assert data["inference_p99_ms"] > 0 and data["jitter_p99_ms"] >= 0
