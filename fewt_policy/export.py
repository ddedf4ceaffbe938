"""ONNX export of a trained policy: ``fewt export --ckpt C --out policy.onnx``.

The exported graph is what a robot runs at every replanning step (:class:`InferenceGraph`,
``raw=True``): z = 0 (the prior mean), the dataset normalisation of qpos (and IMU) and the ImageNet
normalisation of the images inside, one denormalised action chunk out.

========  ======================  =====================================================
name      shape                   meaning
========  ======================  =====================================================
qpos      ``(B, S)`` float32      joint positions as recorded
images    ``(B, N, 3, H, W)``     camera images, float32 in [0, 1], cameras in config order
imu       ``(B, imu_dim)``        IMU readings (only when the policy uses them)
actions   ``(B, K, A)`` float32   the action chunk, environment units
========  ======================  =====================================================

The batch axis is dynamic. The policy's config (JSON) and the checkpoint's SHA-256 are stored in
the model's ``metadata_props``, so a deployed file says what it is. Temporal ensembling or the
chunk queue stays on the robot's side: it is state across calls, not part of the graph.

The exporter is PyTorch's ``torch.export``-based one (``dynamo=True``, opset 18); the file is
written atomically, and ``check`` compares onnxruntime with PyTorch on random observations.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sim_tasks.atomic import atomic_write

from .checkpoint import file_sha256
from .constants import IMAGES, IMU, QPOS
from .modeling_fewt import FEWTPolicy, InferenceGraph

logger = logging.getLogger(__name__)

__all__ = ["ExportConfig", "export", "export_onnx", "check_onnx", "example_inputs"]

OUTPUT = "actions"


@dataclass
class ExportConfig:
    """An export run.

    Args:
        ckpt: Policy checkpoint (config and normalisation stats inside).
        out: Path of the ``.onnx`` file.
        opset: ONNX opset version (18 or newer: the exporter's own minimum).
        check: Compare onnxruntime with PyTorch on ``check_samples`` random observations.
        check_samples: Batch size of that comparison.
        tolerance: Largest absolute difference ``check`` accepts, in environment units.
    """

    ckpt: str
    out: str
    opset: int = 18
    check: bool = True
    check_samples: int = 2
    tolerance: float = 1e-4

    def __post_init__(self) -> None:
        if not str(self.out).endswith(".onnx"):
            raise ValueError(f"out must end in .onnx; got {self.out!r}")
        if self.opset < 18:
            raise ValueError(f"opset must be at least 18 (the torch.export-based exporter's minimum); got {self.opset}")
        if self.check_samples < 1:
            raise ValueError(f"check_samples must be at least 1; got {self.check_samples}")
        if not self.tolerance > 0:
            raise ValueError(f"tolerance must be positive; got {self.tolerance}")


def input_names(policy: FEWTPolicy) -> list[str]:
    """The graph's inputs, in order: qpos, images, and imu when the policy uses it."""
    return [QPOS, IMAGES] + ([IMU] if policy.config.use_imu else [])


def example_inputs(policy: FEWTPolicy, batch: int = 1, seed: int = 0) -> tuple[torch.Tensor, ...]:
    """Random observations in environment units: qpos and IMU around their dataset statistics."""
    g = torch.Generator().manual_seed(seed)
    cfg = policy.config
    qpos = policy.qpos_mean + policy.qpos_std * torch.randn(batch, cfg.state_dim, generator=g)
    images = torch.rand(batch, len(cfg.cameras), 3, *cfg.image_size, generator=g)
    inputs = (qpos, images)
    if cfg.use_imu:
        inputs += (policy.imu_mean + policy.imu_std * torch.randn(batch, cfg.imu_dim, generator=g),)
    return inputs


def export_onnx(policy: FEWTPolicy, out: str | os.PathLike, opset: int = 18,
                metadata: dict[str, str] | None = None) -> Path:
    """Export ``policy``'s inference graph to ``out`` (one self-contained file, written atomically)."""
    policy = policy.eval()
    graph = InferenceGraph(policy, raw=True).eval()
    inputs = example_inputs(policy, batch=2)
    batch = torch.export.Dim("batch", min=1, max=1024)
    names = input_names(policy)
    with torch.no_grad():
        program = torch.onnx.export(graph, inputs, dynamo=True, opset_version=opset, input_names=names,
                                    output_names=[OUTPUT], dynamic_shapes=tuple({0: batch} for _ in names),
                                    optimize=True, verbose=False)
    proto = program.model_proto
    meta = {"fewt_config": json.dumps(policy.config.to_dict(), sort_keys=True, default=str),
            "fewt_inputs": json.dumps(names), **(metadata or {})}
    for key, value in meta.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    data = proto.SerializeToString()
    return atomic_write(out, lambda tmp: tmp.write_bytes(data))


def check_onnx(policy: FEWTPolicy, path: str | os.PathLike, samples: int = 2, seed: int = 1) -> float:
    """Largest absolute difference between onnxruntime and PyTorch on random observations."""
    import onnxruntime as ort

    policy = policy.eval()
    inputs = example_inputs(policy, batch=samples, seed=seed)
    with torch.no_grad():
        expected = InferenceGraph(policy, raw=True)(*inputs).numpy()
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    (got,) = session.run([OUTPUT], {name: x.numpy() for name, x in zip(input_names(policy), inputs)})
    if got.shape != expected.shape:
        raise RuntimeError(f"onnxruntime returned shape {got.shape}; PyTorch {expected.shape}")
    return float(np.abs(got - expected).max())


def export(cfg: ExportConfig) -> dict[str, Any]:
    """Load the checkpoint, export it, and (with ``check``) verify it with onnxruntime.

    Raises:
        RuntimeError: onnxruntime differs from PyTorch by more than ``tolerance``; the file is removed.
    """
    from .train import load_policy

    policy = load_policy(cfg.ckpt)
    path = export_onnx(policy, cfg.out, cfg.opset, metadata={"fewt_checkpoint_sha256": file_sha256(cfg.ckpt)})
    result: dict[str, Any] = {"path": str(path), "bytes": path.stat().st_size, "inputs": input_names(policy),
                              "chunk": [policy.config.chunk_size, policy.config.action_dim]}
    if cfg.check:
        diff = check_onnx(policy, path, cfg.check_samples)
        result["max_abs_diff"] = diff
        if not diff <= cfg.tolerance:
            path.unlink()
            raise RuntimeError(f"onnxruntime differs from PyTorch by {diff:.3g} > tolerance {cfg.tolerance:g}; "
                               f"{str(path)!r} removed")
    logger.info("exported %s (%.1f MB)%s", path, result["bytes"] / 1e6,
                f", onnxruntime max |diff| {result['max_abs_diff']:.2g}" if cfg.check else "")
    return result
