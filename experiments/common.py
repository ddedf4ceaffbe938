"""Helpers every study shares: commit, atomic JSON results, the recipe's inference mode, the CPU."""

from __future__ import annotations

import argparse
import csv
import json
import logging
import os
import platform
import statistics
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
logger = logging.getLogger(__name__)

__all__ = ["ROOT", "commit_result", "cpu_kind", "cpu_model", "data_digest", "data_seeds", "demos_of_run",
           "evaluation_record", "git_commit", "recipe_inference", "rollout_records", "run_study_command",
           "step_seconds", "study_cli", "run_data_folder", "table", "write_json"]


def git_commit() -> str:
    """The short commit hash of the working tree (``"unknown"`` outside git)."""
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def table(header, rows) -> str:
    """A markdown table of ``header`` and ``rows`` (sequences of strings)."""
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def write_json(path, obj: dict) -> None:
    """Write a result file atomically (a temporary file, then a rename): never a half-written result."""
    from fewt_io.atomic import (
        atomic_write_text,  # the benchmarks take this module into the peers' environments, which lack our packages
    )

    atomic_write_text(path, json.dumps(obj, indent=2) + "\n")


def recipe_inference(preset: str, scale: str = "cpu", **overrides) -> dict:
    """A recipe's inference mode as ``EvalConfig`` arguments (temporal ensembling, or the chunk queue of
    ``action_steps``), so a checkpoint is evaluated the recipe's way whatever it says."""
    from fewt_policy import (
        make_config,  # the benchmarks take this module into the peers' environments, which lack our packages
    )

    recipe = make_config(preset, scale, **overrides)
    k = recipe.temporal_ensemble_coeff
    return {"temporal_ensemble_coeff": k, "n_action_steps": recipe.action_steps if k is None else None}


