"""Analysis: FLOPs table, Grad-CAM, alpha, TS-DWT and success-rate figures (files, panels, not blank)."""

import json

import numpy as np
import pytest

pytest.importorskip("pytorch_grad_cam")
pytest.importorskip("matplotlib")

from fewt_policy.analysis import (  # noqa: E402
    alpha_history,
    format_cost_table,
    gradcam_maps,
    gradcam_panel,
    plot_alpha,
    plot_seed_spread,
    plot_success_distributions,
    plot_training_curves,
    plot_tsdwt_attention,
    policy_costs,
    tsdwt_attention,
)
from fewt_policy.dataset import EpisodeDataset, list_episodes  # noqa: E402
from fewt_policy.train import TrainConfig, load_policy, train  # noqa: E402
from tests.fewt_policy.episodes import TINY, write_episodes  # noqa: E402


def _figure(path):
    from PIL import Image

    img = Image.open(path)
    panels = json.loads(img.info["Description"])
    pixels = np.asarray(img.convert("RGB"), dtype=np.float32)
    assert pixels.std() > 10, f"{path} looks blank"
    return panels


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("analysis")
    data = write_episodes(root / "data", n=3, length=24, size=(64, 64))
    for preset in ("act", "fewt"):
        train(TrainConfig(data=str(data), preset=preset, steps=6, out=str(root / preset), log_every=2, val_every=3,
                          save_every=6, progress=False, tensorboard=False, batch_size=2,
                          overrides=dict(TINY, lr=1e-3, lr_backbone=1e-3)))
    act, fewt = load_policy(root / "act" / "last.safetensors"), load_policy(root / "fewt" / "last.safetensors")
    sample = EpisodeDataset(list_episodes(data), fewt.config)[(0, 5)]
    obs = {"qpos": sample["qpos"][None], "images": sample["images"][None]}
    return root, act, fewt, obs


def test_flops_table_matches_block_costs():
    rows = policy_costs(["act", "ema_act", "fe_ema_act"], image_size=(480, 640))
    table = format_cost_table(rows, (480, 640))
    assert "| ema_act |" in table and "+2,624" in table and "+5,489" in table
    act, ema, feema = rows
    assert act.uncounted == {}  # every operator of the policy is counted
    assert feema.flops - act.flops < ema.flops - act.flops  # Table I's ordering


def test_gradcam_map_and_panel(runs, tmp_path):
    root, act, fewt, obs = runs
    heat = gradcam_maps(fewt, obs)
    assert heat.shape == (64, 64) and heat.min() >= 0 and heat.max() <= 1
    joint = gradcam_maps(fewt, obs, target=3)
    assert joint.shape == (64, 64)
    with pytest.raises(ValueError, match="joint index 20"):
        gradcam_maps(fewt, obs, target=20)
    panels = _figure(gradcam_panel([("ACT", act), ("FEWT", fewt)], obs, tmp_path / "cam.png"))
    assert [p["title"].split(":")[0] for p in panels] == ["camera frame", "ACT", "FEWT"]


def test_alpha_curves_and_tsdwt_figures(runs, tmp_path):
    root, act, fewt, obs = runs
    hist = alpha_history(root / "fewt")
    assert list(hist) == ["model.backbone.layer4.feema"]
    steps, values = hist["model.backbone.layer4.feema"]
    assert steps.tolist() == [2, 4, 6] and np.all((values > 0) & (values < 1))
    assert alpha_history(root / "act") == {}
    panels = _figure(plot_alpha({"fewt": hist}, tmp_path / "alpha.png"))
    assert panels[0]["xlabel"] == "training step" and "alpha" in panels[0]["ylabel"]
    panels = _figure(plot_training_curves({"act": root / "act", "fewt": root / "fewt"}, tmp_path / "c.png"))
    assert [p["title"] for p in panels] == ["train/l1", "train/kl", "val/loss"]
    # the losses fall by orders of magnitude: a linear axis flattens all but the first points
    assert panels[0]["yscale"] == panels[2]["yscale"] == "log"
    with pytest.raises(ValueError, match="figures are written as PNG"):
        plot_alpha({"fewt": hist}, tmp_path / "alpha.pdf")
    assert plot_alpha({"fewt": hist}, tmp_path / "no_suffix").name == "no_suffix.png"
    att = tsdwt_attention(fewt, obs)
    tokens = 2 + 2 * 2  # latent, qpos, and 2x2 image tokens of a 64x64 image
    assert att["weights"].shape == att["before"].shape == (tokens, 32)
    np.testing.assert_allclose(att["after"], att["before"] * att["weights"], rtol=1e-5, atol=1e-6)
    panels = _figure(plot_tsdwt_attention(att, tmp_path / "ts.png"))
    assert len(panels) == 3 and all(p["xlabel"] == "channel" for p in panels)
    with pytest.raises(ValueError, match="no TS-DWT"):
        tsdwt_attention(act, obs)


def test_success_distribution_figure(tmp_path):
    files = {}
    for label, rates in (("ACT", [0.7, 0.8, 0.74]), ("FEWT", [0.86, 0.9, 0.84])):
        files[label] = []
        for i, r in enumerate(rates):
            p = tmp_path / f"{label}_{i}.json"
            p.write_text(json.dumps({"success_rate": r}))
            files[label].append(p)
    panels = _figure(plot_success_distributions(files, tmp_path / "violin.png"))
    assert panels[0]["ylabel"] == "success rate (%)"


def test_seed_spread_figure_has_a_panel_per_task_and_refuses_no_panels(tmp_path):
    row = {"values": [0.1, 0.2], "groups": ["AVX2 only, fp32", "AVX-512 bf16, bf16"], "mean": 0.15, "low": -0.5,
           "high": 0.8}
    one = {"values": [0.3], "groups": ["AVX2 only, fp32"], "mean": 0.3, "low": None, "high": None}
    out = plot_seed_spread({"cube": {"ema (2)": row, "ffc (1)": one}, "peg": {"none (1)": one}}, tmp_path / "s",
                           xlabel="error (px)")
    assert out.suffix == ".png"
    assert [(p["title"], p["xlabel"]) for p in _figure(out)] == [("cube", "error (px)"), ("peg", "error (px)")]
    with pytest.raises(ValueError, match="at least one panel"):
        plot_seed_spread({}, tmp_path / "empty.png", xlabel="x")


def test_seed_spread_groups_get_distinct_markers_and_colours():
    from fewt_policy.analysis.plots import SPREAD_MARKERS, group_styles

    groups = [f"cpu {k}" for k in range(len(SPREAD_MARKERS))]
    styles = group_styles(groups)
    assert len({s["marker"] for s in styles.values()}) == len(groups)
    assert len({s["color"] for s in styles.values()}) == len(groups)
    with pytest.raises(ValueError, match="distinct markers"):
        group_styles(groups + ["one more"])


def test_cli_flops_writes_tables(tmp_path, capsys):
    from fewt_policy.cli import main

    main(["flops", "--presets", "act", "fe_ema_act", "--image-size", "120x160", "--scale", "cpu", "--out",
          str(tmp_path)])
    assert "fe_ema_act" in capsys.readouterr().out
    assert (tmp_path / "flops.md").exists() and (tmp_path / "flops_by_module.csv").read_text().count("\n") > 10
