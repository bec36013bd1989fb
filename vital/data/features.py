"""Names and shapes of what the learning code reads and predicts. Recorder, dataset, policies and the
policy node all import this module.

Per 10 Hz step of an episode:
    images   (cameras, H, W, 3) uint8 RGB, cameras in CAMERA_NAMES order
    tactile  (Ht, Wt, 3) float  GelSight map: depth, strain_x, strain_y in pixels
    state    (4,) float         EE x, y, z (m) and gripper width (m)
    goal     (4,) float         the action: goal EE x, y, z (m) and gripper width (m)
"""

from sim_bridge.cameras import CAMERA_NAMES

STATE_NAMES = ("ee_x", "ee_y", "ee_z", "gripper_width")
ACTION_NAMES = ("goal_x", "goal_y", "goal_z", "goal_width")
TACTILE_CHANNELS = ("depth", "strain_x", "strain_y")
STATE_DIM = len(STATE_NAMES)
ACTION_DIM = len(ACTION_NAMES)
POSITION_DIM = 3  # the EE position the tactile projection head also takes

__all__ = ["ACTION_DIM", "ACTION_NAMES", "CAMERA_NAMES", "POSITION_DIM", "STATE_DIM", "STATE_NAMES",
           "TACTILE_CHANNELS"]
