"""VITaL visuo-tactile contrastive pretraining (Algorithm 1 of the paper).

A vision encoder shared by all cameras and a tactile encoder (ResNet-18, GroupNorm) map images and
GelSight maps to 512-d features; one-layer projection heads map them to a shared 512-d space, the
tactile head also taking the EE position. Each step samples demonstrations and, in each, ``n``
timesteps at least ``dt_min`` apart; for every camera the n x n tactile-vision similarity matrix
(dot products of L2-normalised latents, divided by the temperature) is scored with a symmetric
softmax loss, and the losses are summed over cameras (averaged over the demonstrations of a step).
Negatives therefore come only from the same demonstration.

    vital pretrain --bags bags/usb_plug --profile cpu --out runs/encoders.pt

writes the encoders (and, for analysis only, the heads) with config and normalisation statistics to
``--out``, ``metrics.json`` beside it, and a resumable training state to ``<out>.resume.pt``.
Runs on ``--device`` (CUDA with bf16 / fp16 autocast, the CPU in fp32) and under ``torchrun`` with
DDP (gloo on CPU, nccl with one GPU per rank) unchanged: each process takes its share of every
step's demonstrations. Batches come from a DataLoader (`vital.training.loader`).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ..data.dataset import Episode, Preprocessing, load_episodes, normalisation_stats, sample_timesteps, split_episodes
from ..io.files import writable_folder
from ..models.config import contents_of, load_resume_state, save_atomically, to_json
from ..models.normalisation import Normaliser
from ..models.pretraining.configuration_pretraining import PretrainConfig
from ..models.pretraining.modeling_pretraining import VitalModel, build_model, contrastive_loss, retrieval_top1
from .device import autocast, cpu_state_dict, grad_scaler, to_device
from .distributed import Distributed
from .loader import step_loader
from .run_files import resume_path

# --- batches -------------------------------------------------------------------------------------

def gather(episodes: list[Episode], picks: list[tuple[int, np.ndarray]], norm: Normaliser):
    """Tensors for (episode index, timesteps) picks: images (B, n, C, 3, H, W), tactile, position."""
    images = np.stack([episodes[e].images[steps] for e, steps in picks])
    tactile = np.stack([episodes[e].tactile[steps] for e, steps in picks])
    state = np.stack([episodes[e].state[steps] for e, steps in picks])
    return norm.images(images), norm.tactile(tactile), norm.position(state)


def step_picks(config: PretrainConfig, episodes: list[Episode], step: int) -> list[tuple[int, np.ndarray]]:
    """The global batch of optimisation step ``step``: the same on every process, from (seed, step)."""
    rng = np.random.default_rng([config.seed, step])
    chosen = rng.choice(len(episodes), config.episodes_per_step, replace=len(episodes) < config.episodes_per_step)
    return [(int(e), sample_timesteps(len(episodes[e]), config.n_samples, config.dt_min, rng, episodes[e].name))
            for e in chosen]


def validation_picks(config: PretrainConfig, episodes: list[Episode]) -> list[tuple[int, np.ndarray]]:
    rng = np.random.default_rng([config.seed, 10**9])
    return [(e, sample_timesteps(len(ep), config.n_samples, config.dt_min, rng, ep.name))
            for e, ep in enumerate(episodes) for _ in range(config.val_sets)]


@torch.no_grad()
def evaluate(model: VitalModel, config: PretrainConfig, episodes: list[Episode], picks, norm: Normaliser,
             chunk: int = 4, device: torch.device = torch.device("cpu")) -> dict:
    """Validation loss and tactile->camera retrieval top-1 over fixed timestep sets."""
    was_training = model.training
    model.eval()
    losses, hits = [], []
    for k in range(0, len(picks), chunk):
        images, tactile, position = gather(episodes, picks[k:k + chunk], norm)
        with autocast(device):
            vision, touch = model(images.to(device), tactile.to(device), position.to(device))
        vision, touch = vision.float(), touch.float()
        losses.append(contrastive_loss(vision, touch, config.temperature).item() * len(images))
        hits.append(retrieval_top1(vision, touch) * len(images))
    model.train(was_training)
    return {"loss": sum(losses) / len(picks), "retrieval_top1": sum(hits) / len(picks)}


# --- the encoders file ---------------------------------------------------------------------------

def save_encoders(path: Path, model: VitalModel, config: PretrainConfig, stats: dict, metrics: dict) -> None:
    """The pretraining artefact: config, statistics and weights, loadable with weights_only=True."""
    save_atomically({
        "kind": "vital_encoders",
        "config": to_json(config),
        "stats": json.dumps(stats),
        "metrics": json.dumps(metrics),
        "vision_encoder": cpu_state_dict(model.vision_encoder),
        "tactile_encoder": cpu_state_dict(model.tactile_encoder),
        "heads": {"vision": cpu_state_dict(model.vision_head), "tactile": cpu_state_dict(model.tactile_head)},
    }, path)


# --- training ------------------------------------------------------------------------------------


def step_batch(config: PretrainConfig, episodes: list[Episode], norm: Normaliser, step: int,
               rank: int = 0, world: int = 1) -> dict:
    """This rank's share of step ``step``'s batch as normalised tensors."""
    images, tactile, position = gather(episodes, step_picks(config, episodes, step)[rank::world], norm)
    return {"images": images, "tactile": tactile, "position": position}


def pretrain_step(model, optimiser, scaler, batch: dict, config: PretrainConfig, device: torch.device) -> torch.Tensor:
    """One optimisation step of ``model`` (the `VitalModel` or its DDP wrapper) on a `step_batch`:
    the encoders under autocast, the loss in fp32, a scaled backward and Adam's step. Returns the loss."""
    batch = to_device(batch, device)
    with autocast(device):
        vision, touch = model(batch["images"], batch["tactile"], batch["position"])
    loss = contrastive_loss(vision.float(), touch.float(), config.temperature)
    optimiser.zero_grad(set_to_none=True)
    scaler.scale(loss).backward()
    scaler.step(optimiser)
    scaler.update()
    return loss


