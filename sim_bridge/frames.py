"""The lab's coordinate frames as ROS names them: the TF tree and a URDF of the Panda, from the model.

    world
    ├── panda_link0 ── panda_link1 ── ... ── panda_link7 ── panda_hand
    │                                                       ├── panda_hand_tcp
    │                                                       ├── camera_wrist_color_optical_frame
    │                                                       ├── panda_leftfinger ── gelsight_optical_frame
    │                                                       └── panda_rightfinger
    └── camera_<front|left|right|back|top>_color_optical_frame

Every transform is read off MuJoCo's own poses (``data.xpos`` / ``xquat``, sites, cameras), so the tree
is the simulation's kinematics exactly; a camera's optical frame is its MuJoCo frame turned to
ROS's optical convention (z forward, y down). Static transforms hold between bodies joined without a
joint; the moving ones (the seven arm joints and the two fingers) change every step. ``urdf``
writes the same kinematics, with the model's primitive geoms as visuals, as a robot_description.
No ROS imports: transforms are plain tuples; vital.io turns them into messages.
"""

from __future__ import annotations

from typing import NamedTuple
from xml.sax.saxutils import quoteattr

import mujoco
import numpy as np

from .cameras import CAMERA_NAMES, MUJOCO_TO_OPTICAL

WORLD_FRAME = "world"
BASE_FRAME = "panda_link0"
HAND_FRAME = "panda_hand"
TCP_FRAME = "panda_hand_tcp"
GELSIGHT_FRAME = "gelsight_optical_frame"

#: MuJoCo body -> ROS link, parents before children (franka_description's link names)
LINKS: dict[str, str] = {**{f"link{i}": f"panda_link{i}" for i in range(8)}, "hand": HAND_FRAME,
                         "left_finger": "panda_leftfinger", "right_finger": "panda_rightfinger"}
#: MuJoCo joint -> ROS joint (the names on /joint_states and /franka_gripper/joint_states)
JOINTS: dict[str, str] = {**{f"joint{i}": f"panda_joint{i}" for i in range(1, 8)},
                          "finger_left": "panda_finger_joint1", "finger_right": "panda_finger_joint2"}
# Franka's datasheet joint velocity limits (rad/s; URDF needs one per joint) and the hand's finger speed
VELOCITY_LIMITS = {**{f"joint{i}": 2.175 for i in range(1, 5)}, **{f"joint{i}": 2.61 for i in range(5, 8)},
                   "finger_left": 0.2, "finger_right": 0.2}
FINGER_FORCE_LIMIT = 20.0  # N, per finger (URDF needs an effort limit)


def camera_frame(camera: str) -> str:
    return f"camera_{camera}_color_optical_frame"


class Transform(NamedTuple):
    """``child``'s pose in ``parent``: translation (m) and unit quaternion (w, x, y, z)."""

    parent: str
    child: str
    translation: np.ndarray
    rotation: np.ndarray


def _pose(position, matrix) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = np.asarray(matrix).reshape(3, 3), position
    return pose


def _relative(parent: str, child: str, parent_pose: np.ndarray, child_pose: np.ndarray) -> Transform:
    pose = np.linalg.solve(parent_pose, child_pose)
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, pose[:3, :3].reshape(-1))
    return Transform(parent, child, pose[:3, 3].copy(), quat)


def _body_pose(data: mujoco.MjData, body: str) -> np.ndarray:
    return _pose(data.body(body).xpos, data.body(body).xmat)


def _camera_pose(data: mujoco.MjData, camera: str) -> np.ndarray:
    cam = data.camera(camera)
    return _pose(cam.xpos, cam.xmat.reshape(3, 3) @ MUJOCO_TO_OPTICAL)


def _parent_body(model: mujoco.MjModel, body: str) -> str:
    return model.body(model.body(body).parentid[0]).name


def moving_transforms(model: mujoco.MjModel, data: mujoco.MjData) -> list[Transform]:
    """The links that a joint moves, each in its parent link (for /tf, every step)."""
    return [_relative(LINKS[_parent_body(model, body)], link, _body_pose(data, _parent_body(model, body)),
                      _body_pose(data, body))
            for body, link in LINKS.items() if body != "link0" and model.body(body).jntnum[0] > 0]


def static_transforms(model: mujoco.MjModel, data: mujoco.MjData) -> list[Transform]:
    """What no joint moves (for /tf_static, once): the base in the world, the hand on the flange, the
    TCP, the wrist camera and the GelSight on their links, the room's cameras in the world."""
    world = np.eye(4)
    out = [_relative(WORLD_FRAME, BASE_FRAME, world, _body_pose(data, "link0"))]
    out += [_relative(LINKS[_parent_body(model, body)], link, _body_pose(data, _parent_body(model, body)),
                      _body_pose(data, body))
            for body, link in LINKS.items() if body != "link0" and model.body(body).jntnum[0] == 0]
    hand = _body_pose(data, "hand")
    tcp = data.site("tcp")
    out.append(_relative(HAND_FRAME, TCP_FRAME, hand, _pose(tcp.xpos, tcp.xmat)))
    out.append(_relative(LINKS["left_finger"], GELSIGHT_FRAME, _body_pose(data, "left_finger"),
                         _camera_pose(data, "gelsight")))
    for camera in CAMERA_NAMES:
        body = model.body(model.camera(camera).bodyid[0]).name
        parent, parent_pose = (LINKS[body], _body_pose(data, body)) if body in LINKS else (WORLD_FRAME, world)
        out.append(_relative(parent, camera_frame(camera), parent_pose, _camera_pose(data, camera)))
    return out


