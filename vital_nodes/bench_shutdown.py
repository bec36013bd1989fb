"""`vital bench shutdown`: every node started and stopped with SIGINT, again and again, beside a running lab.

Each cycle starts one node as a process, waits until it is in the ROS graph, lets it run for a
random 0.2-2 s (so the signal lands at any phase: in a callback, building a scene, writing a
chunk), sends SIGINT and times its exit. A node still running ``hang_s`` after the signal is a
hang: it is sent SIGUSR1 (vital_nodes.ros.run prints every thread's stack), then killed, and the
stacks are kept in the report. The nodes that read the sim (cameras, GelSight, recorder) run
beside a sim_node and a scripted teleop_node started once; sim_node itself is cycled alone.

``--graph`` instead stops the whole `vital bringup` graph at once, again and again: every node
started (small images, recording), the episode's bag begun, a random 0.5-2.5 s more, then one
SIGINT to every node at the same moment, as a launch file's shutdown sends them, and each node's
exit timed. Nodes stopping together is what stalls Fast DDS's participant deletion
(docs/reliability.md), so this counts the cycles where LabNode's teardown timer had to end one.
"""

from __future__ import annotations

import random
import signal
import subprocess
import tempfile
import time
from pathlib import Path

from vital.io import topics as t

from .bench_graph import _percentiles
from .bringup import BringupConfig, NodeSpec, node_specs
from .ros import teardown_timed_out

#: node -> parameters it is cycled with (small images: the load is the lab's, the signal is the test)
NODES = {
    "sim_node": {"task": "usb_plug", "auto_reset": True},
    "camera_node": {"cameras": ["wrist", "front"], "height": 120, "width": 160},
    "gelsight_node": {},
    "teleop_node": {"operator": "scripted"},
    "recorder_node": {"topics": [t.JOINT_STATES, t.EE_POSE, t.TACTILE_STRAIN]},
    "monitor_node": {"topics": [t.JOINT_STATES], "duration": 600.0},
}


