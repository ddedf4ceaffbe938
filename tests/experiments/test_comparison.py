"""experiments.comparison: a tiny study end to end (own demonstrations, dev curve, test rollouts), a
rerun that skips, and the report's numbers recomputed from the per-rollout records."""

import json
import math

import numpy as np
import pytest

from experiments import comparison
from experiments.common import data_digest
from experiments.comparison_report import (
    curve_title,
    effects,
    headline,
    main_table,
    paper_table,
    plot_cams,
    replace_block,
    report,
    time_to_threshold,
)
from fewt_policy import stats
from sim_tasks.seeds import DEV, TEST, TRAIN, demo_seeds


def _cfg(tmp_path, **kw):
    base = dict(seeds=[2], presets=["act"], steps=2, keep_every=1, demos=2, dev_episodes=1,
                test_episodes=1, workers=1, data_root=str(tmp_path / "data"), runs=str(tmp_path / "runs"),
                results=str(tmp_path / "results"), progress=False)
    return comparison.ComparisonConfig(**{**base, **kw})


@pytest.mark.slow
@pytest.mark.mujoco
def test_tiny_study_records_every_rollout_and_skips_on_rerun(tmp_path):
    cfg = _cfg(tmp_path)
    assert cfg.study() != comparison.ComparisonConfig().study()  # a smoke run never mixes with the real study
    done = comparison.run(cfg)
    assert [(r["preset"], r["seed"]) for r in done] == [("act", 2)]
    for r in done:
        saved = json.loads(comparison.result_path(cfg, r["preset"], 2).read_text())
        assert saved["test"] == r["test"]
        # the run's own demonstrations, from its block of the training range (one folder per seed, every preset's)
        assert all(s in demo_seeds(2) for s in saved["data_seeds"]) and len(saved["data_seeds"]) == 2
        assert [c["step"] for c in saved["dev_curve"]] == [1, 2]
        for c in saved["dev_curve"]:
            assert [ro["seed"] for ro in c["rollouts"]] == [DEV.start] and c["seed_range"] == "dev"
        rollouts = saved["test"]["rollouts"]
        assert [ro["seed"] for ro in rollouts] == TEST.first(1) and saved["test"]["seed_range"] == "test"
        assert saved["test"]["successes"] == sum(ro["success"] for ro in rollouts)
        assert saved["cpu"] and saved["bf16"] in (True, False) and saved["step"] == 2
        assert saved["data_digest"] == data_digest(comparison.run_data_folder(*comparison._data_args(cfg, 2)))
    # the run's LayerCAM, on a frame of its own demonstrations (2 of them: the last, episode 1)
    (cam,) = comparison.load_cams(comparison.result_path(cfg, "act", 2).parent)
    assert (cam["preset"], cam["seed"], cam["step"], cam["episode"]) == ("act", 2, 2, "episode_1.hdf5")
    assert cam["image"].dtype == np.uint8 and cam["image"].shape == (*cam["heat"].shape, 3)
    assert cam["image"].std() > 10 and cam["heat"].min() >= 0 and cam["heat"].max() <= 1
    mtimes = {p: p.stat().st_mtime_ns for p in (tmp_path / "results").rglob("*.json")}
    assert comparison.run(cfg) == []
    assert {p: p.stat().st_mtime_ns for p in (tmp_path / "results").rglob("*.json")} == mtimes


@pytest.mark.slow
@pytest.mark.mujoco
def test_the_protocol_runs_on_insertion_with_a_lever(tmp_path):
    from experiments.insertion import Lever

    # one step, so one development rollout: the tiny TransferCube study above checks the curve's steps
    lever = Lever(demos=1, steps=1, cameras=("top", "right_wrist"))
    cfg = _cfg(tmp_path, task="insertion", lever=lever, demos=50, steps=None)
    assert (cfg.demos, cfg.steps, cfg.kept_steps()) == (1, 1, [1])
    (r,) = comparison.run(cfg)
    assert r["task"] == "insertion" and r["lever"] == lever.definition()
    assert r["policy_config"]["cameras"] == ["top", "right_wrist"]
    (cam,) = comparison.load_cams(comparison.result_path(cfg, "act", 2).parent)
    assert cam["camera"] == "top" and cam["heat"].shape == cam["image"].shape[:2]
    from sim_tasks.tasks import make_task

    assert r["test"]["stage_names"] == list(make_task("insertion").stage_names)
    # its own study, never the published TransferCube one
    assert cfg.study() not in (comparison.ComparisonConfig().study(), _cfg(tmp_path, task="insertion").study())


