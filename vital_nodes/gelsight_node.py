"""gelsight_node: the simulated GelSight Mini, computed by a mirror of the sim.

Publishes the processed map the policies read (``/gelsight/strain/image_raw``, 240 x 320 32FC3:
depth, strain x, strain y in pixels) and its LAB preview (``/gelsight/preview/image_raw``, rgb8)
once per sim step (10 Hz), stamped with the step's time.
"""

from __future__ import annotations

from sim_bridge import LabConfig
from sim_bridge.gelsight import lab_preview
from sim_bridge.mirror import MirrorLab
from vital.io import lab_messages as lm
from vital.io import topics as t

from .ros import LabNode, describe, raw_publisher, raw_subscription, run


class GelSightNode(LabNode):
    def __init__(self) -> None:
        super().__init__("gelsight_node")
        self.declare_parameter("publish_preview", True, describe("also publish the rgb8 LAB preview of the strain map"))
        self.publish_preview = self.get_parameter("publish_preview").value
        self.mirror = MirrorLab(LabConfig(render=False, tactile=True))
        self.out = {topic: raw_publisher(self, topic) for topic in (t.TACTILE_STRAIN, t.TACTILE_PREVIEW)}
        raw_subscription(self, t.PHYSICS_STATE, self._on_state)

    def _on_state(self, data: bytes) -> None:
        ns, obs = lm.follow_physics_state(self.mirror, data)
        tactile = obs["tactile"]
        preview = lab_preview(tactile) if self.publish_preview else None
        for topic, message in lm.tactile_messages(ns, tactile, preview):
            self.out[topic].publish(message)

    def destroy_node(self) -> None:
        self.mirror.close()
        super().destroy_node()


def main(args=None) -> int:
    return run(GelSightNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
