"""Cartesian impedance controller on the real Panda model: step response, clamping, torque limits."""

import mujoco
import numpy as np
import pytest

from sim_bridge import Lab, LabConfig
from sim_bridge.controller import CartesianImpedance, ImpedanceGains
from sim_bridge.scene import ASSETS


@pytest.fixture
def arm():
    model = mujoco.MjModel.from_xml_path(str(ASSETS / "scene.xml"))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    mujoco.mj_forward(model, data)
    return model, data


def run(model, data, controller, seconds):
    tcp = model.site("tcp").id
    trace = []
    for _ in range(int(seconds / model.opt.timestep)):
        mujoco.mj_step1(model, data)
        controller.apply()
        mujoco.mj_step2(model, data)
        trace.append(data.site_xpos[tcp].copy())
    return np.array(trace)


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("sign", [1, -1])
def test_five_cm_step_settles(arm, axis, sign):
    model, data = arm
    controller = CartesianImpedance(model, data)
    controller.reset()
    run(model, data, controller, 0.5)  # settle at the start pose
    start = controller.target.copy()
    step = np.zeros(3)
    step[axis] = sign * 0.05
    controller.set_goal(start + step)
    trace = run(model, data, controller, 1.5) - start
    progress = trace[:, axis] * sign  # along the step, 0 -> 0.05
    within = np.abs(trace - step).max(axis=1) < 0.002
    # settled within 1 s: every sample from 1.0 s on is within 2 mm of the goal
    assert within[int(1.0 / model.opt.timestep):].all()
    assert progress.max() < 0.05 * 1.10, f"overshoot {progress.max() / 0.05 - 1:.1%}"
    assert np.abs(trace[-1] - step).max() < 0.002


def test_orientation_held_pointing_down(arm):
    model, data = arm
    controller = CartesianImpedance(model, data)
    controller.reset()
    controller.set_goal(controller.target + [0.08, -0.1, -0.15])
    run(model, data, controller, 1.5)
    z_axis = data.site_xmat[model.site("tcp").id].reshape(3, 3)[:, 2]
    assert np.degrees(np.arccos(-z_axis[2])) < 1.0


def test_target_moves_at_most_max_step_per_tick(arm):
    model, data = arm
    controller = CartesianImpedance(model, data, ImpedanceGains(max_target_step=0.0005))
    controller.reset()
    start = controller.target.copy()
    controller.set_goal(start + [0.1, 0, 0])
    previous = start.copy()
    for _ in range(50):
        mujoco.mj_step1(model, data)
        controller.apply()
        mujoco.mj_step2(model, data)
        assert np.linalg.norm(controller.target - previous) <= 0.0005 + 1e-12
        assert controller.rate_limited
        previous = controller.target.copy()
    assert np.isclose(controller.target[0] - start[0], 50 * 0.0005)


def test_torque_limits_hold_when_demand_exceeds_them(arm):
    model, data = arm
    stiff = ImpedanceGains(translational_stiffness=1e6, rotational_stiffness=1e5, max_target_step=1.0)
    controller = CartesianImpedance(model, data, stiff)
    controller.reset()
    controller.set_goal(controller.target + [0.2, 0.2, -0.2])
    limits = np.array([87.0] * 4 + [12.0] * 3)
    saturated = 0
    for _ in range(200):
        mujoco.mj_step1(model, data)
        tau = controller.compute()
        saturated += controller.torque_saturated
        assert np.all(np.abs(tau) <= limits + 1e-9)
        data.ctrl[controller.actuators] = tau
        mujoco.mj_step2(model, data)
        assert np.all(np.abs(data.actuator_force[controller.actuators]) <= limits + 1e-9)
    assert saturated > 0


def test_lab_clamps_goals_to_workspace_and_reports_it():
    with Lab(LabConfig(render=False)) as lab:
        lab.reset("cube_stack", seed=0)
        _, info = lab.step([0.5, 0.0, 0.2, 0.04])
        assert not info["goal_clamped"]
        _, info = lab.step([2.0, -3.0, 0.2, 0.5])
        assert info["goal_clamped"]
        high, low = lab.config.workspace_high, lab.config.workspace_low
        np.testing.assert_allclose(info["goal"], [high[0], low[1], 0.2, 0.08])
        assert info["rate_limited_ticks"] > 0  # a 2.5 m jump is followed at bounded speed
        for _ in range(30):
            _, info = lab.step([2.0, -3.0, 0.2, 0.5])
        ee = lab.observe()["ee_pos"]
        assert np.linalg.norm(ee - info["goal"][:3]) < 0.01  # the arm settles at the clamped goal
        assert np.all(ee >= np.array(low) - 0.01) and np.all(ee <= np.array(high) + 0.01)


def test_every_corner_of_the_workspace_is_held_steadily():
    """The box lies within the arm's reach: held at each corner, the hand stays within 2 mm of it
    (near the stretched-arm singularity the impedance law would oscillate by centimetres)."""
    from vital.bench.lab import bench_workspace

    result = bench_workspace()
    assert len(result["corners"]) == 8
    assert result["worst_error_mm"] < 2.0, result["corners"]


def test_a_box_beyond_reach_is_measured_as_such():
    """The same measure fails the old, larger box, whose far top corners the arm cannot hold."""
    from vital.bench.lab import bench_workspace

    result = bench_workspace(high=(0.75, 0.35, 0.45))
    assert result["worst_error_mm"] > 20.0, result["corners"]


def test_gains_reject_bad_values():
    with pytest.raises(ValueError, match="translational_stiffness"):
        ImpedanceGains(translational_stiffness=-1.0)
    with pytest.raises(ValueError, match="max_target_step"):
        ImpedanceGains(max_target_step=float("nan"))
