"""A tiny grid of ``experiments/table3.py``: two presets, three steps, one rollout, in two processes; then a rerun
that skips."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.slow, pytest.mark.mujoco]


def _table3():
    """experiments/table3.py as a module (imported late: it imports MuJoCo's renderer guard)."""
    from experiments import table3

    return table3


def _args(tmp: Path, *extra: str) -> list[str]:
    return ["--tasks", "transfer_cube", "--presets", "act", "fewt", "--tiers", "primary", "--seeds", "0", "--steps",
            "3", "--demos", "2", "--episodes", "1", "--workers", "1", "--data-root", str(tmp / "data"), "--runs",
            str(tmp / "runs"), "--results", str(tmp / "results"), "--figures", str(tmp / "figures"), "--no-progress",
            *extra]


def _run(tmp: Path, *extra: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "experiments.table3", *_args(tmp, *extra)]
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return proc


def test_tiny_grid_writes_results_and_resumes(tmp_path):
    from fewt_policy import RECIPES
    from fewt_policy.train import native_bf16

    repo = tmp_path / "results"  # a repository of its own, for --commit
    for cmd in (["init", "-q", str(repo)], ["-C", str(repo), "config", "user.email", "t@example.org"],
                ["-C", str(repo), "config", "user.name", "t"], ["-C", str(repo), "commit", "-q", "--allow-empty",
                                                              "-m", "start"]):
        subprocess.run(["git", *cmd], check=True, capture_output=True)
    (repo / "staged.txt").write_text("not a result")
    subprocess.run(["git", "-C", str(repo), "add", "staged.txt"], check=True)
    first = _run(tmp_path, "--jobs", "2", "--commit")  # one cell per process, one thread each
    (study,) = [p for p in repo.iterdir() if p.name not in (".git", "staged.txt")]
    # each shard committed its own result and analysis, one commit each, and nothing else that was staged
    log = subprocess.run(["git", "-C", str(repo), "log", "--format=%s", "--name-only"], check=True,
                         capture_output=True, text=True).stdout
    assert log.count("table3 result: transfer_cube 120x160 ") == 2 and "staged.txt" not in log, log
    for preset in ("act", "fewt"):
        assert f"{study.name}/transfer_cube_120x160_{preset}_seed0.json" in log
        assert f"{study.name}/transfer_cube_120x160_{preset}_seed0.analysis.npz" in log
    assert sorted(p.name for p in (tmp_path / "runs" / study.name).glob("shard*.log")) == ["shard0.log", "shard1.log"]
    assert "shard 1:" in first.stderr
    assert study.name.startswith(RECIPES["cpu"].digest() + "-")  # a smoke run is never the study itself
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
        # the rollout's last stage, which the counts agree with
        assert len(r["episode_stages"]) == 1 and 0 <= r["episode_stages"][0] <= len(counts)
        assert counts == [int(r["episode_stages"][0] > i) for i in range(len(counts))]
        # a --jobs 2 shard: one process trained all 3 steps with one thread
        assert [(s["from_step"], s["to_step"], s["torch_threads"]) for s in r["train_segments"]] == [(0, 3, 1)]
    fewt = json.loads(files[1].read_text())
    assert fewt["alpha"] and all(len(v) >= 1 for v in fewt["alpha"].values())  # FE-EMA's alpha was logged
    assert json.loads(files[0].read_text())["alpha"] == {}  # ACT has no FE-EMA
    report = (study / "table3.md").read_text()
    assert "`act`" in report and "`fewt`" in report and "/ 86" in report  # beside the paper's ACT 86%
    assert "## Rollout by rollout" in report and "| transfer_cube | 120x160 | 0 | `act` vs `fewt` | 1 |" in report
    figs = {p.name.split("_")[0] for p in (tmp_path / "figures").iterdir()}
    assert {"alpha", "success", "gradcam", "layercam", "tsdwt"} <= figs
    _check_analyses(study, tmp_path / "data")

    mtimes = [f.stat().st_mtime_ns for f in files]
    again = _run(tmp_path)
    assert "2 done, 0 to run" in again.stderr
    assert [f.stat().st_mtime_ns for f in files] == mtimes
    plan = _run(tmp_path, "--plan").stdout
    assert plan.count("done") == 2 and "todo" not in plan

    # the weights gone (another machine): Fig. 3 and Fig. 7 are redrawn from the kept analyses alone
    shutil.rmtree(tmp_path / "runs")
    shutil.rmtree(tmp_path / "figures")
    table3 = _table3()

    table3.main(_args(tmp_path, "--report-only"))  # in this process: no second start-up of torch and MuJoCo
    figs = {p.name.split("_")[0] for p in (tmp_path / "figures").iterdir()}
    assert {"gradcam", "layercam", "tsdwt"} <= figs


def _check_analyses(study: Path, data: Path) -> None:
    """Each cell kept its Fig. 3 / Fig. 7 inputs: the recorded first frame of one episode, the same for ACT
    and FEWT (one training seed), maps of its size in [0, 1], and TS-DWT's tokens for FEWT only."""
    import h5py
    import numpy as np

    act, fewt = (np.load(study / f"transfer_cube_120x160_{p}_seed0.analysis.npz") for p in ("act", "fewt"))
    assert str(act["episode"]) == str(fewt["episode"])
    (episode,) = data.glob(f"*/{act['episode']}")
    with h5py.File(episode, "r") as f:
        camera = f.attrs["cameras"].split(",")[0]
        recorded = f[f"observations/images/{camera}"][0]
    for z in (act, fewt):
        assert np.array_equal(z["frame"], recorded)
        for method in ("gradcam", "layercam"):
            assert z[method].shape == recorded.shape[:2]
            assert z[method].min() >= 0 and z[method].max() <= 1
    assert "tsdwt_weights" not in act.files
    weights, before, after = (fewt[f"tsdwt_{k}"] for k in ("weights", "before", "after"))
    assert weights.shape == before.shape == after.shape and weights.ndim == 2


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state not in ("Z", "X")  # a zombie has stopped; only its exit status is left to collect


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc; the SIGKILL case needs Linux")
def test_stopping_the_runner_stops_its_shards(tmp_path):
    # An orphaned shard would go on training a cell that a rerun trains a second time into the same folder.
    cmd = [sys.executable, "-m", "experiments.table3", *_args(tmp_path, "--jobs", "2", "--steps", "5000")]
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    for sig in (signal.SIGTERM, signal.SIGKILL):  # kill <pid>; and a kill that leaves no time to clean up
        shutil.rmtree(tmp_path / "runs", ignore_errors=True)  # so config.json below marks this round's training
        log = tmp_path / f"runner_{sig.name}.log"
        with open(log, "w") as f:
            runner = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=f, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 300
        shards: list[int] = []
        while len(list((tmp_path / "runs").glob("*/transfer_cube_*/config.json"))) < 2 or len(shards) < 2:
            assert runner.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.5)
            shards = _shard_pids(tmp_path)
        os.kill(runner.pid, sig)  # both shards are training now
        runner.wait(timeout=120)
        deadline = time.monotonic() + 90
        while any(_alive(p) for p in shards) and time.monotonic() < deadline:
            time.sleep(0.5)
        assert not [p for p in shards if _alive(p)], f"shards left running after {sig.name} to the runner"


