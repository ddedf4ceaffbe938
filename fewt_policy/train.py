"""Training: ``fewt train --preset fewt --data DIR --steps N [--out RUN]``.

A step-based loop (ACT's 2000 "epochs" of 40 episodes at batch 8 are about 10k steps) with
periodic validation, CSV and TensorBoard scalars (loss, L1, KL, lr, grad norm, every FE-EMA
alpha), atomic best/last checkpoints and exact resumption. Under ``torchrun`` it trains with DDP
(NCCL on GPUs, gloo on CPUs).

SIGTERM (a scheduler's preemption, ``docker stop``, ``kill``) or Ctrl-C stops a run cleanly: the
step under way finishes, ``last.safetensors`` is written at that step, and the signal then takes
its usual course (the process ends with SIGTERM's status; Ctrl-C raises ``KeyboardInterrupt``).
A rerun with ``resume`` goes on from that step with nothing lost. A SIGKILL, which cannot be
caught, loses at most the steps since the last ``save_every`` checkpoint.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import math
import os
import random
import shutil
import signal
import sys
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, default_collate
from tqdm import tqdm

from fewt_io.atomic import atomic_write
from freqattn import FEEMA

from .checkpoint import CHECKPOINT_FORMAT, CheckpointError, load_checkpoint, peek_checkpoint, save_checkpoint
from .configuration_fewt import INFERENCE_FIELDS, FEWTConfig, TrainingSetup
from .cpu_share import CpuShare
from .dataset import ChunkSampler, EpisodeDataset, compute_norm_stats, list_episodes, split_episodes
from .lerobot_io import resolve_data
from .modeling_fewt import FEWTPolicy, check_frozen_scales
from .presets import RECIPES, make_config, make_training, split_overrides

logger = logging.getLogger(__name__)

__all__ = ["TrainConfig", "train", "native_bf16", "lr_factor", "save_checkpoint", "load_checkpoint", "load_policy",
           "alpha_values", "CheckpointError", "CHECKPOINT_FORMAT"]

@dataclass
class TrainConfig:
    """A training run.

    Args:
        data: Directory of ``episode_*.hdf5`` files, or a LeRobotDataset root (its episodes are written
            once as HDF5 to ``out/lerobot_episodes``; :mod:`fewt_policy.lerobot_io`).
        preset: Policy preset (see ``fewt_policy.PRESETS``).
        scale: The recipe (policy overrides, steps, precision): ``"full"`` (ACT's published recipe, for a
            GPU), ``"cpu"`` (from scratch on a CPU), or ``"auto"``: ``full`` where CUDA is available,
            else ``cpu``, so that a plain ``fewt train`` runs the recipe the machine can train; the run
            logs and records the choice.
        resize: Resize the episodes' images to the policy's ``image_size`` when they differ. Without
            it such data is refused, since a silent resize trains on other pixels than recorded.
        backbone_weights: A local ImageNet weight file for the backbone, in timm's key layout (sets
            ``pretrained_backbone``; see ``FEWTConfig.backbone_weights``): the ``full`` recipe offline.
        steps: Total gradient steps (``None``: the recipe's).
        schedule_steps: Length the learning-rate schedule is laid out over (``None``: ``steps``).
            Training stops after ``steps`` of it, so ``steps=6000, schedule_steps=12000`` gives
            the 6k checkpoint of a 12k run (same samples, noise and learning rates).
        max_train_seconds: Stop at the first step where the run's training seconds (over every process
            of a resumed run, as ``train_seconds`` counts them) reach this (``None``: no limit), writing
            ``last.safetensors`` there. The schedule stays laid out over ``schedule_steps``, so a run cut
            by time is the same run's earlier checkpoint: a wall-clock budget that holds even where the
            machine slows down after a rate was measured.
        out: Run directory (checkpoints, ``metrics.csv``, TensorBoard events, ``config.json``).
        seed: Seed of initialisation, sampling, dropout and the CVAE noise.
        batch_size: Per-process batch size (``None``: the policy config's).
        val_fraction: Fraction of episodes held out for validation (by episode; ``None``: the recipe's).
            With none held out, ``best.safetensors`` is the final weights.
        val_every: Validate (and save ``best.safetensors`` if better) every this many steps.
        val_batches: Validation batches per validation (fixed samples).
        save_every: Write ``last.safetensors`` every this many steps (and at the end).
        keep_every: Also keep ``step_<n>.safetensors`` every this many steps (``None``: off), e.g. to
            evaluate success along training.
        log_every: Log scalars every this many steps.
        num_workers: DataLoader workers.
        bf16: bfloat16 autocast. ``None``: the recipe's, on hardware that computes in bf16 natively
            (``native_bf16``); elsewhere fp32, since emulated bf16 is many times slower than fp32
            (docs/benchmarks.md). ``True`` forces it everywhere, with a warning where it is emulated.
            The run's ``config.json`` and checkpoints record what was used.
        channels_last: Backbone weights and activations in NHWC (``None``: the recipe's).
        compile: ``torch.compile`` the network.
        share_cpu: On a CPU, lower torch's thread count while other processes keep cores busy, and
            raise it again when they stop (:mod:`fewt_policy.cpu_share`), because all threads beside a
            busy process run at a fraction of their speed alone. ``False`` keeps the thread count fixed, for
            runs that must be bit-identical across thread counts.
        device: ``"auto"`` (CUDA when available), ``"cpu"`` or ``"cuda"``.
        resume: Continue from ``out/last.safetensors`` (or a legacy ``last.pt``).
        overwrite: Start afresh in an ``out`` that holds a run: its checkpoints (kept ones too), metrics,
            TensorBoard events and ``config.json`` are deleted first.
            Without it (or ``resume``) such an ``out`` is refused, so a rerun that forgot ``resume``
            after a stop cannot wipe the run it meant to continue.
        overrides: Field overrides of the policy config or the training setup (e.g.
            ``{"chunk_size": 50, "lr_warmup_steps": 100}``).
        progress: Show a tqdm progress bar.
        tensorboard: Write TensorBoard scalars.
    """

    data: str
    preset: str = "fewt"
    scale: str = "auto"
    steps: int | None = None
    schedule_steps: int | None = None
    max_train_seconds: float | None = None
    out: str = "runs/train"
    seed: int = 0
    batch_size: int | None = None
    val_fraction: float | None = None
    val_every: int = 500
    val_batches: int = 4
    save_every: int = 500
    keep_every: int | None = None
    log_every: int = 10
    num_workers: int = 0
    bf16: bool | None = None
    channels_last: bool | None = None
    compile: bool = False
    share_cpu: bool = True
    device: str = "auto"
    resume: bool = False
    overwrite: bool = False
    overrides: dict[str, Any] = field(default_factory=dict)
    resize: bool = False
    backbone_weights: str | None = None
    progress: bool = True
    tensorboard: bool = True

    def __post_init__(self) -> None:
        if self.scale == "auto":
            self.scale = "full" if torch.cuda.is_available() else "cpu"
            logger.info("scale 'auto': the %r recipe (%s)", self.scale,
                        "CUDA is available" if self.scale == "full" else "no CUDA device")
        if self.scale not in RECIPES:
            raise ValueError(f"TrainConfig.scale must be 'auto' or one of {sorted(RECIPES)}; got {self.scale!r}")
        if self.backbone_weights is not None:
            self.overrides = {**self.overrides, "pretrained_backbone": True,
                              "backbone_weights": str(Path(self.backbone_weights).resolve())}
        if self.steps is None:
            self.steps = RECIPES[self.scale].steps
        if self.channels_last is None:
            self.channels_last = RECIPES[self.scale].channels_last
        if self.val_fraction is None:
            self.val_fraction = RECIPES[self.scale].val_fraction
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"TrainConfig.val_fraction must be in [0, 1) or None; got {self.val_fraction!r}")
        for name in ("steps", "val_every", "val_batches", "save_every", "log_every"):
            value = getattr(self, name)
            if not isinstance(value, int) or value <= 0:
                raise ValueError(f"TrainConfig.{name} must be a positive int; got {value!r}")
        if self.schedule_steps is None:
            self.schedule_steps = self.steps
        if not isinstance(self.schedule_steps, int) or self.schedule_steps < self.steps:
            raise ValueError(f"TrainConfig.schedule_steps must be an int >= steps ({self.steps}); "
                             f"got {self.schedule_steps!r}")
        if self.max_train_seconds is not None and (isinstance(self.max_train_seconds, bool)
                                                   or not isinstance(self.max_train_seconds, (int, float))
                                                   or not self.max_train_seconds > 0):
            raise ValueError("TrainConfig.max_train_seconds must be a positive number of seconds or None; "
                             f"got {self.max_train_seconds!r}")
        if self.keep_every is not None and (not isinstance(self.keep_every, int) or self.keep_every <= 0):
            raise ValueError(f"TrainConfig.keep_every must be a positive int or None; got {self.keep_every!r}")
        if self.batch_size is not None and (not isinstance(self.batch_size, int) or self.batch_size <= 0):
            raise ValueError(f"TrainConfig.batch_size must be a positive int or None; got {self.batch_size!r}")
        if self.num_workers < 0:
            raise ValueError(f"TrainConfig.num_workers must be >= 0; got {self.num_workers!r}")
        if self.resume and self.overwrite:
            raise ValueError("TrainConfig.resume and TrainConfig.overwrite contradict each other: resume continues "
                             "the run in `out`, overwrite starts it again; choose one")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"TrainConfig.device must be 'auto', 'cpu' or 'cuda'; got {self.device!r}")
        split_overrides(self.overrides)  # every key names a field of one or the other

    def policy_config(self) -> FEWTConfig:
        """The policy config this run trains."""
        return make_config(self.preset, self.scale, **split_overrides(self.overrides)[0])

    def training_setup(self) -> TrainingSetup:
        """How this run trains (batch, schedule, clipping, augmentation): the recipe's, with overrides."""
        return make_training(self.scale, **split_overrides(self.overrides)[1])


# ----------------------------------------------------------------------------------------------
# checkpoints


def _rng_state() -> dict[str, Any]:
    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: Mapping[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def same_training_config(saved: Mapping[str, Any], config: FEWTConfig) -> bool:
    """Whether a checkpoint's config trains exactly as ``config`` (fields added since it was written take
    their defaults; inference-only fields do not matter)."""
    try:
        old = FEWTConfig.from_dict(dict(saved))
    except (TypeError, ValueError):
        return False
    strip = dict.fromkeys(INFERENCE_FIELDS)
    return old.replace(**strip) == config.replace(**strip)


def load_policy(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> FEWTPolicy:
    """A policy from its checkpoint alone: config and normalisation stats are inside."""
    ckpt = load_checkpoint(path)
    try:
        config = FEWTConfig.from_dict(ckpt["config"])
    except (TypeError, ValueError) as err:
        raise CheckpointError(f"{str(path)!r}: incompatible config: {err}") from err
    policy = FEWTPolicy(config, load_pretrained=False)  # the checkpoint holds every weight
    try:
        policy.load_state_dict(ckpt["model"])
    except RuntimeError as err:
        raise CheckpointError(f"{str(path)!r}: weights do not match the config: {err}") from err
    if config.resolved_backbone_norm == "frozen_batchnorm":
        check_frozen_scales(policy.model.backbone)
    return policy.to(map_location).eval()


def alpha_values(model: torch.nn.Module) -> dict[str, float]:
    """The last-pass alpha of every FE-EMA module of ``model``, by module name."""
    return {name: float(m.last_alpha) for name, m in model.named_modules()
            if isinstance(m, FEEMA) and m.last_alpha is not None}


# ----------------------------------------------------------------------------------------------
# the loop


def lr_factor(step: int, total: int, config: TrainingSetup) -> float:
    """Learning-rate multiplier for the (0-based) step ``step`` of ``total``: linear warm-up, then
    constant or cosine decay to 0 at ``total``."""
    warmup = config.lr_warmup_steps
    if step < warmup:
        return (step + 1) / warmup
    if config.lr_schedule == "constant":
        return 1.0
    progress = (step - warmup) / max(1, total - warmup)
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))


def _dist_info() -> tuple[int, int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return int(os.environ.get("RANK", "0")), int(os.environ.get("LOCAL_RANK", "0")), world


def _to(batch: Mapping[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


class _Logger:
    """CSV (always) and TensorBoard (optional) scalars, rank 0 only."""

    def __init__(self, out: Path, tensorboard: bool, resume_step: int) -> None:
        self.path = out / "metrics.csv"
        self.fields: list[str] | None = None
        if self.path.exists():  # a fresh start (step 0) drops rows of a run killed before its first checkpoint
            self._truncate_after(resume_step)
        self.writer = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import (
                    SummaryWriter,  # heavy (about a second): only runs that log to TensorBoard load it
                )

                self.writer = SummaryWriter(str(out / "tb"), purge_step=resume_step or None)
            except ImportError:
                logger.warning("tensorboard is not installed; writing CSV only")

    def _rewrite(self, rows: list[dict], fields: list[str]) -> None:
        def write(tmp: Path) -> None:
            with open(tmp, "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=fields)
                w.writeheader()
                w.writerows(rows)

        atomic_write(self.path, write)

    def _truncate_after(self, step: int) -> None:
        # Rows logged after the checkpoint we resume from would be duplicated: drop them.
        with open(self.path, newline="") as f:
            reader = csv.DictReader(f)
            rows = list(reader)
            fields = list(reader.fieldnames or [])
        if fields:
            self._rewrite([r for r in rows if int(r["step"]) <= step], fields)

    def log(self, step: int, scalars: Mapping[str, float]) -> None:
        row = {"step": step, **scalars}
        new_file = not self.path.exists()
        if new_file or self.fields is None:
            self.fields = list(row) if new_file else self._header()
        missing = [k for k in row if k not in self.fields]
        if missing:  # a new column (e.g. the first validation): rewrite with the wider header
            self._widen(self.fields + missing)
        with open(self.path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.fields)
            if new_file:
                w.writeheader()
            w.writerow(row)
        if self.writer is not None:
            for k, v in scalars.items():
                self.writer.add_scalar(k, v, step)

    def _header(self) -> list[str]:
        with open(self.path, newline="") as f:
            return next(csv.reader(f))

    def _widen(self, fields: list[str]) -> None:
        with open(self.path, newline="") as f:
            rows = list(csv.DictReader(f))
        self._rewrite(rows, fields)
        self.fields = fields

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


@torch.no_grad()
def _validate(policy: FEWTPolicy, dataset: EpisodeDataset, cfg: TrainConfig, batch: int, device, autocast) -> float:
    sampler = ChunkSampler(dataset.lengths, batch, seed=cfg.seed + 1, num_steps=cfg.val_batches)
    keys = list(sampler)
    was_training = policy.training
    policy.eval()
    losses = []
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed + 2)  # the CVAE noise of validation is fixed and leaves training's RNG alone
        for i in range(cfg.val_batches):
            b = _to(default_collate([dataset[k] for k in keys[i * batch : (i + 1) * batch]]), device)
            with autocast():
                loss, _ = policy(b)
            losses.append(float(loss))
    policy.train(was_training)
    return float(np.mean(losses))


def native_bf16(device: torch.device | str) -> bool:
    """Whether ``device`` computes bfloat16 natively, so autocast to it is faster than fp32.

    CPUs: AMX tiles or AVX-512 bf16 (oneDNN's bf16 kernels); without them (AVX2-only x86, say)
    bf16 is emulated and far slower than fp32 (docs/benchmarks.md). CUDA: what
    ``torch.cuda.is_bf16_supported`` says (Ampere and newer).
    """
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type == "cpu":
        checks = [getattr(torch.cpu, name, None) for name in ("_is_amx_tile_supported", "_is_avx512_bf16_supported")]
        return any(check() for check in checks if check is not None)
    return False


def _resolve_bf16(cfg: TrainConfig, device: torch.device) -> bool:
    """``cfg.bf16``, with ``None`` turned into the recipe's choice where ``device`` supports it."""
    native = native_bf16(device)
    if cfg.bf16 is None:
        if RECIPES[cfg.scale].bf16 and not native:
            logger.warning("the %r recipe trains in bf16 autocast, but %s has no native bf16 (no AMX or "
                           "AVX-512 bf16 on a CPU); training in fp32, which is faster there", cfg.scale, device)
        return RECIPES[cfg.scale].bf16 and native
    if cfg.bf16 and not native:
        logger.warning("bf16 autocast asked for on %s, which emulates bf16: expect it to be much slower than "
                       "fp32 (--no-bf16)", device)
    return cfg.bf16


def _run_files(out: Path) -> list[Path]:
    """What a training run writes into ``out`` (not data converted there, nor evaluations)."""
    names = ("last.safetensors", "best.safetensors", "last.pt", "best.pt", "metrics.csv", "config.json", "tb")
    return [out / n for n in names if (out / n).exists()] + sorted(out.glob("step_*.safetensors"))


def _prepare_out(cfg: TrainConfig, out: Path, rank: int) -> None:
    """A fresh start (neither ``resume`` nor ``overwrite``) in a folder that holds a run's checkpoint
    would replace it: refuse, saying how far that run got and what to pass instead. With ``overwrite``
    the old run's files go first (rank 0), so no kept checkpoint or TensorBoard event of it is left
    beside the new run's."""
    if cfg.resume:
        return
    if cfg.overwrite:
        if rank == 0:
            for f in _run_files(out):
                if f.is_dir():
                    shutil.rmtree(f)
                else:
                    f.unlink()
        return
    held = next((out / n for n in ("last.safetensors", "last.pt") if (out / n).exists()), None)
    if held is None:
        return
    try:
        step = f" at step {peek_checkpoint(held)['step']}"
    except (CheckpointError, KeyError):  # e.g. a legacy last.pt, which only load_checkpoint reads
        step = ""
    raise ValueError(f"{out} already holds a training run ({held.name}{step}); pass --resume (TrainConfig.resume) "
                     f"to go on from it, --overwrite (TrainConfig.overwrite) to start again there, or another --out")


class _StopOnSignal:
    """While active, SIGTERM and SIGINT only set ``signum``, so the loop can stop between steps.

    ``deliver()`` restores the previous handlers and, if a signal came, raises it again so that it
    takes its usual course once the run is saved. A second signal of the same kind before then is
    not deferred: it goes to the previous handler at once (a user pressing Ctrl-C twice means it).
    A signal the process was started with ignored (``cmd &`` in a non-interactive shell starts it
    with SIGINT ignored) stays ignored: the run does not stop on it, rather than stopping early and
    ending as if it had finished. Only the main thread can own signal handlers; elsewhere this does
    nothing.
    """

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self) -> None:
        self.signum: int | None = None
        self.previous: dict[int, Any] = {}

    def __enter__(self) -> _StopOnSignal:
        if threading.current_thread() is threading.main_thread():
            taken = [s for s in self.SIGNALS if signal.getsignal(s) is not signal.SIG_IGN]
            self.previous = {s: signal.signal(s, self._handle) for s in taken}
        return self

    def _handle(self, signum: int, frame) -> None:
        if self.signum is None:
            self.signum = signum
            return
        self.restore()
        signal.raise_signal(signum)

    def restore(self) -> None:
        for s, handler in self.previous.items():
            signal.signal(s, signal.SIG_DFL if handler is None else handler)  # None: set outside Python
        self.previous = {}

    def __exit__(self, *exc) -> None:
        self.restore()

    def deliver(self) -> None:
        self.restore()
        if self.signum is not None:
            signal.raise_signal(self.signum)


def _leave_stop_signals_to_the_trainer(worker_id: int) -> None:
    """In a DataLoader worker: ignore SIGTERM and SIGINT, which a ``kill`` of the process group or a
    Ctrl-C also sends to the workers. The trainer then stops between steps and shuts its workers
    down; a worker killed by the signal would make PyTorch raise at any point of a step instead.
    A worker whose trainer has died ends by itself (PyTorch's workers watch their parent)."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _earlier_segments(ckpt: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The ``train_segments`` of a checkpoint; one written before they were recorded gets a single segment
    with its steps and seconds and nothing about where it trained."""
    if "train_segments" in ckpt:
        return [dict(s) for s in ckpt["train_segments"]]
    if not ckpt["step"]:
        return []
    return [{"from_step": 0, "to_step": int(ckpt["step"]), "seconds": ckpt.get("train_seconds")}]


def _device(cfg: TrainConfig, local_rank: int) -> torch.device:
    if cfg.device == "auto":
        return torch.device(f"cuda:{local_rank}" if torch.cuda.is_available() else "cpu")
    return torch.device(f"cuda:{local_rank}" if cfg.device == "cuda" else "cpu")


class _Trainer:
    """One training run, in the order it happens: data, checkpoint to resume, policy, loop, summary."""

    def __init__(self, cfg: TrainConfig) -> None:
        self.cfg = cfg
        self.rank, self.local_rank, self.world = _dist_info()
        self.device = _device(cfg, self.local_rank)
        cfg.bf16 = _resolve_bf16(cfg, self.device)  # before config.json and checkpoints record it
        if self.world > 1 and not dist.is_initialized():
            dist.init_process_group(backend="nccl" if self.device.type == "cuda" else "gloo")
        self.out = Path(cfg.out)
        _prepare_out(cfg, self.out, self.rank)
        self.pcfg, self.setup = cfg.policy_config(), cfg.training_setup()
        self.setup.check_images(self.pcfg.image_size)
        self.batch_size = cfg.batch_size or self.setup.batch_size
        self._open_data()
        self.last_path, self.best_path = self.out / "last.safetensors", self.out / "best.safetensors"
        self._build_policy(self._checkpoint_to_resume())
        self.model = self._wrap()

    def _open_data(self) -> None:
        data = resolve_data(self.cfg.data, self.out / "lerobot_episodes")  # an HDF5 folder, or a LeRobotDataset
        self.train_files, self.val_files = split_episodes(list_episodes(data), self.cfg.val_fraction, self.cfg.seed)
        self.train_set = EpisodeDataset(self.train_files, self.pcfg)
        self.val_set = EpisodeDataset(self.val_files, self.pcfg) if self.val_files else None
        self._check_image_size([*self.train_set.infos, *(self.val_set.infos if self.val_set else [])])
        if not self.val_files and self.cfg.val_fraction > 0 and self.rank == 0:
            logger.warning("no validation episode: val_fraction %.2f of %d episode(s) holds none out, so there is no "
                           "validation loss and best.safetensors is the final weights (config.json records "
                           "val_episodes: 0)", self.cfg.val_fraction, len(self.train_files))
        if self.rank == 0:  # only once the data is known to be usable
            self.out.mkdir(parents=True, exist_ok=True)
            for stale in self.out.glob(".*.tmp*"):  # a checkpoint or log half-written by a killed run
                stale.unlink()

    def _check_image_size(self, infos) -> None:
        """Refuse episodes recorded at another size than the policy's, unless asked to resize."""
        want = tuple(self.pcfg.image_size)
        other = sorted({tuple(info.image_shape[:2]) for info in infos} - {want})
        if not other:
            return
        sizes = ", ".join(f"{h}x{w}" for h, w in other)
        if not self.cfg.resize:
            raise ValueError(f"the episodes' images are {sizes}, the {self.cfg.scale!r} recipe's policy sees "
                             f"{want[0]}x{want[1]}: pass --resize to resize them (TrainConfig.resize), "
                             f"--set image_size=[{other[0][0]},{other[0][1]}] to train at the data's size, or "
                             "record the data at the recipe's size")
        if self.rank == 0:
            logger.info("resizing the episodes' %s images to %dx%d (--resize)", sizes, *want)

    def _checkpoint_to_resume(self) -> dict[str, Any] | None:
        self.resume_path = self.last_path if self.last_path.exists() else self.out / "last.pt"  # format 1: last.pt
        if not (self.cfg.resume and self.resume_path.exists()):
            return None
        ckpt = load_checkpoint(self.resume_path)
        if not same_training_config(ckpt["config"], self.pcfg):
            raise CheckpointError(f"{self.resume_path}: was trained with another policy config; use a new --out")
        saved_setup = ckpt.get("training_setup")
        saved_setup = (TrainingSetup(**saved_setup) if saved_setup is not None
                       else TrainingSetup.from_legacy(ckpt["config"]))  # older checkpoints kept it in the config
        if saved_setup != self.setup:
            raise CheckpointError(f"{self.resume_path}: was trained with another training setup ({saved_setup}, "
                                  f"this run: {self.setup}); use a new --out")
        saved = ckpt.get("train_config") or {}
        laid_out = saved.get("schedule_steps") or saved.get("steps")
        if laid_out and laid_out != self.cfg.schedule_steps and ckpt["step"] >= self.setup.lr_warmup_steps:
            logger.warning("%s: its learning-rate schedule was laid out over %d steps, this run's over %d; the "
                           "learning rate jumps at step %d", self.resume_path, laid_out, self.cfg.schedule_steps,
                           ckpt["step"])
        return ckpt

    def _build_policy(self, ckpt: dict[str, Any] | None) -> None:
        cfg = self.cfg
        torch.manual_seed(cfg.seed)
        np.random.seed(cfg.seed)
        random.seed(cfg.seed)
        # A resumed run's weights come from its checkpoint: pretrained ones are loaded for a new run only.
        self.policy = FEWTPolicy(self.pcfg, stats=compute_norm_stats(self.train_files, self.pcfg.use_imu),
                                 load_pretrained=ckpt is None)
        self.policy.to(self.device)
        self.optimizer = self.policy.make_optimizer()
        self.step, self.best_val, self.seconds_before, self.segments_before = 0, math.inf, 0.0, []
        if ckpt is not None:
            self.policy.load_state_dict(ckpt["model"])
            self.optimizer.load_state_dict(ckpt["optimizer"])
            self.step, self.best_val = ckpt["step"], ckpt.get("best_val", math.inf)
            self.seconds_before = ckpt.get("train_seconds", 0.0)
            self.segments_before = _earlier_segments(ckpt)
            _set_rng_state(ckpt["rng"])
            logger.info("resumed %s at step %d", self.resume_path, self.step)
        self.start_step = self.step
        if self.rank == 0:
            data = {"train_episodes": len(self.train_files), "val_episodes": len(self.val_files)}  # what was used
            text = json.dumps({"train": dataclasses.asdict(cfg), "policy": self.pcfg.to_dict(),
                               "training_setup": self.setup.to_dict(), "data": data}, indent=2, default=str)
            (self.out / "config.json").write_text(text)

    def _wrap(self) -> torch.nn.Module:
        policy, pcfg = self.policy, self.pcfg
        if self.cfg.channels_last:  # parameters keep their names and shapes: checkpoints are unchanged
            policy.model.backbone.to(memory_format=torch.channels_last)
        if self.cfg.compile:
            # In place, so state-dict keys (and checkpoints) stay those of the plain model; static shapes.
            policy.model.compile(dynamic=False)
        if self.world == 1:
            return policy
        unused = pcfg.decoder_layers_run < pcfg.n_decoder_layers
        device_ids = [self.local_rank] if self.device.type == "cuda" else None
        return torch.nn.parallel.DistributedDataParallel(policy, device_ids=device_ids, find_unused_parameters=unused)

    def autocast(self):
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.cfg.bf16)

    def _loader(self) -> DataLoader:
        cfg = self.cfg
        remaining = max(cfg.steps - self.start_step, 0)
        sampler = ChunkSampler(self.train_set.lengths, self.batch_size, cfg.seed, self.start_step, self.rank,
                               self.world, remaining)
        # Note: the loader gets its own generator; otherwise creating its iterator draws from the global RNG
        # and a resumed run would see other dropout masks and CVAE noise than an uninterrupted one.
        return DataLoader(self.train_set, batch_size=self.batch_size, sampler=sampler, num_workers=cfg.num_workers,
                          collate_fn=default_collate, generator=torch.Generator().manual_seed(cfg.seed),
                          worker_init_fn=_leave_stop_signals_to_the_trainer)

    def resume_state(self) -> dict[str, Any]:
        """What every checkpoint carries so that a run can go on from it."""
        now = time.perf_counter()
        return dict(step=self.step, optimizer=self.optimizer.state_dict(), rng=_rng_state(), best_val=self.best_val,
                    train_config=dataclasses.asdict(self.cfg), training_setup=self.setup.to_dict(),
                    train_seconds=self.seconds(now),
                    train_segments=self.segments(now))

    def segments(self, now: float) -> list[dict[str, Any]]:
        """Which steps each process trained and how (``train_segments``): the earlier processes' from the
        checkpoint resumed, then this one's, so a run resumed elsewhere or with other threads says so."""
        if self.step == self.start_step:
            return list(self.segments_before)
        here = {"from_step": self.start_step, "to_step": self.step, "seconds": now - self.t0,
                "device": self.device.type, "world": self.world, "torch_threads": torch.get_num_threads(),
                "cpu_capability": torch.backends.cpu.get_cpu_capability(), "bf16": bool(self.cfg.bf16)}
        return [*self.segments_before, here]

    def seconds(self, now: float) -> float:
        """Training seconds over every process of the run, up to ``now`` (``time.perf_counter()``)."""
        return self.seconds_before + now - self.t0

    def _optimise(self, batch: Mapping[str, torch.Tensor]) -> tuple[dict[str, float], float]:
        """One gradient step on ``batch``; returns the loss terms and the gradient norm before clipping."""
        with self.autocast():
            loss, info = self.model(_to(batch, self.device), augment_shift=self.setup.augment_shift)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        max_norm = self.setup.grad_clip_norm if self.setup.grad_clip_norm is not None else float("inf")
        grad_norm = float(torch.nn.utils.clip_grad_norm_(self.params, max_norm))
        factor = lr_factor(self.step, self.cfg.schedule_steps, self.setup)
        for group, base_lr in zip(self.optimizer.param_groups, self.base_lrs):
            group["lr"] = base_lr * factor
        self.optimizer.step()
        self.step += 1
        return info, grad_norm

    def _log(self, info: Mapping[str, float], grad_norm: float) -> None:
        """One row of scalars. ``train/samples_per_s`` is the pace since this process started training;
        ``train/samples_per_s_window`` the pace since the previous row, which shows a slow or paused host
        (a SIGSTOP, a neighbour) where it happens instead of averaging it into every later row."""
        now, per_step = time.perf_counter(), self.batch_size * self.world
        last_step, last_t = self._last_log
        self._last_log = (self.step, now)
        scalars = {"train/loss": info["loss"], "train/l1": info["l1"], "train/kl": info["kl"],
                   "train/lr": self.optimizer.param_groups[0]["lr"], "train/grad_norm": grad_norm,
                   "train/samples_per_s": (self.step - self.start_step) * per_step / (now - self.t0),
                   "train/samples_per_s_window": (self.step - last_step) * per_step / (now - last_t)}
        scalars.update({f"alpha/{k}": v for k, v in alpha_values(self.policy).items()})
        self.log.log(self.step, scalars)

    def _after_step(self, info: Mapping[str, float], grad_norm: float) -> None:
        """Scalars, validation (and the best checkpoint), the last and the kept checkpoints."""
        cfg, step, final = self.cfg, self.step, self.step == self.cfg.steps
        if self.log is not None and (step % cfg.log_every == 0 or final):
            self._log(info, grad_norm)
        if self.val_set is not None and (step % cfg.val_every == 0 or final):
            val = _validate(self.policy, self.val_set, cfg, self.batch_size, self.device, self.autocast)
            if self.log is not None:
                self.log.log(step, {"val/loss": val})
            if val < self.best_val:
                self.best_val = val
                if self.rank == 0:
                    save_checkpoint(self.best_path, self.policy, val_loss=val, **self.resume_state())
        if self.rank == 0 and (step % cfg.save_every == 0 or final):
            save_checkpoint(self.last_path, self.policy, **self.resume_state())
        if self.rank == 0 and cfg.keep_every and step % cfg.keep_every == 0:
            save_checkpoint(self.out / f"step_{step:06d}.safetensors", self.policy, **self.resume_state())
        if step == self.start_step + GPU_RECIPE_PROBE_STEPS and self.device.type == "cpu" and cfg.scale == "full":
            per_step = (time.perf_counter() - self.t0) / GPU_RECIPE_PROBE_STEPS
            logger.warning("the 'full' recipe (ACT's, 480x640, width 512) on a CPU: %.1f s per step over the first %d, "
                           "so %d steps take about %.1f hours here; --scale cpu is the recipe made for a CPU",
                           per_step, GPU_RECIPE_PROBE_STEPS, cfg.steps, per_step * (cfg.steps - step) / 3600)

    def _loop(self, loader: DataLoader, bar, stop: _StopOnSignal) -> None:
        """The steps; after each one, stop if any rank got SIGTERM or SIGINT (all ranks at the same step)."""
        limit = self.cfg.max_train_seconds
        if limit is not None and self.seconds_before >= limit:  # the same on every rank: read from the checkpoint
            self.out_of_time = True
            return
        batches = iter(loader)
        while True:
            try:
                batch = next(batches)
            except StopIteration:
                return
            info, grad_norm = self._optimise(batch)
            self.cpu_share.update()
            bar.set_postfix(loss=f"{info['loss']:.3f}", refresh=False)  # refresh=True would redraw every step
            bar.update(1)
            self._after_step(info, grad_norm)
            asked = stop.signum is not None
            late = limit is not None and self.seconds(time.perf_counter()) >= limit
            if self.world > 1:  # every rank stops at the same step, for whichever reason any rank has
                flag = torch.tensor([float(asked), float(late)], device=self.device)
                dist.all_reduce(flag, op=dist.ReduceOp.MAX)
                asked, late = bool(flag[0].item()), bool(flag[1].item())
                if asked and stop.signum is None:
                    stop.signum = signal.SIGTERM  # another rank was stopped: stop here too
            if (asked or late) and self.step < self.cfg.steps:
                self.out_of_time = late and not asked
                return

    def _save_on_stop(self, signum: int) -> None:
        name = signal.Signals(signum).name
        if self.step == self.cfg.steps:  # the run had finished: its last checkpoint is already written
            logger.info("%s after the last step; the run is complete", name)
            return
        if self.rank == 0:
            save_checkpoint(self.last_path, self.policy, **self.resume_state())
            logger.warning("stopped by %s at step %d of %d; %s is written at that step: rerun with --resume "
                           "(TrainConfig.resume) to go on",
                           name, self.step, self.cfg.steps, self.last_path)

    def _save_on_time_limit(self) -> None:
        if self.rank == 0 and self.step > self.start_step:
            save_checkpoint(self.last_path, self.policy, **self.resume_state())
        logger.info("stopped at step %d of %d: the run's %.0f s of training reached max_train_seconds (%.0f); %s is "
                    "written at that step", self.step, self.cfg.steps, self.seconds(time.perf_counter()),
                    self.cfg.max_train_seconds, self.last_path)

    def run(self) -> dict[str, Any]:
        cfg = self.cfg
        self.out_of_time = False
        loader = self._loader()
        self.log = _Logger(self.out, cfg.tensorboard, self.start_step) if self.rank == 0 else None
        self.params = [p for p in self.policy.parameters() if p.requires_grad]
        self.base_lrs = [g["lr"] for g in self.policy.parameter_groups()]  # the schedule scales these (stateless)
        self.policy.train()
        self.t0 = time.perf_counter()
        self._last_log = (self.step, self.t0)
        bar = tqdm(total=cfg.steps, initial=self.step, desc="Training", unit="step",
                   disable=not cfg.progress or self.rank, **progress_kwargs())
        self.cpu_share = CpuShare(enabled=cfg.share_cpu and self.device.type == "cpu")
        with _StopOnSignal() as stop:
            try:
                self._loop(loader, bar, stop)
            finally:
                self.cpu_share.restore()
                bar.close()
                if self.log is not None:
                    self.log.close()
                self.train_set.close()
                if self.val_set is not None:
                    self.val_set.close()
            if stop.signum is not None:
                self._save_on_stop(stop.signum)
                stop.deliver()
        if self.out_of_time:
            self._save_on_time_limit()
        if self.val_set is None and self.rank == 0:  # no validation split: the last weights are the best we know
            save_checkpoint(self.best_path, self.policy, step=self.step, val_loss=None)
        if self.world > 1:
            dist.barrier()
        return {"step": self.step, "best_val": self.best_val, "last": str(self.last_path), "best": str(self.best_path),
                "train_seconds": self.seconds(now := time.perf_counter()), "train_segments": self.segments(now),
                "train_episodes": len(self.train_files),
                "val_episodes": len(self.val_files), "stopped_by_time": self.out_of_time}


def train(cfg: TrainConfig) -> dict[str, Any]:
    """Run (or resume) a training run; returns a summary (final step, best val loss, paths)."""
    return _Trainer(cfg).run()


# Steps timed before warning that the GPU recipe is running on a CPU.
GPU_RECIPE_PROBE_STEPS = 5

# A progress bar redraws at most this often when stderr is a file or a pipe (nohup, CI, a scheduler).
LOG_PROGRESS_SECONDS = 30.0


def progress_kwargs(stream=None) -> dict[str, Any]:
    """tqdm settings for ``stream`` (default stderr): a live bar on a terminal; on a file or pipe one
    line every :data:`LOG_PROGRESS_SECONDS` instead of one per update."""
    stream = sys.stderr if stream is None else stream
    tty = bool(getattr(stream, "isatty", lambda: False)())
    return {} if tty else {"mininterval": LOG_PROGRESS_SECONDS, "maxinterval": LOG_PROGRESS_SECONDS}


def format_summary(summary: dict[str, Any]) -> str:
    """One readable line for the end of a run (``fewt train`` prints it)."""
    best = summary["best_val"]
    val = (f"best validation loss {best:.4g}" if math.isfinite(best)
           else "no validation episodes, best = the last weights")
    return (f"trained to step {summary['step']} in {summary['train_seconds'] / 60:.1f} min on "
            f"{summary['train_episodes']} episodes ({summary['val_episodes']} for validation); {val}; "
            f"checkpoints {summary['best']} and {summary['last']}")
