"""HIL timing: loop rate, jitter and latency over serial and UDP, clean and impaired, idle and under load.

    mapless bench hil [--duration 30] [--links serial,udp] [--impair SPEC] [--no-load]
                      [--soak 3600] [--fuzz 100000] [--json OUT.json]

Every run is `mapless hil` (the two processes in real time through the impairment layer) on an
open-water mission that lasts longer than --duration. "load" runs a busy process pinned to the
last CPU (the other core of a two-core machine) during the run. The soak (an hour of simulated
time in lockstep: memory and file handles) and the 100 000-frame fuzz of both ends' parsers are
part of the benchmark too. Numbers depend on the machine; nothing here is asserted.
"""
from __future__ import annotations

import logging
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mapless.plant.scenario import open_water_toml

log = logging.getLogger(__name__)

DEFAULT_IMPAIR = "loss=0.05,delay=0.02,jitter=0.01,corrupt=0.0002"


KEYS = ("loop_rate_hz", "wire_loop_rate_hz", "ticks", "overruns", "skipped_deadlines", "missed_ticks",
        "jitter_p50_ms", "jitter_p99_ms", "jitter_max_ms", "wire_jitter_p99_ms", "latency_p50_ms", "latency_p99_ms",
        "latency_max_ms", "downlink_p50_ms", "uplink_p50_ms", "sample_age_p50_ms", "commands_lost",
        "inference_p99_ms", "failsafe_engaged")


def add_arguments(p) -> None:
    p.add_argument("--duration", type=float, default=30.0, help="seconds of flying per run (default 30)")
    p.add_argument("--links", default="serial,udp", help="serial,udp (default both)")
    p.add_argument("--baud", type=int, default=57600)
    p.add_argument("--impair", default=DEFAULT_IMPAIR, help=f"the impaired runs' --impair (default {DEFAULT_IMPAIR})")
    p.add_argument("--no-impair", action="store_true", help="clean links only")
    p.add_argument("--no-load", action="store_true", help="skip the runs under CPU load")
    p.add_argument("--policy", help="default: the shipped policy, else a stand-in steering policy")
    p.add_argument("--soak", type=float, default=3600.0, metavar="SIM_S", help="lockstep soak length (0: none)")
    p.add_argument("--fuzz", type=int, default=100_000, metavar="N", help="fuzz frames (0: none)")
    p.add_argument("--out", default="out/bench-hil", help="run directories (default out/bench-hil)")
    p.add_argument("--json")


class CpuLoad:
    """A busy process pinned to one CPU while active."""

    def __init__(self, cpu: int | None = None):
        n = os.cpu_count() or 1
        self.cpu = n - 1 if cpu is None else cpu
        self.proc = None

    def __enter__(self):
        self.proc = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        try:
            os.sched_setaffinity(self.proc.pid, {self.cpu})
        except (AttributeError, OSError):
            pass
        return self

    def __exit__(self, *exc):
        if self.proc is not None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def bench_hil(args) -> dict:
    from mapless.hil.impair import LinkImpairment
    from mapless.hil.run import HilConfig, run_hil
    from mapless.hil.standin import default_policy

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scen = out / "bench-open-water.toml"
    scen.write_text(open_water_toml("bench-open-water", [[90.0, 340.0]], radius=0.5, max_steps_per_target=10000,
                                    description="HIL benchmark: one far target in open water (longer than the run)"))
    policy = args.policy or default_policy(out)
    links = [x.strip() for x in args.links.split(",") if x.strip()]
    impairs = [("clean", "")] + ([] if args.no_impair else [("impaired", args.impair)])
    loads = [False] + ([] if args.no_load else [True])
    runs = []
    result = {"machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                          "python": platform.python_version(), "load_avg_before": os.getloadavg()},
              "policy": "shipped" if "policies/default.onnx" in str(policy) else "stand-in steering policy",
              "duration_s": args.duration, "baud": args.baud, "impair": args.impair}
    for link in links:
        for label, spec in impairs:
            for loaded in loads:
                name = f"{link}_{label}_{'load' if loaded else 'idle'}"
                cfg = HilConfig(scenario=str(scen), link=link, baud=args.baud, impair=LinkImpairment.parse(spec, seed=1),
                                duration=args.duration, policy=policy, out_dir=str(out / name), quiet=True)
                log.info(f"bench hil: {name} ({args.duration:.0f} s) ...")
                t0 = time.monotonic()
                if loaded:
                    with CpuLoad() as load:
                        s = run_hil(cfg)
                        cpu = load.cpu
                else:
                    s = run_hil(cfg)
                    cpu = None
                row = {"name": name, "link": link, "impairment": spec or "none", "load_cpu": cpu,
                       "wall_s": time.monotonic() - t0, "load_avg": os.getloadavg()[0]}
                row.update({k: s.get(k) for k in KEYS})
                row["impair_counters"] = s.get("impair_counters")
                runs.append(row)
                for k in ("loop_rate_hz", "wire_loop_rate_hz", "jitter_p99_ms", "jitter_max_ms", "latency_p50_ms",
                          "latency_p99_ms", "overruns", "missed_ticks"):
                    result[f"{name}_{k}"] = s.get(k)
                log.info(f"bench hil: {name}: loop {_f(s.get('wire_loop_rate_hz'), '.4f')} Hz, jitter p50/p99/max "
                         f"{_f(s.get('jitter_p50_ms'), '.2f')}/{_f(s.get('jitter_p99_ms'), '.2f')}/"
                         f"{_f(s.get('jitter_max_ms'), '.2f')} ms, latency p50/p99 {_f(s.get('latency_p50_ms'))}/"
                         f"{_f(s.get('latency_p99_ms'))} ms, {s.get('overruns')} overruns, {s.get('missed_ticks')} missed")
    result["runs"] = runs
    if args.soak and args.soak > 0:
        from mapless.hil.soak import format_soak, run_soak

        log.info(f"bench hil: soak, {args.soak:.0f} s simulated in lockstep ...")
        with tempfile.TemporaryDirectory() as tmp:
            soak = run_soak(args.soak, policy=policy, out_dir=str(out / "soak") if out else tmp)
        log.info(format_soak(soak))
        result["soak"] = soak
        for name in ("controller", "plant"):
            result[f"soak_{name}_rss_growth_mb"] = soak[name].get("rss_growth_mb")
            result[f"soak_{name}_fds_growth"] = ((soak[name].get("fds_end") or 0) - (soak[name].get("fds_start") or 0))
        result["soak_realtime_factor"] = soak.get("realtime_factor")
    if args.fuzz and args.fuzz > 0:
        from mapless.hil.fuzz import format_fuzz, fuzz, signing_lockout_check

        log.info(f"bench hil: fuzz, {args.fuzz} frames ...")
        f = fuzz(args.fuzz, seed=0)
        f["signing_lockout"] = signing_lockout_check()
        log.info(format_fuzz(f))
        result["fuzz"] = f
        for k in ("frames", "bad_frames", "counted", "uncounted", "crashes", "hangs", "desyncs", "frames_per_s",
                  "max_case_ms"):
            result[f"fuzz_{k}"] = f[k]
        result["fuzz_signing_lockout"] = f["signing_lockout"]["locked_out"]
    result["load_avg_after"] = os.getloadavg()
    return result


def _f(v, spec=".1f"):
    return "-" if v is None else format(v, spec)