def _shard_pids(tmp: Path) -> list[int]:
    """The live ``--shard`` processes of a runner that works in ``tmp``, found by their command lines."""
    pids = []
    for p in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            argv = p.read_bytes()
        except OSError:  # a process that ended, or one of another user
            continue
        if b"--shard" in argv and str(tmp).encode() in argv and _alive(int(p.parent.name)):
            pids.append(int(p.parent.name))
    return pids


def test_a_finished_recipe_run_is_copied_not_trained_again(tmp_path):
    # experiments/cpu_recipe.py trains the same recipe, seed and TransferCube demonstrations as a
    # primary cell at the recipe's resolution: the cell takes its final weights (not the kept ones).
    import argparse

    table3 = _table3()

    from fewt_policy import RECIPES, make_policy
    from fewt_policy.checkpoint import save_checkpoint

    source = tmp_path / "recipe" / "act_seed0"
    policy = make_policy("act", "cpu")
    save_checkpoint(source / "last.safetensors", policy, step=RECIPES["cpu"].steps)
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
    save_checkpoint(source / "last.safetensors", policy, step=RECIPES["cpu"].steps - 1)
    assert table3.reuse_recipe_run(cell, args, tmp_path / "fresh") is None


def test_a_recipe_run_whose_weights_are_gone_is_imported_from_its_committed_result(tmp_path):
    # On a new machine experiments/cpu_recipe.py's runs are gone but its committed JSON files are not:
    # the cell takes that run's counts (same recipe digest, seed, data, rollout seeds and inference).
    import argparse

    table3 = _table3()

    from fewt_policy import RECIPES
    from fewt_policy.checkpoint import save_checkpoint

    study = RECIPES["cpu"].digest()
    recipe = tmp_path / "cpu_recipe" / study
    recipe.mkdir(parents=True)
    steps = RECIPES["cpu"].steps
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
    assert r["successes"] == 39 and r["commit"] == "d85aba4" and r["trained_by"] == "experiments/cpu_recipe.py"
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


