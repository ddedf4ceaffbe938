"""Recording scripted demonstrations: ``fewt record --task transfer_cube --episodes 50 --out DIR``.

Seeds are tried in order from ``--seed``; a seed whose scripted rollout fails is logged and skipped,
so ``--episodes N`` yields N successful episodes, episode ``i`` holding the ``i``-th successful
seed. Workers write each episode to a temporary file that is renamed into place, so an interrupted
run leaves no half-written episode, and a rerun keeps the valid episodes already there and adds
the missing ones. The same seed always gives the identical episode.
"""

from __future__ import annotations

import functools
import logging
import os
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
from tqdm import tqdm

from fewt_io.atomic import atomic_write
from fewt_io.episodes import CAMERA_SIZE, DatasetError, episode_path, read_episode, read_episode_info, write_episode
from fewt_io.worker_pool import worker_pool

from . import __version__
from .catalog import EPISODE_LEN
from .constants import OWN_FOVY
from .seeds import TRAIN

logger = logging.getLogger(__name__)

__all__ = ["RecordConfig", "RecordSummary", "record", "save_frames", "write_video"]


@dataclass
class RecordConfig:
    """A recording run.

    Args:
        task: Task name (``transfer_cube``, ``insertion``, ...).
        episodes: Number of successful episodes wanted.
        out: Output directory.
        cameras: Cameras to record.
        image_size: ``(H, W)``.
        workers: Worker processes (1: in this process).
        compression: ``"gzip"``, ``"lzf"`` or ``None`` for the images.
        seed: First seed to try; it must lie in the training range ``sim_tasks.seeds.TRAIN``, so that
            no demonstration starts where a development or test rollout does.
        max_tries: Give up after this many seeds per wanted episode (guards against a broken task).
        progress: Show a tqdm progress bar.
    """

    task: str
    out: str
    episodes: int = 50
    cameras: tuple[str, ...] = ("top",)
    image_size: tuple[int, int] = CAMERA_SIZE
    workers: int = 1
    compression: str | None = None
    seed: int = 0
    max_tries: int = 4
    progress: bool = True

    def __post_init__(self) -> None:
        if self.task not in EPISODE_LEN:
            raise ValueError(f"unknown task {self.task!r}; choose from {sorted(EPISODE_LEN)}")
        if not isinstance(self.episodes, int) or self.episodes <= 0:
            raise ValueError(f"episodes must be a positive int; got {self.episodes!r}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1; got {self.workers!r}")
        if self.compression not in (None, "gzip", "lzf"):
            raise ValueError(f"compression must be gzip, lzf or None; got {self.compression!r}")
        if self.seed not in TRAIN:
            raise ValueError(f"seed={self.seed!r} is outside the training range [{TRAIN.start}, {TRAIN.stop}): "
                             "demonstrations from development or test seeds would leak into the evaluation "
                             "(sim_tasks.seeds)")
        self.cameras = tuple(self.cameras)
        self.image_size = tuple(self.image_size)


@dataclass
class RecordSummary:
    """What a recording run produced."""

    task: str
    episodes: int
    episode_len: int
    tried: int
    succeeded: int
    failed_seeds: list[int] = field(default_factory=list)
    kept: int = 0
    size_bytes: int = 0
    seconds: float = 0.0

    @property
    def success_rate(self) -> float:
        """Scripted success rate over the seeds tried in this run."""
        return self.succeeded / self.tried if self.tried else float("nan")

    def format(self) -> str:
        rate = f"{100 * self.success_rate:.1f}%" if self.tried else "n/a (nothing new to record)"
        return (
            f"task {self.task}: {self.episodes} episodes of {self.episode_len} steps "
            f"({self.kept} kept from before); scripted success {rate} "
            f"({self.succeeded}/{self.tried} seeds this run, failed: {self.failed_seeds or 'none'}); "
            f"total size {self.size_bytes / 1e9:.2f} GB; {self.seconds:.0f} s"
        )


def _version() -> str:

    return __version__


def _record_seed(task_name: str, seed: int, out: str, cameras, image_size, compression) -> tuple[int, bool, int, str]:
    """Worker: script and replay one seed; write it to a staging file when it succeeds."""
    from .scripted import (
        scripted_episode,  # MuJoCo loads when recording starts: `fewt --help` builds RecordConfig's options without it
    )
    from .tasks import make_task  # MuJoCo loads when recording starts, not at import

    task = make_task(task_name)
    ep = scripted_episode(task, seed, cameras=cameras, image_size=image_size)
    if not ep.success:
        return seed, False, ep.max_stage, ""
    staging = Path(out) / f".seed_{seed}.hdf5"
    data = {"qpos": ep.qpos, "qvel": ep.qvel, "action": ep.action, "images": ep.images,
            "env_state": ep.env_state, "reward": ep.reward, "imu": ep.imu}
    attrs = {"task": task_name, "seed": seed, "version": _version(), "max_stage": ep.max_stage,
             "cameras": ",".join(cameras)}
    attrs.update(_own_fovy(cameras))  # the environments' defaults, which the replay used
    write_episode(staging, data, attrs, compression)
    return seed, True, ep.max_stage, str(staging)


def _own_fovy(cameras) -> dict[str, float]:
    """The episode attributes that record the fields of view of ``cameras`` that are ours, not gym-aloha's."""
    return dict(OWN_FOVY[c] for c in cameras if c in OWN_FOVY)


