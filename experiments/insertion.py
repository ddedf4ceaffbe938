"""Insertion on a CPU: which change to the ``cpu`` recipe makes a policy insert, measured in closed loop.

    MUJOCO_GL=egl .venv/bin/python -m experiments.insertion run [--levers baseline wrists]
    .venv/bin/python -m experiments.insertion report [--write]

Every cell of the ``cpu`` recipe on Insertion fails at the last, sub-pixel stage, so the presets
cannot be compared there. Each *lever* is one change to that recipe (more demonstrations, a longer
schedule, wrist cameras, image augmentation); the study trains ``--preset`` once per lever, on
training run ``--seed``'s own demonstrations, and rolls the final weights out on the first
``--dev-episodes`` development seeds. Every decision between levers reads those seeds only; the test
seeds are for the rerun of Table III's Insertion rows with the lever that works, which is
:mod:`experiments.comparison`'s protocol on this task.

A finished (lever, preset, seed) is written at once, atomically, as one JSON file in
``--results/<recipe digest>/`` (committed, so the study spans sessions and machines), named with a
digest of the lever's definition: a changed lever is a new result. A rerun skips what is there and
resumes an interrupted training run or evaluation. ``report`` tabulates the JSON files alone.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from fewt_policy import PRESETS as ALL_PRESETS
from fewt_policy import RECIPES, make_config
from fewt_policy.evaluate import EvalConfig, evaluate
from fewt_policy.presets import make_training, split_overrides
from fewt_policy.stats import mcnemar_exact
from fewt_policy.train import TrainConfig, load_checkpoint, train
from sim_tasks.constants import CAMERAS
from sim_tasks.seeds import DEV, demo_seeds

from .common import (
    ROOT,
    commit_result,
    cpu_kind,
    cpu_model,
    data_seeds,
    demos_of_run,
    evaluation_record,
    git_commit,
    recipe_inference,
    run_study_command,
    step_seconds,
    study_cli,
    table,
    trained_batch,
    write_json,
)
from .comparison_report import write_block

logger = logging.getLogger(__name__)

TASK = "insertion"


@dataclass(frozen=True)
class Lever:
    """One change to the ``cpu`` recipe.

    Args:
        demos: Scripted demonstrations recorded for the run.
        cameras: Cameras recorded and fed to the policy, each at the recipe's image size.
        steps: Training steps (``None``: the recipe's); the learning-rate schedule follows them.
        overrides: Recipe overrides (policy or training setup), as ``fewt train --set``.
        note: What the lever tests, for the report.
    """

    demos: int = 50
    cameras: tuple[str, ...] = ("top",)
    steps: int | None = None
    overrides: dict[str, Any] = field(default_factory=dict)
    note: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.demos, int) or self.demos <= 0:
            raise ValueError(f"Lever.demos must be a positive int; got {self.demos!r}")
        unknown = [c for c in self.cameras if c not in CAMERAS]
        if not self.cameras or unknown:
            raise ValueError(f"Lever.cameras must be a non-empty subset of {CAMERAS}; got {self.cameras!r}")
        if self.steps is not None and (not isinstance(self.steps, int) or self.steps <= 0):
            raise ValueError(f"Lever.steps must be a positive int or None; got {self.steps!r}")
        if "cameras" in self.overrides:
            raise ValueError("Lever.overrides must not set cameras: use Lever.cameras, which the recording reads too")
        policy, training = split_overrides(self.overrides)  # names an unknown or invalid override now
        make_config("act", "cpu", **policy)
        make_training("cpu", **training)

    def definition(self) -> dict:
        """What the result depends on (the note is left out)."""
        return {"demos": self.demos, "cameras": list(self.cameras), "steps": self.steps,
                "overrides": dict(sorted(self.overrides.items()))}

    def digest(self) -> str:
        return hashlib.sha256(json.dumps(self.definition(), sort_keys=True).encode()).hexdigest()[:8]

    def train_overrides(self) -> dict[str, Any]:
        """``TrainConfig.overrides`` for a run with this lever: its cameras and its recipe overrides."""
        return {"cameras": list(self.cameras), **self.overrides}

    def policy_overrides(self) -> dict[str, Any]:
        """The overrides that change the policy's config (and so its inference mode)."""
        return split_overrides(self.overrides)[0]


# Roughly by expected value per CPU hour, which puts the levers that cost one baseline run first.
# top_zoom leads them: every Insertion cell of the recipe fails at the last, sub-pixel stage, and in
# the top camera at 120x160 the whole area where the peg and the socket start is about 37x19
# pixels (sim_tasks.constants.TOP_ZOOM_FOVY). wrists renders and encodes three images, and
# steps_36k trains 3x as long. Their costs at 120x160 are in docs/results.md once measured.
LEVERS: dict[str, Lever] = {
    "baseline": Lever(note="the cpu recipe unchanged"),
    "top_zoom": Lever(cameras=("top_zoom",),
                      note="the work area from above at 2.5x the top camera's pixels per cm, in its place"),
    "demos_200": Lever(demos=200, note="4x the scripted demonstrations"),
    "shift_2": Lever(overrides={"augment_shift": 2}, note="random 2 px shifts of every image"),
    # Diffusion Policy crops 84x84 images to 76x76 (90%); the same ratio of 120x160.
    "crop_90": Lever(overrides={"image_crop": (108, 144)},
                     note="Diffusion Policy's random crop: 108x144 windows of 120x160 in training, "
                          "the centre one at inference"),
    "wrists": Lever(cameras=("top", "left_wrist", "right_wrist"),
                    note="top and both wrist cameras, 120x160 each"),
    "steps_36k": Lever(steps=36_000, note="3x the training steps"),
    # Combinations come after the single levers they build on: demos_200 was the first to move Insertion
    # (docs/results.md), and the public ACT rerun that inserts 64% trained 200 scripted demos for longer.
    "demos_200_steps_36k": Lever(demos=200, steps=36_000, note="demos_200 trained 3x as long"),
}


@dataclass
class InsertionConfig:
    """A run of the lever study.

    Args:
        levers: Names in :data:`LEVERS`.
        preset: The policy every lever trains.
        seed: The training run (torch seed and demonstration block).
        dev_episodes: Development rollouts of the final weights.
        workers: Rollout and recording worker processes.
        data_root: Where each lever's demonstrations are recorded.
        runs: Where the training runs live (local; rebuilt when missing).
        results: Where the committed JSON files go.
        commit: ``git commit`` each result file as it is written.
        progress: Progress bars.
        levers_table: The levers by name (tests pass tiny ones).
    """

    levers: list[str] = field(default_factory=lambda: list(LEVERS))
    preset: str = "act"
    seed: int = 1
    dev_episodes: int = 50
    workers: int = 2
    data_root: str = "data/insertion"
    runs: str = "runs/insertion"
    results: str = "docs/results/insertion"
    commit: bool = False
    progress: bool = True
    levers_table: dict[str, Lever] = field(default_factory=lambda: dict(LEVERS))

    def __post_init__(self) -> None:
        if self.preset not in ALL_PRESETS:
            raise ValueError(f"unknown preset {self.preset!r}; choose from {sorted(ALL_PRESETS)}")
        unknown = [n for n in self.levers if n not in self.levers_table]
        if unknown:
            raise ValueError(f"unknown levers {unknown}; choose from {sorted(self.levers_table)}")
        demo_seeds(self.seed)  # names the valid runs when it is not one
        for name in ("dev_episodes", "workers"):
            value = getattr(self, name)
            if not isinstance(value, int) or value <= 0:
                raise ValueError(f"InsertionConfig.{name} must be a positive int; got {value!r}")

    def study(self) -> str:
        return RECIPES["cpu"].digest()


def _run_name(cfg: InsertionConfig, name: str) -> str:
    """``<preset>_<lever>-<lever digest>_seed<k>``: a run folder and its result file's stem."""
    return f"{cfg.preset}_{name}-{cfg.levers_table[name].digest()}_seed{cfg.seed}"


def result_path(cfg: InsertionConfig, name: str) -> Path:
    return Path(cfg.results) / cfg.study() / f"{_run_name(cfg, name)}_dev{cfg.dev_episodes}.json"


def run_one(cfg: InsertionConfig, name: str) -> dict:
    """Record, train and roll out one lever; returns its result."""
    lever = cfg.levers_table[name]
    size = tuple(make_config(cfg.preset, "cpu").image_size)
    data = demos_of_run(cfg.data_root, TASK, lever.demos, cfg.seed, size, lever.cameras, cfg.workers, cfg.progress)
    run_dir = Path(cfg.runs) / cfg.study() / _run_name(cfg, name)
    t0 = time.perf_counter()
    summary = train(TrainConfig(data=str(data), preset=cfg.preset, scale="cpu", steps=lever.steps, out=str(run_dir),
                                seed=cfg.seed, val_every=1000, save_every=250, resume=True,
                                overrides=lever.train_overrides(), progress=cfg.progress))
    logger.info("%s: trained in %.0f s this call", name, time.perf_counter() - t0)
    last = run_dir / "last.safetensors"
    inference = recipe_inference(cfg.preset, **lever.policy_overrides())
    seeds = DEV.first(cfg.dev_episodes)
    dev = evaluate(EvalConfig(ckpt=str(last), task=TASK, episodes=len(seeds), seed=seeds[0], workers=cfg.workers,
                              **inference, out=str(last.with_name("last.dev.eval.json")), progress=cfg.progress))
    ckpt = load_checkpoint(last)
    result = {
        "study": cfg.study(), "lever": name, "definition": lever.definition(), "note": lever.note,
        "preset": cfg.preset, "seed": cfg.seed, "task": TASK, "step": int(ckpt["step"]),
        "data_seeds": data_seeds(data), "train_episodes": summary.get("train_episodes"),
        "val_episodes": summary.get("val_episodes"), "train_seconds": ckpt.get("train_seconds"),
        "step_seconds_median": step_seconds(run_dir, trained_batch(ckpt)),
        "train_segments": ckpt.get("train_segments"),
        "bf16": ckpt["train_config"].get("bf16"), "cpu": cpu_kind(), "cpu_model": cpu_model(),
        "torch": torch.__version__, "inference": inference, "dev": evaluation_record(dev),
        "policy_config": ckpt["config"], "commit": git_commit(),
    }
    out = result_path(cfg, name)
    write_json(out, result)
    if cfg.commit:
        paths = [out]
        if out.parent.resolve() == (ROOT / InsertionConfig().results / cfg.study()).resolve():
            write_report(out.parent)
            paths.append(ROOT / "docs" / "results.md")
        commit_result(paths, f"insertion {cfg.study()}: {name} ({cfg.preset} seed {cfg.seed}) "
                      f"{result['dev']['successes']}/{result['dev']['episodes']} on development seeds "
                      f"({result['cpu']}, {'bf16' if result['bf16'] else 'fp32'}, "
                      f"{(result['train_seconds'] or 0) / 60:.0f} min)", Path(cfg.runs) / ".commit.lock")
    logger.info("%s: %d/%d on development seeds", name, result["dev"]["successes"], result["dev"]["episodes"])
    return result


def run(cfg: InsertionConfig) -> list[dict]:
    """Every missing lever, in the order given; returns what this call finished."""
    done = []
    for name in cfg.levers:
        if result_path(cfg, name).exists():
            logger.info("%s: finished before, skipped", name)
            continue
        done.append(run_one(cfg, name))
    return done


def load_results(folder: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(Path(folder).glob("*_seed*_dev*.json"))]


def _against_baseline(row: dict, rows: list[dict]) -> str:
    """``row``'s rollouts paired with the baseline's of the same preset and run on the same development
    seeds: ``"<lever only> vs <baseline only>, McNemar p"``; ``"-"`` for the baseline, or without one."""
    base = next((r for r in rows if r["lever"] == "baseline" and (r["preset"], r["seed"]) == (row["preset"],
                                                                                              row["seed"])), None)
    if base is None or row is base:
        return "-"
    mine = {r["seed"]: r["success"] for r in row["dev"]["rollouts"]}
    theirs = {r["seed"]: r["success"] for r in base["dev"]["rollouts"]}
    seeds = sorted(mine.keys() & theirs.keys())
    if not seeds:
        return "-"
    p, lever_only, base_only = mcnemar_exact([mine[s] for s in seeds], [theirs[s] for s in seeds])
    return f"{lever_only} vs {base_only}, p = {p:.2g}"


def report(rows: list[dict]) -> str:
    """The lever table: every finished lever with its development successes and 95% interval, and
    paired with the baseline on the same development seeds (exact McNemar)."""
    if not rows:
        return "No lever has finished yet."
    out = []
    for r in sorted(rows, key=lambda r: (r["preset"], r["seed"], list(LEVERS).index(r["lever"])
                                         if r["lever"] in LEVERS else len(LEVERS))):
        d, dev = r["definition"], r["dev"]
        lo, hi = dev["success_ci95"]
        stages = " / ".join(f"{100 * v:.0f}" for v in dev["stage_success_rates"].values())
        extra = ", ".join(f"{k}={v}" for k, v in d["overrides"].items()) or "-"
        out.append([f"`{r['lever']}`", r["preset"], str(r["seed"]), str(d["demos"]), "+".join(d["cameras"]),
                    str(r["step"]), extra,
                    f"{dev['successes']}/{dev['episodes']} ({100 * lo:.0f}-{100 * hi:.0f})",
                    _against_baseline(r, rows), stages,
                    f"{(r['train_seconds'] or 0) / 60:.0f}",
                    f"{r['step_seconds_median']:.2f}" if r.get("step_seconds_median") else "-",
                    f"{r['cpu']}, {'bf16' if r['bf16'] else 'fp32'}"])
    names = rows[0]["dev"]["stage_names"]
    header = ["lever", "preset", "run", "demos", "cameras", "steps", "overrides",
              "inserted, dev seeds (95% Wilson)", "inserted only here vs only by baseline",
              "stages % (" + " / ".join(names) + ")", "train min",
              "s / step", "CPU, precision"]
    return table(header, out)


def write_report(folder: Path) -> str:
    """Rebuild the lever table in docs/results.md from the JSON files."""
    text = report(load_results(folder))
    write_block(ROOT / "docs" / "results.md", "insertion-levers", text)
    return text


def main(argv: list[str] | None = None) -> None:
    defaults = InsertionConfig()
    ap, r = study_cli("python -m experiments.insertion", __doc__.splitlines()[0], defaults,
                      ("seed", "dev_episodes", "workers"), "record, train and roll out every missing lever",
                      "the lever table from the JSON files", "also write it into docs/results.md")
    r.add_argument("--levers", nargs="+", default=defaults.levers, choices=sorted(LEVERS))
    r.add_argument("--preset", default=defaults.preset)
    run_study_command(ap.parse_args(argv), InsertionConfig, run, Path(defaults.results) / defaults.study(),
                      lambda folder: report(load_results(folder)), write_report)


if __name__ == "__main__":
    main()
