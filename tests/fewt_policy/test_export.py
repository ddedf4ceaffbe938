"""ONNX export: onnxruntime runs the deployable graph and matches PyTorch (issue 13, part 4)."""

import hashlib
import json

import numpy as np
import pytest
import torch

from fewt_policy import InferenceGraph, make_policy
from fewt_policy.checkpoint import save_checkpoint
from fewt_policy.export import ExportConfig, example_inputs, export

ort = pytest.importorskip("onnxruntime")
onnx = pytest.importorskip("onnx")

pytestmark = pytest.mark.slow


def _policy(preset: str, scale: str, **overrides):
    torch.manual_seed(0)
    policy = make_policy(preset, scale, **overrides)
    cfg = policy.config
    g = torch.Generator().manual_seed(1)
    dims = {"qpos": cfg.state_dim, "actions": cfg.action_dim} | ({"imu": cfg.imu_dim} if cfg.use_imu else {})
    stats = {k: {"mean": torch.randn(d, generator=g), "std": 0.5 + torch.rand(d, generator=g)} for k, d in dims.items()}
    policy.set_normalization(stats)
    with torch.no_grad():  # FE-EMA's alpha gate and TS-DWT start at neutral values; make them matter
        for name, p in policy.named_parameters():
            if "alpha" in name or "ts_dwt" in name:
                p.add_(0.1 * torch.randn(p.shape, generator=g))
    return policy.eval()


@pytest.mark.parametrize(("preset", "scale", "overrides"), [
    ("fewt", "cpu", {}),
    ("fewt_imu", "cpu", {}),
    ("fewt", "full", {"image_size": (480, 640)}),
])
def test_onnxruntime_matches_torch(tmp_path, preset, scale, overrides, resnet18_weights):
    if scale == "full":  # ACT's recipe starts from ImageNet weights: a local file in their layout
        overrides = {**overrides, "backbone_weights": resnet18_weights}
    policy = _policy(preset, scale, **overrides)
    ckpt = save_checkpoint(tmp_path / "p.safetensors", policy, step=0)
    result = export(ExportConfig(ckpt=str(ckpt), out=str(tmp_path / "p.onnx")))
    assert result["max_abs_diff"] <= 1e-4
    # What the file says of itself (`fewt export` is this function: test_cli_output runs the command).
    meta = {p.key: p.value for p in onnx.load(result["path"]).metadata_props}
    assert json.loads(meta["fewt_config"])["name"] == preset
    assert meta["fewt_checkpoint_sha256"] == hashlib.sha256(ckpt.read_bytes()).hexdigest()
    assert not list(tmp_path.glob(".*tmp*"))  # the atomic write left nothing behind
    # An independent batch size through the dynamic axis, against the policy's own robot-facing API.
    session = ort.InferenceSession(result["path"], providers=["CPUExecutionProvider"])
    inputs = example_inputs(policy, batch=3, seed=7)
    names = [i.name for i in session.get_inputs()]
    assert names == ["qpos", "images"] + (["imu"] if policy.config.use_imu else [])
    (got,) = session.run(["actions"], {n: x.numpy() for n, x in zip(names, inputs)})
    obs = dict(zip(names, inputs))
    expected = policy.predict_action_chunk(obs).numpy()
    assert got.shape == (3, policy.config.chunk_size, policy.config.action_dim)
    np.testing.assert_allclose(got, expected, atol=1e-4, rtol=0)
    assert np.abs(expected).max() > 1e-2  # not a vacuous comparison of zeros


def test_raw_graph_is_the_normalised_graph_in_environment_units():
    policy = _policy("act", "cpu")
    qpos, images = example_inputs(policy, batch=2)
    with torch.no_grad():
        raw = InferenceGraph(policy, raw=True)(qpos, images)
        norm_q = (qpos - policy.qpos_mean) / policy.qpos_std
        norm_i = (images - policy.image_mean) / policy.image_std
        net = InferenceGraph(policy, raw=False)(norm_q, norm_i)
    torch.testing.assert_close(raw, net * policy.actions_std + policy.actions_mean)
