"""`vital bench soak`: the recording graph in real time for many minutes, episode after episode.

`vital bringup`'s processes (sim, six cameras in two processes, GelSight, scripted teleop, recorder;
the sim starts the next seed when an episode ends) run for ``minutes``; this process counts what
arrives on every sensor topic. Reported:

- rate_hz_min: per topic, the lowest rate of any whole 10 s window after the first episode started,
  counted by arrival here (what `ros2 topic hz` would show: a drop anywhere upstream, or this
  process being late, shows); rate_hz_min_by_stamp: the same windows counted by the messages'
  header stamps (how many were published for each 10 s of the sim's time and reached here at all:
  delivery jitter does not show, a message lost or never made does); slow_windows: when each
  window under 9.5 Hz was, and which topics;
- rss_mb / open_fds: every node's resident memory and open file descriptors when the first
  episode is saved and at the end (/proc), and the growth between; rss_mb_by_minute: every node's
  resident memory each minute from then on (a leak grows steadily; allocator growth levels off);
  rss_mb_at_saves: every node's resident memory each time an episode has just been saved, and the
  growth from the first to the last (the same point of the episode cycle each time: the recorder
  gives the heap an episode freed back to the OS as it saves, so the minute samples, taken anywhere
  in an episode, swing by the size of one episode's buffers);
- episodes: recorded, each checked with both independent readers (rosbags and mcap: every message
  read back); damaged: those that were not;
- lost: what the recorder reports its DDS readers never got (publisher sequence numbers) and what
  its writer queue had no room for, summed over the episodes (custom_data lost_total, overflowed_total).
"""

from __future__ import annotations

import os
import struct
import tempfile
import time
from pathlib import Path

from vital.io import bags

from .bench_graph import SENSOR_TOPICS, _wait
from .bringup import BringupConfig, Graph
from .ros import SpunNode, raw_subscription

WINDOW_S = 10.0
TARGET_HZ = 9.5  # the issue's: every 10 s window of every topic at 9.5 Hz or more


def _stamp_s(data: bytes) -> float:
    """The header stamp of a serialized message that starts with a std_msgs/Header (every sensor
    topic: Image, CameraInfo, CompressedImage, JointState, PoseStamped), in seconds."""
    little = data[1] == 1  # the CDR encapsulation: 0x0001 little-endian, 0x0000 big-endian
    sec, nanosec = struct.unpack_from("<iI" if little else ">iI", data, 4)
    return sec + nanosec * 1e-9


