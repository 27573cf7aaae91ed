"""Navigation-stack benchmark: the work of one vehicle's tick, on the plant, per search.

    mapless bench navigation [--episodes-per-family 1] [--families piers,mixed,...] [--json OUT.json]

One episode per world of the development suite (the same episodes as `mapless eval --suite development`), flown
by the shipped policy through a one-vehicle stack (the onboard case), twice: D* Lite with its
per-tick bound (stack.WORK_PER_TICK, the default) and unbounded. Per tick, look() + command():
the wall time and this thread's CPU time (the CPU time is the steadier figure on a shared
machine), p50/p90/p99/max in ms, and the share of ticks whose bounded search went on into the
next tick. Goal (issue 22): p99 <= 5 ms.

Footprint: one stack built and one tick flown towards the first target of the bundled
multi-target scenario, with its fence and without one (the 1 km open grid): the construction
and first tick's wall time, then the same traced by tracemalloc (MB held after the tick).
"""
from __future__ import annotations

import platform
import time
import tracemalloc

import numpy as np


def add_arguments(p) -> None:
    p.add_argument("--families", default="bars,rocks,piers,slalom,traps,mixed")
    p.add_argument("--episodes-per-family", type=int, default=1, help="worlds per family, one episode each")


def _run(bound, families, per_family: int) -> dict:
    from mapless.controller.navigation import stack as st
    from mapless.controller.policy import DEFAULT_POLICY
    from mapless.evaluation import suite as S
    from mapless.evaluation.runner import EvalSpec, episode_setups, run_block

    made = []
    original, original_bound = st.NavigationStack.__init__, st.WORK_PER_TICK

    def init(self, *a, **k):
        original(self, *a, **k)
        made.append(self)

    st.NavigationStack.__init__, st.WORK_PER_TICK = init, bound
    wall, cpu, unsettled, steps, outcomes = [], [], 0, 0, []
    try:
        for fam in families:
            for j in range(per_family):
                made.clear()
                scn = S.suite_world(fam, S.SUITE_WORLDS["development"][0] + j)
                spec = EvalSpec(scn, policy=str(DEFAULT_POLICY), episodes=1, seed=S.episode_seed(0, fam, j), route={},
                                navigation="stack", optimum=False)
                r = run_block(spec, episode_setups(spec))[0]
                wall += made[0].tick_s
                cpu += made[0].tick_cpu_s
                unsettled += r.navigation["unsettled_ticks"]
                steps += r.steps
                outcomes.append(r.outcome)
    finally:
        st.NavigationStack.__init__, st.WORK_PER_TICK = original, original_bound
    w, c = np.asarray(wall) * 1e3, np.asarray(cpu) * 1e3
    out = {"ticks": len(c), "successes": outcomes.count("success"), "episodes": len(outcomes),
           "unsettled_share": unsettled / max(1, steps)}
    for name, x in (("wall", w), ("cpu", c)):
        for q in (50, 90, 99):
            out[f"{name}_p{q}_ms"] = float(np.percentile(x, q))
        out[f"{name}_max_ms"] = float(x.max())
    return out


def footprint() -> dict:
    from mapless.controller.navigation.planner import grid_tables
    from mapless.controller.navigation.stack import NavigationStack
    from mapless.plant.scenario import load_scenario, scenario_fence

    scn = load_scenario("multi-target")
    start, target = (scn.start_north, scn.start_east), tuple(scn.target_points[0])
    sonar = np.full((1, 10), 50.0)
    out = {}
    for label, fence in (("fenced", scenario_fence(scn)), ("open", None)):
        for traced in (False, True):
            grid_tables.cache_clear()  # each case pays its own tables
            if traced:
                tracemalloc.start()
            t0 = time.perf_counter()
            stack = NavigationStack(1, fence=fence)
            t1 = time.perf_counter()
            stack.look([0], sonar, [start[0]], [start[1]], [0.0], [target])
            stack.command([0], [[0.5, 0.0]], [start[0]], [start[1]], [0.0])
            t2 = time.perf_counter()
            if traced:
                out[f"footprint_{label}_traced_mb"] = tracemalloc.get_traced_memory()[0] / 1e6
                tracemalloc.stop()
            else:
                out[f"footprint_{label}_grid"] = list(stack.grids.shape)
                out[f"footprint_{label}_construct_ms"] = (t1 - t0) * 1e3
                out[f"footprint_{label}_first_tick_ms"] = (t2 - t1) * 1e3
            del stack
    return out


def bench_navigation(args) -> dict:
    from mapless.controller.navigation import stack as st

    families = [f.strip() for f in args.families.split(",") if f.strip()]
    result = {"machine": platform.machine(), "python": platform.python_version(), "families": families,
              "episodes_per_family": args.episodes_per_family, "work_per_tick": st.WORK_PER_TICK}
    for label, bound in (("dstar_bounded", st.WORK_PER_TICK), ("dstar", None)):
        for key, value in _run(bound, families, args.episodes_per_family).items():
            result[f"{label}_{key}"] = value
    result.update(footprint())
    return result
