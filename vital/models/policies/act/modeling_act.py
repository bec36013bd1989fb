"""ACT: a CVAE over action chunks with a transformer encoder-decoder.

Tokens: [latent z, state, image tokens of every camera (shared ResNet-18, layer4 + 1x1 conv, 2-D
sine positions; or one token per camera from its learned keypoints, ``keypoints``), tactile tokens (the tactile ResNet-18, likewise); the state modality has one token
per object pose instead]. The encoder mixes them, the decoder's ``horizon`` learned queries attend
to them and the last decoder layer's output gives the chunk. Actions are relative: goal_xyz[t + i] - ee_xyz[t],
with the absolute gripper width (or world-frame goals, ``relative_actions=False``).
Training: L1 on the unpadded steps + kl_weight * KL of the CVAE posterior (encoder over [CLS,
state, action chunk]); inference: z = 0, then temporal ensembling (``TemporalEnsembler``).
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ....data.features import ACTION_DIM, STATE_DIM
from ...encoders import FEATURE_DIM, ResNet18
from ..base import Policy, from_ee_frame, to_ee_frame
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


def feature_map_size(height: int, width: int) -> tuple[int, int]:
    """The (h, w) of `ResNet18`'s layer4 map for a height x width image (conv1 and maxpool, then three stride-2 stages)."""
    def down(n: int, kernel: int, padding: int) -> int:
        return (n + 2 * padding - kernel) // 2 + 1
    h, w = down(down(height, 7, 3), 3, 1), down(down(width, 7, 3), 3, 1)
    for _ in range(3):
        h, w = down(h, 3, 1), down(w, 3, 1)
    return h, w


# --- the transformer, functionally ------------------------------------------------------------
# The layers are torch's nn.TransformerEncoderLayer / nn.TransformerDecoderLayer (post-norm, ReLU),
# so parameter names and initialisation are torch's; their forward is computed here, batch first,
# with the same operations in the same order but without nn.MultiheadAttention's sequence-first
# transposes, per-head copies and per-projection weight splits, and with scaled_dot_product_attention.


def _heads(x: torch.Tensor, parts: int, heads: int) -> tuple[torch.Tensor, ...]:
    """(B, L, parts * d) -> ``parts`` views (B, heads, L, d / heads)."""
    b, length, _ = x.shape
    return x.view(b, length, parts, heads, -1).permute(2, 0, 3, 1, 4).unbind(0)


def _attend(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor | None, p: float) -> torch.Tensor:
    """Softmax attention of (B, heads, L, dh) views, heads merged back: (B, Lq, d)."""
    out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=p)
    return out.transpose(1, 2).flatten(2)


def _dropout(x: torch.Tensor, module: nn.Dropout, training: bool) -> torch.Tensor:
    if not training or module.p == 0:
        return x
    if x.device.type == "cpu" and module.p < 0.5 and x.numel() >= 4096:
        return bernoulli_dropout(x, module.p)
    return F.dropout(x, module.p, True)


def drop_positions(n: int, p: float, device: torch.device | None = None) -> torch.Tensor:
    """The positions (ascending) that fail in ``n`` independent Bernoulli(1 - p) trials, drawn as the geometric gaps
    between failures: about n * p draws instead of n."""
    parts, start = [], 0
    while start < n:
        mean = (n - start) * p
        gaps = torch.empty(int(mean + 6 * math.sqrt(mean) + 16), dtype=torch.int64, device=device).geometric_(p)
        positions = gaps.cumsum_(0).add_(start - 1)  # first failure at start + gap - 1
        last = int(positions[-1])
        if last >= n:
            parts.append(positions[: int(torch.searchsorted(positions, n))])
            break
        parts.append(positions)
        start = last + 1
    return parts[0] if len(parts) == 1 else torch.cat(parts)


