"""`mapless eval --suite generalisation`: fixed held-out worlds, determinism, per-family keys,
refusals of bad arguments, the report's section, and recurrent policies in batched rollouts
(each vehicle carries its own hidden state, zeroed at its episode start)."""
import json
import os
import sys

import numpy as np
import pytest

from mapless.controller import contract
from mapless.errors import UserError
from mapless.evaluation import suite as S
from mapless.worlds import HELD_OUT_SEEDS, family_names

sys.path.insert(0, os.path.dirname(__file__))
from controller_support import write_tiny_gru  # noqa: E402

H = 8  # hidden size of the test GRU


# ------------------------------------------------------------------------ a GRU policy ---
def _write_gru(path, hidden=H, seed=0):
    pytest.importorskip("torch")
    pytest.importorskip("onnx")
    return write_tiny_gru(path, hidden=hidden, seed=seed)


@pytest.fixture(scope="module")
def gru_path(tmp_path_factory):
    return _write_gru(tmp_path_factory.mktemp("gru") / "gru.onnx")


def _sequential(policy, obs_seq):
    """One vehicle at a time through Policy.act, from a zero state."""
    policy.reset_state()
    return np.stack([policy.act(o) for o in obs_seq])


def test_batched_recurrent_state_matches_one_vehicle_at_a_time(gru_path):
    from mapless.controller.policy import load_policy, probe_observations
    from mapless.evaluation.planners import OnnxController

    ctrl = OnnxController(gru_path)
    assert ctrl.recurrent and ctrl.policy.batched
    ref = load_policy(gru_path)
    b, steps = 4, 12
    obs = probe_observations(b * steps, seed=3).reshape(steps, b, contract.OBS_DIM)
    resets = {5: [1], 8: [2, 3]}  # lane 1 starts a new episode at step 5, lanes 2 and 3 at step 8
    starts = {lane: 0 for lane in range(b)}
    ctrl.reset(list(range(b)))
    got = []
    for t in range(steps):
        for lane in resets.get(t, []):
            starts[lane] = t
        if t in resets:
            ctrl.reset(resets[t])
        got.append(ctrl.act(obs[t]))
        for lane in range(b):  # the lane's state is the one Policy.act carries over its episode so far
            _sequential(ref, obs[starts[lane] : t + 1, lane])
            np.testing.assert_allclose(ctrl.policy.lane_state(lane)["h_in"], ref.state["h_in"], atol=1e-5)
    got = np.stack(got)
    for lane in range(b):
        bounds = sorted({0, *[t for t, ls in resets.items() if lane in ls], steps})
        for t0, t1 in zip(bounds[:-1], bounds[1:]):
            np.testing.assert_allclose(got[t0:t1, lane], _sequential(ref, obs[t0:t1, lane]), atol=1e-5)
    # the state matters: the same observations from a zero state each step give other actions
    stateless = np.stack([ref.session.run(["action"], {"observation": obs[t], "h_in": np.zeros((b, H), np.float32)})[0]
                          for t in range(steps)])
    assert np.abs(stateless[1:5, 0] - got[1:5, 0]).max() > 1e-3
    # and Policy.act_batch (a probe helper) is not a rollout: it runs the rows as one vehicle's sequence
    assert np.abs(ref.act_batch(obs[1]) - got[1]).max() > 1e-3


