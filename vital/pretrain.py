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
step's demonstrations. Batches come from a DataLoader (`vital.loader`).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm import tqdm

from .config import from_json, load_resume_state, load_saved, to_json, with_overrides
from .device import Distributed, autocast, cpu_state_dict, grad_scaler, to_device
from .dataset import Episode, Preprocessing, load_episodes, normalisation_stats, sample_timesteps, split_episodes
from .encoders import FEATURE_DIM, ResNet18, load_torchvision_weights
from .features import CAMERA_NAMES, POSITION_DIM
from .loader import step_loader
from .policies.base import Normalisation


@dataclass(frozen=True)
class PretrainConfig:
    """VITaL pretraining settings. Sizes are (height, width) in pixels.

    Attributes:
        cameras: cameras used (all six in the paper).
        image_size, tactile_size: inputs are resized to these.
        tactile_lag: delay of the tactile stream in steps (authors' pipeline: 2).
        n_samples, dt_min: timesteps per demonstration and their minimum spacing (paper: 7, 10;
            authors' code: 5, 20).
        temperature: softmax temperature tau (authors' code: logit scale 1.0, i.e. tau = 1).
        episodes_per_step: demonstrations per optimisation step (authors' code: 3).
        steps: optimisation steps.
        lr_encoder, lr_head: Adam learning rates (authors' code: 1e-5, 1e-4).
        latent_dim: size of the shared latent space (paper: 512).
        val_fraction, split_seed: episode split for validation (paper: 80/20).
        val_every: steps between validation passes; val_sets: timestep sets per validation episode.
        seed: initialisation and sampling seed.
        init_weights: optional torchvision resnet18 state dict file for both encoders.
        threads: torch CPU threads (0: torch's default).
    """

    cameras: tuple[str, ...] = CAMERA_NAMES
    image_size: tuple[int, int] = (240, 320)
    tactile_size: tuple[int, int] = (240, 320)
    tactile_lag: int = 0
    n_samples: int = 7
    dt_min: int = 10
    temperature: float = 1.0
    episodes_per_step: int = 3
    steps: int = 30000
    lr_encoder: float = 1e-5
    lr_head: float = 1e-4
    latent_dim: int = 512
    val_fraction: float = 0.2
    split_seed: int = 0
    val_every: int = 500
    val_sets: int = 8
    seed: int = 0
    init_weights: str | None = None
    threads: int = 0

    def __post_init__(self) -> None:
        checks = {"n_samples": self.n_samples >= 2, "dt_min": self.dt_min >= 0, "steps": self.steps >= 0,
                  "episodes_per_step": self.episodes_per_step >= 1, "temperature": self.temperature > 0,
                  "lr_encoder": self.lr_encoder > 0, "lr_head": self.lr_head > 0, "latent_dim": self.latent_dim > 0,
                  "val_every": self.val_every >= 1, "val_sets": self.val_sets >= 1, "threads": self.threads >= 0}
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"PretrainConfig.{name} has an invalid value: {getattr(self, name)!r}")
        Preprocessing.of(self)  # validates cameras and sizes


PROFILES = {
    # The paper's configuration (all cameras at the lab's 240 x 320, n = 7, dt_min = 10) with the
    # authors' optimiser settings; sized for a GPU.
    "paper": PretrainConfig(),
    # Scaled down to finish on a 2-core CPU in under half an hour on 100 demos: 48 x 64 images and
    # tactile maps, 2 demonstrations a step, 1200 steps, learning rates 10x the authors'.
    "cpu": PretrainConfig(image_size=(48, 64), tactile_size=(48, 64), episodes_per_step=2, steps=1200,
                          lr_encoder=1e-4, lr_head=1e-3, val_every=200, threads=2),
}


def make_config(profile: str, overrides: list[str] | None = None) -> PretrainConfig:
    try:
        base = PROFILES[profile]
    except KeyError:
        raise ValueError(f"unknown profile {profile!r}; valid profiles: {', '.join(PROFILES)}") from None
    return with_overrides(base, overrides)


# --- model and loss ------------------------------------------------------------------------------

