"""Controller benchmark: inference latency, 2 Hz loop jitter, lockstep SITL speed, memory.

    mapless bench controller [--json OUT.json] [--policy FILE] [--ticks N] [--sitl-scenario NAME]

* inference: single-observation ONNX runs (batch 1, one thread, as the loop calls it), after a
  warm-up; median and p99 in ms. Goal: p99 < 0.5 ms.
* jitter: the fixed-rate loop at --rate (2 Hz) doing a real tick (filter estimate, observation,
  inference, MANUAL_CONTROL over loopback UDP); p99 of (wake-up - deadline) in ms. Goal < 2 ms.
  Inference and jitter are measured with default scheduling, then (where permitted) with
  SCHED_FIFO, the vehicle setting of controller/README.md; the headline keys are the latter when
  it ran (`sched` says which) and the *_default_sched keys keep the former.
* SITL: `mapless sitl` in lockstep (two processes, UDP loopback), simulated flight time over
  wall time. Goal >= 200x real time. Measured with default scheduling and, where permitted,
  with both processes under SCHED_FIFO (the headline when `sched` is fifo; on a machine shared
  with a training run the lockstep ping-pong waits on the scheduler more than on the CPU).
* controller_rss_mb: the controller process's peak resident memory in that SITL run.

Without controller/policies/default.onnx (not trained yet) a stand-in of the paper's actor size
(15-512-512-512-2, Swish, random weights) is used, and the JSON says so.
"""
from __future__ import annotations

import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from mapless.controller.policy import DEFAULT_POLICY, load_policy, probe_observations


def add_arguments(p) -> None:
    p.add_argument("--policy", help="ONNX policy (default: the shipped one, else a same-size stand-in)")
    p.add_argument("--inference-runs", type=int, default=5000)
    p.add_argument("--rate", type=float, default=2.0)
    p.add_argument("--ticks", type=int, default=40, help="loop ticks for the jitter figure (40 at 2 Hz = 20 s)")
    p.add_argument("--sitl-scenario", default="multi-target")
    p.add_argument("--sitl-max-time", type=float, default=1500.0, help="simulated seconds of the SITL run at most")
    p.add_argument("--repeats", type=int, default=3, help="SITL runs (median)")
    p.add_argument("--no-sitl", action="store_true")
    p.add_argument("--no-route", action="store_true", help="SITL with the controller's route planner off")
    p.add_argument("--no-fifo", action="store_true", help="jitter with default scheduling only (no SCHED_FIFO run)")
    p.add_argument("--json")


def standin_mlp(path, hidden=512, layers=3, seed=0) -> str:
    """The paper's actor size with random weights and the contract's I/O (needs the onnx package)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    from mapless.controller.contract import ACTION_HIGH, ACTION_LOW, ONNX_INPUT_NAME, ONNX_METADATA, ONNX_OUTPUT_NAME

    rng = np.random.default_rng(seed)
    sizes = [15] + [hidden] * layers + [2]
    nodes, inits, x = [], [], ONNX_INPUT_NAME
    for i in range(len(sizes) - 1):
        w = (rng.standard_normal((sizes[i], sizes[i + 1])) / np.sqrt(sizes[i])).astype(np.float32)
        b = np.zeros(sizes[i + 1], np.float32)
        inits += [numpy_helper.from_array(w, f"w{i}"), numpy_helper.from_array(b, f"b{i}")]
        nodes.append(helper.make_node("Gemm", [x, f"w{i}", f"b{i}"], [f"h{i}"]))
        x = f"h{i}"
        if i < len(sizes) - 2:
            nodes += [helper.make_node("Sigmoid", [x], [f"s{i}"]), helper.make_node("Mul", [x, f"s{i}"], [f"a{i}"])]
            x = f"a{i}"
    inits += [numpy_helper.from_array(ACTION_LOW, "low"), numpy_helper.from_array(ACTION_HIGH, "high")]
    nodes += [helper.make_node("Max", [x, "low"], ["lo"]), helper.make_node("Min", ["lo", "high"], [ONNX_OUTPUT_NAME])]
    graph = helper.make_graph(nodes, "standin_actor",
                              [helper.make_tensor_value_info(ONNX_INPUT_NAME, TensorProto.FLOAT, ["batch", 15])],
                              [helper.make_tensor_value_info(ONNX_OUTPUT_NAME, TensorProto.FLOAT, ["batch", 2])],
                              initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    for k, v in ONNX_METADATA.items():
        m = model.metadata_props.add()
        m.key, m.value = k, v
    onnx.save(model, str(path))
    return str(path)


def _inference(policy, runs: int) -> dict:
    obs = probe_observations(256)
    for i in range(200):
        policy.act(obs[i % len(obs)])
    times = np.empty(runs)
    for i in range(runs):
        t0 = time.perf_counter()
        policy.act(obs[i % len(obs)])
        times[i] = time.perf_counter() - t0
    return {"inference_p50_ms": float(np.median(times) * 1e3), "inference_p99_ms": float(np.percentile(times, 99) * 1e3),
            "inference_max_ms": float(times.max() * 1e3)}


def set_realtime_priority(priority: int) -> str:
    """SCHED_FIFO for this process (as the systemd unit in controller/README.md sets it);
    returns the policy in force ("fifo" or "default")."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return "fifo"
    except (AttributeError, PermissionError, OSError):
        return "default"


def reset_priority() -> None:
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, PermissionError, OSError):
        pass


