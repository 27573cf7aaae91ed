"""ONNX export: checker, metadata, and onnxruntime == PyTorch to 1e-5; the shipped default policy."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

import torch  # noqa: E402

from mapless.controller import contract  # noqa: E402
from mapless.errors import UserError  # noqa: E402
from mapless.controller.policy import load_policy  # noqa: E402
from mapless.training.export import export_onnx, resolve_checkpoint, torch_policy  # noqa: E402
from mapless.training.ppo import PPOConfig, Trainer  # noqa: E402

DEFAULT_POLICY = Path(__file__).resolve().parents[1] / "controller" / "policies" / "default.onnx"


def random_observations(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    obs = np.empty((n, contract.OBS_DIM), dtype=np.float32)
    obs[:, :10] = rng.uniform(0, 20, (n, 10))
    obs[:, 10:12] = rng.uniform(-400, 400, (n, 2))
    obs[:, 12] = rng.uniform(-0.5, 2.5, n)
    obs[:, 13] = rng.uniform(-1, 1, n)
    obs[:, 14] = rng.uniform(-1.5, 1.5, n)
    return obs


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A checkpoint with the real architecture (3 x 512 Swish), non-trivial normalisation and an
    actor whose outputs reach beyond the action ranges (so the clipping inside the graph matters)."""
    cfg = PPOConfig(scenario="training", num_envs=2, num_steps=8, progress=False)
    t = Trainer(cfg)
    rng = np.random.default_rng(1)
    t.agent.obs_rms.update(random_observations(5000, seed=2) * rng.uniform(0.5, 2.0, contract.OBS_DIM))
    with torch.no_grad():
        t.agent.actor[-1].weight.mul_(300.0)
        t.agent.actor[-1].bias.copy_(torch.tensor([0.4, -0.1]))
    path = tmp_path_factory.mktemp("ckpt") / "latest.pt"
    t.save(path)
    return path


def test_export_checker_metadata_and_equality(checkpoint, tmp_path):
    out = export_onnx(checkpoint, tmp_path / "policy.onnx")
    model = onnx.load(str(out))
    onnx.checker.check_model(model)
    meta = {p.key: p.value for p in model.metadata_props}
    for k, v in contract.ONNX_METADATA.items():
        assert meta[k] == v
    assert meta["mapless.curriculum"] == "model3" and meta["mapless.scenario"] == "training"
    assert [i.name for i in model.graph.input] == [contract.ONNX_INPUT_NAME]
    assert [o.name for o in model.graph.output] == [contract.ONNX_OUTPUT_NAME]

    obs = random_observations(10_000, seed=3)
    ort_out = load_policy(out)(obs)
    with torch.no_grad():
        torch_out = torch_policy(checkpoint)(torch.as_tensor(obs)).numpy()
    assert ort_out.shape == (10_000, 2) and ort_out.dtype == np.float32
    np.testing.assert_allclose(ort_out, torch_out, rtol=0, atol=1e-5)
    # the clipping is inside the graph, and was exercised
    assert ort_out[:, 0].min() >= -0.2 and ort_out[:, 0].max() <= 1.0 and np.abs(ort_out[:, 1]).max() <= 1.0
    assert (ort_out[:, 0] == 1.0).any() and (ort_out[:, 0] == np.float32(-0.2)).any()
    # a single observation (batch of one) works too
    one = load_policy(out)(obs[:1])
    np.testing.assert_allclose(one, torch_out[:1], rtol=0, atol=1e-5)


def test_export_cli_and_errors(checkpoint, tmp_path):
    from mapless.cli import main

    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "final.pt").write_bytes(checkpoint.read_bytes())
    assert resolve_checkpoint(run) == run / "checkpoints" / "final.pt"
    assert main(["export", str(run), "--out", str(tmp_path / "p.onnx")]) == 0
    assert (tmp_path / "p.onnx").stat().st_size > 1_000_000  # 3 x 512 weights
    with pytest.raises(UserError):
        resolve_checkpoint(tmp_path / "nowhere")
    bad = tmp_path / "bad.pt"
    bad.write_text("not a checkpoint")
    assert main(["export", str(bad), "--out", str(tmp_path / "q.onnx")]) == 2


def test_shipped_default_policy_follows_the_contract():
    if not DEFAULT_POLICY.exists():
        pytest.skip("no default policy shipped yet")
    model = onnx.load(str(DEFAULT_POLICY))
    onnx.checker.check_model(model)
    meta = {p.key: p.value for p in model.metadata_props}
    for k, v in contract.ONNX_METADATA.items():
        assert meta[k] == v
    act = load_policy(DEFAULT_POLICY)(random_observations(256, seed=4))
    assert act.shape == (256, 2)
    assert np.all(act >= contract.ACTION_LOW) and np.all(act <= contract.ACTION_HIGH)
