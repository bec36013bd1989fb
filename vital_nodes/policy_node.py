"""policy_node: a trained ACT or Diffusion Policy driving the arm, in place of teleop_node.

Subscribes to the sensors its checkpoint's modality uses (JPEG camera streams as recorded, the
GelSight map, EE pose and gripper), runs a 10 Hz timer, and publishes goals on the same topics as
teleop_node. Goals get optional Gaussian noise (``noise_std``, m; the paper's evaluation: 0.0025),
are clamped to the workspace and gripper range, and are never NaN. When a needed stream is missing
or older than ``stale_after`` s the node holds the current pose, warns once, and resumes when the
data returns. ``~/reset`` (std_srvs/Trigger) starts a new episode (clears ensembling / queues).
"""

from __future__ import annotations

import time

import numpy as np
import torch
from rclpy.node import Node
from std_srvs.srv import Trigger

from sim_bridge import LabConfig
from sim_bridge.lab import GRIPPER_MAX
from vital import lab_messages as lm
from vital import messages as msg
from vital import topics as t
from vital.train import load_policy

from .ros import now_ns, raw_publisher, raw_subscription, run


class PolicyNode(Node):
    def __init__(self) -> None:
        super().__init__("policy_node")
        self.declare_parameter("policy", "")
        self.declare_parameter("noise_std", 0.0)
        self.declare_parameter("rate_hz", 10.0)
        self.declare_parameter("stale_after", 0.3)
        self.declare_parameter("seed", 0)
        self.declare_parameter("threads", 2)
        p = lambda name: self.get_parameter(name).value  # noqa: E731
        if not p("policy"):
            raise ValueError("policy_node: the policy parameter (a `vital train` checkpoint) is required")
        if p("noise_std") < 0 or p("rate_hz") <= 0 or p("stale_after") <= 0:
            raise ValueError("policy_node: noise_std must be >= 0, rate_hz and stale_after > 0")
        torch.set_num_threads(p("threads"))
        self.policy = load_policy(p("policy"))
        self.policy.reset()
        cfg = self.policy.config
        self.noise_std, self.stale_after = p("noise_std"), p("stale_after")
        self.rng = np.random.default_rng(p("seed"))
        workspace = LabConfig()
        self.low = np.array([*workspace.workspace_low, 0.0])
        self.high = np.array([*workspace.workspace_high, GRIPPER_MAX])

        # latest message per stream with its arrival time (monotonic s)
        self.latest: dict[str, tuple[float, object]] = {}
        streams = [t.EE_POSE, t.GRIPPER_STATES]
        if cfg.uses_vision:
            streams += [t.camera_compressed(c) for c in cfg.cameras]
        if cfg.uses_tactile:
            streams.append(t.TACTILE_STRAIN)
        self.streams = streams
        for topic in streams:
            raw_subscription(self, topic, lambda data, topic=topic: self._on_message(topic, data))
        self.out = {topic: raw_publisher(self, topic) for topic in (t.GOAL_POSE, t.GOAL_WIDTH)}
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.holding, self._reported = True, []  # hold until every stream has arrived
        self.create_timer(1.0 / p("rate_hz"), self._step)
        self.get_logger().info(f"{self.policy.name} ({cfg.modality}) from {p('policy')}, noise {self.noise_std} m, "
                               f"listening to {len(streams)} streams")

    def _on_message(self, topic: str, data: bytes) -> None:
        self.latest[topic] = (time.monotonic(), msg.deserialize(data, t.TYPES[topic]))

    def _on_reset(self, request, response):
        self.policy.reset()
        response.success, response.message = True, "policy reset for a new episode"
        return response

    def _missing(self) -> list[str]:
        now = time.monotonic()
        return [topic for topic in self.streams
                if topic not in self.latest or now - self.latest[topic][0] > self.stale_after]

    def _observation(self) -> dict:
        state = self._observation_state()
        obs = {"ee_pos": state[:3], "gripper_width": float(state[3])}
        cfg = self.policy.config
        if cfg.uses_vision:
            obs["images"] = {c: msg.compressed_to_array(self.latest[t.camera_compressed(c)][1]) for c in cfg.cameras}
        if cfg.uses_tactile:
            obs["tactile"] = msg.image_to_array(self.latest[t.TACTILE_STRAIN][1])
        return obs

    def _step(self) -> None:
        missing = self._missing()
        if missing:
            if t.EE_POSE in self.latest and t.GRIPPER_STATES in self.latest:
                self._publish(self._observation_state())  # hold where the arm is
            if not self.holding or missing != self._reported:
                self.get_logger().warning(f"holding: no recent data on {', '.join(missing)}")
                self.holding, self._reported = True, missing
            return
        if self.holding:
            self.get_logger().info("every sensor stream is live; resuming the policy")
            self.holding, self._reported = False, []
        goal = np.asarray(self.policy.select_action(self._observation()), dtype=float)
        if self.noise_std > 0:
            goal[:3] += self.rng.normal(0.0, self.noise_std, 3)
        if not np.all(np.isfinite(goal)):
            self.get_logger().error(f"policy produced a non-finite goal {goal.tolist()}; holding", throttle_duration_sec=1.0)
            goal = self._observation_state()
        self._publish(goal)

    def _observation_state(self) -> np.ndarray:
        pose, fingers = self.latest[t.EE_POSE][1], self.latest[t.GRIPPER_STATES][1]
        return np.array([*msg.pose_position(pose), float(np.sum(fingers.position))])

    def _publish(self, goal: np.ndarray) -> None:
        goal = np.clip(goal, self.low, self.high)
        for topic, data in lm.goal_messages(now_ns(self), goal):
            self.out[topic].publish(data)


def main(args=None) -> int:
    return run(PolicyNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
