"""`mapless bench ...`: speed numbers that depend on the machine (never asserted in tests).

    mapless bench plant [--json OUT.json]        FMU through fmpy vs the batch path
    mapless bench train [--json OUT.json]        rollout and update speed (training/bench.py)
    mapless bench controller [--json OUT.json]   inference, jitter, SITL speed (controller/bench.py)
    mapless bench onboard [--json OUT.json]      start time, memory, install size (controller/onboard_bench.py)

Results go in BENCHMARKS.md with the command and date. The machine is noisy: each figure is
the median of several repeats.
"""
from __future__ import annotations

import importlib
import importlib.util
import json
import logging
import os
import platform
import statistics
import time

log = logging.getLogger(__name__)

# sub-benchmarks living with the code they measure: name -> (module, run function, add_arguments)
EXTERNAL = {
    "train": ("mapless.training.bench", "bench_train"),
    "controller": ("mapless.controller.bench", "bench_controller"),
    "hil": ("mapless.hil.bench", "bench_hil"),
    "onboard": ("mapless.controller.onboard_bench", "bench_onboard"),
    "navigation": ("mapless.controller.navigation.bench", "bench_navigation"),
}


def _random_commands(rng, n):
    import numpy as np

    return np.column_stack([rng.uniform(0.2, 1.0, n), rng.uniform(-1.0, 1.0, n)])


def bench_plant(args) -> dict:
    """Env-steps per second: one env-step = 0.5 s simulated (25 internal steps with collision
    checks) and a 2 Hz sonar sample, on the `training` scenario."""
    import tempfile

    import numpy as np

    from mapless.plant.batch import BatchPlant, substeps_per
    from mapless.plant.fmu import FmuPlant, build_fmu
    from mapless.plant.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    params = scenario.plant_parameters()
    rng = np.random.default_rng(0)
    substeps = substeps_per(0.5)
    tn, te = scenario.sample_targets(rng, 1)[0] if scenario.target_points is None else scenario.target_points[0]

    def batch_once(n, steps):
        plant = BatchPlant(n, params)
        plant.init()
        x = np.zeros((n, 7))
        x[:, 4:7] = (tn, te, scenario.target_radius)
        cmds = _random_commands(rng, n)
        t0 = time.perf_counter()
        for k in range(steps):
            if k % 20 == 0:
                x[:, 0:2] = _random_commands(rng, n)
            plant.step(x, substeps)
        dt = time.perf_counter() - t0
        plant.close()
        del cmds
        return n * steps / dt

    def fmu_once(path, steps):
        with FmuPlant(path, params) as f:
            f.set_inputs(target_north=tn, target_east=te, target_radius=scenario.target_radius)
            t0 = time.perf_counter()
            for k in range(steps):
                if k % 20 == 0:
                    s, y = _random_commands(rng, 1)[0]
                    f.set_inputs(surge_cmd=s, yaw_cmd=y)
                f.step(0.5)
                f.outputs()
            return steps / (time.perf_counter() - t0)

    with tempfile.TemporaryDirectory() as tmp:
        path = build_fmu(os.path.join(tmp, "AUV.fmu"), scenario)
        fmu = [fmu_once(path, args.fmu_steps) for _ in range(args.repeats)]
    batch = [batch_once(args.vehicles, args.batch_steps) for _ in range(args.repeats)]
    return {
        "benchmark": "plant",
        "scenario": scenario.name,
        "vehicles": args.vehicles,
        "repeats": args.repeats,
        "fmu_env_steps_per_s": statistics.median(fmu),
        "batch_env_steps_per_s": statistics.median(batch),
        "batch_over_fmu": statistics.median(batch) / statistics.median(fmu),
        "fmu_env_steps_per_s_all": fmu,
        "batch_env_steps_per_s_all": batch,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "date": time.strftime("%Y-%m-%d"),
    }


def _report(result: dict) -> None:
    for key, value in result.items():
        if isinstance(value, float):
            log.info(f"{key:28s} {value:,.4g}")
        elif not isinstance(value, (list, dict)):
            log.info(f"{key:28s} {value}")


def _runner(fn):
    def run(args):
        result = fn(args)
        _report(result)
        if args.json:
            os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
            with open(args.json, "w") as f:
                json.dump(result, f, indent=2)
            log.info(f"wrote {args.json}")
        return 0

    return run


def register(sub) -> None:
    bench = sub.add_parser("bench", help="machine-dependent speed benchmarks (results in BENCHMARKS.md)")
    which = bench.add_subparsers(dest="benchmark", metavar="BENCHMARK", required=True)

    if importlib.util.find_spec("mapless.plant") is not None:  # not in the onboard install
        p = which.add_parser("plant", help="env-steps/s of the FMU (fmpy) and of the batch path")
        p.add_argument("--scenario", default="training")
        p.add_argument("--vehicles", type=int, default=64)
        p.add_argument("--batch-steps", type=int, default=400)
        p.add_argument("--fmu-steps", type=int, default=400)
        p.add_argument("--repeats", type=int, default=5)
        p.add_argument("--json")
        p.set_defaults(func=_runner(bench_plant))

    for name, (module_name, fn_name) in EXTERNAL.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name in (module_name, module_name.rsplit(".", 1)[0]):
                continue  # that area has no benchmark yet
            raise
        q = which.add_parser(name, help=(module.__doc__ or "").strip().splitlines()[0] if module.__doc__ else name)
        if hasattr(module, "add_arguments"):
            module.add_arguments(q)
        if not any(a.dest == "json" for a in q._actions):
            q.add_argument("--json")
        q.set_defaults(func=_runner(getattr(module, fn_name)))

