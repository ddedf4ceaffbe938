"""A name -> class registry of the freqattn blocks, in the style of timm's ``create_act``."""

from __future__ import annotations

from collections.abc import Callable

from torch import nn

from .ema import EMA, FEEMA
from .fecam import FECAM
from .hwd import WaveletDownsample
from .ts_dwt import TSDWT

__all__ = ["create_block", "get_block", "list_blocks", "register_block"]

_BLOCKS: dict[str, Callable[..., nn.Module]] = dict(
    ema=EMA,
    fe_ema=FEEMA,
    hwd=WaveletDownsample,
    ts_dwt=TSDWT,
    fecam=FECAM,
)


def list_blocks() -> list[str]:
    """Sorted names of the registered blocks."""
    return sorted(_BLOCKS)


def register_block(name: str, cls: Callable[..., nn.Module]) -> None:
    """Register ``cls`` under ``name``; it must take the channel count as its first argument."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"register_block: name must be a non-empty str; got {name!r}")
    if name in _BLOCKS:
        raise ValueError(f"register_block: {name!r} is already registered to {_BLOCKS[name]!r}")
    _BLOCKS[name] = cls


def get_block(name: str | Callable[..., nn.Module]) -> Callable[..., nn.Module]:
    """Resolve a block name (or pass a class / partial through)."""
    if callable(name) and not isinstance(name, nn.Module):
        return name
    if isinstance(name, str) and name.lower() in _BLOCKS:
        return _BLOCKS[name.lower()]
    raise ValueError(f"unknown block {name!r}; choose from {list_blocks()}")


def create_block(name: str | Callable[..., nn.Module], channels: int, **kwargs) -> nn.Module:
    """Build a block by name: ``create_block("fe_ema", 512, factor=16)``."""
    return get_block(name)(channels, **kwargs)