def pretrain(bags: Path, config: PretrainConfig, out: Path, cache_dir: Path | None = None,
             progress: bool = True, log=print, device: str | torch.device = "auto",
             loader_workers: int | None = None) -> dict:
    """Run (or resume) pretraining on ``device`` (auto|cpu|cuda|cuda:N); returns the metrics
    written to metrics.json. ``loader_workers``: see `vital.training.loader.step_loader`."""
    writable_folder(Path(out).parent, "the encoders file's folder")  # before the hours of pretraining that end there
    dist = Distributed.start_run(config, "episodes_per_step", out, device)
    device, out = dist.device, Path(out)
    min_length = (config.n_samples - 1) * config.dt_min + 1
    episodes = load_episodes(bags, Preprocessing.of(config), cache_dir, min_length=min_length)
    train, val = split_episodes(episodes, config.val_fraction, config.split_seed)
    stats = normalisation_stats(train, seed=config.seed)
    norm = Normaliser(stats)
    log(f"pretraining on {len(train)} demonstrations, validating on {len(val)} "
        f"({', '.join(config.cameras)} at {config.image_size[0]}x{config.image_size[1]}) on {device}")

    model = build_model(config).to(device)
    scaler = grad_scaler(device)
    optimiser = torch.optim.Adam([
        {"params": [*model.vision_encoder.parameters(), *model.tactile_encoder.parameters()], "lr": config.lr_encoder},
        {"params": [*model.vision_head.parameters(), *model.tactile_head.parameters()], "lr": config.lr_head},
    ])
    val_picks = validation_picks(config, val) if val else []
    resume_at = resume_path(out)
    start, history, metrics = 0, [], {}
    state = load_resume_state(resume_at, config)
    if state is not None:
        with contents_of(resume_at, "resume state"):
            model.load_state_dict(state["model"])
            optimiser.load_state_dict(state["optimiser"])
            if "scaler" in state:
                scaler.load_state_dict(state["scaler"])
            start, history, metrics = int(state["step"]), json.loads(state["history"]), json.loads(state["metrics"])
        log(f"resuming from step {start}")
    else:
        before = evaluate(model, config, val, val_picks, norm, device=device) if val else {}
        metrics = {"retrieval_top1_before": before.get("retrieval_top1"), "val_loss_before": before.get("loss"),
                   "chance": 1.0 / config.n_samples}
    wrapped = dist.wrap(model)

    def save_resume(step: int) -> None:
        if dist.rank == 0:
            save_atomically({"config": to_json(config), "model": cpu_state_dict(model),
                             "optimiser": optimiser.state_dict(), "scaler": scaler.state_dict(), "step": step,
                             "history": json.dumps(history), "metrics": json.dumps(metrics)}, resume_at)

    images_per_step = config.episodes_per_step * config.n_samples * (len(config.cameras) + 1)
    steps = range(start, config.steps)
    batches = step_loader(lambda step: step_batch(config, train, norm, step, dist.rank, dist.world), steps, device,
                          loader_workers)
    bar = tqdm(steps, initial=start, total=config.steps, desc="pretrain", disable=not progress or dist.rank != 0)
    started = time.perf_counter()
    for step, batch in zip(bar, batches):
        loss = pretrain_step(wrapped, optimiser, scaler, batch, config, device)
        loss_value = dist.mean(loss.item())
        if step == 0:
            metrics["first_step_loss"] = loss_value
        rate = images_per_step * (step + 1 - start) / (time.perf_counter() - started)
        bar.set_postfix(loss=f"{loss_value:.3f}", img_s=f"{rate:.0f}")
        done = step + 1
        if val and (done % config.val_every == 0 or done == config.steps):
            result = evaluate(model, config, val, val_picks, norm, device=device)
            history.append({"step": done, "train_loss": loss_value, "val_loss": result["loss"],
                            "retrieval_top1": result["retrieval_top1"]})
            bar.write(f"step {done}: train loss {loss_value:.3f}, val loss {result['loss']:.3f}, "
                      f"retrieval top-1 {result['retrieval_top1']:.2f}")
            save_resume(done)

    final = evaluate(model, config, val, val_picks, norm, device=device) if val else {}
    metrics.update({"retrieval_top1_after": final.get("retrieval_top1"), "val_loss_after": final.get("loss"),
                    "steps": config.steps, "train_episodes": len(train), "val_episodes": len(val),
                    "history": history})
    if config.steps > start:
        metrics["images_per_second"] = images_per_step * (config.steps - start) / (time.perf_counter() - started)
    if dist.rank == 0:
        save_encoders(out, model, config, stats, metrics)
        (out.parent / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        save_resume(config.steps)
    dist.close()
    return metrics


