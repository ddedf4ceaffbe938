"""The quickstart on a micro budget: every artifact of the report exists and is well formed; reruns resume."""

import json
import logging
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

from sim_tasks.seeds import TEST  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.mujoco]


def test_micro_quickstart_report_and_resume(tmp_path, caplog):
    from PIL import Image

    from fewt_policy.quickstart import QuickstartConfig, plan, quickstart
    from fewt_policy.train import native_bf16

    cfg = QuickstartConfig(budget_minutes=0.3, out=str(tmp_path / "qs"), workers=1, presets=("fewt", "act"),
                           progress=False)
    p = plan(cfg.budget_minutes, cfg.presets)
    res = quickstart(cfg)
    out = tmp_path / "qs"
    md = (out / "report.md").read_text()
    html = (out / "report.html").read_text()
    for section in ("What this run can and cannot show", "Success rates", "Training curves", "alpha",
                    "Grad-CAM", "Parameters and FLOPs", "Rollouts", "Full-scale commands", "Wilson interval"):
        assert section in md, section
    assert "<table>" in html and html.count("<img") == 3 + 2
    for fig in res["report"]["figures"]:
        img = np.asarray(Image.open(fig).convert("RGB"), dtype=np.float32)
        assert img.std() > 10 and img.shape[0] > 100
    gifs = res["report"]["gifs"]
    assert len(gifs) == 2 and all(Image.open(g).n_frames > 10 for g in gifs)
    for preset in ("act", "fewt"):
        result = json.loads((out / f"eval_{preset}.json").read_text())
        assert result["episodes"] == p.eval_episodes and result["seeds"] == TEST.first(2)[: p.eval_episodes]
        assert f"| {preset} |" in md
    assert res["train_act"]["step"] == res["train_fewt"]["step"] == p.steps
    assert "chunks of 100" in md and "120x160" in md  # the cpu recipe's inference and resolution
    # the precision the run used, not the recipe's wish (fp32 where the CPU has no native bf16)
    assert (", bf16)" in md) is native_bf16("cpu") and ("fp32 (this machine" in md) is not native_bf16("cpu")
    assert "**Goal**" in md and "not met" in md  # a micro run never reaches 60% of 20 rollouts

    # everything is done: a rerun skips every stage and rewrites no file
    written = {f: f.stat().st_mtime_ns for f in out.rglob("*") if f.is_file()}
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="fewt_policy.quickstart"):
        quickstart(cfg)
    stage_lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("[")]
    assert len(stage_lines) == 2 + 2 * len(cfg.presets), stage_lines
    assert all(line.endswith("done before, skipped") for line in stage_lines), stage_lines
    assert {f: f.stat().st_mtime_ns for f in out.rglob("*") if f.is_file()} == written
    # a stage whose record is gone runs again, and only it (the report here: an evaluation's stage would
    # roll out again)
    (out / "stages" / "report.json").unlink()
    again = quickstart(cfg)
    assert again["report"]["figures"] == res["report"]["figures"]
    rewritten = {f.relative_to(out) for f in out.rglob("*") if f.is_file() and f.stat().st_mtime_ns != written.get(f)}
    assert {Path("stages/report.json"), Path("report.md"), Path("report.html")} <= rewritten
    assert all(f.name.startswith("report.") or f.parts[0] == "figures" for f in rewritten), rewritten


def test_plan_fits_the_budget_and_trains_act_only_at_full_length():
    from fewt_policy import RECIPES
    from fewt_policy.quickstart import EVAL_S_PER_ROLLOUT, RECORD_S_PER_EPISODE, REPORT_S, TRAIN_S_PER_STEP, plan

    for budget in (5, 30, 60, 120):
        p = plan(budget)
        cost = (p.episodes * RECORD_S_PER_EPISODE + len(p.presets) * (p.steps * TRAIN_S_PER_STEP
                + p.eval_episodes * EVAL_S_PER_ROLLOUT) + REPORT_S)
        assert cost <= 60 * budget * 1.01, (budget, p, cost)
        assert p.presets[0] == "fewt"
        if "act" in p.presets:
            assert p.steps == RECIPES["cpu"].steps
    demo = plan(30)
    assert demo.presets == ("fewt",) and demo.eval_episodes >= 20 and demo.episodes == 50
    assert plan(120).presets == ("fewt", "act")


def test_report_reads_nothing_from_the_checkout_and_names_what_it_left_out():
    # The installed package must not depend on the repository's docs/ folder: presets a budget left
    # out are named, with a pointer to the results page, and every Table III preset is in the commands.
    import inspect

    from fewt_policy import RECIPES, TABLE_III, report

    assert "docs\" /" not in inspect.getsource(report) and "parents[1]" not in inspect.getsource(report)
    note = report._untrained_note(["act"])
    assert "`act`" in note and "docs/results.md" in note
    assert report._untrained_note([]) == ""
    commands = report._full_scale_commands()
    assert f"for p in {' '.join(TABLE_III)}; do" in commands and "--recipe full" in commands
    assert f"{RECIPES['full'].steps} steps" in commands and "--size 480x640" in commands


def test_steps_are_measured_on_the_machine_once_and_kept_on_resume(tmp_path):
    from fewt_policy import RECIPES
    from fewt_policy.quickstart import (
        CALIBRATION_START,
        CALIBRATION_STEPS,
        EVAL_S_PER_ROLLOUT,
        REPORT_S,
        QuickstartPlan,
        decide_steps,
    )

    def machine(seconds_per_step, calls=None, startup=5.0):
        def run(steps):  # a run's train_seconds: its slow start, then a steady rate
            if calls is not None:
                calls.append(steps)
            return {"step": steps, "train_seconds": startup + seconds_per_step * steps}
        return run

    p = QuickstartPlan(episodes=50, steps=6000, eval_episodes=20, presets=("fewt",))
    calls = []
    length = decide_steps(tmp_path, "fewt", p, 30, 300.0, 1, machine(0.5, calls))
    steps = length["steps"]
    assert calls == [CALIBRATION_START, CALIBRATION_STEPS]  # only the warm-up ran before the length was decided
    left = 1800 - 300 - 20 * EVAL_S_PER_ROLLOUT - REPORT_S
    # the steady rate (0.5 s) sizes what is left after the calibration's real time (startup included)
    assert steps == int(CALIBRATION_STEPS + (left - (5.0 + 0.5 * CALIBRATION_STEPS)) / 0.5)
    assert 5.0 + 0.5 * steps == pytest.approx(left, abs=0.5)  # the run ends when the budget says
    # and where the machine slows down after the calibration, the deadline ends it there instead
    assert length["max_train_seconds"] == pytest.approx(left)
    # a resumed quickstart keeps its schedule and deadline, whatever this machine measures now
    assert decide_steps(tmp_path, "fewt", p, 30, 0.0, 1, machine(0.1)) == length
    # two runs still to train share what is left; the recipe's length caps a fast machine
    two = decide_steps(tmp_path / "two", "fewt", p, 30, 300.0, 2, machine(0.5))
    assert 5.0 + 0.5 * two["steps"] == pytest.approx(left / 2, abs=0.5)
    assert two["max_train_seconds"] == pytest.approx(left / 2)
    assert decide_steps(tmp_path / "fast", "fewt", p, 600, 0.0, 1, machine(0.01))["steps"] == RECIPES["cpu"].steps
    tiny = QuickstartPlan(episodes=2, steps=50, eval_episodes=2, presets=("fewt",))
    assert decide_steps(tmp_path / "tiny", "fewt", tiny, 1, 0.0, 1, lambda s: pytest.fail("calibrated")) == {
        "steps": 50, "max_train_seconds": None}
