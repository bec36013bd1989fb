"""VR-style teleoperation without ROS: input sources behind one interface, and the clutch mapping.

A source yields ``ControllerSample``s: the controller position (m), clutch (grip button), trigger
(0 = open .. 1 = closed) and the episode buttons pressed since the last sample. ``Clutch`` turns
them into goal states (x, y, z, gripper width): pressing the clutch anchors the controller to the
current goal, moving it while held moves the goal by the same displacement (times ``scale``), and
releasing it freezes the goal, so the operator can re-grip anywhere.

VR WebSocket protocol (``VrSource``): the client sends one JSON text message per controller frame,

    {"position": [x, y, z], "clutch": true, "trigger": 0.7, "buttons": ["a"]}

position in metres in any fixed frame (x forward, y left, z up), trigger 0..1, buttons any of
"start", "a" (success), "b" (failure), "discard", as pressed in that frame (the schema, with its
types checked rather than coerced, is ``VR_FIELDS``; at most ``MAX_MESSAGE_CHARS`` characters). WebXR gamepad buttons
map as: 0 trigger, 1 grip = clutch, 4 A/X = "a", 5 B/Y = "b". The server answers each message
with {"goal": [x, y, z, width], "engaged": bool, "recording": state, "sent": the message's "sent"}
(state: the recorder's, "unknown" without one), or {"error": "..."} naming what is wrong with it.
``python -m vital_nodes.teleop --vr-client URL`` is a test client that sends a short scripted motion. A plain
HTTPS GET of the same address serves a WebXR page (vital_nodes/webxr.html) that streams the right controller
of a headset. TLS is on by default (WebXR needs a secure context): a certificate of the user's
(``certfile``, ``keyfile``) or one made and kept by vital_nodes.vr_tls; off loopback a token is required.
"""

from __future__ import annotations

import json
import os
import queue
import select
import ssl
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from http import HTTPStatus
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import numpy as np
from websockets.protocol import State

from sim_bridge.lab import GRIPPER_MAX
from sim_bridge.operators import make_operator
from vital_nodes import vr_tls

# buttons -> the episode event the recorder acts on
EVENTS = {"start": "start", "a": "success", "b": "failure", "discard": "discard"}


@dataclass
class ControllerSample:
    position: np.ndarray
    clutch: bool
    trigger: float
    buttons: list[str] = field(default_factory=list)
    sent: float = 0.0  # the VR page's send time (ms, its clock), echoed back for its latency figure


class Clutch:
    """Controller samples -> goals. The goal only moves while the clutch is held."""

    def __init__(self, start_goal, scale: float = 1.0) -> None:
        self.goal = np.asarray(start_goal, dtype=float).copy()
        self.scale = scale
        self.anchor: tuple[np.ndarray, np.ndarray] | None = None  # (controller, goal) at engage

    def update(self, sample: ControllerSample) -> np.ndarray:
        position = np.asarray(sample.position, dtype=float)
        if sample.clutch and self.anchor is None:
            self.anchor = (position.copy(), self.goal[:3].copy())
        elif not sample.clutch:
            self.anchor = None
        if self.anchor is not None:
            controller0, goal0 = self.anchor
            self.goal[:3] = goal0 + self.scale * (position - controller0)
            self.goal[3] = (1.0 - float(np.clip(sample.trigger, 0.0, 1.0))) * GRIPPER_MAX
        return self.goal.copy()


class ScriptedSource:
    """The scripted operator as a virtual controller held with the clutch down: its goal positions
    are the controller positions, its gripper width the trigger; it presses "start" when an episode
    begins and A / B when the ground truth says the episode ended in success / failure."""

    def __init__(self) -> None:
        self.operator = None
        self.episode = None
        self.reported = False
        self.operator_steps = 0

    def sample(self, truth: dict) -> ControllerSample:
        episode = (truth["task"], truth["seed"], truth["pad"])
        restarted = truth["step"] == 0 and self.operator_steps > 0  # same seed again
        if episode != self.episode or restarted:
            self.operator = make_operator(truth["task"], truth["seed"])
            self.episode, self.reported, self.operator_steps = episode, False, 0
            # first sample: the controller at the current goal, so the clutch anchors there
            goal = truth["state"]["goal"]
            return ControllerSample(np.asarray(goal[:3]), clutch=True, trigger=1.0 - goal[3] / GRIPPER_MAX,
                                    buttons=["start"])
        buttons = []
        if truth["done"] and not self.reported:
            buttons.append("a" if truth["success"] else "b")
            self.reported = True
        state = {k: np.asarray(v) if isinstance(v, list) else v for k, v in truth["state"].items()}
        state["objects"] = {k: np.asarray(v) for k, v in truth["state"]["objects"].items()}
        goal = self.operator.act(state)
        self.operator_steps += 1
        return ControllerSample(goal[:3], clutch=True, trigger=1.0 - goal[3] / GRIPPER_MAX, buttons=buttons)