class ProjectionHead(nn.Module):
    """Global average pool -> [concat condition] -> Linear -> L2 normalise."""

    def __init__(self, out_dim: int, condition_dim: int = 0) -> None:
        super().__init__()
        self.linear = nn.Linear(FEATURE_DIM + condition_dim, out_dim)

    def forward(self, features: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        pooled = features.mean(dim=(-2, -1))
        if condition is not None:
            pooled = torch.cat([pooled, condition], dim=-1)
        return F.normalize(self.linear(pooled), dim=-1)


class VitalModel(nn.Module):
    def __init__(self, latent_dim: int = 512) -> None:
        super().__init__()
        self.vision_encoder = ResNet18()
        self.tactile_encoder = ResNet18()
        self.vision_head = ProjectionHead(latent_dim)
        self.tactile_head = ProjectionHead(latent_dim, condition_dim=POSITION_DIM)

    def forward(self, images: torch.Tensor, tactile: torch.Tensor, position: torch.Tensor):
        """images (B, n, C, 3, H, W), tactile (B, n, 3, h, w), position (B, n, 3) ->
        vision latents (B, n, C, D), tactile latents (B, n, D)."""
        b, n, c = images.shape[:3]
        vision = self.vision_head(self.vision_encoder(images.flatten(0, 2))).view(b, n, c, -1)
        touch = self.tactile_head(self.tactile_encoder(tactile.flatten(0, 1)), position.flatten(0, 1)).view(b, n, -1)
        return vision, touch


def contrastive_loss(vision: torch.Tensor, touch: torch.Tensor, temperature: float) -> torch.Tensor:
    """Algorithm 1's loss: per demonstration and camera, the symmetric softmax (InfoNCE) over the
    n x n similarities sim[i, j] = <tactile_i, vision_j> / tau; summed over cameras, averaged over
    demonstrations. vision (B, n, C, D), touch (B, n, D)."""
    b, n, c, _ = vision.shape
    logits = torch.einsum("bid,bjcd->bcij", touch, vision) / temperature  # (B, C, n, n)
    target = torch.arange(n, device=logits.device).expand(b, c, n)
    rows = F.cross_entropy(logits.flatten(0, 1), target.flatten(0, 1), reduction="none")        # tactile -> vision
    cols = F.cross_entropy(logits.transpose(-1, -2).flatten(0, 1), target.flatten(0, 1), reduction="none")
    per_camera = 0.5 * (rows + cols).mean(dim=-1).view(b, c)
    return per_camera.sum(dim=1).mean()


def retrieval_top1(vision: torch.Tensor, touch: torch.Tensor) -> float:
    """Share of timesteps whose tactile latent is most similar to the same timestep's image, among
    the n of its set, averaged over cameras (chance: 1 / n)."""
    logits = torch.einsum("bid,bjcd->bcij", touch, vision)
    n = logits.shape[-1]
    return (logits.argmax(dim=-1) == torch.arange(n, device=logits.device)).float().mean().item()


# --- batches -------------------------------------------------------------------------------------

class Normaliser:
    """Turns cached arrays (channels last) into normalised float tensors; the arithmetic is the
    policies' `Normalisation`, so pretrained encoders see what they will see inside a policy."""

    def __init__(self, stats: dict) -> None:
        self.stats = stats
        self.norm = Normalisation(stats)

    def images(self, array: np.ndarray) -> torch.Tensor:
        """(..., H, W, 3) uint8 -> (..., 3, H, W) float."""
        return self.norm.images(torch.from_numpy(np.ascontiguousarray(array)).float().div_(255.0).movedim(-1, -3))

    def tactile(self, array: np.ndarray) -> torch.Tensor:
        return self.norm.tactile(torch.from_numpy(np.ascontiguousarray(array, dtype=np.float32)).movedim(-1, -3))

    def position(self, state: np.ndarray) -> torch.Tensor:
        position = torch.from_numpy(np.ascontiguousarray(state[..., :3], dtype=np.float32))
        return (position - self.norm.state_mean[:3]) / self.norm.state_std[:3]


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


# --- checkpoints ---------------------------------------------------------------------------------

def save_encoders(path: Path, model: VitalModel, config: PretrainConfig, stats: dict, metrics: dict) -> None:
    """The pretraining artefact: config, statistics and weights, loadable with weights_only=True."""
    torch.save({
        "kind": "vital_encoders",
        "config": to_json(config),
        "stats": json.dumps(stats),
        "metrics": json.dumps(metrics),
        "vision_encoder": cpu_state_dict(model.vision_encoder),
        "tactile_encoder": cpu_state_dict(model.tactile_encoder),
        "heads": {"vision": cpu_state_dict(model.vision_head), "tactile": cpu_state_dict(model.tactile_head)},
    }, path)


def load_encoders(path: Path) -> dict:
    """{config, stats, metrics, vision_encoder, tactile_encoder, heads} of a ``vital pretrain`` file."""
    blob = load_saved(path, "vital_encoders", "encoders file", "vital pretrain")
    return {**blob, "config": from_json(PretrainConfig, blob["config"]), "stats": json.loads(blob["stats"]),
            "metrics": json.loads(blob["metrics"])}


def build_model(config: PretrainConfig) -> VitalModel:
    torch.manual_seed(config.seed)
    model = VitalModel(config.latent_dim)
    if config.init_weights:
        for encoder in (model.vision_encoder, model.tactile_encoder):
            load_torchvision_weights(encoder, config.init_weights)
    return model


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
    written to metrics.json. ``loader_workers``: see `vital.loader.step_loader`."""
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
    resume_path = out.with_name(out.name + ".resume.pt")
    start, history, metrics = 0, [], {}
    state = load_resume_state(resume_path, config)
    if state is not None:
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
            tmp = resume_path.with_name(resume_path.name + ".tmp")
            torch.save({"config": to_json(config), "model": cpu_state_dict(model), "optimiser": optimiser.state_dict(),
                        "scaler": scaler.state_dict(), "step": step, "history": json.dumps(history), "metrics": json.dumps(metrics)}, tmp)
            tmp.replace(resume_path)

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


