"""`vital bench graph`: the ROS 2 graph measured for real, and what a recorded episode costs on disk.

Brings up sim + six cameras + GelSight + scripted teleop + recorder in real time (``vital bringup``'s
processes) with a monitor_node beside them, records for ``seconds``, stops, and reports:

- rate_hz: messages per second each sensor topic delivered to the monitor during the recording
  window (intervals between the first and last message in it);
- goal_to_motion_ms: for each goal that moved the target by more than 0.5 mm, from the goal's stamp
  (teleop, when it published) to the stamp of the first EE pose (sim, after stepping) that is closer to
  that goal than the EE pose before it; it includes the wait for the sim's next 10 Hz tick;
- sensor_to_recorder_ms: recorder log time (the moment it wrote the message) minus the message's
  header stamp (the sim step it shows), per kind of topic, from the recorded bags;
- bag_mb_per_200_steps: on-disk size of a `vital collect` episode scaled to 200 steps, split into the
  cameras (JPEG + camera_info), the tactile map and the rest, each part rewritten alone with the same
  writer (zstd chunks) to measure it;
- collect_episodes_per_minute: `vital collect` throughput at the same image size.

Latencies are p50 / p95. All stamps are wall-clock times of one machine.
"""

from __future__ import annotations

import json
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from sim_bridge.cameras import CAMERA_NAMES
from vital.io import bags
from vital.io import messages as msg
from vital.io import topics as t
from vital.io.collect import collect

from .bringup import BringupConfig, Graph, NodeSpec

SENSOR_TOPICS = (t.JOINT_STATES, t.EE_POSE, t.GRIPPER_STATES, t.TACTILE_STRAIN, t.TACTILE_PREVIEW,
                 *(f(c) for c in CAMERA_NAMES for f in (t.camera_image, t.camera_compressed, t.camera_info)))
CAMERA_TOPICS = {f(c) for c in CAMERA_NAMES for f in (t.camera_compressed, t.camera_info)}
GROUPS = {"cameras": CAMERA_TOPICS, "tactile": {t.TACTILE_STRAIN}}
MOVE_M = 0.0005


def _percentiles(values) -> dict:
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return {"p50": None, "p95": None, "n": 0}
    return {"p50": round(float(np.percentile(values, 50)), 2), "p95": round(float(np.percentile(values, 95)), 2),
            "n": int(values.size)}


