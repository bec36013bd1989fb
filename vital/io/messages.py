"""numpy <-> ROS 2 messages, as CDR bytes (no rclpy here).

Messages are built with the `rosbags` typestore for ROS 2 Jazzy and serialised to CDR. The same
bytes go everywhere: nodes publish them (rclpy's ``Publisher.publish`` accepts serialised bytes),
the recorder writes what it receives unchanged, and ``vital collect`` writes them straight to bags.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
from rosbags.typesys import Stores, get_typestore

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)  # pinned: Stores.LATEST is a newer distro
JPEG_QUALITY = 90

_T = TYPESTORE.types
Header, Time = _T["std_msgs/msg/Header"], _T["builtin_interfaces/msg/Time"]


def stamp(ns: int):
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def header(ns: int, frame_id: str):
    return Header(stamp=stamp(ns), frame_id=frame_id)


def serialize(msg) -> bytes:
    return bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__))


class BadMessage(ValueError):
    """A message that cannot be used, and why. ``kind`` is the fault without its particulars ("not
    finite", "not a std_msgs/msg/String"), so that nodes count bad messages by kind and warn once
    per kind; ``topic``, where known, names the stream it came on."""

    def __init__(self, kind: str, detail: str = "", topic: str | None = None) -> None:
        super().__init__(f"{kind} ({detail})" if detail else kind)
        self.kind, self.topic = kind, topic


def deserialize(data: bytes, msgtype: str):
    """The message of ``msgtype`` in CDR ``data``; BadMessage if the bytes are not one."""
    try:
        return TYPESTORE.deserialize_cdr(data, msgtype)
    except Exception as error:  # noqa: BLE001 - rosbags raises many kinds (struct, index, unicode, ...) on bad bytes
        raise BadMessage(f"not a {msgtype}", f"{type(error).__name__}: {error}"[:200]) from None


def finite(values, what: str) -> np.ndarray:
    """``values`` as a float array (float64 unless it is one already: no copy), or BadMessage "not
    finite" naming ``what``."""
    array = np.asarray(values)
    if array.dtype.kind != "f":
        array = array.astype(np.float64)
    if not np.all(np.isfinite(array)):
        raise BadMessage("not finite", f"{what}: {array.ravel()[:8].tolist()}")
    return array


# --- builders: numpy in, CDR bytes out ---------------------------------------------------------

def joint_state(ns: int, names, positions, velocities=None, efforts=None, frame_id: str = "") -> bytes:
    """sensor_msgs/JointState; velocities and efforts left out travel as empty arrays (the message's
    convention for "not measured")."""
    as_array = lambda values: np.zeros(0) if values is None else np.asarray(values, dtype=np.float64)  # noqa: E731
    return serialize(_T["sensor_msgs/msg/JointState"](
        header=header(ns, frame_id), name=list(names), position=as_array(positions), velocity=as_array(velocities),
        effort=as_array(efforts)))


def pose_stamped(ns: int, frame_id: str, position, quaternion_xyzw=(1.0, 0.0, 0.0, 0.0)) -> bytes:
    """A pose; the default orientation is the gripper pointing down (180 degrees about x)."""
    x, y, z = (float(v) for v in position)
    qx, qy, qz, qw = (float(v) for v in quaternion_xyzw)
    return serialize(_T["geometry_msgs/msg/PoseStamped"](
        header=header(ns, frame_id),
        pose=_T["geometry_msgs/msg/Pose"](position=_T["geometry_msgs/msg/Point"](x=x, y=y, z=z),
                                          orientation=_T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))))


