"""`mapless eval --suite generalisation`: several controllers on one fixed set of held-out
generated worlds, per world family, side by side.

The suite is fixed in code, so everyone evaluates on the same worlds:

* families: every family of mapless.worlds (bars, rocks, piers, slalom, traps, mixed);
* worlds: WORLDS_PER_FAMILY (10) per family, world seeds WORLD_SEED0 .. WORLD_SEED0 + 9
  (900000-900009) in every family (the family enters the world's SeedSequence through its
  name, so equal seeds in two families are unrelated worlds). All are below
  mapless.worlds.HELD_OUT_SEEDS (1,000,000): training samplers only draw seeds at or above it,
  and the baseline was tuned on seeds 2000-2102;
* each world: N_TARGETS (3) fixed targets, in order, with the generator's step budget
  (episode.max_steps_per_target = max(500, 2 x the optimal longest leg at 1.2 m/s));
* episodes: `episodes_per_family` spread over the family's worlds in order (world j gets
  n // 10 episodes, one more for j < n % 10); world j's episodes are those of `mapless eval`
  on that world with seed episode_seed(seed, family, j): start jitter (1 m, 5 deg) and sonar
  noise (0.1 m) drawn from SeedSequence(that seed).spawn(n)[k], so a smaller run's episodes
  on a world are the first episodes of a larger run's.

Per family and controller: success, collision and timeout rates with 95 % Wilson intervals
(mapless.evaluation.metrics.summarize over all the family's episodes), the mean number of
targets reached (of 3), and the distance of the successful episodes as a ratio to the
map-aware optimum of their world (mapless.plant.shortest_path from the world's start through
its targets, 0.5 m clearance; computed once per world and shared by every controller).
Speed (issue 23, the BARN challenge's measures; metrics module doc): the mean time over the
optimum time of the successful episodes (OT: the world's optimum at top speed through the
water) and the mean BARN score of all episodes, success x OT / clip(AT, 2 OT, 8 OT).
Episodes on one world are strongly correlated, so each rate also gets a 95 % interval over the
family's worlds (`*_ci95_worlds`, see world_intervals), the honest one for "this kind of world".
"""
from __future__ import annotations

import datetime as _dt
import math
import os
import time
import zlib
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from mapless.errors import UserError

SUITE_VERSION = 1  # bump when the worlds, their episodes or the metrics change
WORLDS_PER_FAMILY = 10
WORLD_SEED0 = 900_000
# name: (first world seed, worlds per family). "generalisation" is the held-out measure of
# record; "wide" is held out too (seeds 910000-910199, never looked at while tuning): 200 worlds
# per family, one episode each, because a world's episodes fail or succeed together and a
# family's rate over 10 worlds hinges on one hard world (its interval over worlds is wide);
# "development" (seeds 700000+, never the suites' nor training's) is where controllers and the
# route planner are tuned: many worlds, one episode each
SUITE_WORLDS = {"generalisation": (WORLD_SEED0, WORLDS_PER_FAMILY), "wide": (910_000, 200),
                "development": (700_000, 60)}
SUITES = tuple(SUITE_WORLDS)
N_TARGETS = 3
DEFAULT_EPISODES_PER_FAMILY = 200
RATE_KEYS = ("success", "collision", "timeout")
SUMMARY_KEYS = (  # what the JSON keeps per family and controller (metrics.summarize's names)
    "episodes", "success_rate", "collision_rate", "timeout_rate", "success_ci95", "collision_ci95", "timeout_ci95",
    "successes", "collisions", "timeouts", "targets_reached_mean", "n_targets", "distance_ratio_to_optimum",
    "mean_distance_m", "std_distance_m", "mean_time_s", "std_time_s", "optimum_m", "min_clearance_m",
    "mean_min_clearance_m", "per_target", "tracked_step_share", "tracked_episodes",
    "mean_time_over_optimum", "std_time_over_optimum", "mean_barn_score", "barn_episodes",
)


def world_seeds(suite: str = "generalisation") -> tuple[int, ...]:
    """The suite's world seeds (the same in every family), all below HELD_OUT_SEEDS."""
    seed0, n = SUITE_WORLDS[suite]
    return tuple(range(seed0, seed0 + n))


def suite_families() -> list[str]:
    from mapless.worlds import family_names

    return family_names()


