"""ACT configuration (Zhao et al. 2023, as the VITaL authors ran it)."""

from __future__ import annotations

from dataclasses import dataclass

from ..base import PolicyConfig

ENSEMBLING = ("newest", "oldest", "none")
TOKEN_PROJECTIONS = ("shared", "per_position")


@dataclass(frozen=True)
class ACTConfig(PolicyConfig):
    """ACT on top of the shared PolicyConfig fields. Paper / authors' values are the defaults.

    Attributes:
        hidden_dim, feedforward_dim, encoder_layers, decoder_layers, heads, dropout: transformer
            (authors: 512, 3200, 4, 7, 8, 0.025); the last decoder layer's output is used.
        latent_dim, kl_weight: CVAE latent (32) and the KL term's weight (10).
        ensembling: "newest" (authors' deployment: each new chunk enters with weight 1 and older
            ones are multiplied by exp(-ensemble_k) per step), "oldest" (the original ACT order:
            the oldest prediction weighs most) or "none" (execute each chunk in full).
        ensemble_k: 0.25 (paper); the original ACT used 0.01. In this lab the stacking tasks want
            0.01 and usb_plug 0.25 (docs/results/recipe.md, measured on the state baseline).
        relative_actions: predict goals relative to the current EE position (goal xyz - EE xyz, the
            paper's ACT) or, False, in the world frame (the original ACT's absolute targets; what the
            fixed cameras show directly). The gripper width is absolute either way.
        token_projection: how a ResNet map cell becomes a token. "shared" (ACT, DETR): one 1x1
            convolution for every cell of every camera, the cell told by its sine position and
            camera embedding. "per_position": each (camera, cell) its own linear map, as a linear
            probe reads a flattened map; for small maps (2 x 2 at 48 x 64), where which cell an
            object lies in says little and its place must be read from the cell's channels.

    ``ensembling`` and ``ensemble_k`` shape how a trained policy acts, not what it learnt: they may
    change on a checkpoint (`DEPLOYMENT_FIELDS`).
    """

    DEPLOYMENT_FIELDS = ("ensembling", "ensemble_k")

    horizon: int = 30
    hidden_dim: int = 512
    feedforward_dim: int = 3200
    encoder_layers: int = 4
    decoder_layers: int = 7
    heads: int = 8
    dropout: float = 0.025
    latent_dim: int = 32
    kl_weight: float = 10.0
    ensembling: str = "newest"
    ensemble_k: float = 0.25
    relative_actions: bool = True
    token_projection: str = "shared"
    batch_size: int = 4
    lr: float = 1e-5
    lr_backbone: float = 1e-5

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.ensembling not in ENSEMBLING:
            raise ValueError(f"ACTConfig.ensembling must be one of {', '.join(ENSEMBLING)}, got {self.ensembling!r}")
        if self.token_projection not in TOKEN_PROJECTIONS:
            raise ValueError(f"ACTConfig.token_projection must be one of {', '.join(TOKEN_PROJECTIONS)}, "
                             f"got {self.token_projection!r}")
        if self.hidden_dim % self.heads:
            raise ValueError(f"ACTConfig.hidden_dim ({self.hidden_dim}) must divide by heads ({self.heads})")


PROFILES = {
    "paper": ACTConfig(),
    # A 2-core CPU: 48 x 64 images, a smaller transformer, chunks of 20, higher learning rates.
    "cpu": ACTConfig(image_size=(48, 64), tactile_size=(48, 64), horizon=20, hidden_dim=256, feedforward_dim=1024,
                     encoder_layers=2, decoder_layers=3, batch_size=8, steps=3000, lr=1e-4, lr_backbone=3e-5,
                     val_every=500, threads=2),
}
