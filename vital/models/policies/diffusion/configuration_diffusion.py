"""Diffusion Policy configuration (Chi et al. 2023, CNN variant, as the VITaL authors ran it)."""

from __future__ import annotations

from dataclasses import dataclass

from ..base import PolicyConfig

SAMPLERS = ("ddpm", "ddim")


@dataclass(frozen=True)
class DiffusionConfig(PolicyConfig):
    """Diffusion Policy on top of the shared PolicyConfig fields. Paper / authors' values are the defaults.

    Attributes:
        horizon: actions predicted (20); n_action_steps: executed before re-planning (8);
            the observation horizon is 1.
        down_dims, kernel_size, n_groups, step_embed_dim: the 1-D temporal UNet
            ([256, 512, 1024], 5, 8, 256), FiLM-conditioned on every camera's, the tactile and the
            state features.
        train_timesteps, inference_steps, beta_schedule, clip_sample, sampler: DDPM with 100
            training steps, squaredcos_cap_v2, clipped samples, epsilon prediction; 10 denoising
            steps at inference with DDPM or DDIM.
        lr_schedule, warmup_steps: cosine after 500 warm-up steps (Diffusion Policy's).
        relative_actions: denoise goal chunks relative to the current EE position (goal xyz - EE
            xyz, min-max normalised over the training chunks; the gripper width stays absolute), as
            this stack's ACT does; False (Diffusion Policy's): goals in the world frame. Relative,
            a target the condition carries as a relative position (state modality: the objects'
            positions - the EE's) becomes the action itself, and the normalised range is a chunk's
            reach rather than the whole workspace.

    ``n_action_steps``, ``inference_steps`` and ``sampler`` shape how a trained policy acts, not
    what it learnt: they may change on a checkpoint (`DEPLOYMENT_FIELDS`).
    """

    DEPLOYMENT_FIELDS = ("n_action_steps", "inference_steps", "sampler")

    horizon: int = 20
    n_action_steps: int = 8
    down_dims: tuple[int, ...] = (256, 512, 1024)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 256
    train_timesteps: int = 100
    inference_steps: int = 10
    beta_schedule: str = "squaredcos_cap_v2"
    clip_sample: bool = True
    sampler: str = "ddpm"
    relative_actions: bool = False
    lr_schedule: str = "cosine"
    warmup_steps: int = 500
    lr: float = 1e-4
    lr_backbone: float = 1e-4
    weight_decay: float = 1e-6
    batch_size: int = 8

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.sampler not in SAMPLERS:
            raise ValueError(f"DiffusionConfig.sampler must be one of {', '.join(SAMPLERS)}, got {self.sampler!r}")
        if not 1 <= self.n_action_steps <= self.horizon:
            raise ValueError(f"DiffusionConfig.n_action_steps must be in 1..horizon, got {self.n_action_steps}")
        if self.horizon % 2 ** (len(self.down_dims) - 1):
            raise ValueError(f"DiffusionConfig.horizon ({self.horizon}) must divide by 2^(levels - 1) "
                             f"= {2 ** (len(self.down_dims) - 1)} for the UNet")


PROFILES = {
    "paper": DiffusionConfig(),
    # A 2-core CPU: 48 x 64 images, a narrower UNet, fewer steps.
    "cpu": DiffusionConfig(image_size=(48, 64), tactile_size=(48, 64), down_dims=(64, 128, 256), step_embed_dim=64,
                           steps=3000, warmup_steps=100, val_every=500, threads=2),
}