def _jitter(policy, rate: float, ticks: int) -> dict:
    """The real loop's tick work at `rate`, sending MANUAL_CONTROL to a loopback UDP socket."""
    import socket

    from mapless.controller.contract import build_observation
    from mapless.controller.filter import NavFilter
    from mapless.controller.loop import FixedRateLoop
    from mapless.mavlink import link

    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    conn = link.connect(f"udpout:127.0.0.1:{sink.getsockname()[1]}", 255, 191)
    f = NavFilter()
    loop = FixedRateLoop(rate)
    late, work = [], []
    sonar = np.full(10, 20.0)
    loop.start()
    for k in range(ticks):
        _, due, lateness = loop.wait_next(lambda t: link.wait_readable([conn], t))
        t0 = time.perf_counter()
        f.update(k / rate, [k * 0.5, 0.0, 0.0, 1.0, 0.0, 0.0])
        x = f.estimate()
        a = policy.act(build_observation(sonar, *x, 100.0, 50.0))
        conn.mav.manual_control_send(1, int(a[0] * 1000), 0, 500, int(a[1] * 1000), 0)
        work.append(time.perf_counter() - t0)
        late.append(lateness)
        loop.end_tick()
        try:
            sink.recv(4096)
        except OSError:
            pass
    conn.close()
    sink.close()
    late_ms = np.array(late) * 1e3
    return {"jitter_p50_ms": float(np.median(late_ms)), "jitter_p99_ms": float(np.percentile(late_ms, 99)),
            "jitter_max_ms": float(late_ms.max()), "tick_work_p99_ms": float(np.percentile(work, 99) * 1e3),
            "loop_overruns": loop.stats.overruns, "loop_ticks": ticks, "loop_rate_hz": rate}


def _sitl(policy_path: str, scenario: str, max_time: float, repeats: int, route: bool = True) -> dict:
    from mapless.mavlink.sitl import run_sitl

    runs = []
    with tempfile.TemporaryDirectory(prefix="mapless-bench-") as tmp:
        for i in range(repeats):
            s = run_sitl(scenario, policy_path, out_dir=os.path.join(tmp, f"run{i}"), show_progress=False, png=False,
                         controller_extra=["--max-time", repr(max_time), "--no-collision-abort", "--quiet"]
                         + ([] if route else ["--no-route"]),
                         server_extra=["--quiet"])
            import json

            c = json.loads(Path(s["controller_json"]).read_text())
            runs.append((s["realtime_factor"] or 0.0, c.get("rss_mb"), s))
    factors = [r[0] for r in runs]
    last = runs[-1][2]
    return {"sitl_realtime_factor": statistics.median(factors), "sitl_realtime_factor_all": factors,
            "controller_rss_mb": max(r[1] for r in runs if r[1] is not None) if any(r[1] for r in runs) else None,
            "sitl_scenario": scenario, "sitl_simulated_s": last["time_s"], "sitl_targets_reached": last["targets_reached"],
            "sitl_targets_total": last["targets_total"], "sitl_collided": last["collided"],
            "sitl_work_p99_ms": last["work_p99_ms"], "sitl_route": route}


def bench_controller(args) -> dict:
    policy_path = getattr(args, "policy", None)
    note = None
    tmp = tempfile.TemporaryDirectory(prefix="mapless-bench-policy-")
    if policy_path is None:
        if DEFAULT_POLICY.exists():
            policy_path = str(DEFAULT_POLICY)
        else:
            policy_path = standin_mlp(Path(tmp.name) / "standin.onnx")
            note = "stand-in 15-512-512-512-2 Swish MLP with random weights (controller/policies/default.onnx missing)"
    policy = load_policy(policy_path)
    result = {"benchmark": "controller", "policy": policy_path if note is None else "stand-in", "policy_note": note}
    runs = getattr(args, "inference_runs", 5000)
    rate, ticks = getattr(args, "rate", 2.0), getattr(args, "ticks", 40)
    default = {**_inference(policy, runs), **_jitter(policy, rate, ticks)}
    result.update(default)
    result["sched"] = "default"
    if not getattr(args, "no_fifo", False) and set_realtime_priority(20) == "fifo":
        # the deployment setting (systemd CPUSchedulingPolicy=fifo, controller/README.md): the
        # headline figures; the default-scheduling ones stay in the JSON beside them
        try:
            fifo = {**_inference(policy, runs), **_jitter(policy, rate, ticks)}
        finally:
            reset_priority()
        result.update(fifo)
        result["sched"] = "fifo"
        for k in ("inference_p50_ms", "inference_p99_ms", "jitter_p99_ms", "jitter_max_ms"):
            result[k + "_default_sched"] = default[k]
    if not getattr(args, "no_sitl", False):
        sitl_args = (policy_path, getattr(args, "sitl_scenario", "multi-target"), getattr(args, "sitl_max_time", 1500.0),
                     getattr(args, "repeats", 3), not getattr(args, "no_route", False))
        default_sitl = _sitl(*sitl_args)
        result.update(default_sitl)
        if result["sched"] == "fifo" and set_realtime_priority(10) == "fifo":
            # both SITL processes inherit SCHED_FIFO: on a shared machine the lockstep ping-pong is
            # bound by wake-up latency, not by CPU; the default-scheduling figure stays beside it
            try:
                fifo_sitl = _sitl(*sitl_args)
            finally:
                reset_priority()
            result.update(fifo_sitl)
            result["sitl_realtime_factor_default_sched"] = default_sitl["sitl_realtime_factor"]
            result["sitl_realtime_factor_all_default_sched"] = default_sitl["sitl_realtime_factor_all"]
    result["goals"] = {"inference_p99_ms": "< 0.5", "jitter_p99_ms": "< 2", "sitl_realtime_factor": ">= 200"}
    result["machine"] = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores"
    result["load_average"] = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    result["date"] = time.strftime("%Y-%m-%d")
    tmp.cleanup()
    return result
