"""Hardware-in-the-loop run: the plant-server and the controller as two processes in real time,
over a real link (a pseudo-terminal pair at a baud rate, or UDP on loopback) with the seeded
impairment layer between them.

    run_hil(HilConfig(scenario="single-target", link="serial", baud=57600,
                      impair=LinkImpairment.parse("loss=0.1"), duration=60))

Both processes are the ones a user runs (`mapless plant-server --realtime` and `mapless
controller`), started with the command lines `mapless sitl` uses. The impairment layer sees every
frame with its times on the system-wide monotonic clock, so the run is timed from the wire:

* a tick is a MANUAL_CONTROL leaving the controller (the controller sends one every tick);
* a sonar sample is a plant step's ten DISTANCE_SENSOR (time_boot_ms); it is *taken* when the
  plant writes the first of them and *delivered* when the last reaches the controller;
* a command is *applied* at the plant's first step after it was delivered (the plant steps
  every --telemetry-period and ends each step's telemetry with SYSTEM_TIME, written right after
  the step: that message on the wire marks the step);
* end-to-end latency of a tick = applied time - taken time of the freshest sonar sample the
  controller had when it sent the command.

Out (under out_dir): timing.csv (one row per tick), latency.png, hil.json, controller.json,
plant.json, the two processes' logs and the controller's .tlog.

SIGTERM or SIGINT to the supervisor stops the controller first (thrust zero, disarm, its summary),
then the vehicle, and the run's figures are still written (`stopped_by` names the signal);
`mapless hil` then ends by that signal (mapless.signals).
"""
from __future__ import annotations

import bisect
import csv
import json
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

from mapless.errors import UserError
from mapless.hil.impair import LinkImpairment, SerialImpairRelay, UdpImpairProxy
from mapless.mavlink.processes import PairTiming, controller_summary, read_json, run_pair

log = logging.getLogger(__name__)

os.environ.setdefault("MAVLINK20", "1")

TIMING_COLUMNS = ("tick", "t_s", "interval_ms", "sonar_sample_ms", "sonar_taken_s", "sonar_delivered_s",
                  "sample_age_ms", "cmd_sent_s", "cmd_delivered_s", "cmd_applied_s", "downlink_ms", "uplink_ms",
                  "plant_wait_ms", "latency_ms", "lost", "surge", "yaw", "ctrl_tick", "ctrl_lateness_ms",
                  "ctrl_sensor_age_ms", "filter_ms", "inference_ms", "send_ms", "work_ms")
CONTROLLER_COLUMNS = {"k": "ctrl_tick", "lateness_ms": "ctrl_lateness_ms", "sensor_age_ms": "ctrl_sensor_age_ms",
                      "filter_ms": "filter_ms", "inference_ms": "inference_ms", "send_ms": "send_ms",
                      "work_ms": "work_ms"}


@dataclass
class HilConfig:
    scenario: str = "single-target"
    link: str = "serial"  # serial | udp
    baud: int = 57600
    impair: LinkImpairment = field(default_factory=LinkImpairment)
    duration: float | None = None  # wall seconds of flying; None: until the mission ends
    policy: str | None = None
    rate: float = 2.0
    out_dir: str = "out/hil"
    json_out: str | None = None
    signing_key: str | None = None
    telemetry_period: float = 0.1
    timeout: float | None = None  # wall seconds for the whole run
    controller_extra: tuple = ()
    server_extra: tuple = ()
    plot: bool = True
    quiet: bool = False
    tx_buffer: int = 4096


