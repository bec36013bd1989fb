"""What every node shares: QoS and message classes from vital.io.topics, raw publishers, and main()."""

from __future__ import annotations

import ctypes
import faulthandler
import functools
import importlib
import json
import signal
import threading
import time
import traceback
from collections import Counter

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from vital.io import topics
from vital.io.messages import BadMessage, deserialize
from vital_nodes import STOP, request_stop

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


def fully_qualified(info) -> str:
    """"/ns/name" of the node behind a rclpy TopicEndpointInfo."""
    return f"{info.node_namespace.rstrip('/')}/{info.node_name}"


def publisher_sources(node: Node, subscriptions) -> dict[str, list[str]]:
    """{topic: fully qualified names of its publishers} for each of ``subscriptions``' topics, as this
    node's participant has discovered them: what a publisher listed here sends from now on arrives."""
    return {sub.topic_name: sorted(fully_qualified(info) for info in node.get_publishers_info_by_topic(sub.topic_name))
            for sub in subscriptions}


class SubscriberWait:
    """wait_for_nodes: until each named node subscribes to one of ``publishers``' topics.

    Discovery is not symmetric: this participant may see a subscription before the subscriber's has
    discovered our publisher, and what is sent in between never arrives (volatile durability;
    a late-started recorder missed 18 steps so in CI). A recorder says what its side has discovered
    (``sources`` in its latched /recorder/status), so a waited-for node that publishes a recorder
    status must also be seen subscribed to, and must name this node as a publisher of, every topic
    of ours it records. Another node is done once seen subscribed (what it receives it cannot say).
    """

    def __init__(self, node: Node, names, publishers) -> None:
        self.node = node
        self.pending = {name for name in names if name}
        self.publishers = list(publishers)
        self.sources: dict[str, dict[str, list[str]]] = {}  # recorder node name -> its status' sources
        if self.pending:
            raw_subscription(node, topics.RECORDER_STATUS, self._on_status)

    def _on_status(self, data: bytes) -> None:
        text = deserialize(data, topics.TYPES[topics.RECORDER_STATUS]).data
        try:
            status = json.loads(text)
            node, sources = status["node"], status["sources"]
        except (ValueError, KeyError, TypeError, RecursionError):
            node = sources = None
        lists_of_names = isinstance(sources, dict) and all(
            isinstance(names, list) and all(isinstance(n, str) for n in names) for names in sources.values())
        if not (isinstance(node, str) and lists_of_names):
            raise BadMessage("not a recorder status (JSON with a node and its sources)", repr(text[:60]))
        self.sources[node.rsplit("/", 1)[-1]] = sources

    def update(self) -> set[str]:
        """The names still waited for, after this look at the graph (a name once done stays done)."""
        if not self.pending:
            return self.pending
        me = self.node.get_fully_qualified_name()
        ours = {publisher.topic_name: {info.node_name for info in
                                       self.node.get_subscriptions_info_by_topic(publisher.topic_name)}
                for publisher in self.publishers}
        recorders = {info.node_name for info in self.node.get_publishers_info_by_topic(
            relative(topics.RECORDER_STATUS))}
        for name in list(self.pending):
            if not any(name in subscribers for subscribers in ours.values()):
                continue
            if name in recorders or name in self.sources:
                recorded = {topic: nodes for topic, nodes in self.sources.get(name, {}).items() if topic in ours}
                if not recorded or not all(name in ours[topic] and me in nodes for topic, nodes in recorded.items()):
                    continue
            self.pending.discard(name)
        return self.pending


def raw_publisher(node: Node, topic: str, depth: int | None = None):
    """A publisher of ``topic``'s type that takes the CDR bytes built by vital.io.messages;
    ``depth`` overrides the topic's history depth."""
    profile = qos(topic)
    if depth is not None:
        profile.depth = depth
    return node.create_publisher(message_class(topics.topic_type(topic)), relative(topic), profile)


