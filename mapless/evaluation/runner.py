"""Batched evaluation episodes on the plant's batch path, with the ONNX policy or a planner.

Reproducible: every episode's setup (start pose after jitter, targets, plant noise seed) is
drawn up front from ``numpy.random.SeedSequence(seed).spawn(episodes)[k]``; episodes are then
run in fixed blocks of BLOCK episodes on LANES vehicles each, handed to worker processes.
Neither the setups nor the blocks depend on the number of workers, and the policy always sees
a batch of the same shape, so a seed gives the same results every time, on any core count.

Episode variation (defaults; docs/evaluation.md):
* the start pose of the file jittered uniformly within ``jitter_m`` (1 m) of its position and
  ``jitter_deg`` (5 deg) of its heading, re-drawn until the safety shell is clear (a
  ``start.random`` scenario draws its start in free space instead);
* sonar range noise of ``sonar_noise_std`` (0.1 m) with the plant's own seeded generator, and
  the scenario's random targets (``targets.random``) drawn per episode;
* the INS is exact unless ``ins_pos_std`` etc. are given.

The navigation stack's safety filter assumes the current as onboard: each vehicle runs the
controller's estimator (controller/current_estimate.py), fed the INS sample the controller's
filter gets and the command applied, and its estimate is handed to the tick as the controller
hands it (``navigation_current="estimated"``, the default). ``"oracle"`` gives the filter the
scenario's true current instead, which no vehicle has: an ablation, not the product.

The observation is built as onboard (contract.build_observation from the INS outputs and the
sonars) and the episode ends as in training: success when the last target is reached,
collision when the safety shell touches, timeout after ``max_steps_per_target`` steps
without reaching the active target.
"""
from __future__ import annotations

import math
import os
from collections import deque
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable

import numpy as np

from mapless.controller import contract
from mapless.controller.autonomy import build_autonomy
from mapless.controller.current_estimate import BatchCurrentEstimator
from mapless.plant.scenario import scenario_fence
from mapless.evaluation.metrics import EpisodeResult, set_optimum_times, summarize
from mapless.evaluation.over_mavlink import MavlinkView

BLOCK = 128  # episodes per work unit
NAVIGATION_CURRENTS = ("estimated", "oracle")
LANES = 64  # vehicles stepped together in a block (64: 1.5x the policy throughput of 32)


@dataclass(frozen=True)
class Setup:
    index: int
    pose: tuple[float, float, float]  # north, east, heading_deg
    targets: tuple[tuple[float, float], ...]
    seed: int  # plant noise seed


@dataclass
class EvalSpec:
    """Everything that defines an evaluation (picklable: it travels to the workers)."""

    scenario: object  # mapless.plant.scenario.Scenario
    policy: str | None = None  # .onnx path (when planner is None)
    planner: str | None = None  # "vfh", "apf"
    planner_params: dict | None = None
    episodes: int = 100
    seed: int = 0
    jitter_m: float = 1.0
    jitter_deg: float = 5.0
    sonar_noise_std: float = 0.1
    ins_pos_std: float = 0.0
    ins_psi_std: float = 0.0
    ins_vel_std: float = 0.0
    ins_r_std: float = 0.0
    record: int = 0  # keep the trajectories of the first `record` episodes
    optimum: bool = True  # compute the map-aware optimum
    optimum_episodes: int = 50  # per-episode optimum (random starts/targets): for this many episodes
    clearance_m: float | None = None  # optimum clearance (default: the shell radius)
    controller: object | None = None  # a ready Controller object (in-process runs only: tests, tuning)
    route: dict | None = None  # run controller.routing's planner in front of the controller (its overrides; {} = defaults)
    navigation: str = "routing"  # with route: "routing" (controller/routing.py) or "stack" (controller/navigation/)
    mavlink: bool = False  # sense and act through the MAVLink fields and the controller's filter, as SITL (over_mavlink.py)
    # the current the navigation stack's safety filter assumes: "estimated" (onboard's estimator)
    # or "oracle" (the scenario's true current: an ablation, not what the vehicle has)
    navigation_current: str = "estimated"

    def __post_init__(self):
        if self.navigation_current not in NAVIGATION_CURRENTS:
            raise ValueError(f"navigation_current {self.navigation_current!r}: expected one of "
                             f"{', '.join(NAVIGATION_CURRENTS)}")

    def current_seen(self) -> str:
        """Which current the navigation sees: "estimated", "oracle", or "none" (no navigation
        stack: the policy alone and the route planner take no current)."""
        return self.navigation_current if self.route is not None and self.navigation == "stack" else "none"

    def controller_name(self) -> str:
        if self.controller is not None:
            name = getattr(self.controller, "name", type(self.controller).__name__)
        else:
            name = f"planner:{self.planner}" if self.planner else f"policy:{self.policy}"
        return name + ("" if self.route is None else "+nav" if self.navigation == "stack" else "+route")


