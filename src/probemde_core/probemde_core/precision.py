"""Which float precision the networks run in: bf16 autocast only where the hardware does bf16 natively.

bf16 autocast pays off on a CPU with native bf16 (AMX, AVX-512-BF16); on one without it, oneDNN falls back to a
reference path many times slower than fp32 (docs/BENCHMARKS.md, "Precision on a CPU without native bf16"). 'auto'
therefore picks bf16 on such hardware only: a CPU whose oneDNN reports bf16 support, or a CUDA device that has it.
"""
from __future__ import annotations

import warnings

#: Accepted precisions: 'auto' (bf16 where native, else fp32), 'fp32', 'bf16'.
PRECISIONS = ("auto", "fp32", "bf16")

__all__ = ["PRECISIONS", "native_bf16", "resolve_precision"]


def native_bf16(device: str | torch.device = "cpu") -> bool:
    """True if ``device`` runs bf16 convolutions natively (oneDNN's check on CPU; CUDA's on a GPU)."""
    import torch                     # here: the settings that name a precision load without torch

    dev = torch.device(device)
    if dev.type == "cuda":
        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    if dev.type == "cpu":
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    return False


def resolve_precision(requested: str | None, device: str | torch.device = "cpu") -> str:
    """'fp32' or 'bf16' for ``requested`` (None = 'auto') on ``device``; ValueError names a bad value.

    An explicit 'bf16' is kept where it is not native, with a warning that it will be slow.
    """
    value = "auto" if requested is None else str(requested)
    if value not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got '{value}'")
    if value == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    if value == "bf16" and not native_bf16(device):
        import torch

        warnings.warn(f"bf16 was asked for, but {torch.device(device).type} here has no native bf16: expect it to be "
                      "many times slower than fp32 (use precision 'auto' or 'fp32')", RuntimeWarning, stacklevel=2)
    return value
