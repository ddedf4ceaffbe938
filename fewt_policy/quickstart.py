"""``fewt quickstart``: FEWT end to end on a CPU, the job ``make demo`` runs.

Stages, each resumable (a finished stage leaves ``stages/<name>.json`` and is skipped on a rerun;
an interrupted one restarts cleanly from its own checkpoints):

1. ``record``: scripted demonstrations of the task at the ``cpu`` recipe's resolution;
2. ``train_<preset>``: the ``cpu`` recipe (``fewt train --scale cpu``), its learning-rate schedule
   laid out over the recipe's 12k steps and cut where the budget ends (``--schedule-steps``): the
   checkpoint there is the recipe's own checkpoint at that step, which transferred the cube more
   often than a cosine squeezed into the budget (docs/results.md);
3. ``eval_<preset>``: rollouts on the first test seeds (``sim_tasks.seeds.TEST``, the same for every
   run and preset, none of them read by a tuning decision), the recipe's inference mode;
4. ``report``: ``report.md`` and ``report.html`` with the success table, training curves, the
   alpha plot, a Grad-CAM panel, the FLOPs/params table and a rollout GIF of each policy.

``--budget-minutes`` sizes every stage from measured costs (``quickstart_costs.json``). The default 30 minutes
trains FEWT alone (4-6k steps on the project's CPU); ACT joins when the budget fits both at the recipe's full
length, and otherwise the report points to the recipe's published numbers (docs/results.md).

The length of each training run is decided on the machine itself: after recording (whose real
duration is known by then), the run trains its first ``CALIBRATION_STEPS`` steps, all inside the
learning-rate warm-up, whose schedule does not depend on the run's length; their time per step
after the first ``CALIBRATION_START`` (which include the loader's start) sizes the rest to the
budget that is left. A rate measured that early runs fast (on an AVX-512 EPYC the whole run averaged
22% more per step than steps 50-200), so the run also stops where its training time reaches its share
of the budget (``TrainConfig.max_train_seconds``), whichever comes first; the schedule stays the
recipe's either way. The decision is written to ``stages/steps_<preset>.json``, so a resumed run keeps
its schedule and its deadline.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from fewt_io.atomic import atomic_write_text
from sim_tasks.recording import RecordConfig, record
from sim_tasks.seeds import TEST

from .evaluate import EvalConfig, evaluate
from .presets import RECIPES, make_config
from .report import write_report
from .train import TrainConfig, train

logger = logging.getLogger(__name__)

__all__ = ["QuickstartConfig", "QuickstartPlan", "plan", "quickstart"]

SCALE = "cpu"
# Starting estimates per unit of work, measured and kept as package data (quickstart_costs.json) so
# that a remeasurement changes a record, not the code; training is then sized on the machine itself.
COSTS = json.loads(resources.files(__package__).joinpath("quickstart_costs.json").read_text())
RECORD_S_PER_EPISODE = float(COSTS["record_s_per_episode"])
TRAIN_S_PER_STEP = float(COSTS["train_s_per_step"])
EVAL_S_PER_ROLLOUT = float(COSTS["eval_s_per_rollout"])
REPORT_S = float(COSTS["report_s"])
CALIBRATION_START = 50  # steps before the timed ones: the first include the loader's start and kernel setup
CALIBRATION_STEPS = 200  # inside the cpu recipe's 500 warm-up steps


@dataclass
class QuickstartConfig:
    """The quickstart run.

    Args:
        task: A ``sim_tasks`` task.
        budget_minutes: Wall-clock budget the stage sizes are derived from.
        out: Output directory.
        seed: Seed of recording, training and evaluation.
        workers: Worker processes for recording and evaluation.
        presets: Policies to train (``None``: what the budget fits, FEWT first).
        progress: Show progress bars.
    """

    task: str = "transfer_cube"
    budget_minutes: float = 30.0
    out: str = "runs/quickstart"
    seed: int = 0
    workers: int = 2
    presets: tuple[str, ...] | None = None
    progress: bool = True

    def __post_init__(self) -> None:
        if self.budget_minutes <= 0:
            raise ValueError(f"budget_minutes must be positive; got {self.budget_minutes}")
        if self.presets is not None:
            self.presets = tuple(self.presets)
            for preset in self.presets:
                make_config(preset, SCALE)  # raises on an unknown preset


@dataclass
class QuickstartPlan:
    """Sizes derived from the budget."""

    episodes: int
    steps: int
    eval_episodes: int
    presets: tuple[str, ...]


def plan(budget_minutes: float, presets: tuple[str, ...] | None = None) -> QuickstartPlan:
    """Stage sizes for a budget, from the measured per-unit costs of this module.

    Up to 50 demonstrations (about a tenth of the budget) and 20 evaluation rollouts per policy
    (50 with a large budget); the rest trains. ACT is trained beside FEWT only when both fit at the
    recipe's full length: a shortened ACT beside a shortened FEWT would compare two unfinished
    runs. docs/results.md ("The CPU quickstart") gives what 30 minutes buy on the measured CPUs.
    """
    total = 60.0 * budget_minutes
    episodes = int(min(50, max(2, total * 0.12 / RECORD_S_PER_EPISODE)))
    eval_episodes = int(min(50, max(2, total * 0.06 / EVAL_S_PER_ROLLOUT), 20 if budget_minutes < 90 else 50))
    recipe_steps = RECIPES[SCALE].steps

    def steps_for(n: int) -> int:
        left = total - episodes * RECORD_S_PER_EPISODE - n * eval_episodes * EVAL_S_PER_ROLLOUT - REPORT_S
        return int(min(recipe_steps, max(10, left / (n * TRAIN_S_PER_STEP))))

    if presets is None:
        presets = ("fewt", "act") if steps_for(2) >= recipe_steps else ("fewt",)
    return QuickstartPlan(episodes=episodes, steps=steps_for(len(presets)), eval_episodes=eval_episodes,
                          presets=tuple(presets))


def decide_steps(out: Path, preset: str, p: QuickstartPlan, budget_minutes: float, spent_s: float, presets_left: int,
                 run) -> dict[str, Any]:
    """The length of ``preset``'s run, decided once (``stages/steps_<preset>.json``) and kept on resume.

    Args:
        out: The quickstart's directory.
        preset: The policy about to train.
        p: The plan (its ``steps`` is the estimate from the module's constants).
        budget_minutes: The whole budget.
        spent_s: Seconds the finished stages took.
        presets_left: Training runs still to do, this one included (they share what is left equally).
        run: ``run(steps)`` trains (or resumes) this preset's run to ``steps`` and returns its summary.

    Returns:
        ``{"steps": ..., "max_train_seconds": ...}``: the run trains to ``steps`` or until its training
        seconds reach ``max_train_seconds`` (``None``: no deadline), whichever comes first.

    A plan at or below ``CALIBRATION_STEPS`` is kept as it is, without a deadline. Otherwise
    ``run(CALIBRATION_START)`` then ``run(CALIBRATION_STEPS)`` measure this machine's time per step
    between the two (the warm-up's learning rate does not depend on the total; the first steps, slower
    while the loader and the kernels start, are left out of the rate but not of the time spent), and the
    run gets what the budget has left after the evaluations and the report: as steps at that rate,
    capped at the recipe's steps, and as its deadline.
    """
    path = out / "stages" / f"steps_{preset}.json"
    if path.exists():
        saved = json.loads(path.read_text())
        return {"steps": int(saved["steps"]), "max_train_seconds": saved.get("max_train_seconds")}
    steps, per_step, deadline = p.steps, None, None
    if p.steps > CALIBRATION_STEPS:
        start, first = run(CALIBRATION_START), run(CALIBRATION_STEPS)
        per_step = (first["train_seconds"] - start["train_seconds"]) / (first["step"] - start["step"])
        left = (60.0 * budget_minutes - spent_s - len(p.presets) * p.eval_episodes * EVAL_S_PER_ROLLOUT - REPORT_S)
        deadline = max(left / presets_left, first["train_seconds"])
        steps = int(min(RECIPES[SCALE].steps, max(CALIBRATION_STEPS,
                                                  CALIBRATION_STEPS + (deadline - first["train_seconds"]) / per_step)))
        logger.info("%s: %.3f s per step measured over steps %d-%d; %.0f s left for %d run(s): %d steps, or fewer "
                    "where the run's training reaches %.0f s", preset, per_step, CALIBRATION_START, CALIBRATION_STEPS,
                    left, presets_left, steps, deadline)
    _finish(out, f"steps_{preset}", {"steps": steps, "max_train_seconds": deadline, "seconds_per_step": per_step,
                                     "planned": p.steps})
    return {"steps": steps, "max_train_seconds": deadline}


def _done(out: Path, stage: str) -> dict | None:
    path = out / "stages" / f"{stage}.json"
    return json.loads(path.read_text()) if path.exists() else None


def _finish(out: Path, stage: str, result: dict) -> dict:
    atomic_write_text(out / "stages" / f"{stage}.json", json.dumps(result, indent=2, default=str))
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

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    p = plan(cfg.budget_minutes, cfg.presets)
    data = out / "data"
    image_size = make_config(p.presets[0], SCALE).image_size  # the recipe owns its resolution
    total = 2 + 2 * len(p.presets)
    results: dict[str, Any] = {"plan": asdict(p), "config": asdict(cfg)}

    def do_record() -> dict:
        s = record(RecordConfig(task=cfg.task, episodes=p.episodes, out=str(data), image_size=image_size,
                                workers=cfg.workers, seed=cfg.seed, progress=cfg.progress))
        return {**asdict(s), "success_rate": s.success_rate}

    results["record"] = _stage(out, "record", do_record, 1, total)
    step = 2
    for i, preset in enumerate(p.presets):
        def do_train(preset: str = preset, i: int = i) -> dict:
            def run(steps: int, max_train_seconds: float | None = None) -> dict:
                every = max(1, steps // 5)
                # the recipe's schedule, cut where the budget ends: its checkpoints there transfer more
                # often than a cosine compressed into the budget (docs/results.md)
                return train(TrainConfig(data=str(data), preset=preset, scale=SCALE, steps=steps,
                                         schedule_steps=RECIPES[SCALE].steps, max_train_seconds=max_train_seconds,
                                         out=str(out / preset),
                                         seed=cfg.seed, val_every=every, save_every=every, resume=True,
                                         progress=cfg.progress))

            spent = sum(results[k]["seconds"] for k in ["record"] + [f"train_{q}" for q in p.presets[:i]])
            return run(**decide_steps(out, preset, p, cfg.budget_minutes, spent, len(p.presets) - i, run))

        results[f"train_{preset}"] = _stage(out, f"train_{preset}", do_train, step, total)
        step += 1
    for preset in p.presets:
        def do_eval(preset: str = preset) -> dict:
            # Note: the last weights, as the benchmark evaluates; validation loss does not rank closed-loop success.
            r = evaluate(EvalConfig(ckpt=str(out / preset / "last.safetensors"), task=cfg.task,
                                    episodes=p.eval_episodes, seed=TEST.start, workers=cfg.workers,
                                    video_dir=str(out / "videos"), videos=1, video_format="gif",
                                    out=str(out / f"eval_{preset}.json"), progress=cfg.progress))
            return {"path": r["path"], "success_rate": r["success_rate"], "videos": r["videos"]}

        results[f"eval_{preset}"] = _stage(out, f"eval_{preset}", do_eval, step, total)
        step += 1

    results["report"] = _stage(out, "report", lambda: write_report(out, cfg.task, p.presets, image_size), total,
                               total)
    return results
