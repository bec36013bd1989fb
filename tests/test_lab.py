"""The Lab environment: observations, determinism, bad input, scene sanity, cameras."""

import itertools

import mujoco
import numpy as np
import pytest

from sim_bridge import TASKS, Lab, LabConfig
from sim_bridge.cameras import CAMERA_NAMES, intrinsics, optical_pose
from sim_bridge.operators import make_operator
from sim_bridge.tasks.stacking import CubeStack


@pytest.fixture(scope="module")
def lab():
    with Lab(LabConfig(height=48, width=64)) as lab:
        yield lab


def rollout(lab, task, seed, steps):
    obs = [lab.reset(task, seed)]
    operator = make_operator(task, seed)
    for _ in range(steps):
        o, _ = lab.step(operator.act(lab.privileged_state()))
        obs.append(o)
    return obs


def test_observation_contents(lab):
    obs = lab.reset("usb_plug", seed=3)
    assert set(obs["images"]) == set(CAMERA_NAMES)
    for image in obs["images"].values():
        assert image.shape == (48, 64, 3) and image.dtype == np.uint8
        assert image.std() > 5  # something is in view
    assert obs["ee_pos"].shape == (3,) and obs["joint_pos"].shape == (7,)
    assert 0.079 < obs["gripper_width"] <= 0.0801  # starts open
    assert obs["tactile"].shape == (240, 320, 3) and obs["tactile"].dtype == np.float32
    with Lab(LabConfig(render=False, tactile=False)) as bare:
        assert bare.reset("usb_plug", seed=3)["tactile"] is None


def test_default_lab_renders_at_the_papers_resolution():
    """A lab made with the defaults gives every camera image at 240 x 320 (the paper's), and the
    cameras' intrinsics are for that size."""
    with Lab(LabConfig(tactile=False)) as lab:
        obs = lab.reset("cube_stack", seed=0)
        assert {name: image.shape for name, image in obs["images"].items()} == {n: (240, 320, 3) for n in CAMERA_NAMES}
        k = intrinsics(lab.model, "wrist", lab.config.height, lab.config.width)
        assert (k[0, 2], k[1, 2]) == (160, 120)


@pytest.mark.parametrize("task", list(TASKS))
def test_same_seed_and_goals_are_bit_identical(lab, task):
    first = rollout(lab, task, seed=5, steps=12)
    second = rollout(lab, task, seed=5, steps=12)
    for a, b in zip(first, second):
        assert np.array_equal(a["ee_pos"], b["ee_pos"]) and np.array_equal(a["joint_pos"], b["joint_pos"])
        for name in CAMERA_NAMES:
            assert np.array_equal(a["images"][name], b["images"][name])


def test_different_seeds_differ(lab):
    a, b = lab.reset("cube_stack", seed=1), lab.reset("cube_stack", seed=2)
    assert not np.array_equal(a["images"]["top"], b["images"]["top"])
    assert not np.allclose(a["ee_pos"], b["ee_pos"])


@pytest.mark.parametrize("goal, message", [
    ([0.5, 0.0, float("nan"), 0.04], "finite"),
    ([0.5, float("inf"), 0.2, 0.04], "finite"),
    ([0.5, 0.0, 0.2], "shape"),
    ([[0.5, 0.0, 0.2, 0.04]], "shape"),
    ("up", "4 numbers"),
])
def test_bad_goals_raise_clear_value_errors(lab, goal, message):
    lab.reset("cube_stack", seed=0)
    before = lab.data.qpos.copy()
    with pytest.raises(ValueError, match=message):
        lab.step(goal)
    assert np.array_equal(lab.data.qpos, before)  # nothing moved
    lab.step([0.5, 0.0, 0.2, 0.04])  # and the lab still works


def test_unknown_task_lists_valid_ones(lab):
    with pytest.raises(ValueError, match="usb_plug, rect_stack, cube_stack"):
        lab.reset("peg_in_hole", seed=0)


def test_bad_config_is_named():
    with pytest.raises(ValueError, match="LabConfig.height"):
        LabConfig(height=0)
    with pytest.raises(ValueError, match="LabConfig.cameras"):
        LabConfig(cameras=("wrist", "ceiling"))
    with pytest.raises(ValueError, match="control_hz"):
        LabConfig(control_hz=7)


def test_step_before_reset():
    with pytest.raises(RuntimeError, match="reset"):
        Lab(LabConfig(render=False)).step([0.5, 0, 0.2, 0.04])


def test_episode_is_truncated_at_the_step_limit():
    with Lab(LabConfig(render=False, max_steps=5)) as lab:
        lab.reset("cube_stack", seed=0)
        infos = [lab.step([0.5, 0.0, 0.25, 0.08])[1] for _ in range(5)]
    assert [i["done"] for i in infos] == [False] * 4 + [True]
    assert infos[-1]["truncated"] and infos[-1]["reason"] == "step limit"


