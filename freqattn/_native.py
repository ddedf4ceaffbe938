"""The eager Haar fast path: a small C kernel, compiled on first use and called through ctypes.

A one-level Haar DWT needs one pass over memory, but no single eager PyTorch operator does it: the
depthwise stride-2 convolution costs about three passes on a CPU (oneDNN reorders its input and
output), and elementwise butterflies over strided views about as many. ``freqattn/csrc/haar.c``
does it in one pass (``docs/benchmarks.md``: about 1.2x ``clone()``).

It is used for float32/float64 contiguous CPU tensors in eager mode only (autograd, double
backward and forward-mode AD included); everything else (``torch.compile``, ``torch.jit``
tracing, ONNX export, fvcore's counting, ``torch.func`` transforms, other dtypes and devices,
channels_last) takes the convolution path, which is exact too. The library is built with
the system C compiler (``$CC``, else ``cc``/``gcc``/``clang``; about half a second) into
``$FREQATTN_CACHE_DIR`` (default ``~/.cache/freqattn``), written to a temporary file and renamed,
so concurrent first uses are safe. Without a compiler, or with ``FREQATTN_NATIVE=0``, the
convolution path is used for everything.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import torch
from einops import rearrange

logger = logging.getLogger(__name__)

__all__ = ["available", "disabled", "haar_dwt2", "haar_idwt2", "haar_dwt2_torch", "haar_idwt2_torch", "usable"]

_SOURCE = Path(__file__).with_name("csrc") / "haar.c"
_FLAGS = ("-O3", "-shared", "-fPIC", "-pthread")
_SUFFIX = {torch.float32: "f32", torch.float64: "f64"}
# Below this many elements the thread start-up (tens of microseconds) costs more than it saves.
_MIN_PER_THREAD = 1 << 16


def _cache_dir() -> Path:
    if os.environ.get("FREQATTN_CACHE_DIR"):
        return Path(os.environ["FREQATTN_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "freqattn"


def _compiler() -> str | None:
    if os.environ.get("CC"):
        return os.environ["CC"]
    return next((c for c in ("cc", "gcc", "clang") if shutil.which(c)), None)


def _build(cc: str, source: bytes) -> Path:
    key = hashlib.sha256(b"\0".join([source, cc.encode(), " ".join(_FLAGS).encode(),
                                     platform.machine().encode(), sys.platform.encode()])).hexdigest()[:16]
    out = _cache_dir() / f"haar-{key}.so"
    if out.is_file():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=".haar-", suffix=".so")
    os.close(fd)
    try:
        subprocess.run([cc, *_FLAGS, str(_SOURCE), "-o", tmp], check=True, capture_output=True, timeout=120)
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


@functools.cache
def _library() -> ctypes.CDLL | None:
    if os.environ.get("FREQATTN_NATIVE", "1") == "0":
        return None
    cc = _compiler()
    if cc is None:
        logger.info("no C compiler found: the Haar DWT uses its convolution path")
        return None
    try:
        lib = ctypes.CDLL(str(_build(cc, _SOURCE.read_bytes())))
    except (OSError, subprocess.SubprocessError) as err:
        detail = getattr(err, "stderr", b"") or b""
        logger.warning("building the Haar kernel with %s failed (%s%s): the convolution path is used",
                       cc, err, (": " + detail.decode(errors="replace").strip()) if detail else "")
        return None
    args = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64, ctypes.c_int64, ctypes.c_int]
    for kind in ("dwt2", "idwt2"):
        for suffix in _SUFFIX.values():
            fn = getattr(lib, f"freqattn_haar_{kind}_{suffix}")
            fn.argtypes, fn.restype = args, ctypes.c_int
    return lib


_disabled = 0


@contextlib.contextmanager
def disabled():
    """Within this context the convolution path is used everywhere (for comparisons and tests)."""
    global _disabled
    _disabled += 1
    try:
        yield
    finally:
        _disabled -= 1


def available() -> bool:
    """Whether the compiled kernel can be used in this process (builds it on the first call)."""
    return _library() is not None


def _functorch_wrapped(x: torch.Tensor) -> bool:
    """Whether ``x`` is a ``torch.func`` (vmap, grad, jvp) wrapper; True when PyTorch cannot tell us.

    The check is a private PyTorch function: if a release renames it, the kernel is not used for
    any tensor (the convolution path is always right), rather than every Haar call failing.
    """
    check = getattr(getattr(torch._C, "_functorch", None), "is_functorch_wrapped_tensor", None)
    return True if check is None else bool(check(x))


def usable(x: torch.Tensor) -> bool:
    """Whether ``x`` may take the compiled path: a plain contiguous float32/float64 CPU tensor, eager mode.

    The cheap, public checks come first: under ``torch.compile``, tracing or ONNX export, and with
    ``FREQATTN_NATIVE=0``, nothing else is consulted (so dynamo never meets the private functorch check
    and compiles FE-EMA without a graph break).
    """
    if _disabled or torch.compiler.is_compiling() or torch.jit.is_tracing() or torch.jit.is_scripting():
        return False
    if torch.onnx.is_in_onnx_export() or not available():
        return False
    return (
        type(x) is torch.Tensor  # not a FakeTensor or another subclass
        and x.device.type == "cpu"
        and x.dtype in _SUFFIX
        and x.is_contiguous()
        and not _functorch_wrapped(x)  # vmap, torch.func.grad
    )


def _run(kind: str, src: torch.Tensor, dst: torch.Tensor, planes: int, h2: int, w2: int) -> torch.Tensor:
    threads = max(1, min(torch.get_num_threads(), src.numel() // _MIN_PER_THREAD))
    fn = getattr(_library(), f"freqattn_haar_{kind}_{_SUFFIX[src.dtype]}")
    fn(src.data_ptr(), dst.data_ptr(), planes, h2, w2, threads)
    return dst


def haar_dwt2_torch(x: torch.Tensor) -> torch.Tensor:
    """The kernel's arithmetic in PyTorch ops: ``(..., H, W)`` (H, W even) to ``(..., 4, H/2, W/2)``.

    Elementwise butterflies that inductor fuses into one pass; used under ``torch.compile`` and for
    every tensor :func:`usable` turns away (the kernel's backward and jvp included).
    """
    # Note: the scale is applied before the stack so that inductor fuses everything into one pass.
    v = rearrange(x * 0.5, "... (h i) (w j) -> ... i j h w", i=2, j=2)
    a, b, c, d = v[..., 0, 0, :, :], v[..., 0, 1, :, :], v[..., 1, 0, :, :], v[..., 1, 1, :, :]
    s1, d1, s2, d2 = a + b, a - b, c + d, c - d
    return torch.stack([s1 + s2, s1 - s2, d1 + d2, d1 - d2], dim=-3)


def haar_idwt2_torch(y: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`haar_dwt2_torch`: ``(..., 4, h, w)`` to ``(..., 2h, 2w)``."""
    half = y * 0.5
    ll, lh, hl, hh = half[..., 0, :, :], half[..., 1, :, :], half[..., 2, :, :], half[..., 3, :, :]
    s1, s2, d1, d2 = ll + lh, ll - lh, hl + hh, hl - hh
    blocks = torch.stack([s1 + d1, s1 - d1, s2 + d2, s2 - d2], dim=-3)  # (..., i j, h, w)
    return rearrange(blocks, "... (i j) h w -> ... (h i) (w j)", i=2, j=2)


def _forward(x: torch.Tensor) -> torch.Tensor:
    x = x.contiguous()
    h, w = x.shape[-2:]
    y = torch.empty(x.shape[:-2] + (4, h // 2, w // 2), dtype=x.dtype, device=x.device)
    return _run("dwt2", x, y, x.numel() // (h * w), h // 2, w // 2)


def _inverse(y: torch.Tensor) -> torch.Tensor:
    y = y.contiguous()
    h2, w2 = y.shape[-2:]
    x = torch.empty(y.shape[:-3] + (2 * h2, 2 * w2), dtype=y.dtype, device=y.device)
    return _run("idwt2", y, x, y.numel() // (4 * h2 * w2), h2, w2)


def _transform(x: torch.Tensor, inverse: bool) -> torch.Tensor:
    """A gradient's or tangent's transform: the kernel when :func:`usable` allows, else the torch ops."""
    x = x.contiguous()
    if usable(x):
        return _HaarTransform.apply(x, inverse)
    return haar_idwt2_torch(x) if inverse else haar_dwt2_torch(x)


class _HaarTransform(torch.autograd.Function):
    # The Haar transform is linear and orthogonal: its tangent map is itself and its gradient
    # (the adjoint) is the other direction. The forward input was checked by the caller; a gradient
    # or tangent is checked again (it may be a functorch wrapper, or arrive inside disabled()).
    @staticmethod
    def forward(x, inverse: bool):
        return _inverse(x) if inverse else _forward(x)

    @staticmethod
    def setup_context(ctx, inputs, output):
        ctx.inverse = inputs[1]

    @staticmethod
    def backward(ctx, grad):
        return _transform(grad, not ctx.inverse), None

    @staticmethod
    def jvp(ctx, tangent, _):
        return _transform(tangent, ctx.inverse)


def haar_dwt2(x: torch.Tensor) -> torch.Tensor:
    """Haar bands of ``x`` ``(..., H, W)`` (H, W even) as ``(..., 4, H/2, W/2)``; check :func:`usable` first."""
    if x.dim() < 2 or x.shape[-2] % 2 or x.shape[-1] % 2:
        raise ValueError(f"haar_dwt2 needs even H and W; got shape {tuple(x.shape)}")
    return _HaarTransform.apply(x, False)


def haar_idwt2(y: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`haar_dwt2`: ``(..., 4, h, w)`` to ``(..., 2h, 2w)``."""
    if y.dim() < 3 or y.shape[-3] != 4:
        raise ValueError(f"haar_idwt2 expects stacked bands (..., 4, h, w); got shape {tuple(y.shape)}")
    return _HaarTransform.apply(y, True)
