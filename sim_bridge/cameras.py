"""The six RGB cameras: names, pinhole intrinsics for CameraInfo, and an offscreen renderer.

Images are rendered by MuJoCo's OpenGL renderer into one offscreen buffer, created on first use so
that importing this module never touches GL.
"""

from __future__ import annotations

import atexit
import weakref

import cv2
import mujoco
import numpy as np

CAMERA_NAMES = ("wrist", "front", "left", "right", "back", "top")

# MuJoCo cameras look along -z with y up; ROS optical frames look along +z with y down.
MUJOCO_TO_OPTICAL = np.diag([1.0, -1.0, -1.0])


def intrinsics(model: mujoco.MjModel, camera: str, height: int, width: int) -> np.ndarray:
    """3 x 3 pinhole matrix K (pixels) of ``camera`` rendered at height x width: square pixels,
    principal point at the image centre, focal length from the camera's vertical field of view."""
    fovy = np.deg2rad(model.cam_fovy[model.camera(camera).id])
    f = 0.5 * height / np.tan(fovy / 2)
    return np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])


def optical_pose(data: mujoco.MjData, camera: str) -> tuple[np.ndarray, np.ndarray]:
    """World position (3) and rotation (3 x 3, columns = optical x, y, z axes) of ``camera``."""
    cam = data.camera(camera)
    return cam.xpos.copy(), cam.xmat.reshape(3, 3) @ MUJOCO_TO_OPTICAL


_RENDERERS: weakref.WeakSet = weakref.WeakSet()


def make_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """An offscreen renderer, grown into the model's offscreen buffer size if needed, and closed at
    exit before the GL platform is torn down (which otherwise prints EGL errors)."""
    vis = model.vis.global_
    vis.offwidth, vis.offheight = max(vis.offwidth, width), max(vis.offheight, height)
    try:
        renderer = mujoco.Renderer(model, height, width)
    except mujoco.FatalError as error:
        raise RuntimeError(
            f"cannot create an offscreen OpenGL context ({error}); set MUJOCO_GL=egl "
            "(or osmesa) before mujoco is first imported, and install libegl1 libgl1-mesa-dri"
        ) from error
    if not _RENDERERS:
        # registered after mujoco's own EGL clean-up (which it registers on first use), so it runs first
        atexit.register(_close_renderers)
    _RENDERERS.add(renderer)
    return renderer


def _close_renderers() -> None:
    for renderer in list(_RENDERERS):
        renderer.close()
    _RENDERERS.clear()


def tile(images: dict[str, np.ndarray], columns: int = 3, label: str = "") -> np.ndarray:
    """Images of one size (camera images, in camera order) tiled row by row in the dict's order,
    each captioned with its name, a short last row filled with black; ``label`` along the bottom."""
    frames = []
    for name, image in images.items():
        frame = np.array(image, np.uint8)  # a copy: the caption is drawn on it
        cv2.putText(frame, name, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        frames.append(frame)
    frames += [np.zeros_like(frames[0])] * (-len(frames) % columns)
    sheet = np.vstack([np.hstack(frames[i:i + columns]) for i in range(0, len(frames), columns)])
    if label:
        cv2.putText(sheet, label, (6, sheet.shape[0] - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                    (255, 255, 0), 1, cv2.LINE_AA)
    return sheet


class CameraRig:
    """Renders the named cameras of a model at one resolution."""

    def __init__(self, model: mujoco.MjModel, height: int, width: int,
                 cameras: tuple[str, ...] = CAMERA_NAMES) -> None:
        unknown = [c for c in cameras if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, c) < 0]
        if unknown:
            raise ValueError(f"unknown camera(s) {unknown}; valid cameras: {', '.join(CAMERA_NAMES)}")
        self.model, self.height, self.width, self.cameras = model, height, width, tuple(cameras)
        self._renderer: mujoco.Renderer | None = None

    def _ensure_renderer(self) -> mujoco.Renderer:
        if self._renderer is None:
            self._renderer = make_renderer(self.model, self.height, self.width)
        return self._renderer

    def render(self, data: mujoco.MjData, camera: str) -> np.ndarray:
        """height x width x 3 uint8 RGB image (a new array)."""
        renderer = self._ensure_renderer()
        renderer.update_scene(data, camera=camera)
        return renderer.render()

    def render_all(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        return {name: self.render(data, name) for name in self.cameras}

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
