"""Fingerprint of the project's episodes, to show that a refactoring changes no behaviour.

Runs, through the public commands and classes,

* ``mapless eval`` on the bundled scenarios, with and without the 0.25 m/s current and with and
  without ``--route`` (every trajectory recorded);
* ``mapless eval --suite development --route --planner none`` (60 development worlds);
* the training environment (``VectorAUVEnv``, with and without its route planner) stepped by
  the shipped policy for a fixed number of steps;
* a recurrent (GRU) ONNX policy in ``mapless eval`` and in the training environment (the file
  is written once with torch and then reused: ``--gru FILE``);
* ``mapless sitl`` in lockstep (controller and plant-server, two processes over MAVLink) on the
  fixed-target scenarios, with and without the route planner;

and writes one line per episode (outcome, targets reached, steps, path length as its exact
float, a SHA-256 of the trajectory) to OUT (default stdout). Two runs of the same code give the
same file byte for byte; ``diff`` two files to compare two versions of the code:

    .venv/bin/python scripts/episode_fingerprint.py --out out/house/baseline.txt
    .venv/bin/python scripts/episode_fingerprint.py --out out/house/after.txt
    diff out/house/baseline.txt out/house/after.txt && echo identical
"""
from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

# the tests' stand-in policies: the one tiny GRU writer
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from controller_support import write_tiny_gru  # noqa: E402

SCENARIOS = ("training", "single-target", "multi-target")
CURRENTS = (None, "-0.25,0")


def _digest(values) -> str:
    return hashlib.sha256(np.ascontiguousarray(values, dtype=np.float64).tobytes()).hexdigest()[:16]


def _mapless(args: list[str], work: Path) -> dict:
    out = work / "run.json"
    cmd = [str(Path(sys.executable).with_name("mapless")), "eval", *args, "--json", str(out), "--no-progress",
           "--no-optimum"]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return json.loads(out.read_text())


def eval_lines(episodes: int, work: Path) -> list[str]:
    lines = []
    for scenario in SCENARIOS:
        for current in CURRENTS:
            for route in (False, True):
                args = ["--scenario", scenario, "--episodes", str(episodes), "--record", str(episodes),
                        "--workers", "2"]
                if current:
                    args += ["--current", current]
                if route:
                    args.append("--route")
                doc = _mapless(args, work)
                tag = f"eval {scenario} current={current or 'scenario'} route={route}"
                for e in doc["episode_results"]:
                    lines.append(f"{tag} #{e['index']} {e['outcome']} targets={e['targets_reached']} "
                                 f"steps={e['steps']} path={e['distance_m']!r} "
                                 f"tracked={e.get('tracked_steps')} traj={_digest(e['trajectory'])}")
    return lines


def suite_lines(per_family: int, work: Path) -> list[str]:
    doc = _mapless(["--suite", "development", "--route", "--planner", "none", "--episodes-per-family",
                    str(per_family), "--workers", "2"], work)
    return [f"suite {e['controller']} {e['family']} world={e['world_seed']} #{e['index']} {e['outcome']} "
            f"targets={e['targets_reached']} steps={e['steps']} path={e['distance_m']!r} "
            f"tracked={e.get('tracked_steps')}"
            for e in doc["episode_results"]]


def env_lines(steps: int) -> list[str]:
    """The training environment under the shipped policy (run by onnxruntime, as training's
    evaluation does), with and without the route planner: every observation, reward and end."""
    import onnxruntime as ort

    from mapless.controller.policy import DEFAULT_POLICY
    from mapless.training.env import VectorAUVEnv

    session = ort.InferenceSession(str(DEFAULT_POLICY), providers=["CPUExecutionProvider"])
    lines = []
    for route in (None, {}):
        env = VectorAUVEnv("training", 16, seed=7, random_current=0.3, route=route)
        obs, _ = env.reset()
        h_obs, h_rew, h_done = hashlib.sha256(), hashlib.sha256(), hashlib.sha256()
        for _ in range(steps):
            act = session.run(["action"], {"observation": obs.astype(np.float32)})[0]
            obs, rew, term, trunc, info = env.step(act)
            h_obs.update(np.ascontiguousarray(obs, dtype=np.float32).tobytes())
            h_rew.update(np.ascontiguousarray(rew, dtype=np.float32).tobytes())
            h_done.update(np.asarray(term, dtype=np.uint8).tobytes() + np.asarray(trunc, dtype=np.uint8).tobytes())
        lens = [ep.steps for ep in env.episodes]
        env.close()
        lines.append(f"env route={route is not None} steps={steps} obs={h_obs.hexdigest()[:16]} "
                     f"reward={h_rew.hexdigest()[:16]} ends={h_done.hexdigest()[:16]} open_episode_steps={lens}")
    return lines


