"""The lab's observations and goals as (topic, CDR bytes) pairs, one function per publisher.

The nodes (sim, cameras, GelSight, teleop) and ``vital collect`` call the same functions, so a bag
recorded over DDS and one written in-process hold byte-for-byte the same kind of messages.
"""

from __future__ import annotations

import json

import numpy as np

from . import messages as msg
from . import topics as t


def state_messages(ns: int, obs: dict) -> list[tuple[str, bytes]]:
    """Joint states (positions, velocities, motor torques), the TCP's pose and the finger states."""
    qw, qx, qy, qz = obs["ee_quat"]
    return [
        (t.JOINT_STATES, msg.joint_state(ns, t.JOINT_NAMES, obs["joint_pos"], obs["joint_vel"], obs["joint_effort"],
                                         frame_id=t.BASE_FRAME)),
        (t.EE_POSE, msg.pose_stamped(ns, t.WORLD_FRAME, obs["ee_pos"], (qx, qy, qz, qw))),
        (t.GRIPPER_STATES, msg.joint_state(ns, t.FINGER_NAMES, obs["finger_pos"], obs["finger_vel"],
                                           frame_id=t.BASE_FRAME)),
    ]


def tf_message(ns: int, moving) -> tuple[str, bytes]:
    """/tf of the links the joints move (``Lab.moving_frames()``), every step."""
    return t.TF, msg.tf_message(ns, moving)


def static_messages(ns: int, static, robot_description: str) -> list[tuple[str, bytes]]:
    """The latched /tf_static (``Lab.static_frames()``: one message of every static frame) and
    /robot_description (``Lab.robot_description()``), as robot_state_publisher serves them."""
    return [(t.TF_STATIC, msg.tf_message(ns, static)), (t.ROBOT_DESCRIPTION, msg.string(robot_description))]


def fingers_at_width(ns: int, width: float) -> bytes:
    """A JointState of both fingers at half the gripper width each (a finger goal, or the finger
    state of a recording that kept only the width)."""
    half = float(width) / 2  # exact: half + half == width
    return msg.joint_state(ns, t.FINGER_NAMES, [half, half], frame_id=t.BASE_FRAME)


def goal_messages(ns: int, goal) -> list[tuple[str, bytes]]:
    """The goal state (x, y, z, gripper width) as an equilibrium pose (the gripper pointing down) and
    a finger goal (``fingers_at_width``), stamped like the pose so that readers pair the two by stamp."""
    return [(t.GOAL_POSE, msg.pose_stamped(ns, t.WORLD_FRAME, goal[:3])), (t.GOAL_WIDTH, fingers_at_width(ns, goal[3]))]


def width_from_goal(message) -> float:
    """The gripper width of a finger goal (a JointState of the two fingers), or BadMessage saying
    why it is not one."""
    if tuple(message.name) != t.FINGER_NAMES or len(message.position) != len(t.FINGER_NAMES):
        raise msg.BadMessage(f"a gripper goal names {', '.join(t.FINGER_NAMES)} with one position each",
                             f"got names {list(message.name)[:4]} and {len(message.position)} positions")
    return float(np.sum(msg.finite(message.position, "gripper goal")))


def goal_position(message) -> np.ndarray:
    """The position of an equilibrium-pose goal (PoseStamped), or BadMessage "not finite"."""
    return msg.finite(msg.pose_position(message), "goal position")


def ee_position(message) -> np.ndarray:
    """The EE position of the robot state broadcaster's PoseStamped, or BadMessage "not finite"."""
    return msg.finite(msg.pose_position(message), "EE position")


def gripper_width(message) -> float:
    """The gripper width of the fingers' JointState (the sum of both), or BadMessage."""
    if len(message.position) != len(t.FINGER_NAMES):
        raise msg.BadMessage("finger states have one position per finger", f"got {len(message.position)}")
    return float(np.sum(msg.finite(message.position, "finger positions")))


#: the arm's state in an observation, read (and checked) per topic
ARM_STATE_READERS = {t.EE_POSE: ee_position, t.GRIPPER_STATES: gripper_width}


def goal_from_messages(pose, width: float) -> np.ndarray:
    return np.array([*msg.pose_position(pose), width])


