"""Which float precision the networks run in: bf16 autocast only where the hardware does bf16 natively.

bf16 autocast pays off on a CPU with native bf16 (AMX, AVX-512-BF16); on one without it, oneDNN falls back to a
reference path many times slower than fp32 (docs/BENCHMARKS.md, "Precision on a CPU without native bf16"). 'auto'
therefore picks bf16 on such hardware only: a CPU whose oneDNN reports bf16 support, or a CUDA device that has it.
'portable' is fp32 with the CPU kernels pinned (``pin_portable_kernels``), so the numbers are the same on any x86 CPU
and thread count, at several times the time of a prediction.
"""
from __future__ import annotations

import os
import sys
import warnings
from typing import TYPE_CHECKING

from .errors import ProbeMDEError

if TYPE_CHECKING:                    # annotations only: the settings that name a precision load without torch
    import torch

#: Accepted precisions: 'auto' (bf16 where native, else fp32), 'fp32', 'bf16', 'portable' (fp32, kernels pinned).
PRECISIONS = ("auto", "fp32", "bf16", "portable")
#: the environment 'portable' needs before torch loads: ATen's portable kernels, MKL's reproducible mode
PORTABLE_ENV = {"ATEN_CPU_CAPABILITY": "default", "MKL_CBWR": "COMPATIBLE"}

__all__ = ["PRECISIONS", "PORTABLE_ENV", "native_bf16", "resolve_precision", "pin_portable_kernels",
           "portable_kernels_pinned"]


def pin_portable_kernels() -> None:
    """Set PORTABLE_ENV for this process and the ones it starts; a ProbeMDEError if torch has already loaded
    without it (the kernels are chosen as torch loads: choose 'portable' on the command line, or set the variables)."""
    if "torch" not in sys.modules:
        os.environ.update(PORTABLE_ENV)
    if not portable_kernels_pinned():
        raise ProbeMDEError("precision 'portable' needs the CPU kernels pinned before torch loads: run with "
                            + " ".join(f"{k}={v}" for k, v in PORTABLE_ENV.items()) + " (probemde benchmark "
                            "--precision portable and probemde session --precision portable set them themselves)")


def portable_kernels_pinned() -> bool:
    """Whether this process runs ATen's portable kernels with MKL in its reproducible mode (PORTABLE_ENV)."""
    import torch

    return (torch.backends.cpu.get_cpu_capability() == "DEFAULT"
            and os.environ.get("MKL_CBWR", "").upper() == PORTABLE_ENV["MKL_CBWR"])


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
    """'fp32', 'bf16' or 'portable' for ``requested`` (None = 'auto') on ``device``; ValueError names a bad value.

    An explicit 'bf16' is kept where it is not native, with a warning that it will be slow; 'portable' needs a CPU
    and the kernels pinned (``pin_portable_kernels``).
    """
    value = "auto" if requested is None else str(requested)
    if value not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got '{value}'")
    if value == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    if value == "portable":
        import torch

        if torch.device(device).type != "cpu":
            raise ValueError("precision 'portable' pins CPU kernels: use it with device cpu")
        pin_portable_kernels()
    if value == "bf16" and not native_bf16(device):
        import torch

        warnings.warn(f"bf16 was asked for, but {torch.device(device).type} here has no native bf16: expect it to be "
                      "many times slower than fp32 (use precision 'auto' or 'fp32')", RuntimeWarning, stacklevel=2)
    return value
