"""SIGKILL at any moment: rerunning resumes, nothing partial is left, results equal an uninterrupted run."""

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.fewt_policy.episodes import TINY, write_episodes

pytestmark = pytest.mark.slow


def _start(*args) -> subprocess.Popen:
    env = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1")
    return subprocess.Popen([sys.executable, "-m", "fewt_policy.cli", *args], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _run(*args) -> None:
    proc = _start(*args)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]


def _kill_when(proc: subprocess.Popen, condition, timeout: float = 300) -> bool:
    """SIGKILL ``proc`` as soon as ``condition()`` holds; False if it ended first."""
    t0 = time.monotonic()
    while proc.poll() is None and time.monotonic() - t0 < timeout:
        if condition():
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            return True
        time.sleep(0.002)
    return False


def _hidden(d: Path) -> list[str]:
    return sorted(p.name for p in d.rglob(".*") if p.is_file())


def _train_args(data, out, steps):
    args = ["train", "--preset", "act", "--data", str(data), "--out", str(out), "--steps", str(steps),
            "--save-every", "2", "--val-every", "4", "--log-every", "1", "--no-bf16", "--resume"]
    for k, v in TINY.items():
        args += ["--set", f"{k}={list(v) if isinstance(v, tuple) else v}".replace("'", '"')]
    return args


def _losses(run: Path) -> list[tuple[str, str]]:
    with open(run / "metrics.csv", newline="") as f:
        return [(r["step"], r["train/loss"]) for r in csv.DictReader(f) if r.get("train/loss")]


@pytest.mark.parametrize("moment", ["between checkpoints", "while a checkpoint is written"])
def test_killed_training_resumes_with_the_same_losses(tmp_path, moment):
    data = write_episodes(tmp_path / "data", n=3)
    full, part = tmp_path / "full", tmp_path / "part"
    _run(*_train_args(data, full, 8))
    if moment == "between checkpoints":
        proc = _start(*_train_args(data, part, 8))
        assert _kill_when(proc, lambda: (part / "last.safetensors").exists()), "the run ended before the kill"
    else:
        caught = False
        for _ in range(3):  # a checkpoint write lasts a fraction of a second: try to land in it
            shutil.rmtree(part, ignore_errors=True)
            proc = _start(*_train_args(data, part, 8))
            # The write may finish between seeing its temporary and the kill landing: then try again.
            caught = _kill_when(proc, lambda: any(part.glob(".last.safetensors.tmp*"))) and bool(_hidden(part))
            if caught:
                break
        if not caught:  # what a kill in mid-write leaves: a torn temporary beside the last checkpoint
            proc = _start(*_train_args(data, part, 8))
            assert _kill_when(proc, lambda: (part / "last.safetensors").exists())
            torn = (part / "last.safetensors").read_bytes()
            (part / ".last.safetensors.tmp99999").write_bytes(torn[: len(torn) // 2])
        assert _hidden(part), "no temporary file left by the killed write"
    _run(*_train_args(data, part, 8))
    assert _losses(part) == _losses(full)
    assert _hidden(part) == []  # no half-written checkpoint or log survives the rerun


def test_killed_recording_resumes_without_partial_files(tmp_path):
    from sim_tasks.episode_io import list_episodes, read_episode

    pytest.importorskip("mujoco")
    out = tmp_path / "rec"
    args = ["record", "--task", "transfer_cube", "--episodes", "3", "--out", str(out), "--size", "48x64"]
    proc = _start(*args)
    assert _kill_when(proc, lambda: (out / "episode_0.hdf5").exists())  # while the second episode runs
    _run(*args)
    files = list_episodes(out)
    assert [Path(f).name for f in files] == ["episode_0.hdf5", "episode_1.hdf5", "episode_2.hdf5"]
    assert _hidden(out) == []
    for f in files:
        assert read_episode(f)["action"].shape == (400, 14)


def test_killed_evaluation_resumes_with_identical_results(tmp_path):
    pytest.importorskip("mujoco")
    from fewt_policy import FEWTPolicy, make_config
    from fewt_policy.checkpoint import save_checkpoint

    ckpt = tmp_path / "p.safetensors"
    save_checkpoint(ckpt, FEWTPolicy(make_config("act", **{**TINY, "image_size": (48, 64)})), step=0)
    args = ["eval", "--ckpt", str(ckpt), "--task", "transfer_cube", "--episodes", "3", "--seed", "5"]
    _run(*args, "--out", str(tmp_path / "full.json"))
    log = tmp_path / ".part.json.rollouts.jsonl"
    proc = _start(*args, "--out", str(tmp_path / "part.json"))
    assert _kill_when(proc, lambda: log.exists() and len(log.read_text().splitlines()) >= 2)
    assert not (tmp_path / "part.json").exists()
    _run(*args, "--out", str(tmp_path / "part.json"))
    full, part = (json.loads((tmp_path / n).read_text()) for n in ("full.json", "part.json"))
    assert part["per_episode"] == full["per_episode"] and part["success_rate"] == full["success_rate"]