class _RateWatch:
    """Messages on each topic, counted per ``WINDOW_S`` window of arrival (wall) time and of header
    stamp, from a node on its own thread."""

    def __init__(self, topics) -> None:
        self.spun = SpunNode("bench_soak")
        self.arrived: dict[str, dict[int, int]] = {topic: {} for topic in topics}
        self.stamped: dict[str, dict[int, int]] = {topic: {} for topic in topics}
        for topic in topics:
            raw_subscription(self.spun.node, topic, lambda data, topic=topic: self._count(topic, data))

    def _count(self, topic: str, data: bytes) -> None:
        for counts, seconds in ((self.arrived[topic], time.time()), (self.stamped[topic], _stamp_s(data))):
            window = int(seconds // WINDOW_S)
            counts[window] = counts.get(window, 0) + 1

    @staticmethod
    def _min_rates(counts_by_topic: dict, start: float, end: float) -> dict[str, float]:
        windows = range(int(start // WINDOW_S) + 1, int(end // WINDOW_S))
        return {topic: round(min((counts.get(w, 0) for w in windows), default=0) / WINDOW_S, 2)
                for topic, counts in counts_by_topic.items()}

    def slow_windows(self, start: float, end: float, below_hz: float) -> list[dict]:
        """The whole windows in which any topic arrived at under ``below_hz``: when (s after
        ``start``) and each such topic's rate by arrival and by stamp, to tell the stack's dips
        from this process's and to line them up with what else the machine did then."""
        slow = []
        for w in range(int(start // WINDOW_S) + 1, int(end // WINDOW_S)):
            topics = {topic: [counts.get(w, 0) / WINDOW_S, self.stamped[topic].get(w, 0) / WINDOW_S]
                      for topic, counts in self.arrived.items() if counts.get(w, 0) / WINDOW_S < below_hz}
            if topics:
                slow.append({"at_s": round(w * WINDOW_S - start), "hz_arrived_stamped": topics})
        return slow

    def min_rates(self, start: float, end: float) -> dict[str, float]:
        """Per topic, the lowest arrival rate of the whole windows between two wall times."""
        return self._min_rates(self.arrived, start, end)

    def min_rates_by_stamp(self, start: float, end: float) -> dict[str, float]:
        """Per topic, the lowest rate by header stamp of the whole windows between two wall times
        (the real-time sim stamps with wall time)."""
        return self._min_rates(self.stamped, start, end)

    def close(self) -> None:
        self.spun.close()


def _proc_stats(pid: int) -> tuple[float, int]:
    """(resident MB, open file descriptors) of a process."""
    status = Path(f"/proc/{pid}/status").read_text()
    rss_kb = int(next(line.split()[1] for line in status.splitlines() if line.startswith("VmRSS:")))
    return rss_kb / 1024, len(os.listdir(f"/proc/{pid}/fd"))


def _check_episode(path: Path) -> str | None:
    """None if both readers read every message of the finished episode, else what failed."""
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader

    try:
        with Reader(path) as reader:
            expected = reader.message_count
            read = sum(1 for _ in reader.messages())
        if read != expected:
            return f"rosbags read {read} of {expected} messages"
        (mcap_file,) = path.glob("*.mcap")
        with open(mcap_file, "rb") as f:
            read = sum(1 for _ in make_reader(f).iter_messages())
        return None if read == expected else f"mcap read {read} of {expected} messages"
    except Exception as error:  # noqa: BLE001 - whatever a damaged bag raises is the finding
        return f"{type(error).__name__}: {error}"


def bench_soak(minutes: float = 30.0, task: str = "usb_plug", height: int = 240, width: int = 320,
               out: str | None = None) -> dict:
    root = Path(out or tempfile.mkdtemp(prefix="vital_soak_"))
    if (root / "bags").exists() and any((root / "bags").iterdir()):  # its counts are of the episodes it records
        raise ValueError(f"bench soak: {root / 'bags'} holds bags already; give an empty or new --out")
    cfg = BringupConfig(task=task, record=True, out=str(root / "bags"), height=height, width=width)
    watch = _RateWatch(SENSOR_TOPICS)
    try:
        with Graph(cfg) as graph:
            _wait(lambda: list((root / "bags").glob(f"{task}/episode_*/*.mcap")), 180, "the first episode", graph)
            start = time.time()
            _wait(lambda: bags.scan(root / "bags" / task)["finished"], 600, "the first episode to be saved", graph)
            first = {name: _proc_stats(p.pid) for name, p in graph.processes.items()}
            by_minute = {name: [] for name in graph.processes}
            at_saves = {name: [stats[0]] for name, stats in first.items()}
            saved = len(bags.scan(root / "bags" / task)["finished"])
            sampled = time.monotonic()
            while time.time() - start < minutes * 60:
                if graph.failed():
                    raise RuntimeError(f"bench soak: {'; '.join(graph.failed())}")
                time.sleep(1.0)
                if (now_saved := len(bags.scan(root / "bags" / task)["finished"])) > saved:
                    saved = now_saved
                    for name, p in graph.processes.items():
                        at_saves[name].append(_proc_stats(p.pid)[0])
                if time.monotonic() - sampled >= 60.0:
                    sampled += 60.0
                    for name, p in graph.processes.items():
                        by_minute[name].append(round(_proc_stats(p.pid)[0], 1))
            end = time.time()
            last = {name: _proc_stats(p.pid) for name, p in graph.processes.items()}
        killed = graph.killed
    finally:
        watch.close()
    scan = bags.scan(root / "bags" / task)
    damaged = {str(path): problem for path in scan["finished"] if (problem := _check_episode(path))}
    lost = overflowed = 0
    for path in scan["finished"]:
        facts = bags.read_metadata(path)["custom_data"]
        lost += int(facts.get("lost_total", 0))
        overflowed += int(facts.get("overflowed_total", 0))
    rates, stamped = watch.min_rates(start, end), watch.min_rates_by_stamp(start, end)
    return {
        "minutes": round((end - start) / 60, 2), "task": task, "image": f"{height}x{width}",
        "rate_hz_min": rates, "rate_hz_min_of_all": min(rates.values()),
        "rate_hz_min_by_stamp": stamped, "rate_hz_min_by_stamp_of_all": min(stamped.values()),
        "slow_windows": watch.slow_windows(start, end, TARGET_HZ),
        "rss_mb": {name: {"first_episode": round(first[name][0], 1), "end": round(last[name][0], 1),
                          "growth_pct": round(100 * (last[name][0] / first[name][0] - 1), 2)} for name in first},
        "rss_mb_by_minute": by_minute,
        "rss_mb_at_saves": {name: {"first": round(values[0], 1), "last": round(values[-1], 1), "saves": len(values),
                                   "growth_pct": round(100 * (values[-1] / values[0] - 1), 2),
                                   "all": [round(v, 1) for v in values]} for name, values in at_saves.items()},
        "open_fds": {name: {"first_episode": first[name][1], "end": last[name][1]} for name in first},
        "episodes": len(scan["finished"]), "unfinished": [str(p) for p in scan["unfinished"]],
        "damaged": damaged, "lost": lost, "overflowed": overflowed, "killed_at_stop": killed,
    }
