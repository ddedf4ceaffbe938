"""The paper's Table III at CPU scale: per-stage success of ACT and its ablations, resumable.

    MUJOCO_GL=egl .venv/bin/python -m experiments.table3         # the whole grid, primary cells first
    MUJOCO_GL=egl .venv/bin/python -m experiments.table3 --jobs 2   # two cells at a time (2-core CPU)
    .venv/bin/python -m experiments.table3 --plan                   # every cell, what is done, the cost left
    .venv/bin/python -m experiments.table3 --report-only            # Table III and figures from the JSON files

Protocol:

- tasks and data: TransferCube and Insertion, 50 scripted demonstrations each (seeds 0-49 when
  all succeed), recorded at the recipe's resolution (``TASK_IMAGE_SIZE``);
- presets: the Table III rows, all with one recipe (``--scale``: ``cpu`` by default, or ``full``,
  ACT's published recipe at 480x640 from ImageNet weights) and nothing tuned per preset;
- cells, in this order: primary (``act``, ``fe_ema_act``, ``fewt``; seed 0 on both tasks, then
  seed 1), secondary (``ema_act``, ``ts_dwt_act``, ``ema_ts_dwt_act``; seed 0), and, for the
  ``cpu`` recipe, the resolution check (the primary rows on TransferCube at 240x320, where
  ResNet18's layer4 is 8x10 and FE-EMA's Haar branch sees 4x5 sub-bands instead of 2x3);
- evaluation: the final weights, 50 rollouts on development seeds 10000-10049 (``sim_tasks.seeds``;
  the same for every cell), the recipe's inference; per-stage counts with 95% Wilson intervals.

Each finished cell is written at once, atomically, as ``<results>/<study>/<task>_<H>x<W>_<preset>_
seed<n>.json`` (config, commit, steps, wall-clock, per-stage counts, each rollout's last stage by
seed, FE-EMA's alpha over training, and how each training process ran: ``bf16``,
``cpu_capability``, ``torch_threads``, ``jobs``, ``train_segments``), where ``<study>`` is the
recipe's digest (with the step, demonstration and rollout counts appended when they are
overridden, so a smoke run never mixes with the study). A rerun skips finished cells and resumes
an interrupted training run from its last checkpoint, so the study can be stopped and continued on
another machine as long as the JSON files are committed (``--commit`` commits each as it lands).
What the figures need from the trained weights (Grad-CAM and LayerCAM maps for Fig. 3, TS-DWT's
attention for Fig. 7) is kept beside each result as ``<cell>.analysis.npz`` (``save_analysis``), so
the maps of cells trained on different machines meet in one panel; the table and every figure
(under ``docs/figures/table3/``) are rebuilt from those files alone.

Cost: ``--plan`` prices the cells left from the finished cells of the same resolution on a CPU of
the same capability; docs/results.md ("Cost and hardware") has the measured costs. ``--jobs 2``
trains two cells at once with one thread each, which gives more cells per hour than one cell alone
on a 2-core CPU (docs/results.md). Two of the primary cells (TransferCube ``act`` and ``fewt``, seed 0) are
``experiments/cpu_recipe.py``'s runs: reused when they are on the machine (``--reuse-runs``), and
imported from its committed result JSON when their weights are not (``import_recipe_result``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from fewt_io.atomic import atomic_write, atomic_write_text
from fewt_io.worker_pool import die_with_parent
from fewt_policy import RECIPES, make_config
from fewt_policy.analysis.gradcam import cam_panel, gradcam_maps
from fewt_policy.analysis.plots import (
    alpha_history,
    plot_alpha,
    plot_success_distributions,
    plot_tsdwt_attention,
    tsdwt_attention,
)
from fewt_policy.checkpoint import CheckpointError, peek_checkpoint
from fewt_policy.dataset import EpisodeDataset, list_episodes, split_episodes
from fewt_policy.evaluate import EvalConfig, evaluate, wilson_interval
from fewt_policy.presets import PRIMARY, TABLE_III
from fewt_policy.stats import mcnemar_exact
from fewt_policy.train import TrainConfig, load_checkpoint, load_policy, train
from sim_tasks.recording import RecordConfig, record
from sim_tasks.seeds import DEV

from .common import ROOT, commit_result, git_commit, recipe_inference, table, write_json
from .paper import PAPER_STAGES, paper_stages

logger = logging.getLogger("table3")

TASKS = ("transfer_cube", "insertion")
# Who trained a cell, as its JSON records it (files written before the studies moved to
# experiments/ name benchmarks/...: the file name is what tells them apart).
TABLE3, CPU_RECIPE = "experiments/table3.py", "experiments/cpu_recipe.py"


def _by_table3(row: dict) -> bool:
    return Path(row.get("trained_by", "")).name == "table3.py"

SECONDARY = tuple(p for p in TABLE_III if p not in PRIMARY)
ROWS = TABLE_III  # Table III's order
TIERS = ("primary", "secondary", "resolution")
RESOLUTION_CHECK = (240, 320)
# What a training step at another resolution costs against one at 120x160: what --plan prices a resolution
# with no finished cell at (measured; the record is experiments/planning_costs.json).
STEP_COST = {tuple(int(v) for v in size.split("x")): float(ratio) for size, ratio in json.loads(
    (Path(__file__).with_name("planning_costs.json")).read_text())["step_cost_vs_120x160"].items()}
# The development range (sim_tasks.seeds): this study's cells informed the recipe's tuning.
EVAL_SEED = DEV.start
ANALYSIS = ".analysis.npz"  # a cell's Fig. 3 / Fig. 7 inputs (save_analysis), beside its result JSON
CAM_METHODS = ("gradcam", "layercam")
SHARD_PARENT = "TABLE3_RUNNER_PID"  # set for each --jobs shard: the runner it dies with (die_with_parent)
# At 120x160 (top camera, docs/figures/table3/first_frames_120x160.png) the cube is 4x4 px, the
# peg 12x1-2 px and the socket 12x4 px: both are as visible as the cube, so Insertion uses the
# recipe's resolution too. Its last stage needs the peg within the socket's 8 mm clearance, under
# a pixel (about 1 cm) here; the resolution check on TransferCube is what tests resolution.
TASK_IMAGE_SIZE = {"transfer_cube": None, "insertion": None}  # None: the cpu recipe's image_size
RESULT_NAME = re.compile(r"(?P<task>[a-z_]+)_(?P<h>\d+)x(?P<w>\d+)_(?P<preset>[a-z_]+)_seed(?P<seed>\d+)\.json")


@dataclass(frozen=True)
class Cell:
    """One (task, resolution, preset, training seed) of the grid."""

    task: str
    image_size: tuple[int, int]
    preset: str
    seed: int
    tier: str

    @property
    def name(self) -> str:
        return f"{self.task}_{self.image_size[0]}x{self.image_size[1]}_{self.preset}_seed{self.seed}"


# The recipe every cell trains (``--scale``; set once in ``main``): ``cpu`` from scratch on a CPU, or
# ``full``, ACT's published recipe at 480x640 from ImageNet weights, for a GPU.
SCALE = "cpu"


def recipe_size() -> tuple[int, int]:

    return tuple(make_config("act", SCALE).image_size)


def grid(tasks=TASKS, presets=ROWS, tiers=TIERS, seeds=(0, 1)) -> list[Cell]:
    """The study's cells in run order, filtered by task, preset, tier and seed."""
    base = recipe_size()
    size = {t: tuple(TASK_IMAGE_SIZE[t] or base) for t in TASKS}
    cells = [Cell(t, size[t], p, s, "primary") for s in (0, 1) for t in TASKS for p in PRIMARY]
    cells += [Cell(t, size[t], p, 0, "secondary") for t in TASKS for p in SECONDARY]
    if SCALE == "cpu":  # the check of the cpu recipe's small images; the full recipe is at the paper's size
        cells += [Cell("transfer_cube", RESOLUTION_CHECK, p, 0, "resolution") for p in PRIMARY]
    return [c for c in cells if c.task in tasks and c.preset in presets and c.tier in tiers and c.seed in seeds]


