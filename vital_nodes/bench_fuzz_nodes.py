"""`vital bench fuzz-nodes`: random, malformed and extreme messages on every topic the lab's nodes
subscribe to, over real DDS, and whether every node lives through them.

The lab's nodes run as processes (sim_node in real time, camera_node with the wrist and front cameras
or the policy's and the wrist, gelsight_node,
the scripted teleop_node, recorder_node recording, and policy_node when a checkpoint is given). The
topics to fuzz are read off the ROS graph: each topic of vital.io.topics that one of those nodes
subscribes to. For each, a hypothesis strategy draws ``messages`` messages from five generators:

- garbage: random bytes, half of them behind a valid CDR header;
- cut: a real message of the topic (taken off the running graph, or a default one) cut short;
- flipped: a real message with 1-16 bits flipped;
- mutant: a real message with one field (anywhere in it) set to a value of its type drawn by
  hypothesis: NaN, infinities and extremes for numbers, odd text, empty or long sequences, images
  whose size, step or encoding do not match their data, JPEGs of other sizes;
- json: for the JSON-carrying String topics (ground truth, recorder status), the real JSON with one
  leaf replaced by another JSON value.

Then the graph must still work: every node still running, and each output (ground truth, a camera
image, the strain map, teleop's goals, the recorder's status, policy_node's goals) arriving again
within a few seconds. Each node's log is read for what vital_nodes.ros.BadInput says: the first of
each kind warned once, the totals by kind when the node stops; an error it did not expect (a kind
that is an exception class, logged with its traceback) is listed as a finding.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import signal
import subprocess
import tempfile
import time
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import seed as hypothesis_seed
from hypothesis import strategies as st

from vital.io import messages as msg
from vital.io import topics as t

from .bringup import NodeSpec
from .ros import SpunNode, raw_publisher, raw_subscription, teardown_timed_out

JSON_TOPICS = (t.GROUND_TRUTH, t.RECORDER_STATUS)
CAMERAS = ("wrist", "front")
_CDR_HEADER = b"\x00\x01\x00\x00"
_INT_RANGES = {"int8": 8, "int16": 16, "int32": 32, "int64": 64, "uint8": -8, "uint16": -16, "uint32": -32,
               "uint64": -64, "byte": -8, "char": -8}


# --- strategies: what a message of each type can be made into ------------------------------------

def _base_value(typename: str):
    if typename in ("float32", "float64"):
        return st.one_of(st.floats(width=32 if typename == "float32" else 64),
                         st.sampled_from([0.0, -0.0, float("nan"), float("inf"), -float("inf"), 1e308, -1e308]))
    if typename in _INT_RANGES:
        bits = _INT_RANGES[typename]
        low, high = (0, 2 ** -bits - 1) if bits < 0 else (-2 ** (bits - 1), 2 ** (bits - 1) - 1)
        return st.one_of(st.integers(low, high), st.sampled_from([low, high, 0]))
    if typename == "bool":
        return st.booleans()
    if typename == "string":  # no lone surrogates: CDR strings are UTF-8
        return st.text(st.characters(exclude_categories=["Cs"]), max_size=64)
    raise ValueError(f"bench fuzz-nodes: no strategy for the base type {typename!r}")


def _numpy_sequence(typename: str, length):
    dtype = np.dtype({"float32": np.float32, "float64": np.float64, "byte": np.uint8, "char": np.uint8}.get(
        typename, typename if typename != "bool" else np.bool_))
    return st.lists(_base_value(typename), min_size=length[0], max_size=length[1]).map(
        lambda values: np.array(values, dtype=dtype) if typename != "bool" else np.array(values, dtype=bool))


def _field_value(nodetype, detail, depth: int = 0):
    """A strategy for any value of a field of rosbags' field definition (nodetype, detail)."""
    kind = int(nodetype)
    if kind == 1:  # BASE: (typename, string bound)
        return _base_value(detail[0])
    if kind == 2:  # NAME: a nested message
        return _message_value(detail, depth + 1)
    (sub_type, sub_detail), bound = detail
    length = (bound, bound) if kind == 3 else (0, 8 if depth else 16)
    if int(sub_type) == 1 and detail[0][1][0] != "string":
        if detail[0][1][0] in ("uint8", "byte", "char") and kind == 4:  # image and blob data: sizes that matter
            return st.binary(max_size=4096).map(lambda b: np.frombuffer(b, np.uint8).copy())
        return _numpy_sequence(sub_detail[0], length)
    return st.lists(_field_value(sub_type, sub_detail, depth + 1), min_size=length[0], max_size=length[1])


