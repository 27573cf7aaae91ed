"""Ray: `mapless eval --ray` gives the local path's results, `mapless sweep` trains, survives an
interruption and exports its best trial, and bad input gets one line each.

One local cluster (2 CPUs) is shared by the module; the test with a broken second node runs last
because it adds a node to that cluster.
"""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray")

from mapless.cli import main  # noqa: E402
from mapless.errors import UserError  # noqa: E402
from mapless.evaluation import ray_backend  # noqa: E402

MAPLESS = [sys.executable, "-m", "mapless.cli"]
# no usage report from the test clusters (inherited by their processes and the subprocesses here)
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")


@pytest.fixture(scope="module")
def cluster():
    """The module's Ray cluster; yields its address (what `ray start --head` would print)."""
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level="WARNING")
    try:
        yield ray.get_runtime_context().gcs_address
    finally:
        ray.shutdown()


def _cli(argv, capsys):
    rc = main(argv)
    return rc, capsys.readouterr()


# ------------------------------------------------------------------------- evaluation ---
def test_eval_on_ray_equals_the_local_path(cluster, tmp_path, capsys):
    # 140 episodes: two blocks of runner.BLOCK, so two tasks whose results are put back in order
    # (the optimum is the driver's work either way)
    common = ["eval", "--scenario", "training", "--episodes", "140", "--seed", "3", "--no-optimum", "--no-progress"]
    rc, _ = _cli(common + ["--workers", "1", "--json", str(tmp_path / "local.json")], capsys)
    assert rc == 0
    rc, out = _cli(common + ["--ray", cluster, "--json", str(tmp_path / "ray.json")], capsys)
    assert rc == 0
    assert "ran on the Ray cluster" in out.out
    local, remote = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("local", "ray"))
    assert len(remote["episode_results"]) == 140
    assert [e["index"] for e in remote["episode_results"]] == list(range(140))
    assert remote == local


def test_suite_on_ray_equals_the_local_path(cluster):
    from mapless.evaluation import suite as S

    controllers = S.resolve_controllers([], "vfh")
    kw = dict(episodes_per_family=2, seed=5, families=["rocks"])
    local = S.run_suite(controllers, workers=1, **kw)
    remote = S.run_suite(controllers, workers=2, executor=ray_backend.RayExecutor(), **kw)
    assert local.pop("run")["workers"] == 1
    assert remote.pop("run")["workers"] == 2
    assert len(remote["episode_results"]) == 2 * len(controllers)
    assert remote == local


