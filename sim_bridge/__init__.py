"""sim_bridge: the simulated VITaL lab (MuJoCo). No ROS imports here.

Rendering uses EGL unless MUJOCO_GL says otherwise; it is chosen before mujoco is imported so that a
headless machine never needs a display.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

from .lab import Lab, LabConfig, RecordingEnd, perturb_goal  # noqa: E402
from .tasks import TASKS, make_task  # noqa: E402

__all__ = ["Lab", "LabConfig", "RecordingEnd", "TASKS", "make_task", "perturb_goal"]