def bernoulli_dropout(x: torch.Tensor, p: float) -> torch.Tensor:
    """F.dropout(x, p, training=True) in distribution (each element zeroed with probability p, independently, the
    rest scaled by 1 / (1 - p)), drawing only the zeroed positions: on the CPU torch draws a Bernoulli mask one
    element at a time, which was 5% of an ACT training step at the authors' sizes."""
    out = x.reshape(-1) * (1.0 / (1.0 - p))  # a new tensor: autograd keeps only the positions for the backward
    return out.index_fill_(0, drop_positions(out.numel(), p, x.device), 0.0).view(x.shape)


def _onednn_linear(x: torch.Tensor) -> bool:
    """Whether a linear layer on ``x`` takes oneDNN's matrix product: on the CPU in float32 without autograd, where
    it beats the default BLAS for the few rows of inference (a batch of one: 20 to 100 tokens)."""
    return (_ONEDNN and x.device.type == "cpu" and x.dtype == torch.float32 and not torch.is_grad_enabled()
            and not torch.is_autocast_enabled("cpu"))


_ONEDNN = torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_linear_pointwise")


def _linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, relu: bool = False) -> torch.Tensor:
    """F.linear (then ReLU); the same product through oneDNN where `_onednn_linear`."""
    if _onednn_linear(x):
        return torch.ops.mkldnn._linear_pointwise(x, weight, bias, "relu" if relu else "none", [], "")
    y = F.linear(x, weight, bias)
    return F.relu(y) if relu else y


def _feed_forward(layer: nn.Module, x: torch.Tensor, training: bool) -> torch.Tensor:
    hidden = _dropout(_linear(x, layer.linear1.weight, layer.linear1.bias, relu=True), layer.dropout, training)
    return _linear(hidden, layer.linear2.weight, layer.linear2.bias)


def encoder_layer(layer: nn.TransformerEncoderLayer, x: torch.Tensor, mask: torch.Tensor | None = None,
                  rows: int | None = None) -> torch.Tensor:
    """``layer(x, src_key_padding_mask=pad)`` with ``mask`` = ~pad as (B, 1, 1, L); ``rows``: only the first
    ``rows`` tokens' outputs (every token still attended to)."""
    attn, training = layer.self_attn, layer.training
    q, k, v = _heads(_linear(x, attn.in_proj_weight, attn.in_proj_bias), 3, attn.num_heads)
    if rows is not None:
        q, x = q[:, :, :rows], x[:, :rows]
    a = _linear(_attend(q, k, v, mask, attn.dropout if training else 0.0), attn.out_proj.weight, attn.out_proj.bias)
    x = layer.norm1(x + _dropout(a, layer.dropout1, training))
    return layer.norm2(x + _dropout(_feed_forward(layer, x, training), layer.dropout2, training))


