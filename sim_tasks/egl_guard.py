"""Software EGL (Mesa's llvmpipe) and triton in one process, in any import order.

Mesa's llvmpipe and triton each carry their own LLVM. Loading triton after llvmpipe's LLVM is in
the process (that is, after anything rendered with ``MUJOCO_GL=egl`` on a machine without a GPU
driver: our environments, gym_aloha's dm_control ones) crashes with SIGSEGV inside
``triton._C.libtriton``; the other order is harmless.

:func:`guard_triton` runs when ``sim_tasks`` is imported and before it opens its first renderer:

- triton already imported, or not installed: nothing to do;
- llvmpipe not loaded yet: import triton now, so that the safe order holds whatever renders later;
- llvmpipe already loaded (someone rendered first): importing triton would crash, so triton is
  made unimportable instead. ``import triton`` then raises a ModuleNotFoundError that says why
  and what to do; torch treats that as "triton not installed", and ``torch.compile`` on the CPU,
  which generates C++ and does not need triton, keeps working.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import logging
import sys

logger = logging.getLogger(__name__)

__all__ = ["guard_triton", "llvmpipe_loaded", "TRITON_BLOCKED_MESSAGE"]

TRITON_BLOCKED_MESSAGE = (
    "triton cannot be imported in this process: software EGL (Mesa llvmpipe) was loaded first, and loading "
    "triton's LLVM after it crashes the process (SIGSEGV). Import sim_tasks, or triton, before anything renders "
    "with EGL (e.g. before gym_aloha or dm_control environments render). torch.compile on the CPU does not need "
    "triton and keeps working."
)


def llvmpipe_loaded() -> bool:
    """Whether an LLVM shared library (Mesa's llvmpipe) is mapped into this process (Linux)."""
    try:
        with open("/proc/self/maps") as f:
            return any("libLLVM" in line for line in f)
    except OSError:  # not Linux: no llvmpipe conflict known
        return False


class _TritonBlocker(importlib.abc.MetaPathFinder):
    """Refuses ``import triton`` with :data:`TRITON_BLOCKED_MESSAGE`."""

    def find_spec(self, name, path=None, target=None):
        if name == "triton" or name.startswith("triton."):
            raise ModuleNotFoundError(TRITON_BLOCKED_MESSAGE, name=name)  # what "not installed" raises
        return None


def guard_triton() -> None:
    """Make the process safe for both triton and software EGL (see the module docstring)."""
    if "triton" in sys.modules or any(isinstance(f, _TritonBlocker) for f in sys.meta_path):
        return
    if importlib.util.find_spec("triton") is None:
        return
    if llvmpipe_loaded():
        logger.warning("software EGL was loaded before triton; triton is disabled in this process")
        sys.meta_path.insert(0, _TritonBlocker())
        return
    importlib.import_module("triton")
