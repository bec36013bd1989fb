"""Devices, loaders, DDP and rollout-chosen checkpoints: `--device cpu` through every stage, the CUDA
error on a machine without CUDA, DataLoader workers giving the same batches, DDP synchronising
gradients, and a tiny run whose kept checkpoint is the one with the best rollout success."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from vital.eval.curves import RolloutCheck, best_point, read_curve
from vital.data.dataset import Preprocessing, load_episodes
from vital.training.device import autocast, grad_scaler, resolve_device
from vital.eval.evaluate import evaluate
from vital.training.loader import step_loader
from vital.models.pretraining.configuration_pretraining import make_config as pretrain_config
from vital.training.pretrain import pretrain
from vital.training.train import load_policy, make_config, train, train_batch

HERE = Path(__file__).parent
TINY = {
    "act": ["cameras=wrist,front", "image_size=32x48", "tactile_size=32x48", "hidden_dim=64", "feedforward_dim=128",
            "encoder_layers=1", "decoder_layers=1", "heads=4", "horizon=10", "threads=2"],
    "diffusion": ["cameras=wrist,front", "image_size=32x48", "tactile_size=32x48", "down_dims=32,64",
                  "step_embed_dim=32", "horizon=8", "n_action_steps=4", "warmup_steps=1", "threads=2"],
}
quiet = dict(progress=False, log=lambda *a: None)
no_cuda = pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")


@no_cuda
@pytest.mark.parametrize("spec", ["cuda", "cuda:0", "cuda:1"])
def test_a_cuda_request_without_cuda_is_a_one_line_error_naming_the_device(spec):
    with pytest.raises(ValueError, match=f"device '{spec}': CUDA is not available"):
        resolve_device(spec)


def test_device_names_resolve_or_are_refused():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ValueError, match="device 'gpu': expected one of auto|cpu|cuda|cuda:N"):
        resolve_device("gpu")


@no_cuda
def test_the_command_line_refuses_cuda_in_one_line(small_bags, tmp_path):
    for command in (["train", "act", "--modality", "vision", "--out", str(tmp_path / "p.pt")],
                    ["pretrain", "--out", str(tmp_path / "e.pt")]):
        done = subprocess.run([sys.executable, "-m", "vital", *command, "--bags", str(small_bags), "--device", "cuda"],
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == 2
        assert done.stderr.strip().splitlines() == [
            f"vital: error: device 'cuda': CUDA is not available on this machine (torch {torch.__version__}, "
            "built without CUDA)"]


def test_cpu_precision_is_fp32():
    cpu = torch.device("cpu")
    with autocast(cpu):
        assert (torch.ones(2, 2) @ torch.ones(2, 2)).dtype == torch.float32
    assert not grad_scaler(cpu).is_enabled()


def test_loader_workers_give_the_batches_built_in_process(small_bags, tmp_path):
    """Step s's batch comes from (seed, s) alone: worker processes build the same tensors."""
    config = make_config("act", "cpu", "visuotactile", overrides=TINY["act"] + ["batch_size=3"])
    episodes = load_episodes(small_bags, Preprocessing.of(config), tmp_path / "cache")
    steps = range(5, 11)
    make = lambda step: train_batch(episodes, config, step)  # noqa: E731
    alone = list(step_loader(make, steps, torch.device("cpu"), workers=0))
    forked = list(step_loader(make, steps, torch.device("cpu"), workers=2))
    assert len(alone) == len(forked) == len(steps)
    for a, b in zip(alone, forked):
        assert a.keys() == b.keys()
        for key in a:
            assert torch.equal(a[key], b[key]), key
    assert not torch.equal(alone[0]["state"], alone[1]["state"])