def _message_value(msgtype: str, depth: int = 0):
    cls = msg.TYPESTORE.types[msgtype]
    fields = msg.TYPESTORE.fielddefs[msgtype][1]
    if depth > 3:
        return st.just(_default(msgtype))
    return st.fixed_dictionaries({name: _field_value(*spec, depth) for name, spec in fields}).map(lambda kw: cls(**kw))


def _default(msgtype: str):
    """A message of ``msgtype`` with every field zero, empty or default."""
    cls = msg.TYPESTORE.types[msgtype]
    values = {}
    for name, (nodetype, detail) in msg.TYPESTORE.fielddefs[msgtype][1]:
        kind = int(nodetype)
        if kind == 1:
            values[name] = "" if detail[0] == "string" else (False if detail[0] == "bool" else 0)
        elif kind == 2:
            values[name] = _default(detail)
        else:
            (sub_type, sub_detail), bound = detail
            n = bound if kind == 3 else 0
            if int(sub_type) == 1 and sub_detail[0] != "string":
                values[name] = np.zeros(n, dtype=np.uint8 if sub_detail[0] in ("uint8", "byte", "char") else
                                        (bool if sub_detail[0] == "bool" else sub_detail[0]))
            else:
                values[name] = [_default(sub_detail) if int(sub_type) == 2 else "" for _ in range(n)]
    return cls(**values)


def _fields(msgtype: str):
    return msg.TYPESTORE.fielddefs[msgtype][1]


def _mutant(sample, msgtype: str):
    """A strategy: ``sample`` (a message) with one field somewhere in it replaced by a drawn value."""

    @st.composite
    def draw(draw_):
        message = _copy(sample)
        holder, holder_type = message, msgtype
        while True:  # walk down nested messages until a leaf field is picked
            name, (nodetype, detail) = draw_(st.sampled_from(_fields(holder_type)))
            if int(nodetype) == 2 and draw_(st.booleans()):
                holder, holder_type = getattr(holder, name), detail
                continue
            break
        setattr(holder, name, draw_(_special(holder_type, name, nodetype, detail, getattr(holder, name))))
        return message
    return draw()


def _special(holder_type: str, name: str, nodetype, detail, current):
    """Values for one field: any of its type, and for images ones that fit badly."""
    any_value = _field_value(nodetype, detail)
    if holder_type == "sensor_msgs/msg/CompressedImage" and name == "data":
        return st.one_of(any_value, st.builds(_jpeg_of_size, st.integers(1, 96), st.integers(1, 96),
                                              st.integers(0, 2 ** 31)))
    if holder_type == "sensor_msgs/msg/Image" and name in ("height", "width", "step"):
        return st.one_of(any_value, st.integers(0, 4 * max(1, int(current))))
    if holder_type == "sensor_msgs/msg/Image" and name == "encoding":
        return st.one_of(any_value, st.sampled_from(["rgb8", "mono8", "32FC1", "32FC3", "bgr8", "16UC1", ""]))
    return any_value


def _jpeg_of_size(height: int, width: int, seed: int) -> np.ndarray:
    rgb = np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)
    return np.frombuffer(cv2.imencode(".jpg", rgb)[1].tobytes(), np.uint8).copy()


def _copy(message):
    """A deep copy of a rosbags message (dataclasses with numpy arrays and lists)."""
    if dataclasses.is_dataclass(message):
        return type(message)(**{f.name: _copy(getattr(message, f.name)) for f in dataclasses.fields(message)})
    if isinstance(message, np.ndarray):
        return message.copy()
    if isinstance(message, list):
        return [_copy(x) for x in message]
    return message