def study_id(steps: int | None, demos: int, episodes: int) -> str:
    """The recipe's digest, with any overridden count appended (a smoke run is its own study)."""

    digest = RECIPES[SCALE].digest()
    extra = {k: v for k, v in (("steps", steps), ("demos", demos if demos != 50 else None),
                               ("episodes", episodes if episodes != 50 else None)) if v is not None}
    if not extra:
        return digest
    return f"{digest}-" + hashlib.sha256(json.dumps(extra, sort_keys=True).encode()).hexdigest()[:6]


def ensure_data(cell: Cell, data_root: Path, demos: int, workers: int) -> Path:
    """The cell's demonstrations (recorded once per task and resolution)."""

    data = data_root / f"{cell.task}_{cell.image_size[0]}x{cell.image_size[1]}_{demos}"
    record(RecordConfig(task=cell.task, episodes=demos, out=str(data), image_size=cell.image_size, workers=workers,
                        seed=0))
    return data


def _alpha(run_dir: Path, every: int = 100) -> dict[str, list[list[float]]]:
    """FE-EMA's logged alpha per module, every ``every`` steps: ``{module: [[step, alpha], ...]}``."""

    out = {}
    for module, (steps, values) in alpha_history(run_dir).items():
        keep = [i for i, s in enumerate(steps) if s % every == 0 or i == len(steps) - 1]
        out[module] = [[int(steps[i]), round(float(values[i]), 5)] for i in keep]
    return out


def _is_recipe_run(cell: Cell, args) -> bool:
    """Whether ``experiments/cpu_recipe.py`` trains this cell (TransferCube, the recipe's resolution,
    steps and 50 demonstrations), and reusing its runs is allowed."""
    return (SCALE == "cpu" and args.reuse_runs is not None and args.steps is None and args.demos == 50
            and cell.task == "transfer_cube"
            and cell.image_size == recipe_size())


def reuse_recipe_run(cell: Cell, args, run_dir: Path) -> Path | None:
    """Copy the finished ``experiments/cpu_recipe.py`` run of this cell into ``run_dir``, if there is one.

    That script trains the same recipe with the same seed on the same 50 TransferCube demonstrations
    (seeds 0-49 at the recipe's resolution), so its final weights are this cell's; the cell still
    runs its own rollouts. Kept checkpoints along the way are not copied. Returns the source run.
    """

    if not _is_recipe_run(cell, args) or (run_dir / "last.safetensors").exists():
        return None
    source = Path(args.reuse_runs) / f"{cell.preset}_seed{cell.seed}"
    last = source / "last.safetensors"
    if not last.exists() or load_checkpoint(last)["step"] != RECIPES[SCALE].steps:
        return None
    run_dir.mkdir(parents=True, exist_ok=True)
    for f in source.iterdir():
        if f.is_file() and not f.name.startswith(("step_", ".")):
            shutil.copy2(f, run_dir / f.name)
    logger.info("%s: the recipe's run %s finished it; copied, not trained again", cell.name, source)
    return source


def import_recipe_result(cell: Cell, args, study: str) -> dict | None:
    """This cell's result from ``experiments/cpu_recipe.py``'s committed JSON, when its weights are gone.

    That script trains the same recipe (its results folder is named by the same digest, ``study``)
    with the same seed on the same 50 TransferCube demonstrations, and rolls out its final weights
    on the same 50 held-out seeds with the recipe's inference, so its per-stage counts are this
    cell's. Only FE-EMA's alpha is missing (that script does not keep it). ``None`` where the cell
    is not such a run, or the file does not match (another step count, rollout count, seeds or
    inference).
    """

    if not _is_recipe_run(cell, args):
        return None
    steps = RECIPES[SCALE].steps
    source = Path(args.recipe_results) / study / f"{cell.preset}_seed{cell.seed}_step{steps:06d}.json"
    if not source.exists():
        return None
    r = json.loads(source.read_text())
    expected = {"task": cell.task, "step": steps, "episodes": args.episodes,
                "eval_seeds": [EVAL_SEED, EVAL_SEED + args.episodes - 1],
                "inference": recipe_inference(cell.preset, SCALE)}
    if any(r.get(k) != v for k, v in expected.items()):
        logger.warning("%s: %s does not match this cell (%s), not imported", cell.name, source,
                       {k: r.get(k) for k in expected})
        return None
    n = r["episodes"]
    return {
        **asdict(cell), "study": study, "step": steps, "train_seconds": r.get("train_seconds"),
        "train_episodes": None, "demos": args.demos, "episodes": n, "eval_seeds": r["eval_seeds"],
        "stage_names": list(r["stage_success_rates"]),
        "stage_counts": {k: round(v * n) for k, v in r["stage_success_rates"].items()},
        "successes": r["successes"], "success_rate": r["success_rate"], "success_ci95": r["success_ci95"],
        "eval_seconds": r.get("eval_seconds"), "inference": r["inference"], "alpha": {},
        "policy_config": r["policy_config"], "commit": r["commit"], "trained_by": CPU_RECIPE,
        "imported_from": os.path.relpath(source, ROOT) if source.resolve().is_relative_to(ROOT) else str(source),
    }