# --- URDF ------------------------------------------------------------------------------------------

def _origin(position, quat_wxyz) -> str:
    matrix = np.empty(9)
    mujoco.mju_quat2Mat(matrix, np.asarray(quat_wxyz, dtype=float))
    m = matrix.reshape(3, 3)
    # URDF rpy: fixed-axis roll (x), pitch (y), yaw (z), R = Rz(yaw) Ry(pitch) Rx(roll)
    pitch = np.arctan2(-m[2, 0], np.hypot(m[0, 0], m[1, 0]))
    if np.hypot(m[0, 0], m[1, 0]) < 1e-9:  # gimbal lock: put the whole turn into roll
        roll, yaw = np.arctan2(-m[1, 2], m[1, 1]), 0.0
    else:
        roll, yaw = np.arctan2(m[2, 1], m[2, 2]), np.arctan2(m[1, 0], m[0, 0])
    fmt = lambda values: " ".join(f"{round(v, 12) + 0.0:.9g}" for v in values)  # noqa: E731 (no "-0", no 1e-17)
    return f'<origin xyz="{fmt(position)}" rpy="{fmt((roll, pitch, yaw))}"/>'


def _visuals(model: mujoco.MjModel, body_id: int) -> list[str]:
    """The body's geoms as URDF visuals (URDF has no capsule: a cylinder and two spheres)."""
    out = []
    for g in range(model.body_geomadr[body_id], model.body_geomadr[body_id] + model.body_geomnum[body_id]):
        kind, size = model.geom_type[g], model.geom_size[g]
        pos, quat = model.geom_pos[g], model.geom_quat[g]
        shapes = []
        if kind == mujoco.mjtGeom.mjGEOM_BOX:
            shapes.append((pos, f'<box size="{2 * size[0]:.6g} {2 * size[1]:.6g} {2 * size[2]:.6g}"/>'))
        elif kind in (mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_CAPSULE):
            shapes.append((pos, f'<cylinder radius="{size[0]:.6g}" length="{2 * size[1]:.6g}"/>'))
            if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
                axis = np.empty(9)
                mujoco.mju_quat2Mat(axis, quat)
                for end in (-1, 1):
                    shapes.append((pos + end * size[1] * axis.reshape(3, 3)[:, 2], f'<sphere radius="{size[0]:.6g}"/>'))
        elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            shapes.append((pos, f'<sphere radius="{size[0]:.6g}"/>'))
        for position, geometry in shapes:
            out.append(f"    <visual>{_origin(position, quat)}<geometry>{geometry}</geometry></visual>")
    return out


def urdf(model: mujoco.MjModel, data: mujoco.MjData) -> str:
    """robot_description of the Panda as simulated: links with the model's primitive geoms, the arm's
    revolute joints and the fingers' prismatic ones (the right mimicking the left) with their limits,
    and fixed joints to the world, the TCP, the wrist camera and the GelSight (as in /tf_static)."""
    links, joints = [f"  <link name={quoteattr(WORLD_FRAME)}/>"], []
    for body, link in LINKS.items():
        body_id = model.body(body).id
        links.append(f"  <link name={quoteattr(link)}>\n" + "\n".join(_visuals(model, body_id)) + "\n  </link>")
        if body == "link0":
            continue
        parent = LINKS[_parent_body(model, body)]
        origin = _origin(model.body_pos[body_id], model.body_quat[body_id])
        if model.body_jntnum[body_id] == 0:
            joints.append(f'  <joint name="{parent}_{link}_joint" type="fixed"><parent link="{parent}"/>'
                          f'<child link="{link}"/>{origin}</joint>')
            continue
        j = model.body_jntadr[body_id]
        name = model.joint(j).name
        kind = "prismatic" if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE else "revolute"
        low, high = model.jnt_range[j]
        if kind == "revolute":
            effort = model.actuator_ctrlrange[model.actuator(name).id, 1]
        else:
            effort = FINGER_FORCE_LIMIT
        axis = " ".join(f"{v:.6g}" for v in model.jnt_axis[j])
        mimic = f'<mimic joint="{JOINTS["finger_left"]}"/>' if name == "finger_right" else ""
        joints.append(f'  <joint name="{JOINTS[name]}" type="{kind}"><parent link="{parent}"/><child link="{link}"/>'
                      f'{origin}<axis xyz="{axis}"/><limit lower="{low:.6g}" upper="{high:.6g}" '
                      f'effort="{effort:.6g}" velocity="{VELOCITY_LIMITS[name]:.6g}"/>{mimic}</joint>')
    fixed = [t for t in static_transforms(model, data)
             if t.parent in LINKS.values() or (t.parent, t.child) == (WORLD_FRAME, BASE_FRAME)]
    for t in fixed:
        if t.child not in LINKS.values():
            links.append(f"  <link name={quoteattr(t.child)}/>")
        if t.child == HAND_FRAME:
            continue  # the hand's joint is written above
        joints.append(f'  <joint name="{t.parent}_{t.child}_joint" type="fixed"><parent link="{t.parent}"/>'
                      f'<child link="{t.child}"/>{_origin(t.translation, t.rotation)}</joint>')
    return '<?xml version="1.0"?>\n<robot name="panda">\n' + "\n".join(links + joints) + "\n</robot>\n"
