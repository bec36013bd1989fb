"""An exponential moving average of a policy's weights, evaluated and saved instead of the raw ones.

Only the trainable weights are averaged: frozen ones (every encoder of a cached-feature run, 78 M
of DP's 95 M weights at the cpu size) never change, so their average is themselves. torch's
AveragedModel lerps every parameter each step, which made a cached-feature DP step several times
slower than the UNet's own cost.
"""

from __future__ import annotations

import copy

import torch
from torch import nn


class WeightEMA:
    """``ema.module`` holds, for every trainable weight w of the policy, the average
    a <- decay * a + (1 - decay) * w after each `update`; frozen weights and buffers are copied."""

    def __init__(self, policy: nn.Module, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"ema_decay must be in (0, 1), got {decay}")
        self.decay = decay
        self.module = copy.deepcopy(policy).requires_grad_(False)
        pairs = [(a, w) for a, w in zip(self.module.parameters(), policy.parameters()) if w.requires_grad]
        self._averaged, self._trained = [a for a, _ in pairs], [w for _, w in pairs]
        self._buffers = list(zip(self.module.buffers(), policy.buffers()))

    @torch.no_grad()
    def update(self) -> None:
        if self._averaged:
            torch._foreach_lerp_(self._averaged, self._trained, 1.0 - self.decay)
        for mine, theirs in self._buffers:
            mine.copy_(theirs)

    def state_dict(self) -> dict:
        return self.module.state_dict()

    def load_state_dict(self, state: dict) -> None:
        # resume states written by torch's AveragedModel hold "module."-prefixed weights and a count
        if "n_averaged" in state:
            state = {k.removeprefix("module."): v for k, v in state.items() if k != "n_averaged"}
        self.module.load_state_dict(state)