def gru_lines(gru: Path, episodes: int, steps: int, work: Path) -> list[str]:
    """The recurrent policy in `mapless eval` (one state per lane) and in the training
    environment through the training side's ONNX runner (one state per vehicle, zeroed at
    each episode's start)."""
    if not gru.is_file():
        write_tiny_gru(gru)
    lines = []
    for route in (False, True):
        doc = _mapless(["--scenario", "training", "--policy", str(gru), "--episodes", str(episodes), "--record",
                        str(episodes), "--workers", "1"] + (["--route"] if route else []), work)
        for e in doc["episode_results"]:
            lines.append(f"gru eval route={route} #{e['index']} {e['outcome']} targets={e['targets_reached']} "
                         f"steps={e['steps']} path={e['distance_m']!r} traj={_digest(e['trajectory'])}")
    try:
        from mapless.training.export import OnnxPolicy as runner
    except ImportError:  # after the ONNX runners became one
        from mapless.controller.policy import load_policy as runner
    from mapless.training.env import VectorAUVEnv

    policy = runner(gru)
    env = VectorAUVEnv("training", 8, seed=3)
    obs, _ = env.reset()
    h = hashlib.sha256()
    for _ in range(steps):
        obs, rew, term, trunc, info = env.step(policy(obs))
        if info["done"].any():
            policy.reset_state(np.flatnonzero(info["done"]))
        h.update(np.ascontiguousarray(obs, dtype=np.float32).tobytes() + np.asarray(rew, np.float32).tobytes())
    env.close()
    lines.append(f"gru env steps={steps} obs+reward={h.hexdigest()[:16]}")
    return lines


def sitl_lines(work: Path) -> list[str]:
    from mapless.mavlink.sitl import run_sitl

    lines = []
    for scenario in ("single-target", "multi-target"):
        for extra in ((), ("--no-route",)):
            out = work / f"sitl-{scenario}{''.join(extra)}"
            s = run_sitl(scenario, out_dir=str(out), show_progress=False, controller_extra=extra, png=False)
            plant = json.loads(Path(s["plant_json"]).read_text())
            t = plant["trajectory"]
            lines.append(f"sitl {scenario} route={not extra} targets={s['targets_reached']} "
                         f"collided={s['collided']} ticks={s['ticks']} path={s['distance_m']!r} "
                         f"traj={_digest([t['north'], t['east']])}")
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=6, help="episodes per scenario run (default 6)")
    p.add_argument("--episodes-per-family", type=int, default=10, help="suite: per family (default 10: 60 worlds)")
    p.add_argument("--env-steps", type=int, default=300, help="training environment steps (default 300)")
    p.add_argument("--gru", default="out/house/gru.onnx", help="the recurrent test policy (written if missing)")
    p.add_argument("--sections", default="eval,suite,env,gru,sitl", help="which parts to run (default all, in order)")
    p.add_argument("--out", help="write here (default stdout)")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        parts = {"eval": lambda: eval_lines(a.episodes, work),
                 "suite": lambda: suite_lines(a.episodes_per_family, work),
                 "env": lambda: env_lines(a.env_steps),
                 "gru": lambda: gru_lines(Path(a.gru), a.episodes, a.env_steps, work),
                 "sitl": lambda: sitl_lines(work)}
        lines = [line for name in a.sections.split(",") for line in parts[name.strip()]()]
    text = "\n".join(lines) + "\n"
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
