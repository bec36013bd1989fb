"""camera_node: RGB cameras as realsense2_camera would publish them, rendered from a mirror of the sim.

For each camera in ``cameras``: ``/camera/<name>/color/image_raw`` (rgb8), ``.../camera_info`` and
``.../image_raw/compressed`` (JPEG), once per sim step (10 Hz), stamped with the step's time. One
process can serve all six cameras or one each (several processes share the CPU better).
"""

from __future__ import annotations


from sim_bridge import LabConfig
from sim_bridge.cameras import CAMERA_NAMES, intrinsics
from vital.io import lab_messages as lm
from vital.io import topics as t
from sim_bridge.mirror import MirrorLab

from .ros import LabNode, describe, raw_publisher, raw_subscription, run


class CameraNode(LabNode):
    def __init__(self) -> None:
        super().__init__("camera_node")
        self.declare_parameter("cameras", list(CAMERA_NAMES), describe(
            f"cameras to render and publish, of {', '.join(CAMERA_NAMES)}"))
        self.declare_parameter("height", 240, describe("image height, px", low=16, high=2160))
        self.declare_parameter("width", 320, describe("image width, px", low=16, high=3840))
        self.declare_parameter("publish_raw", True, describe(
            "also publish the uncompressed rgb8 image_raw (image_raw/compressed, JPEG, always)"))
        self.cameras = tuple(self.get_parameter("cameras").value)
        height, width = self.get_parameter("height").value, self.get_parameter("width").value
        self.publish_raw = self.get_parameter("publish_raw").value
        unknown = sorted(set(self.cameras) - set(CAMERA_NAMES))
        if unknown or not self.cameras:
            raise ValueError(f"camera_node: unknown cameras {unknown or '(none given)'}; valid: {', '.join(CAMERA_NAMES)}")
        self.mirror = MirrorLab(LabConfig(height=height, width=width, cameras=self.cameras, tactile=False))
        self.out = {}
        for camera in self.cameras:
            for topic in (t.camera_image(camera), t.camera_info(camera), t.camera_compressed(camera)):
                self.out[topic] = raw_publisher(self, topic)
        raw_subscription(self, t.PHYSICS_STATE, self._on_state)
        self.get_logger().info(f"cameras {', '.join(self.cameras)} at {height} x {width}")

    def _on_state(self, data: bytes) -> None:
        ns, obs = lm.follow_physics_state(self.mirror, data)
        cfg = self.mirror.lab.config
        for camera, rgb in obs["images"].items():
            k = intrinsics(self.mirror.lab.model, camera, cfg.height, cfg.width)
            for topic, message in lm.camera_messages(ns, camera, rgb, k, raw=self.publish_raw):
                self.out[topic].publish(message)

    def destroy_node(self) -> None:
        self.mirror.close()
        super().destroy_node()


def main(args=None) -> int:
    return run(CameraNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