@pytest.mark.parametrize("name", ["act", "diffusion"])
def test_training_and_evaluation_run_on_the_named_device(name, small_bags, tmp_path):
    """`--device cpu` from the command line through training, with loader workers, to a checkpoint of CPU
    tensors that evaluates on the same device."""
    out = tmp_path / f"{name}.pt"
    sets = [a for s in TINY[name] + ["steps=2", "val_every=2", "val_samples=4"] for a in ("--set", s)]
    done = subprocess.run([sys.executable, "-m", "vital", "train", name, "--bags", str(small_bags), "--modality",
                           "visuotactile", "--profile", "cpu", "--out", str(out), "--cache", str(tmp_path / "cache"),
                           "--device", "cpu", "--loader-workers", "1", *sets],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "on cpu" in done.stdout
    policy = load_policy(out, device="cpu")
    assert policy.device == torch.device("cpu")
    result = evaluate(out, "usb_plug", trials=1, workers=1, max_steps=5, device="cpu")
    assert result["device"] == "cpu" and result["trials"] == 1


def test_pretraining_runs_on_the_named_device(small_bags, tmp_path):
    config = pretrain_config("cpu", ["steps=2", "val_every=2", "n_samples=3", "dt_min=2", "episodes_per_step=1",
                                     "image_size=32x48", "tactile_size=32x48", "val_sets=1"])
    metrics = pretrain(small_bags, config, tmp_path / "enc.pt", cache_dir=tmp_path / "cache", device="cpu",
                       loader_workers=1, **quiet)
    assert np.isfinite(metrics["val_loss_after"])
    blob = torch.load(tmp_path / "enc.pt", weights_only=True)
    assert all(t.device.type == "cpu" for t in blob["vision_encoder"].values())


def test_ddp_synchronises_gradients_across_processes(small_bags, tmp_path):
    """Two gloo processes, each stepping on its half of every batch: under DDP their weights stay equal
    step after step; without synchronisation (the control) they drift apart, and the synchronised
    weights are neither rank's own."""
    # the cache first, so that both ranks read it rather than both decoding
    load_episodes(small_bags, Preprocessing(cameras=("wrist", "front"), image_size=(32, 48), tactile_size=(32, 48)),
                  tmp_path / "cache")
    weights = {}
    for mode in ("sync", "nosync"):
        out = tmp_path / mode
        out.mkdir()
        subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
                        str(HERE / "ddp_sync_worker.py"), str(small_bags), str(tmp_path / "cache"), str(out), mode, "4"],
                       check=True, env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True, timeout=600)
        weights[mode] = [torch.load(out / f"rank{r}.pt", weights_only=True) for r in (0, 1)]

    def largest_gap(a, b):
        return max((a[k].float() - b[k].float()).abs().max().item() for k in a)

    assert largest_gap(*weights["sync"]) < 1e-6
    assert largest_gap(*weights["nosync"]) > 1e-3
    assert largest_gap(weights["sync"][0], weights["nosync"][0]) > 1e-3
    assert largest_gap(weights["sync"][0], weights["nosync"][1]) > 1e-3


def test_the_kept_checkpoint_is_the_one_with_the_best_rollout_success(small_bags, tmp_path):
    """A tiny run with two rollout checks (2 trials each): the curve has both, its PNG is drawn, the kept
    checkpoint is the best point's, and TensorBoard holds the losses and the rollout success."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = tmp_path / "act.pt"
    config = make_config("act", "cpu", "visuotactile", overrides=TINY["act"] + ["steps=4", "val_every=2",
                                                                                 "val_samples=4"])
    check = RolloutCheck(task="usb_plug", every=2, trials=2, max_steps=10, workers=1)
    metrics = train("act", small_bags, config, out, cache_dir=tmp_path / "cache", rollouts=check, **quiet)
    points = read_curve(out.with_suffix(".curve.csv"))
    assert [p.step for p in points] == [2, 4]
    assert all(p.trials == 2 and 0 <= p.successes <= 2 and np.isfinite(p.val_loss) for p in points)
    assert out.with_suffix(".curve.png").stat().st_size > 1000
    best = best_point(points)
    assert metrics["best_step"] == best.step and metrics["best_success_rate"] == best.success_rate
    assert load_policy(out).metrics["best_step"] == best.step
    assert not list(tmp_path.glob("act.step*.pt")), "snapshots are removed once rolled out"
    events = EventAccumulator(str(tmp_path / "act.pt.tb")).Reload()
    tags = set(events.Tags()["scalars"])
    assert {"train/loss", "train/l1", "train/kl", "train/lr", "val/loss", "rollout/success_rate"} <= tags
    assert [e.step for e in events.Scalars("rollout/success_rate")] == [2, 4]