def cpu_kind() -> str:
    """The CPU class that decides the ``cpu`` recipe's speed and precision: ``"AMX"``, ``"AVX-512 bf16"``,
    ``"AVX-512"``, ``"AVX2 only"`` (x86), else the machine name."""
    import torch  # the benchmarks take this module into the peers' environments: torch loads when asked

    cpu = torch.cpu
    checks = (("AMX", "_is_amx_tile_supported"), ("AVX-512 bf16", "_is_avx512_bf16_supported"),
              ("AVX-512", "_is_avx512_supported"), ("AVX2 only", "_is_avx2_supported"))
    for name, check in checks:
        fn = getattr(cpu, check, None)
        if fn is not None and fn():
            return name
    return platform.machine()


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), or the platform's processor string."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def commit_result(paths: list[Path], message: str, lock: Path) -> bool:
    """``git commit`` just ``paths`` (a result and its analysis) in the repository that holds them, so a
    result survives the machine (a study's ``--commit``); nothing else staged goes into the commit. Shards commit
    one at a time (an ``flock`` on ``lock``). A failure (no repository, no git identity) is logged, and
    the result file stands; False then."""
    import fcntl  # POSIX only, and only --commit needs it

    paths = [p.resolve() for p in paths if p.exists()]
    cwd = paths[0].parent
    lock.parent.mkdir(parents=True, exist_ok=True)
    with open(lock, "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        names = [str(p) for p in paths]
        for cmd in (["git", "add", "--", *names], ["git", "commit", "-q", "-m", message, "--", *names]):
            proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
            if proc.returncode != 0:
                logger.warning("--commit: `%s` failed (%s); %s stays uncommitted", " ".join(cmd[:2]),
                               (proc.stderr or proc.stdout).strip()[-500:], paths[0].name)
                return False
    logger.info("committed %s", ", ".join(p.name for p in paths))
    return True


def trained_batch(ckpt: dict) -> int:
    """The per-process batch a checkpoint was trained with: the run's override, else its training setup
    (checkpoints written before the setup was split from the policy config keep it in the config)."""
    setup = ckpt.get("training_setup") or ckpt["config"]
    return ckpt["train_config"].get("batch_size") or setup["batch_size"]


def run_data_folder(data_root: str | Path, task: str, demos: int, run: int, image_size: tuple[int, int],
                    cameras: tuple[str, ...] = ("top",)) -> Path:
    """Where :func:`demos_of_run` records training run ``run``'s demonstrations; the name says what it holds."""
    cams = "" if tuple(cameras) == ("top",) else "_" + "+".join(cameras)
    return Path(data_root) / f"{task}_{image_size[0]}x{image_size[1]}{cams}_{demos}_run{run}"


def demos_of_run(data_root: str | Path, task: str, demos: int, run: int, image_size: tuple[int, int],
                 cameras: tuple[str, ...] = ("top",), workers: int = 1, progress: bool = True) -> Path:
    """Training run ``run``'s ``demos`` scripted demonstrations of ``task``, recorded (or completed)
    from its own block of the training range; the folder names what it holds."""
    from sim_tasks.recording import RecordConfig, record
    from sim_tasks.seeds import demo_seeds

    data = run_data_folder(data_root, task, demos, run, image_size, cameras)
    record(RecordConfig(task=task, episodes=demos, out=str(data), cameras=tuple(cameras), image_size=image_size,
                        workers=workers, seed=demo_seeds(run).start, progress=progress))
    return data


def data_seeds(data: Path) -> list[int]:
    """The scripted seeds of the recorded episodes, in episode order."""

    import h5py  # the peers' environments import this module without h5py

    from sim_tasks import list_episodes

    seeds = []
    for path in list_episodes(data):
        with h5py.File(path, "r") as f:
            seeds.append(int(f.attrs["seed"]))
    return seeds


def data_digest(data: Path) -> dict[str, str]:
    """SHA-256 digests of the recorded episodes, in episode order: ``trajectories`` over every step's
    qpos and action, ``images`` over the camera frames.

    The presets of one training seed must train on the same demonstrations for the pairing to hold,
    and a run's demonstrations are recorded again on each machine that trains it. The trajectories
    come from the scripted policy and MuJoCo's physics; the images also from the software renderer,
    which compiles for the CPU at hand, so the two are kept apart: equal trajectories with other
    images say the renderer differed, not the scenes.
    """
    import hashlib

    import numpy as np

    from fewt_io.episodes import read_episode
    from sim_tasks import list_episodes

    trajectories, images = hashlib.sha256(), hashlib.sha256()
    for path in list_episodes(data):
        ep = read_episode(path)
        for key in ("qpos", "action"):
            trajectories.update(np.ascontiguousarray(ep[key], dtype=np.float64).tobytes())
        for camera in sorted(ep["images"]):
            images.update(camera.encode())
            images.update(np.ascontiguousarray(ep["images"][camera]).tobytes())
    return {"trajectories": trajectories.hexdigest(), "images": images.hexdigest()}


def rollout_records(result: dict) -> list[dict]:
    """The per-rollout record a study keeps: seed, last stage reached and success."""
    return [{"seed": int(ep["seed"]), "max_stage": int(ep["max_stage"]), "success": bool(ep["success"])}
            for ep in result["per_episode"]]


def evaluation_record(result: dict) -> dict:
    """What a study keeps of an evaluation: counts, interval, stage rates and every rollout."""
    n = result["episodes"]
    return {"episodes": n, "successes": round(result["success_rate"] * n),
            "success_ci95": list(result["success_ci95"]),
            "seed_range": result["seed_range"], "stage_names": result["stage_names"],
            "stage_success_rates": result["stage_success_rates"], "eval_seconds": result["seconds"],
            "rollouts": rollout_records(result)}


def step_seconds(run_dir: Path, batch: int) -> float | None:
    """The median seconds per training step over the logged intervals (``metrics.csv``): robust to the
    few intervals that shared the machine, unlike the wall-clock total."""

    path = run_dir / "metrics.csv"
    if not path.exists():
        return None
    with open(path, newline="") as f:
        rates = [float(r["train/samples_per_s"]) for r in csv.DictReader(f) if r.get("train/samples_per_s")]
    return batch / statistics.median(rates) if rates else None


def study_cli(prog: str, description: str, defaults, int_fields: tuple[str, ...], run_help: str, report_help: str,
              write_help: str) -> tuple[argparse.ArgumentParser, argparse.ArgumentParser]:
    """The command line every study shares: ``run`` with the config's count, path, ``--commit`` and
    ``--no-progress`` options, and ``report [--results FOLDER] [--write]``. Returns the parser and its
    ``run`` subparser, for the study's own options."""
    ap = argparse.ArgumentParser(prog=prog, description=description)
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help=run_help)
    for name in int_fields:
        r.add_argument("--" + name.replace("_", "-"), type=int, default=getattr(defaults, name))
    for name in ("data_root", "runs", "results"):
        r.add_argument("--" + name.replace("_", "-"), default=getattr(defaults, name))
    r.add_argument("--commit", action="store_true", help="git commit each result file as it is written")
    r.add_argument("--no-progress", dest="progress", action="store_false")
    rep = sub.add_parser("report", help=report_help)
    rep.add_argument("--results", default=None, help="the study folder (default: the recipe's)")
    rep.add_argument("--write", action="store_true", help=write_help)
    return ap, r


def run_study_command(args: argparse.Namespace, config_cls, run, default_folder: Path, show, write) -> None:
    """Carry out a parsed :func:`study_cli` command: ``run`` the config it names, or print the report
    of a study folder (``show(folder)``), written into the docs first with ``--write`` (``write(folder)``)."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    os.environ.setdefault("MUJOCO_GL", "egl")
    if args.command == "run":
        cfg = config_cls(**{k: v for k, v in vars(args).items() if k != "command"})
        run(cfg)
        print(Path(cfg.results) / cfg.study())  # noqa: T201 - the study folder, for the next command
    else:
        folder = Path(args.results) if args.results else default_folder
        print(write(folder) if args.write else show(folder))  # noqa: T201 - the report is the output

