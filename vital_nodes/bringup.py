"""`vital bringup`: the node graph as processes (ros2 launch is not installable from pip).

Starts sim, cameras, GelSight, teleop (unless --operator none) and, with --record, the recorder,
each as ``python -m vital_nodes.<node> --ros-args -p ...`` sharing this environment (ROS_DOMAIN_ID
included). Ctrl-C / SIGTERM stop them all with SIGINT (a node's clean shutdown), then SIGKILL for
any that did not exit within a few seconds. ros_ws/src/vital_nodes/launch/lab.launch.py starts the
same graph from the same ``node_specs``.
"""

from __future__ import annotations

import faulthandler
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from sim_bridge.cameras import CAMERA_NAMES
from vital.io import bags

OPERATORS = ("scripted", "keyboard", "vr", "none")


@dataclass
class BringupConfig:
    """What to start. height/width: camera images; camera_processes: how many camera_node processes
    share the six cameras (2 cores: 2 is a good split); episodes: with --record, stop after this many
    finished episodes (0: run until stopped); real_time: the sim steps every 100 ms of wall time
    (false: in lockstep with its commander, publishing /clock); use_sim_time: every other node runs on
    that /clock (needs real_time false)."""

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
    real_time: bool = True
    use_sim_time: bool = False

    def __post_init__(self) -> None:
        if self.use_sim_time and self.real_time:
            raise ValueError("use_sim_time needs real_time false: only a lockstep sim publishes /clock")
        if self.operator not in OPERATORS:
            raise ValueError(f"--operator {self.operator!r} unknown; valid: {', '.join(OPERATORS)}")
        if not 1 <= self.camera_processes <= len(CAMERA_NAMES):
            raise ValueError(f"--camera-processes must be 1..{len(CAMERA_NAMES)}, got {self.camera_processes}")


@dataclass
class NodeSpec:
    """One process of the graph: the vital_nodes executable, its node name and its parameters."""

    executable: str
    name: str
    params: dict

    def command(self) -> list[str]:
        """``python -m vital_nodes.<executable> --ros-args ...`` in this interpreter."""
        args = [sys.executable, "-m", f"vital_nodes.{self.executable}", "--ros-args"]
        for key, value in self.params.items():
            args += ["-p", f"{key}:={_param_text(value)}"]
        return [*args, "-r", f"__node:={self.name}"]


def _param_text(value) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(f"'{v}'" for v in value) + "]"
    return str(value)


def node_specs(cfg: BringupConfig) -> dict[str, NodeSpec]:
    """Name -> process of the graph; ros_ws/src/vital_nodes/launch/lab.launch.py starts the same."""
    episode = {"task": cfg.task, "seed": cfg.seed, "pad": cfg.pad}
    specs = {"sim": NodeSpec("sim_node", "sim_node", {**episode, "auto_reset": cfg.episodes != 1,
                                                      "real_time": cfg.real_time})}
    groups = [CAMERA_NAMES[i::cfg.camera_processes] for i in range(cfg.camera_processes)]
    for i, cameras in enumerate(groups):
        specs[f"cameras{i}"] = NodeSpec("camera_node", f"camera_node_{i}",
                                        {"cameras": list(cameras), "height": cfg.height, "width": cfg.width})
    specs["gelsight"] = NodeSpec("gelsight_node", "gelsight_node", {})
    if cfg.operator != "none":
        specs["teleop"] = NodeSpec("teleop_node", "teleop_node", {"operator": cfg.operator})
    if cfg.record:
        specs["recorder"] = NodeSpec("recorder_node", "recorder_node",
                                     {"out": cfg.out, "operator": cfg.operator, "episodes": cfg.episodes, **episode})
    if cfg.record and cfg.operator == "scripted":  # its first "start" reaches the recorder
        specs["teleop"].params["wait_for_nodes"] = ["recorder_node"]
    if cfg.use_sim_time:  # the sim is the clock
        for key, spec in specs.items():
            if key != "sim":
                spec.params["use_sim_time"] = True
    # the sim holds its first state until the nodes that would lose its start have subscribed (a
    # keyboard operator presses start when ready, and under ros2 launch runs in a terminal of its own)
    specs["sim"].params["wait_for_nodes"] = [spec.name for key, spec in specs.items()
                                             if key != "sim" and not (key == "teleop" and cfg.operator == "keyboard")]
    return specs


class Graph:
    """The running processes; a context manager that stops them on exit."""

    def __init__(self, cfg: BringupConfig) -> None:
        self.cfg = cfg
        self.processes: dict[str, subprocess.Popen] = {}
        self.killed: list[str] = []  # nodes stop() had to kill

    def start(self) -> None:
        for name, spec in node_specs(self.cfg).items():
            # the keyboard teleop reads this terminal; every other node gets no stdin
            stdin = None if name == "teleop" and self.cfg.operator == "keyboard" else subprocess.DEVNULL
            self.processes[name] = subprocess.Popen(spec.command(), stdin=stdin)

    def failed(self) -> list[str]:
        return [f"{name} exited with {p.returncode}" for name, p in self.processes.items() if p.poll() not in (None, 0)]

    def stop(self, grace: float = 5.0) -> list[str]:
        """SIGINT every node (a node's clean shutdown: a recording in progress is closed), SIGKILL what
        is still running ``grace`` s later; the names of those killed."""
        for p in self.processes.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + grace
        killed = []
        for name, p in self.processes.items():
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
                killed.append(name)
        return killed

    def __enter__(self) -> Graph:
        try:
            self.start()
        except BaseException:  # Ctrl-C while starting: stop the nodes already started
            self.stop()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.killed = self.stop()


def finished_episodes(root: Path, task: str) -> int:
    return len(bags.scan(Path(root) / task)["finished"])


def _interrupt(*_) -> None:
    raise KeyboardInterrupt  # SIGINT and SIGTERM stop the graph as Ctrl-C does


def bringup(cfg: BringupConfig) -> int:
    """Run the graph until Ctrl-C / SIGTERM, a node fails, or cfg.episodes episodes are recorded;
    then stop every node (5 s each to exit cleanly). Non-zero if a node failed or had to be killed."""
    # Ctrl-C and SIGTERM stop the graph, also when bringup was started with SIGINT ignored (a
    # background job of a script, nohup): Python then keeps SIG_IGN, and bringup outlived its nodes
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1` prints where it is stuck, as a node does
    already = finished_episodes(cfg.out, cfg.task) if cfg.record else 0
    status = 0
    try:
        with Graph(cfg) as graph:
            try:
                while True:
                    time.sleep(0.5)
                    if graph.failed():
                        print(f"vital bringup: {'; '.join(graph.failed())}", file=sys.stderr)
                        status = 1
                        break
                    if cfg.record and cfg.episodes and finished_episodes(cfg.out, cfg.task) - already >= cfg.episodes:
                        break
            except KeyboardInterrupt:
                pass
            # a second Ctrl-C must not cut the nodes' clean shutdown short
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
    except KeyboardInterrupt:  # while starting: the nodes started were stopped
        return 130
    if graph.killed:
        print(f"vital bringup: killed after 5 s without exiting: {', '.join(graph.killed)}", file=sys.stderr)
        return 1
    unclean = [f"{name} exited with {p.returncode}" for name, p in graph.processes.items()
               if p.returncode not in (0, None) and name not in graph.killed]
    if unclean and not status:
        print(f"vital bringup: stopped, but {'; '.join(unclean)}", file=sys.stderr)
        return 1
    return status
