"""A tiny grid of ``benchmarks/table3.py``: two presets, three steps, one rollout, in two processes; then a rerun
that skips."""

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
    from fewt_policy.train import native_bf16

    first = _run(tmp_path, "--jobs", "2")  # one cell per process, one thread each
    (study,) = list((tmp_path / "results").iterdir())
    assert sorted(p.name for p in (tmp_path / "runs" / study.name).glob("shard*.log")) == ["shard0.log", "shard1.log"]
    assert "shard 1:" in first.stderr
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
        assert r["bf16"] is native_bf16("cpu")  # the recipe's precision as this CPU ran it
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


def test_a_finished_recipe_run_is_copied_not_trained_again(tmp_path):
    # benchmarks/cpu_recipe.py trains the same recipe, seed and TransferCube demonstrations as a
    # primary cell at the recipe's resolution: the cell takes its final weights (not the kept ones).
    import argparse

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import table3

    from fewt_policy import SCALES, make_policy
    from fewt_policy.checkpoint import save_checkpoint

    source = tmp_path / "recipe" / "act_seed0"
    policy = make_policy("act", "cpu")
    save_checkpoint(source / "last.safetensors", policy, step=SCALES["cpu"].steps)
    save_checkpoint(source / "step_003000.safetensors", policy, step=3000)
    (source / "metrics.csv").write_text("step,train/loss\n10,1.0\n")
    args = argparse.Namespace(reuse_runs=str(tmp_path / "recipe"), steps=None, demos=50)
    size = table3.recipe_size()
    cell = table3.Cell("transfer_cube", size, "act", 0, "primary")
    run_dir = tmp_path / "runs" / cell.name
    assert table3.reuse_recipe_run(cell, args, run_dir) == source
    assert sorted(p.name for p in run_dir.iterdir()) == ["last.safetensors", "metrics.csv"]
    # not for another task, resolution, seed or a smoke run; never over a run the cell has begun
    for other, a in [(table3.Cell("insertion", size, "act", 0, "primary"), args),
                     (table3.Cell("transfer_cube", (240, 320), "act", 0, "resolution"), args),
                     (table3.Cell("transfer_cube", size, "act", 1, "primary"), args),
                     (cell, argparse.Namespace(**{**vars(args), "steps": 3}))]:
        assert table3.reuse_recipe_run(other, a, tmp_path / "other" / f"{other.name}_{a.steps}") is None
    assert table3.reuse_recipe_run(cell, args, run_dir) is None  # run_dir has last.safetensors now
    # an unfinished recipe run is not the cell's
    save_checkpoint(source / "last.safetensors", policy, step=SCALES["cpu"].steps - 1)
    assert table3.reuse_recipe_run(cell, args, tmp_path / "fresh") is None


def test_a_recipe_run_whose_weights_are_gone_is_imported_from_its_committed_result(tmp_path):
    # On a new machine benchmarks/cpu_recipe.py's runs are gone but its committed JSON files are not:
    # the cell takes that run's counts (same recipe digest, seed, data, rollout seeds and inference).
    import argparse

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import table3

    from fewt_policy import SCALES
    from fewt_policy.checkpoint import save_checkpoint

    study = SCALES["cpu"].digest()
    recipe = tmp_path / "cpu_recipe" / study
    recipe.mkdir(parents=True)
    steps = SCALES["cpu"].steps
    source = {"preset": "act", "seed": 0, "step": steps, "task": "transfer_cube", "train_seconds": 2900.0,
              "episodes": 50, "eval_seeds": [10_000, 10_049], "successes": 39, "success_rate": 0.78,
              "success_ci95": [0.65, 0.87],
              "stage_success_rates": {"touched": 1.0, "lifted": 0.94, "transfer attempted": 0.8, "transferred": 0.78},
              "inference": table3.recipe_inference("act"), "eval_seconds": 186.0, "policy_config": {"x": 1},
              "commit": "d85aba4"}
    (recipe / f"act_seed0_step{steps:06d}.json").write_text(json.dumps(source))
    args = argparse.Namespace(reuse_runs=str(tmp_path / "recipe_runs"), recipe_results=str(tmp_path / "cpu_recipe"),
                              steps=None, demos=50, episodes=50, runs=str(tmp_path / "runs"))
    cell = table3.Cell("transfer_cube", table3.recipe_size(), "act", 0, "primary")
    out = tmp_path / "results" / f"{cell.name}.json"
    assert table3.import_if_gone(cell, args, study, out)
    r = json.loads(out.read_text())
    assert r["stage_counts"] == {"touched": 50, "lifted": 47, "transfer attempted": 40, "transferred": 39}
    assert r["successes"] == 39 and r["commit"] == "d85aba4" and r["trained_by"] == "benchmarks/cpu_recipe.py"
    assert r["tier"] == "primary" and r["alpha"] == {}
    assert r["imported_from"].endswith(f"act_seed0_step{steps:06d}.json")
    assert table3.RESULT_NAME.fullmatch(out.name)
    # nothing to import for another seed, a smoke run, another rollout count or other inference
    assert not table3.import_if_gone(table3.Cell("transfer_cube", table3.recipe_size(), "act", 1, "primary"), args,
                                     study, tmp_path / "o1.json")
    for change in ({"steps": 3}, {"episodes": 20}, {"reuse_runs": None}):
        assert not table3.import_if_gone(cell, argparse.Namespace(**{**vars(args), **change}), study,
                                         tmp_path / "o2.json")
    (recipe / f"act_seed0_step{steps:06d}.json").write_text(json.dumps({**source, "inference": {"n_action_steps": 50}}))
    assert not table3.import_if_gone(cell, args, study, tmp_path / "o3.json")
    # weights on this machine are rolled out again instead (they also give FE-EMA's alpha)
    (recipe / f"act_seed0_step{steps:06d}.json").write_text(json.dumps(source))
    from fewt_policy import make_policy

    save_checkpoint(tmp_path / "recipe_runs" / "act_seed0" / "last.safetensors", make_policy("act", "cpu"), step=steps)
    assert not table3.import_if_gone(cell, args, study, tmp_path / "o4.json")
    assert not list(tmp_path.glob("o*.json"))