def import_if_gone(cell: Cell, args, study: str, out: Path) -> bool:
    """Write the cell from ``experiments/cpu_recipe.py``'s results when no weights of it are on this
    machine (its run would be trained again otherwise); True if it was written."""
    weights = [Path(args.runs) / study / cell.name / "last.safetensors"]
    if args.reuse_runs is not None:
        weights.append(Path(args.reuse_runs) / f"{cell.preset}_seed{cell.seed}" / "last.safetensors")
    if any(w.exists() for w in weights):
        return False
    result = import_recipe_result(cell, args, study)
    if result is None:
        return False
    write_json(out, result)
    logger.info("%s: imported from %s (trained and rolled out by experiments/cpu_recipe.py)", cell.name,
                result["imported_from"])
    if getattr(args, "commit", False):  # callers that build their own Namespace may leave it out
        commit_result([out], result_message(result), Path(args.runs) / ".commit.lock")
    return True


def run_cell(cell: Cell, args, study: str, out: Path) -> dict:
    """Record (if needed), train (or resume), evaluate the final weights; write and return the result."""

    data = ensure_data(cell, Path(args.data_root), args.demos, args.workers)
    overrides = {} if cell.image_size == recipe_size() else {"image_size": cell.image_size}
    run_dir = Path(args.runs) / study / cell.name
    reused = reuse_recipe_run(cell, args, run_dir)
    t0 = time.perf_counter()
    # A SIGTERM saves the step reached; a SIGKILL (a machine taken away) loses the steps since the last
    # checkpoint, 250 steps at most: a few minutes of a CPU run, for a checkpoint write that takes about a second.
    summary = train(TrainConfig(data=str(data), preset=cell.preset, scale=SCALE, steps=args.steps, out=str(run_dir),
                                seed=cell.seed, val_every=1000, save_every=250, resume=True, overrides=overrides,
                                backbone_weights=args.backbone_weights, device=args.device, progress=args.progress))
    logger.info("%s: trained in %.0f s this call", cell.name, time.perf_counter() - t0)
    ckpt_path = run_dir / "last.safetensors"
    ckpt = load_checkpoint(ckpt_path)
    inference = recipe_inference(cell.preset, SCALE, **overrides)
    train_threads = torch.get_num_threads()  # the count training ran with (evaluate gives it back)
    r = evaluate(EvalConfig(ckpt=str(ckpt_path), task=cell.task, episodes=args.episodes, seed=EVAL_SEED,
                            workers=args.workers, **inference,
                            out=str(run_dir / f"eval_{study}.json"), progress=args.progress))
    n = r["episodes"]
    result = {
        **asdict(cell), "study": study, "step": int(ckpt["step"]), "train_seconds": ckpt.get("train_seconds"),
        "train_episodes": summary.get("train_episodes"), "demos": args.demos,
        "episodes": n, "eval_seeds": [r["seeds"][0], r["seeds"][-1]],
        "stage_names": r["stage_names"],
        "stage_counts": {k: round(v * n) for k, v in r["stage_success_rates"].items()},
        "successes": round(r["success_rate"] * n), "success_rate": r["success_rate"],
        "success_ci95": r["success_ci95"], "eval_seconds": r["seconds"],
        "episode_stages": episode_stages(r["per_episode"], r["seeds"]),  # per rollout seed: paired comparisons
        "inference": inference,
        # the recipe's bf16 autocast holds only where the CPU has it natively (fewt_policy.train.native_bf16)
        "bf16": ckpt["train_config"].get("bf16"), "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch_threads": train_threads,  # 1: trained beside another cell (--jobs 2)
        "jobs": int(args.shard.split("/")[1]) if args.shard else 1,  # cells trained at once (cell_jobs)
        "train_segments": ckpt.get("train_segments"),  # each training process: its steps, threads, CPU (trained_on)
        "alpha": _alpha(run_dir), "policy_config": ckpt["config"], "commit": git_commit(),
        "trained_by": CPU_RECIPE if reused else TABLE3,
    }
    write_json(out, result)
    try:  # the result stands without it; fill_analyses retries while the weights are there
        save_analysis(run_dir, analysis_file(out.parent, cell))
    except Exception:
        logger.exception("%s: its Grad-CAM / TS-DWT analysis failed; the report retries it", cell.name)
    if args.commit:
        commit_result([out, analysis_file(out.parent, cell)], result_message(result), Path(args.runs) / ".commit.lock")
    return result


def result_message(r: dict) -> str:
    """A commit message that says what a cell result is: its counts, steps, minutes and where it trained."""
    stages = " / ".join(f"{k} {v}" for k, v in r["stage_counts"].items())
    minutes = f"trained {r['train_seconds'] / 60:.0f} min" if r.get("train_seconds") else "training time not recorded"
    return (f"table3 result: {r['task']} {'x'.join(map(str, r['image_size']))} {r['preset']} seed {r['seed']}: "
            f"{r['successes']}/{r['episodes']} ({stages}), {r['step']} steps, {minutes}, {trained_on(r)}, "
            f"by {r['trained_by']}")


def load_results(results: Path) -> list[dict]:
    """Every cell result of a study folder (other JSON files there are ignored)."""
    return [json.loads(p.read_text()) for p in sorted(results.glob("*.json")) if RESULT_NAME.fullmatch(p.name)]


def _pct(k: int, n: int) -> str:

    lo, hi = wilson_interval(k, n)
    return f"{100 * k / n:.0f} ({100 * lo:.0f}-{100 * hi:.0f})"


