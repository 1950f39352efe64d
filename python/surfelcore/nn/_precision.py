"""Precision of the encoder's anchor-convolution products: float32, or bfloat16 where it pays.

The dense anchor convolutions are four fifths of an inference pass and are bound by their
matrix products. On a CPU with AMX tiles (Intel Sapphire Rapids and later) oneDNN multiplies
bfloat16 matrices about five times faster than float32 ones; without AMX the same product is
slower than float32 (AVX512-BF16 alone) or runs in a reference loop hundreds of times slower,
so "auto" only takes bfloat16 where AMX is there.
"""

from __future__ import annotations

import functools
import os

import torch

from ..config import NETWORK_PRECISIONS as PRECISIONS

__all__ = ["PRECISIONS", "matmul_dtype", "native_bfloat16"]


@functools.lru_cache(maxsize=1)
def native_bfloat16() -> bool:
    """Whether bfloat16 matrix products run on AMX tiles here (what "auto" picks bfloat16 on).

    True when the CPU reports ``amx_bf16`` (Linux ``/proc/cpuinfo``), the kernel lets the
    process use the tiles, torch has oneDNN, and oneDNN's instruction set is not capped
    (``ONEDNN_MAX_CPU_ISA``/``DNNL_MAX_CPU_ISA``).
    """
    if not torch.backends.mkldnn.is_available():
        return False
    if os.environ.get("ONEDNN_MAX_CPU_ISA") or os.environ.get("DNNL_MAX_CPU_ISA"):
        return False
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            flags = next((line.split() for line in f if line.startswith("flags")), [])
    except OSError:
        return False
    if "amx_bf16" not in flags:
        return False
    # The kernel must also grant the process AMX's tile state (Linux >= 5.16 asks for it);
    # torch's own request says whether it did (a private hook: trust the flag without it).
    init_amx = getattr(getattr(torch._C, "_cpu", None), "_init_amx", None)
    return bool(init_amx()) if callable(init_amx) else True


def matmul_dtype(precision: str) -> torch.dtype | None:
    """The dtype of the convolution products for ``precision`` (None: the input's own).

    Raises
    ------
    ValueError
        ``precision`` is not one of :data:`PRECISIONS`.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if precision == "bfloat16" or (precision == "auto" and native_bfloat16()):
        return torch.bfloat16
    return None