def test_runner_carries_and_resets_the_state_per_vehicle(gru_path, monkeypatch):
    """Through the evaluation runner's batched path (lanes refilled as episodes end): every
    episode's actions equal Policy.act stepped over that episode's observations from zero."""
    from mapless.controller.policy import load_policy
    from mapless.evaluation import runner
    from mapless.evaluation.planners import Controller, OnnxController
    from mapless.plant.scenario import parse_scenario

    class Recording(Controller):
        name = "recording"

        def __init__(self, inner):
            self.inner, self.episodes, self.current = inner, [], {}

        def reset(self, lanes):
            for i in lanes:
                self.current[int(i)] = []
                self.episodes.append(self.current[int(i)])
            self.inner.reset(lanes)

        def act(self, obs):
            a = self.inner.act(obs)
            for i, rec in self.current.items():
                rec.append((np.array(obs[i], dtype=np.float32), a[i].copy()))
            return a

    scn = parse_scenario({
        "format": 1, "name": "box", "world": {"north": 100.0, "east": 120.0, "walls": True},
        "start": {"north": 50.0, "east": 20.0, "heading_deg": 90.0},
        "targets": {"radius": 3.0, "points": [[50.0, 32.0], [70.0, 60.0]]},
        "episode": {"max_steps_per_target": 25},
        "obstacles": [{"kind": "box", "center": [30.0, 60.0], "size": [4.0, 30.0]}]}, "box.toml")
    monkeypatch.setattr(runner, "LANES", 3)  # 3 vehicles for 7 episodes: lanes restart mid-block
    rec = Recording(OnnxController(gru_path))
    spec = runner.EvalSpec(scn, controller=rec, episodes=7, seed=4, jitter_m=3.0, jitter_deg=60.0)
    results = runner.run_block(spec, runner.episode_setups(spec))
    assert len(results) == 7 and len(rec.episodes) == 7
    assert len({r.steps for r in results}) > 1  # episodes of different lengths: staggered restarts
    ref = load_policy(gru_path)
    for episode in rec.episodes:
        obs = np.stack([o for o, _ in episode])
        acts = np.stack([a for _, a in episode])
        np.testing.assert_allclose(acts, contract.clip_action(_sequential(ref, obs)), atol=1e-5)
    # the same through a policy path (the controller the workers build) gives the same episodes
    again = runner.run_block(runner.EvalSpec(scn, policy=str(gru_path), episodes=7, seed=4, jitter_m=3.0,
                                             jitter_deg=60.0), runner.episode_setups(spec))
    assert [r.to_dict() for r in again] == [r.to_dict() for r in results]


def test_fixed_batch_graph_runs_lane_by_lane(tmp_path):
    """A recurrent graph exported with a fixed batch of 1 is run one lane at a time, same actions."""
    from mapless.controller.policy import load_policy, probe_observations

    onnx = pytest.importorskip("onnx")
    src = _write_gru(tmp_path / "dyn.onnx")
    model = onnx.load(str(src))
    for v in list(model.graph.input) + list(model.graph.output):
        v.type.tensor_type.shape.dim[0].ClearField("dim_param")
        v.type.tensor_type.shape.dim[0].dim_value = 1
    onnx.save(model, str(tmp_path / "fixed.onnx"))
    fixed = load_policy(tmp_path / "fixed.onnx")
    dyn = load_policy(src)
    assert not fixed.batched and dyn.batched
    obs = probe_observations(15, seed=1).reshape(5, 3, contract.OBS_DIM)
    for t in range(5):
        if t == 3:
            fixed.reset_state([0])
            dyn.reset_state([0])
        np.testing.assert_allclose(fixed.run(obs[t]), dyn.run(obs[t]), atol=1e-5)


# -------------------------------------------------------------------------- the suite ---
def test_suite_seeds_are_held_out_and_fixed():
    seeds = S.world_seeds()
    assert len(seeds) == S.WORLDS_PER_FAMILY == 10 and len(set(seeds)) == 10
    assert all(0 <= s < HELD_OUT_SEEDS for s in seeds)
    assert not set(seeds) & set(range(2000, 2103))  # the baseline's tuning worlds
    assert S.suite_families() == family_names() == ["bars", "rocks", "piers", "slalom", "traps", "mixed"]
    assert S.episodes_per_world(200) == [20] * 10
    assert S.episodes_per_world(2) == [1, 1] + [0] * 8 and sum(S.episodes_per_world(57)) == 57
    assert S.episode_seed(0, "bars", 3) == S.episode_seed(0, "bars", 3)
    assert len({S.episode_seed(0, f, j) for f in family_names() for j in range(10)}) == 60
    dev = S.world_seeds("development")  # where the route planner is tuned: other worlds, also never trained on
    assert len(dev) == 60 and all(0 <= s < HELD_OUT_SEEDS for s in dev) and not set(dev) & set(seeds)
    wide = S.world_seeds("wide")  # held out as well: one episode on each of 200 worlds per family
    assert len(wide) == 200 and all(0 <= s < HELD_OUT_SEEDS for s in wide)
    assert not set(wide) & (set(seeds) | set(range(700_000, 710_000)))  # neither the suite's nor the tuning range
    assert S.episodes_per_world(200, len(wide)) == [1] * 200
    assert S.episode_seed(1, "bars", 3) != S.episode_seed(0, "bars", 3)


