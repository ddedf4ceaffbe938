"""Grad-CAM heat maps of a policy's prediction over a camera image (paper Fig. 3), with pytorch-grad-cam.

The target is a regression quantity, never the classifier default: the L2 norm of the first
predicted action (``"first_action"``) or one joint of it (an int index).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..constants import IMAGES
from ..modeling_fewt import FEWTPolicy, InferenceGraph
from .plots import _save, subplots

__all__ = ["GradCamConfig", "PolicyCAM", "cam_grid", "cam_panel", "default_target_layer", "episode_observation",
           "gradcam_maps", "gradcam_panel"]

CAM_METHODS = ("gradcam", "layercam", "hirescam")


@dataclass
class GradCamConfig:
    """What ``fewt gradcam`` explains.

    Args:
        ckpt: The checkpoints, one panel each (e.g. ACT and FEWT).
        episode: An episode_*.hdf5 whose frame is explained.
        names: A panel title per checkpoint (default: each checkpoint's run folder).
        frame: Time step of the episode to explain.
        camera: Which of the policy's cameras to explain.
        target: ``first_action`` (the L2 norm of the first predicted action) or a joint index.
        method: The CAM method (pytorch-grad-cam's gradcam, layercam or hirescam).
        out: The PNG to write.
    """

    ckpt: tuple[str, ...]
    episode: str
    names: tuple[str, ...] | None = None
    frame: int = 0
    camera: str = "top"
    target: str | int = "first_action"
    method: str = "gradcam"
    out: str = "gradcam.png"

    def __post_init__(self) -> None:
        if not self.ckpt:
            raise ValueError("GradCamConfig.ckpt must name at least one checkpoint")
        if self.names is not None and len(self.names) != len(self.ckpt):
            raise ValueError(f"GradCamConfig.names gives {len(self.names)} titles for {len(self.ckpt)} checkpoints")
        if self.method not in CAM_METHODS:
            raise ValueError(f"GradCamConfig.method must be one of {CAM_METHODS}; got {self.method!r}")
        if isinstance(self.target, str) and self.target.isdigit():
            self.target = int(self.target)
        if self.target != "first_action" and not isinstance(self.target, int):
            raise ValueError(f"GradCamConfig.target must be 'first_action' or a joint index; got {self.target!r}")
        if not isinstance(self.frame, int) or self.frame < 0:
            raise ValueError(f"GradCamConfig.frame must be an int >= 0; got {self.frame!r}")


class PolicyCAM(nn.Module):
    """``forward(image (B, 3, H, W)) -> (B, K * A)``: one camera varies, the rest of the observation is fixed.

    The image is in [0, 1]; the output is the normalised chunk of :class:`InferenceGraph` (``raw=False``).
    """

    def __init__(self, policy: FEWTPolicy, obs: dict[str, torch.Tensor], camera: int = 0) -> None:
        super().__init__()
        self.policy, self.camera, self.graph = policy, camera, InferenceGraph(policy, raw=False)
        self.qpos, self.images, self.imu = policy._prepare(obs)  # normalised, (1, ...)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        image = (image - self.policy.image_mean) / self.policy.image_std
        images = self.images.expand(image.shape[0], *self.images.shape[1:]).clone()
        images[:, self.camera] = image
        qpos = self.qpos.expand(image.shape[0], -1)
        imu = None if self.imu is None else self.imu.expand(image.shape[0], -1)
        return self.graph(qpos, images, imu).flatten(1)


def default_target_layer(policy: FEWTPolicy) -> nn.Module:
    """The backbone's ``layer4`` (which ends with the FE-EMA / EMA block when there is one)."""
    return policy.model.backbone.layer4


def _target(kind: str | int, action_dim: int):
    if kind == "first_action":
        return lambda out: out[:action_dim].norm()
    if isinstance(kind, int):
        if not 0 <= kind < action_dim:
            raise ValueError(f"joint index {kind} is outside [0, {action_dim})")
        return lambda out: out[kind]
    raise ValueError(f"target must be 'first_action' or a joint index; got {kind!r}")


# method -> (pytorch-grad-cam class, label)
_METHODS = {"gradcam": ("GradCAM", "Grad-CAM"), "layercam": ("LayerCAM", "LayerCAM"),
            "hirescam": ("HiResCAM", "HiResCAM")}
METHODS = tuple(_METHODS)


def _cam_class(method: str):
    import pytorch_grad_cam as pgc  # optional: the analysis extra

    if method not in _METHODS:
        raise ValueError(f"unknown CAM method {method!r}; choose from {METHODS}")
    return getattr(pgc, _METHODS[method][0])


def gradcam_maps(policy: FEWTPolicy, obs: dict[str, torch.Tensor], camera: int = 0,
                 target: str | int = "first_action", layer: nn.Module | None = None,
                 method: str = "gradcam") -> np.ndarray:
    """CAM ``(H, W)`` in [0, 1] of ``target`` for camera ``camera`` of a single observation.

    An all-zero Grad-CAM map is a real outcome (no channel's average gradient raises the target);
    ``method="layercam"`` weighs activations by their positive gradients element-wise instead.
    """
    policy.eval()
    wrapper = PolicyCAM(policy, obs, camera)
    layer = layer or default_target_layer(policy)
    image = obs[IMAGES][:, camera].float()
    with _cam_class(method)(model=wrapper, target_layers=[layer]) as cam:
        maps = cam(input_tensor=image, targets=[_target(target, policy.config.action_dim)])
    return maps[0]


def gradcam_panel(policies: Sequence[tuple[str, FEWTPolicy]], obs: dict[str, torch.Tensor], out: str | os.PathLike,
                  camera: int = 0, target: str | int = GradCamConfig.target, title: str | None = None,
                  method: str = GradCamConfig.method) -> Path:
    """Side-by-side panel (paper Fig. 3): the frame, then each policy's heat map over it. Writes a PNG."""
    frame = obs[IMAGES][0, camera].permute(1, 2, 0).cpu().numpy()
    heats = [(name, gradcam_maps(policy, obs, camera, target, method=method)) for name, policy in policies]
    return cam_panel(frame, heats, out, target, title, method)


def cam_panel(frame: np.ndarray, heats: Sequence[tuple[str, np.ndarray]], out: str | os.PathLike,
              target: str | int = "first_action", title: str | None = None, method: str = "gradcam") -> Path:
    """The panel of :func:`gradcam_panel` from maps already computed (:func:`gradcam_maps`).

    Args:
        frame: the camera frame ``(H, W, 3)``, floats in [0, 1] or uint8.
        heats: ``(name, map)`` pairs, each map ``(H, W)`` in [0, 1].
    """
    return cam_grid([(None, frame, heats)], out, target, title, method)


def cam_grid(rows: Sequence[tuple[str | None, np.ndarray, Sequence[tuple[str, np.ndarray | None]]]],
             out: str | os.PathLike, target: str | int = "first_action", title: str | None = None,
             method: str = "gradcam") -> Path:
    """Maps already computed, one row per frame: the frame, then each map over it. Writes a PNG.

    Args:
        rows: ``(label, frame, heats)`` per row: ``label`` prefixes the row's panel titles (``None``: no
            prefix), ``frame`` is ``(H, W, 3)`` (floats in [0, 1] or uint8) and ``heats`` are ``(name, map)``
            pairs, each map ``(H, W)`` in [0, 1], or ``None`` for a map that is missing (an empty panel).
            Every row has the same number of maps.
    """
    _cam_class(method)  # an unknown method fails before anything is drawn
    if not rows:
        raise ValueError("cam_grid needs at least one row")
    widths = {len(heats) for _, _, heats in rows}
    if len(widths) != 1:
        raise ValueError(f"every row needs the same number of maps; got {sorted(widths)}")
    for label, frame, heats in rows:
        for name, heat in heats:
            if heat is not None and heat.shape != frame.shape[:2]:
                raise ValueError(f"{label or ''} {name}'s map is {heat.shape}; expected the frame's "
                                 f"{frame.shape[:2]}".lstrip())
    cols = widths.pop() + 1
    fig, axes = subplots(len(rows), cols, figsize=(4.2 * cols, 3.6 * len(rows)), squeeze=False)
    im = None
    for row_axes, (label, frame, heats) in zip(axes, rows):
        prefix = f"{label}, " if label else ""
        row_axes[0].imshow(frame)
        row_axes[0].set_title(f"{prefix}camera frame")
        for ax, (name, heat) in zip(row_axes[1:], heats):
            if heat is None:  # an empty panel of the frame's shape, so the rows stay aligned
                ax.imshow(np.full(frame.shape[:2], 0.9), cmap="gray", vmin=0, vmax=1)
                ax.set_title(f"{prefix}{name}: no map")
                continue
            ax.imshow(frame)
            im = ax.imshow(heat, cmap="jet", alpha=0.45, vmin=0, vmax=1)
            ax.set_title(f"{prefix}{name}: {_METHODS[method][1]}"
                         + ("\n(no positive evidence)" if heat.max() <= 0 else ""))
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
    if im is not None:
        cbar = fig.colorbar(im, ax=list(axes.flat), fraction=0.025, pad=0.02)
        cbar.set_label("relevance (normalised)")
    what = "first predicted action (L2 norm)" if target == "first_action" else f"joint {target} of the first action"
    fig.suptitle(title or f"{method} of the {what}, backbone layer4")
    return _save(fig, out)


def episode_observation(episode: str | os.PathLike, config, frame: int = 0) -> dict[str, torch.Tensor]:
    """The policy's observation (batch of one) at time step ``frame`` of a recorded episode."""
    from ..dataset import EpisodeDataset

    sample = EpisodeDataset([str(episode)], config)[(0, frame)]
    obs = {"qpos": sample["qpos"][None], "images": sample["images"][None]}
    if config.use_imu:
        obs["imu"] = sample["imu"][None]
    return obs