def _existing(cfg: RecordConfig) -> dict[int, int]:
    """Valid episodes already in ``out``: index -> seed. Invalid files are removed."""

    kept = {}
    for i in range(cfg.episodes):
        path = episode_path(cfg.out, i)
        if not path.exists():
            continue
        try:
            info = read_episode_info(path)
            with h5py.File(path, "r") as f:
                task, seed = f.attrs.get("task"), int(f.attrs.get("seed", -1))
                stored = {key: f.attrs.get(key) for key in _own_fovy(cfg.cameras)}
            ok = task == cfg.task and set(cfg.cameras) <= set(info.cameras)
            # frames from another field of view than ours are not the episodes asked for
            ok = ok and all(stored[key] is not None and float(stored[key]) == fovy
                            for key, fovy in _own_fovy(cfg.cameras).items())
        except (DatasetError, OSError, ValueError) as err:
            logger.warning("removing invalid %s: %s", path, err)
            ok = False
        if ok:
            kept[i] = seed
        else:
            path.unlink()
    return kept


def record(cfg: RecordConfig) -> RecordSummary:
    """Record (or complete) a dataset; returns the summary."""

    from .tasks import make_task  # MuJoCo loads when recording starts, not at import

    t0 = time.perf_counter()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    _remove_staging(out)  # an interrupted run's
    task = make_task(cfg.task)
    kept = _existing(cfg)
    missing = [i for i in range(cfg.episodes) if i not in kept]
    next_seed = max([cfg.seed - 1, *kept.values()]) + 1
    summary = RecordSummary(cfg.task, cfg.episodes, task.episode_len, 0, 0, kept=len(kept))
    # Never past the training range: a long run of failed seeds must not reach development seeds.
    seeds = iter(range(next_seed, min(next_seed + cfg.max_tries * max(len(missing), 1), TRAIN.stop)))
    bar = tqdm(total=cfg.episodes, initial=len(kept), desc=f"record {cfg.task}", unit="ep", disable=not cfg.progress)
    try:
        collect = functools.partial(_collect, missing=missing, summary=summary, bar=bar, cfg=cfg)
        job = functools.partial(_record_seed, cfg.task, out=str(out), cameras=cfg.cameras, image_size=cfg.image_size,
                                compression=cfg.compression)
        if cfg.workers == 1:
            _run_serial(job, seeds, missing, collect)
        else:
            _run_parallel(job, seeds, missing, collect, cfg.workers)
    finally:
        bar.close()
        _remove_staging(out)
    if missing:
        raise RuntimeError(
            f"{cfg.task}: only {cfg.episodes - len(missing)} of {cfg.episodes} episodes after {summary.tried} seeds "
            f"(scripted success {summary.success_rate:.0%}); failed seeds {summary.failed_seeds}"
        )
    summary.size_bytes = sum(episode_path(out, i).stat().st_size for i in range(cfg.episodes))
    summary.seconds = time.perf_counter() - t0
    logger.debug(summary.format())  # the caller shows it (fewt record prints it)
    return summary


def _remove_staging(out: Path) -> None:
    for stale in out.glob(".*seed_*.hdf5*"):  # staging files and their write temporaries
        stale.unlink()


def _run_serial(job, seeds, missing: list[int], collect) -> None:
    for s in seeds:
        if not missing:
            break
        collect(job(s))


def _run_parallel(job, seeds, missing: list[int], collect, workers: int) -> None:
    # A sliding window of seeds in flight, consumed in seed order, so the result does not depend on
    # the number of workers and no seed past the last one needed is scripted.
    with worker_pool(workers) as pool:
        pending: deque = deque()

        def submit() -> None:
            s = next(seeds, None)
            if s is not None:
                pending.append(pool.submit(job, s))

        for _ in range(2 * workers):
            submit()
        while pending and missing:
            collect(pending.popleft().result())
            if missing:
                submit()
        for f in pending:
            f.cancel()


def _collect(result: tuple[int, bool, int, str], missing: list[int], summary: RecordSummary, bar,
             cfg: RecordConfig) -> None:
    seed, ok, stage, staging = result
    summary.tried += 1
    if ok:
        summary.succeeded += 1
        os.replace(staging, episode_path(cfg.out, missing.pop(0)))
        bar.update(1)
    else:
        summary.failed_seeds.append(seed)
        logger.info("%s seed %d failed (reached stage %d); not recorded", cfg.task, seed, stage)


def write_video(episode_file: str | os.PathLike, out: str | os.PathLike, camera: str | None = None,
                fps: int = 50, stride: int = 1) -> Path:
    """Write the frames of one recorded episode as an mp4 or gif (by ``out``'s suffix)."""
    data = read_episode(episode_file)
    cams: Sequence[str] = list(data["images"])
    camera = camera or cams[0]
    if camera not in data["images"]:
        raise DatasetError(f"{episode_file}: no camera {camera!r}; it has {list(cams)}")
    return save_frames(data["images"][camera], out, fps=fps, stride=stride)


VIDEO_SUFFIXES = (".mp4", ".gif")


def save_frames(frames: np.ndarray, out: str | os.PathLike, fps: int = 50, stride: int = 1) -> Path:
    """Write every ``stride``-th of ``frames`` ``(T, H, W, 3)`` uint8, at real time, as an mp4 or gif
    (by ``out``'s suffix); atomically (temporary file, then rename)."""
    import imageio.v2 as imageio  # only writing a video needs imageio's ffmpeg

    out = Path(out)
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(f"a video is written as {' or '.join(VIDEO_SUFFIXES)}; got {str(out)!r}")
    frames = list(np.asarray(frames)[::stride])

    def write(tmp: Path) -> None:
        if out.suffix.lower() == ".gif":
            imageio.mimsave(tmp, frames, duration=1000 * stride / fps, loop=0)
        else:
            imageio.mimsave(tmp, frames, fps=fps / stride, macro_block_size=1)

    return atomic_write(out, write, suffix=out.suffix)
