"""Speed against the optimum (issue 23): the optimum time OT, time over the optimum AT / OT and
the BARN challenge's score success x OT / clip(AT, 2 OT, 8 OT), on constructed episodes with
exact answers, then on a real `mapless eval` run and a one-world suite run."""
import json
import math

import numpy as np
import pytest

from mapless.evaluation import suite as S
from mapless.evaluation.metrics import (EpisodeResult, barn_episode_score, format_summary, set_optimum_times,
                                        summarize)
from mapless.evaluation.planners import Controller
from mapless.evaluation.runner import EvalSpec, evaluate, max_speed_mps
from mapless.plant.scenario import parse_scenario


def _ep(i: int, outcome: str, time_s: float, optimum_m: float | None = None) -> EpisodeResult:
    return EpisodeResult(index=i, outcome=outcome, steps=int(time_s / 0.5), time_s=time_s, distance_m=10.0,
                         targets_reached=1 if outcome == "success" else 0, n_targets=1, min_clearance_m=1.0,
                         optimum_m=optimum_m)


# ------------------------------------------------------------------- the score itself ---
def test_barn_score_exact_and_both_ends_of_the_clip():
    ot = 10.0
    assert barn_episode_score(True, 30.0, ot) == pytest.approx(10.0 / 30.0)  # inside [2 OT, 8 OT]: OT / AT
    assert barn_episode_score(True, 20.0, ot) == pytest.approx(0.5)  # at the lower end
    assert barn_episode_score(True, 12.0, ot) == pytest.approx(0.5)  # faster than 2 OT: clipped up to 2 OT
    assert barn_episode_score(True, 5.0, ot) == pytest.approx(0.5)  # even faster than OT itself (a following current)
    assert barn_episode_score(True, 80.0, ot) == pytest.approx(1 / 8)  # at the upper end
    assert barn_episode_score(True, 500.0, ot) == pytest.approx(1 / 8)  # slower than 8 OT: clipped down to 8 OT
    assert barn_episode_score(False, 30.0, ot) == 0.0  # a failure scores 0, however fast
    assert barn_episode_score(False, 500.0, ot) == 0.0
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="optimum time"):
            barn_episode_score(True, 30.0, bad)


def test_episode_fields_and_the_summary_on_constructed_episodes():
    res = [_ep(0, "success", 30.0, 40.0), _ep(1, "success", 100.0, 40.0), _ep(2, "collision", 8.0, 40.0),
           _ep(3, "timeout", 250.0, 40.0), _ep(4, "success", 16.0, None)]  # the last: no optimum
    set_optimum_times(res, 2.0)
    assert [r.optimum_time_s for r in res] == [20.0, 20.0, 20.0, 20.0, None]
    assert res[0].time_over_optimum == pytest.approx(1.5) and res[1].time_over_optimum == pytest.approx(5.0)
    assert res[2].time_over_optimum is None  # a failure has no time over the optimum
    assert res[0].barn_score == pytest.approx(20.0 / 40.0)  # AT 30 < 2 OT = 40: clipped, 0.5
    assert res[1].barn_score == pytest.approx(20.0 / 100.0)
    assert res[2].barn_score == 0.0 and res[3].barn_score == 0.0
    assert res[4].barn_score is None and res[4].time_over_optimum is None
    d = res[1].to_dict()
    assert d["optimum_time_s"] == 20.0 and d["time_over_optimum"] == pytest.approx(5.0)
    assert d["barn_score"] == pytest.approx(0.2)
    assert "barn_score" not in res[4].to_dict()
    s = summarize(res)
    assert s["barn_episodes"] == 4  # the episode without an optimum is not scored
    assert s["mean_time_over_optimum"] == pytest.approx((1.5 + 5.0) / 2)
    assert s["std_time_over_optimum"] == pytest.approx(np.std([1.5, 5.0], ddof=1))
    assert s["mean_barn_score"] == pytest.approx((0.5 + 0.2 + 0.0 + 0.0) / 4)
    text = format_summary(s)
    assert "time / optimum    3.250" in text and "BARN score        0.175" in text
    # a route the same for every episode replaces the episodes' own; a non-finite one gives none
    set_optimum_times(res, 4.0, optimum_m=100.0)
    assert all(r.optimum_time_s == 25.0 for r in res)
    set_optimum_times(res, 4.0, optimum_m=math.inf)
    assert all(r.optimum_time_s is None for r in res)
    s = summarize(res)
    assert s["barn_episodes"] == 0 and s["mean_barn_score"] is None and s["mean_time_over_optimum"] is None
    assert "BARN" not in format_summary(s)
    with pytest.raises(ValueError, match="top speed"):
        set_optimum_times(res, 0.0)


# --------------------------------------------------------------------- real episodes ---
class Pursuit(Controller):
    """Full surge, yaw proportional to the target bearing (obstacle-blind)."""

    name = "pursuit"

    def act(self, obs):
        bearing = np.arctan2(obs[:, 11], obs[:, 10])
        return np.stack([np.ones(len(obs)), np.clip(2.0 * bearing - 2.0 * obs[:, 14], -1, 1)], 1).astype(np.float32)


