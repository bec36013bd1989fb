"""Block stacking: rectangle on rectangle, and cube on cube, from random start positions.

``rect_stack``: a 1.5 x 3 x 6 cm block stood upright onto a 1.5 x 3 x 9 cm block that stands on its
long edge, so both are thin and the lower one topples if bumped (unrecoverable).
``cube_stack``: a 3 cm cube onto another.

The gripper keeps a fixed yaw (actions are positions only), so blocks start square to it with a few
degrees of yaw noise; their positions are drawn from two disjoint regions.
Success: the top block rests on the lower one's top face, its centre over the lower one's footprint,
standing within 10 degrees (a cube on any of its faces, the rectangle on either end), released and
still.
"""

from __future__ import annotations

import mujoco
import numpy as np

from ..scene import box
from .base import Outcome, Task, free_joint_qpos, free_joint_qvel, pose, tilt, upright_tilt, yaw_quat

WOOD = dict(friction="0.9 0.01 0.001", density=600)


class StackTask(Task):
    """Pick ``top`` and stand it on ``bottom``. Subclasses give sizes (half extents), colours, regions."""

    top_half: np.ndarray
    bottom_half: np.ndarray
    top_rgba: tuple
    bottom_rgba: tuple
    top_region = (np.array([0.40, 0.06]), np.array([0.54, 0.16]))      # xy low, high
    bottom_region = (np.array([0.48, -0.16]), np.array([0.60, -0.06]))
    max_yaw = np.deg2rad(5)
    #: body axes of the top block any of which vertical, either way up, counts as upright: the
    #: standing rectangle may land on either end, a cube on any face
    upright_axes: tuple[int, ...] = (2,)
    #: the lower block tilted past this has toppled
    topple_tilt = np.deg2rad(30)
    record_after_success = 10  # 1 s: the hand opens and lifts clear (the operator's retreat)

    def props_xml(self) -> str:
        return f"""
  <worldbody>
    <body name="top" pos="0.45 0.1 {self.top_half[2]:.6g}">
      <freejoint/>
      {box("top", (0, 0, 0), self.top_half, self.top_rgba, **WOOD)}
    </body>
    <body name="bottom" pos="0.55 -0.1 {self.bottom_half[2]:.6g}">
      <freejoint/>
      {box("bottom", (0, 0, 0), self.bottom_half, self.bottom_rgba, **WOOD)}
    </body>
  </worldbody>"""

    def bind(self, model: mujoco.MjModel) -> None:
        super().bind(model)
        self.top, self.bottom = model.body("top").id, model.body("bottom").id
        self.qpos = {n: free_joint_qpos(model, n) for n in ("top", "bottom")}
        self.qvel = {n: free_joint_qvel(model, n) for n in ("top", "bottom")}

    def randomise(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        for name, half, (lo, hi) in (("top", self.top_half, self.top_region),
                                     ("bottom", self.bottom_half, self.bottom_region)):
            xy = rng.uniform(lo, hi)
            data.qpos[self.qpos[name]] = [*xy, half[2], *yaw_quat(rng.uniform(-self.max_yaw, self.max_yaw))]
            data.qvel[self.qvel[name]] = 0.0

    def judge(self, data: mujoco.MjData) -> Outcome:
        top, bottom = data.xpos[self.top], data.xpos[self.bottom]
        if min(top[2], bottom[2]) < -0.01:
            return Outcome(unrecoverable=True, reason="block fell off the table")
        if tilt(data.xmat[self.bottom]) > self.topple_tilt:
            return Outcome(unrecoverable=True, reason="lower block toppled")
        # top block's centre in the lower block's frame: resting on its top face, over its footprint
        local = data.xmat[self.bottom].reshape(3, 3).T @ (top - bottom)
        on_top = abs(local[2] - (self.bottom_half[2] + self.top_half[2])) < 0.004
        over = abs(local[0]) <= self.bottom_half[0] and abs(local[1]) <= self.bottom_half[1]
        upright = upright_tilt(data.xmat[self.top], self.upright_axes) < np.deg2rad(10)
        released = not self.touched_by_fingers(data, self.top)
        still = np.linalg.norm(data.qvel[self.qvel["top"]][:3]) < 0.02
        if on_top and over and upright and released and still:
            return Outcome(success=True, reason="stacked")
        return Outcome()

    def milestones(self, data: mujoco.MjData) -> dict[str, bool]:
        """lifted: the top block held 1 cm above the table; over_base: held with its centre over the
        lower block's footprint; stacked: success."""
        top, bottom = data.xpos[self.top], data.xpos[self.bottom]
        held = self.grasped(data, self.top)
        local = data.xmat[self.bottom].reshape(3, 3).T @ (top - bottom)
        return {"lifted": bool(held and top[2] > self.top_half[2] + 0.01),
                "over_base": bool(held and abs(local[0]) <= self.bottom_half[0] and abs(local[1]) <= self.bottom_half[1]),
                "stacked": bool(self.judge(data).success)}

    def objects(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        return {"top": pose(data, self.top), "bottom": pose(data, self.bottom),
                "top_half": self.top_half.copy(), "bottom_half": self.bottom_half.copy()}


class RectStack(StackTask):
    name = "rect_stack"
    top_half = np.array([0.015, 0.0075, 0.03])      # 3 (x) x 1.5 (y) x 6 (z) cm, standing
    bottom_half = np.array([0.045, 0.0075, 0.015])  # 9 x 1.5 x 3 cm, on its long edge
    top_rgba = (0.15, 0.3, 0.8, 1)                  # blue onto red, as in the paper
    bottom_rgba = (0.8, 0.15, 0.12, 1)


class CubeStack(StackTask):
    name = "cube_stack"
    top_half = np.array([0.015, 0.015, 0.015])
    bottom_half = np.array([0.015, 0.015, 0.015])
    top_rgba = (0.8, 0.15, 0.12, 1)                 # red onto green, as in the paper
    bottom_rgba = (0.15, 0.65, 0.2, 1)
    topple_tilt = np.inf                            # a cube on its side is still a cube
    upright_axes = (0, 1, 2)                        # and stacked on any face
