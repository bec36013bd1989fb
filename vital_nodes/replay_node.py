"""replay_node: plays an episode bag onto its topics with the recorded timing, like `ros2 bag play`.

``rate`` scales time (2.0 = twice as fast), ``loop`` starts over at the end, ``topics`` selects
topics (empty: all), ``clock`` publishes /clock from the bag's time. ``mode:=goals`` plays only the
recorded goals into a live sim_node to re-execute the demonstration: first it sets that node's task,
seed and pad parameters to the bag's (``sim_node``: its name) and calls /sim/reset, so no manual
set-up is needed; a lockstep sim (real_time:=false) then steps once per recorded goal. The CDR bytes
are published unchanged. Exits at the end unless looping.
"""

from __future__ import annotations

import time
from pathlib import Path

import rclpy
from rclpy.duration import Duration
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from std_srvs.srv import Trigger

from vital.io import bags
from vital.io import messages as msg
from vital.io import topics as t

from .ros import LabNode, describe, raw_publisher, relative, run

REPLAY_DEPTH = 200
MODES = {"topics": None, "goals": (t.GOAL_POSE, t.GOAL_WIDTH)}


class ReplayNode(LabNode):
    def __init__(self) -> None:
        super().__init__("replay_node")
        self.declare_parameter("bag", "", describe("episode bag folder to play"))
        self.declare_parameter("rate", 1.0, describe("time scale (2.0: twice as fast)", low=0.01, high=100.0))
        self.declare_parameter("loop", False, describe("start over at the end"))
        self.declare_parameter("topics", [""], describe("topics to play (empty: all)"))
        self.declare_parameter("clock", False, describe("publish /clock from the bag's time"))
        self.declare_parameter("mode", "topics", describe(
            "topics: play the bag; goals: reset sim_node to the bag's episode and play its goals"))
        self.declare_parameter("sim_node", "sim_node", describe("name of the sim node that goals mode resets"))
        self.declare_parameter("wait", 10.0, describe(
            "s to wait for the sim's services or for subscribers", low=0.0, high=3600.0))
        self.declare_parameter("wait_for_subscribers", 0, describe(
            "topics mode: start once every topic has this many subscribers (0: at once)", low=0, high=1000))
        self.declare_parameter("start_delay", 1.0, describe(
            "topics mode: s between finding the subscribers and the first message, for DDS discovery to finish "
            "on the subscribers' side too (what a volatile reader has not matched yet it never gets)",
            low=0.0, high=600.0))
        p = lambda name: self.get_parameter(name).value  # noqa: E731
        bag, self.rate, self.loop, mode = Path(p("bag")), p("rate"), p("loop"), p("mode")
        if mode not in MODES:
            raise ValueError(f"replay_node: unknown mode {mode!r}; valid: {', '.join(MODES)}")
        if self.rate <= 0:
            raise ValueError(f"replay_node: rate must be positive, got {self.rate}")
        selected = MODES[mode] or tuple(topic for topic in p("topics") if topic)
        # an unfinished or damaged bag: a ValueError naming it (one line, exit 2)
        facts, self.messages = bags.read_episode(bag, selected or None)
        if not self.messages:
            raise ValueError(f"replay_node: bag {bag} has no messages on {list(selected) or 'any topic'}")
        # deep histories: a replay publishes in bursts (faster than recorded, or catching up after a stall),
        # and a reliable keep-last writer overwrites what its readers have not acknowledged yet
        self.out = {topic: raw_publisher(self, topic, depth=max(REPLAY_DEPTH, t.QOS[topic].depth))
                    for topic in {m[0] for m in self.messages}}
        self.clock = raw_publisher(self, t.CLOCK) if p("clock") else None
        if mode == "goals":
            self._reset_sim(p("sim_node"), facts, p("wait"))
        elif p("wait_for_subscribers") > 0:
            self._wait_for_subscribers(p("wait_for_subscribers"), p("wait"), "subscribers")
        self.get_logger().info(f"playing {len(self.messages)} messages of {bag} ({facts.get('task')} seed "
                               f"{facts.get('seed')}) at rate {self.rate}")
        # goals mode has matched the sim (it waits for the first goal)
        self.delay_ns = 0 if mode == "goals" else int(p("start_delay") * 1e9)
        self._restart()
        self.create_timer(0.002, self._play)

    def _reset_sim(self, sim_node: str, facts: dict, wait: float) -> None:
        """Set the sim's episode to the bag's (one atomic parameter change) and reset it."""
        try:
            episode = [Parameter("task", value=facts["task"]), Parameter("seed", value=int(facts["seed"])),
                       Parameter("pad", value=facts.get("pad", "train"))]
        except (KeyError, ValueError) as error:
            raise ValueError(f"replay_node: bag custom_data lacks a task and integer seed ({error})") from None
        params = AsyncParameterClient(self, sim_node)
        reset = self.create_client(Trigger, relative(t.RESET_SERVICE))
        if not (params.wait_for_services(timeout_sec=wait) and reset.wait_for_service(timeout_sec=wait)):
            raise ValueError(f"replay_node: no {sim_node} with {t.RESET_SERVICE} answered within {wait} s")
        self._wait_for_subscribers(1, wait, sim_node)  # the first goal must reach the sim, which waits for it
        result = self._call(params.set_parameters_atomically(episode), wait).result
        if not result.successful:
            raise ValueError(f"replay_node: {sim_node} refused the bag's episode: {result.reason}")
        self.get_logger().info(self._call(reset.call_async(Trigger.Request()), wait).message)

    def _wait_for_subscribers(self, count: int, wait: float, who: str) -> None:
        deadline = time.monotonic() + wait
        while any(pub.get_subscription_count() < count for pub in self.out.values()):
            if time.monotonic() > deadline:
                raise ValueError(f"replay_node: {who} did not subscribe to {', '.join(self.out)} within {wait} s")
            rclpy.spin_once(self, timeout_sec=0.05)

    def _call(self, future, wait: float):
        rclpy.spin_until_future_complete(self, future, timeout_sec=wait)
        if not future.done():
            raise ValueError(f"replay_node: the sim did not answer within {wait} s")
        return future.result()

    def _restart(self) -> None:
        self.index = 0
        self.wall_start = time.monotonic_ns() + self.delay_ns
        self.bag_start = self.messages[0][1]

    def _play(self) -> None:
        elapsed = (time.monotonic_ns() - self.wall_start) * self.rate
        while self.index < len(self.messages) and self.messages[self.index][1] - self.bag_start <= elapsed:
            topic, ns, data = self.messages[self.index]
            if self.clock is not None:
                self.clock.publish(msg.clock(ns))
            self.out[topic].publish(data)
            self.index += 1
        if self.index == len(self.messages):
            if self.loop:
                self._restart()
            elif elapsed > self.messages[-1][1] - self.bag_start + 1e9 * self.rate:
                # a second on, and once every reliable subscriber has acknowledged what it was sent
                for publisher in self.out.values():
                    publisher.wait_for_all_acked(Duration(seconds=10))
                self.get_logger().info("done")
                raise SystemExit(0)


def main(args=None) -> int:
    return run(ReplayNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
