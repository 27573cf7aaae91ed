"""`mapless eval --nav stack`: the selection of the navigation backend, and what it reports per episode."""
import json
import subprocess
import sys

import pytest

from mapless.controller.policy import DEFAULT_POLICY


def mapless(*args, **kw):
    exe = __import__("pathlib").Path(sys.executable).with_name("mapless")
    return subprocess.run([str(exe), *args], capture_output=True, text=True, **kw)


def test_one_navigation_layer_per_scenario_run():
    r = mapless("eval", "--scenario", "single-target", "--nav", "stack", "--route", "--episodes", "1")
    assert r.returncode != 0
    assert "--nav stack: not with --route" in r.stderr
    r = mapless("eval", "--scenario", "single-target", "--nav", "teleport")
    assert r.returncode != 0 and "--nav" in r.stderr


def test_the_suite_puts_the_stack_beside_the_old_planner():
    from mapless.evaluation.suite import resolve_controllers

    cols = resolve_controllers([], "none", route={}, nav_stack=True)
    assert [c.name for c in cols] == ["default", "default+route", "default+nav"]
    assert cols[1].spec_kwargs()["navigation"] == "routing" and cols[2].spec_kwargs()["navigation"] == "stack"
    assert "navigation" in cols[2].info and "route" not in cols[2].info


@pytest.mark.skipif(not DEFAULT_POLICY.is_file(), reason="no shipped policy")
def test_an_episode_through_the_stack_reports_its_states(tmp_path):
    out = tmp_path / "run.json"
    r = mapless("eval", "--scenario", "single-target", "--nav", "stack", "--episodes", "1", "--workers", "1",
                "--no-optimum", "--no-progress", "--json", str(out))
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    assert doc["controller"].endswith("+nav")
    episode = doc["episode_results"][0]
    nav = episode["navigation"]
    assert nav["state"] in ("FOLLOW_POLICY", "FOLLOW_ROUTE", "RECOVER", "UNREACHABLE")
    assert sum(nav["ticks"].values()) + nav["unsettled_ticks"] == episode["steps"]  # a tick keeps its last goal or is counted once
    assert all(set(t) == {"t_s", "from", "to", "reason"} for t in nav["transitions"])