def test_config_refuses_bad_values(tmp_path):
    with pytest.raises(ValueError, match="unknown presets"):
        _cfg(tmp_path, presets=["nope"])
    with pytest.raises(ValueError, match="run must be an int"):
        _cfg(tmp_path, seeds=[len(TRAIN)])
    with pytest.raises(ValueError, match="dev_episodes must be a positive int"):
        _cfg(tmp_path, dev_episodes=0)
    assert comparison.ComparisonConfig(steps=None).kept_steps() == [3000, 6000, 9000, 12000]
    with pytest.raises(ValueError, match="unknown task"):
        _cfg(tmp_path, task="nope")
    from experiments.insertion import LEVERS

    with pytest.raises(ValueError, match="the lever's"):
        _cfg(tmp_path, lever=LEVERS["wrists"], demos=3)


STAGES = {"transfer_cube": ["touched", "lifted", "transfer attempted", "transferred"],
          "insertion": ["grasp", "lifted", "contact", "insert"]}


def _row(preset, seed, successes, dev=(0.5, 0.9), task="transfer_cube", stages=None):
    """A result with ``successes`` (bools) as its test rollouts; a failure reached ``stages[i]`` (default 1)."""
    rollouts = [{"seed": TEST.start + i, "max_stage": 4 if ok else (stages[i] if stages else 1), "success": ok}
                for i, ok in enumerate(successes)]
    curve = [{"step": 3000 * (i + 1), "train_seconds": 600.0 * (i + 1), "episodes": 10, "successes": round(10 * v)}
             for i, v in enumerate(dev)]
    return {"preset": preset, "seed": seed, "task": task,
            "test": {"episodes": len(successes), "successes": sum(successes), "rollouts": rollouts,
                     "stage_names": STAGES[task]},
            "dev_curve": curve, "train_seconds": 2400.0, "cpu": "AVX2 only", "bf16": False}


def test_curve_title_names_the_study_task_and_its_lever():
    # the published TransferCube study has no lever; an Insertion study says its task and its lever
    assert curve_title([_row("act", 1, [True])]).startswith("TransferCube, cpu recipe: ")
    rows = [{**_row(p, 1, [True], task="insertion"), "lever": {"demos": 200, "cameras": ["top"], "steps": 36000,
                                                              "overrides": {}}} for p in ("act", "fewt")]
    title = curve_title(rows)
    assert title.startswith("Insertion, cpu recipe (cameras top, demos 200, steps 36000): ")
    assert "TransferCube" not in title and "overrides" not in title and title.endswith("(10 dev rollouts per point)")
    rows[1]["lever"] = {"demos": 50}
    assert "(several levers)" in curve_title(rows)


def test_report_recomputes_from_the_rollouts():
    act = [[True] * 5 + [False] * 5, [True] * 6 + [False] * 4]
    fewt = [[True] * 8 + [False] * 2, [True] * 7 + [False] * 3]
    rows = [_row("act", s, a) for s, a in zip((1, 2), act)] + [_row("fewt", s, f, dev=(0.8, 1.0))
                                                              for s, f in zip((1, 2), fewt)]
    table = main_table(rows)
    assert "| act | 2 | 11/20 |" in table and "| fewt | 2 | 15/20 |" in table and "AVX2 only, fp32" in table
    _, found = effects(rows)
    (e,) = found
    # fewt succeeds wherever act does, plus 4 seeds: McNemar on (0 only-act, 4 only-fewt) = 2 * 0.5^4
    assert e["discordant"] == (0, 4) and e["mcnemar"] == pytest.approx(2 * 0.5 ** 4)
    assert e["fisher"] == pytest.approx(stats.fisher_exact(11, 20, 15, 20))
    assert e["bootstrap"].estimate == pytest.approx(0.2) and e["per_seed"] == pytest.approx([0.3, 0.1])
    assert time_to_threshold(rows[0]) == (6000, 20.0) and time_to_threshold(rows[2]) == (3000, 10.0)
    text = report(rows)
    assert "fewt − act" in text and "6000 steps, 20 min" in text and "3000 steps, 10 min" in text
    assert not math.isnan(e["bootstrap"].low)
    line = headline(rows, 5)
    assert line.startswith("Training runs finished, of 5 per preset: act 2, fewt 2.") and "`fewt` 15/20, 75%" in line
    assert "fewt − act: +20 points" in line and "AVX2 only, fp32" in line
    assert headline([], 5) == "no run has finished yet."
    assert headline(rows, None).startswith("Training runs finished per preset: act 2, fewt 2.")