def test_the_plan_prices_what_is_left_from_finished_cells_on_this_kind_of_cpu(tmp_path):
    # --plan: each unfinished cell's time left = its steps left x the finished cells' seconds per step
    # (same resolution, same CPU capability) + their rollout time; an unseen resolution is priced from the
    # recipe's one (training x STEP_COST, rollouts x the pixel ratio); a partly trained cell from its checkpoint.
    import torch

    table3 = _table3()

    from fewt_policy import make_policy
    from fewt_policy.checkpoint import save_checkpoint

    cap = torch.backends.cpu.get_cpu_capability()
    cells = table3.grid(tasks=("transfer_cube",), presets=("act", "fewt"), tiers=("primary", "resolution"), seeds=(0,))
    assert [c.name for c in cells] == ["transfer_cube_120x160_act_seed0", "transfer_cube_120x160_fewt_seed0",
                                       "transfer_cube_240x320_act_seed0", "transfer_cube_240x320_fewt_seed0"]

    def row(cell, seconds, capability):
        return {**table3.asdict(cell), "step": 12_000, "train_seconds": seconds, "eval_seconds": 120.0,
                "cpu_capability": capability, "trained_by": "benchmarks/table3.py"}

    rows = [row(cells[0], 2400.0, cap),  # 0.2 s/step here
            row(cells[2], 99_999.0, "another CPU")]  # finished, but not on this kind of CPU: not a basis
    save_checkpoint(tmp_path / cells[1].name / "last.safetensors", make_policy("act", "cpu"), step=6000)
    text = table3.plan(cells, cells[1:], rows, tmp_path, 12_000)
    lines = text.splitlines()
    assert lines[0] == "done  primary    transfer_cube_120x160_act_seed0"
    assert lines[1].endswith("fewt_seed0 (trained to step 6000 of 12000), about 22 min left")  # 6000 x 0.2 + 120 s
    pixels = 4  # 240x320 against 120x160: 12000 x 0.2 x 1.85 + 120 x 4 = 4920 s
    assert table3.STEP_COST[(240, 320)] == 1.85 and pixels * 120 + 12_000 * 0.2 * 1.85 == 4920
    assert lines[2].endswith("240x320_act_seed0, about 82 min left") and lines[3].endswith("about 82 min left")
    assert lines[4].startswith("time left, one cell at a time: about 3.1 h, from 1 finished cell")  # 11160 s
    assert cap in lines[4] and lines[4].endswith(", 1 at a time")

    # --jobs 2 prices from the cells trained two at a time (the old results say so by one torch thread),
    # each at its own wall-clock, and shares the sum between the two shards
    pair = [row(cells[0], 4800.0, cap) | {"torch_threads": 1}, row(cells[0], 4800.0, cap) | {"jobs": 2}]
    two = table3.plan(cells, cells[1:], rows + pair, tmp_path, 12_000, jobs=2).splitlines()
    assert two[1].endswith("(trained to step 6000 of 12000), about 42 min left")  # 6000 x 0.4 + 120 s
    assert two[-1].startswith("time left, 2 cells at a time (--jobs 2): about 3.0 h, from 2 finished cell")
    assert two[-1].endswith(", 2 at a time")  # (2520 + 2 x (12000 x 0.4 x 1.85 + 480)) / 2 = 10620 s
    alone = table3.plan(cells, cells[1:], rows, tmp_path, 12_000, jobs=2).splitlines()[-1]
    assert alone.startswith("time left, 2 cells at a time (--jobs 2): about 1.6 h")  # the alone pace, shared
    assert alone.endswith("(none of them trained 2 at a time)")
    assert table3.plan(cells, cells[3:], rows + pair, tmp_path, 12_000, jobs=2).splitlines()[-1].startswith(
        "time left, one cell at a time: about 1.4 h")  # one cell left trains alone, at the alone pace

    nothing = table3.plan(cells, cells, [], tmp_path, 12_000).splitlines()
    assert nothing[-1] == "time left: no finished cell of this runner to estimate it from"
    assert "min left" not in "\n".join(nothing)