def _start(name: str, params: dict, node_name: str | None = None) -> subprocess.Popen:
    return subprocess.Popen(NodeSpec(name, node_name or name, params).command(), stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _end_hung(proc: subprocess.Popen) -> None:
    """A node still running after the signal: its threads' stacks printed (SIGUSR1), then killed."""
    proc.send_signal(signal.SIGUSR1)
    time.sleep(2.0)
    proc.kill()


def _stopped(returncode: int, log: str, exit_s: float) -> dict:
    """How a node that exited after its SIGINT stopped: clean, ended by LabNode's timer, or failed."""
    exit_s = round(exit_s, 2)
    if returncode != 0:
        return {"outcome": f"exit {returncode}", "exit_s": exit_s, "log": log[-2000:]}
    if teardown_timed_out(log):  # rclpy's part stuck: ended by LabNode's timer, stacks kept
        return {"outcome": "ended by the teardown timer", "exit_s": exit_s, "log": log[-6000:]}
    return {"outcome": "clean", "exit_s": exit_s}


def _cycle(probe, name: str, params: dict, hang_s: float, rng: random.Random, index: int) -> dict:
    node_name = f"{name}_cycled_{index}"  # a name of its own: the last cycle's node may linger in the graph
    started = time.monotonic()
    proc = _start(name, params, node_name)
    deadline = started + 120
    while node_name not in probe.get_node_names():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            return {"outcome": "did not come up", "log": proc.communicate()[0][-2000:]}
        time.sleep(0.05)
    up_s = time.monotonic() - started
    time.sleep(rng.uniform(0.2, 2.0))
    proc.send_signal(signal.SIGINT)
    sent = time.monotonic()
    timing = {"up_s": round(up_s, 2), "signal_s": round(sent - started, 2)}
    try:
        log = proc.communicate(timeout=hang_s)[0]
    except subprocess.TimeoutExpired:
        _end_hung(proc)
        return {"outcome": "hang", **timing, "log": proc.communicate()[0][-6000:]}
    return {**timing, **_stopped(proc.returncode, log, time.monotonic() - sent)}


def bench_shutdown(cycles: int = 50, nodes=tuple(NODES), hang_s: float = 5.0, seed: int = 0) -> dict:
    import rclpy  # here: `vital --help` lists this command's node choices without loading ROS
    from rclpy.signals import SignalHandlerOptions

    rng = random.Random(seed)
    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    probe = rclpy.create_node("bench_shutdown", context=context)
    out = tempfile.mkdtemp(prefix="vital_shutdown_")
    report = {}
    try:
        for name in nodes:
            params = dict(NODES[name])
            if name == "recorder_node":
                params["out"] = out
            if name == "monitor_node":
                params["out"] = f"{out}/monitor.json"
            lab = [] if name == "sim_node" else [_start("sim_node", NODES["sim_node"]),
                                                 _start("teleop_node", NODES["teleop_node"], "teleop_lab")]
            try:
                results = [_cycle(probe, name, params, hang_s, rng, i) for i in range(cycles)]
            finally:
                for proc in lab:
                    proc.send_signal(signal.SIGINT)
                for proc in lab:
                    try:
                        proc.communicate(timeout=15)
                    except subprocess.TimeoutExpired:
                        proc.kill()
                        proc.communicate()
            outcomes: dict[str, int] = {}
            for r in results:
                outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
            report[name] = {"cycles": cycles, "outcomes": outcomes,
                            "exit_s": _percentiles([r["exit_s"] for r in results if "exit_s" in r]),
                            "max_exit_s": max((r["exit_s"] for r in results if "exit_s" in r), default=0.0),
                            "failures": [r for r in results if r["outcome"] != "clean"][:3]}
    finally:
        probe.destroy_node()
        rclpy.shutdown(context=context)
    return report


def _graph_cycle(index: int, out: str, height: int, width: int, hang_s: float, rng: random.Random) -> dict:
    cfg = BringupConfig(task="usb_plug", record=True, out=f"{out}/cycle_{index}", height=height, width=width,
                        camera_processes=1)
    Path(cfg.out).mkdir(parents=True)
    specs = node_specs(cfg)
    logs = {name: open(Path(cfg.out) / f"{name}.log", "w+") for name in specs}  # a pipe could fill
    procs: dict[str, subprocess.Popen] = {}
    try:
        for name, spec in specs.items():
            procs[name] = subprocess.Popen(spec.command(), stdin=subprocess.DEVNULL, stdout=logs[name],
                                           stderr=subprocess.STDOUT)
        return _stop_graph(procs, logs, cfg, hang_s, rng)
    finally:
        for p in procs.values():  # none left behind when a later start fails (or anything raises)
            if p.poll() is None:
                p.kill()
                p.wait()
        for f in logs.values():
            f.close()


def _stop_graph(procs: dict, logs: dict, cfg: BringupConfig, hang_s: float, rng: random.Random) -> dict:
    def log_of(name: str) -> str:
        logs[name].seek(0)
        return logs[name].read()
    episode = Path(cfg.out) / cfg.task / "episode_0000"
    deadline = time.monotonic() + 120
    while not (episode.is_dir() and any(episode.glob("*.mcap"))):
        if time.monotonic() > deadline or any(p.poll() is not None for p in procs.values()):
            for p in procs.values():
                p.kill()
            return {"outcome": "did not come up", "exits": {name: p.wait() for name, p in procs.items()},
                    "logs": {name: log_of(name)[-2000:] for name in procs}}
        time.sleep(0.2)
    time.sleep(rng.uniform(0.5, 2.5))
    for p in procs.values():
        p.send_signal(signal.SIGINT)
    sent = time.monotonic()
    nodes = {}
    for name, p in procs.items():
        try:
            p.wait(timeout=max(0.0, sent + hang_s - time.monotonic()))
        except subprocess.TimeoutExpired:
            _end_hung(p)
            p.wait()
            nodes[name] = {"outcome": "hang", "log": log_of(name)[-6000:]}
            continue
        # exit_s is an upper bound: nodes are waited for in turn
        nodes[name] = _stopped(p.returncode, log_of(name), time.monotonic() - sent)
    return {"outcome": "clean" if all(n["outcome"] == "clean" for n in nodes.values()) else "not clean",
            "last_exit_s": max((n.get("exit_s", hang_s) for n in nodes.values()), default=0.0), "nodes": nodes}


def bench_graph_shutdown(cycles: int = 50, hang_s: float = 5.0, seed: int = 0, height: int = 48,
                         width: int = 64) -> dict:
    """The ``--graph`` run described above; one JSON-able report."""
    rng = random.Random(seed)
    out = tempfile.mkdtemp(prefix="vital_graph_shutdown_")
    results = [_graph_cycle(i, out, height, width, hang_s, rng) for i in range(cycles)]
    outcomes: dict[str, int] = {}
    for r in results:
        for node in r.get("nodes", {}).values():
            outcomes[node["outcome"]] = outcomes.get(node["outcome"], 0) + 1
    return {"graph": {"cycles": cycles, "clean_cycles": sum(r["outcome"] == "clean" for r in results),
                      "node_outcomes": outcomes, "image": f"{height}x{width}",
                      "last_exit_s": _percentiles([r["last_exit_s"] for r in results if "last_exit_s" in r]),
                      "failures": [r for r in results if r["outcome"] != "clean"][:3]}}