# ------------------------------------------------------------------------------ setups ---
def episode_setups(spec: EvalSpec) -> list[Setup]:
    """The setups of all episodes, from the seed alone."""
    scn = spec.scenario
    out = []
    for k, ss in enumerate(np.random.SeedSequence(int(spec.seed)).spawn(int(spec.episodes))):
        rng = np.random.default_rng(ss)
        plant_seed = int(rng.integers(0, 2**31 - 1))
        if scn.start_random or scn.start_north is None:
            pose = scn.sample_start(rng)
        else:
            pose = _jittered(scn, rng, spec.jitter_m, spec.jitter_deg)
        if scn.target_points is not None:
            targets = tuple((float(n), float(e)) for n, e in scn.target_points)
        else:
            targets = tuple(scn.sample_targets(rng, scn.target_random))
        out.append(Setup(k, tuple(float(x) for x in pose), targets, plant_seed))
    return out


def _jittered(scn, rng, jitter_m: float, jitter_deg: float) -> tuple[float, float, float]:
    base = (float(scn.start_north), float(scn.start_east), float(scn.start_heading_deg))
    if jitter_m <= 0 and jitter_deg <= 0:
        return base
    for _ in range(100):
        rad = jitter_m * math.sqrt(rng.uniform())
        ang = rng.uniform(0.0, 2 * math.pi)
        pose = (base[0] + rad * math.cos(ang), base[1] + rad * math.sin(ang), base[2] + rng.uniform(-jitter_deg, jitter_deg))
        if scn.pose_is_clear(*pose):
            return pose
    return base


