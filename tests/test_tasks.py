"""Tasks and scripted operators on the real lab: operators succeed, detectors are right on hand-made
states, and USB success depends on contact (clearance and the in-hand slip)."""

import mujoco
import numpy as np
import pytest

from sim_bridge import TASKS, Lab, LabConfig
from sim_bridge.operators import UsbPlugOperator, make_operator, run_episode
from sim_bridge.tasks import usb_plug as usb
from sim_bridge.tasks.base import free_joint_qpos, upright_tilt
from sim_bridge.tasks.stacking import CubeStack, RectStack


@pytest.fixture(scope="module")
def lab():
    with Lab(LabConfig(render=False)) as lab:
        yield lab


def settle(lab, seconds=1.0):
    """Let physics run with the arm held where it is (the goal is the current goal)."""
    for _ in range(int(seconds * lab.config.control_hz)):
        lab.step(lab.goal)


def place(lab, body, position, quat=(1.0, 0.0, 0.0, 0.0)):
    lab.data.qpos[free_joint_qpos(lab.model, body)] = [*position, *quat]
    lab.data.qvel[:] = 0.0
    mujoco.mj_forward(lab.model, lab.data)


def park_arm_high(lab):
    """Move the hand out of the way, gripper open."""
    for _ in range(25):
        lab.step([0.35, 0.0, 0.35, 0.08])


@pytest.mark.parametrize("task", list(TASKS))
@pytest.mark.parametrize("seed", [100, 101])
def test_scripted_operator_succeeds(lab, task, seed):
    first_reached = {}
    record = lambda obs, goal, info: first_reached.update(  # noqa: E731
        {k: info["step"] for k, v in lab.milestones().items() if v and k not in first_reached})
    result = run_episode(lab, task, seed, on_step=record)
    assert result["success"], result
    assert result["steps"] <= 300
    # every milestone is passed, in the task's order, the last one at the successful step
    names = list(lab.milestones())
    assert len(names) == 3 and set(first_reached) == set(names), first_reached
    steps = [first_reached[k] for k in names]
    assert steps == sorted(steps) and steps[-1] == result["steps"]
    assert all(type(v) is bool for v in lab.milestones().values())  # plain bools: they go to JSON


def test_usb_milestones_on_hand_made_states(lab):
    lab.reset("usb_plug", 0)
    assert lab.milestones() == {"lifted": False, "at_port": False, "plugged": False}  # in its holder
    park_arm_high(lab)
    plug_at_tip(lab, usb.TARGET_PORT - [0.0, 0.0, usb.PORT_DEPTH - 0.0005])
    settle(lab, 0.3)
    assert lab.milestones() == {"lifted": False, "at_port": False, "plugged": True}  # plugged, not held


def test_unknown_operator_task():
    with pytest.raises(ValueError, match="valid tasks"):
        make_operator("juggling", 0)


# --- usb_plug --------------------------------------------------------------------------------

def plug_at_tip(lab, tip):
    """Put the plug upright with its tip at ``tip``."""
    place(lab, "plug", np.asarray(tip) + [0.0, 0.0, usb.TIP_BELOW_CENTRE])


def test_plug_inserted_is_success(lab):
    lab.reset("usb_plug", seed=0)
    park_arm_high(lab)
    plug_at_tip(lab, usb.TARGET_PORT - [0.0, 0.0, usb.PORT_DEPTH - 0.0005])
    settle(lab, 0.3)
    outcome = lab.task.judge(lab.data)
    assert outcome.success and outcome.reason == "plugged in"


def test_plug_resting_on_the_hub_face_is_not_success(lab):
    lab.reset("usb_plug", seed=0)
    park_arm_high(lab)
    # lying across the target port on the hub's face (held and jammed on it: see the blind test)
    place(lab, "plug", usb.TARGET_PORT + [0.0, 0.0, usb.HOUSING[1] + 0.001], quat=(0.7071, 0.7071, 0.0, 0.0))
    settle(lab, 0.5)
    outcome = lab.task.judge(lab.data)
    assert not outcome.success
    assert outcome.unrecoverable and "on the hub" in outcome.reason  # and nobody is holding it


def test_plug_in_its_holder_is_neither(lab):
    lab.reset("usb_plug", seed=0)
    settle(lab, 0.5)
    outcome = lab.task.judge(lab.data)
    assert not outcome.success and not outcome.unrecoverable


def test_dropped_plug_is_unrecoverable(lab):
    lab.reset("usb_plug", seed=0)
    park_arm_high(lab)
    place(lab, "plug", [0.5, 0.05, 0.004], quat=(0.7071, 0.7071, 0.0, 0.0))  # lying on the table
    settle(lab, 0.3)
    outcome = lab.task.judge(lab.data)
    assert outcome.unrecoverable and "dropped plug" in outcome.reason