class LabNode(Node):
    """An rclpy Node whose teardown cannot hang its process.

    Every node here releases what it holds (the lab, a recording, the mirror) in its own
    ``destroy_node`` and then calls this one. rclpy's part, the DDS participant's deletion, has been
    seen to block when several nodes stop at once (Fast DDS, in rmw's destroy_participant; stacks
    in docs/reliability.md), with the GIL held. In a node's own process (`run` arms it), with
    nothing of ours left to lose, faulthandler's timer then prints every thread's stack on stderr
    ("Timeout (0:00:03)!") ``TEARDOWN_S`` later, and a POSIX timer ends the process with status 0
    just after: the node's own stop was complete, and a SIGKILL or an exit status of failure would
    say otherwise. Both timers are C threads: no Python thread runs while the GIL is held.
    """

    TEARDOWN_S = 3.0  # within the 5 s `vital bringup` gives a node after SIGINT
    end_if_teardown_sticks = False
    _exit_timer: ctypes.c_void_p | None = None

    def destroy_node(self) -> None:
        if self.end_if_teardown_sticks:  # both timers cancelled by run()
            try:
                LabNode._exit_timer = _exit_process_after(self.TEARDOWN_S + 0.2)
                faulthandler.dump_traceback_later(self.TEARDOWN_S)
            except (OSError, AttributeError) as err:  # no POSIX timers here: faulthandler ends it, status 1
                self.get_logger().warning(f"teardown timer unavailable ({err}): a stuck teardown exits 1")
                faulthandler.dump_traceback_later(self.TEARDOWN_S, exit=True)
        super().destroy_node()


def teardown_timed_out(log: str) -> bool:
    """Whether a node's log shows LabNode's teardown timer ending it (faulthandler's header)."""
    return f"Timeout (0:00:{LabNode.TEARDOWN_S:02.0f})!" in log


class _SigEvent(ctypes.Structure):
    """Linux's struct sigevent (64 bytes) for SIGEV_THREAD: ``function(value)`` on a new thread."""

    _fields_ = [("value", ctypes.c_void_p), ("signo", ctypes.c_int), ("notify", ctypes.c_int),
                ("function", ctypes.c_void_p), ("attributes", ctypes.c_void_p), ("_pad", ctypes.c_char * 32)]


class _TimeSpec(ctypes.Structure):
    _fields_ = [("sec", ctypes.c_long), ("nsec", ctypes.c_long)]


class _ITimerSpec(ctypes.Structure):
    _fields_ = [("interval", _TimeSpec), ("value", _TimeSpec)]


_LIBC = ctypes.CDLL(None, use_errno=True)
_SIGEV_THREAD, _CLOCK_MONOTONIC = 2, 1


def _exit_process_after(seconds: float) -> ctypes.c_void_p:
    """A one-shot timer whose thread calls libc's ``_exit(0)`` itself: nothing of Python runs, so it
    fires while the main thread is stuck in C with the GIL. ``_cancel_exit`` disarms it."""
    event = _SigEvent(value=None, notify=_SIGEV_THREAD, function=ctypes.cast(_LIBC._exit, ctypes.c_void_p))
    timer = ctypes.c_void_p()
    if _LIBC.timer_create(_CLOCK_MONOTONIC, ctypes.byref(event), ctypes.byref(timer)) != 0:
        raise OSError(ctypes.get_errno(), "timer_create for the teardown timer failed")
    whole = int(seconds)
    spec = _ITimerSpec(value=_TimeSpec(whole, int((seconds - whole) * 1e9)))
    _LIBC.timer_settime(timer, 0, ctypes.byref(spec), None)
    return timer


def _cancel_exit() -> None:
    if LabNode._exit_timer is not None:
        _LIBC.timer_delete(LabNode._exit_timer)
        LabNode._exit_timer = None