@pytest.mark.parametrize("task", list(TASKS))
def test_scene_steps_a_second_under_noise_without_warnings(lab, task):
    lab.reset(task, seed=0)
    model, data = lab.model, lab.data
    rng = np.random.default_rng(0)
    for _ in range(1000):
        data.qfrc_applied[:7] = rng.normal(0, 2.0, 7)
        mujoco.mj_step(model, data)
    data.qfrc_applied[:] = 0
    assert all(w.number == 0 for w in data.warning), [(i, w.number) for i, w in enumerate(data.warning) if w.number]
    assert np.all(np.isfinite(data.qpos))


def test_fixed_cameras_frame_the_work_volume(lab):
    """Where the objects stand (x 0.40-0.60, y -0.16-0.16, the lowest 5 cm) fills a good part of
    each fixed camera's frame, near its middle: at the old 45 deg fields it was 7-25% of four views."""
    lab.reset("cube_stack", seed=0)
    regions = (CubeStack.top_region, CubeStack.bottom_region)  # where the stacking tasks draw their blocks
    low_xy, high_xy = np.min([r[0] for r in regions], axis=0), np.max([r[1] for r in regions], axis=0)
    corners = np.array(list(itertools.product(*zip(low_xy, high_xy), (0.0, 0.05))))
    for camera in set(CAMERA_NAMES) - {"wrist"}:
        k = intrinsics(lab.model, camera, 240, 320)
        position, rotation = optical_pose(lab.data, camera)
        p = (corners - position) @ rotation
        assert np.all(p[:, 2] > 0), camera  # in front of the camera
        uv = p[:, :2] / p[:, 2:] * k[[0, 1], [0, 1]] + k[:2, 2]
        low, high = uv.min(0), uv.max(0)
        assert np.prod(high - low) / (240 * 320) > 0.28, (camera, low, high)
        assert np.all(np.abs((low + high) / 2 - [160, 120]) < [80, 60]), (camera, low, high)


def test_camera_intrinsics_match_the_renderer(lab):
    """A world point projected with K (and the optical pose) lands on that object in the render."""
    lab.reset("usb_plug", seed=0)
    model, data = lab.model, lab.data
    k = intrinsics(model, "front", 240, 320)
    fovy = model.cam_fovy[model.camera("front").id]
    assert np.isclose(2 * np.degrees(np.arctan(120 / k[1, 1])), fovy)
    assert k[0, 0] == k[1, 1] and (k[0, 2], k[1, 2]) == (160, 120)

    renderer = mujoco.Renderer(model, 240, 320)
    renderer.enable_segmentation_rendering()
    try:
        for camera in ("front", "left", "top"):
            k = intrinsics(model, camera, 240, 320)
            position, rotation = optical_pose(data, camera)
            hub_top = data.xpos[model.body("hub").id] + [0.0, 0.012, 0.022]  # on the hub's top strip
            p = rotation.T @ (hub_top - position)
            u, v = (k @ (p / p[2]))[:2]
            renderer.update_scene(data, camera=camera)
            geom_id, obj_type = renderer.render()[int(v), int(u)]
            assert obj_type == mujoco.mjtObj.mjOBJ_GEOM
            assert model.geom_bodyid[geom_id] == model.body("hub").id, camera
    finally:
        renderer.close()


def test_physics_state_mirrors_a_lab_in_another_instance(lab):
    rollout(lab, "usb_plug", seed=2, steps=40)
    state = lab.physics_state()
    with Lab(LabConfig(height=48, width=64)) as mirror:
        mirror.reset("usb_plug", seed=99)
        mirror.load_state(state)
        for name in CAMERA_NAMES:
            assert np.array_equal(mirror.observe()["images"][name], lab.observe()["images"][name])
        with pytest.raises(ValueError, match="must have"):
            mirror.load_state(state[:-1])


def test_a_recording_ends_at_the_outcome_or_after_a_successs_tail():
    """`RecordingEnd`: a failure ends the recording at its step; a success goes on for the task's
    record_after_success steps with success and reason held from the outcome's step."""
    from sim_bridge import RecordingEnd

    stack = CubeStack()
    assert stack.record_after_success == 10

    def steps(outcome_step, success, until):
        end, seen = RecordingEnd(stack), []
        for step in range(1, until + 1):
            done = step >= outcome_step
            info = {"step": step, "done": done, "success": success and step == outcome_step,
                    "unrecoverable": False, "reason": "stacked" if success and done else ("step limit" if done else "")}
            seen.append(end.update(info))
            if seen[-1]["done"]:
                break
        return end, seen

    end, seen = steps(5, success=False, until=30)
    assert seen[-1]["step"] == 5 and end.outcome["step"] == 5 and not seen[-1]["success"]
    end, seen = steps(5, success=True, until=30)
    assert seen[-1]["step"] == 15 and end.outcome["step"] == 5
    assert all(s["success"] and s["reason"] == "stacked" for s in seen[4:])  # held while the hand lets go
    assert not any(s["done"] for s in seen[:-1])