def _json_leaf_mutant(text: str):
    """A strategy: the JSON ``text`` with one leaf (or container) replaced by another JSON value."""
    value = json.loads(text)
    paths = []

    def walk(node, path):
        paths.append(path)
        if isinstance(node, dict):
            for key, child in node.items():
                walk(child, path + (key,))
        elif isinstance(node, list):
            for i, child in enumerate(node[:8]):
                walk(child, path + (i,))
    walk(value, ())
    leaves = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
                          lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8),
                                                                                          children, max_size=4),
                          max_leaves=8)

    @st.composite
    def draw(draw_):
        tree = json.loads(text)
        path = draw_(st.sampled_from(paths[1:] or paths))
        new = draw_(leaves)
        if not path:
            return json.dumps(new)
        holder = tree
        for key in path[:-1]:
            holder = holder[key]
        holder[path[-1]] = new
        return json.dumps(tree)  # NaN and Infinity too, as Python writes them
    return draw()


def message_strategy(topic: str, sample: bytes | None):
    """A strategy of (generator, CDR bytes) for ``topic``; ``sample`` is a real message's bytes."""
    msgtype = t.topic_type(topic)
    if sample is None:
        sample = msg.serialize(_default(msgtype))
    decoded = msg.deserialize(sample, msgtype)
    # never an empty payload: Fast DDS does not deliver one, and the reliable stream it was sent on
    # stalls behind it (every later message of that publisher is held back): a fault of the
    # middleware's that no node can see, let alone handle
    garbage = st.tuples(st.booleans(), st.binary(min_size=1, max_size=512)).map(
        lambda pair: ("garbage", (_CDR_HEADER if pair[0] else b"") + pair[1]))
    cut = st.integers(1, max(1, len(sample) - 1)).map(lambda n: ("cut", sample[:n]))
    flipped = st.lists(st.integers(0, 8 * len(sample) - 1), min_size=1, max_size=16).map(
        lambda bits: ("flipped", _flip(sample, bits)))
    mutant = _mutant(decoded, msgtype).map(lambda m: ("mutant", _serialized_or_garbage(m)))
    options = [garbage, cut, flipped, mutant]
    if topic in JSON_TOPICS:
        try:
            options.append(_json_leaf_mutant(decoded.data).map(lambda text: ("json", msg.string(text))))
        except ValueError:
            pass
    return st.one_of(options)


