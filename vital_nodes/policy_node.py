"""policy_node: a trained ACT or Diffusion Policy driving the arm, in place of teleop_node.

Subscribes to the sensors its checkpoint's modality uses (JPEG camera streams as recorded, the
GelSight map, EE pose and gripper), runs a 10 Hz timer, and publishes goals on the same topics as
teleop_node. Goals get optional Gaussian noise (``noise_std``, m; the paper's evaluation: 0.0025),
are clamped to the workspace and gripper range, and are never NaN. When a needed stream is missing
or older than ``stale_after`` s the node holds the current pose, warns once, and resumes when the
data returns, re-planning from the fresh data (the policy is reset). ``~/reset``
(std_srvs/Trigger) starts a new episode (clears ensembling / queues).

The node starts disabled and commands nothing until ``~/enable`` (std_srvs/SetBool) is called with
true, or ``autostart:=true`` (scripts, tests); enabling starts the policy afresh, and disabling
sends one goal at the arm's current pose (the controller holds it) and then nothing. A policy that executes
queued chunks (DP: 8 of 20) plans the next one ``plan_ahead`` ticks before the queue runs out, on
a worker thread, and skips the goals for the ticks that have passed (`vital.models.policies.chunking`),
so that no tick waits for a whole re-plan; 0 re-plans in the tick that needs it, as `vital eval`
does by default. ACT's temporal ensembling needs a chunk every tick and does not plan ahead.
With ``observation_log`` (a folder), each policy step is saved there as step_NNNN.npz: what the
policy was given and returned, and which messages that came from (for tests and debugging).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from std_srvs.srv import SetBool, Trigger

from sim_bridge import LabConfig
from sim_bridge.lab import GRIPPER_MAX
from vital.io import lab_messages as lm
from vital.io import messages as msg
from vital.io import topics as t
from vital.training.train import load_policy

from .ros import LabNode, bad_input, describe, now_ns, raw_publisher, raw_subscription, run


class PolicyNode(LabNode):
    def __init__(self) -> None:
        super().__init__("policy_node")
        self.declare_parameter("policy", "", describe("`vital train` checkpoint to deploy (required)"))
        self.declare_parameter("noise_std", 0.0, describe(
            "std (m) of Gaussian noise on the goal positions (the paper's evaluation: 0.0025)", low=0.0, high=0.05))
        self.declare_parameter("rate_hz", 10.0, describe("control rate, Hz", low=0.1, high=100.0))
        self.declare_parameter("stale_after", 0.3, describe(
            "s without a message after which a stream counts as missing (the arm holds)", low=0.01, high=10.0))
        self.declare_parameter("seed", 0, describe(
            "seed of the goal noise and of Diffusion Policy's sampling noise", low=0, high=2**31 - 1))
        self.declare_parameter("threads", 1, describe(
            "torch threads (one is fastest beside the simulator on 2 cores)", low=1, high=256))
        self.declare_parameter("plan_ahead", 2, describe(
            "ticks ahead that a chunk-queueing policy (DP) plans its next chunk on a worker thread", low=0, high=100))
        self.declare_parameter("observation_log", "", describe(
            "folder for step_NNNN.npz of each policy step (empty: none)"))
        self.declare_parameter("device", "auto", describe("auto | cpu | cuda | cuda:N (auto: CUDA when available)"))
        self.declare_parameter("overrides", [""], describe(
            "key=value deployment settings of the checkpoint, as `vital eval --set`"))
        self.declare_parameter("autostart", False, describe(
            "command the arm from the start, without a call to ~/enable"))
        p = lambda name: self.get_parameter(name).value  # noqa: E731
        if not p("policy"):
            raise ValueError("policy_node: the policy parameter (a `vital train` checkpoint) is required")
        if p("noise_std") < 0 or p("rate_hz") <= 0 or p("stale_after") <= 0:
            raise ValueError("policy_node: noise_std must be >= 0, rate_hz and stale_after > 0")
        torch.set_num_threads(p("threads"))
        self.policy = load_policy(p("policy"), device=p("device"), overrides=[x for x in p("overrides") if x])
        if self.policy.chunks is not None:
            self.policy.plan_ahead(p("plan_ahead"), background=True)
        cfg = self.policy.config
        self.noise_std, self.stale_after = p("noise_std"), p("stale_after")
        self.rng = np.random.default_rng(p("seed"))  # the goal noise
        torch.manual_seed(p("seed"))  # DP's sampling noise
        self.observation_log = Path(p("observation_log")) if p("observation_log") else None
        if self.observation_log:
            self.observation_log.mkdir(parents=True, exist_ok=True)
        self.logged_steps = 0
        self.steps_since_reset = 0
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
        if cfg.objects:  # a state policy: only a simulated lab publishes these
            streams.append(t.OBJECT_POSES)
        self.streams = streams
        for topic in streams:
            raw_subscription(self, topic, lambda data, topic=topic: self._on_message(topic, data))
        self.out = {topic: raw_publisher(self, topic) for topic in (t.GOAL_POSE, t.GOAL_WIDTH)}
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.create_service(SetBool, "~/enable", self._on_enable)
        self.enabled = p("autostart")
        self.holding, self._reported = True, []  # hold until every stream has arrived
        self.create_timer(1.0 / p("rate_hz"), self._step)
        ahead = f", planning {p('plan_ahead')} ticks ahead" if self.policy.chunks is not None else ""
        settings = " ".join(f"{k}={getattr(cfg, k)}" for k in cfg.DEPLOYMENT_FIELDS)
        self.get_logger().info(f"{self.policy.name} ({cfg.modality}, {settings}) from {p('policy')} on "
                               f"{self.policy.device}, noise {self.noise_std} m{ahead}, listening to {len(streams)} streams")
        if not self.enabled:
            self.get_logger().info(f"disabled: commanding nothing until {self.resolve_service_name('~/enable')} "
                                   f"(std_srvs/SetBool) is called with true")

    def _on_message(self, topic: str, data: bytes) -> None:
        # bytes that are not the topic's CDR, or a non-finite arm state, are dropped and counted
        # (vital_nodes.ros.BadInput); frames are decoded, and checked, only when a tick uses them
        message = msg.deserialize(data, t.TYPES[topic])
        if topic in lm.ARM_STATE_READERS:
            lm.ARM_STATE_READERS[topic](message)
        self.latest[topic] = (time.monotonic(), message)

    def _on_reset(self, request, response):
        self._reset_policy()
        response.success, response.message = True, "policy reset for a new episode"
        return response

    def _on_enable(self, request, response):
        if request.data and not self.enabled:
            self.enabled, self.holding = True, True  # the next tick starts the policy afresh
            response.message = "enabled: the policy commands the arm"
        elif not request.data and self.enabled:
            self.enabled = False
            if t.EE_POSE in self.latest and t.GRIPPER_STATES in self.latest:
                self._publish(self._observation_state())  # hold where the arm is
            response.message = "disabled: holding the arm's pose, commanding nothing"
        else:
            response.message = f"already {'enabled' if self.enabled else 'disabled'}"
        self.get_logger().info(response.message)
        response.success = True
        return response

    def _reset_policy(self) -> None:
        self.policy.reset()
        self.steps_since_reset = 0

    def _missing(self) -> list[str]:
        now = time.monotonic()
        return [topic for topic in self.streams
                if topic not in self.latest or now - self.latest[topic][0] > self.stale_after]

    def _observation(self) -> dict:
        cfg = self.policy.config
        latest = {topic: message for topic, (_, message) in self.latest.items()}
        return lm.observation_from_messages(latest, cfg.cameras if cfg.uses_vision else (), cfg.uses_tactile,
                                            cfg.objects)

    def _step(self) -> None:
        if not self.enabled:
            return
        missing = self._missing()
        if missing:
            if t.EE_POSE in self.latest and t.GRIPPER_STATES in self.latest:
                self._publish(self._observation_state())  # hold where the arm is
            if not self.holding or missing != self._reported:
                self.get_logger().warning(f"holding: no recent data on {', '.join(missing)}")
                self.holding, self._reported = True, missing
            return
        if self.holding:  # start afresh: queued or ensembled goals were planned before the gap
            self.get_logger().info("every sensor stream is live; resuming the policy")
            self.holding, self._reported = False, []
            self._reset_policy()
        try:
            obs = self._observation()
        except ValueError as error:  # an undecodable frame (BadMessage), say: hold this tick, act on the next
            bad_input(self).record(getattr(error, "topic", None) or "observation", error)
            self._publish(self._observation_state())
            return
        action = np.asarray(self.policy.select_action(obs), dtype=float)
        goal = action.copy()
        if self.noise_std > 0:
            goal[:3] += self.rng.normal(0.0, self.noise_std, 3)
        if not np.all(np.isfinite(goal)):
            self.get_logger().error(f"policy produced a non-finite goal {goal.tolist()}; holding", throttle_duration_sec=1.0)
            goal = self._observation_state()
        goal_ns = self._publish(goal)
        if self.observation_log:
            self._log_step(obs, action, goal_ns)
        self.steps_since_reset += 1

    def _observation_state(self) -> np.ndarray:
        obs = lm.observation_from_messages({topic: self.latest[topic][1] for topic in (t.EE_POSE, t.GRIPPER_STATES)})
        return np.array([*obs["ee_pos"], obs["gripper_width"]])

    def _publish(self, goal: np.ndarray) -> int:
        """The goal, clamped, on the goal topics; returns its stamp."""
        ns = now_ns(self)
        for topic, data in lm.goal_messages(ns, np.clip(goal, self.low, self.high)):
            self.out[topic].publish(data)
        return ns

    def _log_step(self, obs: dict, action: np.ndarray, goal_ns: int) -> None:
        """step_NNNN.npz: the observation as decoded (images as image_<camera>), the header stamps of
        the messages it came from (stamps_ns, in the order of streams), the policy's action before
        noise and clamping, the stamp of the goal published for it, and the policy's steps since it
        was last reset (0: this step started afresh, after a hold or ``~/reset``)."""
        arrays = {key: value for key, value in obs.items() if key != "images"}
        images = {f"image_{camera}": image for camera, image in obs.get("images", {}).items()}
        stamps = [msg.stamp_ns(self.latest[topic][1].header) for topic in self.streams]
        np.savez(self.observation_log / f"step_{self.logged_steps:04d}.npz", **arrays, **images, action=action,
                 goal_stamp_ns=goal_ns, streams=np.array(self.streams), stamps_ns=np.array(stamps),
                 steps_since_reset=self.steps_since_reset)
        self.logged_steps += 1


def main(args=None) -> int:
    return run(PolicyNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
