"""Every topic, frame id and QoS profile of the lab's ROS 2 graph, as plain data (no rclpy here).

Names follow the drivers the simulated parts stand in for: realsense2_camera for the cameras
(``/camera/<name>/color/image_raw``), franka_ros2 for the arm (``/joint_states``, an
``equilibrium_pose`` goal for the Cartesian impedance controller) and gelsight-style names for the
tactile sensor. Nodes, the recorder, ``vital collect`` and the dataset code all import this module.
"""

from __future__ import annotations

from dataclasses import dataclass

from sim_bridge import frames
from sim_bridge.cameras import CAMERA_NAMES


@dataclass(frozen=True)
class Qos:
    """A QoS profile as rosbag2 writes it into metadata.yaml; vital_nodes turns it into rclpy's."""

    reliability: str = "reliable"   # reliable | best_effort
    durability: str = "volatile"    # volatile | transient_local
    history: str = "keep_last"
    depth: int = 10


# Reliable, so the recorder loses no frame; 2 s deep, because a reliable keep-last writer overwrites
# what a reader has not acknowledged yet once its history is full (a busy recorder, a burst)
SENSOR_QOS = Qos(reliability="reliable", depth=20)
# Goals are small and a lockstep sim (or a replay into one) must execute every one in order: a
# reliable writer's keep-last history overwrites samples a slow reader has not acknowledged yet, so
# 10 s of goals at 10 Hz keep a loaded machine from skipping any.
COMMAND_QOS = Qos(depth=100)
LATCHED_QOS = Qos(durability="transient_local", depth=1)  # late joiners get the last value
CLOCK_QOS = Qos(reliability="best_effort", depth=1)
TF_QOS = Qos(depth=100)  # tf2's TransformBroadcaster
# Mirror labs (camera and GelSight nodes) must see every physics state, and fall a few behind while
# they build a task's scene at their first state (0.25 s, more under load): 5 s of states in hand
# let them catch up instead of losing the frames that depth 5 overwrote.
MIRROR_QOS = Qos(reliability="reliable", depth=50)

# frame ids: the TF tree's, named once in sim_bridge.frames
WORLD_FRAME, BASE_FRAME, TCP_FRAME, GELSIGHT_FRAME = frames.WORLD_FRAME, frames.BASE_FRAME, frames.TCP_FRAME, \
    frames.GELSIGHT_FRAME
camera_frame = frames.camera_frame

# TF and the robot model, as robot_state_publisher and tf2 name and serve them
TF = "/tf"
TF_STATIC = "/tf_static"
ROBOT_DESCRIPTION = "/robot_description"


# arm and gripper (franka_ros2-like)
JOINT_STATES = "/joint_states"
EE_POSE = "/franka_robot_state_broadcaster/current_pose"
GRIPPER_STATES = "/franka_gripper/joint_states"
GOAL_POSE = "/cartesian_impedance_controller/equilibrium_pose"
GOAL_WIDTH = "/franka_gripper/goal_width"

# simulator plumbing (not present on a real robot)
PHYSICS_STATE = "/sim/physics_state"   # Lab.physics_state() for mirror labs (see vital.io.lab_messages)
GROUND_TRUTH = "/sim/ground_truth"     # JSON of Lab.privileged_state() + episode facts (not recorded)
OBJECT_POSES = "/sim/object_poses"     # PoseArray of the task's objects (recorded; order: OBJECT_NAMES)
RESET_SERVICE = "/sim/reset"
CLOCK = "/clock"

#: Names nodes use as they are; every other name here is used relative to the node's namespace
#: (vital_nodes.ros.relative), so that "/joint_states" is /lab2/joint_states in namespace /lab2.
ABSOLUTE_NAMES: tuple[str, ...] = (CLOCK,)

#: Topics only the simulator publishes: a real robot's graph, and therefore its bags, has none of
#: them. Of these only OBJECT_POSES is recorded (privileged state for a state-based baseline);
#: code that reads it must expect bags without it (vital.data.dataset skips those when asked for it).
SIM_ONLY_TOPICS: tuple[str, ...] = (PHYSICS_STATE, GROUND_TRUTH, OBJECT_POSES)

#: The poses on OBJECT_POSES, in this fixed order per task: one geometry_msgs/Pose per name, taken
#: from ``Task.objects()`` (``Lab.privileged_state()["objects"]``) in the world frame. A pose there
#: (x, y, z, qw, qx, qy, qz) travels as it is; a point (x, y, z: the plug's tip, the target port's
#: mouth, the holder's top) travels with the identity orientation. Box half-sizes are left out
#: (constant per task). The names also go to a sim bag's ``custom_data`` as ``objects``
#: ("plug,plug_tip,target_port,holder").
OBJECT_NAMES: dict[str, tuple[str, ...]] = {
    "usb_plug": ("plug", "plug_tip", "target_port", "holder"),
    "rect_stack": ("top", "bottom"),
    "cube_stack": ("top", "bottom"),
}