def test_plug_slips_in_the_fingers_by_a_seeded_amount(lab):
    offsets = []
    for seed in range(4):
        run_in = []
        lab.reset("usb_plug", seed)
        operator = make_operator("usb_plug", seed)
        while operator.phase != "transfer":
            lab.step(operator.act(lab.privileged_state()))
            run_in.append(operator.phase)
        assert lab.task.slipped
        state = lab.privileged_state()
        offsets.append(state["objects"]["plug_tip"] - state["ee_pos"])
    offsets = np.array(offsets)
    assert np.ptp(offsets[:, 0]) > 0.001  # in-hand position varies by millimetres across episodes


def force_slip(lab, dx):
    lab.task.slip = np.array([dx, 0.0, -0.001])


@pytest.mark.parametrize("dx", [usb.SLIP_X, -usb.SLIP_X])
def test_insertion_needs_feedback_about_the_slip(lab, dx):
    seed = 7
    lab.reset("usb_plug", seed)
    force_slip(lab, dx)
    operator = make_operator("usb_plug", seed, blind=True)
    info = {"done": False}
    while not info["done"]:
        _, info = lab.step(operator.act(lab.privileged_state()))
    assert not info["success"], "the largest in-hand offset must not be insertable blind"

    lab.reset("usb_plug", seed)
    force_slip(lab, dx)
    operator = UsbPlugOperator(seed)
    info = {"done": False}
    while not info["done"]:
        _, info = lab.step(operator.act(lab.privileged_state()))
    assert info["success"], info


# --- stacking --------------------------------------------------------------------------------

def stack_state(lab, task, offset_xy, quat=(1.0, 0.0, 0.0, 0.0)):
    lab.reset(task, seed=0)
    park_arm_high(lab)
    bottom = lab.data.xpos[lab.task.bottom].copy()
    top_z = bottom[2] + lab.task.bottom_half[2] + lab.task.top_half[2] + 0.0005
    place(lab, "top", [bottom[0] + offset_xy[0], bottom[1] + offset_xy[1], top_z], quat)
    settle(lab, 1.0)
    return lab.task.judge(lab.data)


@pytest.mark.parametrize("task", ["rect_stack", "cube_stack"])
def test_stacked_and_released_is_success(lab, task):
    assert stack_state(lab, task, (0.0, 0.0)).success


def test_rect_released_off_centre_but_supported_is_success(lab):
    assert stack_state(lab, "rect_stack", (0.03, 0.0)).success  # 3 cm along the 9 cm block


def test_rect_released_off_the_edge_falls_and_is_not_success(lab):
    outcome = stack_state(lab, "rect_stack", (0.0, 0.012))  # centre of mass beyond the 1.5 cm face
    assert not outcome.success


def test_cube_released_off_centre_beyond_support_is_not_success(lab):
    assert not stack_state(lab, "cube_stack", (0.022, 0.0)).success


QUARTER_TURN_X = (np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0)
HALF_TURN_X = (0.0, 1.0, 0.0, 0.0)


@pytest.mark.parametrize("quat", [QUARTER_TURN_X, HALF_TURN_X, (np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0)])
def test_cube_stacked_on_another_face_is_success(lab, quat):
    # a cube that rolled in the grasp and rests on its side is stacked as well as one that did not
    assert stack_state(lab, "cube_stack", (0.0, 0.0), quat).success


def test_rect_stacked_upside_down_is_success(lab):
    assert stack_state(lab, "rect_stack", (0.0, 0.0), HALF_TURN_X).success


def test_upright_tilt_is_the_lean_from_the_nearest_allowed_axis():
    def rotation_x(degrees):
        c, s = np.cos(np.deg2rad(degrees)), np.sin(np.deg2rad(degrees))
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])

    for degrees in (0, 7, 30, 45, 90, 120, 180):
        from_z = min(degrees, 180 - degrees)            # z axis, either way up
        from_any = min(from_z, abs(90 - degrees))       # or the y axis, which a turn about x raises
        assert np.rad2deg(upright_tilt(rotation_x(degrees), (2,))) == pytest.approx(from_z, abs=1e-6)
        assert np.rad2deg(upright_tilt(rotation_x(degrees), (0, 1, 2))) == pytest.approx(from_any, abs=1e-6)
    # the standing rectangle lying on its side leans 90 degrees: not upright
    assert np.rad2deg(upright_tilt(rotation_x(90), RectStack.upright_axes)) == pytest.approx(90)
    assert CubeStack.upright_axes == (0, 1, 2)


def test_toppled_lower_block_is_unrecoverable(lab):
    lab.reset("rect_stack", seed=0)
    bottom = lab.data.xpos[lab.task.bottom].copy()
    place(lab, "bottom", [bottom[0], bottom[1], 0.0075], quat=(0.7071, 0.7071, 0.0, 0.0))  # on its side
    outcome = lab.task.judge(lab.data)
    assert outcome.unrecoverable and outcome.reason == "lower block toppled"


def test_block_still_held_is_not_success(lab):
    lab.reset("cube_stack", seed=3)
    operator = make_operator("cube_stack", 3)
    info = {"done": False}
    while not info["done"]:
        before = operator.phase
        _, info = lab.step(operator.act(lab.privileged_state()))
        if info["success"]:
            assert before in ("release", "retreat"), "success declared while the cube was held"
    assert info["success"]
