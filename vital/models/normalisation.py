"""Normalisation with the dataset's statistics, one arithmetic for pretraining and the policies.

`Normalisation` holds the statistics as buffers (saved with a policy's weights) and normalises
tensors; `Normaliser` turns cached arrays (channels last) into the same normalised tensors for
pretraining, so pretrained encoders see what they will see inside a policy.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn


class Normalisation(nn.Module):
    """Dataset statistics as buffers (so they are saved with the weights)."""

    def __init__(self, stats: dict) -> None:
        super().__init__()
        for key, values in stats.items():
            for part, value in values.items():
                self.register_buffer(f"{key}_{part}", torch.tensor(value, dtype=torch.float32))

    def images(self, x: torch.Tensor) -> torch.Tensor:  # (..., 3, H, W) in 0..1
        return (x - self.image_mean.view(3, 1, 1)) / self.image_std.view(3, 1, 1)

    def tactile(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.tactile_mean.view(3, 1, 1)) / self.tactile_std.view(3, 1, 1)

    def features(self, name: str, x: torch.Tensor) -> torch.Tensor:
        """Encoder maps ``name`` ("image_features" (..., cameras, 512, h, w), "tactile_features"
        (..., 512, h, w)) standardised per feature, where the statistics exist (`standardize_features`)."""
        mean = getattr(self, f"{name}_mean", None)
        if mean is None:
            return x
        return (x - mean) / getattr(self, f"{name}_std")

    def state(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.state_mean) / self.state_std

    def objects(self, x: torch.Tensor) -> torch.Tensor:  # (..., n_objects * 7)
        return (x - self.objects_mean) / self.objects_std

    def objects_relative(self, x: torch.Tensor) -> torch.Tensor:  # (..., n_objects * 3)
        return (x - self.objects_relative_mean) / self.objects_relative_std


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
