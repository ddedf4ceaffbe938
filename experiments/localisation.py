"""Which block helps visual localisation: the zoo compared on regressing objects' image positions.

The policies fail at seeing where the objects are; this study measures exactly that, cheaply: frames
of the sim tasks rendered at the recipe's 120x160 with the objects at random poses (each task's own
randomisation), labelled with the image position of each object's centre (MuJoCo's camera
projection), and a ResNet18 from scratch (GroupNorm) trained to regress them, once per block in
every residual block and per training seed, for a fixed number of steps.

    MUJOCO_GL=egl .venv/bin/python -m experiments.localisation run      # every missing (task, block, seed)
    .venv/bin/python -m experiments.localisation report                 # the table from the JSON files

Frames: training frames from the training seed range, test frames from the test range
(``sim_tasks.seeds``), offset past the blocks the comparison's demonstrations use. Each finished
run is one committed JSON file under ``docs/results/localisation/<study>/`` (skipped when it
exists); the run itself checkpoints every ``save_every`` steps under ``runs/localisation`` and
resumes there.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import math
import os
import statistics
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import timm
import torch
import torch.nn.functional as F
from timm.layers import GroupNorm
from tqdm import tqdm

import freqattn as fa
from fewt_io.atomic import atomic_write
from fewt_policy.train import native_bf16
from sim_tasks.geometry import project
from sim_tasks.seeds import TEST, TRAIN

from .common import ROOT, commit_result, cpu_kind, cpu_model, git_commit, table, write_json
from .comparison_report import write_block

logger = logging.getLogger(__name__)

# The objects whose centres are regressed, per task (MuJoCo body names).
OBJECTS = {"transfer_cube": ("box",), "insertion": ("peg", "socket")}
# Frame seeds: past the comparison's demonstration blocks (1000-5999) in the training range, and past
# the comparison's 100 test rollouts in the test range.
TRAIN_FRAMES_START = TRAIN.start + 6000
TEST_FRAMES_START = TEST.start + 5000
# The published study's figure (docs/zoo.md shows it below the table).
FIGURE = ROOT / "docs" / "figures" / "localisation.png"


@dataclass
class LocalisationConfig:
    """The study.

    Args:
        tasks: Sim tasks whose frames are rendered (``OBJECTS`` names their objects).
        blocks: Registered 2-D blocks (``"none"`` is plain ResNet18), each in every residual block.
        seeds: Training seeds (torch's; the frames are the same for every seed).
        train_frames: Training frames per task.
        test_frames: Test frames per task.
        image_size: ``(H, W)`` of the frames.
        steps: Training steps of every run.
        batch_size: Frames per step.
        lr: AdamW learning rate (cosine decay to 0 after a 5% warm-up).
        bf16: bf16 autocast for the training steps: ``None`` where the CPU computes bf16 natively
            (``fewt_policy.train.native_bf16``, the ``cpu`` recipe's rule, for the study's cost; docs/zoo.md
            has the step times), fp32 elsewhere. Each result records what it used; testing is fp32.
        save_every: Checkpoint every this many steps.
        data: Where the rendered frames are cached.
        runs: Where the runs' checkpoints live.
        results: Where the committed JSON files go.
        commit: ``git commit`` each result file as it is written, so the study spans machines.
        progress: Progress bars.
    """

    tasks: tuple[str, ...] = ("transfer_cube", "insertion")
    blocks: tuple[str, ...] = field(default_factory=lambda: ("none", *fa.list_blocks("attn2d"),
                                                             *fa.list_blocks("mixer2d")))
    seeds: tuple[int, ...] = (0, 1, 2)
    train_frames: int = 4000  # the training seeds left past the comparison's demonstration blocks (6000-9999)
    test_frames: int = 500
    image_size: tuple[int, int] = (120, 160)
    steps: int = 1500
    batch_size: int = 32
    lr: float = 1e-3
    bf16: bool | None = None
    save_every: int = 250
    data: str = "data/localisation"
    runs: str = "runs/localisation"
    results: str = "docs/results/localisation"
    commit: bool = False
    progress: bool = True

    def __post_init__(self) -> None:
        self.tasks, self.blocks, self.seeds = tuple(self.tasks), tuple(self.blocks), tuple(self.seeds)
        self.image_size = tuple(self.image_size)
        unknown = [t for t in self.tasks if t not in OBJECTS]
        if unknown:
            raise ValueError(f"LocalisationConfig.tasks: no objects known for {unknown}; choose from {sorted(OBJECTS)}")
        known = {"none", *fa.list_blocks("attn2d"), *fa.list_blocks("mixer2d")}
        bad = [b for b in self.blocks if b not in known]
        if bad:
            raise ValueError(f"LocalisationConfig.blocks: {bad} are not 2-D blocks; choose from {sorted(known)}")
        for name in ("train_frames", "test_frames", "steps", "batch_size", "save_every"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) <= 0:
                raise ValueError(f"LocalisationConfig.{name} must be a positive int; got {getattr(self, name)!r}")
        if TRAIN_FRAMES_START + self.train_frames > TRAIN.stop or TEST_FRAMES_START + self.test_frames > TEST.stop:
            raise ValueError(f"LocalisationConfig: {self.train_frames} training or {self.test_frames} test frames run "
                             "past their seed range")

    def study(self) -> str:
        """A digest of what decides a run's result (frames, size, schedule), naming the result folder."""
        keys = ("train_frames", "test_frames", "image_size", "steps", "batch_size", "lr")
        text = json.dumps({k: getattr(self, k) for k in keys}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:8]


# -- frames ------------------------------------------------------------------------------------------


def render_frames(task: str, seeds: range, image_size: tuple[int, int], progress: bool = True) -> dict:
    """Frames ``(N, H, W, 3)`` uint8 of ``task`` at each seed's object poses, the arms at rest, and the
    objects' centres ``(N, K, 2)`` in pixels."""
    from sim_tasks.tasks import make_task  # MuJoCo loads here, when frames are rendered

    env = make_task(task).make_env(cameras=("top",), image_size=image_size)
    frames, centres = [], []
    try:
        for seed in tqdm(seeds, desc=f"{task} frames", disable=not progress):
            obs, _ = env.reset(seed=seed)
            frames.append(obs["images"]["top"])
            points = np.stack([env.body_pos(name) for name in OBJECTS[task]])
            centres.append(project(env.model, env.data, "top", points, image_size))
    finally:
        env.close()
    return {"frames": np.stack(frames), "centres": np.stack(centres).astype(np.float32),
            "seeds": np.asarray(list(seeds))}


def load_frames(cfg: LocalisationConfig, task: str, split: str) -> dict:
    """The cached frames of a split (``"train"`` or ``"test"``), rendered on first use."""
    n, start = (cfg.train_frames, TRAIN_FRAMES_START) if split == "train" else (cfg.test_frames, TEST_FRAMES_START)
    h, w = cfg.image_size
    path = Path(cfg.data) / f"{task}_{split}_{n}_{h}x{w}.npz"
    if not path.exists():
        arrays = render_frames(task, range(start, start + n), cfg.image_size, cfg.progress)
        path.parent.mkdir(parents=True, exist_ok=True)

        def save(tmp: Path) -> None:
            with open(tmp, "wb") as f:  # a file object: np.savez would append ".npz" to a path
                np.savez(f, **arrays)

        atomic_write(path, save)
    with np.load(path) as f:
        return {k: f[k] for k in f.files}


# -- one run -----------------------------------------------------------------------------------------


def build_model(block: str, n_outputs: int) -> torch.nn.Module:
    """timm's ResNet18 from random weights with GroupNorm, ``block`` in every residual block."""
    kwargs = {} if block == "none" else {"block_args": dict(attn_layer=fa.get_block(block))}
    return timm.create_model("resnet18", num_classes=n_outputs, norm_layer=GroupNorm, zero_init_last=False,
                             **kwargs)


def _images(frames: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(frames).permute(0, 3, 1, 2).float().div_(255.0)


def _lr(step: int, cfg: LocalisationConfig) -> float:
    warm = max(1, cfg.steps // 20)
    if step < warm:
        return cfg.lr * (step + 1) / warm
    return cfg.lr * 0.5 * (1 + math.cos(math.pi * (step - warm) / max(1, cfg.steps - warm)))


def run_one(cfg: LocalisationConfig, task: str, block: str, seed: int) -> dict:
    """Train one (task, block, seed), resuming its checkpoint; returns its result (not yet written)."""
    train, test = load_frames(cfg, task, "train"), load_frames(cfg, task, "test")
    h, w = cfg.image_size
    scale = torch.tensor([w, h], dtype=torch.float32)
    x_train, y_train = _images(train["frames"]), torch.from_numpy(train["centres"]) / scale  # in [0, 1]
    torch.manual_seed(seed)
    model = build_model(block, y_train[0].numel())
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=1e-4)
    ckpt = Path(cfg.runs) / cfg.study() / f"{task}_{block}_seed{seed}.pt"
    step, seconds = 0, 0.0
    if ckpt.exists():
        state = torch.load(ckpt, weights_only=False)  # our own file: model, optimiser and RNG state
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["opt"])
        step, seconds = state["step"], state["seconds"]
        torch.set_rng_state(state["rng"])
        logger.info("%s %s seed %d: resumed at step %d", task, block, seed, step)
    bf16 = native_bf16("cpu") if cfg.bf16 is None else cfg.bf16
    model.train()
    bar = tqdm(total=cfg.steps, initial=step, desc=f"{task} {block} seed {seed}", disable=not cfg.progress)
    t0 = time.perf_counter()
    while step < cfg.steps:
        idx = torch.randint(len(x_train), (cfg.batch_size,))
        for group in opt.param_groups:
            group["lr"] = _lr(step, cfg)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out = model(x_train[idx])
        loss = F.smooth_l1_loss(out.float(), y_train[idx].flatten(1), beta=0.01)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        bar.update()
        if step % cfg.save_every == 0 and step < cfg.steps:
            ckpt.parent.mkdir(parents=True, exist_ok=True)
            state = {"model": model.state_dict(), "opt": opt.state_dict(), "step": step, "rng": torch.get_rng_state(),
                     "seconds": seconds + time.perf_counter() - t0}
            atomic_write(ckpt, lambda tmp, s=state: torch.save(s, tmp))
    bar.close()
    seconds += time.perf_counter() - t0
    model.eval()
    with torch.no_grad():
        pred = torch.cat([model(_images(test["frames"][i:i + 64])) for i in range(0, len(test["frames"]), 64)])
    pred = pred.view(len(pred), -1, 2) * scale
    err = (pred - torch.from_numpy(test["centres"])).norm(dim=-1).numpy()  # (N, K) pixels
    return {
        "task": task, "block": block, "seed": seed, "objects": list(OBJECTS[task]),
        "test_error_px": float(err.mean()), "test_error_px_per_object": [float(e) for e in err.mean(0)],
        "test_error_px_median": float(np.median(err)), "params": sum(p.numel() for p in model.parameters()),
        "train_seconds": seconds, "seconds_per_step": seconds / cfg.steps,
        "cpu": cpu_kind(), "cpu_model": cpu_model(), "torch_threads": torch.get_num_threads(), "bf16": bf16,
        "config": asdict(cfg), "study": cfg.study(), "commit": git_commit(),
    }


def result_path(cfg: LocalisationConfig, task: str, block: str, seed: int) -> Path:
    return Path(cfg.results) / cfg.study() / f"{task}_{block}_seed{seed}.json"


def run(cfg: LocalisationConfig) -> list[dict]:
    """Every missing (task, block, seed), seed-major so that each seed's comparison completes first."""
    done = []
    for seed in cfg.seeds:
        for task in cfg.tasks:
            for block in cfg.blocks:
                path = result_path(cfg, task, block, seed)
                if path.exists():
                    continue
                result = run_one(cfg, task, block, seed)
                write_json(path, result)
                logger.info("%s %s seed %d: %.2f px", task, block, seed, result["test_error_px"])
                if cfg.commit:
                    paths = [path]
                    if Path(cfg.results).resolve() == (ROOT / LocalisationConfig.results).resolve():
                        # the published study: docs/zoo.md's table is rebuilt and committed with it
                        # (tests/experiments/test_published_numbers.py holds them equal)
                        write_report(cfg.results)
                        paths += [ROOT / "docs" / "zoo.md", FIGURE]
                    commit_result(paths, f"localisation {cfg.study()}: {task} {block} seed {seed} "
                                  f"{result['test_error_px']:.2f} px ({result['cpu']}, "
                                  f"{result['train_seconds'] / 60:.0f} min)", Path(cfg.runs) / ".commit.lock")
                done.append(result)
    return done


# -- report ------------------------------------------------------------------------------------------


def t_interval(values: list[float]) -> tuple[float, float | None, float | None]:
    """Mean and its 95% t interval over seeds (``None`` bounds for one seed)."""
    mean = statistics.mean(values)
    if len(values) < 2:
        return mean, None, None
    from scipy.stats import t  # optional: the analysis extra

    half = t.ppf(0.975, len(values) - 1) * statistics.stdev(values) / math.sqrt(len(values))
    return mean, mean - half, mean + half


def _t_interval(values: list[float]) -> str:
    mean, low, high = t_interval(values)
    if low is None:
        return f"{mean:.2f} (one seed)"
    return f"{mean:.2f} ({low:.2f} to {high:.2f})"  # "to": a bound can be negative


def _precision(r: dict) -> str:
    return f"{r['cpu']}, {'bf16' if r.get('bf16') else 'fp32'} ({r['torch_threads']} threads)"


def _by_task(results_dir: str | os.PathLike) -> dict[str, list[tuple[str, list[dict]]]]:
    """``{task: [(block, its runs by seed)]}``, the blocks by mean test error, best first."""
    found: dict[str, dict[str, list[dict]]] = {}
    for path in sorted(Path(results_dir).glob("*/*.json")):
        r = json.loads(path.read_text())
        found.setdefault(r["task"], {}).setdefault(r["block"], []).append(r)
    return {task: [(block, sorted(runs, key=lambda r: r["seed"]))
                   for block, runs in sorted(blocks.items(),
                                             key=lambda kv: statistics.mean(r["test_error_px"] for r in kv[1]))]
            for task, blocks in found.items()}


def report(results_dir: str | os.PathLike) -> str:
    """Per task, one row per block: test error in pixels (mean over seeds with its 95% t interval, and
    each seed's), parameters and training time per step."""
    out = []
    for task, blocks in _by_task(results_dir).items():
        rows = []
        for block, runs in blocks:
            errors = [r["test_error_px"] for r in runs]
            rows.append([block, str(len(runs)), _t_interval(errors), ", ".join(f"{e:.2f}" for e in errors),
                         f"{runs[0]['params']:,}",
                         # per seed, not a median: seeds can run on CPUs of several times each other's speed
                         ", ".join(f"{r['seconds_per_step']:.2f}" for r in runs),
                         ", ".join(sorted({_precision(r) for r in runs}))])
        out.append(f"### {task}: test error of the objects' image centres, pixels at "
                   f"{runs[0]['config']['image_size'][0]}x{runs[0]['config']['image_size'][1]}\n")
        out.append(table(["block", "seeds", "mean (95% t over seeds)", "per seed", "params", "s per step (per seed)",
                          "CPU, precision"],
                         rows))
        out.append("")
    return "\n".join(out) if out else "No run has finished yet."


def plot(results_dir: str | os.PathLike, out: str | os.PathLike) -> Path | None:
    """The report as a figure: per task, each block's seeds as dots (marked by CPU and precision) and
    their mean with its 95% t interval; ``None`` (nothing written) when no run has finished."""
    from fewt_policy.analysis.plots import plot_seed_spread  # optional: matplotlib, the analysis extra

    panels = {}
    for task, blocks in _by_task(results_dir).items():
        panel = {}
        for block, runs in blocks:
            mean, low, high = t_interval([r["test_error_px"] for r in runs])
            panel[f"{block} ({len(runs)})"] = {"values": [r["test_error_px"] for r in runs],
                                               "groups": [_precision(r) for r in runs],
                                               "mean": mean, "low": low, "high": high}
        panels[f"{task}: mean and 95% t interval over seeds (n)"] = panel
    if not panels:
        return None
    return plot_seed_spread(panels, out, xlabel="test error of the objects' image centres (pixels)")


def write_report(results_dir: str | os.PathLike) -> str:
    """Rebuild the localisation block of docs/zoo.md, and its figure, from the JSON files."""
    text = report(results_dir)
    plot(results_dir, FIGURE)
    write_block(ROOT / "docs" / "zoo.md", "localisation-report", text)
    return text


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m experiments.localisation", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run")
    defaults = LocalisationConfig()
    for name in ("tasks", "blocks"):
        r.add_argument(f"--{name}", nargs="+", default=list(getattr(defaults, name)))
    r.add_argument("--seeds", nargs="+", type=int, default=list(defaults.seeds))
    for name in ("train_frames", "test_frames", "steps", "batch_size", "save_every"):
        r.add_argument(f"--{name.replace('_', '-')}", dest=name, type=int, default=getattr(defaults, name))
    for name in ("data", "runs", "results"):
        r.add_argument(f"--{name}", default=getattr(defaults, name))
    r.add_argument("--commit", action="store_true", help="git commit each result file as it is written")
    r.add_argument("--no-progress", dest="progress", action="store_false")
    rep = sub.add_parser("report")
    rep.add_argument("--results", default=defaults.results)
    rep.add_argument("--write", action="store_true", help="also write the table into docs/zoo.md and the figure to "
                     "docs/figures/localisation.png")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if args.command == "run":
        values = {k: v for k, v in vars(args).items() if k != "command"}
        run(LocalisationConfig(**values))
    print(write_report(args.results) if getattr(args, "write", False) else report(args.results))


if __name__ == "__main__":
    main()