class WireLog:
    """What the impairment layer saw: every unit in both directions, with its times."""

    def __init__(self):
        self.units = []  # (direction, bytes, t_in, t_out or None, drop reason or None)

    def tap(self, direction, data, t_in, t_out, why):
        self.units.append((direction, data, t_in, t_out, why))

    def messages(self):
        """[(direction, msg, t_in, t_out or None)] decoded from the original (unimpaired) bytes."""
        from pymavlink.dialects.v20 import ardupilotmega as m

        parsers = {"down": m.MAVLink(None), "up": m.MAVLink(None)}
        for p in parsers.values():
            p.robust_parsing = True
        out = []
        for direction, data, t_in, t_out, why in list(self.units):
            p = parsers[direction]
            try:
                msgs = p.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - a unit the analysis cannot read is skipped
                msgs = []
            for msg in msgs:
                if msg.get_type() != "BAD_DATA":
                    out.append((direction, msg, t_in, t_out))
        return out


def _scenario_arg(name: str) -> str:
    from mapless.plant.scenario import load_scenario

    return load_scenario(name)


def analyse(wire: WireLog, period: float, t0: float) -> tuple[list[dict], dict]:
    """Per-tick timing rows and the summary figures (times in the rows relative to t0)."""
    msgs = wire.messages()
    # sonar samples: time_boot_ms -> first taken, last delivered, count delivered
    groups = {}
    steps = []  # plant step instants (SYSTEM_TIME written)
    ticks = []  # (t_in, t_out, x, r)
    for direction, msg, t_in, t_out in msgs:
        kind = msg.get_type()
        if direction == "down":
            if kind == "DISTANCE_SENSOR":
                g = groups.setdefault(msg.time_boot_ms, {"taken": t_in, "delivered": None, "n": 0})
                g["taken"] = min(g["taken"], t_in)
                if t_out is not None:
                    g["n"] += 1
                    g["delivered"] = t_out if g["delivered"] is None else max(g["delivered"], t_out)
            elif kind == "SYSTEM_TIME":
                steps.append(t_in)
        elif kind == "MANUAL_CONTROL":
            ticks.append((t_in, t_out, msg.x / 1000.0, msg.r / 1000.0))
    steps.sort()
    # a sample counts as delivered when its last sonar arrived (partial groups: the last one that did)
    samples = sorted((g["delivered"], g["taken"], ms) for ms, g in groups.items() if g["delivered"] is not None)
    delivered_times = [s[0] for s in samples]
    ticks.sort(key=lambda t: t[0])  # by send time; t_out is None for a dropped command
    rows = []
    prev = None
    for k, (t_sent, t_deliv, x, r) in enumerate(ticks):
        i = bisect.bisect_right(delivered_times, t_sent) - 1
        # the freshest sample the controller had: the most recent *taken* among those delivered
        best = max(samples[: i + 1], key=lambda s: s[1]) if i >= 0 else None
        applied = None
        if t_deliv is not None:
            j = bisect.bisect_right(steps, t_deliv)
            applied = steps[j] if j < len(steps) else None
        row = {"tick": k, "t_s": t_sent - t0,
               "interval_ms": (t_sent - prev) * 1000.0 if prev is not None else None,
               "sonar_sample_ms": best[2] if best else None,
               "sonar_taken_s": best[1] - t0 if best else None,
               "sonar_delivered_s": best[0] - t0 if best else None,
               "sample_age_ms": (t_sent - best[1]) * 1000.0 if best else None,
               "cmd_sent_s": t_sent - t0,
               "cmd_delivered_s": t_deliv - t0 if t_deliv is not None else None,
               "cmd_applied_s": applied - t0 if applied is not None else None,
               "downlink_ms": (best[0] - best[1]) * 1000.0 if best else None,
               "uplink_ms": (t_deliv - t_sent) * 1000.0 if t_deliv is not None else None,
               "plant_wait_ms": (applied - t_deliv) * 1000.0 if applied is not None and t_deliv is not None else None,
               "latency_ms": (applied - best[1]) * 1000.0 if applied is not None and best else None,
               "lost": t_deliv is None, "surge": x, "yaw": r}
        rows.append(row)
        prev = t_sent
    return rows, summarise(rows, period, len(steps))


