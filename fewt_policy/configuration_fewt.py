"""Configuration of the ACT / FEWT policy, with ACT's defaults and the ablation switches."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from fewt_io.episodes import CAMERA_SIZE

__all__ = ["FEWTConfig", "TrainingSetup", "BACKBONE_ATTN", "ATTN_PLACEMENTS", "BACKBONE_NORMS", "LR_SCHEDULES",
           "TRAINING_FIELDS"]

BACKBONE_ATTN = ("none", "ema", "fe_ema")
ATTN_PLACEMENTS = ("layer4", "blocks")
BACKBONE_NORMS = ("auto", "frozen_batchnorm", "batchnorm", "groupnorm")
LR_SCHEDULES = ("constant", "cosine")


# Fields that choose how a trained network is rolled out, not what is trained: a run resumed or a
# checkpoint evaluated with other values is the same training run.
INFERENCE_FIELDS = ("n_action_steps", "temporal_ensemble_coeff")


@dataclass(frozen=True)
class FEWTConfig:
    """Every setting of the policy network: architecture, loss, learning rates and inference.

    Immutable (``PRESETS`` cannot be changed through a policy): derive variants with
    :meth:`replace`.

    Defaults are ACT's (tonyzhaozh/act README command): hidden 512, 8 heads, 4 encoder layers,
    7 decoder layers, FFN 3200, dropout 0.1, post-norm, chunk 100, latent 32, KL weight 10, AdamW
    with lr 1e-5 (backbone 1e-5) and weight decay 1e-4, batch 8.

    Args:
        state_dim: Proprioception size (ACT: 14 joint positions, grippers normalised).
        action_dim: Action size (14; 16 for the mobile task: + base linear/angular velocity).
        use_imu: Feed the base IMU (linear velocity and acceleration) to both encoders (Table V).
        imu_dim: IMU size (6: 3 linear velocity + 3 linear acceleration).
        cameras: Camera names, in the order the images are stacked.
        image_size: ``(H, W)`` of the images the policy sees; datasets resize to it.
        image_crop: ``(h, w)`` window the network reads of each ``image_size`` image, or ``None``
            (ACT: the whole image). Diffusion Policy's crop augmentation: a random window of each
            image in training, the centre one at inference, with no resampling, so the pixels keep
            their exact geometry. The border outside the centre window is not seen at inference.
        backbone: timm model name of the image backbone (a ResNet).
        pretrained_backbone: Start the backbone from ImageNet weights (the ``full`` recipe, as ACT):
            ``backbone_weights`` when set, else the weights of ``backbone``'s timm tag from the
            Hugging Face hub (or its local cache). Random init by default. A checkpoint holds the
            trained weights, so loading one never fetches these again.
        backbone_weights: A local weight file (``.safetensors``, ``.pth`` or ``.bin``) in timm's key
            layout for ``backbone`` (e.g. timm's ``resnet18.tv_in1k`` ``model.safetensors``), read
            through timm's ``pretrained_cfg_overlay``: for machines without internet. Needs
            ``pretrained_backbone=True``.
        backbone_norm: Normalisation layers of the backbone.

            - ``"frozen_batchnorm"``: ACT's choice. BatchNorm with its statistics and affine terms
              fixed at the loaded values. Only meaningful with ``pretrained_backbone=True``: on
              random weights it is an identity (running mean 0, variance 1) and, since timm
              zero-initialises the last scale of every residual block, it freezes every residual
              branch at exactly zero, so the branch convolutions never receive a gradient and the
              backbone is a 7x7 stem plus three 1x1 shortcuts. That combination raises a
              ValueError, as does any frozen scale that is zero.
            - ``"batchnorm"``: ordinary trainable BatchNorm (batch statistics in training, running
              statistics in evaluation).
            - ``"groupnorm"``: GroupNorm with ``C // 16`` groups in place of every BatchNorm, as
              Diffusion Policy and LeRobot's diffusion policy train ResNets from scratch;
              independent of the batch. No ImageNet weights exist for it (raises with
              ``pretrained_backbone=True``).
            - ``"auto"`` (default): ``"frozen_batchnorm"`` with pretrained weights, else
              ``"groupnorm"``: free of BatchNorm's train/eval statistics gap at batch 8 on highly
              correlated frames; docs/training.md says how it compares in speed and success.
        backbone_output_stride: 32 (ACT), or 16 to dilate ``layer4`` instead of striding it (DETR's
            "DC5"): the same weights, a feature map twice as fine in each axis (8x10 tokens at
            120x160 instead of 4x5), at about twice the cost of a training step.
        backbone_attn: ``"none"``, ``"ema"`` or ``"fe_ema"``: the freqattn block in the backbone.
        backbone_attn_placement: ``"layer4"``: one block after ``layer4`` (matches Table I's
            parameter deltas); ``"blocks"``: one in every residual block, through timm's
            ``attn_layer``.
        backbone_attn_factor: Channel groups of the EMA / FE-EMA block.
        ts_dwt: Put TS-DWT blocks in the transformer encoder.
        ts_dwt_layers: 0-based encoder layers whose output passes through TS-DWT; ``None`` means
            the last layer only.
        hidden_dim: Transformer width.
        n_heads: Attention heads.
        dim_feedforward: FFN width.
        n_encoder_layers: Transformer encoder layers.
        n_decoder_layers: Transformer decoder layers that exist (and are saved).
        decoder_output_layer: 1-based decoder layer whose output (after the final LayerNorm) feeds
            the action head; ``None`` means the last. Note: ACT's code computes 7 layers but, through
            ``return_intermediate_dec=True`` and ``[0]``, reads the output of the first
            (tonyzhaozh/act#25); ``act_original`` reproduces that with ``decoder_output_layer=1``.
            Layers after it cannot change the output and are not run.
        n_vae_encoder_layers: Layers of the CVAE encoder.
        pre_norm: Pre-LayerNorm transformer layers (ACT: post-norm).
        dropout: Dropout in the transformer layers.
        feedforward_activation: ``"relu"`` (ACT) or ``"gelu"``.
        chunk_size: Actions predicted per query (k).
        use_vae: Train as a CVAE; without it z is always 0 and there is no KL term.
        latent_dim: Size of the style variable z.
        kl_weight: Weight of the KL term.
        n_action_steps: Actions executed from each chunk before the next query; ``None`` (default)
            derives it: ``chunk_size`` (ACT), or 1 with temporal ensembling. See
            :attr:`action_steps`.
        temporal_ensemble_coeff: ``k`` of ACT's temporal ensembling weights ``exp(-k i)``, ``i = 0``
            the oldest prediction (ACT: 0.01); ``None`` disables it (then ``n_action_steps`` applies).
        lr: AdamW learning rate of everything but the backbone.
        lr_backbone: AdamW learning rate of the backbone.
        weight_decay: AdamW weight decay.

    How the policy is trained apart from its optimiser's learning rates (batch, schedule, clipping,
    augmentation) is :class:`TrainingSetup`'s, as LeRobot keeps those out of its policy configs.
    """

    # Inputs and outputs.
    state_dim: int = 14
    action_dim: int = 14
    use_imu: bool = False
    imu_dim: int = 6
    cameras: tuple[str, ...] = ("top",)
    image_size: tuple[int, int] = CAMERA_SIZE
    image_crop: tuple[int, int] | None = None

    # Vision backbone.
    backbone: str = "resnet18"
    pretrained_backbone: bool = False
    backbone_weights: str | None = None
    backbone_norm: str = "auto"
    backbone_output_stride: int = 32
    backbone_attn: str = "none"
    backbone_attn_placement: str = "layer4"
    backbone_attn_factor: int = 32

    # TS-DWT.
    ts_dwt: bool = False
    ts_dwt_layers: tuple[int, ...] | None = None

    # Transformer.
    hidden_dim: int = 512
    n_heads: int = 8
    dim_feedforward: int = 3200
    n_encoder_layers: int = 4
    n_decoder_layers: int = 7
    decoder_output_layer: int | None = None
    n_vae_encoder_layers: int = 4
    pre_norm: bool = False
    dropout: float = 0.1
    feedforward_activation: str = "relu"

    # CVAE and action chunking.
    chunk_size: int = 100
    use_vae: bool = True
    latent_dim: int = 32
    kl_weight: float = 10.0

    # Inference.
    n_action_steps: int | None = None
    temporal_ensemble_coeff: float | None = None

    # Optimisation.
    lr: float = 1e-5
    lr_backbone: float = 1e-5
    weight_decay: float = 1e-4

    # Free-form note (e.g. the preset name); does not affect the model.
    name: str = field(default="custom", compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "cameras", tuple(self.cameras))
        object.__setattr__(self, "image_size", tuple(self.image_size))
        if self.ts_dwt_layers is not None:
            object.__setattr__(self, "ts_dwt_layers", tuple(self.ts_dwt_layers))
        if self.image_crop is not None:
            object.__setattr__(self, "image_crop", tuple(self.image_crop))
        for name in ("state_dim", "action_dim", "imu_dim", "hidden_dim", "n_heads", "dim_feedforward",
                     "n_encoder_layers", "n_decoder_layers", "n_vae_encoder_layers", "chunk_size",
                     "latent_dim", "backbone_attn_factor"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise ValueError(f"FEWTConfig.{name} must be a positive int; got {value!r}")
        if not self.cameras or not all(isinstance(c, str) and c for c in self.cameras):
            raise ValueError(f"FEWTConfig.cameras must be a non-empty tuple of names; got {self.cameras!r}")
        if len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"FEWTConfig.cameras has duplicates: {self.cameras!r}")
        if len(self.image_size) != 2 or any(not isinstance(s, int) or s < 32 for s in self.image_size):
            raise ValueError(f"FEWTConfig.image_size must be (H, W) with H, W >= 32; got {self.image_size!r}")
        if self.image_crop is not None and (
            len(self.image_crop) != 2
            or any(not isinstance(s, int) or isinstance(s, bool) or s < 32 for s in self.image_crop)
            or any(c > s for c, s in zip(self.image_crop, self.image_size))
        ):
            raise ValueError(f"FEWTConfig.image_crop must be None or (h, w) with 32 <= h <= {self.image_size[0]} "
                             f"and 32 <= w <= {self.image_size[1]} (image_size); got {self.image_crop!r}")
        if self.backbone_attn not in BACKBONE_ATTN:
            raise ValueError(f"FEWTConfig.backbone_attn must be one of {BACKBONE_ATTN}; got {self.backbone_attn!r}")
        if self.backbone_norm not in BACKBONE_NORMS:
            raise ValueError(f"FEWTConfig.backbone_norm must be one of {BACKBONE_NORMS}; got {self.backbone_norm!r}")
        if self.backbone_norm == "frozen_batchnorm" and not self.pretrained_backbone:
            raise ValueError(
                "FEWTConfig.backbone_norm='frozen_batchnorm' needs pretrained_backbone=True: on random weights "
                "frozen BatchNorm is an identity and freezes timm's zero-initialised residual scales at 0, so the "
                "residual branches can never learn; use 'batchnorm', 'groupnorm' or 'auto'"
            )
        if self.backbone_weights is not None and not self.pretrained_backbone:
            raise ValueError(f"FEWTConfig.backbone_weights={self.backbone_weights!r} needs pretrained_backbone=True "
                             "(the file is the pretrained backbone)")
        if self.backbone_norm == "groupnorm" and self.pretrained_backbone:
            raise ValueError(
                "FEWTConfig.backbone_norm='groupnorm' has no ImageNet weights to load (they were trained with "
                "BatchNorm); use 'frozen_batchnorm', 'batchnorm' or 'auto' with pretrained_backbone=True"
            )
        if self.backbone_output_stride not in (16, 32):
            raise ValueError(f"FEWTConfig.backbone_output_stride must be 16 or 32; got {self.backbone_output_stride!r}")
        if self.backbone_attn_placement not in ATTN_PLACEMENTS:
            raise ValueError(
                f"FEWTConfig.backbone_attn_placement must be one of {ATTN_PLACEMENTS}; "
                f"got {self.backbone_attn_placement!r}"
            )
        if self.hidden_dim % self.n_heads:
            raise ValueError(
                f"FEWTConfig.hidden_dim={self.hidden_dim} must be divisible by n_heads={self.n_heads}"
            )
        if self.hidden_dim % 2:
            raise ValueError(f"FEWTConfig.hidden_dim must be even (sine embedding); got {self.hidden_dim}")
        if self.decoder_output_layer is not None and not 1 <= self.decoder_output_layer <= self.n_decoder_layers:
            raise ValueError(
                f"FEWTConfig.decoder_output_layer must be in [1, n_decoder_layers={self.n_decoder_layers}] "
                f"or None; got {self.decoder_output_layer!r}"
            )
        if self.ts_dwt_layers is not None:
            if not self.ts_dwt:
                raise ValueError("FEWTConfig.ts_dwt_layers is set but ts_dwt is False")
            bad = [i for i in self.ts_dwt_layers if not isinstance(i, int) or not 0 <= i < self.n_encoder_layers]
            if bad or not self.ts_dwt_layers:
                raise ValueError(
                    f"FEWTConfig.ts_dwt_layers must be 0-based encoder layer indices in "
                    f"[0, {self.n_encoder_layers}); got {self.ts_dwt_layers!r}"
                )
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"FEWTConfig.dropout must be in [0, 1); got {self.dropout!r}")
        if self.feedforward_activation not in ("relu", "gelu"):
            raise ValueError(
                f"FEWTConfig.feedforward_activation must be 'relu' or 'gelu'; got {self.feedforward_activation!r}"
            )
        if self.n_action_steps is not None and (
            not isinstance(self.n_action_steps, int) or isinstance(self.n_action_steps, bool)
            or not 1 <= self.n_action_steps <= self.chunk_size
        ):
            raise ValueError(
                f"FEWTConfig.n_action_steps must be None or an int in [1, chunk_size={self.chunk_size}]; "
                f"got {self.n_action_steps!r}"
            )
        coeff = self.temporal_ensemble_coeff
        if coeff is not None and (isinstance(coeff, bool) or not isinstance(coeff, (int, float)) or coeff < 0):
            raise ValueError(f"FEWTConfig.temporal_ensemble_coeff must be None (the chunk queue) or a number >= 0; "
                             f"got {coeff!r} (on the command line, JSON: null or 0.01)")
        if self.temporal_ensemble_coeff is not None and self.n_action_steps not in (None, 1):
            # Note: ensembling queries the policy every step, as ACT's --temporal_agg.
            raise ValueError(
                f"temporal ensembling queries every step: set n_action_steps=1 "
                f"(got {self.n_action_steps}) with temporal_ensemble_coeff={self.temporal_ensemble_coeff}"
            )
        for name in ("lr", "lr_backbone", "weight_decay", "kl_weight"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or value < 0:
                raise ValueError(f"FEWTConfig.{name} must be a non-negative number; got {value!r}")

    @property
    def encoder_ts_dwt_layers(self) -> tuple[int, ...]:
        """The encoder layers followed by TS-DWT (empty when ``ts_dwt`` is off)."""
        if not self.ts_dwt:
            return ()
        return self.ts_dwt_layers if self.ts_dwt_layers is not None else (self.n_encoder_layers - 1,)

    @property
    def action_steps(self) -> int:
        """Actions executed per policy query: ``n_action_steps``, else 1 with ensembling, else ``chunk_size``."""
        if self.n_action_steps is not None:
            return self.n_action_steps
        return 1 if self.temporal_ensemble_coeff is not None else self.chunk_size

    @property
    def resolved_backbone_norm(self) -> str:
        """The backbone norm actually built: ``"auto"`` resolved against ``pretrained_backbone``."""
        if self.backbone_norm != "auto":
            return self.backbone_norm
        return "frozen_batchnorm" if self.pretrained_backbone else "groupnorm"

    @property
    def decoder_layers_run(self) -> int:
        """How many decoder layers the forward pass computes."""
        return self.decoder_output_layer or self.n_decoder_layers

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form, for checkpoints and JSON."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FEWTConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise a ValueError. The training fields that
        configs held before :class:`TrainingSetup` took them (``TRAINING_FIELDS``) are left out:
        :meth:`TrainingSetup.from_legacy` reads them."""
        names = {f.name for f in dataclasses.fields(cls)}
        data = {k: v for k, v in data.items() if k not in TRAINING_FIELDS}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"FEWTConfig: unknown keys {unknown} (from a newer or incompatible version?)")
        return cls(**data)

    def replace(self, **overrides: Any) -> FEWTConfig:
        """A validated copy with some fields changed."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ValueError(f"FEWTConfig has no fields {unknown}; valid fields: {sorted(names)}")
        return dataclasses.replace(self, **overrides)


@dataclass(frozen=True)
class TrainingSetup:
    """How a policy is trained, apart from the network and its learning rates: the batch, the
    learning-rate schedule, gradient clipping and image augmentation. A recipe
    (:data:`fewt_policy.RECIPES`) sets them; the defaults are ACT's.

    Args:
        batch_size: Training batch size per process.
        grad_clip_norm: Gradient-norm clipping (``None``: off, as ACT; LeRobot uses 10).
        lr_schedule: ``"constant"`` (ACT) or ``"cosine"``: cosine decay to 0 over the run's steps
            after the warm-up.
        lr_warmup_steps: Linear warm-up steps from 0 to the learning rate.
        augment_shift: Training-time image augmentation: every image is shifted by a random
            offset of up to this many pixels in each direction (edge-replicated padding, then a
            crop back to the input size; DrQ's random shift). 0 (ACT) disables it.
    """

    batch_size: int = 8
    grad_clip_norm: float | None = None
    lr_schedule: str = "constant"
    lr_warmup_steps: int = 0
    augment_shift: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.batch_size, int) or isinstance(self.batch_size, bool) or self.batch_size <= 0:
            raise ValueError(f"TrainingSetup.batch_size must be a positive int; got {self.batch_size!r}")
        clip = self.grad_clip_norm
        if clip is not None and (isinstance(clip, bool) or not isinstance(clip, (int, float)) or clip <= 0):
            raise ValueError(f"TrainingSetup.grad_clip_norm must be a positive number or None; got {clip!r}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"TrainingSetup.lr_schedule must be one of {LR_SCHEDULES}; got {self.lr_schedule!r}")
        for name in ("lr_warmup_steps", "augment_shift"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ValueError(f"TrainingSetup.{name} must be a non-negative int; got {value!r}")

    def check_images(self, image_size: tuple[int, int]) -> None:
        """Refuse a shift that the policy's images cannot take."""
        if 2 * self.augment_shift >= min(image_size):
            raise ValueError(f"TrainingSetup.augment_shift={self.augment_shift} must be below half the image size "
                             f"{tuple(image_size)}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_legacy(cls, config: dict[str, Any]) -> TrainingSetup:
        """The setup a policy config dict of an older checkpoint carried (the fields it lacks: ACT's)."""
        return cls(**{k: config[k] for k in TRAINING_FIELDS if k in config})

    def replace(self, **overrides: Any) -> TrainingSetup:
        """A validated copy with some fields changed."""
        unknown = sorted(set(overrides) - set(TRAINING_FIELDS))
        if unknown:
            raise ValueError(f"TrainingSetup has no fields {unknown}; valid fields: {sorted(TRAINING_FIELDS)}")
        return dataclasses.replace(self, **overrides)


TRAINING_FIELDS = tuple(f.name for f in dataclasses.fields(TrainingSetup))