def test_fig3_shows_the_rows_kept_for_one_seed_and_refuses_mismatched_frames(tmp_path):
    # Fig. 3 from kept analyses alone: the lowest seed with ACT and FEWT; without ACT (its analysis lost), the
    # lowest seed with FEWT and another row; analyses of one seed on different frames are an error.
    import numpy as np
    from matplotlib.image import imread

    table3 = _table3()

    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)

    def keep(preset, seed, frame=frame):
        cell = table3.Cell("insertion", (12, 16), preset, seed, "primary")
        arrays = {"episode": np.array("episode_3.hdf5"), "frame": frame,
                  **{m: rng.random((12, 16)).astype(np.float16) for m in table3.CAM_METHODS}}
        if preset == "fewt":
            arrays.update({f"tsdwt_{k}": rng.random((22, 8)).astype(np.float16)
                           for k in ("weights", "before", "after")})
        np.savez_compressed(table3.analysis_file(tmp_path, cell), **arrays)
        return table3.asdict(cell)

    rows = [keep("fewt", 0), keep("fe_ema_act", 0), keep("fewt", 1)]  # seed 0's act was never kept
    made = table3._analysis_figures("insertion", rows, tmp_path, "s", tmp_path / "figs")
    assert sorted(p.name for p in made) == ["gradcam_insertion_s.png", "layercam_insertion_s.png",
                                            "tsdwt_insertion_s.png"]
    one_pair = imread(made[0]).shape[1]
    rows += [keep("act", 1), keep("fe_ema_act", 1)]  # seed 1 has ACT and FEWT: it is the one shown, three rows
    made = table3._analysis_figures("insertion", rows, tmp_path, "s", tmp_path / "figs")
    assert imread(made[0]).shape[1] > one_pair  # frame + 3 maps is wider than frame + 2
    assert table3._analysis_figures("transfer_cube", rows, tmp_path, "s", tmp_path / "figs") == []

    rows.append(keep("act", 0, frame=255 - frame))
    with pytest.raises(ValueError, match="different frames"):
        table3._analysis_figures("insertion", rows, tmp_path, "s", tmp_path / "figs")


def test_fig3_of_the_ablation_rows_shows_every_row_kept_for_the_secondary_seed(tmp_path):
    # The secondary panel: every Table III row kept for the lowest seed with a secondary cell, in the table's
    # order, primary rows of that seed included and other seeds and resolutions left out; none for a task
    # without a secondary cell; one seed's analyses on different frames are an error here too.
    import numpy as np
    from matplotlib.image import imread

    table3 = _table3()
    rng = np.random.default_rng(1)
    frame = rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)

    def keep(preset, seed, tier, frame=frame):
        cell = table3.Cell("insertion", frame.shape[:2], preset, seed, tier)
        np.savez_compressed(table3.analysis_file(tmp_path, cell), episode=np.array("episode_3.hdf5"), frame=frame,
                            **{m: rng.random((12, 16)).astype(np.float16) for m in table3.CAM_METHODS})
        return table3.asdict(cell)

    rows = [keep("ts_dwt_act", 0, "secondary"), keep("act", 1, "primary")]
    assert table3._secondary_figures(rows[1:], tmp_path, "s", tmp_path / "figs") == []  # no secondary cell
    made = table3._secondary_figures(rows, tmp_path, "s", tmp_path / "figs")
    assert [p.name for p in made] == ["gradcam_insertion_secondary_s.png", "layercam_insertion_secondary_s.png"]
    one = imread(made[0]).shape[1]  # frame + 1 map: seed 1's ACT is not shown beside seed 0's cell
    big = frame.repeat(2, 0).repeat(2, 1)  # a 240x320-tier cell of the same seed: another resolution, not shown
    rows += [keep("ema_act", 0, "secondary"), keep("fewt", 0, "primary"), keep("fewt", 0, "resolution", frame=big)]
    made = table3._secondary_figures(rows, tmp_path, "s", tmp_path / "figs")
    three = imread(made[0]).shape[1]
    assert three > one
    assert list(table3._kept(tmp_path, rows, "insertion", 0, table3.ROWS)) == ["ema_act", "ts_dwt_act", "fewt"]

    rows.append(keep("ema_ts_dwt_act", 0, "secondary", frame=255 - frame))
    with pytest.raises(ValueError, match="training seed 0 show different frames"):
        table3._secondary_figures(rows, tmp_path, "s", tmp_path / "figs")