def test_world_intervals_count_worlds_not_episodes():
    from mapless.evaluation.metrics import wilson_interval

    same = [{"episodes": 20, "successes": 20, "collisions": 0, "timeouts": 0}] * 10
    w = S.world_intervals(same)
    assert w["success_ci95_worlds"] == pytest.approx(list(wilson_interval(10, 10)))  # n = 10 worlds, not 200 episodes
    assert w["collision_ci95_worlds"] == pytest.approx(list(wilson_interval(0, 10)))
    half = [{"episodes": 4, "successes": 2, "collisions": 1, "timeouts": 1}, {"episodes": 0, "successes": 0,
                                                                             "collisions": 0, "timeouts": 0}]
    assert S.world_intervals(half)["success_ci95_worlds"] == pytest.approx(list(wilson_interval(0.5, 1)))
    assert S.world_intervals([])["timeout_ci95_worlds"] is None


def _cli(argv, capsys):
    from mapless.cli import main

    rc = main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, gru_path):
    """The whole suite at one episode per family (world 0 of each), three controllers, one worker, twice."""
    from mapless.cli import main

    d = tmp_path_factory.mktemp("suite")
    docs = []
    for name in ("a.json", "b.json"):
        rc = main(["eval", "--suite", "generalisation", "--episodes-per-family", "1", "--policy", str(gru_path),
                   "--workers", "1", "--no-progress", "--json", str(d / name)])
        assert rc == 0
        docs.append(json.loads((d / name).read_text()))
    return d, docs


def test_suite_tiny_run_is_deterministic_with_every_key(tiny):
    from mapless.worlds import generate_world, scenario_toml

    _, (a, b) = tiny
    a.pop("run")
    b.pop("run")
    assert a == b  # same seeds -> same worlds and the same results
    assert a["suite"] == "generalisation" and a["complete"] and a["n_targets"] == 3
    assert a["families"] == family_names() and a["episodes_per_family"] == 1
    assert all(s < a["held_out_seeds"] == HELD_OUT_SEEDS for s in a["world_seeds"])
    names = [c["name"] for c in a["controllers"]]
    assert names == ["default", "gru", "vfh"]
    gru = a["controllers"][1]
    assert gru["recurrent"] and gru["state"] == [{"input": "h_in", "output": "h_out", "shape": [1, H]}]
    for n in names:
        assert set(a["results"][n]) == set(family_names()) | {"all"}
        for f in family_names():
            e = a["results"][n][f]
            for key in ("episodes", "success_rate", "collision_rate", "timeout_rate", "success_ci95", "collision_ci95",
                        "timeout_ci95", "targets_reached_mean", "distance_ratio_to_optimum", "optimum_m", "worlds",
                        "success_ci95_worlds", "collision_ci95_worlds", "timeout_ci95_worlds", "common_worlds",
                        "distance_ratio_common_worlds"):
                assert key in e, (n, f, key)
            assert e["episodes"] == 1 and e["n_targets"] == 3
            assert e["success_rate"] + e["collision_rate"] + e["timeout_rate"] == pytest.approx(1.0)
            assert 0 <= e["targets_reached_mean"] <= 3
            assert (e["distance_ratio_to_optimum"] is None) == (e["successes"] == 0)
            assert (e["distance_ratio_common_worlds"] is None) == (e["common_worlds"] == 0)
        assert a["results"][n]["all"]["episodes"] == 6
    for f in family_names():
        (w,) = a["worlds"][f]
        assert w["seed"] == S.WORLD_SEED0 and w["n_targets"] == 3 and w["optimum_m"] > 0
        assert w["max_steps_per_target"] >= 500
    # a world of the suite is exactly generate_world(family, seed, 3), fresh
    assert scenario_toml(S.suite_world("piers", S.WORLD_SEED0)) == scenario_toml(generate_world("piers", S.WORLD_SEED0, 3))
    assert len(a["episode_results"]) == 18


