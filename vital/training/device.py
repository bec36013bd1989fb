"""Where training and inference run: device choice and mixed precision (DDP: `vital.training.distributed`).

    device = resolve_device("auto")            # CUDA when available, else the CPU
    with autocast(device):                      # bf16 on GPUs that have it, fp16 on older ones, fp32 on the CPU
        loss, info = policy(to_device(batch, device))
    scaler = grad_scaler(device)                # a real GradScaler only for fp16

A CUDA request on a machine without CUDA, or for a GPU index it lacks, is a one-line ValueError naming
the device: never a silent fall-back to the CPU. Under torchrun ``auto`` and ``cuda`` mean the
rank's own GPU (``LOCAL_RANK``).
"""

from __future__ import annotations

import contextlib
import os

import torch

DEVICE_CHOICES = "auto|cpu|cuda|cuda:N"


def resolve_device(spec: str | torch.device | None = "auto") -> torch.device:
    """``auto`` (or None): ``cuda`` when a GPU is visible, else ``cpu``; ``cpu``; ``cuda``; ``cuda:N``.
    Under torchrun, ``auto`` and ``cuda`` mean the rank's own GPU (``LOCAL_RANK``)."""
    text = str(spec if spec is not None else "auto").strip().lower()
    if text == "auto":
        text = "cuda" if torch.cuda.is_available() else "cpu"
    if text == "cpu":
        return torch.device("cpu")
    if text == "cuda" or text.startswith("cuda:"):
        if not torch.cuda.is_available():
            raise ValueError(f"device {text!r}: CUDA is not available on this machine "
                             f"(torch {torch.__version__}, built {'with' if torch.version.cuda else 'without'} CUDA)")
        if text == "cuda":
            return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        index = text.partition(":")[2]
        if not index.isdigit():
            raise ValueError(f"device {text!r}: expected cuda:N with N a GPU index")
        if int(index) >= torch.cuda.device_count():
            raise ValueError(f"device {text!r}: this machine has {torch.cuda.device_count()} CUDA device(s)")
        return torch.device("cuda", int(index))
    raise ValueError(f"device {spec!r}: expected one of {DEVICE_CHOICES}")


def amp_dtype(device: torch.device) -> torch.dtype | None:
    """The autocast dtype on ``device``: bf16 where the GPU has it, else fp16; None (fp32) on the CPU,
    where bf16 buys nothing on the AVX2 machines this project is tested on."""
    if device.type != "cuda":
        return None
    return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16


def autocast(device: torch.device, enabled: bool = True):
    """Mixed precision on CUDA; a no-op context on the CPU."""
    dtype = amp_dtype(device)
    if dtype is None or not enabled:
        return contextlib.nullcontext()
    return torch.autocast(device.type, dtype=dtype)


def grad_scaler(device: torch.device, enabled: bool = True) -> torch.amp.GradScaler:
    """A loss scaler for fp16 (its gradients underflow without one); disabled, and a pass-through,
    for bf16 and fp32."""
    return torch.amp.GradScaler(device.type, enabled=enabled and amp_dtype(device) == torch.float16)


def to_device(batch: dict, device: torch.device) -> dict:
    """A batch's tensors on ``device`` (non-blocking from pinned memory)."""
    if device.type == "cpu":
        return batch
    return {k: v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}


def cpu_state_dict(module: torch.nn.Module) -> dict:
    """``module``'s weights as CPU tensors, so that a checkpoint loads on any machine."""
    return {k: v.detach().cpu() for k, v in module.state_dict().items()}


def peak_memory_mb(device: torch.device) -> float | None:
    """Peak GPU memory allocated on ``device`` since start (MiB); None on the CPU."""
    if device.type != "cuda":
        return None
    return torch.cuda.max_memory_allocated(device) / 2**20