def test_the_paper_table_pools_each_stage_over_seeds_beside_the_papers_percent():
    from experiments.paper import PAPER

    # Insertion, two act seeds of 4 rollouts: seed 1 inserts once, its failures stop at grasp, lifted
    # and contact; seed 2 inserts twice and its failures stop at contact. Grasp is 8/8, contact 6/8, insert 3/8.
    rows = [_row("act", 1, [True, False, False, False], task="insertion", stages=[4, 1, 2, 3]),
            _row("act", 2, [True, True, False, False], task="insertion", stages=[4, 4, 3, 3])]
    lines = paper_table(rows).splitlines()
    assert lines[0] == ("| preset | training seeds | grasp: ours / paper | contact: ours / paper | "
                        "insert: ours / paper |")
    grasp, contact, insert = PAPER["act"][3:]  # Table III's Insertion columns for the ACT baseline
    assert lines[2] == (f"| act | 2 | 100% (68-100) / {grasp} | 75% (41-93) / {contact} | "
                        f"38% (14-69) / {insert} |")
    assert paper_table([{**rows[0], "task": "other"}]) == "(the paper's Table III has no other)"
    with pytest.raises(ValueError, match="one task"):
        paper_table([rows[0], _row("act", 3, [True])])


def test_a_study_other_than_the_published_one_writes_its_own_block_only(tmp_path, monkeypatch):
    results = tmp_path / "docs" / "results.md"
    results.parent.mkdir()
    readme = "<!-- comparison-headline -->\nheadline\n<!-- /comparison-headline -->\n"
    results.write_text("# Results\n\n<!-- comparison-report -->\npublished\n<!-- /comparison-report -->\n")
    (tmp_path / "README.md").write_text(readme)
    monkeypatch.setattr(comparison, "ROOT", tmp_path)
    folder = tmp_path / comparison.ComparisonConfig().results / "insertion-study"
    folder.mkdir(parents=True)
    row = {**_row("act", 1, [True, False], task="insertion"), "study": "insertion-study", "train_seconds": 60.0}
    (folder / "act_seed1.json").write_text(json.dumps(row))
    assert not comparison.published(folder)
    comparison.write_report(folder, comparison.planned_seeds(folder))
    page = results.read_text()
    # the published study's block and README are untouched; the new study's block is added, headline first
    assert "<!-- comparison-report -->\npublished\n<!-- /comparison-report -->" in page
    assert (tmp_path / "README.md").read_text() == readme
    block = page.split("<!-- comparison-report-insertion-study -->\n")[1].split("<!-- /comparison-report-insertion")[0]
    assert "### Comparison study `insertion-study`" in page
    assert block.startswith("Training runs finished per preset: act 1.") and "| act | 1 | 1/2 |" in block
    assert (tmp_path / "docs" / "figures" / "comparison_insertion-study.png").exists()
    # a rerun rebuilds the block in place
    comparison.write_report(folder, None)
    assert results.read_text() == page


def test_the_layercam_figure_has_a_row_per_seed_and_marks_a_missing_map(tmp_path):
    from PIL import Image

    rng = np.random.default_rng(0)

    def cam(preset, seed):
        return {"preset": preset, "seed": seed, "method": "layercam", "frame": 60, "episode": "episode_3.hdf5",
                "image": rng.integers(0, 256, (12, 16, 3), dtype=np.uint8), "heat": rng.random((12, 16))}

    # seed 3's fewt has no map (its checkpoint was on another machine); fe_ema_act has none at all
    cams = [cam("fewt", 2), cam("act", 3), cam("act", 2)]
    rows = [_row("act", 2, [True, False]), _row("fewt", 2, [True, True])]
    out = plot_cams(cams, rows, tmp_path / "cams.png")
    titles = [p["title"] for p in json.loads(Image.open(out).info["Description"])]
    assert titles == ["seed 2, camera frame", "seed 2, act (1/2): LayerCAM", "seed 2, fewt (2/2): LayerCAM",
                      "seed 3, camera frame", "seed 3, act: LayerCAM", "seed 3, fewt: no map"]


def test_one_training_seed_is_never_a_verdict():
    # One seed's interval holds the rollouts' noise only: a clear difference there is no verdict on
    # the presets, whose spread between training runs is what the study measures.
    rows = [_row("act", 1, [True] * 5 + [False] * 15), _row("fewt", 1, [True] * 19 + [False])]
    text, (e,) = effects(rows)
    assert e["bootstrap"].resolved  # the rollouts alone would call it
    assert "not judged: one training seed" in text and "| resolved |" not in text
    assert "not judged: one training seed" in headline(rows, 5)