@lru_cache(maxsize=256)
def suite_world(family: str, seed: int):
    """One of the suite's worlds (a Scenario with a fixed start and N_TARGETS targets)."""
    from mapless.worlds import generate_world

    return generate_world(family, int(seed), N_TARGETS)


def episodes_per_world(episodes_per_family: int, worlds: int = WORLDS_PER_FAMILY) -> list[int]:
    """How many of a family's episodes each of its worlds gets (in world order)."""
    q, r = divmod(int(episodes_per_family), int(worlds))
    return [q + (1 if j < r else 0) for j in range(worlds)]


def episode_seed(seed: int, family: str, world_index: int) -> int:
    """The `mapless eval` seed of world `world_index`'s episodes in `family`."""
    ss = np.random.SeedSequence(entropy=int(seed), spawn_key=(zlib.crc32(family.encode()), int(world_index)))
    return int(ss.generate_state(1, dtype=np.uint32)[0])


# ------------------------------------------------------------------------- controllers ---
@dataclass
class SuiteController:
    name: str  # the column's name: "default", a policy file's stem, or the planner's name
    kind: str  # "policy" or "planner"
    what: str  # the .onnx path or the planner name
    info: dict = field(default_factory=dict)
    route: dict | None = None  # flown through the onboard route planner (controller/routing.py), with these overrides
    navigation: str = "routing"  # with route: "stack" flies through controller/navigation/ instead

    def spec_kwargs(self) -> dict:
        kw = {"policy": self.what, "planner": None} if self.kind == "policy" else {"policy": None, "planner": self.what}
        kw["route"] = dict(self.route) if self.route is not None else None
        kw["navigation"] = self.navigation
        return kw


def resolve_controllers(policies=(), planners: str | None = "vfh", default_policy: bool = True,
                        route: dict | None = None, nav_stack: bool = False) -> list[SuiteController]:
    """The suite's columns: the shipped policy (unless `default_policy` is False), every file of
    `policies` (--policy, repeatable), then the planners (--planner, comma-separated; 'none'
    for none); with `route` (the planner's overrides, {} for its defaults), each followed by the
    same controller flown through the route planner (a column NAME+route). Every policy is
    loaded and checked here (PolicyError: a UserError naming it)."""
    from mapless.controller.policy import DEFAULT_POLICY, load_policy
    from mapless.controller.contract import CONTROLLER_INPUTS
    from mapless.evaluation.planners import PLANNERS

    out: list[SuiteController] = []
    names: set[str] = set()

    def unique(name: str) -> str:
        base, k = name, 2
        while name in names:
            name, k = f"{base}-{k}", k + 1
        names.add(name)
        return name

    def add_policy(path: Path, name: str) -> None:
        pol = load_policy(path, supplies=CONTROLLER_INPUTS)  # run_block feeds them as the controller does
        info = {"path": shown_path(path), "recurrent": pol.recurrent,
                "state": [{"input": i, "output": o, "shape": list(sh)} for i, o, sh in pol.state_pairs],
                "metadata": {k: v for k, v in pol.metadata.items()
                             if k in ("mapless.curriculum", "mapless.steps", "mapless.scenario", "mapless.seed",
                                      "mapless.random_current", "mapless.source", "mapless.route")}}
        out.append(SuiteController(unique(name), "policy", str(path), info))

    if default_policy:
        if not DEFAULT_POLICY.is_file():
            raise UserError(f"the shipped policy {DEFAULT_POLICY} is not there: pass --no-default-policy "
                            "(with --policy FILE.onnx or --planner vfh)")
        add_policy(DEFAULT_POLICY, "default")
    for p in policies or ():
        path = Path(p)
        if not path.is_file():
            raise UserError(f"--policy {p}: no such file")
        add_policy(path, path.stem)
    text = "vfh" if planners is None else str(planners)
    for pl in [t.strip().lower() for t in text.split(",") if t.strip()]:
        if pl == "none":
            continue
        if pl not in PLANNERS:
            raise UserError(f"--planner {planners}: unknown planner {pl!r} (known: {', '.join(sorted(PLANNERS))}, "
                            "or none)")
        out.append(SuiteController(unique(pl), "planner", pl, {"planner": pl, "tuned": True}))
    if not out:
        raise UserError("--planner none with --no-default-policy and no --policy: nothing to evaluate")
    if route is not None or nav_stack:
        from mapless.controller.navigation.config import NavigationConfig
        from mapless.controller.routing import config_from

        overrides = dict(route or {})
        routed = []
        for c in out:
            routed.append(c)
            if route is not None:
                info = dict(c.info, route=config_from(overrides).to_dict())
                routed.append(SuiteController(unique(c.name + "+route"), c.kind, c.what, info, route=overrides))
            if nav_stack:
                info = dict(c.info, navigation=NavigationConfig().to_dict())
                routed.append(SuiteController(unique(c.name + "+nav"), c.kind, c.what, info, route={}, navigation="stack"))
        out = routed
    return out


