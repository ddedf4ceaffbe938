"""The main comparison: ``act``, ``fe_ema_act`` and ``fewt`` with the ``cpu`` recipe on TransferCube.

    MUJOCO_GL=egl .venv/bin/python -m experiments.comparison run [--seeds 1 2 3 4 5]
    .venv/bin/python -m experiments.comparison report

The same protocol runs on another task and with one of :mod:`experiments.insertion`'s levers
applied to the recipe (``--task insertion --lever wrists``: Table III's Insertion rows with the lever
that inserts); that is its own study, with its own block in docs/results.md (``comparison-report-<study>``,
rebuilt with each committed result, headline first) and nothing in README.md.

Protocol (the seed ranges are ``sim_tasks.seeds``):

- training runs: seeds ``--seeds``; run ``k`` records its own ``--demos`` scripted demonstrations
  from its block of the training range (``demo_seeds(k)``), the same set for the three presets,
  so the spread between data sets that a user meets is inside the interval;
- training: ``fewt train --preset P --scale cpu --seed k``, nothing else set, keeping a checkpoint
  every ``--keep-every`` steps;
- development curve: each kept checkpoint on the first ``--dev-episodes`` development seeds (the
  success-vs-step curve and the time to 80%);
- test: the final weights on the first ``--test-episodes`` test seeds, the same for every run.

Each rollout keeps its seed, last stage and success, so any two runs pair by seed. A finished
(preset, seed) is written at once, atomically, as one JSON file in ``--results/<study>/``
(committed: the study moves between sessions and machines), where ``<study>`` is the recipe's
digest (and any overridden count): a changed recipe is a new study. A rerun skips what is there,
resumes an interrupted training run from its last checkpoint and an interrupted evaluation from
its rollout log. Seeds run in order, the three presets of a seed together, so that a study cut
short still holds complete paired triples. Each finished run also keeps a LayerCAM of its final
weights on one frame of its own demonstrations (``cams/<preset>_seed<k>.npz`` beside the JSON files,
committed with them), so the report can draw every run's map without the checkpoints. ``report``
rebuilds the tables and figures from the committed files alone (:mod:`experiments.comparison_report`).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from fewt_io.atomic import atomic_write, atomic_write_text
from fewt_policy import PRESETS as ALL_PRESETS
from fewt_policy import RECIPES, make_config
from fewt_policy.checkpoint import peek_checkpoint
from fewt_policy.evaluate import EvalConfig, evaluate
from fewt_policy.presets import PRIMARY
from fewt_policy.train import TrainConfig, load_checkpoint, train
from sim_tasks import list_episodes
from sim_tasks.catalog import EPISODE_LEN
from sim_tasks.seeds import DEV, TEST, demo_seeds

from .common import (
    ROOT,
    commit_result,
    cpu_kind,
    cpu_model,
    data_digest,
    data_seeds,
    demos_of_run,
    evaluation_record,
    git_commit,
    recipe_inference,
    run_data_folder,
    run_study_command,
    step_seconds,
    study_cli,
    trained_batch,
    write_json,
)
from .comparison_report import headline, plot_cams, plot_curves, report, write_block
from .insertion import LEVERS, Lever

logger = logging.getLogger(__name__)

TASK = "transfer_cube"  # the published study's
PRESETS = PRIMARY
# Every run's LayerCAM is of its final weights on this frame of this episode of its own demonstrations: on
# TransferCube the right gripper is at the cube then, where the policy must localise it.
CAM_EPISODE, CAM_FRAME, CAM_METHOD = 3, 60, "layercam"


@dataclass
class ComparisonConfig:
    """A run of the comparison study.

    Args:
        seeds: Training runs (each its own torch seed and demonstrations).
        presets: Policies compared.
        demos: Demonstrations per training run.
        steps: Training steps (``None``: the recipe's).
        keep_every: Keep (and evaluate on development seeds) a checkpoint every this many steps.
        dev_episodes: Development rollouts per kept checkpoint.
        test_episodes: Test rollouts of the final weights.
        workers: Rollout and recording worker processes.
        data_root: Where each run's demonstrations are recorded.
        runs: Where the training runs live (local; rebuilt when missing).
        results: Where the committed JSON files go.
        commit: ``git commit`` each result file as it is written, so a machine lost mid-study loses
            no finished run.
        progress: Progress bars.
        task: The sim task.
        lever: A change to the recipe (:class:`experiments.insertion.Lever`: demonstrations, cameras,
            steps, overrides); with one, ``demos`` and ``steps`` are the lever's.
    """

    seeds: list[int] = field(default_factory=lambda: [1, 2, 3, 4, 5])
    presets: list[str] = field(default_factory=lambda: list(PRESETS))
    demos: int = 50
    steps: int | None = None
    keep_every: int = 3000
    dev_episodes: int = 20
    test_episodes: int = 100
    workers: int = 2
    data_root: str = "data/comparison"
    runs: str = "runs/comparison"
    results: str = "docs/results/comparison"
    commit: bool = False
    progress: bool = True
    task: str = TASK
    lever: Lever | None = None

    def __post_init__(self) -> None:
        if self.task not in EPISODE_LEN:
            raise ValueError(f"unknown task {self.task!r}; choose from {sorted(EPISODE_LEN)}")
        if self.lever is not None:
            defaults = ComparisonConfig.__dataclass_fields__
            if self.demos != defaults["demos"].default or self.steps != defaults["steps"].default:
                raise ValueError("ComparisonConfig: with a lever, demos and steps are the lever's; leave them unset")
            self.demos, self.steps = self.lever.demos, self.lever.steps
        unknown = [p for p in self.presets if p not in ALL_PRESETS]
        if unknown:
            raise ValueError(f"unknown presets {unknown}; choose from {sorted(ALL_PRESETS)}")
        for s in self.seeds:
            demo_seeds(s)  # names the valid runs when it is not one
        for name in ("demos", "keep_every", "dev_episodes", "test_episodes", "workers"):
            value = getattr(self, name)
            if not isinstance(value, int) or value <= 0:
                raise ValueError(f"ComparisonConfig.{name} must be a positive int; got {value!r}")
        if self.steps is not None and (not isinstance(self.steps, int) or self.steps <= 0):
            raise ValueError(f"ComparisonConfig.steps must be a positive int or None; got {self.steps!r}")

    @property
    def total_steps(self) -> int:
        return self.steps or RECIPES["cpu"].steps

    def study(self) -> str:
        """The recipe's digest, with any overridden count appended (a smoke run is its own study)."""

        digest = RECIPES["cpu"].digest()
        defaults = ComparisonConfig.__dataclass_fields__
        extra = {k: getattr(self, k) for k in ("steps", "demos", "keep_every", "dev_episodes", "test_episodes")
                 if getattr(self, k) != defaults[k].default}
        if self.task != TASK:
            extra["task"] = self.task
        if self.lever is not None:
            extra["lever"] = self.lever.definition()
        if not extra:
            return digest
        return f"{digest}-" + hashlib.sha256(json.dumps(extra, sort_keys=True).encode()).hexdigest()[:6]

    def kept_steps(self) -> list[int]:
        """The steps whose checkpoints the development curve reads (the last one included)."""
        return sorted({*range(self.keep_every, self.total_steps, self.keep_every), self.total_steps})


def result_path(cfg: ComparisonConfig, preset: str, seed: int) -> Path:
    return Path(cfg.results) / cfg.study() / f"{preset}_seed{seed}.json"


def cam_path(cfg: ComparisonConfig, preset: str, seed: int) -> Path:
    return Path(cfg.results) / cfg.study() / "cams" / f"{preset}_seed{seed}.npz"


def _data_args(cfg: ComparisonConfig, seed: int) -> tuple:
    size = tuple(make_config("act", "cpu").image_size)
    return cfg.data_root, cfg.task, cfg.demos, seed, size, cfg.lever.cameras if cfg.lever else ("top",)


def ensure_data(cfg: ComparisonConfig, seed: int) -> Path:
    """Training run ``seed``'s demonstrations, recorded from its own block of training seeds."""
    return demos_of_run(*_data_args(cfg, seed), cfg.workers, cfg.progress)


def write_cam(cfg: ComparisonConfig, preset: str, seed: int) -> Path | None:
    """LayerCAM of a finished run's final weights, written to :func:`cam_path`; ``None`` when its checkpoint
    or demonstrations are not on this machine.

    The map is of the L2 norm of the first predicted action at the backbone's layer4, on the policy's
    first camera (``top``, or a lever's ``top_zoom``) at frame ``CAM_FRAME`` of episode ``CAM_EPISODE``
    of the run's own demonstrations (its last episode when it has fewer). The file holds the camera
    image ``(H, W, 3)`` (uint8), the map ``(H, W)`` (float16, in [0, 1]) and what they are of
    (``meta``, JSON).
    """
    from fewt_policy.analysis.gradcam import episode_observation, gradcam_maps
    from fewt_policy.train import load_policy

    ckpt = Path(cfg.runs) / cfg.study() / f"{preset}_seed{seed}" / "last.safetensors"
    data = run_data_folder(*_data_args(cfg, seed))
    if not ckpt.exists() or not data.is_dir():
        return None
    episodes = list_episodes(data)
    episode = episodes[min(CAM_EPISODE, len(episodes) - 1)]
    policy = load_policy(str(ckpt))
    obs = episode_observation(episode, policy.config, CAM_FRAME)
    heat = gradcam_maps(policy, obs, 0, method=CAM_METHOD)
    image = (obs["images"][0, 0].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    meta = {"preset": preset, "seed": seed, "study": cfg.study(), "checkpoint": "last",
            "step": int(peek_checkpoint(ckpt)["step"]), "episode": Path(episode).name, "frame": CAM_FRAME,
            "camera": policy.config.cameras[0], "method": CAM_METHOD, "target": "first_action",
            "layer": "backbone.layer4"}
    return atomic_write(cam_path(cfg, preset, seed),
                        lambda tmp: np.savez_compressed(tmp, image=image, heat=heat.astype(np.float16),
                                                        meta=json.dumps(meta)), suffix=".npz")


def published(folder: Path) -> bool:
    """Whether ``folder`` is the published study's (the recipe's TransferCube comparison), whose
    headline README.md carries; every other study folder has its own block in docs/results.md only."""
    default = ComparisonConfig()
    return Path(folder).resolve() == (ROOT / default.results / default.study()).resolve()


def planned_seeds(folder: Path) -> int | None:
    """The training seeds per preset a study planned, for its headline: the published study's are the
    defaults'. A report reads the JSON files alone, which do not name another study's plan (None)."""
    return len(ComparisonConfig().seeds) if published(folder) else None


def _commit(cfg: ComparisonConfig, paths: list[Path], message: str) -> None:
    """``--commit``: commit a study's new files, with its doc blocks rebuilt from them where the study
    writes into the repository's docs (tests/experiments/test_published_numbers.py holds them equal)."""
    folder = Path(cfg.results) / cfg.study()
    if folder.resolve().parent == (ROOT / ComparisonConfig().results).resolve():
        write_report(folder, planned_seeds(folder))
        docs = ROOT / "docs"
        paths = [*paths, docs / "results.md", docs / "figures" / f"comparison_{folder.name}.png",
                 docs / "figures" / f"comparison_{folder.name}_layercam.png"]
        if published(folder):
            paths.append(ROOT / "README.md")
    commit_result(paths, message, Path(cfg.runs) / ".commit.lock")


def run_one(cfg: ComparisonConfig, preset: str, seed: int) -> dict:
    """Train, roll out and write one (preset, seed) of the study; returns its result."""

    study = cfg.study()
    data = ensure_data(cfg, seed)
    run_dir = Path(cfg.runs) / study / f"{preset}_seed{seed}"
    t0 = time.perf_counter()
    overrides = cfg.lever.train_overrides() if cfg.lever else {}
    summary = train(TrainConfig(data=str(data), preset=preset, scale="cpu", steps=cfg.steps, out=str(run_dir),
                                seed=seed, val_every=1000, save_every=250, keep_every=cfg.keep_every, resume=True,
                                overrides=overrides, progress=cfg.progress))
    logger.info("%s seed %d: trained in %.0f s this call", preset, seed, time.perf_counter() - t0)
    inference = recipe_inference(preset, **(cfg.lever.policy_overrides() if cfg.lever else {}))
    last = run_dir / "last.safetensors"

    def roll(path: Path, seeds: list[int], tag: str) -> dict:
        return evaluate(EvalConfig(ckpt=str(path), task=cfg.task, episodes=len(seeds), seed=seeds[0],
                                   workers=cfg.workers, **inference,
                                   out=str(path.with_name(f"{path.stem}.{tag}.eval.json")), progress=cfg.progress))

    curve = []
    for step in cfg.kept_steps():
        path = last if step == cfg.total_steps else run_dir / f"step_{step:06d}.safetensors"
        ckpt = load_checkpoint(path)
        r = roll(path, DEV.first(cfg.dev_episodes), "dev")
        curve.append({"step": int(ckpt["step"]), "train_seconds": ckpt.get("train_seconds"), **evaluation_record(r)})
        logger.info("%s seed %d step %d: %d/%d on development seeds", preset, seed, step, curve[-1]["successes"],
                    curve[-1]["episodes"])
    test = roll(last, TEST.first(cfg.test_episodes), "test")
    ckpt = load_checkpoint(last)
    batch = trained_batch(ckpt)
    result = {
        "study": study, "preset": preset, "seed": seed, "task": cfg.task, "step": int(ckpt["step"]),
        "lever": cfg.lever.definition() if cfg.lever else None,
        "protocol": {k: v for k, v in asdict(cfg).items() if k in ("demos", "keep_every", "dev_episodes",
                                                                     "test_episodes")},
        "data_seeds": data_seeds(data), "data_digest": data_digest(data),
        "train_episodes": summary.get("train_episodes"), "val_episodes": summary.get("val_episodes"),
        "train_seconds": ckpt.get("train_seconds"),
        "step_seconds_median": step_seconds(run_dir, batch),
        "train_segments": ckpt.get("train_segments"),
        "bf16": ckpt["train_config"].get("bf16"), "cpu": cpu_kind(), "cpu_model": cpu_model(),
        "torch": torch.__version__, "inference": inference,
        "test": evaluation_record(test), "dev_curve": curve,
        "policy_config": ckpt["config"], "commit": git_commit(),
    }
    out = result_path(cfg, preset, seed)
    write_json(out, result)
    cam = write_cam(cfg, preset, seed)
    if cfg.commit:
        _commit(cfg, [out, *([cam] if cam else [])],
                f"comparison {study}: {preset} seed {seed} {result['test']['successes']}/"
                f"{result['test']['episodes']} on test seeds ({result['cpu']}, "
                f"{'bf16' if result['bf16'] else 'fp32'}, {(result['train_seconds'] or 0) / 60:.0f} min)")
    logger.info("%s seed %d: %d/%d on test seeds", preset, seed, result["test"]["successes"],
                result["test"]["episodes"])
    return result


def run(cfg: ComparisonConfig) -> list[dict]:
    """Every missing (preset, seed) of the study, seed by seed; returns what this call finished."""
    done = []
    for seed in cfg.seeds:
        for preset in cfg.presets:
            if result_path(cfg, preset, seed).exists():
                logger.info("%s seed %d: finished before, skipped", preset, seed)
                if not cam_path(cfg, preset, seed).exists() and (cam := write_cam(cfg, preset, seed)):
                    # a run that finished before the study kept its LayerCAM, with its checkpoint still here
                    logger.info("%s seed %d: LayerCAM written", preset, seed)
                    if cfg.commit:
                        _commit(cfg, [cam], f"comparison {cfg.study()}: LayerCAM of {preset} seed {seed}")
                continue
            done.append(run_one(cfg, preset, seed))
    return done


def load_results(results: Path) -> list[dict]:
    """Every (preset, seed) result JSON of one study folder, sorted by preset and seed."""
    rows = [json.loads(p.read_text()) for p in sorted(Path(results).glob("*_seed*.json"))]
    return sorted(rows, key=lambda r: (r["preset"], r["seed"]))


def cam_files(results: Path) -> list[Path]:
    """The LayerCAM files (:func:`write_cam`) of one study folder, sorted by name."""
    return sorted((Path(results) / "cams").glob("*_seed*.npz"))


def load_cams(results: Path) -> list[dict]:
    """Every run's LayerCAM in one study folder (:func:`write_cam`): its ``meta`` with ``image`` and ``heat`` added."""
    cams = []
    for path in cam_files(results):
        with np.load(path) as f:
            cams.append({**json.loads(str(f["meta"])), "image": f["image"], "heat": f["heat"].astype(np.float32)})
    return cams


def block_name(folder: Path) -> str:
    """The name of a study's report block in docs/results.md: the published study's is ``comparison-report``."""
    return "comparison-report" if published(folder) else f"comparison-report-{Path(folder).name}"


def doc_blocks(folder: Path, planned_seeds: int | None) -> list[tuple[Path, str, str]]:
    """What the study writes into the docs, from its JSON files alone: ``(file, block name, content)``.
    The published study's headline goes to README.md; another study's leads its own block."""
    rows = load_results(folder)
    text = report(rows)
    if rows:
        text += (f"\n\n![success against step on development seeds, mean over training seeds]"
                 f"(figures/comparison_{folder.name}.png)")
    if cam_files(folder):
        text += (f"\n\n![LayerCAM of each finished run's final weights, one row per training seed]"
                 f"(figures/comparison_{folder.name}_layercam.png)")
    results = ROOT / "docs" / "results.md"
    if published(folder):
        return [(results, "comparison-report", text), (ROOT / "README.md", "comparison-headline",
                                                        headline(rows, planned_seeds))]
    return [(results, block_name(folder), f"{headline(rows, planned_seeds)}\n\n{text}")]


def write_report(folder: Path, planned_seeds: int | None) -> str:
    """Rebuild the study's blocks in the docs, and its figures, from the JSON files. A study with no
    block in docs/results.md yet gets one, in a section of its own at the page's end."""
    folder = Path(folder)
    rows = load_results(folder)
    if rows:
        plot_curves(rows, ROOT / "docs" / "figures" / f"comparison_{folder.name}.png")
    cams = load_cams(folder)
    if cams:
        plot_cams(cams, rows, ROOT / "docs" / "figures" / f"comparison_{folder.name}_layercam.png")
    blocks = doc_blocks(folder, planned_seeds)
    for path, block, content in blocks:
        if f"<!-- {block} -->" not in path.read_text():
            logger.info("%s has no %s block: adding one at its end", path.name, block)
            atomic_write_text(path, path.read_text().rstrip("\n")
                              + f"\n\n### Comparison study `{folder.name}`\n\n<!-- {block} -->\n<!-- /{block} -->\n")
        write_block(path, block, content)
    return blocks[0][2]


def _lever(name: str) -> Lever:
    if name not in LEVERS:
        raise argparse.ArgumentTypeError(f"unknown lever {name!r}; choose from {sorted(LEVERS)}")
    return LEVERS[name]


def main(argv: list[str] | None = None) -> None:
    defaults = ComparisonConfig()
    ap, r = study_cli("python -m experiments.comparison", __doc__.splitlines()[0], defaults,
                      ("demos", "steps", "keep_every", "dev_episodes", "test_episodes", "workers"),
                      "train and roll out every missing (preset, seed)",
                      "rebuild the tables and the figure from the JSON files",
                      "also write the tables into docs/results.md, the headline into README.md and the figure to "
                      "docs/figures/comparison_<study>.png")
    r.add_argument("--seeds", type=int, nargs="+", default=defaults.seeds)
    r.add_argument("--presets", nargs="+", default=defaults.presets)
    r.add_argument("--task", default=defaults.task, choices=sorted(EPISODE_LEN))
    r.add_argument("--lever", type=_lever, default=None, metavar="{" + ",".join(LEVERS) + "}",
                   help="apply one of experiments.insertion's levers to the recipe")
    run_study_command(ap.parse_args(argv), ComparisonConfig, run, Path(defaults.results) / defaults.study(),
                      lambda folder: report(load_results(folder)),
                      lambda folder: write_report(folder, planned_seeds(folder)))


if __name__ == "__main__":
    main()