def test_a_verdict_needs_the_t_interval_over_seeds_to_agree_with_the_bootstrap():
    # Three seeds, fewt ahead on each (+50, +5 and +45 points, fewt succeeding wherever act does):
    # resampling three seeds keeps every draw above 0, but three differences this far apart hold 0
    # in the t interval (4.3 standard errors wide at 2 degrees of freedom).
    def outcomes(k):
        return [True] * k + [False] * (20 - k)

    pairs = {1: (5, 15), 2: (10, 11), 3: (5, 14)}
    rows = [_row(p, s, outcomes(k)) for s, ks in pairs.items() for p, k in zip(("act", "fewt"), ks)]
    text, (e,) = effects(rows)
    assert e["bootstrap"].resolved and not e["t"].resolved
    assert "not resolved: the bootstrap excludes 0, the t interval over seeds does not" in text
    assert "| resolved |" not in text and "the t interval over seeds does not" in headline(rows, 5)
    # its power is the t test's over seeds (stats.t_power, held to the power tables in test_stats):
    # at 3 seeds with the differences' sd of 0.2466 only +-81 points are detected 80% of the time, and
    # the observed +33 points need 7 seeds
    assert "3 seeds detect ±81 points at 80% power; ~7 seeds for this effect" in text
    # the same differences, close together, resolve under both
    rows = [_row(p, s, outcomes(k)) for s, ks in {1: (5, 14), 2: (6, 14), 3: (5, 13)}.items()
            for p, k in zip(("act", "fewt"), ks)]
    text, (e,) = effects(rows)
    assert e["bootstrap"].resolved and e["t"].resolved and "| resolved |" in text


def test_replace_block_needs_exactly_one_block():
    assert replace_block("a <!-- x -->old<!-- /x --> b", "x", "new") == "a <!-- x -->\nnew\n<!-- /x --> b"
    with pytest.raises(ValueError, match="expected one"):
        replace_block("no block here", "x", "new")


def test_the_localisation_studys_defaults_are_valid_and_its_seeds_disjoint():
    from experiments.localisation import TEST_FRAMES_START, TRAIN_FRAMES_START, LocalisationConfig
    from sim_tasks.seeds import TEST, TRAIN, demo_seeds

    cfg = LocalisationConfig()  # raises if its frames ran past their seed ranges
    train = range(TRAIN_FRAMES_START, TRAIN_FRAMES_START + cfg.train_frames)
    assert train.start in TRAIN and train[-1] in TRAIN
    assert not set(train) & {s for k in range(1, 6) for s in range(demo_seeds(k).start, demo_seeds(k).stop)}
    test = range(TEST_FRAMES_START, TEST_FRAMES_START + cfg.test_frames)
    assert test.start in TEST and test[-1] in TEST and TEST.start + 100 <= TEST_FRAMES_START  # past the rollouts
    assert cfg.blocks[0] == "none" and len(cfg.blocks) == 8


def test_the_data_digest_tells_changed_trajectories_from_changed_images(tmp_path):
    import shutil

    import h5py

    from tests.fewt_policy.episodes import write_episodes

    data = write_episodes(tmp_path / "a", n=2, length=8, size=(16, 16))
    before = data_digest(data)
    shutil.copytree(data, tmp_path / "copy")
    assert data_digest(tmp_path / "copy") == before  # a copy of the same demonstrations, as on another machine
    with h5py.File(tmp_path / "copy" / "episode_1.hdf5", "r+") as f:
        f["observations/images/top"][3, 0, 0, 0] += 1  # one pixel: the renderer differed
    changed = data_digest(tmp_path / "copy")
    assert changed["trajectories"] == before["trajectories"] and changed["images"] != before["images"]
    with h5py.File(tmp_path / "copy" / "episode_0.hdf5", "r+") as f:
        f["action"][5, 2] += 1e-6  # one joint target, barely: the scene differed
    assert data_digest(tmp_path / "copy")["trajectories"] != before["trajectories"]
    assert data_digest(write_episodes(tmp_path / "b", n=2, length=8, size=(16, 16), seed=1)) != before


def test_the_report_says_which_seeds_trained_on_the_same_demonstrations():
    from experiments.comparison_report import demonstrations_check

    def row(preset, seed, trajectories=None, images="i"):
        digest = {"trajectories": trajectories, "images": images} if trajectories else None
        return {**_row(preset, seed, [True]), "data_digest": digest}

    rows = [row("act", 1), row("fewt", 1),  # from before the digests: unchecked
            row("act", 2, "t"), row("fewt", 2, "t"), row("fe_ema_act", 2),
            row("act", 3, "t"), row("fewt", 3, "t", images="other"),
            row("act", 4, "t"), row("fewt", 4, "u"), row("act", 5, "t")]
    lines = demonstrations_check(rows).splitlines()
    assert lines[0] == "- seed 1: not checked (digests kept by 0 of its 2 runs)"
    assert lines[1] == ("- seed 2: act, fewt trained on identical demonstrations; "
                        "fe_ema_act not checked (no digest kept)")
    assert "seed 3: act, fewt trained on the same trajectories; the rendered images differ" in lines[2]
    assert "seed 4: **act, fewt trained on different trajectories**: the pairing does not hold" in lines[3]
    assert lines[4] == "- seed 5: one run so far (act), nothing to compare"