def join_controller_timing(rows: list[dict], path: Path, t0: float) -> int:
    """Add the controller's own per-tick figures (`mapless controller --timing-csv`) to the wire's
    rows: a controller tick at monotonic time t sent the first MANUAL_CONTROL seen within 0.1 s
    after t. Returns how many rows were joined."""
    try:
        with open(path) as f:
            recs = [r for r in csv.DictReader(f)]
    except OSError:
        return 0
    sent = [r["cmd_sent_s"] + t0 for r in rows]
    joined = 0
    for rec in recs:
        try:
            t = float(rec["t_s"])
        except (KeyError, ValueError):
            continue
        i = bisect.bisect_left(sent, t - 0.002)  # t has millisecond resolution
        if i < len(rows) and sent[i] - t < 0.1 and "ctrl_tick" not in rows[i]:
            for src, dst in CONTROLLER_COLUMNS.items():
                v = rec.get(src)
                try:
                    rows[i][dst] = int(v) if src == "k" else float(v)
                except (TypeError, ValueError):
                    rows[i][dst] = None
            joined += 1
    return joined


def _pct(vals, q):
    import numpy as np

    vals = [v for v in vals if v is not None and math.isfinite(v)]
    return float(np.percentile(vals, q)) if vals else None


def summarise(rows: list[dict], period: float, plant_steps: int = 0) -> dict:
    """Loop rate, missed ticks and jitter on the wire; latency percentiles."""
    import numpy as np

    t = np.array([r["t_s"] for r in rows], dtype=float)
    out = {"wire_ticks": len(rows), "plant_steps_seen": plant_steps}
    if len(t) >= 2:
        # ticks on the controller's grid t[0] + k * period; a slot with no MANUAL_CONTROL is a missed
        # tick; extra sends (a failsafe's immediate zero, the disarm) share a slot and are not ticks
        slot = np.round((t - t[0]) / period).astype(int)
        dev = (t - t[0]) - slot * period
        keep = {}
        for s, d, i in zip(slot, dev, range(len(t))):
            if s not in keep or abs(d) < abs(dev[keep[s]]):
                keep[s] = i
        slots = sorted(keep)
        idx = [keep[s] for s in slots]
        span = (t[idx[-1]] - t[idx[0]]) if len(idx) > 1 else 0.0
        n_slots = slots[-1] - slots[0] + 1
        d = dev[idx] - np.median(dev[idx])
        out.update({
            "wire_loop_rate_hz": (len(idx) - 1) / span if span > 0 else None,
            "wire_missed_ticks": int(n_slots - len(idx)),
            "wire_extra_sends": int(len(t) - len(idx)),
            "wire_jitter_p50_ms": float(np.percentile(np.abs(d), 50) * 1000),
            "wire_jitter_p99_ms": float(np.percentile(np.abs(d), 99) * 1000),
            "wire_jitter_max_ms": float(np.max(np.abs(d)) * 1000),
            "wire_span_s": float(span),
        })
    lat = [r["latency_ms"] for r in rows]
    out.update({
        "latency_p50_ms": _pct(lat, 50), "latency_p99_ms": _pct(lat, 99), "latency_max_ms": _pct(lat, 100),
        "latency_samples": sum(1 for v in lat if v is not None),
        "downlink_p50_ms": _pct([r["downlink_ms"] for r in rows], 50),
        "downlink_p99_ms": _pct([r["downlink_ms"] for r in rows], 99),
        "sample_age_p50_ms": _pct([r["sample_age_ms"] for r in rows], 50),
        "sample_age_p99_ms": _pct([r["sample_age_ms"] for r in rows], 99),
        "uplink_p50_ms": _pct([r["uplink_ms"] for r in rows], 50),
        "uplink_p99_ms": _pct([r["uplink_ms"] for r in rows], 99),
        "plant_wait_p50_ms": _pct([r["plant_wait_ms"] for r in rows], 50),
        "commands_lost": sum(1 for r in rows if r["lost"]),
    })
    return out


def write_csv(rows: list[dict], path: Path) -> Path:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=TIMING_COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else (f"{r[k]:.6f}" if isinstance(r[k], float) else r[k]))
                        for k in TIMING_COLUMNS})
    return path


