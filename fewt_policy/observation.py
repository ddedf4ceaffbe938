"""The policy's input contract: what ``select_action`` and ``predict_action_chunk`` take.

An observation is a mapping with these keys (``S`` state dim, ``N`` cameras, ``D`` IMU dim; the
batch axis ``B`` is optional, but the same for every key):

==========  ==========================================  ==============================================
key         shape                                       dtype and range
==========  ==========================================  ==============================================
``qpos``    ``(S,)`` or ``(B, S)``                      any real dtype, environment units (as recorded)
``images``  a mapping ``camera -> image``, each         ``uint8`` in [0, 255] (scaled by 1/255), or a
            ``(H, W, 3)`` / ``(B, H, W, 3)`` (our envs,  floating dtype in [0, 1]; anything else is
            ALOHA) or ``(3, H, W)`` / ``(B, 3, H, W)``  refused
            (LeRobot); or one array ``(N, 3, H, W)`` /
            ``(B, N, 3, H, W)``, cameras in config order
``imu``     ``(D,)`` or ``(B, D)`` (IMU policies only)  any real dtype, environment units
==========  ==========================================  ==============================================

Each value may be a numpy array or a torch tensor. ``H, W`` must be the policy's
``config.image_size``: resizing changes what the network sees, so it is the caller's decision
(LeRobot's wrapper resizes, with antialiasing, because gym-aloha renders at 480x640). A camera
mapping may hold more cameras than the policy uses; the missing ones are named in the error.

An environment observation of ``sim_tasks`` therefore goes in as it comes::

    obs, info = env.reset(seed=0)
    action = policy.select_action(obs)[0].numpy()    # (A,), environment units

:func:`to_policy_batch` is the converter; it checks types before shapes and names the key, the
value received and what was expected. The result is the batch layout of training: float32
``qpos (B, S)``, ``images (B, N, 3, H, W)`` in [0, 1] and ``imu (B, D)``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from .configuration_fewt import FEWTConfig
from .constants import IMAGES, IMU, QPOS

__all__ = ["to_policy_batch", "check_image_tensor"]


def _as_tensor(value: Any, key: str) -> torch.Tensor:
    """A torch view of a numpy array or tensor; anything else is refused by name."""
    if isinstance(value, torch.Tensor):
        return value
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "biuf":
            raise TypeError(f"observation[{key!r}] is a numpy array of dtype {value.dtype}; expected numbers")
        return torch.from_numpy(np.ascontiguousarray(value))
    raise TypeError(f"observation[{key!r}] must be a numpy array or a torch.Tensor; got {type(value).__name__}")


def _vector(value: Any, key: str, dim: int) -> tuple[torch.Tensor, bool]:
    """``(dim,)`` or ``(B, dim)`` real values as float32 ``(B, dim)``; also whether a batch axis came in."""
    x = _as_tensor(value, key)
    if x.dtype == torch.bool or x.is_complex():
        raise TypeError(f"observation[{key!r}] has dtype {x.dtype}; expected real numbers")
    if x.dim() == 1 and x.shape[0] == dim:
        return x.float()[None], False
    if x.dim() == 2 and x.shape[1] == dim:
        return x.float(), True
    raise ValueError(f"observation[{key!r}] has shape {tuple(x.shape)}; expected ({dim},) or (B, {dim})")


def check_image_tensor(images: torch.Tensor, where: str) -> None:
    """Refuse images that are not floating point within [0, 1], the range the policy normalises from.

    A uint8 image given as float without scaling (values up to 255) would otherwise be normalised as
    if it were a [0, 1] image, a silent wrong action.
    """
    if not images.is_floating_point():
        raise TypeError(f"{where} has dtype {images.dtype}; expected a float tensor in [0, 1] "
                        "(fewt_policy.observation.to_policy_batch scales uint8 images)")
    if images.numel():
        lo, hi = float(images.amin()), float(images.amax())
        if not (lo >= 0.0 and hi <= 1.0):
            raise ValueError(f"{where} has values in [{lo:.4g}, {hi:.4g}]; expected float images in [0, 1] "
                             "(uint8 images in [0, 255] are scaled when given as uint8)")


def _image(value: Any, where: str, size: tuple[int, int]) -> tuple[torch.Tensor, bool]:
    """One camera's image(s) as float ``(B, 3, H, W)`` in [0, 1]; also whether a batch axis came in."""
    x = _as_tensor(value, where)
    h, w = size
    if x.dtype == torch.bool or x.is_complex():
        raise TypeError(f"{where} has dtype {x.dtype}; expected uint8 or float images")
    if x.dim() in (3, 4) and tuple(x.shape[-3:]) == (h, w, 3):
        x = x.movedim(-1, -3)  # HWC -> CHW
    elif not (x.dim() in (3, 4) and tuple(x.shape[-3:]) == (3, h, w)):
        raise ValueError(f"{where} has shape {tuple(x.shape)}; expected ({h}, {w}, 3) or (3, {h}, {w}), with an "
                         f"optional leading batch axis (the policy's image_size is {h}x{w})")
    batched = x.dim() == 4
    return _scaled(x if batched else x[None], where), batched


