"""sim_node: the Panda in MuJoCo with the Cartesian impedance controller, as a driver would expose it.

Publishes joint states, EE pose and finger states each 10 Hz step, plus the physics state for the
camera and GelSight mirrors and the ground truth for the scripted operator. Holds its goal until a
new one arrives. real_time:=false steps as fast as it can and publishes /clock (use_sim_time).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from std_srvs.srv import Trigger

from sim_bridge import TASKS, Lab, LabConfig
from sim_bridge.gelsight import make_pad
from vital import lab_messages as lm
from vital import messages as msg
from vital import topics as t

from .ros import now_ns, raw_publisher, raw_subscription, run

STEP_NS = 100_000_000


def check_episode(task: str, pad: str) -> None:
    if task not in TASKS:
        raise ValueError(f"sim_node: unknown task {task!r}; valid tasks: {', '.join(TASKS)}")
    make_pad(pad)  # ValueError naming the valid pads


@dataclass
class SimConfig:
    """task, seed and gel pad of the episode; real_time: 10 Hz wall-clock steps (else as fast as
    possible, with /clock); auto_reset: start the next seed when an episode ends."""

    task: str
    seed: int
    pad: str
    real_time: bool
    auto_reset: bool


class SimNode(Node):
    def __init__(self) -> None:
        super().__init__("sim_node")
        self.declare_parameter("task", "usb_plug")
        self.declare_parameter("seed", 0)
        self.declare_parameter("pad", "train")
        self.declare_parameter("real_time", True)
        self.declare_parameter("auto_reset", False)
        p = lambda name: self.get_parameter(name).value  # noqa: E731
        self.config = SimConfig(p("task"), p("seed"), p("pad"), p("real_time"), p("auto_reset"))
        check_episode(self.config.task, self.config.pad)
        self.add_on_set_parameters_callback(self._check_parameters)

        self.lab = Lab(LabConfig(render=False, tactile=False))
        self.out = {topic: raw_publisher(self, topic) for topic in (
            t.JOINT_STATES, t.EE_POSE, t.GRIPPER_STATES, t.PHYSICS_STATE, t.GROUND_TRUTH, t.CLOCK)}
        self.pending_pose: np.ndarray | None = None
        self.pending_width: float | None = None
        raw_subscription(self, t.GOAL_POSE, self._on_goal_pose)
        raw_subscription(self, t.GOAL_WIDTH, self._on_goal_width)
        self.create_service(Trigger, t.RESET_SERVICE, self._on_reset)
        self.sim_ns = 0
        self._reset()
        self.create_timer(0.1 if self.config.real_time else 0.0, self._step)
        self.get_logger().info(f"{self.config.task} seed {self.config.seed}, pad {self.config.pad}, "
                               f"{'real time' if self.config.real_time else 'as fast as possible with /clock'}")

    def _check_parameters(self, params) -> SetParametersResult:
        values = {p.name: p.value for p in params}
        try:
            check_episode(values.get("task", self.config.task), values.get("pad", self.config.pad))
        except ValueError as error:
            return SetParametersResult(successful=False, reason=str(error))
        for name, value in values.items():
            if hasattr(self.config, name):
                setattr(self.config, name, value)
        return SetParametersResult(successful=True)

    def _on_goal_pose(self, data: bytes) -> None:
        self.pending_pose = msg.pose_position(msg.deserialize(data, t.TYPES[t.GOAL_POSE]))

    def _on_goal_width(self, data: bytes) -> None:
        self.pending_width = msg.deserialize(data, t.TYPES[t.GOAL_WIDTH]).data

    def _on_reset(self, request, response):
        self._reset()
        response.success, response.message = True, f"reset to {self.config.task} seed {self.config.seed}"
        return response

    def _reset(self) -> None:
        cfg = self.config
        self.obs = self.lab.reset(cfg.task, cfg.seed, pad=cfg.pad)
        self.goal = self.lab.goal.copy()  # hold the start pose until a goal arrives
        self.pending_pose = self.pending_width = None
        self.info = {"step": 0, "success": False, "unrecoverable": False, "done": False, "reason": ""}
        self._publish()

    def _step(self) -> None:
        if self.info["done"]:
            if self.config.auto_reset:
                self.config.seed += 1
                self._reset()
            return
        goal = self.goal.copy()
        if self.pending_pose is not None:
            goal[:3] = self.pending_pose
        if self.pending_width is not None:
            goal[3] = self.pending_width
        try:
            goal = self.lab.check_goal(goal)
        except ValueError as error:
            self.get_logger().warning(f"goal rejected, holding the last one: {error}", throttle_duration_sec=1.0)
            goal = self.goal
        self.pending_pose = self.pending_width = None
        self.obs, self.info = self.lab.step(goal)
        self.goal = self.info["goal"]
        if self.info["goal_clamped"]:
            self.get_logger().warning(f"goal {np.round(goal, 3).tolist()} outside the workspace, clamped to "
                                      f"{np.round(self.goal, 3).tolist()}", throttle_duration_sec=1.0)
        self._publish()
        if self.info["done"]:
            self.get_logger().info(f"episode {self.config.seed} done after {self.info['step']} steps: "
                                   f"{self.info['reason']}")

    def _publish(self) -> None:
        if self.config.real_time:
            ns = now_ns(self)
        else:
            self.sim_ns += STEP_NS
            ns = self.sim_ns
            self.out[t.CLOCK].publish(msg.clock(ns))
        cfg = self.config
        episode = {"task": cfg.task, "seed": cfg.seed, "pad": cfg.pad, "step": self.info["step"]}
        pairs = lm.state_messages(ns, self.obs) + [lm.physics_state_message(ns, self.lab.physics_state(), episode)]
        pairs.append((t.GROUND_TRUTH, msg.json_string({
            **episode, "stamp_ns": ns, **{k: self.info[k] for k in ("success", "unrecoverable", "done", "reason")},
            "state": self.lab.privileged_state()})))
        for topic, data in pairs:
            self.out[topic].publish(data)

    def destroy_node(self) -> None:
        self.lab.close()
        super().destroy_node()


def main(args=None) -> int:
    return run(SimNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
