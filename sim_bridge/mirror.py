"""A Lab that follows another process's Lab through its physics states (camera and tactile nodes)."""

from __future__ import annotations

import numpy as np

from .lab import Lab, LabConfig


class MirrorLab:
    """Resets to the episode named with each state (task, seed, pad; a step that went backwards means
    a new episode with the same seed), then loads the state, so its renders and GelSight map follow."""

    def __init__(self, config: LabConfig) -> None:
        self.lab = Lab(config)
        self.episode: tuple | None = None
        self.step = -1

    def follow(self, episode: dict, state: np.ndarray) -> dict:
        key = (episode["task"], episode["seed"], episode["pad"])
        if key != self.episode or episode["step"] < self.step:
            self.lab.select_episode(*key[:2], pad=key[2])
            self.episode = key
        self.step = episode["step"]
        self.lab.load_state(state)
        return self.lab.observe()

    def close(self) -> None:
        self.lab.close()