def shown_path(path) -> str:
    """A path as the JSON records it: relative to the checkout (or the working directory) when inside it."""
    p = Path(path).resolve()
    for base in (Path(__file__).resolve().parents[2], Path.cwd()):
        try:
            return str(p.relative_to(base))
        except ValueError:
            continue
    return str(p)


# ------------------------------------------------------------------------------ tasks ---
def _world_task(family: str, seed: int, optimum: bool):
    """Generate one world and its map-aware optimum (route length, m; None when skipped or infeasible)."""
    from mapless.evaluation.runner import EvalSpec, fixed_optimum

    scn = suite_world(family, seed)
    opt = None
    if optimum:
        route = fixed_optimum(EvalSpec(scn))
        opt = float(route.length_m) if route is not None and route.feasible and math.isfinite(route.length_m) else None
    return scn, opt


def _block_task(spec, setups):
    from mapless.evaluation.runner import run_block

    return run_block(spec, setups)


def _init_worker() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def check_episodes_per_family(value) -> int:
    """--episodes-per-family as a positive whole number (UserError naming the flag otherwise)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise UserError(f"--episodes-per-family {value}: not a number (a positive whole number, e.g. 200)") from None
    if not math.isfinite(v) or not v.is_integer() or v < 1:
        raise UserError(f"--episodes-per-family {value}: must be a positive whole number, e.g. 200")
    return int(v)


def run_suite(controllers: list[SuiteController], episodes_per_family: int = DEFAULT_EPISODES_PER_FAMILY,
              seed: int = 0, workers: int | None = 1, families=None, sonar_noise_std: float = 0.1,
              jitter_m: float = 1.0, jitter_deg: float = 5.0, optimum: bool = True, progress: bool = False,
              suite: str = "generalisation", executor=None) -> dict:
    """Run the suite; returns the JSON document (see docs/evaluation.md for its keys).

    `families` (default: all) restricts the run to some families (the document says so).
    `executor` (a concurrent.futures.Executor, e.g. mapless.evaluation.ray_backend's for a Ray
    cluster) runs the same tasks instead of local worker processes; `workers` is then only
    recorded."""
    from mapless.evaluation.metrics import set_optimum_times, summarize
    from mapless.evaluation.runner import EvalSpec, default_workers, episode_setups, max_speed_mps

    if suite not in SUITES:
        raise UserError(f"--suite {suite}: unknown suite (known: {', '.join(SUITES)})")
    episodes_per_family = check_episodes_per_family(episodes_per_family)
    all_families = suite_families()
    fams = list(all_families) if families is None else list(families)
    for f in fams:
        if f not in all_families:
            raise UserError(f"unknown world family {f!r} (families: {', '.join(all_families)})")
    if not controllers:
        raise UserError("no controller to evaluate")
    seeds = world_seeds(suite)
    counts = episodes_per_world(episodes_per_family, len(seeds))
    used = [(f, j, seeds[j], counts[j]) for f in fams for j in range(len(seeds)) if counts[j] > 0]
    workers = default_workers() if workers is None else max(1, int(workers))
    t0 = time.perf_counter()

    bar = None
    if progress:
        from tqdm import tqdm

        # one unit per world generated, one per episode run
        bar = tqdm(total=len(used) + len(fams) * episodes_per_family * len(controllers), unit="ep",
                   desc=f"suite {suite}", leave=False)

    def specs_for(world_list):
        tasks = []
        for (f, j, ws, n), (scn, _) in zip(used, world_list):
            for c in controllers:
                spec = EvalSpec(scn, episodes=n, seed=episode_seed(seed, f, j), jitter_m=jitter_m,
                                jitter_deg=jitter_deg, sonar_noise_std=sonar_noise_std, optimum=False,
                                **c.spec_kwargs())
                tasks.append(((f, j, c.name), spec, episode_setups(spec)))
        return tasks

    block_results: dict = {}
    try:
        if workers == 1 and executor is None:
            world_list = []
            for f, j, ws, n in used:
                world_list.append(_world_task(f, ws, optimum))
                if bar:
                    bar.update(1)
            for key, spec, setups in specs_for(world_list):
                block_results[key] = _block_task(spec, setups)
                if bar:
                    bar.update(len(setups))
        else:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            pool = executor if executor is not None else ProcessPoolExecutor(
                workers, mp_context=mp.get_context("spawn"), initializer=_init_worker)
            with pool:
                try:
                    wf = [pool.submit(_world_task, f, ws, optimum) for f, j, ws, n in used]
                    world_list = []
                    for fut in wf:
                        world_list.append(fut.result())
                        if bar:
                            bar.update(1)
                    tasks = specs_for(world_list)
                    # longest first (slalom and piers worlds run longest), so the pool ends together
                    order = sorted(range(len(tasks)), key=lambda k: -tasks[k][1].scenario.max_steps_per_target)
                    futs = {k: pool.submit(_block_task, tasks[k][1], tasks[k][2]) for k in order}
                    for k in order:
                        block_results[tasks[k][0]] = futs[k].result()
                        if bar:
                            bar.update(len(tasks[k][2]))
                except BaseException:
                    pool.shutdown(wait=False, cancel_futures=True)
                    raise
    finally:
        if bar:
            bar.close()

    speed = max_speed_mps()
    worlds_doc: dict = {f: [] for f in fams}
    for (f, j, ws, n), (scn, opt) in zip(used, world_list):
        worlds_doc[f].append({"index": j, "seed": ws, "name": scn.name, "episodes": n,
                              "episode_seed": episode_seed(seed, f, j), "n_targets": scn.n_targets,
                              "max_steps_per_target": int(scn.max_steps_per_target), "optimum_m": opt,
                              "obstacles": len(scn.obstacles)})
    opt_of = {(f, j): opt for (f, j, _, _), (_, opt) in zip(used, world_list)}
    results: dict = {}
    episodes_doc: list = []
    for c in controllers:
        per_family: dict = {}
        everything = []
        for f in fams:
            fam_results = []
            for (ff, j, ws, n) in used:
                if ff != f:
                    continue
                res = block_results[(f, j, c.name)]
                for r in res:
                    r.optimum_m = opt_of[(f, j)]
                set_optimum_times(res, speed)  # OT: the world's optimum at top speed through the water
                for r in res:
                    episodes_doc.append({"controller": c.name, "family": f, "world_seed": ws, "index": r.index,
                                         "seed": r.seed, "outcome": r.outcome, "steps": r.steps,
                                         "targets_reached": r.targets_reached, "distance_m": r.distance_m,
                                         "min_clearance_m": r.min_clearance_m, "time_s": r.time_s,
                                         "optimum_time_s": r.optimum_time_s,
                                         "time_over_optimum": r.time_over_optimum, "barn_score": r.barn_score,
                                         **({"navigation": r.navigation} if r.navigation is not None else {})})
                fam_results += res
            s = summarize(fam_results)
            entry = {k: s.get(k) for k in SUMMARY_KEYS}
            entry["optimum_time_s"] = s["optimum_m"] / speed if s.get("optimum_m") else None
            entry["worlds"] = _per_world(fam_results, worlds_doc[f])
            entry.update(world_intervals(entry["worlds"]))
            per_family[f] = entry
            everything += fam_results
        s = summarize(everything)
        all_entry = {k: s.get(k) for k in SUMMARY_KEYS if k != "per_target"}
        per_family["all"] = all_entry
        results[c.name] = per_family
    _common_world_ratios(results, fams, controllers, episodes_doc, opt_of, used)

    return {
        "suite": suite,
        "suite_version": SUITE_VERSION,
        "generator_version": _generator_version(),
        "held_out_seeds": _held_out(),
        "families": fams,
        "complete": fams == list(all_families),
        "worlds_per_family": len(seeds),
        "world_seeds": list(seeds),
        "n_targets": N_TARGETS,
        "episodes_per_family": episodes_per_family,
        "episodes_per_world": counts,
        "seed": int(seed),
        "sonar_noise_std_m": sonar_noise_std,
        "jitter_m": jitter_m,
        "jitter_deg": jitter_deg,
        "optimum": bool(optimum),
        "optimum_clearance_m": _shell_radius() if optimum else None,
        "controllers": [{"name": c.name, "kind": c.kind, **c.info} for c in controllers],
        "worlds": worlds_doc,
        "results": results,
        "episode_results": episodes_doc,
        "run": {"wall_s": round(time.perf_counter() - t0, 2), "workers": workers,
                "date": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")},
    }


def _per_world(results, worlds) -> list[dict]:
    """Compact per-world rows (which worlds a controller fails): successes etc. by world seed."""
    out, k = [], 0  # results are in world order: split them by the worlds' episode counts
    for w in worlds:
        rs = results[k : k + w["episodes"]]
        k += w["episodes"]
        ok = [r for r in rs if r.outcome == "success"]
        out.append({"seed": w["seed"], "episodes": len(rs), "successes": len(ok),
                    "collisions": sum(r.outcome == "collision" for r in rs),
                    "timeouts": sum(r.outcome == "timeout" for r in rs),
                    "targets_reached_mean": float(np.mean([r.targets_reached for r in rs])) if rs else None})
    return out


def _common_world_ratios(results, fams, controllers, episodes_doc, opt_of, used) -> None:
    """distance_ratio_common_worlds: each controller's distance / optimum over the family's worlds
    that *every* controller solved in every episode (`common_worlds` of them), so that the
    columns compare the same worlds; None where there is no such world."""
    opt_by_seed = {(f, ws): opt_of[(f, j)] for f, j, ws, _ in used}
    for f in fams:
        rows = {c.name: results[c.name][f]["worlds"] for c in controllers}
        seeds = [w["seed"] for w in next(iter(rows.values()))]
        common = {s for k, s in enumerate(seeds)
                  if all(r[k]["episodes"] > 0 and r[k]["successes"] == r[k]["episodes"] for r in rows.values())}
        for c in controllers:
            ratios = [e["distance_m"] / opt_by_seed[(f, e["world_seed"])] for e in episodes_doc
                      if e["controller"] == c.name and e["family"] == f and e["world_seed"] in common
                      and opt_by_seed[(f, e["world_seed"])]]
            results[c.name][f]["common_worlds"] = len(common)
            results[c.name][f]["distance_ratio_common_worlds"] = float(np.mean(ratios)) if ratios else None


def world_intervals(worlds: list[dict]) -> dict:
    """95 % intervals that take the worlds, not the episodes, as the sample.

    Episodes on one world are strongly correlated (the start jitter and the sonar noise are
    small; a deterministic policy mostly does the same thing on every episode of a world), so
    the Wilson interval over episodes, which assumes independent episodes, is too narrow for
    "how does it do on this kind of world". This is the Wilson interval with the m worlds as
    the trials, each counting its own rate (k = sum of the per-world rates, n = m): exact when
    every episode on a world ends alike, conservative otherwise. None when no world ran."""
    from mapless.evaluation.metrics import wilson_interval

    rows = [w for w in worlds if w["episodes"] > 0]
    out = {}
    for key, count in (("success", "successes"), ("collision", "collisions"), ("timeout", "timeouts")):
        if not rows:
            out[f"{key}_ci95_worlds"] = None
            continue
        k = float(sum(w[count] / w["episodes"] for w in rows))
        lo, hi = wilson_interval(min(k, len(rows)), len(rows))
        out[f"{key}_ci95_worlds"] = [lo, hi]
    return out


def _generator_version() -> int:
    from mapless.worlds import GENERATOR_VERSION

    return GENERATOR_VERSION


def _held_out() -> int:
    from mapless.worlds import HELD_OUT_SEEDS

    return HELD_OUT_SEEDS


def _shell_radius() -> float:
    from mapless.plant.native import variable

    return float(variable("shell_radius").start)


# ---------------------------------------------------------------------------- output ---
def _pct(v) -> str:
    return "n/a" if v is None else f"{100 * v:.0f}"


def cell_text(e: dict) -> str:
    """One table cell: success % [95 % CI], collision %, timeout %, targets reached, distance / optimum."""
    if not e or not e.get("episodes"):
        return "n/a"
    lo, hi = e["success_ci95"]
    ratio = e.get("distance_ratio_to_optimum")
    slow = e.get("mean_time_over_optimum")
    barn = e.get("mean_barn_score")
    return (f"S {_pct(e['success_rate'])} [{_pct(lo)}-{_pct(hi)}] C {_pct(e['collision_rate'])} "
            f"T {_pct(e['timeout_rate'])} tg {e['targets_reached_mean']:.2f} "
            + (f"x{ratio:.2f}" if ratio is not None else "x n/a")
            + (f" t{slow:.2f}" if slow is not None else " t n/a")
            + (f" B{barn:.3f}" if barn is not None else " B n/a"))


def speed_cell(e: dict) -> str:
    """Time over the optimum / BARN score of one family and controller, for the Markdown tables."""
    if not e or not e.get("episodes"):
        return "n/a"
    slow, barn = e.get("mean_time_over_optimum"), e.get("mean_barn_score")
    return (f"{slow:.2f}" if slow is not None else "n/a") + " / " + (f"{barn:.3f}" if barn is not None else "n/a")


def format_table(doc: dict) -> str:
    """The family x controller table as text (each cell: cell_text)."""
    names = [c["name"] for c in doc["controllers"]]
    rows = [["family"] + names]
    for f in list(doc["families"]) + ["all"]:
        rows.append([f] + [cell_text(doc["results"][n].get(f, {})) for n in names])
    widths = [max(len(r[k]) for r in rows) for k in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    for n in names:
        share = doc["results"][n].get("all", {}).get("tracked_step_share")
        if share is not None:
            lines.append(f"{n}: the route planner's tracker flew {100 * share:.2f} % of the steps "
                         f"(in {doc['results'][n]['all'].get('tracked_episodes')} episodes)")
    return "\n".join(lines)


def header_lines(doc: dict) -> list[str]:
    seeds = doc["world_seeds"]
    return [
        f"suite {doc['suite']} (version {doc['suite_version']}, world generator {doc['generator_version']}): "
        f"{len(doc['families'])} families x {doc['worlds_per_family']} worlds (seeds {seeds[0]}-{seeds[-1]}, "
        f"below {doc['held_out_seeds']}), {doc['n_targets']} targets each; {doc['episodes_per_family']} episodes "
        f"per family, seed {doc['seed']}",
        "cells: S success % [95 % Wilson CI], C collision %, T timeout %, tg mean targets reached (of "
        f"{doc['n_targets']}), x distance / map-aware optimum (successful episodes), t time / optimum time "
        "(AT / OT, successful episodes; OT = optimum / top speed through the water), B mean BARN score "
        "(success x OT / clip(AT, 2 OT, 8 OT), at most 0.5)",
        "episodes on one world are correlated: the JSON's *_ci95_worlds are the intervals over worlds",
    ]


def markdown_section(doc: dict, source: str | None = None) -> list[str]:
    """The report's "Generalisation" section from a suite document (mapless report --suite-json)."""
    names = [c["name"] for c in doc["controllers"]]
    seeds = doc["world_seeds"]
    out = ["## Generalisation: the held-out world suite", "",
           f"`mapless eval --suite {doc['suite']} --episodes-per-family {doc['episodes_per_family']} --seed "
           f"{doc['seed']}`" + (f" (from `{source}`)" if source else "") + f": {len(doc['families'])} world families of "
           f"`mapless.worlds` (generator version {doc['generator_version']}) x {doc['worlds_per_family']} worlds, world "
           f"seeds {seeds[0]}-{seeds[-1]} in every family (below {doc['held_out_seeds']:,}: never drawn by a training "
           f"sampler; the baseline was tuned on seeds 2000-2102), {doc['n_targets']} targets each in order, "
           f"{doc['episodes_per_family']} episodes per family spread over its worlds (start jitter "
           f"{doc['jitter_m']:g} m / {doc['jitter_deg']:g} deg, sonar noise {doc['sonar_noise_std_m']:g} m). "
           "Success, collision and timeout rates with their 95 % Wilson intervals over episodes and, after "
           "'worlds', the 95 % Wilson interval with the family's worlds as the trials (episodes on one world are "
           "strongly correlated, so the interval over episodes is the optimistic one for \"this kind of world\"); "
           "targets reached of "
           f"{doc['n_targets']} (mean); distance / optimum: the successful episodes' distance over their world's "
           "map-aware optimum (shortest path with the safety-shell clearance), averaged.",
           ""]
    if not doc.get("complete", True):
        out += [f"*Partial run: families {', '.join(doc['families'])} only.*", ""]
    out += ["Controllers: " + "; ".join(
        f"`{c['name']}` ({'recurrent ' if c.get('recurrent') else ''}{c['kind']}"
        + (f" `{c['path']}`" if c.get('path') else "") + ")" for c in doc["controllers"]) + ".", ""]
    for title, key in (("Success", "success"), ("Collision", "collision"), ("Timeout", "timeout")):
        out += [f"**{title} rate [95 % CI]**", "", "| Family | " + " | ".join(f"`{n}`" for n in names) + " |",
                "|---|" + "---|" * len(names)]
        for f in list(doc["families"]) + ["all"]:
            cells = []
            for n in names:
                e = doc["results"][n].get(f, {})
                if not e.get("episodes"):
                    cells.append("n/a")
                    continue
                lo, hi = e[f"{key}_ci95"]
                by_world = e.get(f"{key}_ci95_worlds")
                cells.append(f"{e[f'{key}_rate']:.3f} [{lo:.3f}, {hi:.3f}]"
                             + (f"; worlds [{by_world[0]:.2f}, {by_world[1]:.2f}]" if by_world else ""))
            out.append(f"| {'**all**' if f == 'all' else f} | " + " | ".join(cells) + " |")
        out.append("")
    out += ["**Targets reached (mean, of %d) / distance over the optimum (successful episodes)**" % doc["n_targets"], "",
            "| Family | " + " | ".join(f"`{n}`" for n in names) + " |", "|---|" + "---|" * len(names)]
    for f in list(doc["families"]) + ["all"]:
        cells = []
        for n in names:
            e = doc["results"][n].get(f, {})
            if not e.get("episodes"):
                cells.append("n/a")
                continue
            r = e.get("distance_ratio_to_optimum")
            rc = e.get("distance_ratio_common_worlds")
            cells.append(f"{e['targets_reached_mean']:.2f} / " + (f"{r:.2f}" if r is not None else "n/a")
                         + (f" ({rc:.2f} on {e['common_worlds']})" if rc is not None else ""))
        out.append(f"| {'**all**' if f == 'all' else f} | " + " | ".join(cells) + " |")
    out += ["", "The ratio averages over each controller's own successful episodes, i.e. over different worlds "
            "where the success differs; in brackets: over the worlds every controller solved in every episode "
            "(how many), the like-for-like comparison."]
    out += ["", "**Time over the optimum (successful episodes) / BARN score (all episodes)**", "",
            "| Family | " + " | ".join(f"`{n}`" for n in names) + " |", "|---|" + "---|" * len(names)]
    for f in list(doc["families"]) + ["all"]:
        out.append(f"| {'**all**' if f == 'all' else f} | "
                   + " | ".join(speed_cell(doc["results"][n].get(f, {})) for n in names) + " |")
    out += ["", "AT / OT with OT the optimum time: the world's map-aware optimum over the vehicle's top speed "
            "through the water; the BARN challenge's score success x OT / clip(AT, 2 OT, 8 OT) (at most 0.5, "
            "0 for a failure), averaged over every episode (docs/evaluation.md)."]
    out += ["", f"Episodes per family: {doc['episodes_per_family']} per controller; wall time "
            f"{doc.get('run', {}).get('wall_s', 'n/a')} s on {doc.get('run', {}).get('workers', '?')} worker(s).", ""]
    return out


def load_suite_json(path, flag: str = "--suite-json") -> dict:
    """A suite document written by `mapless eval --suite ... --json`; UserError naming `flag` otherwise."""
    import json

    p = Path(path)
    if not p.is_file():
        raise UserError(f"{flag} {path}: no such file (write one with `mapless eval --suite generalisation --json FILE`)")
    try:
        doc = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(f"{flag} {path}: not JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("suite") not in SUITES:
        raise UserError(f"{flag} {path}: not a suite result (no 'suite' key naming one of {', '.join(SUITES)}; "
                        "write one with `mapless eval --suite generalisation --json FILE`)")
    for k in ("families", "controllers", "results", "world_seeds", "episodes_per_family"):
        if k not in doc:
            raise UserError(f"{flag} {path}: key '{k}' missing (a suite JSON of another version?)")
    return doc