def _scaled(x: torch.Tensor, where: str) -> torch.Tensor:
    """uint8 -> float in [0, 1]; floating images are checked to lie in [0, 1]; other dtypes refused."""
    if x.dtype == torch.uint8:
        return x.float().div_(255.0)
    if not x.is_floating_point():
        raise TypeError(f"{where} has dtype {x.dtype}; expected uint8 in [0, 255] or a float in [0, 1]")
    check_image_tensor(x, where)
    return x.float()


def _images(value: Any, config: FEWTConfig) -> tuple[torch.Tensor, bool]:
    """The ``images`` entry as float ``(B, N, 3, H, W)`` in [0, 1]; also whether a batch axis came in."""
    cams, size = tuple(config.cameras), tuple(config.image_size)
    if isinstance(value, Mapping):
        missing = [c for c in cams if c not in value]
        if missing:
            raise ValueError(f"observation['images'] lacks cameras {missing}; it has {sorted(value)} and the "
                             f"policy uses {list(cams)}")
        frames = [_image(value[c], f"observation['images'][{c!r}]", size) for c in cams]
        if len({b for _, b in frames}) > 1 or len({f.shape[0] for f, _ in frames}) > 1:
            raise ValueError("observation['images']: the cameras' images differ in batch size; got shapes "
                             f"{[tuple(f.shape) for f, _ in frames]}")
        return torch.stack([f for f, _ in frames], dim=1), frames[0][1]
    x = _as_tensor(value, IMAGES)
    n, (h, w) = len(cams), size
    if x.dim() in (4, 5) and tuple(x.shape[-4:]) == (n, 3, h, w):
        batched = x.dim() == 5
        return _scaled(x if batched else x[None], "observation['images']"), batched
    raise ValueError(f"observation['images'] has shape {tuple(x.shape)}; expected ({n}, 3, {h}, {w}) or "
                     f"(B, {n}, 3, {h}, {w}) for cameras {list(cams)} (or a mapping camera -> image)")


def to_policy_batch(obs: Mapping[str, Any], config: FEWTConfig,
                    device: torch.device | str | None = None) -> dict[str, torch.Tensor]:
    """Convert an observation (module docstring) to the policy's float32 batch layout.

    Args:
        obs: ``{"qpos", "images"[, "imu"]}`` as numpy arrays or torch tensors, batched or not.
        config: The policy's config (state and IMU dims, cameras, image size).
        device: Where the returned tensors go (default: where they are).

    Returns:
        ``{"qpos": (B, S), "images": (B, N, 3, H, W) in [0, 1][, "imu": (B, D)]}``, float32.

    Raises:
        TypeError: a value of the wrong type or dtype (checked before its shape).
        ValueError: a missing key, a wrong shape, batch sizes that disagree, or a float image outside [0, 1].
    """
    if not isinstance(obs, Mapping):
        raise TypeError(f"an observation must be a mapping with keys 'qpos' and 'images'; got {type(obs).__name__}")
    required = [QPOS, IMAGES] + ([IMU] if config.use_imu else [])
    missing = [k for k in required if k not in obs]
    if missing:
        raise ValueError(f"observation is missing keys {missing}; it has {sorted(obs)}")
    qpos, q_batched = _vector(obs[QPOS], QPOS, config.state_dim)
    images, i_batched = _images(obs[IMAGES], config)
    batch = {QPOS: qpos, IMAGES: images}
    parts = {QPOS: (qpos, q_batched), IMAGES: (images, i_batched)}
    if config.use_imu:
        batch[IMU], imu_batched = _vector(obs[IMU], IMU, config.imu_dim)
        parts[IMU] = (batch[IMU], imu_batched)
    if len({b for _, b in parts.values()}) > 1 or len({t.shape[0] for t, _ in parts.values()}) > 1:
        shapes = {k: tuple(t.shape) if b else tuple(t.shape[1:]) for k, (t, b) in parts.items()}
        raise ValueError(f"observation: the keys disagree on the batch axis; got shapes {shapes}")
    if device is not None:
        batch = {k: v.to(device) for k, v in batch.items()}
    return batch
