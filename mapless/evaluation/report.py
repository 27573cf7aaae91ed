"""`mapless report`: the paper's Tables 2-5 and Figs. 7-10 from the shipped policies, side by
side with the reactive baseline and the map-aware optimum, as one Markdown file with PNGs.

It trains nothing. Policies are looked up in the policies directory (default
controller/policies/curricula, where the project ships them): ``model1.onnx`` .. ``model4.onnx`` (or an ONNX whose metadata
``mapless.curriculum`` names the model, e.g. default.onnx), and their training curves as
``model1.csv`` / ``model1_progress.csv`` / ``model1/progress.csv`` (the progress.csv that
``mapless train`` writes: global_step, episode_return, ...). Whatever is missing is said so
in the report, never filled in. The shipped onboard policy (controller/policies/default.onnx)
gets its own rows beside the four models, so a reader sees what the curricula at equal budget
give and what the vehicle actually flies.
"""
from __future__ import annotations

import csv
import datetime as _dt
import math
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapless.errors import UserError

MODELS = ("model1", "model2", "model3", "model4")
ENVIRONMENTS = ("training", "single-target", "multi-target")
PAPER_CURRENT = (-0.25, 0.0)  # "facing the bottom of the map": south, 0.25 m/s

# The paper's numbers (distance m, time s, collision frequency as printed); Table 2 prints no
# time heading but its second column is the time.
PAPER = {
    ("training", False): {"model2": (99.61, 66.67, "< 0.01"), "model3": (97.43, 64.01, "< 0.01"),
                          "model4": (100.91, 70.23, "< 0.01")},
    ("single-target", False): {"model2": (272.73, 160.25, "< 0.001"), "model3": (275.48, 163.48, "< 0.001"),
                               "model4": (273.70, 173.33, "< 0.001")},
    ("multi-target", False): {"model2": (830.17, 539.76, "< 0.001"), "model3": (768.24, 488.96, "< 0.001"),
                              "model4": (916.37, 615.65, "< 0.001")},
    ("training", True): {"model2": (159.07, 108.02, "< 0.1"), "model3": (123.79, 83.39, "< 0.1"),
                         "model4": (161.72, 118.02, "< 0.1")},
    ("single-target", True): {"model2": (466.84, 285.92, "< 0.1"), "model3": (376.01, 236.16, "< 0.1"),
                              "model4": (458.79, 343.82, "< 0.1")},
    ("multi-target", True): {"model2": (1447.50, 979.41, "< 0.1"), "model3": (1202.42, 806.47, "< 0.1"),
                             "model4": (1350.05, 998.22, "< 0.1")},
}
SHIPPED = "Shipped default policy"  # controller/policies/default.onnx, rows beside the models
TABLE_OF = {("training", False): 2, ("single-target", False): 3, ("multi-target", False): 4}


@dataclass
class Controllers:
    policies: dict  # model name -> onnx path
    curves: dict  # model name -> csv path
    planners: list  # planner names
    missing: list  # lines about what is absent


def find_controllers(policies_dir: Path, planners: list) -> Controllers:
    policies, curves, missing = {}, {}, []
    for m in MODELS:
        p = policies_dir / f"{m}.onnx"
        if p.is_file():
            policies[m] = p
    # an ONNX naming its curriculum (e.g. the shipped default.onnx) stands for that model
    for p in sorted(policies_dir.glob("*.onnx")):
        m = _curriculum_of(p)
        if m in MODELS and m not in policies:
            policies[m] = p
    for m in MODELS:
        for cand in (policies_dir / f"{m}.csv", policies_dir / f"{m}_progress.csv", policies_dir / m / "progress.csv"):
            if cand.is_file():
                curves[m] = cand
                break
    shown = _shown(policies_dir)
    for m in MODELS:
        if m not in policies:
            missing.append(f"{_label(m)}: no policy ({shown}/{m}.onnx not found): its rows are left out")
        if m not in curves:
            missing.append(f"{_label(m)}: no training curve ({shown}/{m}.csv or {m}_progress.csv not found)")
    return Controllers(policies, curves, list(planners), missing)


def _shown(path: Path) -> str:
    """A path as the report prints it (relative to the checkout or the working directory when inside it)."""
    from mapless.evaluation.suite import shown_path

    return shown_path(path)