def test_the_per_cell_table_says_where_each_cell_trained():
    t3 = _table3()
    base = dict(tier="secondary", task="transfer_cube", image_size=[120, 160], preset="ema_act", seed=0, step=12000,
                stage_names=["touched", "transferred"], stage_counts={"touched": 50, "transferred": 40},
                successes=40, episodes=50, trained_by="benchmarks/table3.py")
    rows = [{**base, "train_seconds": 7800, "eval_seconds": 258, "cpu_capability": "AVX2", "bf16": False, "jobs": 1},
            {**base, "seed": 1, "train_seconds": 5400, "cpu_capability": "AVX512", "bf16": True, "torch_threads": 1},
            {**base, "seed": 2, "trained_by": "benchmarks/cpu_recipe.py"}]
    # trained over three processes: two shards of --jobs 2, then alone; then four alike, which say it once
    shard = dict(torch_threads=1, cpu_capability="AVX2", bf16=False)
    segments = [dict(shard, from_step=0, to_step=500), dict(shard, from_step=500, to_step=957),
                dict(shard, from_step=957, to_step=12000, torch_threads=2)]
    rows += [{**rows[0], "seed": 3, "train_segments": segments},
             {**rows[0], "seed": 4, "train_segments": [{**segments[-1], "from_step": 0}] * 2},
             {**rows[0], "seed": 5, "train_segments": [{"from_step": 0, "to_step": 300, "seconds": 100.0},
                                                       segments[-1]]}]
    lines = t3.per_cell_table(rows).splitlines()
    assert "| train min | rollout min | trained on |" in lines[0]
    # minutes from seconds; one thread and no `jobs` recorded: a --jobs 2 shard; nothing recorded: said so
    assert "| 130 | 4 | AVX2 fp32, alone |" in lines[2]
    assert "| 90 | ? | AVX512 bf16, 2 at once |" in lines[3]
    assert "| ? | ? | not recorded (cpu_recipe.py) |" in lines[4]
    assert "| 130 | 4 | AVX2 fp32, 2 at once to step 957; AVX2 fp32, alone |" in lines[5]
    assert "| 130 | 4 | AVX2 fp32, alone |" in lines[6]
    # a checkpoint from before segments were recorded says nothing of its first steps
    assert "| 130 | 4 | not recorded to step 300; AVX2 fp32, alone |" in lines[7]