def _open_water(current=(0.0, 0.0)):
    return parse_scenario({
        "format": 1, "name": "speed", "world": {"north": 100.0, "east": 140.0, "walls": True},
        "start": {"north": 50.0, "east": 20.0, "heading_deg": 90.0},
        "targets": {"radius": 3.0, "points": [[50.0, 100.0]]}, "episode": {"max_steps_per_target": 400},
        "current": {"north": current[0], "east": current[1]},
    }, "speed.toml")


def test_a_straight_run_scores_against_its_optimum_time():
    speed = max_speed_mps()
    assert speed == pytest.approx(2.0, abs=0.01)  # the plant's full-thrust steady state (contract.action_to_velocity)
    spec = EvalSpec(_open_water(), controller=Pursuit(), episodes=3, seed=2, sonar_noise_std=0.0)
    s, res = evaluate(spec)
    assert s["success_rate"] == 1.0 and s["optimum_m"] == pytest.approx(80.0, abs=1e-3)
    ot = s["optimum_m"] / speed
    assert s["optimum_time_s"] == pytest.approx(ot) and "optimum_time_lower_bound_s" not in s
    for r in res:
        assert r.optimum_time_s == pytest.approx(ot)
        assert r.time_over_optimum == pytest.approx(r.time_s / ot)
        # at full speed from rest, less than OT (the hull touches the circle 3.73 m early) and over 0.9 OT
        assert 0.9 < r.time_over_optimum < 1.05
        assert r.barn_score == pytest.approx(0.5)  # faster than 2 OT: the clip's lower end
    assert s["mean_barn_score"] == pytest.approx(0.5) and s["barn_episodes"] == 3
    assert s["mean_time_over_optimum"] == pytest.approx(np.mean([r.time_s for r in res]) / ot)


def test_a_failure_scores_zero_and_a_current_leaves_the_optimum_time_alone():
    class Still(Controller):
        name = "still"

        def act(self, obs):
            return np.zeros((len(obs), 2), dtype=np.float32)

    scn = _open_water(current=(0.0, 0.0))
    spec = EvalSpec(scn.with_current(0.5, 0.0), controller=Still(), episodes=2, seed=0, sonar_noise_std=0.0)
    s, res = evaluate(spec)
    ot = s["optimum_m"] / max_speed_mps()
    assert s["optimum_time_s"] == pytest.approx(ot)  # BARN's OT ignores the current
    assert s["optimum_time_lower_bound_s"] == pytest.approx(s["optimum_m"] / (max_speed_mps() + 0.5))
    assert all(r.outcome != "success" and r.barn_score == 0.0 and r.time_over_optimum is None for r in res)
    assert s["mean_barn_score"] == 0.0 and s["mean_time_over_optimum"] is None


def test_eval_json_and_text_carry_the_speed_measures(tmp_path, capsys):
    from mapless.cli import main

    out = tmp_path / "r.json"
    rc = main(["eval", "--scenario", "single-target", "--planner", "vfh", "--episodes", "2", "--seed", "1",
               "--json", str(out), "--no-progress", "--workers", "1"])
    stdout = capsys.readouterr().out
    assert rc == 0
    d = json.loads(out.read_text())
    assert "time / optimum" in stdout and "BARN score" in stdout
    ot = d["optimum_m"] / d["max_speed_mps"]
    assert d["optimum_time_s"] == pytest.approx(ot) and d["barn_episodes"] == 2
    scores = []
    for e in d["episode_results"]:
        assert e["optimum_time_s"] == pytest.approx(ot)
        ok = e["outcome"] == "success"
        assert e["barn_score"] == pytest.approx(barn_episode_score(ok, e["time_s"], ot))
        assert (e["time_over_optimum"] is None) == (not ok)
        scores.append(e["barn_score"])
    assert d["mean_barn_score"] == pytest.approx(np.mean(scores))
    assert 0.0 <= d["mean_barn_score"] <= 0.5


def test_suite_reports_time_over_optimum_and_barn_per_family_and_controller():
    ctl = S.resolve_controllers([], "vfh", default_policy=False)
    doc = S.run_suite(ctl, episodes_per_family=1, families=["bars"], workers=1, suite="development")
    e = doc["results"]["vfh"]["bars"]
    (w,) = doc["worlds"]["bars"]
    (ep,) = [x for x in doc["episode_results"] if x["family"] == "bars"]
    ot = w["optimum_m"] / max_speed_mps()
    assert ep["optimum_time_s"] == pytest.approx(ot) and e["optimum_time_s"] == pytest.approx(ot)
    assert ep["barn_score"] == pytest.approx(barn_episode_score(ep["outcome"] == "success", ep["time_s"], ot))
    assert e["mean_barn_score"] == pytest.approx(ep["barn_score"]) and e["barn_episodes"] == 1
    assert e["mean_time_over_optimum"] == (pytest.approx(ep["time_s"] / ot) if ep["outcome"] == "success" else None)
    assert doc["results"]["vfh"]["all"]["mean_barn_score"] == pytest.approx(ep["barn_score"])
    table = S.format_table(doc)
    assert f"B{ep['barn_score']:.3f}" in table
    md = "\n".join(S.markdown_section(doc))
    assert "BARN score" in md and f"{ep['barn_score']:.3f}" in md