def _metadata(path: Path) -> dict:
    try:
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.log_severity_level = 3
        s = ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
        return dict(s.get_modelmeta().custom_metadata_map)
    except Exception:
        return {}


def _curriculum_of(path: Path) -> str | None:
    return _metadata(path).get("mapless.curriculum")


def _controller_lines(ctl: Controllers, shipped: Path | None = None) -> list[str]:
    out = ["## Controllers evaluated", ""]
    rows = sorted(ctl.policies.items()) + ([(SHIPPED, shipped)] if shipped is not None else [])
    for m, p in rows:
        md = _metadata(p)
        info = ", ".join(f"{k.split('.', 1)[1]} {md[k]}" for k in ("mapless.curriculum", "mapless.steps", "mapless.scenario",
                                                                   "mapless.seed", "mapless.random_current") if k in md)
        card = " (card: controller/policies/default.md)" if m == SHIPPED else ""
        out.append(f"- {_label(m)}: `{_shown(p)}`" + (f" ({info})" if info else "") + card)
    for pl in ctl.planners:
        out.append(f"- {pl} (reactive baseline): `mapless.evaluation.planners`, the ten sonars and the target's "
                   "body-frame position only, parameters tuned on generated worlds (docs/evaluation.md)")
    return out + [""]


def _label(name: str) -> str:
    return f"Model {name[-1]}" if name.startswith("model") else name


# ------------------------------------------------------------------------ evaluations ---
def _run_cell(scn, controller: tuple[str, str], episodes: int, seed: int, workers, progress, record: int):
    from mapless.evaluation.runner import EvalSpec, evaluate

    kind, what = controller
    spec = EvalSpec(scn, policy=str(what) if kind == "policy" else None, planner=what if kind == "planner" else None,
                    episodes=episodes, seed=seed, record=record)
    return evaluate(spec, workers=workers, progress=progress)


def _fmt(v, nd=2, unit=""):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:.{nd}f}{unit}"


def _rate_cell(s, key):
    v, ci = s[f"{key}_rate"], s[f"{key}_ci95"]
    if v is None:
        return "n/a"
    return f"{v:.3f} [{ci[0]:.3f}, {ci[1]:.3f}]"


def _table(env: str, current: bool, rows: list[tuple[str, dict]], optimum: dict | None) -> list[str]:
    paper = PAPER[(env, current)]
    out = [
        "| Controller | Distance (m) | Time (s) | Collision freq. [95 % CI] | Success [95 % CI] | Timeout | "
        "Distance / optimum | Time / optimum | BARN score | Min clearance (m) | Paper distance | Paper time | "
        "Paper collision |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in rows:
        p = paper.get(name)
        out.append(
            f"| {_label(name)} | {_fmt(s['mean_distance_m'])} | {_fmt(s['mean_time_s'])} | {_rate_cell(s, 'collision')} | "
            f"{_rate_cell(s, 'success')} | {_fmt(s['timeout_rate'], 3)} | {_fmt(s.get('distance_ratio_to_optimum'), 3)} | "
            f"{_fmt(s.get('mean_time_over_optimum'), 3)} | {_fmt(s.get('mean_barn_score'), 3)} | "
            f"{_fmt(s['min_clearance_m'], 3)} | {p[0] if p else ''} | {p[1] if p else ''} | {p[2] if p else ''} |"
        )
    if optimum and optimum.get("optimum_m"):
        t = optimum.get("optimum_time_s")
        what = "Map-aware optimum" if env != "training" else "Map-aware optimum (mean of the first 50 episodes)"
        # flown at OT exactly, an episode scores OT / clip(OT, 2 OT, 8 OT) = 0.5
        out.append(f"| {what} | {_fmt(optimum['optimum_m'])} | {_fmt(t)} | 0 | 1 | 0 | 1.000 | 1.000 | 0.500 | "
                   f"{_fmt(optimum.get('optimum_clearance_m'), 2)} (centre) | | | |")
    for m in ("model2", "model3", "model4"):
        if m not in dict(rows):
            p = paper[m]
            out.append(f"| {_label(m)} (not evaluated: no policy) | | | | | | | | | | {p[0]} | {p[1]} | {p[2]} |")
    return out


# ----------------------------------------------------------------------------- figures ---
def _read_curve(path: Path):
    steps, ret = [], []
    with open(path, newline="") as fp:
        for row in csv.DictReader(fp):
            try:
                s, r = float(row["global_step"]), float(row["episode_return"])
            except (KeyError, ValueError, TypeError):
                continue
            if math.isfinite(s) and math.isfinite(r):
                steps.append(s)
                ret.append(r)
    return np.asarray(steps), np.asarray(ret)


def _plot_curves(curves: dict, models: tuple, title: str, out_png: Path) -> bool:
    have = [m for m in models if m in curves]
    if not have:
        return False
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 4.5), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    for m in have:
        x, y = _read_curve(curves[m])
        if len(x) == 0:
            continue
        k = max(1, len(y) // 50)  # a moving average over about 2 % of the run
        smooth = np.convolve(y, np.ones(k) / k, mode="valid")
        ax.plot(x[k - 1 :], smooth, label=_label(m))
    ax.set_xlabel("training steps")
    ax.set_ylabel("rewards per episode")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out_png)
    return True


