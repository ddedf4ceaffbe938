"""Episodes in ACT's HDF5 layout: validation, normalisation statistics, chunk sampling.

One file per episode, ``episode_{i}.hdf5``, as ACT's ``record_sim_episodes.py`` and the ALOHA /
Mobile ALOHA recorders write them:

- ``/observations/qpos`` ``(T, S)``, ``/observations/qvel`` ``(T, S)``, ``/action`` ``(T, A)``;
- ``/observations/images/<cam>`` ``(T, H, W, 3)`` uint8, or, in act++'s compressed variant
  (``attrs["compress"] = True``), ``(T, max_len)`` uint8 JPEG bytes with their lengths in
  ``/compress_len`` ``(n_cam, T)`` (cameras in the file's order);
- ``attrs["sim"]``: for real-robot data (``sim=False``) actions are read one step early, as ACT's
  loader does ("to make timesteps more aligned");
- optional extras such as ``/observations/imu`` ``(T, 6)``.

Sampling follows ACT: a random episode, a random start index t, the observation at t and the
action chunk ``a[t:t+K]`` zero-padded past the episode end, with ``is_pad`` marking the padding.
Samples are addressed by a global index and drawn from ``numpy.random.default_rng((seed, index))``,
so a run can be resumed, or split across DDP ranks and loader workers, without changing what it
sees.
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import Dataset, Sampler

from .configuration_fewt import FEWTConfig
from .constants import ACTIONS, IMAGES, IMU, IS_PAD, QPOS, STD_CLIP

logger = logging.getLogger(__name__)

__all__ = [
    "EpisodeInfo",
    "EpisodeDataset",
    "ChunkSampler",
    "list_episodes",
    "read_episode_info",
    "compute_norm_stats",
    "split_episodes",
    "DatasetError",
]

_EPISODE_RE = re.compile(r"episode_(\d+)\.hdf5$")


class DatasetError(ValueError):
    """A dataset file is missing, truncated or does not match the configuration."""


@dataclass(frozen=True)
class EpisodeInfo:
    """What a file holds, read from its metadata only."""

    path: str
    length: int
    state_dim: int
    action_dim: int
    cameras: tuple[str, ...]
    image_shape: tuple[int, ...]
    sim: bool
    compressed: bool
    has_imu: bool


def list_episodes(data_dir: str | os.PathLike) -> list[str]:
    """The ``episode_{i}.hdf5`` files of a directory, sorted by index."""
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise DatasetError(f"dataset directory {str(data_dir)!r} does not exist")
    files = [(int(m.group(1)), p) for p in data_dir.iterdir() if (m := _EPISODE_RE.search(p.name))]
    if not files:
        raise DatasetError(f"no episode_<i>.hdf5 files in {str(data_dir)!r}")
    return [str(p) for _, p in sorted(files)]


def _require(f, path: str, key: str):
    if key not in f:
        raise DatasetError(f"{path}: missing key {key!r}")
    return f[key]


def read_episode_info(path: str) -> EpisodeInfo:
    """Validate one episode file and describe it; errors name the file and the key."""
    import h5py

    try:
        f = h5py.File(path, "r")
    except OSError as err:
        raise DatasetError(f"{path}: cannot be opened as HDF5 (truncated or corrupt?): {err}") from err
    with f:
        qpos = _require(f, path, "/observations/qpos")
        action = _require(f, path, "/action")
        images = _require(f, path, "/observations/images")
        cameras = tuple(images.keys())
        if not cameras:
            raise DatasetError(f"{path}: '/observations/images' holds no cameras")
        length = qpos.shape[0]
        if qpos.ndim != 2 or action.ndim != 2:
            raise DatasetError(
                f"{path}: '/observations/qpos' and '/action' must be (T, dim); got {qpos.shape} and {action.shape}"
            )
        if action.shape[0] != length:
            raise DatasetError(f"{path}: '/action' has {action.shape[0]} steps but '/observations/qpos' has {length}")
        if length == 0:
            raise DatasetError(f"{path}: the episode is empty")
        compressed = bool(f.attrs.get("compress", False))
        for cam in cameras:
            n = images[cam].shape[0]
            if n != length:
                raise DatasetError(f"{path}: '/observations/images/{cam}' has {n} steps; qpos has {length}")
        if compressed:
            clen = _require(f, path, "/compress_len")
            if clen.shape != (len(cameras), length):
                raise DatasetError(f"{path}: '/compress_len' has shape {clen.shape}; expected {(len(cameras), length)}")
        has_imu = "/observations/imu" in f
        if has_imu and f["/observations/imu"].shape[0] != length:
            n = f["/observations/imu"].shape[0]
            raise DatasetError(f"{path}: '/observations/imu' has {n} steps; expected {length}")
        return EpisodeInfo(
            path=path,
            length=length,
            state_dim=qpos.shape[1],
            action_dim=action.shape[1],
            cameras=cameras,
            image_shape=tuple(images[cameras[0]].shape[1:]),
            sim=bool(f.attrs.get("sim", True)),
            compressed=compressed,
            has_imu=has_imu,
        )


def check_compatible(info: EpisodeInfo, config: FEWTConfig) -> None:
    """Raise a DatasetError when an episode cannot feed a policy with ``config``."""
    if info.state_dim != config.state_dim:
        raise DatasetError(
            f"{info.path}: qpos has {info.state_dim} dims; the config expects state_dim={config.state_dim}"
        )
    if info.action_dim != config.action_dim:
        raise DatasetError(
            f"{info.path}: action has {info.action_dim} dims; the config expects action_dim={config.action_dim}"
        )
    missing = [c for c in config.cameras if c not in info.cameras]
    if missing:
        raise DatasetError(f"{info.path}: cameras {missing} are missing; the file has {list(info.cameras)}")
    if config.use_imu and not info.has_imu:
        raise DatasetError(f"{info.path}: missing key '/observations/imu', needed with use_imu=True")


def split_episodes(files: Sequence[str], val_fraction: float, seed: int) -> tuple[list[str], list[str]]:
    """Split episode files into train and validation sets, by episode (ACT: 80/20)."""
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1); got {val_fraction!r}")
    order = np.random.default_rng(seed).permutation(len(files))
    n_val = int(round(val_fraction * len(files)))
    if n_val == 0 and val_fraction > 0 and len(files) > 1:
        n_val = 1
    val = sorted(files[i] for i in order[:n_val])
    train = sorted(files[i] for i in order[n_val:])
    return train, val


def compute_norm_stats(files: Sequence[str], use_imu: bool = False) -> dict[str, dict[str, torch.Tensor]]:
    """Per-dimension mean and std over every frame of ``files`` (std clipped at 1e-2, as ACT)."""
    import h5py

    keys = {QPOS: "/observations/qpos", ACTIONS: "/action"}
    if use_imu:
        keys[IMU] = "/observations/imu"
    data: dict[str, list[np.ndarray]] = {k: [] for k in keys}
    for path in files:
        with h5py.File(path, "r") as f:
            for k, key in keys.items():
                data[k].append(np.asarray(_require(f, path, key)[()], dtype=np.float64))
    stats = {}
    for k, chunks in data.items():
        allv = np.concatenate(chunks, axis=0)
        stats[k] = {
            "mean": torch.from_numpy(allv.mean(0)).float(),
            "std": torch.from_numpy(np.clip(allv.std(0), STD_CLIP, None)).float(),
        }
    return stats


def _decode_jpeg(buf: np.ndarray) -> np.ndarray:
    import cv2

    img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    if img is None:
        raise DatasetError("a compressed image could not be decoded")
    # Note: act++ encodes RGB arrays with cv2 as they are, so decoding returns RGB again.
    return img


class EpisodeDataset(Dataset):
    """Samples ``(episode, start)`` of ACT-layout episodes as policy batches.

    Items are addressed by ``(episode_index, start_index)`` tuples (what :class:`ChunkSampler`
    yields). File handles are opened lazily and kept per process, so loader workers each hold their
    own and no episode is re-read whole for a sample.

    Args:
        files: Episode files.
        config: The policy config (cameras, image size, dims, chunk size, IMU).
    """

    def __init__(self, files: Sequence[str], config: FEWTConfig) -> None:
        if not files:
            raise DatasetError("EpisodeDataset needs at least one episode file")
        self.files = list(files)
        self.config = config
        self.infos = [read_episode_info(p) for p in self.files]
        for info in self.infos:
            check_compatible(info, config)
        self.lengths = [info.length for info in self.infos]
        self._handles: dict[str, object] = {}
        self._pid = os.getpid()

    def __len__(self) -> int:
        return len(self.files)

    def _file(self, i: int):
        import h5py

        if os.getpid() != self._pid:  # a forked worker must not share its parent's handles
            self._handles, self._pid = {}, os.getpid()
        path = self.files[i]
        if path not in self._handles:
            self._handles[path] = h5py.File(path, "r", rdcc_nbytes=2 * 1024**2)
        return self._handles[path]

    def close(self) -> None:
        """Close the cached file handles."""
        for f in self._handles.values():
            f.close()
        self._handles = {}

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_handles"] = {}
        return state

    def _image(self, f, info: EpisodeInfo, cam: str, t: int) -> torch.Tensor:
        if info.compressed:
            cam_index = info.cameras.index(cam)
            n = int(f["/compress_len"][cam_index, t])
            img = _decode_jpeg(np.asarray(f[f"/observations/images/{cam}"][t, :n]))
        else:
            img = f[f"/observations/images/{cam}"][t]
        if img.ndim != 3 or img.shape[-1] != 3:
            raise DatasetError(
                f"{info.path}: '/observations/images/{cam}' frame has shape {img.shape}; expected (H, W, 3)"
            )
        x = torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).float() / 255.0  # (3, H, W)
        if tuple(x.shape[1:]) != self.config.image_size:
            x = F.interpolate(x[None], size=self.config.image_size, mode="bilinear", antialias=True,
                              align_corners=False)[0]
        return x

    def __getitem__(self, key: tuple[int, int]) -> dict[str, torch.Tensor]:
        ep, start = key
        info = self.infos[ep]
        if not 0 <= start < info.length:
            raise IndexError(f"start {start} is outside episode {info.path} of length {info.length}")
        f = self._file(ep)
        k = self.config.chunk_size
        first = start if info.sim else max(0, start - 1)
        actions = np.asarray(f["/action"][first : first + k], dtype=np.float32)
        n = actions.shape[0]
        padded = np.zeros((k, info.action_dim), dtype=np.float32)
        padded[:n] = actions
        is_pad = np.ones(k, dtype=bool)
        is_pad[:n] = False
        sample = {
            QPOS: torch.from_numpy(np.asarray(f["/observations/qpos"][start], dtype=np.float32)),
            IMAGES: torch.stack([self._image(f, info, cam, start) for cam in self.config.cameras]),
            ACTIONS: torch.from_numpy(padded),
            IS_PAD: torch.from_numpy(is_pad),
        }
        if self.config.use_imu:
            sample[IMU] = torch.from_numpy(np.asarray(f["/observations/imu"][start], dtype=np.float32))
        return sample


class ChunkSampler(Sampler):
    """Endless ``(episode, start)`` keys: episode uniform, start uniform within it (ACT's sampling).

    The key of global sample ``n`` depends only on ``(seed, n)``. At step ``s`` with batch ``B`` and
    ``world_size`` ranks, rank ``r`` takes samples ``s B W + r B ... s B W + (r + 1) B - 1``.

    Args:
        lengths: Episode lengths.
        batch_size: Per-rank batch size.
        seed: Sampling seed.
        start_step: First step to yield (for resuming).
        rank: This process's rank.
        world_size: Number of ranks.
        num_steps: Stop after this many steps (``None``: endless).
    """

    def __init__(
        self,
        lengths: Sequence[int],
        batch_size: int,
        seed: int,
        start_step: int = 0,
        rank: int = 0,
        world_size: int = 1,
        num_steps: int | None = None,
    ) -> None:
        if not lengths:
            raise ValueError("ChunkSampler needs at least one episode")
        self.lengths = list(lengths)
        self.batch_size, self.seed = batch_size, seed
        self.start_step, self.rank, self.world_size = start_step, rank, world_size
        self.num_steps = num_steps

    def key(self, n: int) -> tuple[int, int]:
        """The ``(episode, start)`` of global sample ``n``."""
        rng = np.random.default_rng((self.seed, n))
        ep = int(rng.integers(len(self.lengths)))
        return ep, int(rng.integers(self.lengths[ep]))

    def __iter__(self) -> Iterator[tuple[int, int]]:
        step = self.start_step
        while self.num_steps is None or step < self.start_step + self.num_steps:
            base = (step * self.world_size + self.rank) * self.batch_size
            for i in range(self.batch_size):
                yield self.key(base + i)
            step += 1

    def __len__(self) -> int:
        if self.num_steps is None:
            raise TypeError("an endless ChunkSampler has no length")
        return self.num_steps * self.batch_size