KEYS = {"w": (0, 1), "s": (0, -1), "a": (1, 1), "d": (1, -1), "r": (2, 1), "f": (2, -1)}
KEY_HELP = ("keys: w/s x+-, a/d y+-, r/f z+-, space clutch, g gripper, 1 start, 2 success, "
            "3 failure, 4 discard")


class KeyboardSource:
    """A terminal keyboard as a controller: keys move it in ``step`` metre increments, space toggles
    the clutch, g toggles the trigger, 1-4 press start / success / failure / discard. ``stream``
    (default stdin: a terminal in cbreak mode, or a pipe) is read through its file descriptor, so
    every key typed since the last sample counts, however fast they came."""

    def __init__(self, step: float = 0.005, stream=None) -> None:
        self.step = step
        self.fd = (stream or sys.stdin).fileno()
        self.sample_ = ControllerSample(np.zeros(3), clutch=False, trigger=0.0)

    def handle(self, key: str) -> None:
        s = self.sample_
        if key in KEYS:
            axis, sign = KEYS[key]
            s.position[axis] += sign * self.step
        elif key == " ":
            s.clutch = not s.clutch
        elif key == "g":
            s.trigger = 0.0 if s.trigger > 0.5 else 1.0
        elif key in "1234":
            s.buttons.append(["start", "a", "b", "discard"][int(key) - 1])

    def sample(self, truth=None) -> ControllerSample:
        while select.select([self.fd], [], [], 0.0)[0]:
            keys = os.read(self.fd, 1024).decode(errors="ignore")
            if not keys:
                break  # end of input
            for key in keys:
                self.handle(key)
        s = self.sample_
        out = ControllerSample(s.position.copy(), s.clutch, s.trigger, s.buttons)
        s.buttons = []
        return out


#: The VR message schema: field -> (what it must be, required). Anything else is refused.
VR_FIELDS = {
    "position": ("3 finite numbers, metres", True),
    "clutch": ("true or false", False),
    "trigger": ("a number from 0 (open) to 1 (closed)", False),
    "buttons": (f"a list of at most {len(EVENTS)} of {', '.join(EVENTS)}", False),
    "takeover": ("true: take the controls from the operator connected now", False),
    "sent": ("the page's clock when it sent the message (a finite number, ms): echoed back for its latency", False),
}
MAX_MESSAGE_CHARS = 4096  # a controller frame is ~100 characters
# VrSource's safety defaults (teleop_node's vr_* parameters): the deadman, the largest controller
# move between two messages, and the message rate (a headset streams 72-120 frames a second)
DEADMAN_S, MAX_JUMP_M, MAX_RATE_HZ = 0.3, 0.06, 120.0


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and bool(np.isfinite(value))


def parse_vr_message(text: str) -> ControllerSample:
    """A ControllerSample from one VR JSON message (``VR_FIELDS``), or ValueError naming the field
    and what it must be: types are checked, not coerced (``"clutch": "false"`` is refused, not true)."""
    if len(text) > MAX_MESSAGE_CHARS:
        raise ValueError(f"VR message of {len(text)} characters refused: at most {MAX_MESSAGE_CHARS}")
    try:
        data = json.loads(text)
    except (json.JSONDecodeError, TypeError) as error:
        raise ValueError(f"VR message must be JSON with a 3-number 'position': {error}") from None
    if not isinstance(data, dict):
        raise ValueError(f"VR message must be a JSON object, got {type(data).__name__}")
    unknown = sorted(set(data) - set(VR_FIELDS))
    if unknown:
        raise ValueError(f"VR message has unknown fields {unknown}; valid: {', '.join(VR_FIELDS)}")
    if "position" not in data:
        raise ValueError("VR message must be JSON with a 3-number 'position'")
    position = data["position"]
    if not (isinstance(position, list) and len(position) == 3 and all(map(_number, position))):
        raise ValueError(f"VR message 'position' must be 3 finite numbers, got {position!r}")
    clutch = data.get("clutch", False)
    if not isinstance(clutch, bool):
        raise ValueError(f"VR message 'clutch' must be true or false, got {clutch!r}")
    trigger = data.get("trigger", 0.0)
    if not (_number(trigger) and 0.0 <= trigger <= 1.0):
        raise ValueError(f"VR message 'trigger' must be a number from 0 to 1, got {trigger!r}")
    sent = data.get("sent", 0.0)
    if not _number(sent):
        raise ValueError(f"VR message 'sent' must be a finite number, got {sent!r}")
    buttons = data.get("buttons", [])
    if not (isinstance(buttons, list) and len(buttons) <= len(EVENTS) and all(isinstance(b, str) for b in buttons)):
        raise ValueError(f"VR message 'buttons' must be {VR_FIELDS['buttons'][0]}, got {buttons!r}")
    unknown = sorted(set(buttons) - set(EVENTS))
    if unknown:
        raise ValueError(f"VR message has unknown buttons {unknown}; valid: {', '.join(EVENTS)}")
    return ControllerSample(np.array(position, dtype=float), clutch, float(trigger), list(buttons), float(sent))


