"""Named configurations: the rows of the paper's Tables III and V, ACT as published, and a CPU scale."""

from __future__ import annotations

from typing import Any

from .configuration_fewt import FEWTConfig
from .modeling_fewt import FEWTPolicy

__all__ = ["PRESETS", "SCALES", "make_config", "make_policy"]

# Note: `act` uses one decoder layer, as LeRobot: ACT's code builds 7 but reads the first one's
# output (tonyzhaozh/act#25). `act_original` keeps all 7 (83.9 M parameters) and reads layer 1.
_ACT = dict(n_decoder_layers=1)
PRESETS: dict[str, FEWTConfig] = {
    "act": FEWTConfig(name="act", **_ACT),
    "act_original": FEWTConfig(name="act_original", n_decoder_layers=7, decoder_output_layer=1),
    "ema_act": FEWTConfig(name="ema_act", backbone_attn="ema", **_ACT),
    "fe_ema_act": FEWTConfig(name="fe_ema_act", backbone_attn="fe_ema", **_ACT),
    "ts_dwt_act": FEWTConfig(name="ts_dwt_act", ts_dwt=True, **_ACT),
    "ema_ts_dwt_act": FEWTConfig(name="ema_ts_dwt_act", backbone_attn="ema", ts_dwt=True, **_ACT),
    "fewt": FEWTConfig(name="fewt", backbone_attn="fe_ema", ts_dwt=True, **_ACT),
    # Table V: FEWT with the base IMU; actions add base linear and angular velocity (Mobile ALOHA).
    "fewt_imu": FEWTConfig(name="fewt_imu", backbone_attn="fe_ema", ts_dwt=True, use_imu=True, action_dim=16, **_ACT),
}

# Scales are override sets any preset can take. `cpu` trains on a 2-core machine: 120x160 images
# (ResNet18 layer4 gives 4x5 tokens per camera), width 128, 2+2 encoder layers, and a 10x larger
# learning rate for runs of hundreds rather than tens of thousands of steps.
SCALES: dict[str, dict[str, Any]] = {
    "full": {},
    "cpu": dict(
        image_size=(120, 160),
        hidden_dim=128,
        n_heads=4,
        dim_feedforward=512,
        n_encoder_layers=2,
        n_vae_encoder_layers=2,
        lr=1e-4,
        lr_backbone=1e-4,
    ),
}


def make_config(preset: str, scale: str = "full", **overrides: Any) -> FEWTConfig:
    """The preset's config with a scale and any field overrides applied (validated)."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {sorted(PRESETS)}")
    if scale not in SCALES:
        raise ValueError(f"unknown scale {scale!r}; choose from {sorted(SCALES)}")
    config = PRESETS[preset]
    merged = {**SCALES[scale], **overrides}
    return config.replace(**merged)


def make_policy(preset: str, scale: str = "full", **overrides: Any) -> FEWTPolicy:
    """Build a randomly initialised (or ImageNet-backbone, with pretrained_backbone=True) policy."""
    return FEWTPolicy(make_config(preset, scale, **overrides))