def test_results_written_before_per_rollout_stages_get_them_from_their_evaluation_file(tmp_path, caplog):
    t3 = _table3()
    results, runs = tmp_path / "results", tmp_path / "runs"
    results.mkdir()
    names = ["touched", "lifted", "transfer attempted", "transferred"]
    stages = [4, 0, 2, 4, 1]  # seeds 10000-10004
    counts = {k: sum(s > i for s in stages) for i, k in enumerate(names)}
    base = dict(tier="secondary", task="transfer_cube", image_size=[120, 160], preset="ema_act", study="s",
                stage_names=names, stage_counts=counts, successes=2, episodes=5, eval_seeds=[10_000, 10_004])
    rows = [{**base, "seed": 0}, {**base, "seed": 1}, {**base, "seed": 2}, {**base, "seed": 3, "episode_stages": [1]}]
    per_episode = [{"seed": 10_000 + i, "max_stage": st} for i, st in enumerate(stages)]
    for row, episodes in zip(rows, [per_episode[::-1], [{**e, "max_stage": 4} for e in per_episode], None,
                                    per_episode]):
        cell = t3._cell(row)
        (results / f"{cell.name}.json").write_text(json.dumps(row))
        if episodes is not None:
            (runs / "s" / cell.name).mkdir(parents=True)
            seeds = [10_000 + i for i in range(5)]
            (runs / "s" / cell.name / "eval_s.json").write_text(json.dumps({"seeds": seeds, "per_episode": episodes}))
    with caplog.at_level("WARNING", logger="table3"):
        filled = t3.fill_episode_stages(t3.load_results(results), runs, results)
    # seed 0: listed in any order, put in seed order; seed 1's file disagrees with its counts; seed 2 has
    # none; seed 3 already had its stages
    assert [p.name for p in filled] == [f"{t3._cell(rows[0]).name}.json"]
    assert json.loads(filled[0].read_text())["episode_stages"] == stages
    assert "seed1" in caplog.text and "does not match the result" in caplog.text
    kept = {r["seed"]: r.get("episode_stages") for r in t3.load_results(results)}
    assert kept == {0: stages, 1: None, 2: None, 3: [1]}


def test_rows_of_one_seed_are_compared_rollout_by_rollout():
    t3 = _table3()
    base = dict(task="insertion", image_size=[120, 160], seed=0, eval_seeds=[10_000, 10_005],
                stage_names=["grasp", "lifted", "contact", "insert"])
    rows = [{**base, "preset": "fewt", "episode_stages": [4, 4, 4, 0, 3, 4]},
            {**base, "preset": "act", "episode_stages": [4, 3, 0, 4, 3, 2]},
            {**base, "preset": "ema_act"},  # written before rollouts were kept: left out
            {**base, "preset": "fe_ema_act", "seed": 1, "episode_stages": [4] * 6}]  # no other row of seed 1
    lines = t3.paired_table(rows).splitlines()
    assert len(lines) == 3  # header, rule, one pair
    # in Table III's order (act first): both succeed on 1 rollout, ACT alone on 1, FEWT alone on 3
    assert lines[2] == "| insertion | 120x160 | 0 | `act` vs `fewt` | 6 | 1 | 1 | 3 | 0.625 |"
    assert t3.paired_table(rows[2:]) == ""


def test_the_resolution_check_is_reported_beside_the_same_seeds_at_the_recipes_resolution():
    # TransferCube's primary rows at 240x320 beside the same rows at 120x160, pooled over the training seeds the
    # check ran (seed 1's 120x160 cell is left out), with Wilson intervals computed by scipy, independently.
    from scipy.stats import binomtest

    t3 = _table3()
    names = ["touched", "lifted", "transferred"]

    def row(preset, size, seed, counts, tier):
        return dict(task="transfer_cube", image_size=list(size), preset=preset, seed=seed, tier=tier, episodes=50,
                    stage_names=names, stage_counts=dict(zip(names, counts)))

    rows = [row("act", (120, 160), 0, (40, 30, 20), "primary"), row("act", (120, 160), 1, (10, 5, 1), "primary"),
            row("fewt", (120, 160), 0, (45, 35, 25), "primary"), row("ema_act", (120, 160), 0, (1, 1, 1), "secondary")]
    sizes = {"transfer_cube": (120, 160), "insertion": (120, 160)}
    assert t3.resolution_table(rows, sizes) == ""  # nothing at 240x320 yet: no section
    rows.append(row("act", t3.RESOLUTION_CHECK, 0, (48, 44, 33), "resolution"))
    lines = t3.resolution_table(rows, sizes).splitlines()
    assert lines[0] == "transfer_cube:" and lines[2] == "| preset | image | seeds | touched | lifted | transferred |"

    def pct(k):
        ci = binomtest(k, 50).proportion_ci(0.95, method="wilson")
        return f"{100 * k / 50:.0f} ({100 * ci.low:.0f}-{100 * ci.high:.0f})"

    assert lines[4:] == [
        f"| `act` | 120x160 | 0 | {pct(40)} / 97 | {pct(30)} / 90 | {pct(20)} / 86 |",
        f"| `act` | 240x320 | 0 | {pct(48)} / 97 | {pct(44)} / 90 | {pct(33)} / 86 |",
        f"| `fewt` | 120x160 | 0 | {pct(45)} / 100 | {pct(35)} / 98 | {pct(25)} / 98 |"]