# ------------------------------------------------------------------------------ report ---
def _git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).resolve().parent, timeout=5).stdout.strip() or "unknown"
    except Exception:
        return "unknown"


def write_report(out_dir: Path, episodes: int = 1000, seed: int = 0, policies_dir: Path | None = None,
                 planner: str = "vfh", workers=None, progress: bool = False, worlds_per_family: int = 5,
                 suite_json: Path | None = None) -> Path:
    from mapless.controller.policy import DEFAULT_POLICY
    from mapless.evaluation.planners import PLANNERS
    from mapless.plant.plot import plot_scenario
    from mapless.plant.scenario import load_scenario

    planners = [p.strip().lower() for p in str(planner).split(",") if p.strip()]
    for p in planners:
        if p not in PLANNERS:
            raise UserError(f"--planner {planner}: unknown planner {p!r} (known: {', '.join(sorted(PLANNERS))})")
    policies_dir = Path(policies_dir) if policies_dir is not None else DEFAULT_POLICY.parent / "curricula"
    if not policies_dir.is_dir():
        raise UserError(f"--policies {policies_dir}: not a directory")
    suite_doc = None
    if suite_json is not None:  # checked before anything runs
        from mapless.evaluation.suite import load_suite_json

        suite_doc = load_suite_json(suite_json)
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise UserError(f"--out {out_dir}: exists and is not a directory")
    out_dir.mkdir(parents=True, exist_ok=True)
    ctl = find_controllers(policies_dir, planners)
    controllers = [(m, ("policy", p)) for m, p in sorted(ctl.policies.items())]
    if DEFAULT_POLICY.is_file() and DEFAULT_POLICY.resolve() not in {Path(p).resolve() for p in ctl.policies.values()}:
        controllers.append((SHIPPED, ("policy", DEFAULT_POLICY)))
    controllers += [(f"{pl} (reactive baseline)", ("planner", pl)) for pl in ctl.planners]

    lines = [
        "# Evaluation report: the paper's Tables 2-5 and Figs. 7-10, reproduced",
        "",
        f"Generated {_dt.datetime.now(_dt.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')} by `mapless report` at commit "
        f"{_git_commit()}; {episodes} episodes per cell, seed {seed}. Every number below can be regenerated with "
        f"`mapless report --out {out_dir} --episodes {episodes} --seed {seed}` (and one cell with `mapless eval`).",
        "",
        "## Read this first: what differs from the paper",
        "",
        "- **The maps are ours, not the paper's.** The paper does not publish its maps; `training`, `single-target` and "
        "`multi-target` are our own layouts in the spirit of its Figs. 2 and 3 (same 360 m x 180 m extent, walls, "
        "start and target arrangement). Absolute distances and times are therefore not comparable cell by cell with "
        "the paper's columns: compare the *ordering* of the models, the collision frequencies, the effect of the "
        "current, and each controller's distance as a ratio to the map-aware optimum of *our* map.",
        "- The paper's numbers are copied into the adjacent columns as printed (its collision frequencies are given "
        "only as bounds, e.g. `< 0.001`).",
        "- Episodes differ by a start-pose jitter (uniform within 1 m and +-5 deg), sonar noise (0.1 m, 1 sigma) and, "
        "in `training`, the random target of each episode; distance and time are over successful episodes.",
        "- The current is the paper's: constant 0.25 m/s towards the bottom of the map (south), `--current -0.25,0`.",
        "- The map-aware optimum is the shortest path of the vehicle's centre keeping the safety-shell radius from every "
        "obstacle (plant/shortest_path.py), centre to centre through the targets: a length no controller that cannot "
        "see the map should reach (a ratio a little below 1 is possible because a target counts as reached when the "
        "hull touches its 3 m circle). Its time OT is that length at the vehicle's top speed through the water "
        "(2.0 m/s; the current ignored, as the BARN challenge defines it).",
        "- Speed: *Time / optimum* is AT / OT of the successful episodes (AT the episode's time); the *BARN score* is "
        "the BARN challenge's per-episode score success x OT / clip(AT, 2 OT, 8 OT) (at most 0.5, 0 for a failure), "
        "averaged over the episodes with an optimum (in `training`, the first 50).",
        "",
    ]
    lines += _controller_lines(ctl, next((c[1] for n, c in controllers if n == SHIPPED), None))
    if ctl.missing:
        lines += ["## Missing inputs (reported, not filled in)", ""] + [f"- {m}" for m in ctl.missing] + [""]

    results = {}
    trajectories = {}
    for current in (False, True):
        for env in ENVIRONMENTS:
            scn = load_scenario(env)
            if current:
                scn = scn.with_current(*PAPER_CURRENT)
            rows = []
            optimum = None
            for name, c in controllers:
                record = 1 if env != "training" else 0
                s, res = _run_cell(scn, c, episodes, seed, workers, progress, record)
                rows.append((name, s))
                optimum = s
                if record and res and res[0].trajectory is not None:
                    trajectories[(env, current, name)] = (res[0].outcome, res[0].trajectory)
            results[(env, current)] = rows
            if not current:
                lines += [f"## Table {TABLE_OF[(env, False)]}: {env} environment, no current", ""]
            else:
                if env == "training":
                    lines += ["## Table 5: under the 0.25 m/s current (south), all three environments", ""]
                lines += [f"### {env}, current 0.25 m/s south", ""]
            lines += _table(env, current, rows, optimum) + [""]
            if env == "multi-target" and rows:
                lines += _per_target_lines(rows) + [""]

    # Figs. 7 and 8: training curves
    lines += ["## Figs. 7 and 8: rewards per episode during training", ""]
    for fig, models, title in (("fig7", ("model1", "model2"), "Fig. 7: without (Model 1) and with (Model 2) the intermediate reward"),
                               ("fig8", ("model2", "model3", "model4"), "Fig. 8: Models 2, 3 and 4")):
        png = out_dir / f"{fig}_training_curves.png"
        if _plot_curves(ctl.curves, models, title, png):
            lines += [f"![{title}]({png.name})", ""]
        else:
            lines += [f"*{title}: no training curves found for {', '.join(_label(m) for m in models)}.*", ""]

    # Figs. 9 and 10: trajectories
    lines += ["## Figs. 9 and 10: trajectories (episode 0 of each controller, and the map-aware optimum)", ""]
    for fig, env in (("fig9", "single-target"), ("fig10", "multi-target")):
        for current in (False, True):
            scn = load_scenario(env)
            if current:
                scn = scn.with_current(*PAPER_CURRENT)
            trajs = []
            for name, _ in controllers:
                t = trajectories.get((env, current, name))
                if t is not None:
                    trajs.append((f"{_label(name)} ({t[0]})", t[1][:, 0], t[1][:, 1]))
            from mapless.evaluation.runner import EvalSpec, fixed_optimum

            opt = fixed_optimum(EvalSpec(scn))
            if opt is not None and opt.points is not None:
                trajs.append(("map-aware optimum", opt.points[:, 0], opt.points[:, 1]))
            png = out_dir / f"{fig}_{env}{'_current' if current else ''}.png"
            plot_scenario(scn, png, trajectories=trajs)
            what = "Fig. 9" if fig == "fig9" else "Fig. 10"
            lines += [f"![{what}: {env}{' with the current' if current else ''}]({png.name})", ""]

    if suite_doc is not None:
        from mapless.evaluation.suite import markdown_section

        lines += markdown_section(suite_doc, _shown(Path(suite_json)))
    else:
        if worlds_per_family > 0:
            lines += _generalisation(controllers, worlds_per_family, min(episodes, 20), seed, workers, progress)
        lines += ["## Generalisation: the held-out world suite", "",
                  "*Not included in this report.* Run `mapless eval --suite generalisation --json out/suite.json` "
                  "(every controller on 6 families x 10 held-out worlds, 200 episodes per family; docs/evaluation.md) "
                  "and pass `--suite-json out/suite.json` to `mapless report`.", ""]

    lines += _reading(results)
    path = out_dir / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


