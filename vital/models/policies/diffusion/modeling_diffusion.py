"""Diffusion Policy: a 1-D temporal conditional UNet denoising action sequences (DDPM / DDIM from
`diffusers`).

Each camera has its own ResNet-18 (identically initialised: from the pretrained vision encoder
when given), the GelSight its own; features are globally average-pooled to 512 each and, with the
normalised state, form the global condition of every FiLM layer (out = scale * x + bias). Actions
are absolute goals (or, with ``relative_actions``, goals relative to the current EE position), min-max
normalised to [-1, 1]; observation horizon 1, prediction horizon 20, the first 8 executed before
re-planning.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from diffusers import DDIMScheduler, DDPMScheduler
from torch import nn

from ....data.features import ACTION_DIM, STATE_DIM
from ...encoders import FEATURE_DIM, ResNet18
from ..base import Policy, from_ee_frame, to_ee_frame
from ..chunking import ChunkQueue
from .configuration_diffusion import DiffusionConfig


class SinusoidalStepEmbedding(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freq = torch.exp(torch.arange(half, device=t.device) * (-math.log(10000.0) / (half - 1)))
        angle = t.float()[:, None] * freq[None]
        return torch.cat([angle.sin(), angle.cos()], dim=-1)


class Conv1dBlock(nn.Sequential):
    def __init__(self, inp: int, out: int, kernel: int, groups: int) -> None:
        super().__init__(nn.Conv1d(inp, out, kernel, padding=kernel // 2), nn.GroupNorm(groups, out), nn.Mish())


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks; FiLM from the condition between them: x = scale * x + bias.

    The condition is [step embedding, global condition] through Mish and one Linear. Mish acts
    element-wise, so the Linear splits into a step part and a global part; the global part
    (``global_film``) is the same at every denoising step of a re-plan and is computed once."""

    def __init__(self, inp: int, out: int, step_dim: int, cond_dim: int, kernel: int, groups: int) -> None:
        super().__init__()
        self.step_dim = step_dim
        self.block1, self.block2 = Conv1dBlock(inp, out, kernel, groups), Conv1dBlock(out, out, kernel, groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(step_dim + cond_dim, 2 * out))
        self.residual = nn.Conv1d(inp, out, 1) if inp != out else nn.Identity()

    def global_film(self, global_cond: torch.Tensor) -> torch.Tensor:
        linear = self.film[1]
        return F.linear(F.mish(global_cond), linear.weight[:, self.step_dim:], linear.bias)

    def forward(self, x: torch.Tensor, step_embedding: torch.Tensor, global_film: torch.Tensor) -> torch.Tensor:
        film = F.linear(F.mish(step_embedding), self.film[1].weight[:, :self.step_dim]) + global_film
        scale, bias = film.unsqueeze(-1).chunk(2, dim=1)
        h = scale * self.block1(x) + bias
        return self.block2(h) + self.residual(x)


class ConditionalUnet1D(nn.Module):
    """(B, T, action_dim) noisy actions, (B,) diffusion steps, (B, cond) -> (B, T, action_dim) noise.
    ``denoise`` takes the blocks' ``global_films`` instead of the condition, for repeated calls."""

    def __init__(self, action_dim: int, cond_dim: int, down_dims, kernel: int, groups: int, step_dim: int) -> None:
        super().__init__()
        self.step_encoder = nn.Sequential(SinusoidalStepEmbedding(step_dim), nn.Linear(step_dim, 4 * step_dim),
                                          nn.Mish(), nn.Linear(4 * step_dim, step_dim))
        dims = [action_dim, *down_dims]
        block = lambda i, o: ConditionalResidualBlock1D(i, o, step_dim, cond_dim, kernel, groups)  # noqa: E731
        self.down = nn.ModuleList()
        for level, (inp, out) in enumerate(zip(dims[:-1], dims[1:])):
            last = level == len(down_dims) - 1
            self.down.append(nn.ModuleList([block(inp, out), block(out, out),
                                            nn.Identity() if last else nn.Conv1d(out, out, 3, 2, 1)]))
        self.mid = nn.ModuleList([block(dims[-1], dims[-1]), block(dims[-1], dims[-1])])
        self.up = nn.ModuleList()
        for level, (inp, out) in enumerate(reversed(list(zip(dims[1:-1], dims[2:])))):
            self.up.append(nn.ModuleList([block(2 * out, inp), block(inp, inp), nn.ConvTranspose1d(inp, inp, 4, 2, 1)]))
        self.final = nn.Sequential(Conv1dBlock(down_dims[0], down_dims[0], kernel, groups),
                                   nn.Conv1d(down_dims[0], action_dim, 1))

    def blocks(self) -> list[ConditionalResidualBlock1D]:
        return [m for m in self.modules() if isinstance(m, ConditionalResidualBlock1D)]

    def global_films(self, global_cond: torch.Tensor) -> list[torch.Tensor]:
        return [block.global_film(global_cond) for block in self.blocks()]

    def forward(self, x: torch.Tensor, step: torch.Tensor, global_cond: torch.Tensor) -> torch.Tensor:
        return self.denoise(x, step, self.global_films(global_cond))

    def denoise(self, x: torch.Tensor, step: torch.Tensor, global_films: list[torch.Tensor]) -> torch.Tensor:
        films = {block: film for block, film in zip(self.blocks(), global_films)}
        embedding = self.step_encoder(step)
        apply = lambda block, h: block(h, embedding, films[block])  # noqa: E731
        x = x.transpose(1, 2)
        skips = []
        for first, second, down in self.down:
            x = apply(second, apply(first, x))
            skips.append(x)
            x = down(x)
        for layer in self.mid:
            x = apply(layer, x)
        for first, second, up in self.up:
            x = apply(second, apply(first, torch.cat([x, skips.pop()], dim=1)))
            x = up(x)
        return self.final(x).transpose(1, 2)


