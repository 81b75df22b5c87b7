"""Training precision, shared by stage 1 (Q-model) and stages 2 + 3 (agent).

``fp32`` trains in float32; ``bf16`` runs forward and backward under bfloat16 autocast
(weights, gradients and the optimizer stay float32). bf16 pays off only where the matmuls
have native kernels (CUDA, or a CPU with AVX512-BF16 / AMX); elsewhere torch falls back to
generic gemm loops that are several times slower than fp32.
"""
from __future__ import annotations

import contextlib
import logging

import torch

PRECISIONS = ("fp32", "bf16")

log = logging.getLogger(__name__)


def bf16_is_native(device: torch.device) -> bool:
    """Whether ``device`` runs bfloat16 matmuls in native kernels: CUDA, or a CPU with
    AVX512-BF16 / AMX (oneDNN). Elsewhere (e.g. an AVX2-only CPU) torch falls back to generic
    gemm loops: a bf16 training step measured ~8x slower than fp32 on an AVX2 EPYC."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    try:
        return torch.backends.mkldnn.is_available() and bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # a torch without the query: assume the slow path
        return False


def warn_if_slow(precision: str, device: torch.device) -> None:
    """Log a warning for precision=bf16 on a device without native bfloat16 kernels."""
    if precision == "bf16" and not bf16_is_native(device):
        log.warning("precision=bf16 on a %s without native bfloat16 kernels (CPU: no AVX512-BF16 / AMX): "
                    "torch falls back to slow generic ones; precision=fp32 is several times faster here", device.type)


def autocast_for(precision: str, device: torch.device) -> contextlib.AbstractContextManager:
    """bfloat16 autocast for precision=bf16 (a no-op context for fp32)."""
    if precision == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()