GENERALISATION_SEED0 = 0  # world seeds 0.. : held out from training (samplers draw >= 1e6) and from the
# baseline's tuning (seeds 2000-2102)


def _generalisation(controllers, per_family: int, episodes: int, seed: int, workers, progress) -> list[str]:
    """Every controller on generated worlds of every family (3 targets each)."""
    from mapless.worlds import GENERATOR_VERSION, family_names, generate_world

    out = ["## Beyond the paper: generated worlds", "",
           f"{per_family} worlds per family of `mapless.worlds` (generator version {GENERATOR_VERSION}, world seeds "
           f"{GENERALISATION_SEED0}-{GENERALISATION_SEED0 + per_family - 1}, three targets each, {episodes} episodes per "
           "world); these seeds are never used for training (the samplers draw seeds >= 1e6) nor for tuning the "
           "baseline (seeds 2000-2102). Success rate with its 95 % Wilson interval over all episodes of the family, "
           "collision rate, the mean distance / optimum of the successful episodes, and the mean BARN score of all "
           "episodes.", "",
           "| Family | " + " | ".join(_label(n) for n, _ in controllers) + " |",
           "|---|" + "---|" * len(controllers)]
    from mapless.evaluation.metrics import wilson_interval

    for fam in family_names():
        worlds = [generate_world(fam, GENERALISATION_SEED0 + k, 3) for k in range(per_family)]
        cells = []
        for name, c in controllers:
            succ = col = n = 0
            ratios, barn = [], []
            for w in worlds:
                s, res = _run_cell(w, c, episodes, seed, workers, progress, 0)
                succ += s["successes"]
                col += s["collisions"]
                n += s["episodes"]
                if s.get("distance_ratio_to_optimum"):
                    ratios.append(s["distance_ratio_to_optimum"])
                barn += [r.barn_score for r in res if r.barn_score is not None]
            lo, hi = wilson_interval(succ, n)
            cells.append(f"{succ / n:.2f} [{lo:.2f}, {hi:.2f}]; coll. {col / n:.2f}"
                         + (f"; x{np.mean(ratios):.2f}" if ratios else "")
                         + (f"; BARN {np.mean(barn):.3f}" if barn else ""))
        out.append(f"| {fam} | " + " | ".join(cells) + " |")
    return out + [""]


