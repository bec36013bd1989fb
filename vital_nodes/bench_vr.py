"""`vital bench vr`: the VR teleop measured over loopback, as a headset's page drives it.

- event_to_goal_ms: sim_node and teleop_node (operator:=vr, HTTPS / WSS with its own certificate) run
  as processes; this process streams controller frames over WSS at ``frame_hz`` with the clutch held,
  and every so often (``events`` times, 0.1-0.3 s apart) moves the controller 5 mm: from sending that
  frame to the first goal on the goal topic (received here, same clock) that shows the move. It
  includes the wait for teleop_node's next ``rate_hz`` tick; one figure per rate.
- server: the server alone (vital_nodes.teleop.VrSource, TLS) answering a client that sends as fast
  as it can for ``seconds`` and reads the answers on another thread: answers and accepted frames a
  second with no rate cap (what it can serve) and with the default cap (what it lets through to the
  controls; the rest are answered with a refusal).

Latencies are p50 / p95 in ms.
"""

from __future__ import annotations

import json
import os
import shutil
import ssl
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from websockets.sync.client import connect

from vital.io import messages as msg
from vital.io import topics as t

from .bench_graph import _percentiles
from .bringup import NodeSpec
from .ros import SpunNode, raw_subscription
from .teleop import MAX_RATE_HZ, VrSource, client_tls, free_port

STEP_M = 0.005


class _GoalWatch:
    """Goals on the goal topic as (arrival monotonic time, x), from a node spun on its own thread."""

    def __init__(self) -> None:
        self.goals: list[tuple[float, float]] = []
        self.spun = SpunNode("bench_vr")
        raw_subscription(self.spun.node, t.GOAL_POSE, self._on_goal)

    def _on_goal(self, data: bytes) -> None:
        x = msg.pose_position(msg.deserialize(data, t.TYPES[t.GOAL_POSE]))[0]
        self.goals.append((time.monotonic(), float(x)))

    def close(self) -> None:
        self.spun.close()


def event_to_goal(rate_hz: float, events: int, frame_hz: float, seed: int = 0) -> dict:
    """Controller move -> goal on the topic, through teleop_node ticking at ``rate_hz``."""
    rng = np.random.default_rng(seed)
    port = free_port()
    config = tempfile.mkdtemp(prefix="vital_vr_")  # where teleop_node makes the certificate this client trusts
    env = {**os.environ, "VITAL_CONFIG": config}
    nodes = [subprocess.Popen(NodeSpec(name, name, params).command(), env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
             for name, params in (("sim_node", {"task": "usb_plug"}),
                                  ("teleop_node", {"operator": "vr", "vr_port": port, "rate_hz": rate_hz}))]
    watch = _GoalWatch()
    url = f"wss://localhost:{port}"
    try:
        context = _wait_until_up(url, nodes, Path(config) / "vr" / "cert.pem")
        with connect(url, ssl=context) as websocket:
            latencies = _time_moves(websocket, watch, events, 1.0 / frame_hz, rng)
    finally:
        watch.close()
        for p in nodes:
            p.terminate()
            p.wait(10)
        shutil.rmtree(config, ignore_errors=True)
    return {"rate_hz": rate_hz, "frame_hz": frame_hz, **_percentiles(latencies)}


def _time_moves(websocket, watch: _GoalWatch, events: int, period: float, rng) -> list[float]:
    """Stream frames with the clutch held; ``events`` times, after a hold, move 5 mm (back and forth)
    and time the frame's send to the first goal that shows the move (ms)."""
    position = np.zeros(3)

    def frame() -> float:
        sent = time.monotonic()
        websocket.send(json.dumps({"position": position.tolist(), "clutch": True, "trigger": 0.0}))
        websocket.recv()
        return sent

    deadline = time.monotonic() + 60
    while not watch.goals:  # engaged: goals flow
        frame()
        time.sleep(period)
        if time.monotonic() > deadline:
            raise RuntimeError("bench vr: no goal on the goal topic within 60 s of engaging")
    latencies = []
    for i in range(events):
        hold_until = time.monotonic() + rng.uniform(0.1, 0.3)
        while time.monotonic() < hold_until:
            frame()
            time.sleep(period)
        step = STEP_M if i % 2 == 0 else -STEP_M
        expected, seen = watch.goals[-1][1] + step, len(watch.goals)  # goals before the move cannot show it
        position[0] += step
        sent = frame()
        while (arrived := next((a for a, x in watch.goals[seen:] if abs(x - expected) < 1e-4), None)) is None:
            time.sleep(period)
            frame()
        latencies.append((arrived - sent) * 1000.0)
    return latencies


def _wait_until_up(url: str, nodes, cafile: Path, timeout: float = 90.0) -> ssl.SSLContext:
    """Once the VR server answers with a goal anchored at the arm's pose: a TLS context trusting it."""
    deadline = time.monotonic() + timeout
    while True:
        if any(p.poll() is not None for p in nodes):
            raise RuntimeError("bench vr: a node exited before the VR server came up")
        try:
            context = ssl.create_default_context(cafile=str(cafile))
            with connect(url, ssl=context, open_timeout=2) as websocket:
                websocket.send(json.dumps({"position": [0, 0, 0]}))
                if any(json.loads(websocket.recv()).get("goal", [0])):
                    return context
        except OSError:
            pass  # not serving yet, or its certificate not written yet
        if time.monotonic() > deadline:
            raise RuntimeError(f"bench vr: no VR server with the arm's pose at {url} within {timeout:.0f} s")
        time.sleep(0.5)


def accepted_rate(seconds: float, max_rate_hz: float) -> dict:
    """Frames sent back to back for ``seconds`` while another thread reads the answers: answers and
    accepted frames a second, until the last answer."""
    source = VrSource(port=0, max_rate_hz=max_rate_hz)
    url = f"wss://localhost:{source.port}"
    replies: list[str] = []
    sent = 0
    try:
        with connect(url, ssl=client_tls(url)) as websocket:
            done = threading.Event()

            def read() -> None:
                while not (done.is_set() and len(replies) == sent):
                    replies.append(websocket.recv())

            reader = threading.Thread(target=read)
            start = time.monotonic()
            reader.start()
            while time.monotonic() - start < seconds:  # 0.01 mm a frame: under the jump limit throughout
                websocket.send(json.dumps({"position": [1e-5 * (sent % 1000), 0.0, 0.0], "clutch": True,
                                           "trigger": 0.0}))
                sent += 1
            done.set()
            reader.join()
            elapsed = time.monotonic() - start
    finally:
        source.close()
    accepted = sum('"goal"' in r for r in replies)
    return {"max_rate_hz": max_rate_hz if np.isfinite(max_rate_hz) else None, "seconds": round(elapsed, 2),
            "sent": sent, "answered_per_s": round(len(replies) / elapsed, 1), "accepted": accepted,
            "accepted_per_s": round(accepted / elapsed, 1)}


def bench_vr(rates_hz=(10.0, 60.0), events: int = 100, frame_hz: float = 72.0, seconds: float = 10.0) -> dict:
    return {"event_to_goal_ms": [event_to_goal(rate, events, frame_hz) for rate in rates_hz],
            "server": [accepted_rate(seconds, float("inf")), accepted_rate(seconds, MAX_RATE_HZ)]}
