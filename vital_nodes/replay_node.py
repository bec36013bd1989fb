"""replay_node: plays an episode bag onto its topics with the recorded timing, like `ros2 bag play`.

``rate`` scales time (2.0 = twice as fast), ``loop`` starts over at the end, ``topics`` selects
topics (empty: all), ``clock`` publishes /clock from the bag's time. ``mode:=goals`` plays only the
recorded goals, into a live sim_node started on the bag's task and seed, to re-execute the
demonstration. The CDR bytes are published unchanged. Exits at the end unless looping.
"""

from __future__ import annotations

import time
from pathlib import Path

from rclpy.node import Node

from vital import bags
from vital import messages as msg
from vital import topics as t

from .ros import raw_publisher, run

MODES = {"topics": None, "goals": (t.GOAL_POSE, t.GOAL_WIDTH)}


class ReplayNode(Node):
    def __init__(self) -> None:
        super().__init__("replay_node")
        self.declare_parameter("bag", "")
        self.declare_parameter("rate", 1.0)
        self.declare_parameter("loop", False)
        self.declare_parameter("topics", [""])
        self.declare_parameter("clock", False)
        self.declare_parameter("mode", "topics")
        p = lambda name: self.get_parameter(name).value  # noqa: E731
        bag, self.rate, self.loop, mode = Path(p("bag")), p("rate"), p("loop"), p("mode")
        if mode not in MODES:
            raise ValueError(f"replay_node: unknown mode {mode!r}; valid: {', '.join(MODES)}")
        if self.rate <= 0:
            raise ValueError(f"replay_node: rate must be positive, got {self.rate}")
        selected = MODES[mode] or tuple(topic for topic in p("topics") if topic)
        facts = bags.read_metadata(bag)["custom_data"]  # IncompleteEpisode names an unfinished bag
        self.messages = [(topic, ns, data) for topic, ns, data in bags.read_raw_messages(bag, selected or None)]
        if not self.messages:
            raise ValueError(f"replay_node: bag {bag} has no messages on {list(selected) or 'any topic'}")
        self.out = {topic: raw_publisher(self, topic) for topic in {m[0] for m in self.messages}}
        self.clock = raw_publisher(self, t.CLOCK) if p("clock") else None
        self.get_logger().info(f"playing {len(self.messages)} messages of {bag} ({facts.get('task')} seed "
                               f"{facts.get('seed')}) at rate {self.rate}")
        self._restart()
        self.create_timer(0.002, self._play)

    def _restart(self) -> None:
        self.index = 0
        self.wall_start = time.monotonic_ns() + 1_000_000_000  # give DDS discovery a second to match subscribers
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
                self.get_logger().info("done")  # after a second for the last reliable deliveries
                raise SystemExit(0)


def main(args=None) -> int:
    return run(ReplayNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