def table3(rows: list[dict], image_sizes: dict[str, tuple[int, int]]) -> str:
    """Table III's layout: per preset, each task's three stages in %, pooled over training seeds,
    with 95% Wilson intervals, and the paper's number after a slash."""
    header = ["preset"] + [f"{t} {s}" for t in TASKS for s in PAPER_STAGES[t]] + ["seeds"]
    out = []
    for preset in ROWS:
        cells, seeds = [], set()
        for task in TASKS:
            sel = [r for r in rows if r["preset"] == preset and r["task"] == task
                   and tuple(r["image_size"]) == tuple(image_sizes[task])]
            seeds |= {(task, r["seed"]) for r in sel}
            cells += _stages_vs_paper(sel, preset, task)
        if seeds:
            per_task = {t: sum(1 for tt, _ in seeds if tt == t) for t in TASKS}
            out.append([f"`{preset}`"] + cells + [" / ".join(str(per_task[t]) for t in TASKS)])
    return table(header, out)


def _stages_vs_paper(sel: list[dict], preset: str, task: str) -> list[str]:
    """``task``'s three Table III stages of the cells ``sel`` pooled: % with a 95% Wilson interval (``-``
    where ``sel`` is empty), then the paper's % for ``preset`` after a slash."""
    n = sum(r["episodes"] for r in sel)
    return [f"{_pct(sum(r['stage_counts'][stage] for r in sel), n) if n else '-'} / {paper}"
            for stage, paper in paper_stages(preset, task).items()]


def resolution_table(rows: list[dict], image_sizes: dict[str, tuple[int, int]]) -> str:
    """The resolution check beside the same rows at the recipe's resolution: per task it ran on, a table of
    its presets at both image sizes, over the training seeds it ran (so both sizes pool the same seeds),
    each stage in % with a 95% Wilson interval and the paper's number after a slash. Empty before the
    check has a finished cell."""
    out = []
    for task in TASKS:
        check = [r for r in rows if r["tier"] == "resolution" and r["task"] == task]
        if not check:
            continue
        seeds = sorted({r["seed"] for r in check})
        lines = []
        for preset in PRIMARY:
            for size in (tuple(image_sizes[task]), RESOLUTION_CHECK):
                sel = [r for r in rows if (r["task"], r["preset"]) == (task, preset) and r["seed"] in seeds
                       and tuple(r["image_size"]) == size]  # a primary row's cells: primary or resolution tier
                if sel:
                    lines.append([f"`{preset}`", "x".join(map(str, size)), ", ".join(map(str, seeds)),
                                  *_stages_vs_paper(sel, preset, task)])
        out.append(f"{task}:\n\n" + table(["preset", "image", "seeds", *PAPER_STAGES[task]], lines))
    return "\n\n".join(out)