class VrSource:
    """A VR controller streamed over a WebSocket (protocol in the module docstring), and the WebXR page
    at the same address. The server runs in a thread; ``sample`` returns the latest pose with the
    buttons pressed since the last call. With ``certfile`` (and ``keyfile``) it speaks HTTPS / WSS.

    Safety: one operator at a time (a second client is answered "busy" until it sends
    ``{"takeover": true}``, which disconnects the first); a deadman releases the clutch, so the arm
    holds, when no valid message came for ``deadman_s`` or the operator disconnected; a position jump
    of more than ``max_jump_m`` between consecutive messages is refused; more than ``max_rate_hz``
    messages a second are refused; each refusal is an ``{"error": ...}`` answer and the connection
    stays up."""

    PAGE = Path(__file__).with_name("webxr.html")

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, certfile: str = "", keyfile: str = "",
                 deadman_s: float = DEADMAN_S, max_jump_m: float = MAX_JUMP_M, max_rate_hz: float = MAX_RATE_HZ,
                 tls: bool = True, token: str | None = None) -> None:
        from websockets.sync.server import serve

        self.deadman_s, self.max_jump_m, self.max_rate_hz = deadman_s, max_jump_m, max_rate_hz
        self.loopback = vr_tls.is_loopback(host)
        # a LAN server needs a token (printed with its URL); loopback is this machine's (or adb reverse's)
        self.token = (vr_tls.new_token() if not self.loopback else "") if token is None else token
        if tls and not certfile:
            certfile, keyfile = (str(p) for p in vr_tls.ensure_certificate(host))
        self.scheme = "https" if certfile else "http"
        self.latest = ControllerSample(np.zeros(3), clutch=False, trigger=0.0)
        self.received_at = -np.inf  # monotonic time of the operator's last valid message
        self.buttons: queue.SimpleQueue[str] = queue.SimpleQueue()
        self.goal = [0.0] * 4
        self.engaged = False
        self.recording = "unknown"  # the recorder's state, shown on the page (teleop_node sets it)
        self.operator = None  # the connection that holds the controls
        self.lock = threading.Lock()
        context = None
        if certfile:
            context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
            context.load_cert_chain(certfile, keyfile or None)
        self.server = serve(self._client, host, port, ssl=context, process_request=self._page,
                            max_size=64 * MAX_MESSAGE_CHARS)
        self.port = self.server.socket.getsockname()[1]
        self.url = f"{self.scheme}://{vr_tls.shown_host(host)}:{self.port}/" + (f"?token={self.token}" if self.token else "")
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def _page(self, connection, request):
        """The WebXR page for a plain HTTP request, after the token check; a WebSocket handshake
        also needs an Origin that is this server's own (a browser on another site must not drive
        the arm; a client without one, not a browser, only on loopback)."""
        query = parse_qs(urlsplit(request.path).query)
        if self.token and query.get("token", [""])[0] != self.token:
            return connection.respond(HTTPStatus.FORBIDDEN, "a valid ?token= is required (printed by teleop_node)\n")
        if request.headers.get("Upgrade", "").lower() == "websocket":
            origin = request.headers.get("Origin")
            own = f"{self.scheme}://{request.headers.get('Host', '')}"
            if (origin is None and not self.loopback) or (origin is not None and origin != own):
                return connection.respond(HTTPStatus.FORBIDDEN, f"Origin {origin!r} is not this page's ({own})\n")
            return None
        response = connection.respond(HTTPStatus.OK, self.PAGE.read_text())
        del response.headers["Content-Type"]
        response.headers["Content-Type"] = "text/html; charset=utf-8"
        return response

    def _claim(self, websocket, text: str) -> bool:
        """Whether ``websocket`` holds the controls, taking them if free or asked for by takeover."""
        with self.lock:
            if self.operator is websocket:
                return True
            takeover = False
            try:
                takeover = json.loads(text).get("takeover") is True
            except (json.JSONDecodeError, AttributeError, TypeError):
                pass
            # an operator whose connection is closing no longer holds the controls (its handler may
            # not have run its clean-up yet when the next client connects)
            held = self.operator is not None and self.operator.state is State.OPEN
            if held and not takeover:
                return False
            previous, self.operator = self.operator, websocket
            self.latest = ControllerSample(self.latest.position, clutch=False, trigger=self.latest.trigger)
            self.received_at = -np.inf  # a new operator starts with the clutch released
        if previous is not None and previous.state is State.OPEN:
            try:
                previous.send(json.dumps({"error": "taken over by another client"}))
                previous.close()
            except Exception:  # noqa: BLE001 - it may be gone already
                pass
        return True

    def _client(self, websocket) -> None:
        window: deque[float] = deque()  # arrival times of the messages let through in the last second
        try:
            for text in websocket:
                now = time.monotonic()
                while window and now - window[0] >= 1.0:
                    window.popleft()
                if len(window) >= self.max_rate_hz:  # a client a little over the cap still gets the cap
                    websocket.send(json.dumps({"error": f"more than {self.max_rate_hz:g} messages a second: refused"}))
                    continue
                window.append(now)
                if not self._claim(websocket, text if isinstance(text, str) else ""):
                    websocket.send(json.dumps({"error": "busy: another operator has the controls; send "
                                                        '{"takeover": true} to take them'}))
                    continue
                try:
                    if not isinstance(text, str):
                        raise ValueError("VR messages are JSON text, not binary frames")
                    sample = parse_vr_message(text)
                    self._check_jump(sample)
                except ValueError as error:
                    websocket.send(json.dumps({"error": str(error)}))
                    continue
                for button in sample.buttons:
                    self.buttons.put(button)
                self.latest, self.received_at = sample, now
                websocket.send(json.dumps({"goal": list(self.goal), "engaged": self.engaged,
                                           "recording": self.recording, "sent": sample.sent}))
        finally:
            with self.lock:
                if self.operator is websocket:  # the deadman: the operator is gone
                    self.operator, self.received_at = None, -np.inf

    def _check_jump(self, sample: ControllerSample) -> None:
        last = self.latest
        if sample.clutch and last.clutch and np.isfinite(self.received_at):
            jump = float(np.linalg.norm(sample.position - last.position))
            if jump > self.max_jump_m:
                raise ValueError(f"position jumped {jump:.3f} m since the last message (at most {self.max_jump_m} m):"
                                 f" refused; release the clutch to re-grip")

    def sample(self, truth=None) -> ControllerSample:
        buttons = []
        while not self.buttons.empty():
            buttons.append(self.buttons.get())
        s = self.latest
        alive = time.monotonic() - self.received_at <= self.deadman_s
        return ControllerSample(s.position.copy(), s.clutch and alive, s.trigger, buttons)

    def close(self) -> None:
        self.server.shutdown()


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` now (for a VR server a test or benchmark starts as a process)."""
    import socket

    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def qr_text(url: str) -> str:
    """``url`` as a QR code drawn in text for a terminal (the qrcode package), for a headset to scan."""
    import io

    import qrcode

    code = qrcode.QRCode(border=1)
    code.add_data(url)
    out = io.StringIO()
    code.print_ascii(out=out, invert=True)  # glyphs as the light modules: right on a dark terminal
    return out.getvalue()


def client_tls(url: str) -> ssl.SSLContext | None:
    """For a wss:// URL, a TLS context that trusts the kept self-signed certificate (vital_nodes.vr_tls)."""
    if not url.startswith(("wss://", "https://")):
        return None
    return ssl.create_default_context(cafile=str(vr_tls.config_dir() / "cert.pem"))


def vr_test_client(url: str, frames: int = 30, period: float = 0.1) -> list[dict]:
    """Send a short motion: engage, move 3 cm along +x closing the gripper, press "a", release."""
    from websockets.sync.client import connect

    replies = []
    with connect(url, ssl=client_tls(url)) as websocket:
        for i in range(frames):
            message = {"position": [0.03 * i / frames, 0.0, 0.0], "clutch": i < frames - 1,
                       "trigger": i / frames, "buttons": ["start"] if i == 0 else (["a"] if i == frames - 1 else [])}
            websocket.send(json.dumps(message))
            replies.append(json.loads(websocket.recv()))
            time.sleep(period)
    return replies


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description="VR teleop test client")
    parser.add_argument("--vr-client", required=True, metavar="URL", help="e.g. wss://localhost:8765")
    parser.add_argument("--frames", type=int, default=30)
    args = parser.parse_args()
    print(json.dumps(vr_test_client(args.vr_client, args.frames)[-1]))
