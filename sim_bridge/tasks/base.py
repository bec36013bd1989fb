"""What every task gives the lab: props, reset randomisation, and the success / failure checks."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

MAX_STEPS = 300  # the paper's evaluation limit, in 10 Hz steps


@dataclass(frozen=True)
class Outcome:
    """The task's verdict on the current state."""

    success: bool = False
    unrecoverable: bool = False
    reason: str = ""


class Task:
    """Base class: a task owns its props and judges the state; the lab owns physics and control.

    Subclasses set ``name`` and implement ``props_xml``, ``randomise``, ``judge`` and ``objects``.
    ``after_step`` runs once per 10 Hz step for events such as the plug slipping in the fingers.
    """

    name = ""
    #: TCP start position (m) around which reset randomises the arm
    start_tcp = np.array([0.46, 0.0, 0.30])
    #: steps a recorded demonstration goes on after success. Where success needs the hand to let go,
    #: a demo that ended at success would show the opening in its last frame only, and a policy
    #: trained on it never learns to let go; a teleoperator's recording goes on past the release.
    record_after_success = 0

    def props_xml(self) -> str:
        raise NotImplementedError

    def bind(self, model: mujoco.MjModel) -> None:
        """Resolve names to ids once, after the model is compiled."""
        self.model = model
        self.left_pad = model.geom("left_pad").id
        self.right_pad = model.geom("right_pad").id

    def randomise(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        """Place the props for a new episode (the arm is placed by the lab)."""
        raise NotImplementedError

    def after_step(self, data: mujoco.MjData) -> None:
        """Hook run once per 10 Hz step; the default does nothing."""

    def judge(self, data: mujoco.MjData) -> Outcome:
        raise NotImplementedError

    def objects(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        """Privileged object state for scripted operators: name -> pose (x, y, z, qw, qx, qy, qz)."""
        raise NotImplementedError

    def milestones(self, data: mujoco.MjData) -> dict[str, bool]:
        """Stages of the task that hold now, in task order (for evaluation: how far a failed trial got)."""
        return {}

    # helpers shared by the tasks -------------------------------------------------------------

    def touching(self, data: mujoco.MjData, body_id: int, geom_id: int) -> bool:
        """Whether any geom of ``body_id`` is in contact with geom ``geom_id``."""
        body_of = self.model.geom_bodyid
        for c in data.contact[: data.ncon]:
            g1, g2 = c.geom1, c.geom2
            if (g1 == geom_id and body_of[g2] == body_id) or (g2 == geom_id and body_of[g1] == body_id):
                return True
        return False

    def grasped(self, data: mujoco.MjData, body_id: int) -> bool:
        """Both finger pads touch the body."""
        return self.touching(data, body_id, self.left_pad) and self.touching(data, body_id, self.right_pad)

    def touched_by_fingers(self, data: mujoco.MjData, body_id: int) -> bool:
        return self.touching(data, body_id, self.left_pad) or self.touching(data, body_id, self.right_pad)


def free_joint_qpos(model: mujoco.MjModel, body: str) -> slice:
    """qpos slice (7) of the free joint of ``body``."""
    adr = model.jnt_qposadr[model.body(body).jntadr[0]]
    return slice(adr, adr + 7)


def free_joint_qvel(model: mujoco.MjModel, body: str) -> slice:
    adr = model.jnt_dofadr[model.body(body).jntadr[0]]
    return slice(adr, adr + 6)


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def tilt(xmat: np.ndarray) -> float:
    """Angle (rad) between a body's z axis and world up."""
    return float(np.arccos(np.clip(xmat.reshape(3, 3)[2, 2], -1.0, 1.0)))


def upright_tilt(xmat: np.ndarray, axes: tuple[int, ...]) -> float:
    """Angle (rad) between world up and the nearest of a body's ``axes`` (0, 1, 2: its x, y, z),
    either way up: how far a block that is symmetric about those axes leans from standing."""
    up = np.abs(xmat.reshape(3, 3)[2, list(axes)])  # each axis' world-z component
    return float(np.arccos(np.clip(up.max(), 0.0, 1.0)))


def pose(data: mujoco.MjData, body_id: int) -> np.ndarray:
    return np.concatenate([data.xpos[body_id], data.xquat[body_id]])