def layer4(size: Sequence[int]) -> str:
    """ResNet18's layer4 output size at input ``size`` (``"8x10"`` at 240x320): each of its five stride-2
    stages (stem convolution, max-pool, layer2-4) rounds up."""
    return "x".join(str(-(-int(n) // 32)) for n in size)


def trained_on(row: dict) -> str:
    """Where and how a cell trained, from what its result records: CPU capability, precision, and how
    many cells trained at once (``?`` for what a result does not say). A cell whose training processes
    differed in these (``train_segments``: resumed on another machine, or with ``--jobs`` changed) says
    each in turn, with the step it reached: ``AVX2 fp32, 2 at once to step 957; AVX2 fp32, alone``."""
    where = _how(row)
    parts = _segment_parts(row.get("train_segments") or [])
    if len(parts) > 1:
        where = "; ".join(f"{how} to step {to}" for how, to in parts[:-1]) + f"; {parts[-1][0]}"
    return where if _by_table3(row) else f"{where} ({Path(row['trained_by']).name})"


def _how(row: dict) -> str:
    """``AVX2 fp32, alone``: the CPU capability, precision and cells at once that ``row`` records
    (``?`` for each it does not; ``not recorded`` when it records none)."""
    at_once = "?"
    if "jobs" in row or "torch_threads" in row:
        at_once = "alone" if cell_jobs(row) == 1 else f"{cell_jobs(row)} at once"
    how = f"{row.get('cpu_capability') or '?'} {({True: 'bf16', False: 'fp32'}.get(row.get('bf16'), '?'))}, {at_once}"
    return "not recorded" if how == "? ?, ?" else how


def _segment_parts(segments: list[dict]) -> list[tuple[str, int]]:
    """The training processes of a cell (fewt_policy.train's ``train_segments``), consecutive ones trained
    alike merged: (how, the step reached). One thread means a ``--jobs`` shard, as in :func:`cell_jobs`."""
    parts: list[tuple[str, int]] = []
    for seg in segments:
        how = _how(seg)
        if parts and parts[-1][0] == how:
            parts[-1] = (how, int(seg["to_step"]))
        else:
            parts.append((how, int(seg["to_step"])))
    return parts


def per_cell_table(rows: list[dict]) -> str:
    """One line per finished cell, with its wall-clock minutes (training, rollouts) and where it trained."""
    out = []
    for r in sorted(rows, key=lambda r: (r["tier"], r["task"], r["image_size"], ROWS.index(r["preset"]), r["seed"])):
        counts = " / ".join(str(r["stage_counts"][s]) for s in r["stage_names"])
        minutes = [f"{r[k] / 60:.0f}" if r.get(k) else "?" for k in ("train_seconds", "eval_seconds")]
        out.append([r["tier"], r["task"], "x".join(map(str, r["image_size"])), f"`{r['preset']}`", str(r["seed"]),
                    str(r["step"]), *minutes, trained_on(r), f"{r['successes']}/{r['episodes']}",
                    _pct(r["successes"], r["episodes"]), counts])
    return table(["tier", "task", "image", "preset", "seed", "steps", "train min", "rollout min", "trained on",
                  "successes", "success % (95% CI)", "per-stage counts"], out)


def paired_table(rows: list[dict]) -> str:
    """Rows trained with the same seed on the same task and resolution, compared rollout by rollout on
    their shared rollout seeds (``episode_stages``): final-stage successes of each alone, of both, and
    the exact McNemar p-value. Empty when no two such cells record their rollouts."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        if r.get("episode_stages") is not None:
            groups.setdefault((r["task"], tuple(r["image_size"]), r["seed"], tuple(r["eval_seeds"])), []).append(r)
    out = []
    for (task, size, seed, _), group in sorted(groups.items()):
        group = sorted(group, key=lambda r: ROWS.index(r["preset"]))
        for i, a in enumerate(group):
            for b in group[i + 1:]:
                last = len(a["stage_names"])
                sa, sb = ([s == last for s in r["episode_stages"]] for r in (a, b))
                p, only_a, only_b = mcnemar_exact(sa, sb)
                out.append([task, "x".join(map(str, size)), str(seed), f"`{a['preset']}` vs `{b['preset']}`",
                            str(len(sa)), str(sum(x and y for x, y in zip(sa, sb))), str(only_a), str(only_b),
                            f"{p:.3g}"])
    if not out:
        return ""
    return table(["task", "image", "seed", "A vs B", "rollouts", "both succeed", "A only", "B only",
                  "McNemar p (exact)"], out)


def _cell(row: dict) -> Cell:
    return Cell(row["task"], tuple(row["image_size"]), row["preset"], row["seed"], row["tier"])


def figures(rows: list[dict], study: str, runs: Path, results: Path, fig_dir: Path) -> list[Path]:
    """Fig. 6 and Fig. 8 from the JSON files; Fig. 3 and Fig. 7 from the primary cells' kept analyses (made first
    for the primary and resolution cells that have none and whose weights are still there), Fig. 3 of the
    secondary rows (``<method>_<task>_secondary_<study>.png``) from theirs, and the resolution check's
    Fig. 3, 6 and 7 (``_resolution_figures``)."""

    made = []
    primary = [r for r in rows if r["tier"] == "primary"]
    if hist := _alpha_histories(primary):
        made.append(plot_alpha(hist, fig_dir / f"alpha_{study}.png"))
    for task in TASKS:
        groups = {p: [results / f"{_cell(r).name}.json" for r in primary if r["task"] == task and r["preset"] == p]
                  for p in PRIMARY}
        groups = {p: g for p, g in groups.items() if g}
        if groups:
            made.append(plot_success_distributions(groups, fig_dir / f"success_{task}_{study}.png",
                                                   over=f"training seeds, {task}"))
    fill_analyses([r for r in rows if r["tier"] in ("primary", "resolution")], runs, results)
    for task in TASKS:
        made += _analysis_figures(task, primary, results, study, fig_dir)
    made += _secondary_figures(rows, results, study, fig_dir)
    made += _resolution_figures(rows, results, study, fig_dir)
    return made


def _alpha_histories(rows: list[dict], sized: bool = False) -> dict[str, dict]:
    """Fig. 6's input from the results' logged alpha: ``{label: {module: (steps, alpha)}}`` for the rows that
    have it (the FE-EMA rows, ``fe_ema_act`` and ``fewt``); ``sized`` puts the image size in each label."""

    return {f"{r['preset']} {r['task']}" + (f" {'x'.join(map(str, r['image_size']))}" if sized else "")
            + f" seed {r['seed']}":
            {m: (np.array([s for s, _ in v]), np.array([a for _, a in v])) for m, v in r["alpha"].items()}
            for r in rows if r.get("alpha")}


def _resolution_figures(rows: list[dict], results: Path, study: str, fig_dir: Path) -> list[Path]:
    """The resolution check's figures, per task it ran on (``<task>_<H>x<W>`` in each name): Fig. 3 of its rows
    kept for its lowest training seed, Fig. 7 of its FEWT there, and, once one of its FE-EMA rows has landed,
    Fig. 6 of them beside the same task's primary FE-EMA rows at the recipe's resolution, so alpha is seen at
    both layer4 sizes."""

    made = []
    check = [r for r in rows if r["tier"] == "resolution"]
    for task in TASKS:
        mine = [r for r in check if r["task"] == task]
        if not mine:
            continue
        size = "x".join(map(str, mine[0]["image_size"]))
        seed = min(r["seed"] for r in mine)
        kept = _one_frame(task, seed, _kept(results, mine, task, seed, PRIMARY, tier="resolution"))
        if kept:
            made += _cam_panels(f"{task} {size}", seed, kept, fig_dir, f"{task}_{size}_{study}")
        if "tsdwt_weights" in kept.get("fewt", {}):
            made.append(_tsdwt_figure(kept["fewt"], fig_dir / f"tsdwt_{task}_{size}_{study}.png"))
        if not any(r.get("alpha") for r in mine):
            continue  # no FE-EMA row at this size yet: the plot would hold only the recipe's resolution
        same_task = [r for r in rows if r["task"] == task and r["tier"] == "primary"] + mine
        made.append(plot_alpha(_alpha_histories(same_task, sized=True), fig_dir / f"alpha_{task}_{size}_{study}.png"))
    return made


def _tsdwt_figure(analysis: dict, out: Path) -> Path:
    """Fig. 7 from one kept FEWT analysis."""

    return plot_tsdwt_attention({k: analysis[f"tsdwt_{k}"].astype(np.float32) for k in ("weights", "before", "after")},
                                out)


def analysis_file(results: Path, cell: Cell) -> Path:
    """Where a cell's Fig. 3 / Fig. 7 inputs are kept: beside its result JSON."""
    return results / f"{cell.name}{ANALYSIS}"


def save_analysis(run_dir: Path, out: Path) -> Path:
    """Fig. 3's and Fig. 7's inputs from a trained cell, kept beside its result so they outlive its weights.

    The frame is the first of the first validation episode (of the first episode when none is held
    out); the split depends only on the training seed, so every preset of a task, resolution and seed
    sees the same frame. Written atomically as an ``.npz`` of ``episode`` (its file name), ``frame``
    ``(H, W, 3)`` uint8, ``gradcam`` and ``layercam`` ``(H, W)`` of the first action over backbone
    layer4, and, where the policy has TS-DWT, ``tsdwt_weights``, ``tsdwt_before``, ``tsdwt_after``
    ``(L, C)`` (``tsdwt_attention``); maps and tokens in float16, tens of kB compressed.
    """

    policy = load_policy(run_dir / "last.safetensors")
    train_cfg = json.loads((run_dir / "config.json").read_text())["train"]
    train_eps, val_eps = split_episodes(list_episodes(train_cfg["data"]), train_cfg["val_fraction"], train_cfg["seed"])
    episode = (val_eps or train_eps)[0]
    sample = EpisodeDataset([episode], policy.config)[(0, 0)]
    obs = {"qpos": sample["qpos"][None], "images": sample["images"][None]}
    frame = (obs["images"][0, 0].permute(1, 2, 0) * 255).round().byte().numpy()
    arrays = {"episode": np.array(Path(episode).name), "frame": frame}
    for method in CAM_METHODS:
        arrays[method] = gradcam_maps(policy, obs, method=method).astype(np.float16)
    if policy.model.ts_dwt:
        arrays.update({f"tsdwt_{k}": v.astype(np.float16) for k, v in tsdwt_attention(policy, obs).items()})

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:  # a file object: np.savez would append ".npz" to a path
            np.savez_compressed(f, **arrays)

    return atomic_write(out, write)


def episode_stages(per_episode: list[dict], seeds: Sequence[int]) -> list[int]:
    """The last stage each rollout reached (0: none, ``len(stage_names)``: success), in the order of
    ``seeds``: every row is rolled out on the same seeds, so two rows can be compared rollout by rollout."""
    by_seed = {int(e["seed"]): int(e["max_stage"]) for e in per_episode}
    return [by_seed[int(s)] for s in seeds]


def fill_episode_stages(rows: list[dict], runs: Path, results: Path) -> list[Path]:
    """Give ``episode_stages`` to finished cells written without it whose evaluation file
    (``eval_<study>.json`` in the run folder) is still in ``runs``; a file whose seeds or stage counts
    are not the result's is left alone, with a warning. Returns the result files rewritten."""
    made = []
    for r in rows:
        cell = _cell(r)
        path = runs / r["study"] / cell.name / f"eval_{r['study']}.json"
        if "episode_stages" in r or not path.is_file():
            continue
        ev = json.loads(path.read_text())
        seeds = list(range(r["eval_seeds"][0], r["eval_seeds"][1] + 1))
        stages = episode_stages(ev["per_episode"], seeds) if ev.get("seeds") == seeds else None
        counts = stages and {k: sum(s > i for s in stages) for i, k in enumerate(r["stage_names"])}
        if counts != r["stage_counts"] or len(seeds) != r["episodes"]:
            logger.warning("%s: %s does not match the result (seeds %s, stage counts %s); left without "
                           "episode_stages", cell.name, path, ev.get("seeds", "?"), counts)
            continue
        r["episode_stages"] = stages
        write_json(results / f"{cell.name}.json", r)
        made.append(results / f"{cell.name}.json")
    return made


def fill_analyses(rows: list[dict], runs: Path, results: Path) -> list[Path]:
    """:func:`save_analysis` for every finished cell that has none yet and whose weights are in ``runs``."""
    made = []
    for r in rows:
        cell = _cell(r)
        run_dir = runs / r["study"] / cell.name
        if not analysis_file(results, cell).exists() and (run_dir / "last.safetensors").exists():
            made.append(save_analysis(run_dir, analysis_file(results, cell)))
    return made


def _analysis_figures(task: str, rows: list[dict], results: Path, study: str, fig_dir: Path) -> list[Path]:
    """Fig. 3 (Grad-CAM and LayerCAM on one frame) and Fig. 7 (TS-DWT's attention) from the kept
    analyses of ``task``'s primary cells.

    Fig. 3 shows every primary row kept for one training seed (they share the frame): the lowest
    seed with both ACT and FEWT, else the lowest with FEWT and another row (a cell whose analysis
    was never kept, such as one trained before ``save_analysis`` existed, is left out, not stood in
    for). Fig. 7 is the lowest seed's FEWT.
    """
    seeds = sorted({r["seed"] for r in rows if r["task"] == task and r["tier"] == "primary"})
    kept = {s: _one_frame(task, s, a) for s in seeds if (a := _kept(results, rows, task, s, PRIMARY))}
    made = []
    shown = ([s for s, a in sorted(kept.items()) if {"act", "fewt"} <= set(a)]
             or [s for s, a in sorted(kept.items()) if "fewt" in a and len(a) > 1])
    if shown:
        made += _cam_panels(task, shown[0], kept[shown[0]], fig_dir, f"{task}_{study}")
    fewt = [a["fewt"] for _, a in sorted(kept.items()) if "tsdwt_weights" in a.get("fewt", {})]
    if fewt:
        made.append(_tsdwt_figure(fewt[0], fig_dir / f"tsdwt_{task}_{study}.png"))
    return made


def _kept(results: Path, rows: list[dict], task: str, seed: int, presets: Sequence[str],
          tier: str | None = None) -> dict[str, dict]:
    """The kept analyses of ``task``'s cells of one training ``seed``, preset -> arrays, in ``presets``' order;
    presets with no kept analysis are left out. The cells are those of ``tier`` (the resolution check), or
    by default each preset's tier at the recipe's resolution (primary or secondary)."""

    kept = {}
    for preset in presets:
        want = tier or ("secondary" if preset in SECONDARY else "primary")
        r = next((r for r in rows if (r["task"], r["seed"], r["preset"], r["tier"]) == (task, seed, preset, want)),
                 None)
        if r is not None and analysis_file(results, _cell(r)).exists():
            with np.load(analysis_file(results, _cell(r))) as z:
                kept[preset] = {k: z[k] for k in z.files}
    return kept


def _secondary_figures(rows: list[dict], results: Path, study: str, fig_dir: Path) -> list[Path]:
    """Fig. 3 for the ablation rows: Grad-CAM and LayerCAM of every Table III row kept for the lowest training
    seed that has a secondary cell, per task (``<method>_<task>_secondary_<study>.png``), so the secondary
    cells' maps sit beside each other and beside the primary rows of the same seed where those were kept."""
    made = []
    for task in TASKS:
        seeds = sorted({r["seed"] for r in rows if r["task"] == task and r["tier"] == "secondary"})
        kept = _kept(results, rows, task, seeds[0], ROWS) if seeds else {}
        if not any(p in SECONDARY for p in kept):
            continue
        made += _cam_panels(task, seeds[0], _one_frame(task, seeds[0], kept), fig_dir, f"{task}_secondary_{study}")
    return made


def _one_frame(task: str, seed: int, kept: dict[str, dict]) -> dict[str, dict]:
    """``kept`` (preset -> analysis arrays of one training seed), checked to show one frame."""

    frames = [v["frame"] for v in kept.values()]
    if not all(np.array_equal(f, frames[0]) for f in frames):
        raise ValueError(f"{task}: the kept analyses of training seed {seed} show different frames "
                         f"({', '.join(str(v['episode']) for v in kept.values())}); expected one")
    return kept


def _cam_panels(task: str, seed: int, kept: dict[str, dict], fig_dir: Path, stem: str) -> list[Path]:
    """One Grad-CAM and one LayerCAM panel (``<method>_<stem>.png``) of the rows in ``kept``, in its order;
    ``task`` names the task (and resolution, where it is not the recipe's) in the title."""

    first = next(iter(kept.values()))
    return [cam_panel(first["frame"], [(p.upper(), v[method].astype(np.float32)) for p, v in kept.items()],
                      fig_dir / f"{method}_{stem}.png", method=method,
                      title=f"{method} of the first action, {task}, {first['episode']} frame 0, training seed {seed}")
            for method in CAM_METHODS]


def _checkpoint_step(run_dir: Path) -> int | None:
    """The step of a cell's resumable checkpoint, or None when it has none (read from the header only)."""

    try:
        return int(peek_checkpoint(run_dir / "last.safetensors")["step"])
    except (CheckpointError, KeyError):
        return None


def cell_jobs(row: dict) -> int:
    """How many cells trained at once beside ``row``'s (``--jobs``). Results written before the runner
    recorded ``jobs`` say it by their training thread count: one thread means a ``--jobs`` shard."""
    if "jobs" in row:
        return int(row["jobs"])
    return 2 if row.get("torch_threads") == 1 else 1


def plan(cells: list[Cell], todo: list[Cell], rows: list[dict], runs: Path, steps: int, jobs: int = 1) -> str:
    """Every cell, what is done or how far its training got, and the time left with ``jobs`` cells at once,
    estimated from the finished cells of the same resolution on a CPU like this one (its
    ``cpu_capability``; any CPU when none) that trained the same number of cells at once (``cell_jobs``;
    any when none did, and the last line says so).

    A cell's price is its own wall-clock (training and rollouts); the time left is their sum over
    ``jobs``. A cell at a resolution with no finished cell is priced from the recipe's resolution times
    ``STEP_COST`` (training) and the pixel ratio (rollouts). Recording data is not counted."""

    jobs = max(1, min(jobs, len(todo)))  # the runner trains a lone cell alone
    cap = torch.backends.cpu.get_cpu_capability()
    timed = [r for r in rows if r.get("train_seconds") and r.get("eval_seconds")
             and _by_table3(r)]
    here = [r for r in timed if r.get("cpu_capability") == cap] or timed
    like = [r for r in here if cell_jobs(r) == jobs]
    here = like or here
    base = recipe_size()

    def pace(size: tuple[int, int]) -> tuple[float, float] | None:
        """(training seconds per step, rollout seconds per cell) at ``size``."""
        same = [r for r in here if tuple(r["image_size"]) == size]
        if same:
            return (statistics.median(r["train_seconds"] / r["step"] for r in same),
                    statistics.median(r["eval_seconds"] for r in same))
        ref = pace(base) if size != base else None
        if ref is None:
            return None
        pixels = size[0] * size[1] / (base[0] * base[1])
        return ref[0] * STEP_COST.get(size, pixels), ref[1] * pixels

    lines, left, unpriced = [], 0.0, 0
    for c in cells:
        if c not in todo:
            lines.append(f"done  {c.tier:10s} {c.name}")
            continue
        at = _checkpoint_step(runs / c.name) or 0
        p = pace(c.image_size)
        if p is None:
            unpriced += 1
            cost = ""
        else:
            seconds = max(steps - at, 0) * p[0] + p[1]
            left += seconds
            cost = f", about {seconds / 60:.0f} min left"
        where = f" (trained to step {at} of {steps})" if at else ""
        lines.append(f"todo  {c.tier:10s} {c.name}{where}{cost}")
    same_cpu = any(r.get("cpu_capability") == cap for r in here)
    basis = f"{len(here)} finished cell(s) this runner trained on " + (
        f"CPUs of capability {cap}, like this one" if same_cpu else f"other CPUs (this one: {cap})")
    basis += f", {jobs} at a time" if like else " (none of them trained " + (
        "alone" if jobs == 1 else f"{jobs} at a time") + ")"
    at_once = "one cell at a time" if jobs == 1 else f"{jobs} cells at a time (--jobs {jobs})"
    lines.append(f"time left, {at_once}: about {left / jobs / 3600:.1f} h, from {basis}" if here else
                 "time left: no finished cell of this runner to estimate it from")
    if unpriced and here:
        lines.append(f"({unpriced} cell(s) at a resolution with nothing to estimate from are not counted)")
    return "\n".join(lines)


def run_shards(todo: list[Cell], args, argv: list[str], log_dir: Path) -> None:
    """Run ``todo`` in ``args.jobs`` processes of one torch thread each (cells dealt out in turn).

    The demonstrations are recorded first, so no two processes record the same task. Two one-thread
    trainings side by side give more cells per hour than one two-thread training on a 2-core CPU
    (docs/results.md, "Cost and hardware").
    Each shard logs to ``log_dir/shard<i>.log``. The shards end with this process: when it is stopped
    (Ctrl-C, SIGTERM) it terminates them, and each one is also asked to get SIGTERM when its parent
    dies (Linux's ``PR_SET_PDEATHSIG``, for a SIGKILL), so no orphan goes on training a cell that a
    rerun then trains a second time into the same folder. Checkpoints are written atomically, so a
    shard stopped at any moment resumes.
    """

    for key in dict.fromkeys((c.task, c.image_size) for c in todo):
        ensure_data(next(c for c in todo if (c.task, c.image_size) == key), Path(args.data_root), args.demos,
                    args.workers)
    log_dir.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", SHARD_PARENT: str(os.getpid())}
    procs = []

    def stop(signum, frame):
        raise SystemExit(f"table3: stopped by signal {signum}; the shards are stopped too, rerun to resume")

    previous = signal.signal(signal.SIGTERM, stop) if threading.current_thread() is threading.main_thread() else None
    try:
        for i in range(min(args.jobs, len(todo))):
            log = log_dir / f"shard{i}.log"
            cmd = [sys.executable, "-m", "experiments.table3", *argv, "--jobs", "1", "--workers", "1",
                   "--no-progress", "--shard", f"{i}/{min(args.jobs, len(todo))}"]
            with open(log, "w") as f:
                procs.append((subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=f, stderr=subprocess.STDOUT), log))
            logger.info("shard %d: %s", i, log)
        failed = [str(log) for proc, log in procs if proc.wait() != 0]
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        for proc, _ in procs:
            if proc.poll() is None:
                proc.terminate()
        for proc, _ in procs:
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    if failed:
        raise SystemExit(f"table3: {len(failed)} shard(s) failed; see {', '.join(failed)}")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", default="cpu", choices=["cpu", "full"],
                    help="the recipe: cpu (from scratch, 120x160, a CPU) or full (ACT's published recipe at 480x640 "
                         "from ImageNet weights, a GPU); each is its own study")
    ap.add_argument("--backbone-weights", default=None, metavar="FILE",
                    help="full: a local ImageNet ResNet18 weight file in timm's layout (without internet)")
    ap.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    ap.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    ap.add_argument("--presets", nargs="+", default=list(ROWS), choices=ROWS)
    ap.add_argument("--tiers", nargs="+", default=list(TIERS), choices=TIERS)
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    ap.add_argument("--steps", type=int, default=None, help="override the recipe's steps (a smoke run)")
    ap.add_argument("--demos", type=int, default=50)
    ap.add_argument("--episodes", type=int, default=50, help="rollouts per cell")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--data-root", default="data/table3")
    ap.add_argument("--runs", default="runs/table3")
    ap.add_argument("--results", default="docs/results/table3")
    ap.add_argument("--figures", default="docs/figures/table3")
    ap.add_argument("--reuse-runs", default=None,
                    help="experiments/cpu_recipe.py's runs of this recipe (default: runs/cpu_recipe/<recipe>; "
                         "'none' trains every cell here)")
    ap.add_argument("--recipe-results", default="docs/results/cpu_recipe",
                    help="experiments/cpu_recipe.py's results: a cell it ran whose weights are gone is imported "
                         "from there (disabled with --reuse-runs none)")
    ap.add_argument("--jobs", type=int, default=1,
                    help="cells run at once, each shard in its own process with one torch thread and one "
                         "rollout worker (2 on the 2-core CPU; docs/results.md gives the cells per hour)")
    ap.add_argument("--shard", default=None, help=argparse.SUPPRESS)  # "i/n": the cells --jobs gives one process
    ap.add_argument("--commit", action="store_true",
                    help="git-commit each result (JSON and analysis) as it lands, so it survives the machine")
    ap.add_argument("--plan", action="store_true", help="list the cells and what is done; run nothing")
    ap.add_argument("--report-only", action="store_true", help="only rebuild the tables and figures")
    ap.add_argument("--no-progress", dest="progress", action="store_false")
    args = ap.parse_args(argv)
    if args.jobs < 1:
        ap.error(f"--jobs must be >= 1; got {args.jobs}")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    os.environ.setdefault("MUJOCO_GL", "egl")
    global SCALE
    SCALE = args.scale
    study = study_id(args.steps, args.demos, args.episodes)
    if args.reuse_runs is None:
        args.reuse_runs = str(Path("runs/cpu_recipe") / RECIPES["cpu"].digest(training_only=True))
    elif args.reuse_runs == "none":
        args.reuse_runs = None
    results = Path(args.results) / study
    cells = grid(args.tasks, args.presets, args.tiers, args.seeds)
    todo = [c for c in cells if not (results / f"{c.name}.json").exists()]
    logger.info("study %s: %d cells, %d done, %d to run", study, len(cells), len(cells) - len(todo), len(todo))
    if args.plan:
        print(plan(cells, todo, load_results(results), Path(args.runs) / study, args.steps or RECIPES[SCALE].steps,
                   jobs=args.jobs))
        return
    if not args.report_only and args.shard is None:
        todo = [c for c in todo if not import_if_gone(c, args, study, results / f"{c.name}.json")]
    if args.shard is not None:
        if SHARD_PARENT in os.environ:

            die_with_parent(int(os.environ[SHARD_PARENT]))
        index, count = map(int, args.shard.split("/"))
        todo = todo[index::count]
    if not args.report_only and args.jobs > 1 and len(todo) > 1:
        run_shards(todo, args, sys.argv[1:] if argv is None else list(argv), Path(args.runs) / study)
        todo = []
    if not args.report_only:
        for i, cell in enumerate(todo, 1):
            logger.info("cell %d/%d: %s (%s)", i, len(todo), cell.name, cell.tier)
            r = run_cell(cell, args, study, results / f"{cell.name}.json")
            logger.info("%s: %d/%d transferred/inserted", cell.name, r["successes"], r["episodes"])
    if args.shard is not None:
        return  # the parent writes the report
    rows = load_results(results)
    filled = fill_episode_stages(rows, Path(args.runs), results)
    if filled:
        logger.info("per-rollout stages added from the evaluation files to %s", ", ".join(p.name for p in filled))
        if args.commit:
            commit_result(filled, f"table3: per-rollout stages of {len(filled)} finished cell(s), from their "
                          "evaluation files", Path(args.runs) / ".commit.lock")
    sizes = {t: tuple(TASK_IMAGE_SIZE[t] or recipe_size()) for t in TASKS}
    report = (f"# Table III at CPU scale (study {study})\n\nOurs (% with 95% Wilson interval, pooled over "
              f"training seeds) / the paper's %; seeds per task in the last column.\n\n{table3(rows, sizes)}\n\n"
              f"## Every cell\n\n{per_cell_table(rows)}\n")
    if check := resolution_table(rows, sizes):
        report += (f"\n## Resolution check\n\nThe primary rows at {'x'.join(map(str, RESOLUTION_CHECK))} (layer4 "
                   f"{layer4(RESOLUTION_CHECK)}) beside the same rows and training seeds at the recipe's resolution "
                   f"(layer4 {layer4(recipe_size())}): % with 95% Wilson interval / the paper's %.\n\n{check}\n")
    if paired := paired_table(rows):
        report += ("\n## Rollout by rollout\n\nCells of one training seed, task and resolution on the same "
                   f"rollout seeds: final-stage successes of each alone and of both.\n\n{paired}\n")
    if rows:
        atomic_write_text(results / "table3.md", report)
        for path in figures(rows, study, Path(args.runs), results, Path(args.figures)):
            logger.info("figure: %s", path)
    print(report)


if __name__ == "__main__":
    main()