def pose_array(ns: int, frame_id: str, poses) -> bytes:
    """geometry_msgs/PoseArray of an N x 7 array, rows (x, y, z, qw, qx, qy, qz): MuJoCo's order, as
    ``Task.objects()`` gives poses (ROS's Quaternion fields are named, so the order is only ours)."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 7)
    P, Q = _T["geometry_msgs/msg/Point"], _T["geometry_msgs/msg/Quaternion"]
    return serialize(_T["geometry_msgs/msg/PoseArray"](header=header(ns, frame_id), poses=[
        _T["geometry_msgs/msg/Pose"](position=P(x=x, y=y, z=z), orientation=Q(x=qx, y=qy, z=qz, w=qw))
        for x, y, z, qw, qx, qy, qz in poses.tolist()]))


def tf_message(ns: int, transforms) -> bytes:
    """tf2_msgs/TFMessage of (parent, child, translation, rotation (w, x, y, z)) tuples, all stamped ``ns``."""
    V, Q = _T["geometry_msgs/msg/Vector3"], _T["geometry_msgs/msg/Quaternion"]
    return serialize(_T["tf2_msgs/msg/TFMessage"](transforms=[
        _T["geometry_msgs/msg/TransformStamped"](
            header=header(ns, parent), child_frame_id=child,
            transform=_T["geometry_msgs/msg/Transform"](translation=V(x=float(x), y=float(y), z=float(z)),
                                                         rotation=Q(x=float(qx), y=float(qy), z=float(qz), w=float(qw))))
        for parent, child, (x, y, z), (qw, qx, qy, qz) in transforms]))


def transforms_from_tf(message) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
    """(parent, child, translation, rotation (w, x, y, z)) of each transform in a TFMessage."""
    out = []
    for tf in message.transforms:
        v, q = tf.transform.translation, tf.transform.rotation
        out.append((tf.header.frame_id, tf.child_frame_id, np.array([v.x, v.y, v.z]), np.array([q.w, q.x, q.y, q.z])))
    return out


def string(text: str) -> bytes:
    return serialize(_T["std_msgs/msg/String"](data=text))


def json_string(obj) -> bytes:
    return string(json.dumps(obj, default=_jsonable))


def clock(ns: int) -> bytes:
    return serialize(_T["rosgraph_msgs/msg/Clock"](clock=stamp(ns)))


_ENCODINGS = {"rgb8": (np.uint8, 3), "mono8": (np.uint8, 1), "32FC3": (np.float32, 3), "32FC1": (np.float32, 1)}


def image(ns: int, frame_id: str, array: np.ndarray, encoding: str) -> bytes:
    """sensor_msgs/Image of an H x W (x C) array; rgb8 for uint8 RGB, 32FC3 for the tactile map."""
    dtype, channels = _ENCODINGS[encoding]
    array = np.ascontiguousarray(array)
    if array.dtype != dtype or array.ndim not in (2, 3) or (array.shape[2] if array.ndim == 3 else 1) != channels:
        raise ValueError(f"image encoding {encoding} needs an H x W x {channels} {np.dtype(dtype).name} array, "
                         f"got {array.dtype} of shape {array.shape}")
    height, width = array.shape[:2]
    return serialize(_T["sensor_msgs/msg/Image"](
        header=header(ns, frame_id), height=height, width=width, encoding=encoding, is_bigendian=0,
        step=width * channels * array.itemsize, data=array.view(np.uint8).reshape(-1)))


def _jpeg(rgb: np.ndarray, quality: int = JPEG_QUALITY) -> np.ndarray:
    ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError(f"JPEG encoding failed for an image of shape {rgb.shape}")
    return jpeg


def as_recorded(rgb: np.ndarray) -> np.ndarray:
    """A camera frame as the recorded / published JPEG decodes: what policies are trained on."""
    return cv2.cvtColor(cv2.imdecode(_jpeg(rgb), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def compressed_image(ns: int, frame_id: str, rgb: np.ndarray, quality: int = JPEG_QUALITY) -> bytes:
    """sensor_msgs/CompressedImage: JPEG of an RGB uint8 image (image_transport's ``format`` string)."""
    jpeg = _jpeg(rgb, quality)
    return serialize(_T["sensor_msgs/msg/CompressedImage"](
        header=header(ns, frame_id), format="rgb8; jpeg compressed bgr8", data=jpeg.reshape(-1)))


def camera_info(ns: int, frame_id: str, k: np.ndarray, height: int, width: int) -> bytes:
    """CameraInfo as realsense2_camera publishes it: K, P = [K | 0], identity R, plumb_bob, no distortion."""
    k = np.asarray(k, dtype=np.float64)
    p = np.zeros((3, 4))
    p[:, :3] = k
    return serialize(_T["sensor_msgs/msg/CameraInfo"](
        header=header(ns, frame_id), height=height, width=width, distortion_model="plumb_bob",
        d=np.zeros(5), k=k.reshape(-1), r=np.eye(3).reshape(-1), p=p.reshape(-1), binning_x=0, binning_y=0,
        roi=_T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)))


# --- readers: message in, numpy out ------------------------------------------------------------

def image_to_array(msg) -> np.ndarray:
    """H x W x C array of a sensor_msgs/Image (a copy)."""
    try:
        dtype, channels = _ENCODINGS[msg.encoding]
    except KeyError:
        raise BadMessage("image encoding not supported",
                         f"{msg.encoding[:40]!r}; supported: {', '.join(_ENCODINGS)}") from None
    row_bytes = msg.width * channels * np.dtype(dtype).itemsize
    if msg.step < row_bytes or len(msg.data) != msg.height * msg.step:
        raise BadMessage("image size does not match its data", f"{msg.height} x {msg.width} {msg.encoding}, step "
                         f"{msg.step}, {len(msg.data)} bytes")
    rows = np.asarray(msg.data, dtype=np.uint8).reshape(msg.height, msg.step)
    return rows[:, :row_bytes].copy().view(dtype).reshape(msg.height, msg.width, channels)


def compressed_to_array(msg) -> np.ndarray:
    """RGB uint8 array of a JPEG/PNG sensor_msgs/CompressedImage."""
    try:
        bgr = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_COLOR) if len(msg.data) else None
    except cv2.error:  # OpenCV asserts on some malformed headers instead of returning None
        bgr = None
    if bgr is None:
        raise BadMessage("compressed image does not decode", f"{msg.format[:40]!r}, {len(msg.data)} bytes")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def pose_position(msg) -> np.ndarray:
    p = msg.pose.position
    return np.array([p.x, p.y, p.z])


def pose_array_to_array(msg) -> np.ndarray:
    """N x 7 float64 array of a geometry_msgs/PoseArray, rows (x, y, z, qw, qx, qy, qz) as ``pose_array``."""
    return np.array([[p.position.x, p.position.y, p.position.z,
                      p.orientation.w, p.orientation.x, p.orientation.y, p.orientation.z] for p in msg.poses],
                    dtype=np.float64).reshape(-1, 7)


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot write {type(value).__name__} as JSON")
