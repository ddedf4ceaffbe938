"""experiments.insertion: a tiny lever study end to end (wrist cameras recorded and fed to the policy,
development rollouts only), a rerun that skips, and the lever checks."""

import json

import pytest

from experiments import insertion
from experiments.insertion import InsertionConfig, Lever
from sim_tasks.seeds import DEV, demo_seeds


def _cfg(tmp_path, **kw):
    tiny = {"wrists": Lever(demos=1, steps=2, cameras=("top", "left_wrist"))}
    base = dict(levers=["wrists"], seed=2, dev_episodes=1, workers=1, data_root=str(tmp_path / "data"),
                runs=str(tmp_path / "runs"), results=str(tmp_path / "results"), progress=False, levers_table=tiny)
    return InsertionConfig(**{**base, **kw})


@pytest.mark.slow
@pytest.mark.mujoco
def test_tiny_lever_study_trains_on_its_cameras_and_skips_on_rerun(tmp_path):
    cfg = _cfg(tmp_path)
    (done,) = insertion.run(cfg)
    saved = json.loads(insertion.result_path(cfg, "wrists").read_text())
    assert saved["dev"] == done["dev"] and saved["step"] == 2 and saved["task"] == "insertion"
    assert saved["policy_config"]["cameras"] == ["top", "left_wrist"]
    assert saved["definition"] == {"demos": 1, "cameras": ["top", "left_wrist"], "steps": 2, "overrides": {}}
    assert all(s in demo_seeds(2) for s in saved["data_seeds"])
    assert [r["seed"] for r in saved["dev"]["rollouts"]] == [DEV.start] and saved["dev"]["seed_range"] == "dev"
    assert saved["dev"]["successes"] == sum(r["success"] for r in saved["dev"]["rollouts"])
    assert "| `wrists` | act | 2 | 1 | top+left_wrist | 2 |" in insertion.report([saved])
    mtime = insertion.result_path(cfg, "wrists").stat().st_mtime_ns
    assert insertion.run(cfg) == [] and insertion.result_path(cfg, "wrists").stat().st_mtime_ns == mtime


def test_a_changed_lever_is_a_new_result_and_bad_levers_are_refused(tmp_path):
    a = _cfg(tmp_path)
    b = _cfg(tmp_path, levers_table={"wrists": Lever(demos=2, steps=2, cameras=("top", "left_wrist"))})
    assert insertion.result_path(a, "wrists") != insertion.result_path(b, "wrists")
    assert Lever(note="x").digest() == Lever(note="y").digest()  # the note is not part of the result
    with pytest.raises(ValueError, match="cameras"):
        Lever(cameras=("top", "nope"))
    with pytest.raises(ValueError, match="must not set cameras"):
        Lever(overrides={"cameras": ["top"]})
    with pytest.raises(ValueError, match="unknown levers"):
        _cfg(tmp_path, levers=["nope"])
    with pytest.raises(ValueError, match="demos"):
        Lever(demos=0)
    assert set(insertion.LEVERS) >= {"baseline", "top_zoom", "demos_200", "steps_36k", "wrists", "shift_2", "crop_90"}
    with pytest.raises(ValueError, match="image_crop"):
        Lever(overrides={"image_crop": (121, 144)})  # larger than the recipe's 120x160


def test_the_report_pairs_each_lever_with_the_baseline_on_the_same_seeds():
    from scipy.stats import binomtest

    def row(lever, outcomes, seed=1):
        rollouts = [{"seed": DEV.start + i, "max_stage": 4 * ok, "success": ok} for i, ok in enumerate(outcomes)]
        return {"lever": lever, "preset": "act", "seed": seed, "step": 10, "train_seconds": 60.0, "cpu": "AVX2 only",
                "bf16": False, "definition": Lever().definition(),
                "dev": {"episodes": len(outcomes), "successes": sum(outcomes), "success_ci95": (0.1, 0.9),
                        "stage_names": ["grasp", "insert"], "stage_success_rates": {"grasp": 0.5, "insert": 0.5},
                        "rollouts": rollouts}}

    base = [True] * 3 + [False] * 9
    lever = [False] * 3 + [True] * 8 + [False]  # inserts 8 the baseline missed, misses its 3
    text = insertion.report([row("baseline", base), row("demos_200", lever), row("wrists", lever, seed=2)])
    p = binomtest(8, 11, 0.5).pvalue
    assert f"| 8 vs 3, p = {p:.2g} |" in text
    baseline_line, = [line for line in text.splitlines() if line.startswith("| `baseline`")]
    wrists_line, = [line for line in text.splitlines() if line.startswith("| `wrists`")]
    assert "| - |" in baseline_line and "| - |" in wrists_line  # no baseline of run 2 to pair with
