"""`vital bringup`: the node graph as processes (ros2 launch is not installable from pip).

Starts sim, cameras, GelSight, teleop (unless --operator none) and, with --record, the recorder,
each as ``python -m vital_nodes.<node> --ros-args -p ...`` sharing this environment (ROS_DOMAIN_ID
included). Ctrl-C / SIGTERM stop them all with SIGINT (a node's clean shutdown), then SIGKILL for
any that did not exit within a few seconds. ros_ws/launch/lab.launch.py starts the same graph.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from sim_bridge.cameras import CAMERA_NAMES

from . import bags

OPERATORS = ("scripted", "keyboard", "vr", "none")


@dataclass
class BringupConfig:
    """What to start. height/width: camera images; camera_processes: how many camera_node processes
    share the six cameras (2 cores: 2 is a good split); episodes: with --record, stop after this many
    finished episodes (0: run until stopped)."""

    task: str
    operator: str = "scripted"
    record: bool = False
    out: str = "bags"
    seed: int = 0
    pad: str = "train"
    height: int = 240
    width: int = 320
    camera_processes: int = 2
    episodes: int = 0

    def __post_init__(self) -> None:
        if self.operator not in OPERATORS:
            raise ValueError(f"--operator {self.operator!r} unknown; valid: {', '.join(OPERATORS)}")
        if not 1 <= self.camera_processes <= len(CAMERA_NAMES):
            raise ValueError(f"--camera-processes must be 1..{len(CAMERA_NAMES)}, got {self.camera_processes}")


def _param(name: str, value) -> list[str]:
    if isinstance(value, bool):
        value = str(value).lower()
    elif isinstance(value, (list, tuple)):
        value = "[" + ",".join(f"'{v}'" for v in value) + "]"
    return ["-p", f"{name}:={value}"]


def node_commands(cfg: BringupConfig) -> dict[str, list[str]]:
    """Name -> command line of every process of the graph."""
    def node(module: str, **params) -> list[str]:
        args = [sys.executable, "-m", f"vital_nodes.{module}", "--ros-args"]
        for name, value in params.items():
            args += _param(name, value)
        return args

    episode = {"task": cfg.task, "seed": cfg.seed, "pad": cfg.pad}
    commands = {"sim": node("sim_node", **episode, auto_reset=cfg.episodes != 1)}
    groups = [CAMERA_NAMES[i::cfg.camera_processes] for i in range(cfg.camera_processes)]
    for i, cameras in enumerate(groups):
        commands[f"cameras{i}"] = node("camera_node", cameras=list(cameras), height=cfg.height, width=cfg.width)
        commands[f"cameras{i}"] += ["-r", f"__node:=camera_node_{i}"]
    commands["gelsight"] = node("gelsight_node")
    if cfg.operator != "none":
        commands["teleop"] = node("teleop_node", operator=cfg.operator)
    if cfg.record:
        commands["recorder"] = node("recorder_node", out=cfg.out, operator=cfg.operator, episodes=cfg.episodes,
                                       **episode)
    return commands


class Graph:
    """The running processes; a context manager that stops them on exit."""

    def __init__(self, cfg: BringupConfig) -> None:
        self.cfg = cfg
        self.processes: dict[str, subprocess.Popen] = {}

    def start(self) -> None:
        for name, command in node_commands(self.cfg).items():
            # the keyboard teleop reads this terminal; every other node gets no stdin
            stdin = None if name == "teleop" and self.cfg.operator == "keyboard" else subprocess.DEVNULL
            self.processes[name] = subprocess.Popen(command, stdin=stdin)

    def failed(self) -> list[str]:
        return [f"{name} exited with {p.returncode}" for name, p in self.processes.items() if p.poll() not in (None, 0)]

    def stop(self, grace: float = 5.0) -> None:
        for p in self.processes.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + grace
        for p in self.processes.values():
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()

    def __enter__(self) -> Graph:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def finished_episodes(root: Path, task: str) -> int:
    return len(bags.scan(Path(root) / task)["finished"])


def _interrupt(*_) -> None:
    raise KeyboardInterrupt  # SIGTERM stops the graph like Ctrl-C


def bringup(cfg: BringupConfig) -> int:
    """Run the graph until Ctrl-C / SIGTERM, a node fails, or cfg.episodes episodes are recorded."""
    signal.signal(signal.SIGTERM, _interrupt)
    already = finished_episodes(cfg.out, cfg.task) if cfg.record else 0
    with Graph(cfg) as graph:
        try:
            while True:
                time.sleep(0.5)
                if graph.failed():
                    print(f"vital bringup: {'; '.join(graph.failed())}", file=sys.stderr)
                    return 1
                if cfg.record and cfg.episodes and finished_episodes(cfg.out, cfg.task) - already >= cfg.episodes:
                    return 0
        except KeyboardInterrupt:
            return 0