def observation_from_messages(messages: dict, cameras: tuple[str, ...] = (), tactile: bool = False,
                              objects: bool = False) -> dict:
    """A policy's observation, as ``Lab.observe`` gives it, from deserialised messages keyed by topic:
    "ee_pos" and "gripper_width" from the EE pose and finger states, "images" of ``cameras`` from
    their JPEG streams, with ``tactile`` "tactile" from the strain map and with ``objects``
    "objects" (N x 7) from the sim-only object poses."""
    obs = {"ee_pos": _checked(ee_position, messages, t.EE_POSE),
           "gripper_width": _checked(gripper_width, messages, t.GRIPPER_STATES)}
    if cameras:
        obs["images"] = {c: _checked(msg.compressed_to_array, messages, t.camera_compressed(c)) for c in cameras}
    if tactile:
        obs["tactile"] = _checked(_strain_map, messages, t.TACTILE_STRAIN)
    if objects:
        obs["objects"] = _checked(lambda m: msg.finite(msg.pose_array_to_array(m), "poses"), messages, t.OBJECT_POSES)
    return obs


def _strain_map(message) -> np.ndarray:
    strain = msg.image_to_array(message)
    if strain.dtype != np.float32 or strain.shape[2] != 3 or min(strain.shape[:2]) < 2:
        raise msg.BadMessage("not a strain map", f"a 32FC3 image is one; got {message.encoding[:20]!r} "
                             f"{strain.shape[0]} x {strain.shape[1]}")
    return msg.finite(strain, "strain map")


def _checked(decode, messages: dict, topic: str):
    """``decode(messages[topic])``; a BadMessage (an undecodable JPEG, say) names the topic."""
    try:
        return decode(messages[topic])
    except msg.BadMessage as error:
        error.topic = topic
        raise


#: what a /sim/ground_truth message holds (sim_node._publish), and in its "state" (Lab.privileged_state)
GROUND_TRUTH_KEYS = ("task", "seed", "pad", "step", "stamp_ns", "success", "unrecoverable", "done", "reason", "state")
GROUND_TRUTH_STATE_KEYS = ("ee_pos", "gripper_width", "goal", "objects", "step")


def ground_truth_from_message(data: bytes) -> dict:
    """The sim's ground truth from a /sim/ground_truth message's CDR bytes, or BadMessage saying what
    is wrong with it (not CDR of a String, not JSON, keys missing, episode facts of the wrong type)."""
    text = msg.deserialize(data, t.TYPES[t.GROUND_TRUTH]).data
    try:
        truth = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as error:
        raise msg.BadMessage("not JSON", f"{error}: {text[:60]!r}") from None
    if not isinstance(truth, dict) or not isinstance(truth.get("state"), dict):
        raise msg.BadMessage("not a ground truth object with a state", f"{text[:60]!r}")
    missing = [k for k in GROUND_TRUTH_KEYS if k not in truth] + \
        [f"state.{k}" for k in GROUND_TRUTH_STATE_KEYS if k not in truth["state"]]
    if missing:
        raise msg.BadMessage("ground truth lacks keys", ", ".join(missing))
    wrong = [k for k, kind in (("task", str), ("pad", str), ("seed", int), ("step", int), ("stamp_ns", int))
             if not isinstance(truth[k], kind) or isinstance(truth[k], bool)]
    state = truth["state"]
    for key, size in (("ee_pos", 3), ("goal", 4)):  # what the scripted operators read
        if not _numbers(state[key], size):
            wrong.append(f"state.{key}")
    if not _is_number(state["gripper_width"]):
        wrong.append("state.gripper_width")
    objects = state["objects"]
    needed = set(t.OBJECT_NAMES.get(truth["task"], ("(a known task)",)) if isinstance(truth["task"], str) else ())
    if not (isinstance(objects, dict) and needed <= set(objects)
            and all(isinstance(k, str) and (_numbers(v, 3) or _numbers(v, 7)) for k, v in objects.items())):
        wrong.append("state.objects")
    if wrong:
        raise msg.BadMessage("ground truth with fields of the wrong type", ", ".join(wrong))
    return truth


def _numbers(value, size: int) -> bool:
    return isinstance(value, list) and len(value) == size and all(_is_number(x) for x in value)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and bool(np.isfinite(value))


def object_array(task: str, objects: dict) -> np.ndarray:
    """``Task.objects()`` as an N x 7 array (x, y, z, qw, qx, qy, qz) in the order of
    ``topics.OBJECT_NAMES[task]``; a point (3 values) gets the identity orientation."""
    try:
        names = t.OBJECT_NAMES[task]
    except KeyError:
        raise ValueError(f"no object layout for task {task!r} in vital.io.topics.OBJECT_NAMES; "
                         f"known: {', '.join(t.OBJECT_NAMES)}") from None
    rows = []
    for name in names:
        value = np.asarray(objects[name], dtype=np.float64)
        if value.shape == (3,):
            value = np.concatenate([value, [1.0, 0.0, 0.0, 0.0]])
        elif value.shape != (7,):
            raise ValueError(f"{task} object {name!r}: expected a pose (7) or a point (3), got shape {value.shape}")
        rows.append(value)
    return np.stack(rows)


