"""Shared timing helpers for the benchmark scripts (not part of the package)."""

from __future__ import annotations

import os
import platform
import statistics
import sys
import time
from collections.abc import Callable

import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)


def median_ms(fn: Callable[[], object], repeats: int = 20, warmup: int = 3) -> float:
    """Median wall time of ``fn()`` in milliseconds.

    Note: self-contained on purpose (freqattn has its own in ``freqattn.analysis.report``): the
    benchmarks also run in the peers' environments (LeRobot's, pytorch_wavelets'), where freqattn's
    dependencies may be missing.
    """
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def machine() -> str:
    """One line naming the machine and library versions."""
    return (
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads, python {platform.python_version()}"
    )


def table(header: list[str], rows: list[list[str]]) -> str:
    """A markdown table."""
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def git_commit() -> str:
    """The short commit hash of the working tree (``"unknown"`` outside git)."""
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def write_json(path, obj: dict) -> None:
    """Write a result file atomically (a temporary file, then a rename): never a half-written result."""
    import json

    from sim_tasks.atomic import atomic_write_text

    atomic_write_text(path, json.dumps(obj, indent=2) + "\n")


def recipe_inference(preset: str, **overrides) -> dict:
    """The ``cpu`` recipe's inference mode as ``EvalConfig`` arguments (temporal ensembling, or the
    chunk queue of ``action_steps``), so a checkpoint is evaluated the recipe's way whatever it says."""
    from fewt_policy import make_config

    recipe = make_config(preset, "cpu", **overrides)
    k = recipe.temporal_ensemble_coeff
    return {"temporal_ensemble_coeff": k, "n_action_steps": recipe.action_steps if k is None else None}
