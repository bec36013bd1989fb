"""sim_node: the Panda in MuJoCo with the Cartesian impedance controller, as a driver would expose it.

Publishes joint states, EE pose, finger states and /tf (the links the joints move) each 10 Hz step,
the latched /tf_static and /robot_description (URDF) at each episode's start, plus the physics state for the
camera and GelSight mirrors, the ground truth (JSON) for the scripted operator and the task's object
poses (sim-only /sim/object_poses, a PoseArray that the recorder records). Holds its goal until a
new one arrives. A goal is an equilibrium pose plus a gripper width. After a success the episode goes
on for the task's ``record_after_success`` steps (the hand letting go of a stack) before the ground
truth says done, so a recording ends as `vital collect`'s do; success and reason hold from the outcome.

real_time:=true (default) steps every 100 ms of wall time with the latest goal, on a schedule: a
step the machine made late is followed by the ones it missed, so that the sim keeps wall time's pace
(a timer alone drops the ticks it misses); more than ``MAX_BEHIND_S`` behind, it skips ahead and
says so. real_time:=false
steps in lockstep with its commander, as fast as the commander answers, and publishes /clock
(+100 ms a step) for use_sim_time: each published state waits for one goal (pose and width; queued
in order, so a replayed goal stream re-executes step for step) or for ``goal_timeout`` seconds, then
the sim steps, holding the last goal if none came; after an episode's last state that goal starts
the next episode (auto_reset). ``wait_for_nodes`` (bringup: the rest of its graph) holds the first
state until each named node has subscribed to one of the sim's topics (a recorder: until its status
also names the sim as a publisher it has discovered of each topic it records; ros.SubscriberWait), so
that no camera, GelSight or recorder that starts late misses the start of the first episode.
/sim/reset (std_srvs/Trigger) restarts the episode named by the task, seed and pad parameters, which
can be set at run time (ros2 param set, or a SetParameters call).
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from std_srvs.srv import Trigger

from sim_bridge import TASKS, Lab, LabConfig, RecordingEnd
from sim_bridge.gelsight import make_pad
from vital.io import lab_messages as lm
from vital.io import messages as msg
from vital.io import topics as t

from .ros import LabNode, SubscriberWait, describe, now_ns, raw_publisher, raw_subscription, relative, run

STEP_NS = 1_000_000_000 // LabConfig.control_hz  # a step per goal: 100 ms at 10 Hz
TICK_S = 0.02  # how often real time checks its schedule: a step is due at most this late
MAX_BEHIND_S = 1.0  # further behind (a stalled machine): skip the missed steps rather than race through them


def check_episode(task: str, pad: str) -> None:
    if task not in TASKS:
        raise ValueError(f"sim_node: unknown task {task!r}; valid tasks: {', '.join(TASKS)}")
    make_pad(pad)  # ValueError naming the valid pads


@dataclass
class SimConfig:
    """task, seed and gel pad of the episode; real_time: 10 Hz wall-clock steps (else lockstep with
    the commander, with /clock); goal_timeout: lockstep's wait for a goal (wall seconds);
    auto_reset: start the next seed when an episode ends."""

    task: str
    seed: int
    pad: str
    real_time: bool
    goal_timeout: float
    auto_reset: bool

    def __post_init__(self) -> None:
        check_episode(self.task, self.pad)
        if self.goal_timeout <= 0:
            raise ValueError(f"sim_node: goal_timeout must be positive (seconds), got {self.goal_timeout}")


class SimNode(LabNode):
    def __init__(self) -> None:
        super().__init__("sim_node")
        self.declare_parameter("task", "usb_plug", describe(
            f"task of the episode: {', '.join(TASKS)} (takes effect at the next reset)", runtime=True))
        self.declare_parameter("seed", 0, describe(
            "seed of the episode (takes effect at the next reset)", low=0, high=2**31 - 1, runtime=True))
        self.declare_parameter("pad", "train", describe(
            "gel pad of the episode: train or test (takes effect at the next reset)", runtime=True))
        self.declare_parameter("real_time", True, describe(
            "step every 100 ms of wall time (false: lockstep with the commander, with /clock)"))
        self.declare_parameter("goal_timeout", 1.0, describe(
            "lockstep: wall s to wait for a goal before stepping with the last one", low=0.001, high=3600.0))
        self.declare_parameter("auto_reset", False, describe("start the next seed when an episode ends", runtime=True))
        self.declare_parameter("wait_for_nodes", [""], describe(
            "nodes that must subscribe before the first state is published"))
        p = lambda name: self.get_parameter(name).value  # noqa: E731
        self.config = SimConfig(p("task"), p("seed"), p("pad"), p("real_time"), p("goal_timeout"), p("auto_reset"))
        self.add_on_set_parameters_callback(self._check_parameters)

        self.lab = Lab(LabConfig(render=False, tactile=False))
        self.out = {topic: raw_publisher(self, topic) for topic in (
            t.JOINT_STATES, t.EE_POSE, t.GRIPPER_STATES, t.TF, t.TF_STATIC, t.ROBOT_DESCRIPTION, t.PHYSICS_STATE,
            t.GROUND_TRUTH, t.OBJECT_POSES, t.CLOCK)}
        # goals not yet stepped: real time keeps the latest, lockstep all of them in order
        queue = 1 if self.config.real_time else None
        self.poses: deque[np.ndarray] = deque(maxlen=queue)
        self.widths: deque[float] = deque(maxlen=queue)
        raw_subscription(self, t.GOAL_POSE, self._on_goal_pose)
        raw_subscription(self, t.GOAL_WIDTH, self._on_goal_width)
        self.create_service(Trigger, relative(t.RESET_SERVICE), self._on_reset)
        self.sim_ns = 0
        self.wait = SubscriberWait(self, p("wait_for_nodes"), self.out.values())
        self.waiting_for = self.wait.pending  # emptied by self.wait.update()
        self._reset()
        # real time steps on its schedule (checked here); lockstep steps when a goal completes (in the
        # width callback) and checks the timeout here
        self.due: float | None = None  # monotonic time the next real-time step is due
        self.create_timer(TICK_S if self.config.real_time else min(0.05, self.config.goal_timeout), self._tick)
        self.get_logger().info(f"{self.config.task} seed {self.config.seed}, pad {self.config.pad}, "
                               f"{'real time' if self.config.real_time else 'lockstep with its commander, with /clock'}")

    def _check_parameters(self, params) -> SetParametersResult:
        """Runtime changes of the episode's task, seed and pad (the others are read-only)."""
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
        self.poses.append(lm.goal_position(msg.deserialize(data, t.TYPES[t.GOAL_POSE])))
        self._step_if_lockstep_goal()

    def _on_goal_width(self, data: bytes) -> None:
        self.widths.append(lm.width_from_goal(msg.deserialize(data, t.TYPES[t.GOAL_WIDTH])))
        self._step_if_lockstep_goal()

    def _step_if_lockstep_goal(self) -> None:
        if not self.config.real_time and not self.waiting_for and self.poses and self.widths:
            self._step()

    def _tick(self) -> None:
        if self.waiting_for:
            self._publish_once_subscribed()
        elif self.config.real_time:
            self._step_on_schedule()
        elif time.monotonic() - self.published_at >= self.config.goal_timeout:
            self._step()

    def _step_on_schedule(self) -> None:
        """Every step due by now, 100 ms of wall time apart from the first."""
        now = time.monotonic()
        if self.due is None:
            self.due = now + STEP_NS / 1e9  # the first state went out when the sim started or reset
        if now - self.due > MAX_BEHIND_S:
            self.get_logger().warning(f"{now - self.due:.1f} s behind real time (the machine was busy): "
                                      "skipping the steps missed", throttle_duration_sec=10.0)
            self.due = now
        while now >= self.due:
            self._step()
            self.due += STEP_NS / 1e9

    def _on_reset(self, request, response):
        self._reset()
        response.success, response.message = True, f"reset to {self.config.task} seed {self.config.seed}"
        return response

    def _reset(self) -> None:
        cfg = self.config
        self.obs = self.lab.reset(cfg.task, cfg.seed, pad=cfg.pad)
        self.goal = self.lab.goal.copy()  # hold the start pose until a goal arrives
        self.poses.clear()
        self.widths.clear()
        self.info = {"step": 0, "success": False, "unrecoverable": False, "done": False, "reason": ""}
        self.end = RecordingEnd(self.lab.task)
        if not self.waiting_for:
            self._publish()

    def _publish_once_subscribed(self) -> None:
        self.waiting_for = self.wait.update()
        if self.waiting_for:
            self.get_logger().info(f"waiting for {', '.join(sorted(self.waiting_for))} to subscribe",
                                   throttle_duration_sec=5.0)
        else:
            self.get_logger().info("all nodes waited for have subscribed: starting")
            self._publish()

    def _step(self) -> None:
        goal = self.goal.copy()
        if self.poses:
            goal[:3] = self.poses.popleft()
        if self.widths:
            goal[3] = self.widths.popleft()
        if self.info["done"]:
            if self.config.auto_reset:
                self.config.seed += 1
                self._reset()
            return
        try:
            goal = self.lab.check_goal(goal)
        except ValueError as error:
            self.get_logger().warning(f"goal rejected, holding the last one: {error}", throttle_duration_sec=1.0)
            goal = self.goal
        self.obs, info = self.lab.step(goal)
        self.goal = info["goal"]
        if info["goal_clamped"]:
            self.get_logger().warning(f"goal {np.round(goal, 3).tolist()} outside the workspace, clamped to "
                                      f"{np.round(self.goal, 3).tolist()}", throttle_duration_sec=1.0)
        if self.end.outcome is None and info["done"]:
            self.get_logger().info(f"episode {self.config.seed}: {info['reason']} at step {info['step']}")
        self.info = self.end.update(info)
        self._publish()
        if self.info["done"]:
            self.get_logger().info(f"episode {self.config.seed} done after {self.info['step']} steps")

    def _publish(self) -> None:
        if self.config.real_time:
            ns = now_ns(self)
        else:
            self.sim_ns += STEP_NS
            ns = self.sim_ns
            self.out[t.CLOCK].publish(msg.clock(ns))
        cfg = self.config
        episode = {"task": cfg.task, "seed": cfg.seed, "pad": cfg.pad, "step": self.info["step"]}
        truth = self.lab.privileged_state()
        pairs = lm.state_messages(ns, self.obs) + [lm.tf_message(ns, self.lab.moving_frames()),
                                                   lm.physics_state_message(ns, self.lab.physics_state(), episode),
                                                   lm.object_poses_message(ns, self.lab.task.name, truth["objects"])]
        if self.info["step"] == 0:  # latched: the frames no joint moves and the robot model, per episode
            pairs = lm.static_messages(ns, self.lab.static_frames(), self.lab.robot_description()) + pairs
        pairs.append((t.GROUND_TRUTH, msg.json_string({
            **episode, "stamp_ns": ns, **{k: self.info[k] for k in ("success", "unrecoverable", "done", "reason")},
            "state": truth})))
        for topic, data in pairs:
            self.out[topic].publish(data)
        self.published_at = time.monotonic()

    def destroy_node(self) -> None:
        self.lab.close()
        super().destroy_node()


def main(args=None) -> int:
    return run(SimNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
