"""`vital bench shutdown`: every node started and stopped with SIGINT, again and again, beside a running lab.

Each cycle starts one node as a process, waits until it is in the ROS graph, lets it run for a
random 0.2-2 s (so the signal lands at any phase: in a callback, building a scene, writing a
chunk), sends SIGINT and times its exit. A node still running ``hang_s`` after the signal is a
hang: it is sent SIGUSR1 (vital_nodes.ros.run prints every thread's stack), then killed, and the
stacks are kept in the report. The nodes that read the sim (cameras, GelSight, recorder) run
beside a sim_node and a scripted teleop_node started once; sim_node itself is cycled alone.
"""

from __future__ import annotations

import random
import signal
import subprocess
import tempfile
import time

from vital.io import topics as t

from .bench_graph import _percentiles
from .bringup import NodeSpec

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
        proc.send_signal(signal.SIGUSR1)
        time.sleep(2.0)
        proc.kill()
        return {"outcome": "hang", **timing, "log": proc.communicate()[0][-6000:]}
    exit_s = time.monotonic() - sent
    if proc.returncode != 0:
        return {"outcome": f"exit {proc.returncode}", **timing, "exit_s": exit_s, "log": log[-2000:]}
    return {"outcome": "clean", **timing, "exit_s": exit_s}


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
                            "max_exit_s": round(max((r["exit_s"] for r in results if "exit_s" in r), default=0.0), 2),
                            "failures": [r for r in results if r["outcome"] != "clean"][:3]}
    finally:
        probe.destroy_node()
        rclpy.shutdown(context=context)
    return report
