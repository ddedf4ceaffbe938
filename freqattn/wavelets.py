"""Discrete wavelet transforms on torch tensors, coefficient-exact with PyWavelets.

The functions mirror PyWavelets' API (``pywt.dwt``, ``pywt.dwt2``, ``pywt.wavedec2``, ...) on
batched torch tensors: same coefficient names, order, signs and shapes, for any wavelet that
``pywt.Wavelet`` knows (filters are taken from PyWavelets) and the extension modes ``zero``,
``constant``, ``symmetric``, ``reflect``, ``periodic`` and ``periodization``. They are plain torch
operations (index gathers and strided convolutions), so they are differentiable, run in
float16/bfloat16, accept channels_last inputs, trace under ``torch.compile`` and export to ONNX.

Conventions (PyWavelets', see its "2D coordinate conventions"): for a 2x2 block ``[[a, b], [c, d]]``
and the Haar wavelet, ``cA = (a+b+c+d)/2``, ``cH = (a+b-c-d)/2`` (high-pass along H: horizontal
edges), ``cV = (a-b+c-d)/2`` (high-pass along W: vertical edges) and ``cD = (a-b-c+d)/2``.

Axis legend: ``B`` batch, ``C`` channels, ``H``/``W`` height/width, ``L`` length, ``...`` any
leading dimensions.

The Haar wavelet (``"haar"``/``"db1"``) takes a fast path. In eager mode, float32/float64
contiguous CPU tensors go through a small compiled C kernel that makes one pass over memory
(:mod:`freqattn._native`, built on first use; its gradient is the other direction of the
transform); everything else uses a 2x2 stride-2 convolution. Under ``torch.compile`` it is fused
arithmetic (inductor turns it into a single pass too), and tracing or ONNX export see the
convolution.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Sequence

import numpy as np
import pywt
import torch
import torch.nn.functional as F
from torch import nn

from . import _native

logger = logging.getLogger(__name__)

__all__ = [
    "MODES",
    "dwt",
    "idwt",
    "dwt2",
    "idwt2",
    "wavedec",
    "waverec",
    "wavedec2",
    "waverec2",
    "dwt_max_level",
    "DWT1d",
    "IDWT1d",
    "DWT2d",
    "IDWT2d",
]

MODES = ("zero", "constant", "symmetric", "reflect", "periodic", "periodization")
_HAAR_NAMES = ("haar", "db1")

Coeffs2 = tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor, torch.Tensor]]


# ----------------------------------------------------------------------------------------------
# helpers


def _load_filters() -> dict[str, tuple[tuple[np.ndarray, ...], int]]:
    """Every pywt discrete wavelet: ((dec_lo, dec_hi, rec_lo, rec_hi) as float64 arrays, dec_len).

    Read once at import (a few ms for pywt's 106 wavelets), because ``torch.compile`` cannot trace
    into pywt's Cython objects (``pywt.wavelist``, ``pywt.Wavelet``); it does trace numpy on
    constant arrays. Some biorthogonal banks have filters of different lengths; they are zero-padded
    to equal length, as pywt pads them.
    """
    out = {}
    for name in pywt.wavelist(kind="discrete"):
        w = pywt.Wavelet(name)
        banks = [np.asarray(f, dtype=np.float64) for f in w.filter_bank]
        length = max(len(f) for f in banks)
        out[name] = (tuple(np.pad(f, (0, length - len(f))) for f in banks), w.dec_len)
    return out


_FILTERS = _load_filters()


def _wavelet_name(wavelet: str | pywt.Wavelet) -> str:
    name = wavelet.name if isinstance(wavelet, pywt.Wavelet) else wavelet
    if isinstance(name, str) and name not in _FILTERS and name in pywt.wavelist(kind="continuous"):
        raise ValueError(f"{name!r} is a continuous wavelet (pywt.ContinuousWavelet, for the CWT); the DWT needs a "
                         "discrete one, e.g. 'haar', 'db2', 'sym4', 'bior2.2' (see pywt.wavelist(kind='discrete'))")
    if not isinstance(name, str) or name not in _FILTERS:
        raise ValueError(
            f"unknown wavelet {wavelet!r}; expected a discrete wavelet name that pywt.Wavelet knows, "
            f"e.g. 'haar', 'db2', 'sym4', 'bior2.2' (see pywt.wavelist(kind='discrete'))"
        )
    return name


def _check_mode(mode: str) -> str:
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}; expected one of {MODES}")
    return mode


def _filters(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(dec_lo, dec_hi, rec_lo, rec_hi) of a pywt wavelet as float64 arrays of equal length."""
    return _FILTERS[name][0]  # type: ignore[return-value]


def _max_level(data_len: int, filt_len: int) -> int:
    """pywt.dwt_max_level in integers: the largest k with (filt_len - 1) * 2**k <= data_len."""
    if filt_len <= 1 or data_len < filt_len - 1:
        return 0
    return (data_len // (filt_len - 1)).bit_length() - 1


def _tensor(a: np.ndarray, like: torch.Tensor) -> torch.Tensor:
    dtype = like.dtype if like.is_floating_point() else torch.get_default_dtype()
    return torch.as_tensor(np.ascontiguousarray(a), dtype=dtype, device=like.device)


def _coeff_len(n: int, filt_len: int, mode: str) -> int:
    if mode == "periodization":
        return (n + 1) // 2
    return (n + filt_len - 1) // 2


def dwt_max_level(data_len: int, wavelet: str | pywt.Wavelet) -> int:
    """The deepest useful decomposition level, as ``pywt.dwt_max_level``."""
    return _max_level(data_len, _FILTERS[_wavelet_name(wavelet)][1])


@functools.lru_cache(maxsize=512)
def _extension_index(n: int, left: int, right: int, mode: str) -> tuple[np.ndarray, bool]:
    """Index map that extends a length-``n`` axis by ``left``/``right`` samples as pywt does.

    Returns ``(index, zero_fill)``; with ``zero_fill`` the out-of-range positions hold ``-1`` and must
    be filled with zeros (mode ``zero``).
    """
    i = np.arange(-left, n + right)
    if mode == "zero":
        return np.where((i >= 0) & (i < n), i, -1), True
    if mode == "constant":
        return np.clip(i, 0, n - 1), False
    if mode == "symmetric":  # half-sample symmetric: ... x1 x0 | x0 x1 ... x_{n-1} | x_{n-1} ...
        j = np.mod(i, 2 * n)
        return np.where(j < n, j, 2 * n - 1 - j), False
    if mode == "reflect":  # whole-sample symmetric: ... x2 x1 | x0 x1 ... x_{n-1} | x_{n-2} ...
        if n == 1:
            raise ValueError("mode 'reflect' needs an axis length greater than 1; got 1")
        j = np.mod(i, 2 * n - 2)
        return np.where(j < n, j, 2 * n - 2 - j), False
    if mode == "periodic":
        return np.mod(i, n), False
    if mode == "periodization":  # odd lengths first repeat their last sample, then wrap
        m = n + (n % 2)
        return np.minimum(np.mod(i, m), n - 1), False
    raise ValueError(f"unknown mode {mode!r}; expected one of {MODES}")


def _extend(x: torch.Tensor, dim: int, left: int, right: int, mode: str) -> torch.Tensor:
    """Extend ``x`` along ``dim`` by ``left``/``right`` samples with pywt's extension ``mode``."""
    tracing = torch.compiler.is_compiling()
    # Note: while tracing (torch.export, ONNX, torch.compile) the zero pad is always emitted, so that an
    # exported graph with a symbolic size pads odd sizes: the shortcut would fix the parity at export.
    if not tracing and left == 0 and right == 0:
        return x
    n = x.shape[dim]
    if mode == "zero" and left <= n and right <= n:
        pad = [0, 0] * (x.dim() - 1 - (dim % x.dim())) + [left, right]
        return F.pad(x, pad)
    # Not cached while tracing (torch.compile traces the numpy instead; no lru_cache warning).
    lookup = _extension_index.__wrapped__ if tracing else _extension_index
    index, zero_fill = lookup(n, left, right, mode)
    if zero_fill:
        x = torch.cat([x, x.new_zeros(x.shape[:dim % x.dim()] + (1,) + x.shape[dim % x.dim() + 1 :])], dim=dim)
        index = np.where(index < 0, n, index)
    return torch.index_select(x, dim, torch.as_tensor(index, device=x.device))


def _pads(n: int, filt_len: int, mode: str) -> tuple[int, int, int]:
    """(left, right, coefficient length) of the one-level transform of a length-``n`` axis."""
    out = _coeff_len(n, filt_len, mode)
    if mode == "periodization":
        left = filt_len // 2 - 1
        return left, 2 * out + filt_len - 2 - left - n, out
    return filt_len - 2, 2 * out - n, out


def _is_haar(name: str) -> bool:
    return name in _HAAR_NAMES


def _as_grouped(x: torch.Tensor, keep: int) -> tuple[torch.Tensor, tuple[int, ...]]:
    """View ``(..., C, *spatial)`` as ``(N, C, *spatial)`` for a grouped (per-channel) convolution.

    The transforms run as depthwise convolutions with one group per channel (the fastest eager
    formulation made of PyTorch operators; only the compiled Haar kernel beats it), which keeps the
    output in ``(N, C * bands, ...)`` order, so the bands can be split off without a copy.
    """
    lead = tuple(x.shape[: x.dim() - keep])
    channels = lead[-1] if lead else 1
    return x.reshape((-1, channels) + tuple(x.shape[x.dim() - keep :])), lead


def _check_input(x: torch.Tensor, min_rank: int, fn: str) -> None:
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{fn} expects a torch.Tensor; got {type(x).__name__}")
    if x.dim() < min_rank:
        raise ValueError(f"{fn} expects a tensor with at least {min_rank} dimensions; got shape {tuple(x.shape)}")
    if not x.is_floating_point():
        raise ValueError(f"{fn} expects a floating-point tensor; got dtype {x.dtype}")
    if any(s == 0 for s in x.shape[x.dim() - min_rank :]):
        raise ValueError(f"{fn} cannot transform an empty axis; got shape {tuple(x.shape)}")


# ----------------------------------------------------------------------------------------------
# one-level 1-D


def dwt(x: torch.Tensor, wavelet: str | pywt.Wavelet = "haar", mode: str = "zero") -> tuple[torch.Tensor, torch.Tensor]:
    """One-level 1-D DWT along the last axis, as ``pywt.dwt(x, wavelet, mode, axis=-1)``.

    Args:
        x: Tensor of shape ``(..., L)``.
        wavelet: A pywt discrete wavelet name or ``pywt.Wavelet``.
        mode: Signal extension mode, one of ``MODES``.

    Returns:
        ``(cA, cD)``, each of shape ``(..., L')`` with ``L' = pywt.dwt_coeff_len(L, filt_len, mode)``.
    """
    _check_input(x, 1, "dwt")
    name, mode = _wavelet_name(wavelet), _check_mode(mode)
    dec_lo, dec_hi, _, _ = _filters(name)
    flat, lead = _as_grouped(x, 1)  # (N, C, L)
    left, right, out = _pads(x.shape[-1], len(dec_lo), mode)
    flat = _extend(flat, -1, left, right, mode)
    channels = flat.shape[1]
    weight = _tensor(np.stack([dec_lo[::-1], dec_hi[::-1]])[:, None], flat).repeat(channels, 1, 1)  # (2C, 1, F)
    y = F.conv1d(flat, weight, stride=2, groups=channels)  # (N, 2C, L')
    y = y.reshape(lead + (2, out))
    return y[..., 0, :], y[..., 1, :]


def idwt(
    coeffs: Sequence[torch.Tensor | None], wavelet: str | pywt.Wavelet = "haar", mode: str = "zero"
) -> torch.Tensor:
    """One-level inverse 1-D DWT along the last axis, as ``pywt.idwt(cA, cD, wavelet, mode)``.

    Args:
        coeffs: ``(cA, cD)``, each ``(..., L')``; either may be ``None`` (treated as zeros).
        wavelet: The wavelet used for the forward transform.
        mode: The extension mode used for the forward transform.

    Returns:
        Tensor of shape ``(..., 2 L' - F + 2)`` (``(..., 2 L')`` for periodization), where F is the
        filter length; crop it to the original length after an odd-length forward transform.
    """
    if len(coeffs) != 2:
        raise ValueError(f"idwt expects (cA, cD); got a sequence of length {len(coeffs)}")
    ca, cd = coeffs
    if ca is None and cd is None:
        raise ValueError("idwt: at least one of cA, cD must be a tensor")
    ref = ca if ca is not None else cd
    _check_input(ref, 1, "idwt")
    ca = torch.zeros_like(ref) if ca is None else ca
    cd = torch.zeros_like(ref) if cd is None else cd
    if ca.shape != cd.shape:
        raise ValueError(f"idwt: cA and cD must have the same shape; got {tuple(ca.shape)} and {tuple(cd.shape)}")
    name, mode = _wavelet_name(wavelet), _check_mode(mode)
    _, _, rec_lo, rec_hi = _filters(name)
    flen = len(rec_lo)
    lead, n = tuple(ca.shape[:-1]), ca.shape[-1]
    channels = lead[-1] if lead else 1
    y = torch.stack([ca, cd], dim=-2).reshape(-1, 2 * channels, n)  # (N, 2C, L')
    weight = _tensor(np.stack([rec_lo, rec_hi])[:, None], y).repeat(channels, 1, 1)  # (2C, 1, F)
    full = F.conv_transpose1d(y, weight, stride=2, groups=channels)  # (N, C, 2 L' + F - 2)
    rec = _crop_rec(full, -1, n, flen, mode)
    return rec.reshape(lead + (rec.shape[-1],))


def _crop_rec(full: torch.Tensor, dim: int, n: int, flen: int, mode: str) -> torch.Tensor:
    """Turn a full transposed convolution along ``dim`` into pywt's reconstruction."""
    if mode == "periodization":
        period = 2 * n
        left = flen // 2 - 1
        total = full.shape[dim]
        reps = -(-total // period)
        full = F.pad(full.movedim(dim, -1), (0, reps * period - total))
        folded = full.reshape(full.shape[:-1] + (reps, period)).sum(-2)
        return torch.roll(folded, shifts=-left, dims=-1).movedim(-1, dim)
    start = flen - 2
    return full.narrow(dim, start, 2 * n - flen + 2)


# ----------------------------------------------------------------------------------------------
# one-level 2-D


def _outer_kernels(f_h: np.ndarray, f_w: np.ndarray, g_h: np.ndarray, g_w: np.ndarray) -> np.ndarray:
    """Kernels of the bands (cA, cH, cV, cD) from low (f) and high (g) filters per axis."""
    return np.stack([np.outer(f_h, f_w), np.outer(g_h, f_w), np.outer(f_h, g_w), np.outer(g_h, g_w)])[:, None]


@functools.lru_cache(maxsize=256)
def _band_kernels(name: str, inverse: bool, dtype: torch.dtype, device: torch.device, channels: int) -> torch.Tensor:
    """The (cA, cH, cV, cD) kernels repeated per channel, ``(4C, 1, F, F)``; cached (they are constants)."""
    dec_lo, dec_hi, rec_lo, rec_hi = _filters(name)
    if inverse:
        k = _outer_kernels(rec_lo, rec_lo, rec_hi, rec_hi)
    else:
        lo, hi = dec_lo[::-1], dec_hi[::-1]
        k = _outer_kernels(lo, lo, hi, hi)
    return torch.as_tensor(np.ascontiguousarray(k), dtype=dtype, device=device).repeat(channels, 1, 1, 1)


def _kernels(name: str, inverse: bool, like: torch.Tensor, channels: int) -> torch.Tensor:
    # Note: never cache while tracing (torch.compile / torch.export): the cache would keep fake tensors.
    if torch.compiler.is_compiling():
        return _band_kernels.__wrapped__(name, inverse, like.dtype, like.device, channels)
    return _band_kernels(name, inverse, like.dtype, like.device, channels)


def _dwt2_stacked(x: torch.Tensor, name: str, mode: str) -> torch.Tensor:
    """One-level 2-D DWT of ``(..., H, W)`` into stacked bands ``(..., 4, H', W')``."""
    h, w = x.shape[-2:]
    flat, lead = _as_grouped(x, 2)  # (N, C, H, W)
    flen = 2 if _is_haar(name) else len(_filters(name)[0])
    lh, rh, oh = _pads(h, flen, mode)
    lw, rw, ow = _pads(w, flen, mode)
    flat = _extend(_extend(flat, -2, lh, rh, mode), -1, lw, rw, mode)
    if _is_haar(name) and _native.usable(flat):
        y = _native.haar_dwt2(flat)  # (N, C, 4, H', W'): the freqattn::haar_dwt2 op, one pass
    elif _is_haar(name) and torch.compiler.is_compiling():
        y = _native.haar_dwt2_torch(flat)  # (N, C, 4, H', W'), fused by inductor (bf16, GPU)
    else:
        channels = flat.shape[1]
        kernels = _kernels(name, False, flat, channels)  # (4C, 1, F, F)
        y = F.conv2d(flat, kernels, stride=2, groups=channels)  # (N, 4C, H', W')
    return y.reshape(lead + (4, oh, ow))


def dwt2(x: torch.Tensor, wavelet: str | pywt.Wavelet = "haar", mode: str = "zero") -> Coeffs2:
    """One-level 2-D DWT over the last two axes, as ``pywt.dwt2(x, wavelet, mode, axes=(-2, -1))``.

    Args:
        x: Tensor of shape ``(..., H, W)``, e.g. ``(B, C, H, W)``.
        wavelet: A pywt discrete wavelet name or ``pywt.Wavelet``.
        mode: Signal extension mode, one of ``MODES``.

    Returns:
        ``(cA, (cH, cV, cD))``, each of shape ``(..., H', W')``.
    """
    _check_input(x, 2, "dwt2")
    y = _dwt2_stacked(x, _wavelet_name(wavelet), _check_mode(mode))
    return y[..., 0, :, :], (y[..., 1, :, :], y[..., 2, :, :], y[..., 3, :, :])


def _idwt2_stacked(y: torch.Tensor, name: str, mode: str) -> torch.Tensor:
    """Inverse of :func:`_dwt2_stacked`: ``(..., 4, H', W')`` to ``(..., H, W)`` (uncropped)."""
    lead, (h, w) = tuple(y.shape[:-3]), y.shape[-2:]
    channels = lead[-1] if lead else 1
    if _is_haar(name) and _native.usable(y):
        return _native.haar_idwt2(y)  # Haar's reconstruction needs no cropping, in any mode
    if _is_haar(name) and torch.compiler.is_compiling():
        return _native.haar_idwt2_torch(y)  # no pywt call inside the traced graph
    flat = y.reshape((-1, 4 * channels, h, w))  # (N, 4C, H', W')
    flen = len(_filters(name)[2])
    kernels = _kernels(name, True, flat, channels)
    full = F.conv_transpose2d(flat, kernels, stride=2, groups=channels)  # (N, C, 2H' + F - 2, 2W' + F - 2)
    rec = _crop_rec(_crop_rec(full, -2, h, flen, mode), -1, w, flen, mode)
    return rec.reshape(lead + tuple(rec.shape[-2:]))


def idwt2(
    coeffs: tuple[torch.Tensor | None, tuple[torch.Tensor | None, torch.Tensor | None, torch.Tensor | None]],
    wavelet: str | pywt.Wavelet = "haar",
    mode: str = "zero",
) -> torch.Tensor:
    """One-level inverse 2-D DWT, as ``pywt.idwt2((cA, (cH, cV, cD)), wavelet, mode)``.

    Args:
        coeffs: ``(cA, (cH, cV, cD))``, each ``(..., H', W')``; any may be ``None`` (zeros).
        wavelet: The wavelet used for the forward transform.
        mode: The extension mode used for the forward transform.

    Returns:
        Tensor of shape ``(..., H, W)``; crop it after an odd-sized forward transform.
    """
    try:
        ca, (ch, cv, cd) = coeffs
    except (TypeError, ValueError) as err:
        raise ValueError("idwt2 expects coefficients as (cA, (cH, cV, cD))") from err
    bands = [ca, ch, cv, cd]
    ref = next((b for b in bands if b is not None), None)
    if ref is None:
        raise ValueError("idwt2: at least one band must be a tensor")
    _check_input(ref, 2, "idwt2")
    for b in bands:
        if b is not None and b.shape != ref.shape:
            shapes = [tuple(b.shape) for b in bands if b is not None]
            raise ValueError(f"idwt2: all bands must have the same shape; got {shapes}")
    y = torch.stack([torch.zeros_like(ref) if b is None else b for b in bands], dim=-3)
    return _idwt2_stacked(y, _wavelet_name(wavelet), _check_mode(mode))


# ----------------------------------------------------------------------------------------------
# multi-level


def _resolve_level(level: int | None, size: int, name: str, fn: str) -> int:
    max_level = _max_level(size, _FILTERS[name][1])
    if level is None:
        return max_level
    if not isinstance(level, int) or level < 0:
        raise ValueError(f"{fn}: level must be a non-negative int; got {level!r}")
    if level > max_level:
        # pywt only warns here (boundary effects); we follow it.
        logger.warning("%s: level %d is larger than the maximum useful level %d", fn, level, max_level)
    return level


def wavedec(
    x: torch.Tensor, wavelet: str | pywt.Wavelet = "haar", mode: str = "zero", level: int | None = None
) -> list[torch.Tensor]:
    """Multi-level 1-D DWT along the last axis, as ``pywt.wavedec``.

    Returns:
        ``[cAn, cDn, ..., cD1]``, coarse to fine.
    """
    _check_input(x, 1, "wavedec")
    name = _wavelet_name(wavelet)
    level = _resolve_level(level, x.shape[-1], name, "wavedec")
    details = []
    a = x
    for _ in range(level):
        a, d = dwt(a, name, mode)
        details.append(d)
    return [a] + details[::-1]


def waverec(coeffs: Sequence[torch.Tensor], wavelet: str | pywt.Wavelet = "haar", mode: str = "zero") -> torch.Tensor:
    """Multi-level inverse of :func:`wavedec`, as ``pywt.waverec``."""
    if len(coeffs) < 1:
        raise ValueError("waverec expects [cAn, cDn, ..., cD1]; got an empty sequence")
    a = coeffs[0]
    for d in coeffs[1:]:
        if a.shape[-1] == d.shape[-1] + 1:  # odd length at the finer level: pywt trims the extra sample
            a = a[..., :-1]
        a = idwt((a, d), wavelet, mode)
    return a


def wavedec2(
    x: torch.Tensor, wavelet: str | pywt.Wavelet = "haar", mode: str = "zero", level: int | None = None
) -> list:
    """Multi-level 2-D DWT over the last two axes, as ``pywt.wavedec2``.

    Returns:
        ``[cAn, (cHn, cVn, cDn), ..., (cH1, cV1, cD1)]``, coarse to fine.
    """
    _check_input(x, 2, "wavedec2")
    name = _wavelet_name(wavelet)
    level = _resolve_level(level, min(x.shape[-2:]), name, "wavedec2")
    details = []
    a = x
    for _ in range(level):
        a, d = dwt2(a, name, mode)
        details.append(d)
    return [a] + details[::-1]


def waverec2(coeffs: Sequence, wavelet: str | pywt.Wavelet = "haar", mode: str = "zero") -> torch.Tensor:
    """Multi-level inverse of :func:`wavedec2`, as ``pywt.waverec2``."""
    if len(coeffs) < 1:
        raise ValueError("waverec2 expects [cAn, (cHn, cVn, cDn), ...]; got an empty sequence")
    a = coeffs[0]
    for d in coeffs[1:]:
        h, w = d[0].shape[-2:]
        a = a[..., :h, :w]  # pywt trims an extra row/column left by odd sizes
        a = idwt2((a, tuple(d)), wavelet, mode)
    return a


# ----------------------------------------------------------------------------------------------
# modules


class _WaveletModule(nn.Module):
    def __init__(self, wavelet: str | pywt.Wavelet = "haar", mode: str = "zero") -> None:
        super().__init__()
        self.wavelet = _wavelet_name(wavelet)
        self.mode = _check_mode(mode)

    def extra_repr(self) -> str:
        return f"wavelet={self.wavelet!r}, mode={self.mode!r}"


class DWT1d(_WaveletModule):
    """One-level 1-D DWT along the last axis with the two bands stacked.

    ``(B, C, L) -> (B, C, 2, L')`` in the order (cA, cD); any leading dims are allowed.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Transform ``x`` of shape ``(..., L)`` into ``(..., 2, L')``."""
        return torch.stack(dwt(x, self.wavelet, self.mode), dim=-2)


class IDWT1d(_WaveletModule):
    """Inverse of :class:`DWT1d`: ``(B, C, 2, L') -> (B, C, L)``, cropped to ``length`` when given."""

    def forward(self, y: torch.Tensor, length: int | None = None) -> torch.Tensor:
        """Reconstruct from stacked bands ``(..., 2, L')``; ``length`` crops to the original size."""
        if y.dim() < 2 or y.shape[-2] != 2:
            raise ValueError(f"IDWT1d expects stacked bands (..., 2, L'); got shape {tuple(y.shape)}")
        x = idwt((y[..., 0, :], y[..., 1, :]), self.wavelet, self.mode)
        return x if length is None else x[..., :length]


class DWT2d(_WaveletModule):
    """One-level 2-D DWT with the four sub-bands stacked on a new axis.

    ``(B, C, H, W) -> (B, C, 4, H', W')`` in the order cA, cH, cV, cD (PyWavelets' names and
    signs; ``H' = ceil(H / 2)`` for Haar).
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Transform ``x`` of shape ``(..., H, W)`` into ``(..., 4, H', W')``."""
        _check_input(x, 2, "DWT2d")
        return _dwt2_stacked(x, self.wavelet, self.mode)


class IDWT2d(_WaveletModule):
    """Inverse of :class:`DWT2d`: ``(B, C, 4, H', W') -> (B, C, H, W)``."""

    def forward(self, y: torch.Tensor, size: tuple[int, int] | None = None) -> torch.Tensor:
        """Reconstruct from stacked bands; ``size=(H, W)`` crops to the original size."""
        if y.dim() < 3 or y.shape[-3] != 4:
            raise ValueError(f"IDWT2d expects stacked bands (..., 4, H', W'); got shape {tuple(y.shape)}")
        x = _idwt2_stacked(y, self.wavelet, self.mode)
        return x if size is None else x[..., : size[0], : size[1]]
