"""Started by tests/test_device.py under torchrun: a few ACT training steps through vital.training.train's own
parts (setup, train_batch, train_step, Distributed), each rank saving its weights at the end.

    python -m torch.distributed.run --nproc_per_node 2 tests/ddp_sync_worker.py BAGS CACHE OUT sync|nosync STEPS

``sync`` wraps the policy in DDP as `vital train` does; ``nosync`` steps each rank on its own half of
every batch with nothing shared, the control that shows what synchronisation changes.
"""

import sys
from pathlib import Path

import torch

from vital.training.distributed import Distributed
from vital.training.device import cpu_state_dict, grad_scaler
from vital.training.train import make_config, setup, train_batch, train_step

TINY_ACT = ["cameras=wrist,front", "image_size=32x48", "tactile_size=32x48", "hidden_dim=64", "feedforward_dim=128",
            "encoder_layers=1", "decoder_layers=1", "heads=4", "horizon=10", "dropout=0.0", "threads=1",
            "batch_size=4", "lr=1e-2", "lr_backbone=1e-2"]


def main() -> None:
    bags, cache, out, mode, steps = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3]), sys.argv[4], int(sys.argv[5])
    config = make_config("act", "cpu", "visuotactile", overrides=TINY_ACT)
    dist = Distributed.start_run(config, "batch_size", out / "weights", "cpu")
    policy, optimiser, episodes, _ = setup("act", bags, config, cache, dist.device)
    model = dist.wrap(policy) if mode == "sync" else policy
    scaler = grad_scaler(dist.device)
    for step in range(steps):
        train_step(model, policy, optimiser, scaler, train_batch(episodes, config, step, dist.rank, dist.world),
                   dist.device)
    torch.save(cpu_state_dict(policy), out / f"rank{dist.rank}.pt")
    dist.close()


if __name__ == "__main__":
    main()
