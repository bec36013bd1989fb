"""Batches of optimisation steps from a `torch.utils.data.DataLoader`.

Every training stage draws its batch of step ``s`` from (seed, s) alone, so a run is the same with or
without loader workers, on any device, and after a resume. The loader's item ``s`` is that whole
batch (``batch_size=None``): workers build upcoming steps' batches from the memory-mapped cache
while the model trains, and on CUDA the batches come in pinned memory for asynchronous copies.

    for step, batch in zip(steps, step_loader(make_batch, steps, device, workers)):
        ...
"""

from __future__ import annotations

import os
from collections.abc import Callable

import torch
from torch.utils.data import DataLoader, Dataset


class StepBatches(Dataset):
    """Item ``step`` = ``make_batch(step)``."""

    def __init__(self, make_batch: Callable[[int], dict]) -> None:
        self.make_batch = make_batch

    def __getitem__(self, step: int) -> dict:
        return self.make_batch(int(step))


def default_workers(device: torch.device) -> int:
    """Loader worker processes: none on the CPU, where the two cores are busier training than a
    worker would save (docs/benchmarks.md); on CUDA enough to keep a GPU fed, leaving each rank's
    main process a core."""
    if device.type != "cuda":
        return 0
    per_rank = (os.cpu_count() or 2) // max(1, int(os.environ.get("LOCAL_WORLD_SIZE", "1")))
    return max(1, min(8, per_rank - 1))


def step_loader(make_batch: Callable[[int], dict], steps: range, device: torch.device,
                workers: int | None = None) -> DataLoader:
    """The batches of ``steps`` in order. ``workers`` None: `default_workers`. Workers are forked,
    so the episodes' memory maps are shared with them rather than copied."""
    workers = default_workers(device) if workers is None else workers
    if workers < 0:
        raise ValueError(f"loader workers must be >= 0, got {workers}")
    # a generator of its own: the loader draws its workers' base seed from it, not from torch's global
    # stream, which ACT's latent and DP's noise draw from and which a resumed run restores
    return DataLoader(StepBatches(make_batch), batch_size=None, sampler=steps, num_workers=workers,
                      pin_memory=device.type == "cuda", prefetch_factor=4 if workers else None,
                      multiprocessing_context="fork" if workers else None, generator=torch.Generator())
