"""``fewt quickstart``: FEWT end to end on a CPU, the job ``make demo`` runs.

Stages, each resumable (a finished stage leaves ``stages/<name>.json`` and is skipped on a rerun;
an interrupted one restarts cleanly from its own checkpoints):

1. ``record``: scripted demonstrations of the task at 120x160 (top camera);
2. ``train_act`` / ``train_fewt``: the ``act`` and ``fewt`` presets at the ``cpu`` scale, the same
   number of steps and the same seed;
3. ``eval_act`` / ``eval_fewt``: rollouts on the same seeds;
4. ``report``: ``report.md`` and ``report.html`` with the success table, training curves, the
   alpha plot, a Grad-CAM panel, the FLOPs/params table and a rollout GIF of each policy.

``--budget-minutes`` scales the dataset and the training steps; the default (30) finishes in about
half an hour on a 2-core CPU.
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)

__all__ = ["QuickstartConfig", "QuickstartPlan", "plan", "quickstart"]

PRESETS = ("act", "fewt")
IMAGE_SIZE = (120, 160)


@dataclass
class QuickstartConfig:
    """The quickstart run.

    Args:
        task: A ``sim_tasks`` task.
        budget_minutes: Wall-clock budget the stage sizes are derived from.
        out: Output directory.
        seed: Seed of recording, training and evaluation.
        workers: Worker processes for recording and evaluation.
        progress: Show progress bars.
    """

    task: str = "transfer_cube"
    budget_minutes: float = 30.0
    out: str = "runs/quickstart"
    seed: int = 0
    workers: int = 2
    progress: bool = True

    def __post_init__(self) -> None:
        if self.budget_minutes <= 0:
            raise ValueError(f"budget_minutes must be positive; got {self.budget_minutes}")


@dataclass
class QuickstartPlan:
    """Sizes derived from the budget."""

    episodes: int
    steps: int
    eval_episodes: int
    batch_size: int


def plan(budget_minutes: float) -> QuickstartPlan:
    """Stage sizes for a budget, from measured costs on a 2-core CPU at 120x160.

    Measured on a 2-core CPU: about 5 s per recorded episode with 2 workers, 0.3-0.4 s per
    training step at batch 8 (``cpu`` scale), 4-5 s per evaluation rollout; the 30-minute budget
    (12 episodes, 2 x 1050 steps, 2 x 10 rollouts) took 14.8 minutes (``docs/results.md``).
    """
    b = budget_minutes
    return QuickstartPlan(
        episodes=int(min(50, max(2, round(0.4 * b)))),
        steps=int(max(10, round(35 * b))),
        eval_episodes=int(min(50, max(2, round(b / 3)))),
        batch_size=8 if b >= 5 else 4,
    )


def _done(out: Path, stage: str) -> dict | None:
    path = out / "stages" / f"{stage}.json"
    return json.loads(path.read_text()) if path.exists() else None


def _finish(out: Path, stage: str, result: dict) -> dict:
    path = out / "stages" / f"{stage}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=2, default=str))
    os.replace(tmp, path)
    return result


def _stage(out: Path, name: str, fn, index: int, total: int) -> dict:
    previous = _done(out, name)
    if previous is not None:
        logger.info("[%d/%d] %s: done before, skipped", index, total, name)
        return previous
    logger.info("[%d/%d] %s ...", index, total, name)
    t0 = time.perf_counter()
    result = fn()
    result["seconds"] = time.perf_counter() - t0
    logger.info("[%d/%d] %s: finished in %.0f s", index, total, name, result["seconds"])
    return _finish(out, name, result)


def quickstart(cfg: QuickstartConfig) -> dict[str, Any]:
    """Run (or resume) the quickstart; returns the paths of the report and the stage results."""
    from sim_tasks.recording import RecordConfig, record

    from .evaluate import EvalConfig, evaluate
    from .train import TrainConfig, train

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    p = plan(cfg.budget_minutes)
    data = out / "data"
    total = 2 + 2 * len(PRESETS)
    results: dict[str, Any] = {"plan": asdict(p), "config": asdict(cfg)}

    def do_record() -> dict:
        s = record(RecordConfig(task=cfg.task, episodes=p.episodes, out=str(data), image_size=IMAGE_SIZE,
                                workers=cfg.workers, seed=cfg.seed, progress=cfg.progress))
        return {**asdict(s), "success_rate": s.success_rate}

    results["record"] = _stage(out, "record", do_record, 1, total)
    step = 2
    for preset in PRESETS:
        def do_train(preset: str = preset) -> dict:
            val_every = max(1, p.steps // 5)
            return train(TrainConfig(data=str(data), preset=preset, scale="cpu", steps=p.steps,
                                     out=str(out / preset), seed=cfg.seed, batch_size=p.batch_size,
                                     val_every=val_every, save_every=val_every, resume=True,
                                     progress=cfg.progress))

        results[f"train_{preset}"] = _stage(out, f"train_{preset}", do_train, step, total)
        step += 1
    for preset in PRESETS:
        def do_eval(preset: str = preset) -> dict:
            r = evaluate(EvalConfig(ckpt=str(out / preset / "best.pt"), task=cfg.task, episodes=p.eval_episodes,
                                    seed=10_000 + cfg.seed, workers=cfg.workers, video_dir=str(out / "videos"),
                                    videos=1, video_format="gif", out=str(out / f"eval_{preset}.json"),
                                    progress=cfg.progress))
            return {"path": r["path"], "success_rate": r["success_rate"], "videos": r["videos"]}

        results[f"eval_{preset}"] = _stage(out, f"eval_{preset}", do_eval, step, total)
        step += 1

    from .report import write_report

    results["report"] = _stage(out, "report", lambda: write_report(out, cfg, p), total, total)
    return results
