"""`mapless sweep FILE`: a grid of the project's PPO runs as Ray Tune trials (docs/ray.md).

The sweep file (TOML) names PPOConfig fields (training/ppo.py) and nothing else:

    name = "currents"              # the experiment's folder under --out (default: the file's stem)
    metric = "eval_success_rate"   # how the best trial is chosen (default), and
    mode = "max"                   # which way (default max)
    cpus_per_trial = 1             # Ray CPUs per trial (default 1; torch runs `threads` threads)

    [train]                        # PPOConfig fields shared by every trial
    scenario = "training"
    total_steps = 2_000_000

    [grid]                         # PPOConfig fields, each a list: every combination is a trial
    curriculum = ["model3", "model4"]
    seed = [1, 2, 3]
    random_current = [0.0, 0.25, 0.5]
    learning_rate = [3e-4, 1e-4]

    [eval]                         # the `mapless eval` each trial ends with
    scenario = "training"          # default: the trial's training scenario
    episodes = 100                 # default 100
    seed = 0                       # default 0
    route = false                  # fly through the route planner (its defaults)
    current = [-0.25, 0.0]         # NORTH, EAST in m/s (default: the scenario's)
    optimum = true                 # the map-aware optimum (default true)

A trial is a function trainable that calls training/ppo.py's train() on the trial's folder, so
the folder is a `mapless train` run directory (config.json, progress.csv, tb/, checkpoints/)
and `mapless export TRIAL_DIR` works on it. Each update's log row is reported to Tune. After
the last update the trial exports policy.onnx, evaluates it (eval.json, as `mapless eval
--json` writes it) and reports the eval_* scores with its last row.

Interrupted (Ctrl-C, a lost node), the sweep continues with --resume: Tune's Tuner.restore runs
the unfinished trials again, and each picks up its own checkpoints/latest.pt (the project's
resume, which replays the vehicles' state) instead of starting over; the rows of progress.csv
after that checkpoint are dropped first, so the curve has each update once.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import itertools
import json
import logging
import math
import os
import tomllib
from pathlib import Path

from mapless.errors import UserError

log = logging.getLogger(__name__)

TOP_KEYS = ("name", "metric", "mode", "cpus_per_trial", "train", "grid", "eval")
EVAL_KEYS = ("scenario", "episodes", "seed", "route", "current", "optimum")
EVAL_METRICS = ("success_rate", "collision_rate", "timeout_rate", "targets_reached_mean", "mean_time_s",
                "mean_distance_m", "distance_ratio_to_optimum")
SWEEP_COPY = "sweep.toml"  # the sweep file as the experiment started, in its folder
RESULTS_FILE = "sweep-results.json"


# --------------------------------------------------------------------- the sweep file ---
@dataclasses.dataclass(frozen=True)
class Sweep:
    path: Path
    text: str
    name: str
    metric: str
    mode: str
    cpus_per_trial: float
    train: dict
    grid: dict  # field -> list of values
    eval: dict

    def trials(self) -> list[dict]:
        """Every combination of the grid, as PPOConfig overrides."""
        keys = list(self.grid)
        return [dict(zip(keys, combo)) for combo in itertools.product(*(self.grid[k] for k in keys))]

    def param_space(self) -> dict:
        from ray import tune

        return {"train": self.train, "eval": self.eval, "grid": {k: tune.grid_search(v) for k, v in self.grid.items()}}


def load_sweep(path) -> Sweep:
    """Read and check a sweep file; UserError naming the file and the key for anything wrong."""
    from mapless.training.cli import CURRICULA
    from mapless.training.ppo import LOG_FIELDS, PPOConfig

    p = Path(path)
    if not p.is_file():
        raise UserError(f"{p}: no such sweep file")
    try:
        text = p.read_text()
        doc = tomllib.loads(text)
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise UserError(f"{p}: not a TOML file ({exc})") from None
    for k in doc:
        if k not in TOP_KEYS:
            raise UserError(f"{p}: unknown key '{k}' (known: {', '.join(TOP_KEYS)})")
    for table in ("train", "grid", "eval"):
        if not isinstance(doc.get(table, {}), dict):
            raise UserError(f"{p}: '{table}' must be a table ([{table}])")
    types = {f.name: f.type for f in dataclasses.fields(PPOConfig)}
    train, grid = dict(doc.get("train", {})), dict(doc.get("grid", {}))
    for table, values in (("train", train), ("grid", grid)):
        for k, v in values.items():
            if k not in types:
                raise UserError(f"{p}: [{table}] unknown key '{k}' (not a PPOConfig field of training/ppo.py)")
            if table == "grid":
                if not isinstance(v, list) or not v:
                    raise UserError(f"{p}: [grid] {k}: a non-empty list of values, e.g. {k} = [{_default(k)!r}]")
                if k in train:
                    raise UserError(f"{p}: {k} is in both [train] and [grid]")
            for item in (v if table == "grid" else [v]):
                if not _is_type(item, types[k]):
                    raise UserError(f"{p}: [{table}] {k} = {item!r}: expected {types[k]}")
    ev = dict(doc.get("eval", {}))
    for k in ev:
        if k not in EVAL_KEYS:
            raise UserError(f"{p}: [eval] unknown key '{k}' (known: {', '.join(EVAL_KEYS)})")
    ev = {"scenario": None, "episodes": 100, "seed": 0, "route": False, "current": None, "optimum": True, **ev}
    if not (isinstance(ev["episodes"], int) and ev["episodes"] >= 1):
        raise UserError(f"{p}: [eval] episodes = {ev['episodes']!r}: a positive whole number")
    if not isinstance(ev["seed"], int) or not isinstance(ev["route"], bool) or not isinstance(ev["optimum"], bool):
        raise UserError(f"{p}: [eval] seed is a whole number, route and optimum are true or false")
    if ev["current"] is not None:
        from mapless.evaluation_cli import parse_current

        if not isinstance(ev["current"], list):
            raise UserError(f"{p}: [eval] current = {ev['current']!r}: [NORTH, EAST] in m/s")
        try:
            ev["current"] = list(parse_current(",".join(str(x) for x in ev["current"])))
        except UserError as exc:
            raise UserError(f"{p}: [eval] {str(exc).replace('--current', 'current =', 1)}") from None
    metric = doc.get("metric", "eval_success_rate")
    known = [f"eval_{m}" for m in EVAL_METRICS] + [f for f in LOG_FIELDS if f != "curriculum_class"]
    if metric not in known:
        raise UserError(f"{p}: metric = {metric!r}: not a reported metric (known: {', '.join(known)})")
    mode = doc.get("mode", "max")
    if mode not in ("max", "min"):
        raise UserError(f"{p}: mode = {mode!r}: max or min")
    cpus = doc.get("cpus_per_trial", 1)
    if isinstance(cpus, bool) or not isinstance(cpus, (int, float)) or not 0 < cpus <= 1024:
        raise UserError(f"{p}: cpus_per_trial = {cpus!r}: a number of CPUs > 0")
    name = doc.get("name", p.stem)
    if not isinstance(name, str) or not name or "/" in name or name.startswith("."):
        raise UserError(f"{p}: name = {name!r}: a folder name (no '/')")
    sweep = Sweep(p, text, name, metric, mode, float(cpus), train, grid, ev)
    from mapless.plant.scenario import load_scenario

    scenarios = set()
    for over in sweep.trials():
        cfg = PPOConfig.from_dict({**train, **over})
        where = f"{p}: the trial {over}" if over else f"{p}"
        if cfg.curriculum not in CURRICULA:
            raise UserError(f"{where}: curriculum {cfg.curriculum!r} is none of {', '.join(CURRICULA)}")
        try:
            cfg.check()
        except ValueError as exc:
            raise UserError(f"{where}: {exc}") from None
        if cfg.batch_size % cfg.num_minibatches:
            raise UserError(f"{where}: num_minibatches {cfg.num_minibatches} must divide num_envs x num_steps "
                            f"= {cfg.batch_size}")
        if not 0.0 <= cfg.random_current <= 2.0:
            raise UserError(f"{where}: random_current {cfg.random_current}: must be in [0, 2] m/s")
        scenarios.add(cfg.scenario)
    for s in scenarios | ({ev["scenario"]} if ev["scenario"] else set()):
        load_scenario(s)  # ScenarioError names the file
    return sweep


def _default(name: str):
    from mapless.training.ppo import PPOConfig

    return getattr(PPOConfig(), name)


def _is_type(value, annotation: str) -> bool:
    """Whether a TOML value fits a PPOConfig field's annotation (written as text: `from __future__
    import annotations`)."""
    allowed = {t.strip() for t in str(annotation).split("|")}
    if isinstance(value, bool):
        return "bool" in allowed
    if isinstance(value, int):
        return bool({"int", "float"} & allowed)
    if isinstance(value, float):
        return "float" in allowed and math.isfinite(value)
    if isinstance(value, str):
        return "str" in allowed
    if isinstance(value, dict):
        return "dict" in allowed
    return False


# -------------------------------------------------------------------------- a trial ---
def trial_name(trial) -> str:
    """The trial's folder: its id and its grid values, e.g. 6a1f2_00003_curriculum=model4,seed=2."""
    grid = trial.config.get("grid", {})
    values = ",".join(f"{k}={v}" for k, v in grid.items())
    return f"{trial.trial_id}_{values}"[:200] if values else trial.trial_id


def trial_folder() -> Path:
    """The trial's folder in the sweep's storage (--out/NAME/TRIAL), where the run is written
    directly: it outlives the Ray session, so a restored trial finds its checkpoints there.
    (get_trial_dir() is a staging folder of the session, synced to storage and not back.)"""
    from ray import tune

    storage = tune.get_context().get_storage()
    if storage.storage_filesystem.type_name != "local":
        raise UserError(f"--out {storage.storage_path}: a sweep writes its runs to a filesystem path (local, or "
                        "one every node mounts), not to a cloud URI")
    return Path(storage.trial_fs_path)


def run_trial(config: dict) -> None:
    """Tune's function trainable: train (or resume) one run in the trial's folder, reporting each
    update's row; then export and evaluate its policy and report the scores with the last row."""
    from ray import tune

    from mapless.training.ppo import PPOConfig, load_checkpoint, train

    trial_dir = trial_folder()
    trial_dir.mkdir(parents=True, exist_ok=True)
    latest = trial_dir / "checkpoints" / "latest.pt"
    last_row: dict = {}
    resumed_at = 0  # the update this session of the trial started after (0: from the start)

    def report(row: dict) -> None:
        last_row.clear()
        last_row.update(_numbers(row), resumed_at_update=resumed_at)
        tune.report(dict(last_row))

    if latest.is_file():  # a trial interrupted before: the project's own resume
        resumed_at = int(load_checkpoint(latest)["update_index"])
        _drop_rows_after(trial_dir / "progress.csv", resumed_at)
        log.info("%s: resuming after update %d", trial_dir.name, resumed_at)
        trainer = train(out_dir=trial_dir, resume=latest, progress=False, on_update=report)
    else:
        cfg = PPOConfig.from_dict({**config["train"], **config["grid"]})
        cfg.progress = False
        trainer = train(cfg, out_dir=trial_dir, progress=False, on_update=report)
    if not last_row:  # resumed after its last update: the row from the curve
        last_row.update(_numbers(_last_csv_row(trial_dir / "progress.csv")), resumed_at_update=resumed_at)
    scores = evaluate_trial(trial_dir, trainer.cfg, config["eval"])
    tune.report({**last_row, **{f"eval_{k}": scores.get(k) for k in EVAL_METRICS}})


def evaluate_trial(trial_dir: Path, cfg, ev: dict) -> dict:
    """Export checkpoints/final.pt to policy.onnx and run `mapless eval` on it (one process: the
    trial holds its CPUs); writes eval.json, returns the summary."""
    from mapless.evaluation.runner import EvalSpec, evaluate
    from mapless.evaluation_cli import write_json
    from mapless.plant.scenario import load_scenario
    from mapless.training.export import export_onnx

    policy = export_onnx(trial_dir / "checkpoints" / "final.pt", trial_dir / "policy.onnx")
    scenario = load_scenario(ev["scenario"] or cfg.scenario)
    if ev["current"] is not None:
        scenario = scenario.with_current(*ev["current"])
    spec = EvalSpec(scenario=scenario, policy=str(policy), episodes=int(ev["episodes"]), seed=int(ev["seed"]),
                    optimum=bool(ev["optimum"]), route={} if ev["route"] else None)
    summary, results = evaluate(spec, workers=1)
    write_json(trial_dir / "eval.json", summary, results)
    return summary


def _numbers(row: dict) -> dict:
    """A log row's numeric entries (Tune keeps metrics as numbers; NaN, before any episode ended, as None)."""
    out = {}
    for k, v in row.items():
        try:
            x = float(v)
        except (TypeError, ValueError):
            continue
        out[k] = x if math.isfinite(x) else None
    return out


def _drop_rows_after(csv_path: Path, update: int) -> None:
    """Keep progress.csv's rows up to `update` (the checkpoint's): the rows after it are redone."""
    if not csv_path.is_file():
        return
    with open(csv_path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return
    header, body = rows[0], rows[1:]
    col = header.index("update")
    kept = [r for r in body if r and int(float(r[col])) <= update]
    if len(kept) == len(body):
        return
    tmp = csv_path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as f:
        csv.writer(f).writerows([header, *kept])
    os.replace(tmp, csv_path)


def _last_csv_row(csv_path: Path) -> dict:
    with open(csv_path, newline="") as f:
        rows = list(csv.DictReader(f))
    return rows[-1] if rows else {}


# ------------------------------------------------------------------------ the driver ---
def run_sweep(sweep: Sweep, out: Path, resume: bool = False, address: str | None = None) -> dict:
    """Run (or resume) the sweep under out/NAME; returns the results document (also written to
    out/NAME/sweep-results.json)."""
    from mapless.evaluation.ray_backend import connect, import_ray

    import_ray()
    from ray import tune
    from ray.tune.logger import JsonLoggerCallback

    exp_dir = out.resolve() / sweep.name
    if resume:
        stored = exp_dir / SWEEP_COPY
        if not stored.is_file():
            raise UserError(f"--resume: {exp_dir} holds no sweep (no {SWEEP_COPY}); start it without --resume")
        if tomllib.loads(stored.read_text()) != tomllib.loads(sweep.text):
            raise UserError(f"{sweep.path}: not the sweep file {exp_dir} started with ({stored}); resume with that "
                            "one or give another --out")
    elif exp_dir.exists() and any(exp_dir.iterdir()):
        raise UserError(f"{exp_dir}: already holds a sweep (add --resume to continue it, or give another --out)")
    # Tune's own CSV logger would write progress.csv into the trial folder, over the run's own;
    # its JSON logger (result.json, what ResultGrid reads back) is kept
    os.environ["TUNE_DISABLE_AUTO_CALLBACK_LOGGERS"] = "1"
    trainable = tune.with_resources(run_trial, {"cpu": sweep.cpus_per_trial})
    with connect(address, flag="--ray") as cluster:
        if resume:
            if not tune.Tuner.can_restore(str(exp_dir)):
                raise UserError(f"--resume: {exp_dir} holds no Tune experiment state (was it ever started?)")
            tuner = tune.Tuner.restore(str(exp_dir), trainable, resume_unfinished=True, resume_errored=True)
        else:
            exp_dir.mkdir(parents=True, exist_ok=True)
            (exp_dir / SWEEP_COPY).write_text(sweep.text)
            tuner = tune.Tuner(
                trainable, param_space=sweep.param_space(),
                tune_config=tune.TuneConfig(trial_dirname_creator=trial_name),
                run_config=tune.RunConfig(name=sweep.name, storage_path=str(out.resolve()),
                                          callbacks=[JsonLoggerCallback()], verbose=1),
            )
        grid = tuner.fit()
    doc = results_document(sweep, grid, cluster)
    (exp_dir / RESULTS_FILE).write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    return doc


def results_document(sweep: Sweep, grid, cluster) -> dict:
    """Every trial (folder, grid values, state, last metrics) and the best finished one."""
    trials = []
    for r in grid:
        m = r.metrics or {}
        # a trial's last report carries the eval_* keys (None where a score has no value)
        state = "failed" if r.error is not None else ("done" if "eval_success_rate" in m else "unfinished")
        trials.append({"path": str(r.path), "grid": (r.config or {}).get("grid", {}), "state": state,
                       "error": _first_line(r.error) if r.error is not None else None,
                       "metrics": {k: _finite(m.get(k)) for k in
                                   ("update", "global_step", "success", "collision", "episode_return", "resumed_at_update",
                                    *(f"eval_{e}" for e in EVAL_METRICS), sweep.metric)}})
    done = [t for t in trials if t["state"] == "done" and t["metrics"].get(sweep.metric) is not None]
    best = None
    if done:
        pick = max if sweep.mode == "max" else min
        best = pick(done, key=lambda t: t["metrics"][sweep.metric])
    return {"sweep": str(sweep.path), "name": sweep.name, "metric": sweep.metric, "mode": sweep.mode,
            "cluster": cluster.to_dict(), "trials": trials, "best": best["path"] if best else None}


def _finite(x):
    return x if isinstance(x, (int, float)) and math.isfinite(x) else None


def _first_line(exc) -> str:
    text = str(exc).strip()
    return text.splitlines()[-1] if text else type(exc).__name__


def format_results(doc: dict) -> str:
    metric = doc["metric"]
    lines = [f"{'trial':<60} {'state':<10} {metric}"]
    for t in sorted(doc["trials"], key=lambda t: t["path"]):
        v = t["metrics"].get(metric)
        lines.append(f"{Path(t['path']).name[:60]:<60} {t['state']:<10} {'' if v is None else f'{v:.4g}'}"
                     + (f"  ({t['error']})" if t["error"] else ""))
    return "\n".join(lines)


# --------------------------------------------------------------------------- command ---
def register(sub) -> None:
    p = sub.add_parser(
        "sweep", help="a grid of PPO training runs as Ray Tune trials, each evaluated; the best exports",
        description="Train every combination of a sweep file's [grid] (PPOConfig fields: curricula, seeds, "
        "current ranges, learning rates, ...) as Ray Tune trials of the project's PPO. Each trial's folder is a "
        "`mapless train` run (checkpoints, progress.csv) with its policy.onnx and eval.json; --resume continues "
        "an interrupted sweep. Needs pip install 'mapless[train,ray]' (docs/ray.md).")
    p.add_argument("file", metavar="FILE.toml", help="the sweep file (format: docs/ray.md)")
    p.add_argument("--out", default="runs/sweeps", help="folder that holds the sweep's folder NAME (default runs/sweeps; "
                   "on a cluster a filesystem every node mounts at the same path)")
    p.add_argument("--resume", action="store_true", help="continue the sweep under --out/NAME after an interruption")
    p.add_argument("--ray", metavar="ADDRESS", default=None,
                   help="the Ray cluster (HOST:PORT as `ray start --head` prints it; default: RAY_ADDRESS, this "
                        "machine's cluster or a new local one)")
    p.set_defaults(func=_sweep)


def _sweep(args: argparse.Namespace) -> int:
    from mapless.evaluation.ray_backend import import_ray

    import_ray()  # the one line about installing Ray before anything else
    if "://" in args.out:
        raise UserError(f"--out {args.out}: a filesystem path (local, or one every node mounts), not a URI")
    sweep = load_sweep(args.file)
    doc = run_sweep(sweep, Path(args.out), resume=args.resume, address=args.ray)
    log.info(format_results(doc))
    exp_dir = Path(args.out) / sweep.name
    failed = [t for t in doc["trials"] if t["state"] == "failed"]
    unfinished = [t for t in doc["trials"] if t["state"] == "unfinished"]
    if doc["best"]:
        log.info(f"best by {doc['metric']} ({doc['mode']}): {doc['best']}\n"
                 f"export it with: mapless export {doc['best']} --out best.onnx")
    log.info(f"wrote {exp_dir / RESULTS_FILE}")
    if unfinished or failed:
        log.info(f"{len(unfinished)} trial(s) unfinished, {len(failed)} failed: continue with "
                 f"mapless sweep {args.file} --out {args.out} --resume")
        return 130 if unfinished and not failed else 1
    return 0
