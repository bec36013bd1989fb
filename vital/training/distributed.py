"""A training run's place in a torchrun job, and how every training run starts (`Distributed.start_run`).

Under torchrun each rank takes GPU ``LOCAL_RANK`` and DDP uses nccl; on the CPU it uses gloo.
Without torchrun a run is rank 0 of 1 and nothing is wrapped.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path

import torch

from .device import resolve_device


@dataclass
class Distributed:
    """This process's place in a torchrun job (rank 0 of 1 without one)."""

    rank: int = 0
    world: int = 1
    active: bool = False
    device: torch.device = torch.device("cpu")

    @classmethod
    def start_run(cls, config, divided: str, out: Path, device: str | torch.device = "auto") -> Distributed:
        """How every training run starts: the device resolved, DDP from the environment, config field
        ``divided`` checked to split evenly among its processes, torch threads set, the output folder made."""
        dist = cls.from_environment(resolve_device(device))
        if getattr(config, divided) % dist.world:
            raise ValueError(f"{divided}={getattr(config, divided)} must divide among {dist.world} processes")
        if config.threads:
            torch.set_num_threads(config.threads)
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        return dist

    @classmethod
    def from_environment(cls, device: torch.device = torch.device("cpu")) -> Distributed:
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if device.type == "cuda":
            torch.cuda.set_device(device)
        if world <= 1:
            return cls(device=device)
        # nccl moves CUDA tensors between GPUs (one per rank); gloo reduces CPU tensors
        backend = "nccl" if device.type == "cuda" else "gloo"
        # an hour: rank 0 may roll a policy out in the lab while the others wait at a barrier
        torch.distributed.init_process_group(backend, timeout=timedelta(hours=1),
                                             device_id=device if device.type == "cuda" else None)
        return cls(torch.distributed.get_rank(), world, True, device)

    def wrap(self, module: torch.nn.Module) -> torch.nn.Module:
        """``module`` under DDP when this is a distributed run, else itself."""
        if not self.active:
            return module
        ids = [self.device.index] if self.device.type == "cuda" else None
        return torch.nn.parallel.DistributedDataParallel(module, device_ids=ids)

    def mean(self, value: float) -> float:
        if not self.active:
            return value
        tensor = torch.tensor([value], dtype=torch.float64, device=self.device)
        torch.distributed.all_reduce(tensor)
        return tensor.item() / self.world

    def close(self) -> None:
        if self.active:
            torch.distributed.destroy_process_group()
