"""The VITaL model: a vision and a tactile ResNet-18 with projection heads into one latent space,
Algorithm 1's contrastive loss, and the reader of the encoders file that pretraining writes and policies start from.

    model = build_model(config)                     # seeded; optionally torchvision weights
    vision, touch = model(images, tactile, position)
    loss = contrastive_loss(vision, touch, config.temperature)
    blob = load_encoders(path)                      # what `vital pretrain` saved
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from ...data.features import POSITION_DIM
from ..config import contents_of, from_json, load_saved
from ..encoders import FEATURE_DIM, ResNet18, load_torchvision_weights
from .configuration_pretraining import PretrainConfig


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


def build_model(config: PretrainConfig) -> VitalModel:
    torch.manual_seed(config.seed)
    model = VitalModel(config.latent_dim)
    if config.init_weights:
        for encoder in (model.vision_encoder, model.tactile_encoder):
            load_torchvision_weights(encoder, config.init_weights)
    return model


# --- the encoders file ---------------------------------------------------------------------------

def load_encoders(path: Path) -> dict:
    """{config, stats, metrics, vision_encoder, tactile_encoder, heads} of a ``vital pretrain`` file."""
    blob = load_saved(path, "vital_encoders", "encoders file", "vital pretrain")
    with contents_of(path, "encoders file"):
        return {**blob, "config": from_json(PretrainConfig, blob["config"]), "stats": json.loads(blob["stats"]),
                "metrics": json.loads(blob["metrics"])}
