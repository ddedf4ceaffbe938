"""The quickstart report: ``report.md`` and ``report.html`` with every figure embedded."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

__all__ = ["write_report"]

FULL_SCALE = """\
```bash
# 50 demonstrations at ACT's resolution, one camera (about 18 GB, like Table II)
fewt record --task transfer_cube --episodes 50 --out data/transfer_cube --size 480x640 --workers 8
# the Table III rows at full scale (paper settings; a GPU, ~10k steps = ACT's 2000 epochs)
for p in act ema_act fe_ema_act ts_dwt_act ema_ts_dwt_act fewt; do
  fewt train --preset $p --data data/transfer_cube --steps 10000 --out runs/$p --bf16
  fewt eval --ckpt runs/$p/best.pt --task transfer_cube --episodes 50 --workers 8
done
# multi-GPU: torchrun --nproc_per_node 4 -m fewt_policy.cli train --preset fewt ...
```"""


def _rel(path: str | os.PathLike, out: Path) -> str:
    return os.path.relpath(path, out)


def write_report(out: Path, cfg: Any, plan: Any) -> dict[str, Any]:
    """Build the figures and tables of a finished quickstart and write the report."""
    import markdown

    from .analysis.flops_table import format_cost_table, policy_costs
    from .analysis.gradcam import gradcam_maps, gradcam_panel
    from .analysis.plots import alpha_history, plot_alpha, plot_training_curves
    from .dataset import EpisodeDataset, list_episodes
    from .evaluate import format_result
    from .quickstart import IMAGE_SIZE, PRESETS
    from .train import load_policy

    out = Path(out)
    fig = out / "figures"
    results = {p: json.loads((out / f"eval_{p}.json").read_text()) for p in PRESETS}
    record = json.loads((out / "stages" / "record.json").read_text())

    curves = plot_training_curves({p: out / p for p in PRESETS}, fig / "training_curves.png")
    alpha = plot_alpha({"fewt": alpha_history(out / "fewt")}, fig / "alpha.png")
    policies = {p: load_policy(out / p / "best.pt") for p in PRESETS}
    episode = list_episodes(out / "data")[0]
    frame = 100
    sample = EpisodeDataset([episode], policies["fewt"].config)[(0, frame)]
    obs = {"qpos": sample["qpos"][None], "images": sample["images"][None]}
    blank = [p for p in PRESETS if gradcam_maps(policies[p], obs).max() <= 0]
    method = "layercam" if blank else "gradcam"
    cam_note = (f"Grad-CAM gave no positive evidence for {', '.join(blank)} on this frame (an all-zero map: no "
                "channel's mean gradient raises the target), so the panel shows LayerCAM (pytorch-grad-cam), "
                "which weighs each activation by its own positive gradient." if blank else
                "Grad-CAM (pytorch-grad-cam) of the L2 norm of the first predicted action, at the backbone's layer4.")
    label = "LayerCAM" if blank else "Grad-CAM"
    cam = gradcam_panel([(p.upper(), policies[p]) for p in PRESETS], obs, fig / "gradcam.png", method=method,
                        title=f"{label} of the first predicted action, {Path(episode).name} frame {frame}, top camera")
    cpu_costs = format_cost_table(policy_costs(list(PRESETS), IMAGE_SIZE, "cpu"), IMAGE_SIZE)
    full_costs = format_cost_table(policy_costs(list(PRESETS), (480, 640), "full"), (480, 640))

    rows = []
    for p in PRESETS:
        block = format_result(results[p], p).splitlines()
        rows.append(block[2])
    table = "\n".join(format_result(results[PRESETS[0]], PRESETS[0]).splitlines()[:2] + rows)
    n_eval = results[PRESETS[0]]["episodes"]
    ci_lines = "\n".join(
        f"- `{p}`: {100 * r['success_rate']:.0f}% success, 95% Wilson interval "
        f"{100 * r['success_ci95'][0]:.0f}-{100 * r['success_ci95'][1]:.0f}%" for p, r in results.items()
    )
    gifs = "\n".join(f"![{p} rollout]({_rel(v, out)})" for p in PRESETS for v in results[p]["videos"]
                     if v.endswith(".gif"))
    # What the runs did (a resumed run may predate a new plan).
    steps = json.loads((out / "stages" / f"train_{PRESETS[0]}.json").read_text())["step"]
    md = f"""# FEWT quickstart report: {cfg.task}

ACT and FEWT trained from the same scripted demonstrations with the same seed and number of steps,
and evaluated on the same {n_eval} seeds.

## What this run can and cannot show

- Data: {record['episodes']} scripted episodes of {record['episode_len']} steps at {IMAGE_SIZE[0]}x{IMAGE_SIZE[1]}
  (top camera); scripted success while recording {100 * record['success_rate']:.0f}%.
- Training: {steps} steps at batch {plan.batch_size} per policy, `cpu` scale (width 128, 2+2 encoder layers,
  random-init ResNet18). The paper trains ~10k steps at 480x640 with 50 demonstrations.
- Evaluation: {n_eval} rollouts per policy. With so few rollouts a success rate is only known to
  within the interval below; differences smaller than the intervals' width are noise.
{ci_lines}

At this scale the policies are far from converged: the run shows that the whole pipeline works
end to end (recording, training, evaluation, analysis), not which policy is better. The full-scale
commands are at the end.

## Success rates (Table III layout: % of rollouts reaching each stage)

{table}

## Training curves

![training curves]({_rel(curves, out)})

## FE-EMA alpha during training (Fig. 6)

![alpha]({_rel(alpha, out)})

## Grad-CAM (Fig. 3)

{cam_note}

![grad-cam]({_rel(cam, out)})

## Parameters and FLOPs (Table I)

Trained here:

{cpu_costs}

Full scale:

{full_costs}

## Rollouts

{gifs or "(no rollout videos)"}

## Full-scale commands

{FULL_SCALE}
"""
    (out / "report.md").write_text(md)
    body = markdown.markdown(md, extensions=["tables", "fenced_code"])
    html = ("<!doctype html><html><head><meta charset='utf-8'><title>FEWT quickstart report</title>"
            "<style>body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}"
            "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:3px 8px}"
            "img{max-width:100%}</style></head><body>" + body + "</body></html>")
    (out / "report.html").write_text(html)
    return {"markdown": str(out / "report.md"), "html": str(out / "report.html"),
            "figures": [str(curves), str(alpha), str(cam)], "gifs": [v for r in results.values() for v in r["videos"]]}
