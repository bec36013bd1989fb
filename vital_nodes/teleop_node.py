"""teleop_node: VR-style teleoperation onto the franka_ros2-like goal topics.

``operator``: scripted (default; fed the sim's ground truth, one goal per sim step), keyboard (in
this terminal), or vr (a WebSocket server on ``vr_port`` that also serves a WebXR page; protocol in
vital_nodes.teleop). The clutch
mapping turns controller motion into goals; the episode buttons go to /teleop/episode_event for the
recorder. Keyboard and VR sample at ``rate_hz`` once the first EE pose has arrived.

The scripted operator presses "start" on the sim's first state, and an event sent before the
recorder's subscription has matched is lost (events are volatile: a restarted recorder must not
replay an old "start"). With ``wait_for_nodes`` (bringup: the recorder) it subscribes to the ground
truth only once those nodes subscribe to its events and, for a recorder, once the recorder's status
says it has discovered teleop's publishers (vital_nodes.ros.SubscriberWait), so a sim waiting for
teleop_node holds its first state until then.
"""

from __future__ import annotations

import json
import sys
import termios
import tty


from vital.io import lab_messages as lm
from vital.io import messages as msg
from vital_nodes import teleop
from vital.io import topics as t

from .ros import LabNode, SubscriberWait, describe, now_ns, raw_publisher, raw_subscription, run

OPERATORS = ("scripted", "keyboard", "vr")