def test_eval_ray_refuses_workers_and_an_unreachable_address(cluster, capsys):
    rc, out = _cli(["eval", "--scenario", "training", "--episodes", "2", "--ray", cluster, "--workers", "2"], capsys)
    assert rc == 2
    assert [ln for ln in out.err.splitlines() if ln.startswith("mapless ")] == [
        "mapless eval: error: --workers 2: not with --ray (the cluster's CPUs run the tasks)"]
    # a fresh process (this one is connected already): nothing listens on port 1
    r = subprocess.run(MAPLESS + ["eval", "--scenario", "training", "--episodes", "2", "--ray", "127.0.0.1:1"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines() == [r.stderr.strip().splitlines()[-1]]
    assert "--ray 127.0.0.1:1: no Ray cluster answers there" in r.stderr
    assert "ray start --head" in r.stderr


def test_a_port_that_is_not_a_ray_cluster_is_one_line_at_once(cluster):
    """A web server where the GCS should be (the dashboard's port, a typo): ray.init hung there,
    printing a warning a second; the check asks for the cluster id with a deadline instead."""
    import http.server
    import threading

    web = http.server.HTTPServer(("127.0.0.1", 0), http.server.SimpleHTTPRequestHandler)
    threading.Thread(target=web.serve_forever, daemon=True).start()
    address = f"127.0.0.1:{web.server_address[1]}"
    try:
        t0 = time.monotonic()
        with pytest.raises(UserError, match=rf"^--ray {address}: something answers there but not a Ray cluster's GCS"):
            ray_backend._resolve(address, "--ray")
        assert time.monotonic() - t0 < 60
    finally:
        web.shutdown()
        web.server_close()
    assert ray_backend._resolve(cluster, "--ray") == cluster  # the real GCS passes the check


def test_without_ray_installed_one_line_says_what_to_install(tmp_path):
    # `import ray` fails as it does where Ray is not installed
    code = ("import sys; sys.modules['ray'] = None; from mapless.cli import main; "
            "sys.exit(main(sys.argv[1:]))")
    for argv in (["eval", "--scenario", "training", "--episodes", "2", "--ray"],
                 ["sweep", str(tmp_path / "any.toml")]):
        r = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=120)
        assert r.returncode == 2, r.stderr
        assert r.stderr.strip() == f"mapless {argv[0]}: error: {ray_backend.INSTALL_HINT}"


def test_a_task_whose_code_is_missing_on_the_node_is_one_line(cluster, tmp_path, monkeypatch):
    # a module only this process can import stands for a node without the mapless wheel: Ray
    # fails the same way when it unpickles the task's function there
    (tmp_path / "only_here_mod.py").write_text("def double(x):\n    return 2 * x\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    import only_here_mod

    # the function as a task's argument (RayExecutor), and as the task's own function
    future = ray_backend.RayExecutor().submit(only_here_mod.double, 2)
    failures = [future.exception(timeout=120)]
    with pytest.raises(ray.exceptions.RayTaskError) as err:
        ray.get(ray.remote(only_here_mod.double).remote(2), timeout=120)
    failures.append(ray_backend.task_error(err.value))
    for exc in failures:
        assert isinstance(exc, UserError)
        assert str(exc).startswith("Ray node ")
        assert "the task's code does not import there" in str(exc)
        assert "No module named 'only_here_mod'" in str(exc)
        assert len(str(exc).splitlines()) == 1


# ------------------------------------------------------------------------------ sweep ---
TINY = """\
name = "tiny"
metric = "eval_success_rate"
[train]
scenario = "training"
total_steps = {steps}
num_envs = 4
num_steps = 8
num_minibatches = 1
update_epochs = 1
hidden = 16
layers = 1
checkpoint_every = 1
[grid]
seed = [1, 2]
[eval]
episodes = 2
optimum = false
"""
UPDATES = 400  # per trial: long enough that an interrupt lands while both still train


@pytest.mark.parametrize("text, message", [
    ("[grid]\nlrate = [1e-4]\n", "[grid] unknown key 'lrate'"),
    ("tirals = 2\n", "unknown key 'tirals'"),
    ("[train]\nseed = 'one'\n", "[train] seed = 'one': expected int"),
    ("[grid]\nseed = 1\n", "[grid] seed: a non-empty list"),
    ("[eval]\nepisodes = 10\nscenery = 'training'\n", "[eval] unknown key 'scenery'"),
    ("metric = 'wins'\n", "metric = 'wins': not a reported metric"),
    ("[grid]\ncurriculum = ['model3', 'model9']\n", "curriculum 'model9' is none of"),
])
def test_sweep_file_refusals_name_the_file_and_the_key(tmp_path, text, message, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    rc, out = _cli(["sweep", str(path), "--out", str(tmp_path / "out")], capsys)
    assert rc == 2
    lines = [ln for ln in out.err.splitlines() if ln.startswith("mapless ")]  # not the cluster's workers' logs
    assert len(lines) == 1
    line = lines[0]
    assert line.startswith(f"mapless sweep: error: {path}: ")
    assert message in line
    assert not (tmp_path / "out").exists()


def _rows(csv_path: Path) -> list[int]:
    lines = csv_path.read_text().splitlines()
    col = lines[0].split(",").index("update")
    return [int(float(ln.split(",")[col])) for ln in lines[1:]]


@pytest.mark.slow
def test_sweep_runs_is_interrupted_resumes_and_its_best_trial_exports(cluster, tmp_path, capsys):
    from mapless.controller.policy import load_policy

    sweep_file = tmp_path / "tiny.toml"
    sweep_file.write_text(TINY.format(steps=4 * 8 * UPDATES))
    out = tmp_path / "sweeps"
    exp = out / "tiny"
    # the sweep as a user runs it, on this cluster, and Ctrl-C once both trials have checkpoints
    proc = subprocess.Popen(MAPLESS + ["sweep", str(sweep_file), "--out", str(out), "--ray", cluster],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            done = [p for p in exp.glob("*/progress.csv") if p.read_text().count("\n") >= 4]  # header + 3 rows
            if len(done) == 2 and len(list(exp.glob("*/checkpoints/latest.pt"))) == 2:
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.communicate()[0][-3000:]
        proc.send_signal(signal.SIGINT)
        log, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, log[-3000:]
    assert "--resume" in log
    first = json.loads((exp / "sweep-results.json").read_text())
    unfinished = {t["path"] for t in first["trials"] if t["state"] == "unfinished"}
    assert unfinished, log[-3000:]

    # the same file and folder again, with --resume: every trial ends, the unfinished ones from
    # their own checkpoints
    rc, res = _cli(["sweep", str(sweep_file), "--out", str(out), "--resume"], capsys)
    assert rc == 0, res.out[-3000:]
    doc = json.loads((exp / "sweep-results.json").read_text())
    assert sorted(t["grid"]["seed"] for t in doc["trials"]) == [1, 2]
    for t in doc["trials"]:
        folder = Path(t["path"])
        assert t["state"] == "done"
        assert t["metrics"]["update"] == UPDATES
        assert _rows(folder / "progress.csv") == list(range(1, UPDATES + 1))  # each update once
        assert (folder / "checkpoints" / "final.pt").is_file()
        ev = json.loads((folder / "eval.json").read_text())
        assert len(ev["episode_results"]) == 2
        assert t["metrics"]["eval_success_rate"] == ev["success_rate"]
        if t["path"] in unfinished:
            assert 3 <= t["metrics"]["resumed_at_update"] < UPDATES
    assert doc["best"] in {t["path"] for t in doc["trials"]}
    assert f"mapless export {doc['best']}" in res.out

    rc, res = _cli(["export", doc["best"], "--out", str(tmp_path / "best.onnx")], capsys)
    assert rc == 0
    obs = np.random.default_rng(0).normal(size=(3, 15)).astype(np.float32)
    best = load_policy(tmp_path / "best.onnx")
    trial_policy = load_policy(Path(doc["best"]) / "policy.onnx")
    np.testing.assert_array_equal(best.act_batch(obs), trial_policy.act_batch(obs))

    rc, res = _cli(["sweep", str(sweep_file), "--out", str(out)], capsys)
    assert rc == 2 and "already holds a sweep (add --resume" in res.err


# ------------------------------------------------------------ a node without the core ---
@pytest.mark.slow
def test_a_node_that_cannot_load_the_c_core_is_named(cluster):
    """A second node whose mapless finds no C core (as where the wheel was installed without
    it); last in the module: the node joins the shared cluster."""
    env = dict(os.environ, MAPLESS_AUVCORE=str(Path("/nonexistent") / "auvcore.so"))
    ray_bin = Path(sys.executable).with_name("ray")
    node = subprocess.Popen([str(ray_bin), "start", "--address", cluster, "--num-cpus", "1", "--block",
                             "--disable-usage-stats"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while sum(n["Alive"] for n in ray.nodes()) < 2:
            assert time.monotonic() < deadline and node.poll() is None, "the second node did not join"
            time.sleep(0.5)
        with pytest.raises(UserError) as err:
            ray_backend.check_nodes()
        line = str(err.value)
        assert line.startswith("Ray node ")
        assert "cannot load the plant library" in line and "/nonexistent/auvcore.so" in line
        assert "install the mapless wheel, with its C core, on every node" in line
        assert len(line.splitlines()) == 1
    finally:
        node.send_signal(signal.SIGTERM)
        node.wait(timeout=60)
        # `ray start` recorded this cluster as the machine's; it ends with the module
        recorded = Path(os.environ.get("RAY_TMPDIR") or "/tmp") / "ray" / "ray_current_cluster"
        if recorded.is_file() and recorded.read_text().strip() == cluster:
            recorded.unlink()