def _wait(predicate, timeout: float, what: str, graph: Graph) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if graph.failed():
            raise RuntimeError(f"bench graph: {'; '.join(graph.failed())}")
        if time.monotonic() > deadline:
            raise RuntimeError(f"bench graph: timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(0.2)


def measure_graph(task: str, seconds: float, root: Path, height: int = 240, width: int = 320) -> dict:
    """Run the recording graph for ``seconds`` of recording; rates, and latencies from its bags."""
    cfg = BringupConfig(task=task, record=True, out=str(root / "bags"), height=height, width=width)
    monitor_out = root / "monitor.json"
    monitor = NodeSpec("monitor_node", "bench_monitor",
                       {"topics": list(SENSOR_TOPICS), "duration": 3600.0, "out": str(monitor_out)})
    with Graph(cfg) as graph:
        probe = subprocess.Popen(monitor.command(), stdin=subprocess.DEVNULL)
        try:
            _wait(lambda: list((root / "bags").glob(f"{task}/episode_*/*.mcap")), 180, "the first episode", graph)
            start_ns = time.time_ns()
            time.sleep(seconds)
            end_ns = time.time_ns()
        finally:
            probe.send_signal(signal.SIGINT)  # the monitor writes what it received
            probe.wait(30)
    seen = json.loads(monitor_out.read_text())
    rates = {}
    for topic in SENSOR_TOPICS:
        received = [m["received_ns"] for m in seen[topic] if start_ns <= m["received_ns"] < end_ns]
        span = (received[-1] - received[0]) / 1e9 if len(received) > 1 else 0.0
        rates[topic] = round((len(received) - 1) / span, 2) if span else 0.0
    return {"rate_hz": rates, **_bag_latencies(bags.scan(root / "bags")["finished"])}


def _bag_latencies(paths) -> dict:
    delays = {"cameras": [], "tactile": [], "state": []}
    goal_to_motion = []
    for path in paths:
        goals, poses = [], []
        for topic, log_ns, message in bags.read_messages(path):
            if not hasattr(message, "header"):
                continue
            stamp = msg.stamp_ns(message.header)
            kind = next((k for k, group in GROUPS.items() if topic in group), "state")
            if topic != t.GOAL_POSE:
                delays[kind].append((log_ns - stamp) / 1e6)
            if topic == t.GOAL_POSE:
                goals.append((stamp, msg.pose_position(message)))
            elif topic == t.EE_POSE:
                poses.append((stamp, msg.pose_position(message)))
        goal_to_motion += _goal_to_motion(sorted(goals, key=lambda g: g[0]), sorted(poses, key=lambda p: p[0]))
    return {"goal_to_motion_ms": _percentiles(goal_to_motion),
            "sensor_to_recorder_ms": {kind: _percentiles(values) for kind, values in delays.items()}}


def _goal_to_motion(goals, poses) -> list[float]:
    stamps = np.array([s for s, _ in poses])
    out = []
    for (stamp, goal), (_, previous) in zip(goals[1:], goals[:-1]):
        if np.linalg.norm(goal - previous) <= MOVE_M:
            continue
        i = int(np.searchsorted(stamps, stamp, side="right"))  # first pose stamped after the goal
        if i == 0:
            continue
        before = np.linalg.norm(poses[i - 1][1] - goal)
        after = next((s for s, p in poses[i:] if np.linalg.norm(p - goal) < before), None)
        if after is not None:
            out.append((after - stamp) / 1e6)
    return out


def measure_bags(task: str, episodes: int, root: Path, height: int = 240, width: int = 320) -> dict:
    """`vital collect` throughput and the on-disk size of its episodes, per 200 steps and by part."""
    started = time.perf_counter()
    results = collect(task, episodes, root / "collect", height=height, width=width, progress=False)
    elapsed = time.perf_counter() - started
    steps = sum(r["steps"] for r in results)
    parts = {"cameras": 0, "tactile": 0, "total": 0}
    for i, result in enumerate(results):
        path = Path(result["path"])
        parts["total"] += sum(f.stat().st_size for f in path.iterdir())
        for part, group in GROUPS.items():
            writer = bags.EpisodeWriter(root / "parts" / f"{part}_{i}", {})
            for topic, log_ns, data in bags.read_raw_messages(path, group):
                writer.write(topic, log_ns, data)
            parts[part] += sum(f.stat().st_size for f in writer.close().iterdir())
    per_200 = {part: round(size / steps * 200 / 1e6, 2) for part, size in parts.items()}
    per_200["other"] = round(per_200["total"] - per_200["cameras"] - per_200["tactile"], 2)
    return {"bag_mb_per_200_steps": per_200, "collect_episodes_per_minute": round(episodes / elapsed * 60, 2),
            "collect_steps_per_second": round(steps / elapsed, 1), "collect_episodes": episodes,
            "collect_steps": steps}


def bench_graph(task: str = "usb_plug", seconds: float = 30.0, collect_episodes: int = 3,
                height: int = 240, width: int = 320) -> dict:
    if seconds <= 0 or collect_episodes <= 0:
        raise ValueError(f"bench graph needs positive --seconds and --collect-episodes, got {seconds}, {collect_episodes}")
    with tempfile.TemporaryDirectory(prefix="vital-bench-graph-") as tmp:
        graph = measure_graph(task, seconds, Path(tmp), height, width)
        disk = measure_bags(task, collect_episodes, Path(tmp), height, width)
    return {"task": task, "seconds": seconds, "height": height, "width": width, **graph, **disk}