def test_the_resolution_checks_figures_show_its_own_cells(tmp_path):
    # Fig. 3 and Fig. 7 of the 240x320 cells (not the 120x160 ones of the same seed), Fig. 6 with FE-EMA's alpha at
    # both resolutions in one plot once a 240x320 FE-EMA row has it; one seed's 240x320 analyses on different
    # frames are an error.
    import numpy as np
    from matplotlib.image import imread

    t3 = _table3()
    rng = np.random.default_rng(2)
    small = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    big = rng.integers(0, 256, (*t3.RESOLUTION_CHECK, 3), dtype=np.uint8)

    def keep(preset, tier, frame, alpha=()):
        cell = t3.Cell("transfer_cube", frame.shape[:2], preset, 0, tier)
        arrays = {"episode": np.array("episode_7.hdf5"), "frame": frame,
                  **{m: rng.random(frame.shape[:2]).astype(np.float16) for m in t3.CAM_METHODS}}
        if preset == "fewt":
            arrays.update({f"tsdwt_{k}": rng.random((22, 8)).astype(np.float16)
                           for k in ("weights", "before", "after")})
        np.savez_compressed(t3.analysis_file(tmp_path, cell), **arrays)
        return {**t3.asdict(cell), "alpha": {"model.backbone.layer4.feema": [list(a) for a in alpha]} if alpha else {}}

    rows = [keep("act", "primary", small), keep("fewt", "primary", small, [(0, 0.5), (100, 0.2)])]
    assert t3._resolution_figures(rows, tmp_path, "s", tmp_path / "figs") == []  # no 240x320 cell yet
    rows.append(keep("act", "resolution", big))
    made = t3._resolution_figures(rows, tmp_path, "s", tmp_path / "figs")
    # no alpha plot while no FE-EMA row at 240x320 has landed: it would show only the 120x160 runs
    assert [p.name for p in made] == ["gradcam_transfer_cube_240x320_s.png", "layercam_transfer_cube_240x320_s.png"]
    one = imread(made[0]).shape[1]  # frame + ACT's map at 240x320; the 120x160 maps are not in it
    rows.append(keep("fewt", "resolution", big, [(0, 0.5), (100, 0.7)]))
    made = t3._resolution_figures(rows, tmp_path, "s", tmp_path / "figs")
    assert [p.name for p in made][2:] == ["tsdwt_transfer_cube_240x320_s.png", "alpha_transfer_cube_240x320_s.png"]
    assert imread(made[0]).shape[1] > one
    assert list(t3._alpha_histories(rows, sized=True)) == ["fewt transfer_cube 120x160 seed 0",
                                                          "fewt transfer_cube 240x320 seed 0"]
    rows.append(keep("fe_ema_act", "resolution", 255 - big))
    with pytest.raises(ValueError, match="different frames"):
        t3._resolution_figures(rows, tmp_path, "s", tmp_path / "figs")


@pytest.mark.parametrize("size", [(120, 160), (240, 320), (121, 161), (97, 33)])
def test_the_reports_layer4_size_is_resnet18s(size):
    import timm
    import torch

    net = timm.create_model("resnet18", num_classes=0, global_pool="")
    with torch.no_grad():
        h, w = net(torch.zeros(1, 3, *size)).shape[2:]
    assert _table3().layer4(size) == f"{h}x{w}"


def test_full_scale_grid_is_the_papers_at_480x640():
    from fewt_policy import RECIPES

    t3 = _table3()
    try:
        t3.SCALE = "full"
        cells = t3.grid()
        assert {c.image_size for c in cells} == {(480, 640)} and {c.tier for c in cells} == {"primary", "secondary"}
        assert t3.study_id(None, 50, 50) == RECIPES["full"].digest() != RECIPES["cpu"].digest()
    finally:
        t3.SCALE = "cpu"