class TeleopNode(LabNode):
    def __init__(self) -> None:
        super().__init__("teleop_node")
        self.declare_parameter("operator", "scripted", describe(f"{', '.join(OPERATORS)}"))
        self.declare_parameter("rate_hz", 10.0, describe("keyboard and VR: goal rate, Hz", low=0.1, high=100.0))
        self.declare_parameter("scale", 1.0, describe("controller motion to arm motion", low=0.01, high=100.0))
        self.declare_parameter("vr_host", "127.0.0.1", describe("VR: address the WebSocket and WebXR page listen on"))
        self.declare_parameter("vr_port", 8765, describe("VR: port", low=1, high=65535))
        self.declare_parameter("vr_certfile", "", describe(
            "VR: TLS certificate (with vr_keyfile: HTTPS / WSS, which WebXR needs)"))
        self.declare_parameter("vr_keyfile", "", describe("VR: TLS key"))
        self.declare_parameter("vr_tls", True, describe(
            "VR: HTTPS / WSS (WebXR needs it off localhost); without vr_certfile a self-signed certificate is "
            "made on first start and kept in ~/.config/vital/vr"))
        self.declare_parameter("vr_deadman_s", teleop.DEADMAN_S, describe(
            "VR: the clutch releases (the arm holds) after this long without a valid message", low=0.05, high=5.0))
        self.declare_parameter("vr_max_jump_m", teleop.MAX_JUMP_M, describe(
            "VR: a controller move beyond this between two messages is refused", low=0.001, high=1.0))
        self.declare_parameter("vr_max_rate_hz", teleop.MAX_RATE_HZ, describe(
            "VR: messages beyond this many a second are refused", low=1.0, high=10000.0))
        self.declare_parameter("wait_for_nodes", [""], describe(
            "scripted: nodes that must subscribe to the episode events before the operator follows the sim"))
        self.operator = self.get_parameter("operator").value
        if self.operator not in OPERATORS:
            raise ValueError(f"teleop_node: unknown operator {self.operator!r}; valid: {', '.join(OPERATORS)}")
        self.scale = self.get_parameter("scale").value
        self.out = {topic: raw_publisher(self, topic) for topic in (t.GOAL_POSE, t.GOAL_WIDTH, t.TELEOP_EVENTS)}
        self.clutch: teleop.Clutch | None = None
        self.terminal = None
        if self.operator == "scripted":
            self.source = teleop.ScriptedSource()
            self.wait = SubscriberWait(self, self.get_parameter("wait_for_nodes").value, self.out.values())
            if self.wait.pending:
                self.wait_timer = self.create_timer(0.1, self._follow_once_subscribed)
            else:
                raw_subscription(self, t.GROUND_TRUTH, self._on_truth)
        else:
            if self.operator == "keyboard":
                self.source = teleop.KeyboardSource()
                if sys.stdin.isatty():  # keys without Enter; restored in destroy_node
                    self.terminal = termios.tcgetattr(sys.stdin)
                    tty.setcbreak(sys.stdin)
                self.get_logger().info(teleop.KEY_HELP)
            else:
                p = lambda name: self.get_parameter(name).value  # noqa: E731
                self.source = teleop.VrSource(p("vr_host"), p("vr_port"), p("vr_certfile"), p("vr_keyfile"),
                                              deadman_s=p("vr_deadman_s"), max_jump_m=p("vr_max_jump_m"),
                                              max_rate_hz=p("vr_max_rate_hz"), tls=p("vr_tls"))
                self.get_logger().info(f"VR controller WebSocket and WebXR page at {self.source.url}")
                if self.source.token:  # a headset on the LAN: scan rather than type the token
                    self.get_logger().info("the same address as a QR code:\n" + teleop.qr_text(self.source.url))
                raw_subscription(self, t.RECORDER_STATUS, self._on_recorder_status)
            self.ee = None
            raw_subscription(self, t.EE_POSE, self._on_ee_pose)
            self.create_timer(1.0 / self.get_parameter("rate_hz").value, self._tick)

    def _follow_once_subscribed(self) -> None:
        events = self.out[t.TELEOP_EVENTS]
        waiting_for = self.wait.update()
        if waiting_for:
            self.get_logger().info(f"waiting for {', '.join(sorted(waiting_for))} to subscribe to "
                                   f"{events.topic_name}", throttle_duration_sec=5.0)
            return
        self.destroy_timer(self.wait_timer)
        self.get_logger().info(f"all nodes waited for subscribe to {events.topic_name}: following the sim")
        raw_subscription(self, t.GROUND_TRUTH, self._on_truth)

    def _on_truth(self, data: bytes) -> None:
        truth = lm.ground_truth_from_message(data)  # a bad one is counted (vital_nodes.ros.BadInput): the next step brings another
        if self.clutch is None or truth["step"] == 0:
            self.clutch = teleop.Clutch(truth["state"]["goal"], scale=1.0)
        self._apply(self.source.sample(truth))

    def _on_recorder_status(self, data: bytes) -> None:
        text = msg.deserialize(data, t.TYPES[t.RECORDER_STATUS]).data
        try:
            state = json.loads(text)["state"]
        except (ValueError, KeyError, TypeError, RecursionError):
            state = None
        if not isinstance(state, str):
            raise msg.BadMessage("not a recorder status (JSON with a state)", repr(text[:60]))
        self.source.recording = state

    def _on_ee_pose(self, data: bytes) -> None:
        self.ee = lm.ee_position(msg.deserialize(data, t.TYPES[t.EE_POSE]))

    def _tick(self) -> None:
        if self.ee is None:
            return  # no robot yet: nothing to anchor the clutch to
        if self.clutch is None:
            self.clutch = teleop.Clutch([*self.ee, 0.08], scale=self.scale)
        self._apply(self.source.sample())

    def _apply(self, sample: teleop.ControllerSample) -> None:
        engaged_before = self.clutch.anchor is not None
        goal = self.clutch.update(sample)
        if isinstance(self.source, teleop.VrSource):
            self.source.goal, self.source.engaged = goal.tolist(), self.clutch.anchor is not None
        # events first: a recorder told "start" then records the goal sent with it
        for button in sample.buttons:
            self.get_logger().info(f"episode event: {teleop.EVENTS[button]}")
            self.out[t.TELEOP_EVENTS].publish(msg.string(teleop.EVENTS[button]))
        if sample.clutch or engaged_before:
            for topic, data in lm.goal_messages(now_ns(self), goal):
                self.out[topic].publish(data)

    def destroy_node(self) -> None:
        if self.terminal is not None:
            termios.tcsetattr(sys.stdin, termios.TCSADRAIN, self.terminal)
        if isinstance(self.source, teleop.VrSource):
            self.source.close()
        super().destroy_node()


def main(args=None) -> int:
    return run(TeleopNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
