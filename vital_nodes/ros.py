"""What every node shares: QoS and message classes from vital.io.topics, raw publishers, and main()."""

from __future__ import annotations

import faulthandler
import importlib
import signal
import threading

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from vital.io import topics

_RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}
_DURABILITY = {"volatile": DurabilityPolicy.VOLATILE, "transient_local": DurabilityPolicy.TRANSIENT_LOCAL}


def qos(topic: str) -> QoSProfile:
    spec = topics.QOS[topic]
    return QoSProfile(reliability=_RELIABILITY[spec.reliability], durability=_DURABILITY[spec.durability],
                      history=HistoryPolicy.KEEP_LAST, depth=spec.depth)


def message_class(msgtype: str):
    """The rclpy class of "pkg/msg/Name"."""
    package, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


def describe(description: str, *, low: float | None = None, high: float | None = None,
             runtime: bool = False) -> ParameterDescriptor:
    """A parameter's descriptor: what it is (``ros2 param describe``), its range when it has one (an
    int range when both ends are ints), and read-only unless ``runtime`` (changing it after start-up
    would not take effect, or would be wrong)."""
    descriptor = ParameterDescriptor(description=description, read_only=not runtime)
    if low is not None and high is not None:
        if isinstance(low, int) and isinstance(high, int):
            descriptor.integer_range = [IntegerRange(from_value=low, to_value=high, step=0)]
        else:
            descriptor.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=float(high),
                                                                  step=0.0)]
    return descriptor


def relative(name: str) -> str:
    """A topic or service of vital.io.topics as nodes use it: relative, so that the node's namespace
    (``--ros-args -r __ns:=/lab2``) prefixes it as a driver's topics are, and remapping works. Bags
    keep the names of vital.io.topics, whatever namespace recorded them. /clock stays absolute:
    use_sim_time listens there."""
    return name if name in topics.ABSOLUTE_NAMES else name.lstrip("/")


def raw_publisher(node: Node, topic: str, depth: int | None = None):
    """A publisher of ``topic``'s type that takes the CDR bytes built by vital.io.messages;
    ``depth`` overrides the topic's history depth."""
    profile = qos(topic)
    if depth is not None:
        profile.depth = depth
    return node.create_publisher(message_class(topics.topic_type(topic)), relative(topic), profile)


def raw_subscription(node: Node, topic: str, callback, depth: int | None = None):
    """``callback(data: bytes)`` with each message's CDR bytes, unchanged (or ``callback(data, info)``
    with rmw's message info: stamps and sequence numbers). ``depth`` overrides the topic's queue depth."""
    profile = qos(topic)
    if depth is not None:
        profile.depth = depth
    return node.create_subscription(message_class(topics.topic_type(topic)), relative(topic), callback, profile,
                                    raw=True)


def now_ns(node: Node) -> int:
    """The node's clock: wall time, or /clock with use_sim_time."""
    return node.get_clock().now().nanoseconds


def run(node_class, args=None) -> int:
    """Init rclpy, build the node, spin until SIGINT / SIGTERM, shut down quietly.

    The signals only ask the loop to stop, so a callback in progress (a bag chunk being written)
    always completes before the node is destroyed. A ValueError while building the node (bad
    parameters), or a parameter outside its declared range or type, is logged on one line and exits
    with 2.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1` prints where a node is stuck
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    node = None
    try:
        node = node_class()
        while not stop.is_set():
            rclpy.spin_once(node, timeout_sec=0.1)
    except (ValueError, ParameterException) as error:  # bad parameters: one line, exit 2
        rclpy.logging.get_logger(node_class.__name__).fatal(str(error))
        return 2
    except ExternalShutdownException:
        pass
    finally:
        if node is not None:
            node.destroy_node()  # nodes that hold resources release them in destroy_node
        rclpy.try_shutdown()
    return 0
