"""The TF tree and the robot model: the URDF's kinematics are the simulation's, and the TF in a
recorded bag projects world points into each camera where MuJoCo's renderer draws them."""

import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest

from sim_bridge import Lab, LabConfig
from sim_bridge.cameras import CAMERA_NAMES, make_renderer
from sim_bridge.frames import JOINTS, LINKS
from vital.io import bags
from vital.io import messages as msg
from vital.io import topics as t


def matrix(translation, rotation_wxyz) -> np.ndarray:
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, np.asarray(rotation_wxyz, dtype=float))
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rot.reshape(3, 3), translation
    return pose


def rpy_matrix(xyz, rpy) -> np.ndarray:
    """URDF's origin: R = Rz(yaw) Ry(pitch) Rx(roll), written here independently of sim_bridge."""
    r, p, y = rpy
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rz @ ry @ rx, xyz
    return pose


def urdf_forward_kinematics(urdf: str, positions: dict[str, float]) -> dict[str, np.ndarray]:
    """World pose of every URDF link for the given joint positions (mimic joints follow theirs)."""
    root = ET.fromstring(urdf)
    joints = {j.find("child").get("link"): j for j in root.iter("joint")}
    poses = {"world": np.eye(4)}

    def pose(link: str) -> np.ndarray:
        if link not in poses:
            joint = joints[link]
            origin = joint.find("origin")
            local = rpy_matrix([float(v) for v in origin.get("xyz").split()], [float(v) for v in origin.get("rpy").split()])
            kind = joint.get("type")
            if kind != "fixed":
                mimic = joint.find("mimic")
                q = positions[mimic.get("joint") if mimic is not None else joint.get("name")]
                axis = np.array([float(v) for v in joint.find("axis").get("xyz").split()])
                motion = np.eye(4)
                if kind == "revolute":
                    quat = np.empty(4)
                    mujoco.mju_axisAngle2Quat(quat, axis, q)
                    motion = matrix(np.zeros(3), quat)
                else:
                    motion[:3, 3] = axis * q
                local = local @ motion
            poses[link] = pose(joint.find("parent").get("link")) @ local
        return poses[link]

    return {link.get("name"): pose(link.get("name")) for link in root.iter("link")}


def test_the_urdf_has_the_simulations_kinematics_and_limits():
    with Lab(LabConfig(render=False, tactile=False)) as lab:
        obs = lab.reset("cube_stack", 3)
        for goal in ([0.45, 0.1, 0.25, 0.03], [0.55, -0.1, 0.15, 0.08]):
            for _ in range(5):
                obs, _ = lab.step(np.array(goal))
        urdf = lab.robot_description()
        model, data = lab.model, lab.data
        positions = {JOINTS[model.joint(j).name]: float(data.qpos[model.joint(j).qposadr[0]])
                     for j in range(model.njnt) if model.joint(j).name in JOINTS}
        fk = urdf_forward_kinematics(urdf, positions)
        for body, link in LINKS.items():
            expected = matrix(data.body(body).xpos, data.body(body).xquat)
            np.testing.assert_allclose(fk[link], expected, atol=1e-6, err_msg=link)  # the finger coupling is stiff, not rigid
        np.testing.assert_allclose(fk[t.TCP_FRAME][:3, 3], obs["ee_pos"], atol=1e-7)
        root = ET.fromstring(urdf)
        limits = {j.get("name"): (float(j.find("limit").get("lower")), float(j.find("limit").get("upper")))
                  for j in root.iter("joint") if j.get("type") != "fixed"}
        assert set(limits) == set(JOINTS.values())
        for name, ros_name in JOINTS.items():
            np.testing.assert_allclose(limits[ros_name], model.joint(name).range, atol=1e-6)
        assert root.find("joint[@name='panda_finger_joint2']/mimic").get("joint") == "panda_finger_joint1"
        assert {link.get("name") for link in root.iter("link")} >= {t.camera_frame("wrist"), t.GELSIGHT_FRAME, t.TCP_FRAME}


def world_poses(tf_messages) -> dict[str, np.ndarray]:
    """Every frame's world pose from TFMessages (the latest transform of each child wins)."""
    edges = {}
    for message in tf_messages:
        for parent, child, translation, rotation in msg.transforms_from_tf(message):
            edges[child] = (parent, matrix(translation, rotation))
    out = {t.WORLD_FRAME: np.eye(4)}

    def pose(frame: str) -> np.ndarray:
        if frame not in out:
            parent, local = edges[frame]
            out[frame] = pose(parent) @ local
        return out[frame]

    return {frame: pose(frame) for frame in edges}


@pytest.fixture(scope="module")
def full_size_bag(tmp_path_factory):
    from vital.io.collect import collect

    (result,) = collect("cube_stack", 1, tmp_path_factory.mktemp("tf"), first_seed=4, progress=False)
    return result["path"]


def test_tf_in_a_recorded_bag_projects_world_points_where_the_renderer_draws_them(full_size_bag):
    first = {}
    for topic, _, message in bags.read_messages(full_size_bag, [t.TF_STATIC, t.TF, *map(t.camera_info, CAMERA_NAMES)]):
        first.setdefault(topic, message)  # the episode's first state
    assert set(first) == {t.TF_STATIC, t.TF, *map(t.camera_info, CAMERA_NAMES)}
    poses = world_poses([first[t.TF_STATIC], first[t.TF]])
    frames_in_headers = {m.header.frame_id for _, _, m in bags.read_messages(full_size_bag) if hasattr(m, "header")}
    assert frames_in_headers <= set(poses) | {t.WORLD_FRAME}  # every stamped message of the bag
    assert {t.BASE_FRAME, t.GELSIGHT_FRAME, t.camera_frame("wrist")} <= frames_in_headers

    with Lab(LabConfig(render=False, tactile=False)) as lab:
        lab.reset("cube_stack", 4)  # the bag's first state: the lab is deterministic
        renderer = make_renderer(lab.model, 240, 320)
        for camera in CAMERA_NAMES:
            info = first[t.camera_info(camera)]
            k = np.array(info.k).reshape(3, 3)
            optical = poses[t.camera_frame(camera)]
            # a known world point 15 cm in front of the camera, off its axis
            point = optical[:3, :3] @ np.array([0.02, -0.015, 0.15]) + optical[:3, 3]
            in_camera = np.linalg.solve(optical, [*point, 1.0])[:3]
            expected = (k @ in_camera)[:2] / in_camera[2]

            renderer.update_scene(lab.data, camera=camera)
            plain = renderer.render().astype(int)
            scene = renderer.scene
            mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE, np.array([0.0015, 0, 0]),
                                point, np.eye(3).reshape(-1), np.array([1.0, 0.0, 1.0, 1.0], np.float32))
            scene.ngeom += 1
            marked = renderer.render().astype(int)
            rows, cols = np.nonzero(np.abs(marked - plain).sum(axis=2) > 60)
            assert len(rows) > 3, camera
            drawn = np.array([cols.mean() + 0.5, rows.mean() + 0.5])  # pixel centres
            assert np.linalg.norm(drawn - expected) < 2.0, (camera, drawn, expected)
        renderer.close()