# operator and recorder
TELEOP_EVENTS = "/teleop/episode_event"  # "start" | "success" | "failure" | "discard"
RECORDER_START = "/recorder/start"
RECORDER_STOP = "/recorder/stop"
RECORDER_DISCARD = "/recorder/discard"
RECORDER_STATUS = "/recorder/status"

# GelSight Mini
TACTILE_STRAIN = "/gelsight/strain/image_raw"    # 32FC3: depth px, strain x px, strain y px
TACTILE_PREVIEW = "/gelsight/preview/image_raw"  # rgb8 LAB preview


def camera_image(camera: str) -> str:
    return f"/camera/{camera}/color/image_raw"


def camera_compressed(camera: str) -> str:
    return f"/camera/{camera}/color/image_raw/compressed"


def camera_info(camera: str) -> str:
    return f"/camera/{camera}/color/camera_info"


JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_NAMES = ("panda_finger_joint1", "panda_finger_joint2")

# message type of every topic
TYPES: dict[str, str] = {
    JOINT_STATES: "sensor_msgs/msg/JointState",
    EE_POSE: "geometry_msgs/msg/PoseStamped",
    GRIPPER_STATES: "sensor_msgs/msg/JointState",
    GOAL_POSE: "geometry_msgs/msg/PoseStamped",
    GOAL_WIDTH: "sensor_msgs/msg/JointState",  # both fingers at half the width: stamped, unlike Float64
    PHYSICS_STATE: "std_msgs/msg/Float64MultiArray",
    GROUND_TRUTH: "std_msgs/msg/String",
    OBJECT_POSES: "geometry_msgs/msg/PoseArray",
    CLOCK: "rosgraph_msgs/msg/Clock",
    TF: "tf2_msgs/msg/TFMessage",
    TF_STATIC: "tf2_msgs/msg/TFMessage",
    ROBOT_DESCRIPTION: "std_msgs/msg/String",
    TELEOP_EVENTS: "std_msgs/msg/String",
    RECORDER_STATUS: "std_msgs/msg/String",
    TACTILE_STRAIN: "sensor_msgs/msg/Image",
    TACTILE_PREVIEW: "sensor_msgs/msg/Image",
    **{camera_image(c): "sensor_msgs/msg/Image" for c in CAMERA_NAMES},
    **{camera_compressed(c): "sensor_msgs/msg/CompressedImage" for c in CAMERA_NAMES},
    **{camera_info(c): "sensor_msgs/msg/CameraInfo" for c in CAMERA_NAMES},
}

QOS: dict[str, Qos] = {
    **{topic: SENSOR_QOS for topic in TYPES},
    GOAL_POSE: COMMAND_QOS,
    GOAL_WIDTH: COMMAND_QOS,
    TELEOP_EVENTS: COMMAND_QOS,
    GROUND_TRUTH: SENSOR_QOS,
    RECORDER_STATUS: LATCHED_QOS,
    CLOCK: CLOCK_QOS,
    PHYSICS_STATE: MIRROR_QOS,
    TF: TF_QOS,
    TF_STATIC: LATCHED_QOS,         # tf2's static broadcaster: one latched message of every static frame
    ROBOT_DESCRIPTION: LATCHED_QOS,  # robot_state_publisher's
}

# What an episode bag holds: state, goal, JPEG cameras + camera_info, the lossless tactile map.
# Raw camera images stay off the bags (JPEG is ~20x smaller); the tactile preview is derivable.
# With them the TF tree, the robot model and the GelSight preview (optional; `vital collect
# --no-tactile-preview`), so that Foxglove shows an episode from its bag alone.
ROBOT_RECORDED_TOPICS: tuple[str, ...] = (
    JOINT_STATES, EE_POSE, GRIPPER_STATES, GOAL_POSE, GOAL_WIDTH, TF, TF_STATIC, ROBOT_DESCRIPTION,
    *(camera_compressed(c) for c in CAMERA_NAMES),
    *(camera_info(c) for c in CAMERA_NAMES),
    TACTILE_STRAIN, TACTILE_PREVIEW,
)
# ... and in simulation also the object poses (sim-only). This is the recorder's default set and what
# `vital collect` writes every step; on a real robot nothing publishes OBJECT_POSES, so its bags
# simply have no such topic.
RECORDED_TOPICS: tuple[str, ...] = (*ROBOT_RECORDED_TOPICS, OBJECT_POSES)


#: Topics whose last message is kept for late joiners: the recorder writes it into each episode's bag.
LATCHED_TOPICS: tuple[str, ...] = tuple(topic for topic, qos in QOS.items() if qos.durability == "transient_local")


def topic_type(topic: str) -> str:
    """The message type of ``topic``, or ValueError naming it."""
    try:
        return TYPES[topic]
    except KeyError:
        raise ValueError(f"unknown topic {topic!r}: not named in vital.io.topics") from None
