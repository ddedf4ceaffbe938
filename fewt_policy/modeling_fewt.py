"""ACT's CVAE transformer and FEWT, built from freqattn blocks.

ACT: Zhao et al., "Learning Fine-Grained Bimanual Manipulation with Low-Cost Hardware", RSS 2023.
FEWT: Huang et al., "FEWT: Improving Humanoid Robot Perception with Frequency-Enhanced
Wavelet-based Transformers" (FE-EMA in the ResNet18 backbone, TS-DWT in the transformer encoder,
optional IMU input).

Axis legend: ``B`` batch, ``N`` cameras, ``S`` state dim, ``A`` action dim, ``K`` chunk size,
``D`` hidden dim, ``T`` encoder tokens, ``h``/``w`` backbone feature map size.

::

                      actions (B, K, A) ----+         (training only; z = 0 at inference)
       qpos (B, S) ---+-- [CLS, qpos, (imu), actions] -> CVAE encoder -> CLS -> (mu, logvar) -> z
       imu (B, 6) ----+
                                                                                   |
     images (B, N, 3, H, W) -> ResNet18 (+ EMA / FE-EMA) -> 1x1 proj -> N*h*w tokens (2-D sine pos)
                                                                                   |
              [z, qpos, (imu)] tokens (learned pos) + image tokens -> encoder (+ TS-DWT) -> memory
                                                                                   |
                                  K learned queries -> decoder (cross-attends memory) -> head -> (B, K, A)
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Mapping
from functools import partial
from pathlib import Path

import torch
import torch.nn.functional as F
from einops import rearrange, repeat
from torch import nn

from freqattn import EMA, FEEMA, TSDWT, insert_block

from .configuration_fewt import FEWTConfig
from .constants import ACTIONS, IMAGENET_MEAN, IMAGENET_STD, IMAGES, IMU, IS_PAD, QPOS, STD_CLIP
from .observation import check_image_tensor, to_policy_batch

logger = logging.getLogger(__name__)

__all__ = [
    "FEWT",
    "FEWTPolicy",
    "InferenceGraph",
    "PretrainedWeightsError",
    "SinePositionEmbedding2d",
    "TemporalEnsembler",
    "build_backbone",
    "check_frozen_scales",
    "crop_images",
    "group_norm",
    "random_shift",
    "sinusoid_table",
]


# ----------------------------------------------------------------------------------------------
# helpers


def group_norm(num_channels: int, device=None, dtype=None, **_: object) -> nn.GroupNorm:
    """GroupNorm with ``C // 16`` groups of 16 channels, as Diffusion Policy's from-scratch ResNets.

    Takes timm's ``norm_layer(channels, ...)`` call (``device``/``dtype`` honoured, other keyword
    arguments such as ``act_layer`` ignored).
    """
    return nn.GroupNorm(max(1, num_channels // 16), num_channels, device=device, dtype=dtype)


def check_frozen_scales(module: nn.Module) -> None:
    """Raise a ValueError naming every frozen BatchNorm of ``module`` whose scale is all zero.

    A frozen zero scale outputs a constant, so the branch in front of it never gets a gradient.
    """
    from torchvision.ops.misc import FrozenBatchNorm2d  # heavy: torchvision loads when it is needed

    dead = [name for name, m in module.named_modules()
            if isinstance(m, FrozenBatchNorm2d) and not bool(m.weight.abs().sum() > 0)]
    if dead:
        raise ValueError(
            f"frozen BatchNorm with an all-zero scale in {dead}: the layers feeding them can never learn; "
            "use backbone_norm='batchnorm' or 'groupnorm' (or pretrained weights)"
        )


def random_shift(images: torch.Tensor, shift: int) -> torch.Tensor:
    """DrQ's random-shift augmentation of ``(B, N, 3, H, W)`` images, each image on its own.

    Every image is padded by ``shift`` pixels on each side (edge replicated) and cropped back to
    ``H x W`` at a random offset, i.e. translated by up to ``shift`` pixels along each axis. Draws
    from torch's global generator, so a seeded run is reproducible and resumes exactly.
    """
    if shift <= 0:
        return images
    b, n, c, h, w = images.shape
    flat = F.pad(images.flatten(0, 1), (shift, shift, shift, shift), mode="replicate")
    offsets = torch.randint(0, 2 * shift + 1, (flat.shape[0], 2)).tolist()
    crops = [img[:, dy : dy + h, dx : dx + w] for img, (dy, dx) in zip(flat, offsets)]
    return rearrange(torch.stack(crops), "(b n) c h w -> b n c h w", b=b, n=n)


def crop_images(images: torch.Tensor, size: tuple[int, int], random: bool) -> torch.Tensor:
    """Diffusion Policy's crop augmentation of ``(B, N, 3, H, W)`` images to ``(B, N, 3, h, w)``.

    With ``random`` (training) each image is cut at its own uniformly drawn offset, from torch's global
    generator (a seeded run is reproducible and resumes exactly); otherwise every image is cut at the
    centre, rounding the offset down. Pixels are copied, never resampled.
    """
    h, w = size
    big_h, big_w = images.shape[-2:]
    if h > big_h or w > big_w:
        raise ValueError(f"crop {h}x{w} is larger than the images, {big_h}x{big_w}")
    if not random:
        top, left = (big_h - h) // 2, (big_w - w) // 2
        return images[..., top : top + h, left : left + w]
    b, n = images.shape[:2]
    flat = images.flatten(0, 1)
    tops = torch.randint(0, big_h - h + 1, (flat.shape[0],)).tolist()
    lefts = torch.randint(0, big_w - w + 1, (flat.shape[0],)).tolist()
    crops = [img[:, t : t + h, x : x + w] for img, t, x in zip(flat, tops, lefts)]
    return rearrange(torch.stack(crops), "(b n) c h w -> b n c h w", b=b, n=n)


def sinusoid_table(n_positions: int, dim: int) -> torch.Tensor:
    """The fixed 1-D sinusoid position table ``(n_positions, dim)`` of "Attention is all you need"."""
    pos = torch.arange(n_positions, dtype=torch.float64)[:, None]
    i = torch.arange(dim, dtype=torch.float64)[None, :]
    angle = pos / torch.pow(10000.0, 2 * torch.div(i, 2, rounding_mode="floor") / dim)
    table = torch.where(i % 2 == 0, torch.sin(angle), torch.cos(angle))
    return table.float()


class SinePositionEmbedding2d(nn.Module):
    """DETR's normalised 2-D sine position embedding, ``(D, h, w)`` for a feature map.

    Half of the D channels encode the row (y) and half the column (x) position, each normalised to
    ``(0, 2 pi]``, with temperature 1e4; sin and cos interleave.
    """

    def __init__(self, dim: int, temperature: float = 10000.0) -> None:
        super().__init__()
        self.half = dim // 2
        self.temperature = temperature

    def forward(self, h: int, w: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
        """Embedding of an ``h x w`` grid, shape ``(D, h, w)``."""
        eps, scale = 1e-6, 2 * math.pi
        y = torch.arange(1, h + 1, device=device, dtype=torch.float32)[:, None].expand(h, w)
        x = torch.arange(1, w + 1, device=device, dtype=torch.float32)[None, :].expand(h, w)
        y = y / (h + eps) * scale
        x = x / (w + eps) * scale
        i = torch.arange(self.half, device=device, dtype=torch.float32)
        freq = self.temperature ** (2 * torch.div(i, 2, rounding_mode="floor") / self.half)
        px, py = x[..., None] / freq, y[..., None] / freq  # (h, w, D/2)
        px = torch.stack([px[..., 0::2].sin(), px[..., 1::2].cos()], dim=-1).flatten(-2)
        py = torch.stack([py[..., 0::2].sin(), py[..., 1::2].cos()], dim=-1).flatten(-2)
        return rearrange(torch.cat([py, px], dim=-1), "h w d -> d h w").to(dtype)


def _activation(name: str) -> nn.Module:
    return nn.ReLU() if name == "relu" else nn.GELU()


class EncoderLayer(nn.Module):
    """Transformer encoder layer with the position embedding added to queries and keys (DETR)."""

    def __init__(self, config: FEWTConfig) -> None:
        super().__init__()
        d = config.hidden_dim
        self.self_attn = nn.MultiheadAttention(d, config.n_heads, dropout=config.dropout, batch_first=True)
        self.linear1 = nn.Linear(d, config.dim_feedforward)
        self.linear2 = nn.Linear(config.dim_feedforward, d)
        self.norm1, self.norm2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.dropout, self.dropout1, self.dropout2 = (nn.Dropout(config.dropout) for _ in range(3))
        self.activation = _activation(config.feedforward_activation)
        self.pre_norm = config.pre_norm

    def forward(self, x: torch.Tensor, pos: torch.Tensor | None, key_padding_mask: torch.Tensor | None = None,
                first_only: bool = False):
        """``x``: ``(B, T, D)``; ``pos``: ``(1 or B, T, D)`` or None; mask: ``(B, T)``, True = padding.

        With ``first_only`` only the first token's output ``(B, 1, D)`` is computed (it still attends
        to every token): exactly that token's output of the full layer, at a fraction of the cost.
        """
        y = self.norm1(x) if self.pre_norm else x
        k = y if pos is None else y + pos
        q = k[:, :1] if first_only else k
        y = self.self_attn(q, k, y, key_padding_mask=key_padding_mask, need_weights=False)[0]
        x = (x[:, :1] if first_only else x) + self.dropout1(y)
        if not self.pre_norm:
            x = self.norm1(x)
        y = self.norm2(x) if self.pre_norm else x
        y = self.linear2(self.dropout(self.activation(self.linear1(y))))
        x = x + self.dropout2(y)
        return x if self.pre_norm else self.norm2(x)


class DecoderLayer(nn.Module):
    """Transformer decoder layer (self-attention, cross-attention, FFN), DETR's position handling."""

    def __init__(self, config: FEWTConfig) -> None:
        super().__init__()
        d = config.hidden_dim
        self.self_attn = nn.MultiheadAttention(d, config.n_heads, dropout=config.dropout, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(d, config.n_heads, dropout=config.dropout, batch_first=True)
        self.linear1 = nn.Linear(d, config.dim_feedforward)
        self.linear2 = nn.Linear(config.dim_feedforward, d)
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.dropout, self.dropout1, self.dropout2, self.dropout3 = (nn.Dropout(config.dropout) for _ in range(4))
        self.activation = _activation(config.feedforward_activation)
        self.pre_norm = config.pre_norm

    def forward(self, x: torch.Tensor, memory: torch.Tensor, pos: torch.Tensor, query_pos: torch.Tensor):
        """``x``: ``(B, K, D)`` queries; ``memory``: ``(B, T, D)`` with ``pos`` ``(1, T, D)``."""
        y = self.norm1(x) if self.pre_norm else x
        q = k = y + query_pos
        x = x + self.dropout1(self.self_attn(q, k, y, need_weights=False)[0])
        if not self.pre_norm:
            x = self.norm1(x)
        y = self.norm2(x) if self.pre_norm else x
        y = self.cross_attn(y + query_pos, memory + pos, memory, need_weights=False)[0]
        x = x + self.dropout2(y)
        if not self.pre_norm:
            x = self.norm2(x)
        y = self.norm3(x) if self.pre_norm else x
        x = x + self.dropout3(self.linear2(self.dropout(self.activation(self.linear1(y)))))
        return x if self.pre_norm else self.norm3(x)


class PretrainedWeightsError(RuntimeError):
    """The pretrained backbone weights that a config asks for cannot be loaded."""


def build_backbone(config: FEWTConfig, load_pretrained: bool = True) -> nn.Module:
    """A timm ResNet feature extractor with the configured norm (see ``FEWTConfig.backbone_norm``)
    and attention block.

    With ``config.pretrained_backbone`` the ImageNet weights are loaded (``backbone_weights``, or
    timm's hub) unless ``load_pretrained`` is False: a checkpoint about to be loaded holds them.
    """
    # timm takes seconds to import: it loads when a backbone is built, so `import fewt_policy` stays fast.
    import timm
    from timm.layers import freeze_batch_norm_2d

    attn_cls = {"ema": EMA, "fe_ema": FEEMA}.get(config.backbone_attn)
    norm = config.resolved_backbone_norm
    pretrained = config.pretrained_backbone and load_pretrained
    kwargs: dict = dict(pretrained=pretrained, num_classes=0, global_pool="",
                        output_stride=config.backbone_output_stride)
    if pretrained and config.backbone_weights is not None:
        if not Path(config.backbone_weights).is_file():
            raise PretrainedWeightsError(f"backbone_weights={config.backbone_weights!r}: no such file")
        kwargs["pretrained_cfg_overlay"] = dict(file=str(config.backbone_weights))
    if norm == "groupnorm":
        kwargs["norm_layer"] = group_norm
    if attn_cls is not None and config.backbone_attn_placement == "blocks":
        kwargs["block_args"] = dict(attn_layer=partial(attn_cls, factor=config.backbone_attn_factor))
        if pretrained:
            kwargs["pretrained_strict"] = False  # the attention weights are new
    try:
        backbone = timm.create_model(config.backbone, **kwargs)
    except (OSError, RuntimeError, ValueError) as err:  # hub unreachable, no cache, a damaged or foreign file
        if not pretrained:
            raise
        source = config.backbone_weights or f"the Hugging Face hub (timm {config.backbone!r})"
        raise PretrainedWeightsError(
            f"cannot load ImageNet weights for {config.backbone!r} from {source}: {type(err).__name__}: "
            f"{str(err).splitlines()[0][:200] if str(err) else ''}. Without internet, pass a local file in timm's "
            f"key layout: fewt train --backbone-weights FILE (FEWTConfig.backbone_weights), or put timm's "
            f"{config.backbone} weights in the Hugging Face cache") from err
    if norm == "frozen_batchnorm":
        backbone = freeze_batch_norm_2d(backbone)
        if pretrained:  # else a checkpoint's weights are about to replace these
            check_frozen_scales(backbone)
    if attn_cls is not None and config.backbone_attn_placement == "layer4":
        insert_block(backbone, "layer4", attn_cls(backbone.num_features, factor=config.backbone_attn_factor))
    return backbone


# ----------------------------------------------------------------------------------------------
# the network


class FEWT(nn.Module):
    """The CVAE transformer on normalised inputs (see the module docstring for the diagram).

    Args:
        config: The policy configuration.
    """

    def __init__(self, config: FEWTConfig, load_pretrained: bool = True) -> None:
        super().__init__()
        self.config = config
        d = config.hidden_dim
        n_extra = 1 if config.use_imu else 0

        # CVAE encoder over [CLS, qpos, (imu), a_1..a_K].
        if config.use_vae:
            self.vae_cls_embed = nn.Embedding(1, d)
            self.vae_state_proj = nn.Linear(config.state_dim, d)
            self.vae_imu_proj = nn.Linear(config.imu_dim, d) if config.use_imu else None
            self.vae_action_proj = nn.Linear(config.action_dim, d)
            self.vae_encoder = nn.ModuleList(EncoderLayer(config) for _ in range(config.n_vae_encoder_layers))
            self.vae_latent_proj = nn.Linear(d, 2 * config.latent_dim)
            n_vae_tokens = 2 + n_extra + config.chunk_size
            self.register_buffer("vae_pos", sinusoid_table(n_vae_tokens, d)[None], persistent=False)

        # Images.
        self.backbone = build_backbone(config, load_pretrained)
        self.input_proj = nn.Conv2d(self.backbone.num_features, d, kernel_size=1)
        self.image_pos = SinePositionEmbedding2d(d)

        # Transformer encoder over [z, qpos, (imu)] + image tokens.
        self.latent_proj = nn.Linear(config.latent_dim, d)
        self.state_proj = nn.Linear(config.state_dim, d)
        self.imu_proj = nn.Linear(config.imu_dim, d) if config.use_imu else None
        self.token_pos = nn.Embedding(2 + n_extra, d)
        self.encoder = nn.ModuleList(EncoderLayer(config) for _ in range(config.n_encoder_layers))
        self.encoder_norm = nn.LayerNorm(d) if config.pre_norm else nn.Identity()
        self.ts_dwt = nn.ModuleDict({str(i): TSDWT(d) for i in config.encoder_ts_dwt_layers})

        # Decoder: K learned queries.
        self.query_pos = nn.Embedding(config.chunk_size, d)
        self.decoder = nn.ModuleList(DecoderLayer(config) for _ in range(config.n_decoder_layers))
        self.decoder_norm = nn.LayerNorm(d)
        self.action_head = nn.Linear(d, config.action_dim)
        self._reset_parameters()

    def _reset_parameters(self) -> None:
        # Note: xavier-uniform for the transformer weights, as DETR / ACT.
        layers = [self.encoder, self.decoder] + ([self.vae_encoder] if self.config.use_vae else [])
        for module in layers:
            for p in module.parameters():
                if p.dim() > 1:
                    nn.init.xavier_uniform_(p)

    def encode_latent(
        self, qpos: torch.Tensor, actions: torch.Tensor, is_pad: torch.Tensor, imu: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior ``(mu, logvar)``, each ``(B, latent_dim)``, from the CVAE encoder."""
        b = qpos.shape[0]
        tokens = [repeat(self.vae_cls_embed.weight, "1 d -> b 1 d", b=b), self.vae_state_proj(qpos)[:, None]]
        if self.vae_imu_proj is not None:
            tokens.append(self.vae_imu_proj(imu)[:, None])
        tokens.append(self.vae_action_proj(actions))  # (B, K, D)
        x = torch.cat(tokens, dim=1)  # (B, 2 + (1) + K, D)
        n_head = x.shape[1] - actions.shape[1]
        mask = torch.cat([is_pad.new_zeros(b, n_head), is_pad], dim=1)  # CLS, qpos, imu never masked
        pos = self.vae_pos.to(x.dtype)
        last = len(self.vae_encoder) - 1
        for i, layer in enumerate(self.vae_encoder):
            # Note: only the CLS output is used, so the last layer computes that token alone.
            x = layer(x, pos, key_padding_mask=mask, first_only=i == last)
        mu, logvar = self.vae_latent_proj(x[:, 0]).chunk(2, dim=-1)
        return mu, logvar

    def image_tokens(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Tokens ``(B, N h w, D)`` and their positions ``(1, N h w, D)`` from ``(B, N, 3, H, W)``.

        With ``config.image_crop`` the backbone reads a window of each image: a random one in train
        mode, the centre one in eval mode (:func:`crop_images`).
        """
        if self.config.image_crop is not None:
            images = crop_images(images, self.config.image_crop, random=self.training)
        b, n = images.shape[:2]
        feats = self.input_proj(self.backbone.forward_features(images.flatten(0, 1)))  # (B N, D, h, w)
        h, w = feats.shape[-2:]
        pos = self.image_pos(h, w, feats.device, feats.dtype)  # (D, h, w)
        tokens = rearrange(feats, "(b n) d h w -> b (n h w) d", b=b, n=n)
        pos = repeat(pos, "d h w -> 1 (n h w) d", n=n)
        return tokens, pos

    def forward(
        self,
        qpos: torch.Tensor,
        images: torch.Tensor,
        imu: torch.Tensor | None = None,
        actions: torch.Tensor | None = None,
        is_pad: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, tuple[torch.Tensor | None, torch.Tensor | None]]:
        """Predict a normalised action chunk.

        Args:
            qpos: ``(B, S)`` normalised proprioception.
            images: ``(B, N, 3, H, W)`` ImageNet-normalised images.
            imu: ``(B, imu_dim)`` normalised IMU readings, when ``use_imu``.
            actions: ``(B, K, A)`` normalised target chunk; given, z is sampled from the posterior.
            is_pad: ``(B, K)`` True where the chunk runs past the episode end.

        Returns:
            ``(actions_hat (B, K, A), (mu, logvar))``; mu and logvar are None without the posterior.
        """
        b = qpos.shape[0]
        if self.config.use_vae and actions is not None:
            if is_pad is None:
                is_pad = torch.zeros(actions.shape[:2], dtype=torch.bool, device=actions.device)
            mu, logvar = self.encode_latent(qpos, actions, is_pad, imu)
            z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
        else:
            mu = logvar = None
            z = qpos.new_zeros(b, self.config.latent_dim)  # the prior mean

        img_tokens, img_pos = self.image_tokens(images)
        tokens = [self.latent_proj(z)[:, None], self.state_proj(qpos)[:, None]]
        if self.imu_proj is not None:
            tokens.append(self.imu_proj(imu)[:, None])
        src = torch.cat(tokens + [img_tokens], dim=1)  # (B, T, D)
        pos = torch.cat([self.token_pos.weight[None].to(src.dtype), img_pos], dim=1)  # (1, T, D)
        for i, layer in enumerate(self.encoder):
            src = layer(src, pos)
            if str(i) in self.ts_dwt:
                src = self.ts_dwt[str(i)](src)
        memory = self.encoder_norm(src)

        query_pos = self.query_pos.weight[None].to(src.dtype)  # (1, K, D)
        x = torch.zeros(b, self.config.chunk_size, self.config.hidden_dim, device=src.device, dtype=src.dtype)
        for layer in self.decoder[: self.config.decoder_layers_run]:
            x = layer(x, memory, pos, query_pos)
        return self.action_head(self.decoder_norm(x)), (mu, logvar)


# ----------------------------------------------------------------------------------------------
# inference helpers


class TemporalEnsembler:
    """ACT's temporal ensembling, online.

    Every step the policy predicts a chunk of K actions. The action executed at step t is the
    weighted mean of all predictions made for t so far (at most K), with weights ``exp(-coeff * i)``
    normalised to sum to one, where ``i = 0`` is the oldest prediction (ACT's ``--temporal_agg``,
    coeff 0.01: older predictions weigh more).

    Args:
        coeff: The weight exponent k.
        chunk_size: K.
    """

    def __init__(self, coeff: float, chunk_size: int) -> None:
        self.coeff = coeff
        self.chunk_size = chunk_size
        self.reset()

    def reset(self) -> None:
        """Forget every stored chunk."""
        self.chunks: deque[torch.Tensor] = deque()  # oldest first

    def update(self, chunk: torch.Tensor) -> torch.Tensor:
        """Add the chunk ``(B, K, A)`` predicted at the current step; return the action ``(B, A)``."""
        if chunk.dim() != 3 or chunk.shape[1] != self.chunk_size:
            raise ValueError(f"TemporalEnsembler expects a (B, {self.chunk_size}, A) chunk; got {tuple(chunk.shape)}")
        self.chunks.append(chunk)
        if len(self.chunks) > self.chunk_size:
            self.chunks.popleft()
        n = len(self.chunks)
        # The chunk at position j (0 = oldest) was predicted n - 1 - j steps ago.
        preds = torch.stack([c[:, n - 1 - j] for j, c in enumerate(self.chunks)], dim=1)  # (B, n, A)
        weights = torch.exp(-self.coeff * torch.arange(n, dtype=preds.dtype, device=preds.device))
        weights = weights / weights.sum()
        return torch.einsum("bna,n->ba", preds, weights)


# ----------------------------------------------------------------------------------------------
# the policy


class FEWTPolicy(nn.Module):
    """The robot-facing policy: normalisation, loss, chunked and ensembled inference.

    Normalisation statistics live in buffers, so a checkpoint carries them. Set them once from the
    dataset with :meth:`set_normalization`.

    Args:
        config: The policy configuration.
        stats: Optional normalisation statistics (see :meth:`set_normalization`).
        load_pretrained: Load the ImageNet backbone weights that ``config.pretrained_backbone`` asks
            for. False builds the same network without them, for a checkpoint's weights to fill
            (``fewt_policy.train.load_policy``) or to count parameters and FLOPs.
    """

    def __init__(self, config: FEWTConfig, stats: Mapping[str, Mapping[str, torch.Tensor]] | None = None,
                 load_pretrained: bool = True) -> None:
        super().__init__()
        self.config = config
        self.model = FEWT(config, load_pretrained)
        dims = {QPOS: config.state_dim, ACTIONS: config.action_dim, IMU: config.imu_dim}
        for key in self._stat_keys:
            dim = dims[key]
            self.register_buffer(f"{key}_mean", torch.zeros(dim))
            self.register_buffer(f"{key}_std", torch.ones(dim))
        self.register_buffer("image_mean", torch.tensor(IMAGENET_MEAN)[:, None, None], persistent=False)
        self.register_buffer("image_std", torch.tensor(IMAGENET_STD)[:, None, None], persistent=False)
        if stats is not None:
            self.set_normalization(stats)
        self.reset()

    # -- normalisation ------------------------------------------------------------------------

    @property
    def _stat_keys(self) -> tuple[str, ...]:
        """The normalised inputs and outputs: qpos, actions, and the IMU when it is used."""
        return (QPOS, ACTIONS) + ((IMU,) if self.config.use_imu else ())

    def set_normalization(self, stats: Mapping[str, Mapping[str, torch.Tensor]]) -> None:
        """Store ``{"qpos": {"mean", "std"}, "actions": {...}, ("imu": {...})}``; std is clipped at 1e-2."""
        for key in self._stat_keys:
            if key not in stats:
                raise ValueError(f"normalisation stats lack {key!r}; got keys {sorted(stats)}")
            mean = torch.as_tensor(stats[key]["mean"], dtype=torch.float32).flatten()
            std = torch.as_tensor(stats[key]["std"], dtype=torch.float32).flatten()
            buf = getattr(self, f"{key}_mean")
            if mean.shape != buf.shape or std.shape != buf.shape:
                raise ValueError(
                    f"normalisation stats for {key!r} have shapes {tuple(mean.shape)}/{tuple(std.shape)}; "
                    f"the config expects ({buf.numel()},)"
                )
            if not (torch.isfinite(mean).all() and torch.isfinite(std).all()):
                raise ValueError(f"normalisation stats for {key!r} are not finite")
            buf.copy_(mean)
            getattr(self, f"{key}_std").copy_(std.clamp_min(STD_CLIP))

    def normalization_stats(self) -> dict[str, dict[str, torch.Tensor]]:
        """The stored statistics, as :meth:`set_normalization` takes them."""
        return {k: {"mean": getattr(self, f"{k}_mean").clone(), "std": getattr(self, f"{k}_std").clone()}
                for k in self._stat_keys}

    def _norm(self, key: str, x: torch.Tensor) -> torch.Tensor:
        return (x - getattr(self, f"{key}_mean")) / getattr(self, f"{key}_std")

    def _prepare(self, obs: Mapping[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        qpos = self._norm(QPOS, obs[QPOS].float())
        images = (obs[IMAGES].float() - self.image_mean) / self.image_std
        imu = self._norm(IMU, obs[IMU].float()) if self.config.use_imu else None
        return qpos, images, imu

    # -- validation ---------------------------------------------------------------------------

    def validate(self, batch: Mapping[str, torch.Tensor], training: bool) -> None:
        """Raise a ValueError naming the key, the shape received and the shape expected."""
        c = self.config
        if not isinstance(batch, Mapping):
            raise ValueError(f"expected a dict batch; got {type(batch).__name__}")
        required = [QPOS, IMAGES] + ([IMU] if c.use_imu else []) + ([ACTIONS, IS_PAD] if training else [])
        missing = [k for k in required if k not in batch]
        if missing:
            raise ValueError(f"batch is missing keys {missing}; it has {sorted(batch)}")
        for key in required:  # the type first: a numpy array has no .dim()
            if not isinstance(batch[key], torch.Tensor):
                raise TypeError(f"batch[{key!r}] must be a torch.Tensor; got {type(batch[key]).__name__}"
                                + ("" if training else " (select_action takes numpy: fewt_policy.observation)"))
        b = batch[QPOS].shape[0] if batch[QPOS].dim() > 0 else -1
        expected = {
            QPOS: (b, c.state_dim),
            IMAGES: (b, len(c.cameras), 3, *c.image_size),
            IMU: (b, c.imu_dim),
            ACTIONS: (b, c.chunk_size, c.action_dim),
            IS_PAD: (b, c.chunk_size),
        }
        names = {
            QPOS: "(B, state_dim)", IMAGES: "(B, n_cam, 3, H, W)", IMU: "(B, imu_dim)",
            ACTIONS: "(B, chunk_size, action_dim)", IS_PAD: "(B, chunk_size)",
        }
        for key in required:
            value = batch[key]
            if tuple(value.shape) != expected[key]:
                raise ValueError(
                    f"batch[{key!r}] has shape {tuple(value.shape)}; expected {expected[key]} {names[key]} "
                    f"for cameras={c.cameras}, image_size={c.image_size}"
                )
            if key == IS_PAD:
                if value.dtype != torch.bool:
                    raise ValueError(f"batch['is_pad'] must be bool; got {value.dtype}")
            elif not torch.isfinite(value).all():
                raise ValueError(f"batch[{key!r}] contains non-finite values (NaN or inf)")
        check_image_tensor(batch[IMAGES], "batch['images']")

    # -- training -----------------------------------------------------------------------------

    def forward(self, batch: Mapping[str, torch.Tensor],
                augment_shift: int = 0) -> tuple[torch.Tensor, dict[str, float]]:
        """Loss of a training or validation batch (works in train and eval mode).

        The L1 term averages over valid (non-padded) entries only; the KL term is summed over latent
        dims and averaged over the batch, weighted by ``kl_weight``. In train mode the images are
        first shifted by up to ``augment_shift`` pixels (:func:`random_shift`; the training setup's
        ``augment_shift``, which the trainer passes).

        Returns:
            ``(loss, {"l1", "kl", "loss"})``.
        """
        self.validate(batch, training=True)
        qpos, images, imu = self._prepare(batch)
        if self.training and augment_shift:
            images = random_shift(images, augment_shift)
        target = self._norm(ACTIONS, batch[ACTIONS].float())
        is_pad = batch[IS_PAD]
        pred, (mu, logvar) = self.model(qpos, images, imu, target, is_pad)
        valid = (~is_pad).unsqueeze(-1).to(pred.dtype)  # (B, K, 1)
        n_valid = (valid.sum() * pred.shape[-1]).clamp_min(1)
        l1 = ((pred - target).abs() * valid).sum() / n_valid
        if mu is not None:
            kl = (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp())).sum(-1).mean()
        else:
            kl = l1.new_zeros(())
        loss = l1 + self.config.kl_weight * kl
        return loss, {"l1": l1.item(), "kl": kl.item(), "loss": loss.item()}

    # -- inference ----------------------------------------------------------------------------

    def set_inference(self, temporal_ensemble_coeff: float | None, n_action_steps: int | None = None) -> None:
        """Switch between chunk queue and temporal ensembling (the policy's and the network's config agree)."""
        self.config = self.config.replace(temporal_ensemble_coeff=temporal_ensemble_coeff,
                                          n_action_steps=n_action_steps)
        self.model.config = self.config
        self.reset()

    def reset(self) -> None:
        """Clear the action queue and the ensembler; call at the start of every episode."""
        self._queue: deque[torch.Tensor] = deque()
        coeff = self.config.temporal_ensemble_coeff
        self._ensembler = TemporalEnsembler(coeff, self.config.chunk_size) if coeff is not None else None

    def prepare_observation(self, obs: Mapping[str, object]) -> dict[str, torch.Tensor]:
        """An observation in the input contract (:mod:`fewt_policy.observation`) as a checked batch.

        numpy or torch, batched or not, uint8 images (scaled by 1/255) or float images in [0, 1], a
        camera mapping in HWC or CHW or one ``(B, N, 3, H, W)`` array; returns float32 tensors on the
        policy's device, ``qpos (B, S)``, ``images (B, N, 3, H, W)`` in [0, 1] (and ``imu (B, D)``).
        """
        batch = to_policy_batch(obs, self.config, device=self.qpos_mean.device)
        self.validate(batch, training=False)
        return batch

    @torch.inference_mode()
    def predict_action_chunk(self, obs: Mapping[str, object]) -> torch.Tensor:
        """The chunk ``(B, K, A)`` in environment units, with z = 0, for an observation in the input
        contract (:meth:`prepare_observation`)."""
        return self._chunk(self.prepare_observation(obs))

    def _chunk(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """z = 0, normalised inputs, denormalised chunk ``(B, K, A)``: the inference path, unchecked."""
        qpos, images, imu = self._prepare(obs)
        pred, _ = self.model(qpos, images, imu)
        return pred * self.actions_std + self.actions_mean

    @torch.inference_mode()
    def select_action(self, obs: Mapping[str, object]) -> torch.Tensor:
        """The next action ``(B, A)`` in environment units: from the chunk queue, or temporally ensembled
        every step.

        ``obs`` follows the input contract (:mod:`fewt_policy.observation`): an environment
        observation as it comes (numpy, uint8 ``(H, W, 3)`` per camera), or torch tensors; a float
        image outside [0, 1] is refused. The batch axis of the result is there even when ``obs`` has none.
        """
        if self._ensembler is not None:
            return self._ensembler.update(self.predict_action_chunk(obs))
        if not self._queue:
            chunk = self.predict_action_chunk(obs)[:, : self.config.action_steps]  # (B, n, A)
            self._queue.extend(chunk.unbind(1))
        return self._queue.popleft()

    # -- optimisation -------------------------------------------------------------------------

    def make_optimizer(self) -> torch.optim.Optimizer:
        """AdamW over :meth:`parameter_groups` with the config's weight decay (fused kernel when available)."""
        groups = self.parameter_groups()
        try:
            return torch.optim.AdamW(groups, lr=self.config.lr, weight_decay=self.config.weight_decay, fused=True)
        except (RuntimeError, TypeError):  # a device without the fused kernel
            return torch.optim.AdamW(groups, lr=self.config.lr, weight_decay=self.config.weight_decay)

    def parameter_groups(self) -> list[dict]:
        """AdamW groups: the backbone at ``lr_backbone``, everything else at ``lr``."""
        backbone, rest = [], []
        for name, p in self.named_parameters():
            if p.requires_grad:
                (backbone if name.startswith("model.backbone.") else rest).append(p)
        return [
            {"params": rest, "lr": self.config.lr},
            {"params": backbone, "lr": self.config.lr_backbone},
        ]


class InferenceGraph(nn.Module):
    """A policy's inference path with z = 0 as a plain ``forward(qpos, images[, imu]) -> (B, K, A)``.

    The one wrapper behind ONNX export (``raw=True``), FLOP counting and CAMs (``raw=False``).

    Args:
        policy: The policy; its weights and normalisation buffers are shared, not copied.
        raw: ``True``: inputs in environment units (qpos and IMU as recorded, images in [0, 1]) and the
            chunk denormalised, the graph a robot runs. ``False``: normalised inputs and outputs, the
            network alone (what Table I counts).
    """

    def __init__(self, policy: FEWTPolicy, raw: bool = True) -> None:
        super().__init__()
        self.policy, self.raw = policy, raw

    def forward(self, qpos: torch.Tensor, images: torch.Tensor, imu: torch.Tensor | None = None) -> torch.Tensor:
        """``(B, S), (B, N, 3, H, W)[, (B, imu_dim)] -> (B, K, A)``."""
        if self.raw:
            return self.policy._chunk({QPOS: qpos, IMAGES: images} | ({IMU: imu} if imu is not None else {}))
        pred, _ = self.policy.model(qpos, images, imu)
        return pred
