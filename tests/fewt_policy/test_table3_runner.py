"""A tiny grid of ``benchmarks/table3.py``: two presets, three steps, one rollout; then a rerun that skips."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.slow, pytest.mark.mujoco]


def _run(tmp: Path, *extra: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(ROOT / "benchmarks" / "table3.py"), "--tasks", "transfer_cube", "--presets", "act",
           "fewt", "--tiers", "primary", "--seeds", "0", "--steps", "3", "--demos", "2", "--episodes", "1",
           "--workers", "1", "--data-root", str(tmp / "data"), "--runs", str(tmp / "runs"), "--results",
           str(tmp / "results"), "--figures", str(tmp / "figures"), "--no-progress", *extra]
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return proc


def test_tiny_grid_writes_results_and_resumes(tmp_path):
    from fewt_policy import SCALES

    _run(tmp_path)
    (study,) = list((tmp_path / "results").iterdir())
    assert study.name.startswith(SCALES["cpu"].digest() + "-")  # a smoke run is never the study itself
    files = sorted(study.glob("transfer_cube_*.json"))
    assert [f.name for f in files] == ["transfer_cube_120x160_act_seed0.json", "transfer_cube_120x160_fewt_seed0.json"]
    assert not [p for p in study.iterdir() if p.name.startswith(".")], "a temporary file was left behind"
    for f in files:
        r = json.loads(f.read_text())
        assert r["step"] == 3 and r["episodes"] == 1 and r["eval_seeds"] == [10_000, 10_000]
        counts = [r["stage_counts"][s] for s in r["stage_names"]]
        assert r["stage_names"] == ["touched", "lifted", "transfer attempted", "transferred"]
        assert all(a >= b for a, b in zip(counts, counts[1:])) and counts[-1] == r["successes"]
        assert r["commit"] and r["train_seconds"] > 0 and r["policy_config"]["image_size"] == [120, 160]
    fewt = json.loads(files[1].read_text())
    assert fewt["alpha"] and all(len(v) >= 1 for v in fewt["alpha"].values())  # FE-EMA's alpha was logged
    assert json.loads(files[0].read_text())["alpha"] == {}  # ACT has no FE-EMA
    report = (study / "table3.md").read_text()
    assert "`act`" in report and "`fewt`" in report and "/ 86" in report  # beside the paper's ACT 86%
    figs = {p.name.split("_")[0] for p in (tmp_path / "figures").iterdir()}
    assert {"alpha", "success", "gradcam", "layercam", "tsdwt"} <= figs

    mtimes = [f.stat().st_mtime_ns for f in files]
    again = _run(tmp_path)
    assert "2 done, 0 to run" in again.stderr
    assert [f.stat().st_mtime_ns for f in files] == mtimes
    plan = _run(tmp_path, "--plan").stdout
    assert plan.count("done") == 2 and "todo" not in plan