def decoder_layer(layer: nn.TransformerDecoderLayer, x: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``layer(x, memory)`` given the memory's keys and values for this layer as (B, heads, Lm, dh) views."""
    d, training = x.shape[-1], layer.training
    attn, cross = layer.self_attn, layer.multihead_attn
    p = attn.dropout if training else 0.0
    q, k_self, v_self = _heads(_linear(x, attn.in_proj_weight, attn.in_proj_bias), 3, attn.num_heads)
    a = _linear(_attend(q, k_self, v_self, None, p), attn.out_proj.weight, attn.out_proj.bias)
    x = layer.norm1(x + _dropout(a, layer.dropout1, training))
    (q,) = _heads(_linear(x, cross.in_proj_weight[:d], cross.in_proj_bias[:d]), 1, cross.num_heads)
    a = _linear(_attend(q, k, v, None, cross.dropout if training else 0.0), cross.out_proj.weight, cross.out_proj.bias)
    x = layer.norm2(x + _dropout(a, layer.dropout2, training))
    return layer.norm3(x + _dropout(_feed_forward(layer, x, training), layer.dropout3, training))


def memory_keys_values(layers: nn.ModuleList, memory: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Every decoder layer's cross-attention keys and values of ``memory`` (B, Lm, d), from one matrix product."""
    d = memory.shape[-1]
    weight = torch.cat([layer.multihead_attn.in_proj_weight[d:] for layer in layers])
    bias = torch.cat([layer.multihead_attn.in_proj_bias[d:] for layer in layers])
    kv = _heads(_linear(memory, weight, bias), 2 * len(layers), layers[0].multihead_attn.num_heads)
    return [(kv[2 * i], kv[2 * i + 1]) for i in range(len(layers))]


class PositionwiseLinear(nn.Module):
    """``n`` independent linear maps, the i-th applied to the i-th of ``n`` inputs: (B, n, in) -> (B, n, out).
    Initialised as nn.Linear (and a 1x1 nn.Conv2d) would be."""

    def __init__(self, n: int, in_features: int, out_features: int) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(in_features)
        self.weight = nn.Parameter(torch.empty(n, in_features, out_features).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(n, out_features).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[1] != len(self.weight):
            raise ValueError(f"per-position token projection: built for {len(self.weight)} map cells, given "
                             f"{x.shape[1]} (another image size or camera count than the policy was trained with)")
        return torch.baddbmm(self.bias[:, None], x.transpose(0, 1), self.weight).transpose(0, 1)


class ACTPolicy(Policy):
    name = "act"
    config_class = ACTConfig

    def __init__(self, config: ACTConfig, stats: dict) -> None:
        super().__init__(config, stats)
        d = config.hidden_dim
        layer = lambda: nn.TransformerEncoderLayer(d, config.heads, config.feedforward_dim, config.dropout,  # noqa: E731
                                                   batch_first=True, norm_first=False)
        per_position = config.token_projection == "per_position"
        if config.uses_vision:
            cells = math.prod(feature_map_size(*config.image_size))
            self.vision_encoder = ResNet18()
            if config.keypoints:  # one token per camera from its keypoints, each camera its own map
                self.image_proj = PositionwiseLinear(len(config.cameras), 2 * config.keypoints, d)
            else:
                self.image_proj = PositionwiseLinear(len(config.cameras) * cells, FEATURE_DIM, d) if per_position \
                    else nn.Conv2d(FEATURE_DIM, d, 1)
            self.camera_embed = nn.Embedding(len(config.cameras), d)
            self.register_buffer("image_positions", sine_positions_2d(*feature_map_size(*config.image_size), d),
                                 persistent=False)
        if config.uses_tactile:
            self.tactile_encoder = ResNet18()
            self.tactile_proj = PositionwiseLinear(math.prod(feature_map_size(*config.tactile_size)), FEATURE_DIM, d) \
                if per_position else nn.Conv2d(FEATURE_DIM, d, 1)
            self.register_buffer("tactile_positions", sine_positions_2d(*feature_map_size(*config.tactile_size), d),
                                 persistent=False)
        if config.objects:  # the state modality: one token per object: pose (x, y, z, qw, qx, qy, qz)
            self.objects_proj = nn.Linear(10 if config.relative_objects else 7, d)  # and position - EE's
            self.object_embed = nn.Embedding(len(stats["objects"]["mean"]) // 7, d)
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

    @staticmethod
    def _feature_tokens(maps: torch.Tensor, proj: nn.Module, positions: torch.Tensor) -> torch.Tensor:
        """(B, C, 512, h, w) maps of C cameras -> (B, C, h*w, d): the 1x1 convolution as a matrix product (or
        each cell's own, `PositionwiseLinear`), plus the sine positions."""
        b, c, _, h, w = maps.shape
        cells = maps.flatten(3).transpose(2, 3)  # (B, C, h*w, 512)
        if isinstance(proj, PositionwiseLinear):
            tokens = proj(cells.flatten(1, 2)).unflatten(1, (c, h * w))
        else:
            tokens = _linear(cells, proj.weight.flatten(1), proj.bias)
        if positions.shape[0] != h * w:  # an input of another size than configured
            positions = sine_positions_2d(h, w, tokens.shape[-1]).to(tokens)
        return tokens + positions

    def _observation_tokens(self, batch: dict) -> list[torch.Tensor]:
        tokens = []
        if self.config.uses_vision and self.config.keypoints:
            tokens.append(self.image_proj(self.image_features(batch).flatten(2)) + self.camera_embed.weight)
        elif self.config.uses_vision:
            feats = self._feature_tokens(self.image_features(batch), self.image_proj, self.image_positions)
            tokens.append((feats + self.camera_embed.weight[None, :, None, :]).flatten(1, 2))
        if self.config.uses_tactile:
            maps = self.tactile_features(batch)[:, None]  # one "camera"
            tokens.append(self._feature_tokens(maps, self.tactile_proj, self.tactile_positions)[:, 0])
        if self.config.objects:
            tokens.append(self.objects_proj(self.object_inputs(batch)) + self.object_embed.weight)
        return tokens

    def _target_actions(self, batch: dict) -> torch.Tensor:
        """Goal chunk -> what the policy predicts, normalised: (goal xyz - current EE xyz, width), or the
        goals themselves without relative_actions."""
        if not self.config.relative_actions:
            return (batch["action"] - self.norm.goal_mean) / self.norm.goal_std
        return (to_ee_frame(batch["action"], batch["state"]) - self.norm.relative_mean) / self.norm.relative_std

    def _decode(self, batch: dict, latent: torch.Tensor) -> torch.Tensor:
        state = self.state_inputs(batch)
        first = torch.stack([self.latent_proj(latent), self.state_proj(state)], dim=1) + self.token_embed.weight
        memory = torch.cat([first, *self._observation_tokens(batch)], dim=1)
        for layer in self.encoder.layers:
            memory = encoder_layer(layer, memory)
        x = self.queries.weight[None].expand(len(state), -1, -1)
        for layer, (k, v) in zip(self.decoder.layers, memory_keys_values(self.decoder.layers, memory)):
            x = decoder_layer(layer, x, k, v)
        return self.action_head(x)  # the last layer's output

    def _posterior(self, state: torch.Tensor, target: torch.Tensor, pad: torch.Tensor) -> torch.Tensor:
        """(mu, logvar) of the CVAE posterior from [CLS, state, actions]; only the CLS token's output is computed
        in the last layer, as only it is read."""
        b = len(state)
        x = torch.cat([self.cls.weight[None].expand(b, -1, -1), self.vae_state_proj(state)[:, None],
                       self.vae_action_proj(target)], dim=1) + self.vae_positions
        keep = torch.cat([torch.ones(b, 2, dtype=torch.bool, device=pad.device), ~pad], dim=1)[:, None, None, :]
        layers = self.vae_encoder.layers
        for i, layer in enumerate(layers):
            x = encoder_layer(layer, x, keep, rows=1 if i == len(layers) - 1 else None)
        return self.vae_out(x[:, 0]).chunk(2, dim=-1)

    # --- Policy ------------------------------------------------------------------------------

    def forward(self, batch: dict):
        cfg = self.config
        target = self._target_actions(batch)
        state = self.norm.state(batch["state"])
        mu, logvar = self._posterior(state, target, batch["action_is_pad"])
        latent = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar)
        predicted = self._decode(batch, latent)
        keep = (~batch["action_is_pad"]).unsqueeze(-1).to(predicted.dtype)
        l1 = (F.l1_loss(predicted, target, reduction="none") * keep).sum() / (keep.sum() * ACTION_DIM)
        kl = (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp())).sum(dim=-1).mean()
        loss = l1 + cfg.kl_weight * kl
        return loss, {"l1": l1.item(), "kl": kl.item()}

    @torch.no_grad()
    def predict_chunk(self, batch: dict) -> torch.Tensor:
        state = batch["state"]
        latent = torch.zeros(len(state), self.config.latent_dim, device=state.device, dtype=state.dtype)
        predicted = self._decode(batch, latent)
        if not self.config.relative_actions:
            return predicted * self.norm.goal_std + self.norm.goal_mean
        return from_ee_frame(predicted * self.norm.relative_std + self.norm.relative_mean, state)

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)  # ACT samples nothing at inference (its latent is zero); kept for the interface
        self.ensembler.reset()
        if self.chunks is not None:
            self.chunks.reset()

    @torch.no_grad()
    def select_action(self, obs: dict) -> np.ndarray:
        if self.chunks is not None:
            return self.chunks(obs)
        return self.ensembler(self.predict_chunk(self.observation_batch(obs))[0].cpu().numpy())
