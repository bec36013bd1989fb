"""`Lab`: the simulated bench as a lockstep 10 Hz environment.

    lab = Lab()
    obs = lab.reset("usb_plug", seed=0)
    obs, info = lab.step([x, y, z, gripper_width])    # a goal state, as the teleop system sends

Each step holds the goal for 1/control_hz seconds of 1 kHz physics + impedance control, then
renders the cameras. Same task, seed and goals give bit-identical observations.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from . import frames
from .cameras import CAMERA_NAMES, CameraRig
from .controller import CartesianImpedance, ImpedanceGains
from .gelsight import GelSight, make_pad
from .scene import build_model
from .tasks import MAX_STEPS, Task, make_task

GRIPPER_MAX = 0.08  # m, Franka Hand maximum opening


@dataclass
class _Bench:
    """A task's compiled model with everything bound to it."""

    model: mujoco.MjModel
    data: mujoco.MjData
    task: Task
    controller: CartesianImpedance
    cameras: CameraRig
    gelsight: GelSight


@dataclass
class LabConfig:
    """Settings of the simulated lab.

    Attributes:
        height, width: camera image size in pixels (paper: 240 x 320).
        cameras: which cameras to render, a subset of CAMERA_NAMES.
        render: render camera images at every step (off for physics-only runs).
        tactile: simulate the GelSight on the left finger (obs["tactile"]; off: None).
        control_hz: goal rate; each step runs 1000 / control_hz physics ticks (paper: 10 Hz).
        max_steps: steps before an episode is truncated (paper: 300).
        workspace_low, workspace_high: box (m, world frame) that goal positions are clamped to.
        start_jitter: half-range (m) of the uniform random offset of the arm's start position.
        gains: Cartesian impedance gains.
    """

    height: int = 240
    width: int = 320
    cameras: tuple[str, ...] = CAMERA_NAMES
    render: bool = True
    tactile: bool = True
    control_hz: int = 10
    max_steps: int = MAX_STEPS
    workspace_low: tuple[float, float, float] = (0.25, -0.35, 0.0)
    # Within the Panda's reach with the gripper pointing down: every corner settles within 1 mm
    # (`vital bench workspace`); widened to (0.75, 0.35, 0.45) the far top corner is 322 mm off,
    # the arm stretched near its singularity (docs/benchmarks.md)
    workspace_high: tuple[float, float, float] = (0.65, 0.35, 0.40)
    start_jitter: tuple[float, float, float] = (0.03, 0.03, 0.02)
    gains: ImpedanceGains = field(default_factory=ImpedanceGains)

    def __post_init__(self) -> None:
        for name in ("height", "width", "control_hz", "max_steps"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value <= 0:
                raise ValueError(f"LabConfig.{name} must be a positive integer, got {value!r}")
        if 1000 % self.control_hz:
            raise ValueError(f"LabConfig.control_hz must divide 1000 (physics runs at 1 kHz), got {self.control_hz}")
        unknown = set(self.cameras) - set(CAMERA_NAMES)
        if unknown:
            raise ValueError(f"LabConfig.cameras has unknown names {sorted(unknown)}; valid: {', '.join(CAMERA_NAMES)}")
        if not np.all(np.asarray(self.workspace_low) < np.asarray(self.workspace_high)):
            raise ValueError(f"LabConfig.workspace_low {self.workspace_low} must be below workspace_high {self.workspace_high}")


def perturb_goal(goal, std: float, rng: np.random.Generator) -> np.ndarray:
    """A copy of ``goal`` (x, y, z, width) with N(0, std^2) added to x, y and z (m), drawn from
    ``rng``: the paper's evaluation noise and DART's corrective noise. ``std`` 0 draws nothing."""
    goal = np.array(goal, dtype=float)
    if std > 0:
        goal[:3] += rng.normal(0.0, std, 3)
    return goal



class RecordingEnd:
    """When a recorded episode ends: at the lab's outcome (success, an unrecoverable state or the
    step limit), or, after a success, the task's ``record_after_success`` steps later (the hand
    letting go of a stack and lifting clear), with success, reason and the rest held from the
    outcome's step. `vital collect` and sim_node both end their episodes with it.

        end = RecordingEnd(lab.task)
        obs, info = lab.step(goal); info = end.update(info)   # until info["done"]
    """

    def __init__(self, task) -> None:
        self.tail = task.record_after_success
        self.outcome: dict | None = None  # the step's info that ended the task, success or not

    def update(self, info: dict) -> dict:
        """The step's ``info`` as the recording sees it."""
        if self.outcome is None and info["done"]:
            self.outcome = info
        if self.outcome is None:
            return info
        tail = self.tail if self.outcome["success"] else 0
        held = {k: self.outcome[k] for k in ("success", "unrecoverable", "reason")}
        return {**info, **held, "done": info["step"] >= self.outcome["step"] + tail}


class Lab:
    """One simulated bench; switches task on reset. Not thread-safe."""

    def __init__(self, config: LabConfig | None = None) -> None:
        self.config = config or LabConfig()
        self._built: dict[str, _Bench] = {}
        self.task: Task | None = None
        self.steps = 0

    # --- episode -------------------------------------------------------------------------------

    def reset(self, task: str, seed: int, pad: str = "train") -> dict:
        """Start an episode of ``task``: props randomised and the arm placed from ``seed``; the
        GelSight wears gel ``pad`` ("train" or "test")."""
        self.select_episode(task, seed, pad)
        m, d, cfg = self.model, self.data, self.config
        rng = np.random.default_rng(self.seed)

        mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
        self.task.randomise(d, rng)
        mujoco.mj_forward(m, d)
        # drive the arm to a jittered start pose above the task, letting props settle meanwhile
        start = self.task.start_tcp + rng.uniform(-1, 1, 3) * np.asarray(cfg.start_jitter)
        self.controller.reset()
        self.controller.set_goal(start)
        d.ctrl[self.gripper] = GRIPPER_MAX
        for _ in range(1500):
            self._tick()
        d.time = 0.0
        mujoco.mj_forward(m, d)
        self._sense()
        self.steps = 0
        self.goal = np.array([*start, GRIPPER_MAX])
        return self.observe()

    def select_episode(self, task: str, seed: int, pad: str = "train") -> None:
        """Switch to ``task``'s scene and the episode's gel pad without placing anything: what
        ``reset`` does before settling the arm, and all a mirror needs before ``load_state`` (the
        settling costs a mirror 0.25 s, 2-3 camera frames, at each new episode)."""
        if task not in self._built:
            self._built[task] = self._build(task)
        bench = self._built[task]
        self.model, self.data, self.task = bench.model, bench.data, bench.task
        self.controller, self.cameras, self.gelsight = bench.controller, bench.cameras, bench.gelsight
        self.task_name, self.seed, self.pad = task, int(seed), pad
        self.gelsight.reset(make_pad(pad), seed=self.seed)

    def step(self, goal) -> tuple[dict, dict]:
        """Hold ``goal`` = (x, y, z, gripper width) for one control period; returns (obs, info)."""
        if self.task is None:
            raise RuntimeError("Lab.step called before Lab.reset")
        goal = self.check_goal(goal)
        cfg = self.config
        position = np.clip(goal[:3], cfg.workspace_low, cfg.workspace_high)
        width = float(np.clip(goal[3], 0.0, GRIPPER_MAX))
        clamped = bool(np.any(position != goal[:3]) or width != goal[3])
        self.goal = np.array([*position, width])
        self.controller.set_goal(position)
        self.data.ctrl[self.gripper] = width

        rate_limited = saturated = 0
        for _ in range(self.ticks_per_step):
            self._tick()
            rate_limited += self.controller.rate_limited
            saturated += self.controller.torque_saturated
        mujoco.mj_forward(self.model, self.data)  # positions, contacts and cameras of the new state
        self.task.after_step(self.data)
        self._sense()
        self.steps += 1
        outcome = self.task.judge(self.data)
        truncated = self.steps >= cfg.max_steps and not (outcome.success or outcome.unrecoverable)
        info = {
            "step": self.steps,
            "success": outcome.success,
            "unrecoverable": outcome.unrecoverable,
            "truncated": truncated,
            "done": outcome.success or outcome.unrecoverable or truncated,
            "reason": outcome.reason or ("step limit" if truncated else ""),
            "goal": self.goal.copy(),
            "goal_clamped": clamped,
            "rate_limited_ticks": rate_limited,
            "torque_saturated_ticks": saturated,
        }
        return self.observe(), info

    @staticmethod
    def check_goal(goal) -> np.ndarray:
        """The goal as a float array, or ValueError naming what is wrong with it."""
        try:
            array = np.asarray(goal, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"goal must be 4 numbers (x, y, z, gripper width), got {goal!r}") from None
        if array.shape != (4,):
            raise ValueError(f"goal must have shape (4,) = (x, y, z, gripper width), got shape {array.shape}")
        if not np.all(np.isfinite(array)):
            raise ValueError(f"goal must be finite, got {array.tolist()}")
        return array

    # --- state ---------------------------------------------------------------------------------

    def observe(self) -> dict:
        """Observation: camera images, EE position and orientation (w, x, y, z), gripper width, the
        arm's joint positions, velocities and motor torques, the two fingers' positions and
        velocities, and the GelSight map (240 x 320 x 3 float32: depth, strain_x, strain_y in px;
        None with tactile off)."""
        d = self.data
        return {
            "images": self.cameras.render_all(d) if self.config.render else {},
            "ee_pos": d.site_xpos[self.tcp].copy(),
            "ee_quat": self._tcp_quat(),
            "gripper_width": float(d.qpos[self.fingers].sum()),
            "joint_pos": d.qpos[:7].copy(),
            "joint_vel": d.qvel[:7].copy(),
            "joint_effort": d.qfrc_actuator[:7].copy(),  # the arm's joints are dofs 0-6 (CartesianImpedance)
            "finger_pos": d.qpos[self.fingers].copy(),
            "finger_vel": d.qvel[self.finger_dofs].copy(),
            "tactile": self.tactile,
            "time": float(d.time),
        }

    def _tcp_quat(self) -> np.ndarray:
        """TCP orientation as a unit quaternion (w, x, y, z), world frame."""
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, self.data.site_xmat[self.tcp])
        return quat

    def physics_state(self) -> np.ndarray:
        """Everything that determines the next physics step (time, qpos, qvel, actuator state,
        controls, the solver's warm start, ...) as one float64 vector, for another process (a
        camera or tactile node) to mirror this lab exactly with ``load_state``."""
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        state = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, state, spec)
        return state

    def load_state(self, state: np.ndarray) -> None:
        """Set the physics state from ``physics_state()`` of a lab on the same task."""
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        state = np.array(state, dtype=float)  # a writable copy (mj_setState rejects read-only input)
        size = mujoco.mj_stateSize(self.model, spec)
        if state.shape != (size,):
            raise ValueError(f"physics state for task {self.task_name!r} must have {size} values, got shape {state.shape}")
        mujoco.mj_setState(self.model, self.data, state, spec)
        mujoco.mj_forward(self.model, self.data)
        self._sense()

    def privileged_state(self) -> dict:
        """Ground truth for scripted operators: EE, gripper and the task's object poses."""
        d = self.data
        return {"ee_pos": d.site_xpos[self.tcp].copy(), "gripper_width": float(d.qpos[self.fingers].sum()),
                "goal": self.goal.copy(), "objects": self.task.objects(d), "step": self.steps}

    def moving_frames(self) -> list[frames.Transform]:
        """The links the joints move, each in its parent (for /tf; sim_bridge.frames)."""
        return frames.moving_transforms(self.model, self.data)

    def static_frames(self) -> list[frames.Transform]:
        """The frames no joint moves: base, hand, TCP, cameras, GelSight (for /tf_static)."""
        return frames.static_transforms(self.model, self.data)

    def robot_description(self) -> str:
        """URDF of the Panda as simulated (sim_bridge.frames.urdf)."""
        return frames.urdf(self.model, self.data)

    def milestones(self) -> dict[str, bool]:
        """The task's stages that hold now (`Task.milestones`)."""
        return self.task.milestones(self.data)

    def close(self) -> None:
        for bench in self._built.values():
            bench.cameras.close()
            bench.gelsight.close()

    def __enter__(self) -> Lab:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- internals -----------------------------------------------------------------------------

    def _build(self, name: str) -> _Bench:
        task = make_task(name)
        model = build_model(task.props_xml(), name)
        data = mujoco.MjData(model)
        task.bind(model)
        # ids are the same in every task's model: the bench comes first
        self.tcp = model.site("tcp").id
        self.gripper = model.actuator("gripper").id
        self.fingers = [model.joint(j).qposadr[0] for j in ("finger_left", "finger_right")]
        self.finger_dofs = [model.joint(j).dofadr[0] for j in ("finger_left", "finger_right")]
        self.ticks_per_step = round(1.0 / (model.opt.timestep * self.config.control_hz))
        return _Bench(model, data, task, CartesianImpedance(model, data, self.config.gains),
                      CameraRig(model, self.config.height, self.config.width, self.config.cameras),
                      GelSight(model))

    def _sense(self) -> None:
        """Advance the GelSight by one frame (10 Hz) on the current state."""
        self.tactile = self.gelsight.update(self.data) if self.config.tactile else None

    def _tick(self) -> None:
        mujoco.mj_step1(self.model, self.data)
        self.controller.apply()
        mujoco.mj_step2(self.model, self.data)
