"""Learned keypoints: a spatial softmax over an encoder's feature map (`PolicyConfig.keypoints`).

    head = KeypointHead(channels=128, keypoints=32)
    points = head(maps)   # (B, 128, h, w) -> (B, 32, 2): each detector's expected (x, y) in [-1, 1]

Each of the K detectors is a 1x1 convolution over the map's channels; a softmax over the map's cells
turns its response into a distribution and the keypoint is that distribution's mean position (Levine
et al. 2016, "End-to-end training of deep visuomotor policies"; robomimic's and Diffusion Policy's
ResNet read-out). Where an object lies becomes a number that moves linearly with it, where the
channels of a 2 x 2 layer4 map can only say so implicitly: on a few demonstrations, a read-out that
must learn a position from which cell lights up fits the training scenes without generalising.
"""

from __future__ import annotations

import torch
from torch import nn


def cell_grid(height: int, width: int, device=None, dtype=None) -> torch.Tensor:
    """(height * width, 2): each cell centre's (x, y), from -1 (left / top) to 1 (right / bottom)."""
    ys = torch.linspace(-1.0, 1.0, height, device=device, dtype=dtype) if height > 1 else torch.zeros(1, device=device, dtype=dtype)
    xs = torch.linspace(-1.0, 1.0, width, device=device, dtype=dtype) if width > 1 else torch.zeros(1, device=device, dtype=dtype)
    y, x = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([x, y], dim=-1).reshape(height * width, 2)


class KeypointHead(nn.Module):
    """(B, channels, h, w) -> (B, keypoints, 2): the expected cell position of each learned detector.

    The softmax temperature is learned (one per head, starting at 1), so a detector can sharpen to a
    cell or spread over several."""

    def __init__(self, channels: int, keypoints: int) -> None:
        super().__init__()
        self.detectors = nn.Conv2d(channels, keypoints, 1)
        self.log_temperature = nn.Parameter(torch.zeros(()))

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        _, _, h, w = maps.shape
        logits = self.detectors(maps).flatten(2) * torch.exp(-self.log_temperature)  # (B, K, h * w)
        return logits.softmax(dim=-1) @ cell_grid(h, w, maps.device, logits.dtype)