def plot_latency(rows: list[dict], period: float, path: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6.5), gridspec_kw={"height_ratios": [3, 2]})
    rs = [r for r in rows if r["latency_ms"] is not None]
    t = [r["t_s"] for r in rs]
    parts = [("downlink_ms", "sonar on the link"), ("_wait", "waiting for the tick"), ("uplink_ms", "command on the link"),
             ("plant_wait_ms", "waiting for the plant step")]
    bottoms = [0.0] * len(rs)
    for key, label in parts:
        if key == "_wait":
            vals = [max(0.0, r["sample_age_ms"] - r["downlink_ms"]) for r in rs]
        else:
            vals = [r[key] or 0.0 for r in rs]
        a1.bar(t, vals, width=period * 0.8, bottom=bottoms, label=label)
        bottoms = [b + v for b, v in zip(bottoms, vals)]
    a1.plot(t, [r["latency_ms"] for r in rs], "k.", ms=2, label="end to end")
    a1.axhline(period * 1000.0, color="r", ls="--", lw=1, label="one control period")
    lost = [r["t_s"] for r in rows if r["lost"]]
    if lost:
        a1.plot(lost, [0] * len(lost), "rx", label="command lost")
    a1.set_xlabel("time (s)")
    a1.set_ylabel("sonar sample -> thrust applied (ms)")
    a1.set_title(title, fontsize=9)
    a1.legend(fontsize=7, loc="upper right", ncol=2)
    lat = [r["latency_ms"] for r in rs]
    if lat:
        a2.hist(lat, bins=40, color="tab:blue")
        a2.axvline(period * 1000.0, color="r", ls="--", lw=1)
    a2.set_xlabel("end-to-end latency (ms)")
    a2.set_ylabel("ticks")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run_hil(cfg: HilConfig) -> dict:
    from mapless.hil.budget import budget
    from mapless.mavlink.link import free_udp_port
    from mapless.mavlink.sitl import controller_command, plant_server_command
    from mapless.plant.scenario import load_scenario

    if cfg.link not in ("serial", "udp"):
        raise UserError(f"--link {cfg.link}: serial or udp")
    if cfg.duration is not None and not cfg.duration > 0:
        raise UserError(f"--duration {cfg.duration}: must be positive")
    scenario = load_scenario(cfg.scenario)
    if not scenario.target_points:
        raise UserError(f"{scenario.source}: HIL needs fixed targets (this scenario draws them per episode)")
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ctrl_json, plant_json = out / "controller.json", out / "plant.json"
    for p in (ctrl_json, plant_json):
        if p.exists():
            p.unlink()
    period = 1.0 / cfg.rate
    wire = WireLog()
    if cfg.link == "serial":
        relay = SerialImpairRelay(baud=cfg.baud, impairment=cfg.impair, tap=wire.tap, tx_buffer=cfg.tx_buffer)
        vehicle_url = f"{relay.vehicle_path}:{cfg.baud}"
        controller_url = f"{relay.controller_path}:{cfg.baud}"
    else:
        port = free_udp_port()
        relay = UdpImpairProxy(target_port=port, impairment=cfg.impair, tap=wire.tap)
        vehicle_url = f"udpout:127.0.0.1:{relay.listen_port}"
        controller_url = f"udpin:127.0.0.1:{port}"
    ctrl_timing = out / "controller-timing.csv"
    if ctrl_timing.exists():
        ctrl_timing.unlink()
    extra = ["--rate", repr(cfg.rate), "--timing-csv", str(ctrl_timing)] + (["--max-time", repr(float(cfg.duration))] if cfg.duration else [])
    ctrl_cmd = controller_command(controller_url, cfg.policy, lockstep=False, tlog=str(out / "controller.tlog"),
                                  json_out=str(ctrl_json), signing_key=cfg.signing_key,
                                  max_steps_per_target=scenario.max_steps_per_target,
                                  extra=extra + list(cfg.controller_extra))
    srv_cmd = plant_server_command(scenario, vehicle_url, realtime=True, result_json=str(plant_json),
                                   signing_key=cfg.signing_key,
                                   extra=["--telemetry-period", repr(cfg.telemetry_period)] + list(cfg.server_extra))
    if cfg.timeout is not None:
        timeout = cfg.timeout
    elif cfg.duration:
        timeout = cfg.duration + 90.0
    else:
        timeout = scenario.n_targets * scenario.max_steps_per_target * period * 1.2 + 90.0
    link_text = f"serial {cfg.baud} baud (pty)" if cfg.link == "serial" else "UDP loopback"
    if not cfg.quiet:
        log.info(f"hil: {scenario.name}, {scenario.n_targets} targets, real time, {link_text}, impairment "
                 f"{cfg.impair.describe()}" + (f", {cfg.duration:g} s" if cfg.duration else ""))
    relay.start()
    t0 = relay.t0
    bauds = {}
    # the vehicle gone: 3 s for the controller's failsafe and exit; 15 s and 8 s for the two to
    # end by themselves after the run (real time: the controller's last ticks, the disarm)
    timing = PairTiming(timeout, vehicle_grace=3.0, controller_exit=15.0, vehicle_exit=8.0, poll=0.1)
    try:
        run = run_pair("hil", ctrl_cmd, srv_cmd, out, timing, show=not cfg.quiet)
    finally:
        if cfg.link == "serial":
            bauds = relay.port_bauds()  # what the two ends set on their ports (termios keeps it)
        relay.close()
    wall = run.wall_s
    ctrl, srv, timed_out = run.controller, run.vehicle, run.timed_out
    c = controller_summary("hil", run, ctrl_json, out)
    p = read_json(plant_json)
    rows, wire_summary = analyse(wire, period, t0)
    wire_summary["controller_ticks_joined"] = join_controller_timing(rows, ctrl_timing, t0)
    csv_path = write_csv(rows, out / "timing.csv")
    counters = relay.counters()
    rate = c.get("loop_rate_hz")
    summary = {
        "scenario": scenario.name,
        "link": cfg.link,
        "baud": cfg.baud if cfg.link == "serial" else None,
        "port_bauds": bauds or None,
        "impairment": cfg.impair.as_dict(),
        "impairment_text": cfg.impair.describe(),
        "duration_s": cfg.duration,
        "wall_s": wall,
        "timed_out": timed_out,
        "stopped_by": run.stopped_by,  # SIGTERM / SIGINT to `mapless hil`: stopped, not finished
        "controller_exit": ctrl.returncode,
        "plant_exit": srv.returncode,
        # the loop, as the controller measured it (absolute deadlines on the monotonic clock)
        "loop_rate_hz": rate,
        "loop_rate_error": abs(rate * period - 1.0) if rate else None,
        "ticks": c.get("ticks"),
        "overruns": c.get("overruns"),
        "skipped_deadlines": c.get("skipped_deadlines"),
        "held_ticks": c.get("held_ticks"),  # zero thrust on time while the controller waited on the vehicle
        "missed_ticks": wire_summary.get("wire_missed_ticks"),
        "jitter_p50_ms": c.get("jitter_p50_ms"),
        "jitter_p99_ms": c.get("jitter_p99_ms"),
        "jitter_max_ms": c.get("jitter_max_ms"),
        "inference_p50_ms": c.get("inference_p50_ms"),
        "inference_p99_ms": c.get("inference_p99_ms"),
        "filter_p50_ms": c.get("filter_p50_ms"),
        "work_p99_ms": c.get("work_p99_ms"),
        "sensor_age_p50_ms": c.get("sensor_age_p50_ms"),
        **wire_summary,
        # the mission (the plant's ground truth)
        "targets_total": p.get("targets_total", scenario.n_targets),
        "targets_reached": p.get("targets_reached", 0),
        "mission_state": c.get("mission_state"),
        "abort_reason": c.get("abort_reason"),
        "collided": bool(p.get("collided", False)),
        "distance_m": p.get("distance_m"),
        "failsafe_engaged": c.get("failsafe_engaged"),
        "failsafe_history": c.get("failsafe_history"),
        # what the link did and what the ends counted
        "impair_counters": counters,
        "receive_errors": {"controller": _first(c, "receive_errors", "rx_errors"),
                           "vehicle": _first(p, "receive_errors", "rx_errors")},
        "link_bytes_per_s": {d: counters[d]["bytes_in"] / wall if wall > 0 else None for d in counters},
        "budget": {k: v for k, v in budget(cfg.baud if cfg.link == "serial" else 57600,
                                           signed=bool(cfg.signing_key),
                                           telemetry_period=cfg.telemetry_period).items()
                   if k not in ("downlink", "uplink")},
        "relay_errors": relay.errors,
        "relay_last_error": relay.last_error,
        "timing_csv": str(csv_path),
        "latency_png": None,
        "controller_json": str(ctrl_json),
        "plant_json": str(plant_json),
    }
    if cfg.plot and rows:
        try:
            title = (f"{scenario.name}, {link_text}, impairment {cfg.impair.describe()}: latency p50 "
                     f"{_fmt(summary['latency_p50_ms'])} ms, p99 {_fmt(summary['latency_p99_ms'])} ms")
            summary["latency_png"] = str(plot_latency(rows, period, out / "latency.png", title))
        except Exception as exc:  # noqa: BLE001 - the plot is a convenience
            summary["plot_error"] = str(exc)
    path = Path(cfg.json_out) if cfg.json_out else out / "hil.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(summary, indent=1, default=str))
    if cfg.json_out:
        (out / "hil.json").write_text(json.dumps(summary, indent=1, default=str))
    if not cfg.quiet:
        log.info(format_summary(summary))
    return summary


