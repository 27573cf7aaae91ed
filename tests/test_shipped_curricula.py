"""The four curricula's policies that `mapless report` compares ship with what says how they were made."""
import csv
import json
from pathlib import Path

import pytest

from mapless.controller.policy import DEFAULT_POLICY, load_policy

CURRICULA = DEFAULT_POLICY.parent / "curricula"


@pytest.mark.parametrize("model", ["model1", "model2", "model3", "model4"])
def test_each_curriculum_ships_a_checked_policy_its_curve_and_equal_budgets(model):
    policy = load_policy(CURRICULA / f"{model}.onnx")
    md = policy.metadata
    assert md["mapless.curriculum"] == model and md["mapless.source"] == "mapless train"
    config = json.loads(md["mapless.config"])
    # the same budget, seed and scenario for all four: only the curriculum differs
    assert (int(md["mapless.steps"]), md["mapless.seed"], md["mapless.scenario"]) == (1310720, "1", "training")
    assert config["total_steps"] == 1310720 and config["curriculum"] == model and config["random_current"] == 0.0
    with open(CURRICULA / f"{model}.csv") as f:
        rows = list(csv.DictReader(f))
    assert int(rows[-1]["global_step"]) == int(md["mapless.steps"])  # the curve is this run's, to its end
    assert model in Path(CURRICULA / "README.md").read_text()