def object_poses_message(ns: int, task: str, objects: dict) -> tuple[str, bytes]:
    """The sim-only /sim/object_poses PoseArray (world frame) of ``Lab.privileged_state()["objects"]``."""
    return t.OBJECT_POSES, msg.pose_array(ns, t.WORLD_FRAME, object_array(task, objects))


def object_facts(task: str) -> dict:
    """What a sim bag's ``custom_data`` says about its object poses: their names, in order."""
    return {"objects": ",".join(t.OBJECT_NAMES[task])}


def camera_messages(ns: int, camera: str, rgb: np.ndarray, k: np.ndarray, raw: bool = True) -> list[tuple[str, bytes]]:
    """camera_info, JPEG ``image_raw/compressed`` and (``raw``) the rgb8 ``image_raw`` of one camera."""
    frame = t.camera_frame(camera)
    out = [(t.camera_info(camera), msg.camera_info(ns, frame, k, *rgb.shape[:2])),
           (t.camera_compressed(camera), msg.compressed_image(ns, frame, rgb))]
    if raw:
        out.append((t.camera_image(camera), msg.image(ns, frame, rgb, "rgb8")))
    return out


def tactile_messages(ns: int, tactile: np.ndarray, preview: np.ndarray | None = None) -> list[tuple[str, bytes]]:
    """The 32FC3 strain map and, when given, its rgb8 LAB preview."""
    out = [(t.TACTILE_STRAIN, msg.image(ns, t.GELSIGHT_FRAME, tactile.astype(np.float32, copy=False), "32FC3"))]
    if preview is not None:
        out.append((t.TACTILE_PREVIEW, msg.image(ns, t.GELSIGHT_FRAME, preview, "rgb8")))
    return out


def physics_state_message(ns: int, state: np.ndarray, episode: dict) -> tuple[str, bytes]:
    """``Lab.physics_state()`` for mirror labs. Float64MultiArray has no header, so its one layout
    dimension is labelled with JSON of the stamp and the episode (task, seed, pad, step) that the
    mirror must be reset to before it can load the state."""
    label = json.dumps({"stamp_ns": ns, **episode})
    dim = msg.TYPESTORE.types["std_msgs/msg/MultiArrayDimension"](label=label, size=len(state), stride=len(state))
    layout = msg.TYPESTORE.types["std_msgs/msg/MultiArrayLayout"](dim=[dim], data_offset=0)
    return t.PHYSICS_STATE, msg.serialize(msg.TYPESTORE.types["std_msgs/msg/Float64MultiArray"](
        layout=layout, data=np.asarray(state, dtype=np.float64)))


def parse_physics_state(data: bytes) -> tuple[int, dict, np.ndarray]:
    """(stamp ns, episode dict, state vector) of a physics state message, or BadMessage."""
    message = msg.deserialize(data, t.TYPES[t.PHYSICS_STATE])
    try:
        label = json.loads(message.layout.dim[0].label)
        stamp_ns = label.pop("stamp_ns")
    except (IndexError, ValueError, RecursionError, AttributeError, TypeError, KeyError):
        raise msg.BadMessage("a physics state is labelled with JSON of its stamp and episode",
                             f"{len(message.layout.dim)} dims") from None
    if not (isinstance(stamp_ns, int) and isinstance(label.get("task"), str) and isinstance(label.get("seed"), int)
            and isinstance(label.get("pad"), str) and isinstance(label.get("step"), int)):
        raise msg.BadMessage("a physics state's episode is task, seed, pad and step", f"{str(label)[:80]}")
    return stamp_ns, label, msg.finite(message.data, "physics state").copy()  # writable: mj_setState needs it


def follow_physics_state(mirror, data: bytes) -> tuple[int, dict]:
    """A mirror lab (sim_bridge.MirrorLab) moved to the physics state in ``data``: (stamp ns, its
    observation); BadMessage for a state that is not one, or that names an episode or a size the
    mirror cannot load."""
    ns, episode, state = parse_physics_state(data)
    try:
        return ns, mirror.follow(episode, state)
    except (ValueError, KeyError) as error:
        raise msg.BadMessage("a physics state this lab cannot load", f"{type(error).__name__}: {error}"[:160]) from None