def _first(d: dict, *keys):
    for k in keys:
        if k in d:
            return d[k]
    return None


def _fmt(v, spec=".1f"):
    return "-" if v is None else format(v, spec)


def format_summary(s: dict) -> str:
    ic = s["impair_counters"]
    lines = [
        f"hil: {s['targets_reached']}/{s['targets_total']} targets, "
        f"{'COLLIDED' if s['collided'] else 'no collision'}, mission {s['mission_state']}"
        f"{' (' + s['abort_reason'] + ')' if s.get('abort_reason') else ''}, {s['wall_s']:.0f} s",
        f"hil: loop {_fmt(s['loop_rate_hz'], '.4f')} Hz ({s['ticks']} ticks), {s['overruns']} overruns, "
        f"{s['missed_ticks']} missed on the wire, jitter p99 {_fmt(s['jitter_p99_ms'], '.2f')} ms "
        f"(wire {_fmt(s.get('wire_jitter_p99_ms'), '.2f')} ms), inference p99 {_fmt(s['inference_p99_ms'], '.3f')} ms",
        f"hil: latency sonar -> thrust p50 {_fmt(s['latency_p50_ms'])} ms, p99 {_fmt(s['latency_p99_ms'])} ms "
        f"(sonar on the link p50 {_fmt(s['downlink_p50_ms'])} ms, command {_fmt(s['uplink_p50_ms'])} ms), "
        f"{s['commands_lost']} commands lost",
    ]
    for d in ("down", "up"):
        c = ic[d]
        lines.append(f"hil: link {d:4s}: {c['frames_in']} frames in, {c['frames_out']} out; dropped loss "
                     f"{c['dropped_loss']}, outage {c['dropped_outage']}, overflow {c['dropped_overflow']}; "
                     f"corrupted {c['corrupted_bytes']} bytes in {c['corrupted_frames']} frames; reordered "
                     f"{c['reordered']}")
    lines.append(f"hil: failsafe engaged {s['failsafe_engaged']} times; {s['timing_csv']}"
                 + (f", {s['latency_png']}" if s.get("latency_png") else ""))
    return "\n".join(lines)
