"""VITaL pretraining's configuration: the settings of Algorithm 1 and the ``paper`` / ``cpu`` profiles."""

from __future__ import annotations

from dataclasses import dataclass

from ...data.dataset import Preprocessing
from ...data.features import CAMERA_NAMES
from ..config import with_overrides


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