def make_scheduler(config: DiffusionConfig, sampler: str = "ddpm"):
    cls = DDIMScheduler if sampler == "ddim" else DDPMScheduler
    return cls(num_train_timesteps=config.train_timesteps, beta_schedule=config.beta_schedule,
               clip_sample=config.clip_sample, prediction_type="epsilon")


class DiffusionPolicy(Policy):
    name = "diffusion"
    config_class = DiffusionConfig

    def __init__(self, config: DiffusionConfig, stats: dict) -> None:
        super().__init__(config, stats)
        cond_dim = STATE_DIM
        if config.uses_vision:
            torch.manual_seed(config.seed)
            first = ResNet18()
            self.camera_encoders = nn.ModuleList([first] + [ResNet18() for _ in config.cameras[1:]])
            for encoder in self.camera_encoders[1:]:  # identically initialised
                encoder.load_state_dict(first.state_dict())
            cond_dim += (2 * config.keypoints if config.keypoints else FEATURE_DIM) * len(config.cameras)
        if config.uses_tactile:
            self.tactile_encoder = ResNet18()
            cond_dim += FEATURE_DIM
        if config.objects:
            n_objects = len(stats["objects"]["mean"]) // 7  # the normalised poses (and positions - EE's) as they are
            cond_dim += n_objects * (10 if config.relative_objects else 7)
        self.unet = ConditionalUnet1D(ACTION_DIM, cond_dim, config.down_dims, config.kernel_size, config.n_groups,
                                      config.step_embed_dim)
        self.train_scheduler = make_scheduler(config)
        self.sampler = make_scheduler(config, config.sampler)
        self.chunks = ChunkQueue(self, config.n_action_steps)

    def _condition(self, batch: dict) -> torch.Tensor:
        parts = [self.state_inputs(batch)]
        if self.config.uses_vision and self.config.keypoints:  # each camera's keypoints
            parts += list(self.image_features(batch).flatten(2).unbind(1))
        elif self.config.uses_vision:  # each camera's map, average-pooled
            parts += list(self.image_features(batch).mean(dim=(-2, -1)).unbind(1))
        if self.config.uses_tactile:
            parts.append(self.tactile_features(batch).mean(dim=(-2, -1)))
        if self.config.objects:
            parts.append(self.object_inputs(batch).flatten(1))
        return torch.cat(parts, dim=-1)

    def _bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        if self.config.relative_actions:
            return self.norm.relative_min, self.norm.relative_max
        return self.norm.goal_min, self.norm.goal_max

    def _to_unit(self, goal: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """Goal chunk (B, T, 4) -> what the UNet denoises, in [-1, 1]."""
        if self.config.relative_actions:
            goal = to_ee_frame(goal, state)
        low, high = self._bounds()
        return 2 * (goal - low) / (high - low).clamp_min(1e-6) - 1

    def _from_unit(self, x: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        low, high = self._bounds()
        goal = (x + 1) / 2 * (high - low).clamp_min(1e-6) + low
        return from_ee_frame(goal, state) if self.config.relative_actions else goal

    def forward(self, batch: dict):
        actions = self._to_unit(batch["action"], batch["state"])
        noise = torch.randn_like(actions)
        steps = torch.randint(0, self.config.train_timesteps, (len(actions),), device=actions.device)
        noisy = self.train_scheduler.add_noise(actions, noise, steps)
        predicted = self.unet(noisy, steps, self._condition(batch))
        loss = F.mse_loss(predicted, noise)
        return loss, {"mse": loss.item()}

    @torch.no_grad()
    def predict_chunk(self, batch: dict, generator: torch.Generator | None = None) -> torch.Tensor:
        """Denoise one chunk per batch row; the noise comes from ``generator``, else the episode's
        `sampling_generator` (``reset(seed)``), else torch's global generator."""
        generator = generator if generator is not None else self.sampling_generator
        cond = self._condition(batch)
        films = self.unet.global_films(cond)  # once per re-plan, not per denoising step
        # drawn where the generator lives (the CPU by default), so a seed gives the same noise on any device
        x = torch.randn(len(cond), self.config.horizon, ACTION_DIM, generator=generator,
                        device=generator.device if generator is not None else cond.device).to(cond)
        self.sampler.set_timesteps(self.config.inference_steps)
        for t in self.sampler.timesteps:
            eps = self.unet.denoise(x, t.to(x.device).expand(len(x)), films)
            x = self.sampler.step(eps, t, x, generator=generator).prev_sample
        return self._from_unit(x, batch["state"])

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self.chunks.reset()

    @torch.no_grad()
    def select_action(self, obs: dict) -> np.ndarray:
        return self.chunks(obs)