def _flip(data: bytes, bits) -> bytes:
    out = bytearray(data)
    for bit in bits:
        out[bit // 8] ^= 1 << (bit % 8)
    return bytes(out)


def _serialized_or_garbage(message) -> bytes:
    try:
        return msg.serialize(message)
    except Exception:  # noqa: BLE001 - a value rosbags cannot write (an int out of its type's range): send its bytes cut
        return _CDR_HEADER


# --- the run ------------------------------------------------------------------------------------

#: what each node publishes that shows it still works, checked after the fuzzing
OUTPUTS = {"sim_node": t.GROUND_TRUTH, "camera_node": t.camera_compressed("wrist"), "gelsight_node": t.TACTILE_STRAIN,
           "teleop_node": t.GOAL_POSE, "recorder_node": t.RECORDER_STATUS, "policy_node": t.GOAL_POSE}


def _specs(out: Path, policy: str | None, cameras: tuple[str, ...], height: int, width: int) -> list[NodeSpec]:
    cameras = list(dict.fromkeys(["wrist", *cameras]))  # the wrist's image shows the cameras work
    specs = [NodeSpec("sim_node", "sim_node", {"task": "usb_plug", "auto_reset": True}),
             NodeSpec("camera_node", "camera_node", {"cameras": cameras, "height": height, "width": width}),
             NodeSpec("gelsight_node", "gelsight_node", {}),
             NodeSpec("teleop_node", "teleop_node", {"operator": "scripted"}),
             NodeSpec("recorder_node", "recorder_node", {"out": str(out / "bags"), "task": "usb_plug"})]
    if policy:
        specs.append(NodeSpec("policy_node", "policy_node", {"policy": policy, "autostart": True}))
    return specs


class _Feeder:
    """Publishes the fuzz, keeps one real message of each fuzzed topic, counts the outputs."""

    def __init__(self) -> None:
        self.spun = SpunNode("bench_fuzz_nodes")
        self.samples: dict[str, bytes] = {}
        self.arrivals: Counter = Counter()
        self.publishers: dict = {}
        self.samples_wanted: set[str] = set()  # topics this node also reads (its own publisher then counts it)

    def listen(self, topics) -> None:
        self.samples_wanted |= set(topics)
        for topic in topics:
            raw_subscription(self.spun.node, topic, lambda data, topic=topic: self._keep(topic, data))

    def _keep(self, topic: str, data: bytes) -> None:
        self.arrivals[topic] += 1
        self.samples[topic] = bytes(data)  # the latest: mid-episode, not its first step

    def subscribed_topics(self, node_names) -> dict[str, list[str]]:
        """Topic -> which of ``node_names`` subscribe to it, of the topics named in vital.io.topics."""
        found = {}
        for topic, _ in self.spun.node.get_topic_names_and_types():
            if topic not in t.TYPES:
                continue
            readers = sorted({info.node_name for info in self.spun.node.get_subscriptions_info_by_topic(topic)
                              if info.node_name in node_names})
            if readers:
                found[topic] = readers
        return found

    def prepare(self, topics: dict[str, list[str]], timeout: float = 30.0) -> None:
        """A publisher per topic, matched by each of its readers before anything is sent: what is
        published before DDS matches a reader never reaches it."""
        for topic in topics:
            self.publishers[topic] = raw_publisher(self.spun.node, topic)
        deadline = time.monotonic() + timeout
        while any(self.publishers[topic].get_subscription_count() < len(readers) + (topic in self.samples_wanted)
                  for topic, readers in topics.items()):
            if time.monotonic() > deadline:
                raise RuntimeError("bench fuzz-nodes: the nodes' readers did not match the fuzzer's publishers")
            time.sleep(0.1)

    def publish(self, topic: str, data: bytes) -> None:
        self.publishers[topic].publish(data)

    def close(self) -> None:
        self.spun.close()


def _fuzz_topic(feeder: _Feeder, topic: str, messages: int, seed: int, pause_s: float) -> Counter:
    sent: Counter = Counter()

    @hypothesis_seed(seed)
    @settings(max_examples=messages, deadline=None, database=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(message_strategy(topic, feeder.samples.get(topic)))
    def send(drawn):
        generator, data = drawn
        feeder.publish(topic, data)
        sent[generator] += 1
        time.sleep(pause_s)

    send()
    return sent


_FIRST = re.compile(r"\]: (\S+): ignored a message: (.*) \(first of its kind")
_TOTALS = re.compile(r"bad messages ignored: (.*)$")


def read_bad_input(log: str) -> dict:
    """What a node's log says of its bad input: first-of-kind warnings, totals by topic and kind,
    and tracebacks (errors of ours that a message exposed)."""
    firsts = [m.group(1) for m in _FIRST.finditer(log)]
    totals: dict[str, int] = {}
    for line in log.splitlines():
        if (m := _TOTALS.search(line)):
            for entry in m.group(1).split("; "):
                key, _, count = entry.rpartition(": ")
                if count.isdigit():
                    totals[key] = int(count)
    return {"warned_first_of_kind": len(firsts), "kinds": len(totals), "ignored": sum(totals.values()),
            "by_kind": totals, "tracebacks": log.count("Traceback (most recent call last)")}


def bench_fuzz_nodes(messages: int = 200, seed: int = 0, policy: str | None = None, cameras: tuple[str, ...] = CAMERAS,
                     height: int = 48, width: int = 64, pause_s: float = 0.002, out: str | None = None,
                     only: list[str] | None = None) -> dict:
    """The run described above. ``cameras``: those camera_node renders (the policy's, with one);
    ``only``: fuzz just these of the subscribed topics."""
    root = Path(out or tempfile.mkdtemp(prefix="vital_fuzz_nodes_"))
    root.mkdir(parents=True, exist_ok=True)
    specs = _specs(root, policy, cameras, height, width)
    names = {spec.name for spec in specs}
    procs, logs = {}, {}
    feeder = _Feeder()
    report: dict = {"messages_per_topic": messages, "seed": seed, "image": f"{height}x{width}"}
    try:
        for spec in specs:
            logs[spec.name] = open(root / f"{spec.name}.log", "w+")
            procs[spec.name] = subprocess.Popen(spec.command(), stdout=logs[spec.name], stderr=subprocess.STDOUT,
                                                stdin=subprocess.DEVNULL, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        feeder.listen(set(OUTPUTS.values()))
        deadline = time.monotonic() + 180
        while True:  # every node up and every output flowing
            readers = {name for found in feeder.subscribed_topics(names).values() for name in found}
            if readers == names and all(feeder.arrivals[OUTPUTS[n]] for n in names):
                break
            dead = [f"{n} exited with {p.returncode}" for n, p in procs.items() if p.poll() is not None]
            if dead or time.monotonic() > deadline:
                raise RuntimeError(f"bench fuzz-nodes: the graph did not come up: {'; '.join(dead) or 'timed out'}")
            time.sleep(0.5)
        time.sleep(2.0)
        topics = feeder.subscribed_topics(names)
        if only:
            unknown = sorted(set(only) - set(topics))
            if unknown:
                raise ValueError(f"bench fuzz-nodes: no node of the lab subscribes to {', '.join(unknown)}; "
                                 f"subscribed: {', '.join(sorted(topics))}")
            topics = {topic: topics[topic] for topic in only}
        feeder.listen(set(topics) - set(OUTPUTS.values()))
        time.sleep(2.0)  # a real message of each fuzzed topic, where one is published
        feeder.prepare(topics)
        report["topics"] = {}
        start = time.monotonic()
        for i, topic in enumerate(sorted(topics)):
            sent = _fuzz_topic(feeder, topic, messages, seed + i, pause_s)
            report["topics"][topic] = {"readers": topics[topic], "sent": sum(sent.values()), "by_generator": dict(sent),
                                       "real_sample": topic in feeder.samples}
        report["fuzz_seconds"] = round(time.monotonic() - start, 1)
        report["running_after"] = {n: p.poll() is None for n, p in procs.items()}
        before = {topic: feeder.arrivals[topic] for topic in OUTPUTS.values()}
        alive_within = {}
        t0 = time.monotonic()
        while time.monotonic() - t0 < 30 and len(alive_within) < len(names):
            for n in names - set(alive_within):
                if feeder.arrivals[OUTPUTS[n]] > before[OUTPUTS[n]] + 2:
                    alive_within[n] = round(time.monotonic() - t0, 2)
            time.sleep(0.1)
        report["output_again_within_s"] = {n: alive_within.get(n) for n in sorted(names)}
    finally:
        feeder.close()
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        exits = {}
        for n, p in procs.items():
            try:
                exits[n] = p.wait(15)
            except subprocess.TimeoutExpired:  # a hang: every thread's stack into its log, then kill
                p.send_signal(signal.SIGUSR1)
                time.sleep(1.0)
                p.kill()
                p.wait()
                exits[n] = "killed"
        report["exit_codes"] = exits
    report["nodes"] = {}
    for n, f in logs.items():
        f.seek(0)
        log = f.read()
        report["nodes"][n] = {**read_bad_input(log), "ended_by_teardown_timer": teardown_timed_out(log)}
        f.close()
    report["findings"] = [f"{n}: {k}" for n, r in report["nodes"].items() for k in r["by_kind"]
                          if re.search(r" [A-Z]\w*(Error|Exception)$", k)]
    report["logs"] = str(root)
    return report