def test_suite_report_section(tiny, tmp_path, capsys):
    d, (a, _) = tiny
    md = "\n".join(S.markdown_section(a, "suite.json"))
    for text in ("Generalisation", "900000-900009", "`default`", "`gru`", "`vfh`", "| piers |", "| **all** |",
                 "Success rate", "Timeout rate", "recurrent policy"):
        assert text in md, text
    assert "default" in S.format_table(a) and "slalom" in S.format_table(a)
    # mapless report refuses a file that is not a suite result before it evaluates anything
    (tmp_path / "x.json").write_text('{"episodes": 3}')
    for bad, message in ((tmp_path / "none.json", "no such file"), (tmp_path / "x.json", "not a suite result")):
        rc, _, err = _cli(["report", "--out", str(tmp_path / "rep"), "--suite-json", str(bad), "--no-progress"], capsys)
        assert rc == 2 and "--suite-json" in err and message in err and len(err.strip().splitlines()) == 1
    assert S.load_suite_json(d / "a.json")["suite"] == "generalisation"


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--suite", "everything"], "--suite everything: unknown suite"),
        (["--suite", "generalisation", "--episodes-per-family", "0"], "--episodes-per-family 0"),
        (["--suite", "generalisation", "--episodes-per-family", "2.5"], "--episodes-per-family 2.5"),
        (["--suite", "generalisation", "--episodes-per-family", "lots"], "--episodes-per-family lots"),
        (["--suite", "generalisation", "--scenario", "training"], "--scenario training: not with --suite"),
        (["--suite", "generalisation", "--episodes", "5"], "--episodes: not with --suite"),
        (["--suite", "generalisation", "--current", "-0.25,0"], "--current: not with --suite"),
        (["--suite", "generalisation", "--plot", "x.png"], "--plot: not with --suite"),
        (["--suite", "generalisation", "--policy", "missing.onnx"], "--policy missing.onnx: no such file"),
        (["--suite", "generalisation", "--planner", "astar"], "--planner astar: unknown planner"),
        (["--suite", "generalisation", "--planner", "none", "--no-default-policy"], "nothing to evaluate"),
        (["--scenario", "training", "--episodes-per-family", "3"], "--episodes-per-family: only with --suite"),
        (["--scenario", "training", "--no-default-policy"], "--no-default-policy: only with --suite"),
        (["--episodes", "1"], "--scenario"),
    ],
)
def test_suite_refuses_bad_arguments(argv, message, capsys):
    rc, _, err = _cli(["eval", *argv, "--no-progress", "--workers", "1"], capsys)
    assert rc == 2 and message in err, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_suite_api_refusals(tmp_path):
    with pytest.raises(UserError, match="--episodes-per-family -3"):
        S.check_episodes_per_family("-3")
    with pytest.raises(UserError, match="unknown world family"):
        S.run_suite([S.SuiteController("vfh", "planner", "vfh")], 1, families=["reef"])
    with pytest.raises(UserError, match="--suite"):
        S.run_suite([S.SuiteController("vfh", "planner", "vfh")], 1, suite="other")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(UserError, match="bad.onnx"):
        S.resolve_controllers([str(bad)], "vfh")
    twice = S.resolve_controllers([], "vfh,vfh", default_policy=False)
    assert [c.name for c in twice] == ["vfh", "vfh-2"]
