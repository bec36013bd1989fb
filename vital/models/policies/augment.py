"""Training-time image augmentation: random shifts (DrQ, Kostrikov et al. 2021; Diffusion Policy's
random crop is the same idea). Applied by `Policy.image_features` in training mode only.

Six lines of our own rather than a dependency: kornia 0.9's RandomCrop(padding, replicate) does the
same through an affine warp per image, 19-21 ms for a batch of 56 camera images at 48 x 64 against
11-12 ms for the slices below (one run, 2 threads, beside training runs).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def random_shift(images: torch.Tensor, pad: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """(N, C, H, W) -> the same size, each image moved by its own whole-pixel offset in
    [-pad, pad] along each axis, the border pixels repeated into the uncovered strip."""
    if pad <= 0:
        return images
    _, _, h, w = images.shape
    padded = F.pad(images, (pad, pad, pad, pad), mode="replicate")
    offsets = torch.randint(0, 2 * pad + 1, (len(images), 2), generator=generator).tolist()
    return torch.stack([image[:, dy:dy + h, dx:dx + w] for image, (dy, dx) in zip(padded, offsets)])
