"""Test-wide setup: headless rendering, chosen before anything imports mujoco."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

# every test run talks DDS on its own domain, so parallel runs (and other users) never cross-talk
os.environ["ROS_DOMAIN_ID"] = str(1 + os.getpid() % 100)
