"""ResNet-18 encoders with GroupNorm, in plain torch (no torchvision).

Layer and parameter names match torchvision's resnet18 (conv1, bn1, layer1.0.conv1, ...,
layer2.0.downsample.0/1), so a torchvision state dict initialises the encoder
(``load_torchvision_weights``): BatchNorm's weight and bias become GroupNorm's, its running
statistics and the fc layer are dropped. Every norm layer is GroupNorm(C / 16, C), as in the
authors' code: no BatchNorm anywhere, so samples never interact and small or sharded batches train
the same way. The encoder ends at layer4: (B, 512, H/32, W/32) feature maps; heads pool them.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

FEATURE_DIM = 512
LAYER_CHANNELS = {1: 64, 2: 128, 3: 256, 4: 512}


def group_norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(channels // 16, channels)


class BasicBlock(nn.Module):
    def __init__(self, inplanes: int, planes: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
        self.bn1 = group_norm(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = group_norm(planes)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = None
        if stride != 1 or inplanes != planes:
            self.downsample = nn.Sequential(nn.Conv2d(inplanes, planes, 1, stride, bias=False), group_norm(planes))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        out += identity  # in place: GroupNorm's backward does not read its output
        return self.relu(out)


class ResNet18(nn.Module):
    """(B, in_channels, H, W) -> (B, 512, H/32, W/32)."""

    def __init__(self, in_channels: int = 3) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, 64, 7, 2, 3, bias=False)
        self.bn1 = group_norm(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self.layer1 = nn.Sequential(BasicBlock(64, 64), BasicBlock(64, 64))
        self.layer2 = nn.Sequential(BasicBlock(64, 128, 2), BasicBlock(128, 128))
        self.layer3 = nn.Sequential(BasicBlock(128, 256, 2), BasicBlock(256, 256))
        self.layer4 = nn.Sequential(BasicBlock(256, 512, 2), BasicBlock(512, 512))
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
        for block in self.modules():
            if isinstance(block, BasicBlock):  # start each residual branch at zero, as torchvision can
                nn.init.zeros_(block.bn2.weight)

    def forward(self, x: torch.Tensor, layer: int = 4) -> torch.Tensor:
        """(B, in_channels, H, W) -> the output of ``layer`` (1-4): (B, LAYER_CHANNELS[layer], H/2^(layer+1), ...);
        the encoder's maps by default, an earlier stage's for the feature cache and keypoints."""
        if x.device.type == "cpu" and not self._records_graph(x):
            # forward only (inference, or a frozen encoder in training): oneDNN's channels-last kernels are faster
            # on the CPU there (max pooling about 10x), while training is faster in the default layout
            x = x.contiguous(memory_format=torch.channels_last)
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        for stage in (self.layer1, self.layer2, self.layer3, self.layer4)[:layer]:
            x = stage(x)
        return x

    def trunk(self, x: torch.Tensor) -> torch.Tensor:
        """(B, in_channels, H, W) -> (B, 256, H/16, W/16): every layer before layer4."""
        return self(x, 3)

    def _records_graph(self, x: torch.Tensor) -> bool:
        return torch.is_grad_enabled() and (x.requires_grad or any(p.requires_grad for p in self.parameters()))


def load_torchvision_weights(encoder: ResNet18, state_dict_or_file) -> list[str]:
    """Initialise ``encoder`` from a torchvision resnet18 state dict (or a file holding one).

    Returns the names that were dropped (running statistics, fc). Any other mismatch raises
    ValueError naming the parameters.
    """
    state = state_dict_or_file
    if isinstance(state, (str, Path)):
        state = torch.load(state, map_location="cpu", weights_only=True)
    dropped = [k for k in state if k.startswith("fc.") or k.endswith(("running_mean", "running_var", "num_batches_tracked"))]
    kept = {k: v for k, v in state.items() if k not in dropped}
    own = encoder.state_dict()
    if kept.get("conv1.weight") is not None and kept["conv1.weight"].shape != own["conv1.weight"].shape:
        raise ValueError(f"conv1.weight has shape {tuple(kept['conv1.weight'].shape)}, the encoder expects "
                         f"{tuple(own['conv1.weight'].shape)} (input channels differ)")
    missing = sorted(set(own) - set(kept))
    unexpected = sorted(set(kept) - set(own))
    if missing or unexpected:
        raise ValueError(f"not a resnet18 state dict: missing {missing[:5]}, unexpected {unexpected[:5]}")
    encoder.load_state_dict(kept)
    return dropped
