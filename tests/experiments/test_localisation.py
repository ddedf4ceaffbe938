"""The localisation study: its labels are where the objects are in the rendered image, and a tiny
study runs, resumes and reports."""

import json

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytestmark = [pytest.mark.slow, pytest.mark.mujoco]


@pytest.mark.parametrize("task, colour", [("transfer_cube", 0), ("insertion", 2)])
def test_projected_centres_are_on_the_objects_in_the_rendered_frame(task, colour):
    # TransferCube's cube is red, Insertion's socket blue: the centroid of those pixels must lie within
    # a few pixels of the projected centre (the label), independently of our projection code.
    from experiments.localisation import render_frames

    arrays = render_frames(task, range(3), (120, 160), progress=False)
    k = 0 if task == "transfer_cube" else 1  # insertion: peg, socket
    for frame, centres in zip(arrays["frames"], arrays["centres"]):
        f = frame.astype(int)
        mask = (f[..., colour] > 120) & (f[..., colour] > f[..., (colour + 1) % 3] + 60) & (
            f[..., colour] > f[..., (colour + 2) % 3] + 60)
        assert mask.sum() > 5, "the object is not in view"
        rows, cols = np.nonzero(mask)
        assert abs(cols.mean() - centres[k, 0]) < 4 and abs(rows.mean() - centres[k, 1]) < 4, (
            (cols.mean(), rows.mean()), centres[k])


def test_a_tiny_study_runs_resumes_and_reports(tmp_path):
    from experiments import localisation as loc

    cfg = dict(tasks=("transfer_cube",), blocks=("none", "fcanet"), seeds=(0,), train_frames=8, test_frames=4,
               image_size=(64, 80), steps=4, batch_size=4, save_every=2, data=str(tmp_path / "data"),
               runs=str(tmp_path / "runs"), results=str(tmp_path / "results"), progress=False)
    done = loc.run(loc.LocalisationConfig(**cfg))
    assert [r["block"] for r in done] == ["none", "fcanet"]
    files = sorted((tmp_path / "results").glob("*/*.json"))
    assert len(files) == 2 and all(json.loads(f.read_text())["test_error_px"] > 0 for f in files)
    assert loc.run(loc.LocalisationConfig(**cfg)) == []  # finished runs are skipped
    text = loc.report(tmp_path / "results")
    assert "| none | 1 |" in text and "| fcanet | 1 |" in text
    from PIL import Image

    figure = Image.open(loc.plot(tmp_path / "results", tmp_path / "localisation.png"))
    assert [p["title"] for p in json.loads(figure.info["Description"])] == [
        "transfer_cube: mean and 95% t interval over seeds (n)"]
    assert loc.plot(tmp_path / "nothing", tmp_path / "none.png") is None and not (tmp_path / "none.png").exists()
    # a run stopped after its checkpoint at step 2 continues from there to the same result
    stopped = loc.LocalisationConfig(**{**cfg, "blocks": ("none",), "results": str(tmp_path / "r2"),
                                        "runs": str(tmp_path / "runs2"), "steps": 4})
    first = loc.run_one(stopped, "transfer_cube", "none", 0)
    again = loc.run_one(stopped, "transfer_cube", "none", 0)  # resumes at step 2 from the checkpoint
    assert again["test_error_px"] == pytest.approx(first["test_error_px"], rel=1e-5)


def test_interval_over_seeds_is_scipys_t_interval_and_reads_with_a_negative_bound():
    from scipy import stats

    from experiments import localisation as loc

    errors = [0.17, 0.14]  # two seeds: the lower bound is below zero
    low, high = stats.t.interval(0.95, len(errors) - 1, loc=np.mean(errors), scale=stats.sem(errors))
    assert low < 0
    assert loc._t_interval(errors) == f"{np.mean(errors):.2f} ({low:.2f} to {high:.2f})"
    assert loc._t_interval([0.12]) == "0.12 (one seed)"
