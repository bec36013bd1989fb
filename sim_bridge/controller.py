"""Cartesian impedance controller for the Panda: TCP position with the gripper pointing down.

Operational-space law, evaluated at 1 kHz between ``mj_step1`` and ``mj_step2``:

    e      = [x_target - x,  rotvec(R_down R^T)]                       (6)
    Lambda = (J M^-1 J^T)^-1                                           (6 x 6)
    tau    = J^T Lambda (Kp e - Kd J qdot)
           + (I - J^T Lambda J M^-1) (k_ns (q_rest - q) - d_ns qdot)    nullspace posture
           + c(q, qdot)                                                gravity + Coriolis

then clipped to the Panda's torque limits (the motors' ctrlrange).

The target moves toward the goal by at most ``max_target_step`` per tick, so a 10 Hz goal stream
(or a jump) becomes a bounded-speed reference instead of a torque spike.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
REST_POSTURE = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, np.pi / 4])
GRIPPER_DOWN = np.array([0.0, 1.0, 0.0, 0.0])  # w, x, y, z: TCP z axis along world -z, x along world x


@dataclass
class ImpedanceGains:
    """Gains of the Cartesian impedance law.

    franka_ros2's cartesian_impedance_example_controller uses 150 N/m, 10 Nm/rad and nullspace 20
    with damping 2 sqrt(k) in tau = J^T (K e - D v): a spring on the arm's real (~3 kg) end-point
    mass. This law is Lambda-weighted, so its stiffness is per unit of that mass: 400 /s^2 here is
    about 1200 N/m on the Panda, a time constant of ~50 ms. That is stiffer than franka_ros2's
    example because the identified joint friction (up to 0.36 Nm) stays in the model and 150 N/m
    would leave several mm of steady-state error; it stays soft enough that a goal that jumps every
    100 ms (a noisy policy) is smoothed, and that the hand yields to contact. Critical damping
    (ratio 1) gives no overshoot on a step.

    Attributes:
        translational_stiffness: 1/s^2, i.e. N/m per kg of task-space mass (franka_ros2: 150 N/m).
        rotational_stiffness: 1/s^2 per unit rotational inertia (franka_ros2: 10 Nm/rad).
        nullspace_stiffness: Nm/rad per joint, toward REST_POSTURE (franka_ros2: 20).
        damping_ratio: dimensionless; Kd = 2 ratio sqrt(Kp) for the unit-mass task dynamics.
        max_target_step: m per 1 ms tick that the internal target may move (0.5 mm = 0.5 m/s).
    """

    translational_stiffness: float = 400.0
    rotational_stiffness: float = 200.0
    nullspace_stiffness: float = 10.0
    damping_ratio: float = 1.0
    max_target_step: float = 0.0005

    def __post_init__(self) -> None:
        for name in ("translational_stiffness", "rotational_stiffness", "nullspace_stiffness",
                     "damping_ratio", "max_target_step"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"ImpedanceGains.{name} must be a positive number, got {value!r}")


class CartesianImpedance:
    """Torques for the seven arm motors that pull the TCP site toward a target position."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, gains: ImpedanceGains | None = None,
                 site: str = "tcp") -> None:
        self.model, self.data = model, data
        self.gains = gains or ImpedanceGains()
        self.site_id = model.site(site).id
        # The arm's joints come first in the model, so qpos, qvel and dofs share the slice [:n].
        self.n = len(ARM_JOINTS)
        for i, joint in enumerate(ARM_JOINTS):
            if model.joint(joint).qposadr[0] != i or model.joint(joint).dofadr[0] != i:
                raise ValueError(f"{joint} must be model joint {i} (qpos and dof {i})")
        self.actuators = np.array([model.actuator(j).id for j in ARM_JOINTS])
        self.torque_limit = model.actuator_ctrlrange[self.actuators, 1].copy()

        g = self.gains
        self.kp = np.array([g.translational_stiffness] * 3 + [g.rotational_stiffness] * 3)
        self.kd = 2.0 * g.damping_ratio * np.sqrt(self.kp)
        self.kd_null = 2.0 * np.sqrt(g.nullspace_stiffness)

        self.target = np.zeros(3)
        self.goal = np.zeros(3)
        self.rate_limited = False
        self.torque_saturated = False
        # preallocated work arrays
        self._jac = np.zeros((6, model.nv))
        self._jac_minv = np.zeros((6, model.nv))
        self._reg = 1e-6 * np.eye(6)  # keeps Lambda finite at singular poses
        self._posture = np.zeros(model.nv)
        self._wrench = np.zeros(6)
        self._quat = np.zeros(4)
        self._quat_err = np.zeros(4)
        self._error = np.zeros(6)

    def reset(self) -> None:
        """Hold the current TCP position."""
        self.target[:] = self.data.site_xpos[self.site_id]
        self.goal[:] = self.target

    def set_goal(self, position: np.ndarray) -> None:
        self.goal[:] = position

    def compute(self) -> np.ndarray:
        """Arm torques for the current state (call after mj_step1), clipped to the torque limits."""
        m, d, g, n = self.model, self.data, self.gains, self.n
        step = self.goal - self.target
        dist = np.sqrt(step @ step)
        self.rate_limited = dist > g.max_target_step
        self.target += step * (g.max_target_step / dist) if self.rate_limited else step

        jac, jac_minv = self._jac, self._jac_minv
        mujoco.mj_jacSite(m, d, jac[:3], jac[3:], self.site_id)
        mujoco.mj_solveM(m, d, jac_minv, jac)                         # rows of J M^-1
        qvel = d.qvel

        self._error[:3] = self.target - d.site_xpos[self.site_id]
        mujoco.mju_mat2Quat(self._quat, d.site_xmat[self.site_id])
        mujoco.mju_negQuat(self._quat, self._quat)
        mujoco.mju_mulQuat(self._quat_err, GRIPPER_DOWN, self._quat)
        mujoco.mju_quat2Vel(self._error[3:], self._quat_err, 1.0)

        posture = self._posture
        posture[:n] = g.nullspace_stiffness * (REST_POSTURE - d.qpos[:n]) - self.kd_null * qvel[:n]
        # J^T Lambda F + (I - J^T Lambda J M^-1) posture  =  J^T Lambda (F - J M^-1 posture) + posture,
        # with Lambda = (J M^-1 J^T)^-1 applied through a Cholesky factorisation
        force = self.kp * self._error - self.kd * (jac @ qvel) - jac_minv @ posture
        inv_task_mass = jac_minv @ jac.T + self._reg
        mujoco.mju_cholFactor(inv_task_mass, 0.0)
        mujoco.mju_cholSolve(self._wrench, inv_task_mass, force)
        tau = (jac.T @ self._wrench + posture + d.qfrc_bias)[:n]

        self.torque_saturated = bool((np.abs(tau) > self.torque_limit).any())
        return np.minimum(np.maximum(tau, -self.torque_limit), self.torque_limit)

    def apply(self) -> None:
        self.data.ctrl[self.actuators] = self.compute()
