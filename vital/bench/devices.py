"""What every learning benchmark reports about where it ran."""

from __future__ import annotations

from ..training.device import peak_memory_mb


def synchronize(device) -> None:
    """Wait for the GPU's queued work, so that a clock reading covers it; nothing on the CPU (the same
    code path there as before devices)."""
    if device.type == "cuda":
        import torch

        torch.cuda.synchronize(device)


def device_facts(device) -> dict:
    """Where a benchmark ran: the device, the GPU's name, peak GPU memory (MiB; None on the CPU)."""
    import torch

    return {"device": str(device), "gpu": torch.cuda.get_device_name(device) if device.type == "cuda" else None,
            "peak_gpu_memory_mb": peak_memory_mb(device)}
