"""ACT: a CVAE over action chunks with a transformer encoder-decoder.

Tokens: [latent z, state, image tokens of every camera (shared ResNet-18, layer4 + 1x1 conv, 2-D
sine positions), tactile tokens (the tactile ResNet-18, likewise)]. The encoder mixes them, the
decoder's ``horizon`` learned queries attend to them and the last decoder layer's output gives the
chunk. Actions are relative: goal_xyz[t + i] - ee_xyz[t], with the absolute gripper width.
Training: L1 on the unpadded steps + kl_weight * KL of the CVAE posterior (encoder over [CLS,
state, action chunk]); inference: z = 0, then temporal ensembling (``TemporalEnsembler``).
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ...encoders import FEATURE_DIM, ResNet18
from ...features import ACTION_DIM, STATE_DIM
from ..base import Policy
from ..chunking import ChunkQueue
from .configuration_act import ACTConfig


def sine_positions_1d(length: int, dim: int) -> torch.Tensor:
    position = torch.arange(length, dtype=torch.float32)[:, None]
    freq = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
    table = torch.zeros(length, dim)
    table[:, 0::2], table[:, 1::2] = torch.sin(position * freq), torch.cos(position * freq)
    return table


def sine_positions_2d(height: int, width: int, dim: int) -> torch.Tensor:
    """(height * width, dim): half the channels encode the row, half the column (DETR style)."""
    rows = sine_positions_1d(height, dim // 2)[:, None, :].expand(height, width, dim // 2)
    cols = sine_positions_1d(width, dim // 2)[None, :, :].expand(height, width, dim // 2)
    return torch.cat([rows, cols], dim=-1).reshape(height * width, dim)


class TemporalEnsembler:
    """One goal per step from the chunks predicted at every step.

    At step t every chunk predicted at step s > t - horizon holds a prediction for t. "newest":
    weight exp(-k (t - s)), so the newest chunk weighs 1 and older ones less (the VITaL authors'
    deployment); "oldest": weight exp(-k i) with i = 0 the oldest (the original ACT).
    """

    def __init__(self, horizon: int, k: float, order: str = "newest") -> None:
        self.horizon, self.k, self.order = horizon, k, order
        self.reset()

    def reset(self) -> None:
        self.t = 0
        self.chunks: list[tuple[int, np.ndarray]] = []

    def weights(self, ages: np.ndarray) -> np.ndarray:
        """Unnormalised weights of predictions of the given ages (steps since their chunk)."""
        if self.order == "newest":
            return np.exp(-self.k * ages)
        rank_from_oldest = np.argsort(np.argsort(-ages))  # 0 for the oldest
        return np.exp(-self.k * rank_from_oldest)

    def __call__(self, chunk: np.ndarray) -> np.ndarray:
        self.chunks.append((self.t, np.asarray(chunk)))
        self.chunks = [(s, c) for s, c in self.chunks if self.t - s < min(self.horizon, len(c))]
        ages = np.array([self.t - s for s, _ in self.chunks], dtype=float)
        predictions = np.stack([c[self.t - s] for s, c in self.chunks])
        w = self.weights(ages)
        self.t += 1
        return (w[:, None] * predictions).sum(axis=0) / w.sum()


class ACTPolicy(Policy):
    name = "act"
    config_class = ACTConfig

    def __init__(self, config: ACTConfig, stats: dict) -> None:
        super().__init__(config, stats)
        d = config.hidden_dim
        layer = lambda: nn.TransformerEncoderLayer(d, config.heads, config.feedforward_dim, config.dropout,  # noqa: E731
                                                   batch_first=True, norm_first=False)
        if config.uses_vision:
            self.vision_encoder = ResNet18()
            self.image_proj = nn.Conv2d(FEATURE_DIM, d, 1)
            self.camera_embed = nn.Embedding(len(config.cameras), d)
        if config.uses_tactile:
            self.tactile_encoder = ResNet18()
            self.tactile_proj = nn.Conv2d(FEATURE_DIM, d, 1)
        self.state_proj = nn.Linear(STATE_DIM, d)
        self.latent_proj = nn.Linear(config.latent_dim, d)
        self.token_embed = nn.Embedding(2, d)  # positions of the latent and state tokens
        self.encoder = nn.TransformerEncoder(layer(), config.encoder_layers, enable_nested_tensor=False)
        self.decoder = nn.TransformerDecoder(
            nn.TransformerDecoderLayer(d, config.heads, config.feedforward_dim, config.dropout, batch_first=True),
            config.decoder_layers)
        self.queries = nn.Embedding(config.horizon, d)
        self.action_head = nn.Linear(d, ACTION_DIM)
        # CVAE posterior encoder: [CLS, state, actions] -> (mu, logvar)
        self.cls = nn.Embedding(1, d)
        self.vae_state_proj = nn.Linear(STATE_DIM, d)
        self.vae_action_proj = nn.Linear(ACTION_DIM, d)
        self.vae_encoder = nn.TransformerEncoder(layer(), config.encoder_layers, enable_nested_tensor=False)
        self.vae_out = nn.Linear(d, 2 * config.latent_dim)
        self.register_buffer("vae_positions", sine_positions_1d(2 + config.horizon, d), persistent=False)
        self.ensembler = TemporalEnsembler(config.horizon, config.ensemble_k, config.ensembling)
        self.chunks = ChunkQueue(self, config.horizon) if config.ensembling == "none" else None

    # --- tokens ------------------------------------------------------------------------------

    def _feature_tokens(self, features: torch.Tensor, proj: nn.Conv2d) -> torch.Tensor:
        x = proj(features)                                    # (N, d, h, w)
        pos = sine_positions_2d(x.shape[-2], x.shape[-1], x.shape[1]).to(x)
        return x.flatten(2).transpose(1, 2) + pos             # (N, h*w, d)

    def _observation_tokens(self, batch: dict) -> list[torch.Tensor]:
        tokens = []
        if self.config.uses_vision:
            images = self.norm.images(batch["images"])        # (B, C, 3, H, W)
            b, c = images.shape[:2]
            feats = self._feature_tokens(self.vision_encoder(images.flatten(0, 1)), self.image_proj)
            feats = feats.view(b, c, -1, feats.shape[-1]) + self.camera_embed.weight[None, :, None, :]
            tokens.append(feats.flatten(1, 2))
        if self.config.uses_tactile:
            tactile = self.norm.tactile(batch["tactile"])
            tokens.append(self._feature_tokens(self.tactile_encoder(tactile), self.tactile_proj))
        return tokens

    def _relative_actions(self, batch: dict) -> torch.Tensor:
        """Goal chunk -> (goal xyz - current EE xyz, width), normalised."""
        action = batch["action"].clone()
        action[..., :3] -= batch["state"][:, None, :3]
        return (action - self.norm.relative_mean) / self.norm.relative_std

    def _decode(self, batch: dict, latent: torch.Tensor) -> torch.Tensor:
        state = self.norm.state(batch["state"])
        first = torch.stack([self.latent_proj(latent), self.state_proj(state)], dim=1) + self.token_embed.weight
        memory = self.encoder(torch.cat([first, *self._observation_tokens(batch)], dim=1))
        queries = self.queries.weight[None].expand(len(state), -1, -1)
        return self.action_head(self.decoder(queries, memory))  # the last layer's output

    # --- Policy ------------------------------------------------------------------------------

    def forward(self, batch: dict):
        cfg = self.config
        target = self._relative_actions(batch)
        state = self.norm.state(batch["state"])
        b = len(state)
        vae_in = torch.cat([self.cls.weight[None].expand(b, -1, -1), self.vae_state_proj(state)[:, None],
                            self.vae_action_proj(target)], dim=1) + self.vae_positions
        pad = torch.cat([torch.zeros(b, 2, dtype=torch.bool, device=state.device), batch["action_is_pad"]], dim=1)
        stats = self.vae_out(self.vae_encoder(vae_in, src_key_padding_mask=pad)[:, 0])
        mu, logvar = stats.chunk(2, dim=-1)
        latent = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar)
        predicted = self._decode(batch, latent)
        keep = (~batch["action_is_pad"]).unsqueeze(-1).float()
        l1 = (F.l1_loss(predicted, target, reduction="none") * keep).sum() / (keep.sum() * ACTION_DIM)
        kl = (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp())).sum(dim=-1).mean()
        loss = l1 + cfg.kl_weight * kl
        return loss, {"l1": l1.item(), "kl": kl.item()}

    @torch.no_grad()
    def predict_chunk(self, batch: dict) -> torch.Tensor:
        latent = torch.zeros(len(batch["state"]), self.config.latent_dim, device=batch["state"].device)
        relative = self._decode(batch, latent) * self.norm.relative_std + self.norm.relative_mean
        goal = relative.clone()
        goal[..., :3] += batch["state"][:, None, :3]
        return goal

    def reset(self) -> None:
        self.ensembler.reset()
        if self.chunks is not None:
            self.chunks.reset()

    @torch.no_grad()
    def select_action(self, obs: dict) -> np.ndarray:
        if self.chunks is not None:
            return self.chunks(obs)
        return self.ensembler(self.predict_chunk(self.observation_batch(obs))[0].numpy())
