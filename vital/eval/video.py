"""An MP4 of a policy's trial: the cameras tiled with captions beside the GelSight and the outcome."""

from __future__ import annotations

import cv2
import imageio.v2 as imageio
import numpy as np

from sim_bridge.cameras import CameraRig, tile
from sim_bridge.gelsight import lab_preview


class TrialVideo:
    """An MP4 of one trial at the control rate (10 fps, libx264), a frame per step: the six cameras
    tiled 2 x 3 and a fourth column with the GelSight LAB preview (resized to one tile) above a
    caption (task, seed, step; on the last frame the outcome and its reason).

    The frames come from a camera rig of their own, rendered from the lab's state after each step,
    so the lab, and what the policy sees, are the same as without a video."""

    def __init__(self, path: str, lab, task: str, seed: int) -> None:
        self.lab, self.task, self.seed = lab, task, seed
        self.cameras = CameraRig(lab.model, lab.config.height, lab.config.width)
        self.writer = imageio.get_writer(path, fps=lab.config.control_hz, codec="libx264", quality=6,
                                         macro_block_size=8)

    def add(self, obs: dict, info: dict) -> None:
        height, width = self.lab.config.height, self.lab.config.width
        preview = cv2.resize(lab_preview(obs["tactile"]), (width, height), interpolation=cv2.INTER_AREA)
        caption = np.zeros_like(preview)
        lines = [self.task, f"seed {self.seed}", f"step {info['step']}"]
        if info["done"]:
            lines += ["success" if info["success"] else "unrecoverable" if info["unrecoverable"] else "failure",
                      info["reason"]]
        for i, line in enumerate(lines):
            cv2.putText(caption, line, (10, 40 + 30 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 0), 1, cv2.LINE_AA)
        self.writer.append_data(np.hstack([tile(self.cameras.render_all(self.lab.data)),
                                           tile({"gelsight": preview, "": caption}, columns=1)]))

    def __enter__(self) -> TrialVideo:
        return self

    def __exit__(self, *exc) -> None:
        self.writer.close()
        self.cameras.close()