class BadInput:
    """The messages a node could not use, counted by topic and kind.

    The first message of each kind draws a warning naming the topic and the fault; later ones of that
    kind are counted, and said at most every ``summary_s`` while they keep coming; the totals are
    logged when the node stops. A kind is a BadMessage's ``kind`` (what our readers and checks
    raise) or, for any other exception, its class: a message our checks let through and our code
    then failed on, so its first one is logged with the traceback (and the node still runs on).
    """

    def __init__(self, logger, summary_s: float = 10.0) -> None:
        self.logger, self.summary_s = logger, summary_s
        self.counts: Counter = Counter()
        self._said: Counter = Counter()
        self._said_at = time.monotonic()

    def record(self, topic: str, error: BaseException) -> None:
        expected = isinstance(error, BadMessage)
        kind = getattr(error, "kind", None) or type(error).__name__
        key = (getattr(error, "topic", None) or topic, kind)
        self.counts[key] += 1
        if self.counts[key] == 1:
            detail = str(error) if expected else f"{type(error).__name__}: {error}"
            self.logger.warning(f"{key[0]}: ignored a message: {detail[:300]} (first of its kind; the rest are counted)")
            if not expected:
                self.logger.error("".join(traceback.format_exception(error))[-2000:])
        elif time.monotonic() - self._said_at >= self.summary_s:
            self.logger.warning(f"bad messages since the last count: {self._since()}")

    def _since(self) -> str:
        new = self.counts - self._said
        self._said, self._said_at = self.counts.copy(), time.monotonic()
        return "; ".join(f"{topic} {kind}: {n}" for (topic, kind), n in sorted(new.items()))

    def summary(self) -> str:
        return "; ".join(f"{topic} {kind}: {n}" for (topic, kind), n in sorted(self.counts.items()))

    def guard(self, topic: str, callback):
        """``callback``, with what it raises on a message recorded here instead of ending the node."""
        @functools.wraps(callback)  # keeps its signature: rclpy passes message info only to two-argument callbacks
        def guarded(*args):
            try:
                callback(*args)
            except Exception as error:  # noqa: BLE001 - one bad message must not end a node: counted, said
                self.record(topic, error)
        return guarded


def bad_input(node: Node) -> BadInput:
    """The node's BadInput (made on first use)."""
    if getattr(node, "_bad_input", None) is None:
        node._bad_input = BadInput(node.get_logger())
    return node._bad_input


def raw_subscription(node: Node, topic: str, callback, depth: int | None = None):
    """``callback(data: bytes)`` with each message's CDR bytes, unchanged (or ``callback(data, info)``
    with rmw's message info: stamps and sequence numbers). ``depth`` overrides the topic's queue depth.
    What ``callback`` raises is counted and warned about by the node's BadInput, and the node goes on."""
    profile = qos(topic)
    if depth is not None:
        profile.depth = depth
    return node.create_subscription(message_class(topics.topic_type(topic)), relative(topic),
                                    bad_input(node).guard(topic, callback), profile, raw=True)


class SpunNode:
    """A node in an rclpy context of its own, spun on a daemon thread: for a benchmark or test that
    watches (or feeds) the graph while its own thread does something else. ``close()`` ends it."""

    def __init__(self, name: str) -> None:
        from rclpy.executors import SingleThreadedExecutor

        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self.executor.spin, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self.executor.shutdown()
        self._thread.join(timeout=5.0)  # a thread still in rcl at exit aborts the interpreter
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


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
    for signum in (signal.SIGINT, signal.SIGTERM):  # already, if run with -m: see vital_nodes/__init__.py
        signal.signal(signum, request_stop)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1` prints where a node is stuck
    node = None
    try:
        if STOP.is_set():  # told to stop while it was starting: nothing to build
            return 0
        node = node_class()
        while not STOP.is_set():
            rclpy.spin_once(node, timeout_sec=0.1)
    except (ValueError, ParameterException) as error:  # bad parameters: one line, exit 2
        rclpy.logging.get_logger(node_class.__name__).fatal(str(error))
        return 2
    except ExternalShutdownException:
        pass
    finally:
        if node is not None:
            if getattr(node, "_bad_input", None) is not None and node._bad_input.counts:
                node.get_logger().warning(f"bad messages ignored: {node._bad_input.summary()}")
            node.end_if_teardown_sticks = isinstance(node, LabNode)  # this process is the node's
            node.destroy_node()  # nodes that hold resources release them in destroy_node
        rclpy.try_shutdown()
        faulthandler.cancel_dump_traceback_later()
        _cancel_exit()
    return 0