# ----------------------------------------------------------------------------- helpers ---
@lru_cache(maxsize=1)
def max_speed_mps() -> float:
    """The vehicle's top surge speed through the water (full thrust, steady state), from the plant."""
    from mapless.plant.batch import BatchPlant, substeps_per

    with BatchPlant(1, {"walls": False, "obstacles": "", "world_north": 1e4, "world_east": 1e4}) as p:
        p.init()
        p.reset(np.array([0]), np.array([[5e3, 5e3, 0.0]]), np.array([0]))
        x = np.array([[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
        for _ in range(120):
            out = p.step(x, substeps_per(contract.CONTROL_PERIOD_S))
        return float(out[0, p.index["u"]])


def make_controller(spec: EvalSpec):
    from mapless.evaluation.planners import OnnxController, make_planner

    if spec.controller is not None:
        return spec.controller
    if spec.planner:
        return make_planner(spec.planner, spec.planner_params)
    return OnnxController(spec.policy)


def _plant_parameters(spec: EvalSpec) -> dict:
    scn = spec.scenario
    return {
        "world_north": scn.world_north,
        "world_east": scn.world_east,
        "walls": scn.walls,
        "obstacles": scn.obstacles_string(),
        "sonar_noise_std": spec.sonar_noise_std,
        "ins_pos_std": spec.ins_pos_std,
        "ins_psi_std": spec.ins_psi_std,
        "ins_vel_std": spec.ins_vel_std,
        "ins_r_std": spec.ins_r_std,
    }


@dataclass
class _Lane:
    setup: Setup
    target_index: int = 0
    steps: int = 0
    steps_on_target: int = 0
    distance: float = 0.0
    leg_start_step: int = 0
    leg_start_dist: float = 0.0
    leg_time: list = field(default_factory=list)
    leg_dist: list = field(default_factory=list)
    traj: list | None = None
    tracked: int | None = None  # steps the route planner's tracker flew (None: no planner)
    navigation: dict | None = None  # the navigation stack's states and transitions (None: not flown through it)


class PlantView:
    """`lanes` vehicles' sensing and actuation on the batch path as the plant gives them (no
    link: MavlinkView's counterpart); with `estimate_current` their current estimators, fed as
    the controller feeds its own: each INS sample at its time, each command applied."""

    def __init__(self, lanes: int, estimate_current: bool = False):
        # one batched filter for the block's lanes: each lane's numbers are a one-vehicle filter's
        self.estimators = BatchCurrentEstimator(lanes) if estimate_current else None

    def start(self, lanes) -> None:
        """New episodes on `lanes`: their estimators start from still water."""
        if self.estimators is not None:
            self.estimators.reset(list(lanes))

    def sense(self, sonar, ins, steps) -> tuple[np.ndarray, np.ndarray]:
        """The sonar and INS rows unchanged; `steps` as MavlinkView.sense's."""
        if self.estimators is not None:
            rows = [i for i, k in enumerate(steps) if k is not None]
            if rows:
                t = np.array([steps[i] * contract.CONTROL_PERIOD_S for i in rows])
                self.estimators.update(t, np.asarray(ins, dtype=np.float64)[rows], rows)
        return sonar, ins

    def act(self, actions, running=None) -> np.ndarray:
        """The actions the thrusters get (clipped to their ranges), told to the estimators of
        the `running` lanes (None for an idle lane; default all)."""
        applied = contract.clip_action(actions)
        if self.estimators is not None:
            rows = [i for i in (range(len(applied)) if running is None else running) if i is not None]
            if rows:
                cmd = np.asarray(applied, dtype=np.float64)[rows]
                self.estimators.command(cmd[:, 0], cmd[:, 1], rows)
        return applied

    def current(self, lane: int) -> tuple[float, float]:
        n, e = self.estimators.x[lane, 1:3]
        return float(n), float(e)


# ---------------------------------------------------------------------------- one block ---
def run_block(spec: EvalSpec, setups: list[Setup], progress: Callable[[int], None] | None = None) -> list[EpisodeResult]:
    """Run `setups` on min(LANES, len) vehicles; a lane whose episode ends takes the next one."""
    from mapless.plant.batch import INPUT_NAMES, BatchPlant, substeps_per

    scn = spec.scenario
    ctrl = make_controller(spec)
    lanes = min(LANES, len(setups))
    queue = deque(setups)
    plant = BatchPlant(lanes, _plant_parameters(spec))
    plant.init()
    ix = plant.index
    c_ins = [ix[k] for k in ("ins_north", "ins_east", "ins_psi", "ins_u", "ins_v", "ins_r")]
    c_n, c_e = ix["north"], ix["east"]
    c_col, c_reach, c_minc = ix["collided"], ix["target_reached"], ix["min_clearance"]
    sonar_cols = plant.sonar_columns
    substeps = substeps_per(contract.CONTROL_PERIOD_S)
    inputs = np.zeros((lanes, len(INPUT_NAMES)))
    state: list[_Lane | None] = [None] * lanes
    results: list[EpisodeResult] = []
    max_steps = int(scn.max_steps_per_target)
    stack = spec.route is not None and spec.navigation == "stack"  # controller/navigation/ instead of routing.py
    seen = spec.current_seen()
    oracle = (scn.current_north, scn.current_east) if seen == "oracle" else (0.0, 0.0)
    autonomy = build_autonomy(spec.route, lanes, fence=scenario_fence(scn), navigation=spec.navigation, current=oracle)
    settings = autonomy.settings
    tracker = settings.route is not None and settings.route.track_after_ticks > 0  # count the steps it flies
    estimate = seen == "estimated"
    # the contract's optional inputs the policy takes, fed as the controller feeds them
    # (Controller.policy_observation): each lane's current estimate and its last applied command
    taken = tuple(getattr(ctrl, "inputs", ()))
    estimators = estimate or "current_estimate" in taken
    view = MavlinkView(lanes, estimate_current=estimators) if spec.mavlink else PlantView(lanes, estimate_current=estimators)

    def start(idx: list[int]) -> None:
        poses, seeds = [], []
        for i in idx:
            s = queue.popleft()
            lane = _Lane(s)
            if s.index < spec.record:
                lane.traj = []
            state[i] = lane
            tn, te = s.targets[0]
            inputs[i] = (0.0, 0.0, scn.current_north, scn.current_east, tn, te, scn.target_radius)
            poses.append((s.pose[0], s.pose[1], math.radians(s.pose[2])))
            seeds.append(s.seed)
        plant.reset(np.asarray(idx), np.asarray(poses), np.asarray(seeds))
        ctrl.reset(idx)
        autonomy.start(idx, fence=scenario_fence(scn))
        view.start(idx)

    start(list(range(lanes)))
    out = plant.outputs(inputs).copy()
    for i in range(lanes):
        if state[i].traj is not None:
            state[i].traj.append((out[i, c_n], out[i, c_e]))
    while any(s is not None for s in state):
        running = [i if s is not None else None for i, s in enumerate(state)]
        sonar, ins = view.sense(out[:, sonar_cols], out[:, c_ins], [s.steps if s is not None else None for s in state])
        n, e, psi, u, v, r = ins.T
        obs = autonomy.observe(sonar, n, e, psi, u, v, r, inputs[:, 4:6], running)
        if taken:
            cur = np.array([view.current(i) for i in range(lanes)]) if "current_estimate" in taken else None
            obs = contract.add_optional_inputs(obs, taken, psi, cur, inputs[:, 0:2])
        policy_act = ctrl.act(obs)
        if estimate:  # as the controller: the safety filter assumes this tick's estimate
            for i in running:
                if i is not None:
                    autonomy.set_current(view.current(i), i)
        act = autonomy.command(policy_act, n, e, psi, u, running)
        if tracker:
            for i, s in enumerate(state):
                if s is not None:
                    s.tracked = (s.tracked or 0) + int(autonomy.navigators[i].tracking)
        inputs[:, 0:2] = view.act(act, running)
        for i, s in enumerate(state):
            if s is None:
                inputs[i, 0:2] = 0.0
        prev = out[:, [c_n, c_e]].copy()
        out = plant.step(inputs, substeps).copy()
        step_len = np.hypot(out[:, c_n] - prev[:, 0], out[:, c_e] - prev[:, 1])
        ended = []
        for i, s in enumerate(state):
            if s is None:
                continue
            s.steps += 1
            s.steps_on_target += 1
            s.distance += float(step_len[i])
            if s.traj is not None:
                s.traj.append((out[i, c_n], out[i, c_e]))
            collided = out[i, c_col] > 0.5
            outcome = None
            if collided:
                outcome = "collision"
            elif out[i, c_reach] > 0.5:
                s.leg_time.append((s.steps - s.leg_start_step) * contract.CONTROL_PERIOD_S)
                s.leg_dist.append(s.distance - s.leg_start_dist)
                s.leg_start_step, s.leg_start_dist = s.steps, s.distance
                s.target_index += 1
                s.steps_on_target = 0
                if s.target_index >= len(s.setup.targets):
                    outcome = "success"
                else:
                    inputs[i, 4:6] = s.setup.targets[s.target_index]
            if outcome is None and s.steps_on_target >= max_steps:
                outcome = "timeout"
            if outcome is not None:
                if stack:
                    s.navigation = autonomy.navigators[i].summary(since_reset=True)  # this episode's
                results.append(_result(spec, s, outcome, float(out[i, c_minc])))
                ended.append(i)
        if ended:
            if progress:
                progress(len(ended))
            for i in ended:
                state[i] = None
            refill = ended[: len(queue)]
            if refill:
                start(refill)
                out = plant.outputs(inputs).copy()
                for i in refill:
                    if state[i].traj is not None:
                        state[i].traj.append((out[i, c_n], out[i, c_e]))
    plant.close()
    results.sort(key=lambda r: r.index)
    return results


def _result(spec: EvalSpec, s: _Lane, outcome: str, min_clearance: float) -> EpisodeResult:
    setup = s.setup
    res = EpisodeResult(
        index=setup.index,
        outcome=outcome,
        steps=s.steps,
        time_s=s.steps * contract.CONTROL_PERIOD_S,
        distance_m=s.distance,
        targets_reached=s.target_index if outcome != "success" else len(setup.targets),
        n_targets=len(setup.targets),
        min_clearance_m=min_clearance,
        leg_time_s=s.leg_time,
        leg_distance_m=s.leg_dist,
        start=setup.pose,
        targets=[tuple(t) for t in setup.targets],
        seed=setup.seed,
        trajectory=np.asarray(s.traj) if s.traj is not None else None,
        tracked_steps=s.tracked,
        navigation=s.navigation,
    )
    return res


def episode_optimum(scn, targets, start, clearance_m=None) -> float:
    """The optimum of one episode's route (cached on the geometry: the same setups of another
    controller or another current cost nothing)."""
    return _episode_optimum(scn.world_north, scn.world_east, scn.walls, scn.obstacles_string(),
                            tuple(tuple(float(x) for x in t) for t in targets), (float(start[0]), float(start[1])),
                            clearance_m)


@lru_cache(maxsize=4096)
def _episode_optimum(world_north, world_east, walls, obstacles, targets, start, clearance_m) -> float:
    from mapless.plant.shortest_path import shortest_path

    params = {"world_north": world_north, "world_east": world_east, "walls": walls, "obstacles": obstacles}
    total, here = 0.0, start
    for t in targets:
        length, _ = shortest_path(params, here, t, clearance_m)
        total += length
        here = t
    return total


def _per_episode_optimum(spec: EvalSpec) -> bool:
    scn = spec.scenario
    return scn.target_points is None or scn.start_random or scn.start_north is None


# --------------------------------------------------------------------------- the whole run ---
_PROGRESS_QUEUE = None


def _init_worker(queue) -> None:
    global _PROGRESS_QUEUE
    _PROGRESS_QUEUE = queue
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def _worker_block(spec: EvalSpec, setups: list[Setup]) -> list[EpisodeResult]:
    q = _PROGRESS_QUEUE
    return run_block(spec, setups, (lambda k: q.put(k)) if q is not None else None)


def default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def evaluate(spec: EvalSpec, workers: int | None = None, progress: bool = False,
             executor=None) -> tuple[dict, list[EpisodeResult]]:
    """Run the evaluation; returns (summary dict, per-episode results in episode order).

    `executor` (a concurrent.futures.Executor, e.g. mapless.evaluation.ray_backend's for a Ray
    cluster) runs the same blocks instead of local worker processes: the results are the same."""
    setups = episode_setups(spec)
    blocks = [setups[i : i + BLOCK] for i in range(0, len(setups), BLOCK)]
    workers = default_workers() if workers is None else max(1, int(workers))
    workers = min(workers, len(blocks)) if blocks else 1
    if spec.controller is not None:
        if executor is not None:
            raise ValueError("a ready controller object runs in this process only, not on an executor")
        workers = 1  # an object cannot travel to the workers
    make_controller(spec)  # a bad policy file or planner fails here, before any worker starts
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(setups), unit="ep", desc=f"eval {spec.scenario.name}", leave=False)
    results: list[EpisodeResult] = []
    try:
        if executor is not None:
            results += _run_on(executor, spec, blocks, bar)
        elif workers == 1:
            for b in blocks:
                results += run_block(spec, b, bar.update if bar else None)
        else:
            import multiprocessing as mp
            import queue as queue_mod
            from concurrent.futures import ProcessPoolExecutor, wait

            ctx = mp.get_context("spawn")
            q = ctx.Queue()
            with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker, initargs=(q,)) as pool:
                futures = [pool.submit(_worker_block, spec, b) for b in blocks]
                pending = set(futures)
                try:
                    while pending:
                        done, pending = wait(pending, timeout=0.2)
                        try:
                            while True:
                                k = q.get_nowait()
                                if bar:
                                    bar.update(k)
                        except queue_mod.Empty:
                            pass
                    for f in futures:
                        results += f.result()
                except BaseException:  # Ctrl-C or a failed block: do not start the remaining blocks
                    pool.shutdown(wait=False, cancel_futures=True)
                    raise
    finally:
        if bar:
            bar.close()
    results.sort(key=lambda r: r.index)
    if spec.optimum and _per_episode_optimum(spec):
        for r in results[: spec.optimum_episodes]:
            r.optimum_m = episode_optimum(spec.scenario, r.targets, r.start[:2], spec.clearance_m)
    summary = summarize_run(spec, results)
    return summary, results


def _run_on(executor, spec: EvalSpec, blocks: list[list[Setup]], bar) -> list[EpisodeResult]:
    """The blocks on a caller's executor; the bar moves on by a block as each one ends (a task
    elsewhere cannot report its episodes one by one), and the first failed block stops the run."""
    from concurrent.futures import FIRST_COMPLETED, wait

    futures = {executor.submit(run_block, spec, b): len(b) for b in blocks}
    pending = set(futures)
    try:
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                f.result()
                if bar:
                    bar.update(futures[f])
    except BaseException:
        executor.shutdown(wait=False, cancel_futures=True)
        raise
    return [r for f in futures for r in f.result()]


def fixed_optimum(spec: EvalSpec):
    """The map-aware optimum from the file's start through its fixed targets (None if random)."""
    if not spec.optimum or _per_episode_optimum(spec):
        return None
    scn = spec.scenario
    return _fixed_route(scn.world_north, scn.world_east, scn.walls, scn.obstacles_string(), scn.target_points,
                        (scn.start_north, scn.start_east), spec.clearance_m)


@lru_cache(maxsize=64)
def _fixed_route(world_north, world_east, walls, obstacles, targets, start, clearance_m):
    from mapless.plant.shortest_path import Route, shortest_path

    params = {"world_north": world_north, "world_east": world_east, "walls": walls, "obstacles": obstacles}
    legs, pts, here = [], [np.asarray([start], dtype=float)], start
    for t in targets:
        length, p = shortest_path(params, here, t, clearance_m)
        legs.append(length)
        pts = None if (p is None or pts is None) else pts + [p[1:]]
        here = t
    return Route(float(sum(legs)), legs, np.concatenate(pts) if pts is not None else None,
                 clearance_m if clearance_m is not None else 0.0)


def summarize_run(spec: EvalSpec, results: list[EpisodeResult]) -> dict:
    from mapless.plant.native import variable
    from mapless.plant.scenario import vehicle_dimensions

    scn = spec.scenario
    opt = fixed_optimum(spec)
    speed = max_speed_mps()
    fixed_length = opt.length_m if opt else None
    # OT as BARN defines it: the optimum at top speed through the water, the current ignored
    # (metrics module doc); every episode of a fixed route shares the route's optimum
    set_optimum_times(results, speed, fixed_length)
    summary = summarize(results, optimum_m=fixed_length, max_speed_mps=speed)
    drift = math.hypot(scn.current_north, scn.current_east)
    if drift > 0 and summary.get("optimum_m"):
        summary["optimum_time_lower_bound_s"] = summary["optimum_m"] / (speed + drift)
    clearance = spec.clearance_m if spec.clearance_m is not None else float(variable("shell_radius").start)
    if opt is not None and not opt.feasible:
        summary["optimum_m"] = None
        summary["optimum_feasible"] = False  # a leg has no path with the clearance: no lower bound
    if summary.get("optimum_m") is not None:
        summary["optimum_clearance_m"] = clearance
        # a rigorous lower bound: the hull touches a target when its centre is within r + L/2
        rho = scn.target_radius + vehicle_dimensions()["length"] / 2
        n_t = max(1, summary["n_targets"])
        summary["optimum_lower_bound_m"] = max(0.0, summary["optimum_m"] - (2 * n_t - 1) * rho)
        if opt is not None:
            summary["optimum_legs_m"] = [float(x) for x in opt.legs_m]
    summary.update(
        {
            "scenario": scn.name,
            "scenario_file": str(scn.path) if scn.path else None,
            "controller": spec.controller_name(),
            "seed": spec.seed,
            "current": [scn.current_north, scn.current_east],
            "navigation_current": spec.current_seen(),  # which current the safety filter assumed
            "jitter_m": spec.jitter_m,
            "jitter_deg": spec.jitter_deg,
            "sonar_noise_std_m": spec.sonar_noise_std,
            "max_steps_per_target": scn.max_steps_per_target,
            "max_speed_mps": speed,
        }
    )
    return summary