def _per_target_lines(rows) -> list[str]:
    out = ["Per target (multi-target): reached rate, and mean leg distance (m) / time (s) of the episodes that reached it.", "",
           "| Controller | " + " | ".join(f"T{k}" for k in range(1, 11)) + " |", "|---|" + "---|" * 10]
    for name, s in rows:
        cells = []
        for row in s.get("per_target", []):
            if row["mean_leg_distance_m"] is None:
                cells.append(f"{row['reached_rate']:.2f}")
            else:
                cells.append(f"{row['reached_rate']:.2f}<br>{row['mean_leg_distance_m']:.0f} m / {row['mean_leg_time_s']:.0f} s")
        out.append(f"| {_label(name)} | " + " | ".join(cells) + " |")
    return out


def _reading(results) -> list[str]:
    """A few sentences generated from the numbers (no claims the numbers do not support)."""
    out = ["## Reading the numbers", ""]
    for (env, current), rows in results.items():
        for name, s in rows:
            if s["episodes"] == 0:
                continue
            col = s["collision_rate"]
            out.append(
                f"- {env}{' (current)' if current else ''}, {_label(name)}: success {s['success_rate']:.3f}, "
                f"collisions {s['collisions']} of {s['episodes']} (95 % CI up to {s['collision_ci95'][1]:.3f})"
                + (f", distance {s['distance_ratio_to_optimum']:.2f} x the optimum" if s.get("distance_ratio_to_optimum") else "")
                + ("." if col is not None else "")
            )
    out.append("")
    return out
