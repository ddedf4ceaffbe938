"""Analysis of FEWT / ACT policies: FLOPs tables, Grad-CAM, alpha and TS-DWT plots, success rates.

Needs the ``analysis`` extra (fvcore, grad-cam, matplotlib).
"""

from .flops_table import PolicyCost, format_cost_table, policy_costs
from .gradcam import PolicyCAM, cam_panel, gradcam_maps, gradcam_panel
from .plots import (
    alpha_history,
    plot_alpha,
    plot_seed_spread,
    plot_success_distributions,
    plot_training_curves,
    plot_tsdwt_attention,
    tsdwt_attention,
)

__all__ = [
    "PolicyCAM",
    "PolicyCost",
    "alpha_history",
    "cam_panel",
    "format_cost_table",
    "gradcam_maps",
    "gradcam_panel",
    "plot_alpha",
    "plot_seed_spread",
    "plot_success_distributions",
    "plot_training_curves",
    "plot_tsdwt_attention",
    "policy_costs",
    "tsdwt_attention",
]
