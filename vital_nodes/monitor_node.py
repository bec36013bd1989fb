"""monitor_node: listens to topics and writes what arrived, for tests and benchmarks.

For each message on ``topics``: receive time, header stamp (when the type has one), size and, for
poses, the position; for strings, the text. After ``duration`` seconds (or on shutdown) it writes JSON
to ``out`` and exits. Once each topic has a publisher it creates ``out``.matched: a test waits for that
before sending what the monitor must not miss (the command topics keep nothing for late joiners).
"""

from __future__ import annotations

import json
import time
from pathlib import Path


from vital.io import messages as msg
from vital.io import topics as t

from .ros import LabNode, describe, raw_subscription, run


class MonitorNode(LabNode):
    def __init__(self) -> None:
        super().__init__("monitor_node")
        self.declare_parameter("topics", [t.JOINT_STATES], describe("topics to listen to"))
        self.declare_parameter("duration", 5.0, describe(
            "seconds to listen before writing out and exiting", low=0.1, high=86400.0))
        self.declare_parameter("out", "monitor.json", describe("JSON file of what arrived, written at the end"))
        self.out = self.get_parameter("out").value
        self.seen: dict[str, list] = {}
        self.listening = []
        for topic in self.get_parameter("topics").value:
            self.seen[topic] = []
            self.listening.append(raw_subscription(self, topic, lambda data, topic=topic: self._on_message(topic, data)))
        self.create_timer(self.get_parameter("duration").value, self._finish)
        self.match_timer = self.create_timer(0.1, self._check_matched)

    def _check_matched(self) -> None:
        if all(subscription.get_publisher_count() for subscription in self.listening):
            Path(f"{self.out}.matched").touch()
            self.match_timer.cancel()

    def _on_message(self, topic: str, data: bytes) -> None:
        received = time.time_ns()
        message = msg.deserialize(data, t.topic_type(topic))
        entry = {"received_ns": received, "bytes": len(data)}
        if hasattr(message, "header"):
            entry["stamp_ns"] = msg.stamp_ns(message.header)
        if hasattr(message, "pose"):
            entry["position"] = msg.pose_position(message).tolist()
        if isinstance(getattr(message, "data", None), str):
            entry["text"] = message.data
        if hasattr(message, "height") and hasattr(message, "encoding"):
            entry["shape"] = [message.height, message.width, message.encoding]
        self.seen[topic].append(entry)

    def _finish(self) -> None:
        self.write()
        raise SystemExit(0)

    def write(self) -> None:
        with open(self.out, "w") as f:
            json.dump(self.seen, f)

    def destroy_node(self) -> None:
        self.write()
        super().destroy_node()


def main(args=None) -> int:
    return run(MonitorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
